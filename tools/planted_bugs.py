"""Re-plant the eleven bugs of the planted-bug audit, one at a time, in a throwaway copy of the tree, and see
which tests catch them.

Why this exists: an audit found that the suite caught 6 of 17 small, realistic bugs. The eleven that
survived are written down here as exact edits (file, old text, new text) against today's code, each with
the fast test selection that should catch it. The runner never touches the working tree:

1. it copies the working tree (tracked files and untracked files git does not ignore: the tests other
   people are writing count) into a temporary folder;
2. it checks that Python run from the copy, with ``PYTHONPATH=<copy>:<copy>/runtime``, imports
   ``ldvrl_bench`` and ``ldvrl_runtime`` from the copy and not from the editable install;
3. it runs every selection once on the clean copy (a test that already fails there proves nothing);
4. for each bug: applies the edit, checks that the imported module now holds the new text, runs the
   selection, records caught / survived and the failing tests, and restores the file.

Usage::

    python tools/planted_bugs.py                 # all eleven, table on stdout
    python tools/planted_bugs.py --only nms_xyxy_as_xywh --only ddpg_actor_sign
    python tools/planted_bugs.py --json          # machine-readable
    python tools/planted_bugs.py --list          # the bugs and their selections, nothing run
    python tools/planted_bugs.py --docs          # also rewrite the table in docs/testing.md

Exit status: 0 every bug caught; 1 some survived (or the clean run failed); 2 an edit no longer applies
(the code moved: update the entry in ``BUGS``) or a bad ``--only``.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class PlantedBug:
    """One bug of the audit as an edit of today's code.

    Attributes:
        name: short id (``--only NAME``).
        issue_text: the bug as the audit words it.
        path: the file, relative to the repository root.
        old: text that must occur exactly once in ``path``.
        new: what replaces it.
        tests: the fast selection that must catch it: pytest paths or node ids relative to the root
            (globs allowed; entries that match nothing are reported and skipped).
    """

    name: str
    issue_text: str
    path: str
    old: str
    new: str
    tests: tuple[str, ...]


BUGS: tuple[PlantedBug, ...] = (
    PlantedBug(
        "too_far_floor", "`too_far` always returning the penalty floor",
        "ldvrl_bench/sim/reward.py",
        'return max(floor, -0.5 * cfg.too_far_height_fraction * height / max(h, 1e-6)), "too_far"',
        'return floor, "too_far"',
        ("tests/sim/test_reward*.py",)),
    PlantedBug(
        "center_band_ge", "the centre-band edge moved from `>` to `>=`",
        "ldvrl_bench/sim/reward.py",
        "centred = x1 > lo and x2 < hi",
        "centred = x1 >= lo and x2 < hi",
        ("tests/sim/test_reward*.py",)),
    PlantedBug(
        "lost_one_step_late", "the target counted lost one step late",
        "ldvrl_bench/sim/env.py",
        "lost = not collided and self._unseen >= cfg.lost_after_steps",
        "lost = not collided and self._unseen > cfg.lost_after_steps",
        ("tests/sim/test_env*.py",)),
    PlantedBug(
        "depth_ignores_max", "`normalize_depth` ignoring `max_depth_m` and always using 20 m",
        "runtime/ldvrl_runtime/frames.py",
        "out = np.divide(d, np.float32(max_depth_m), out=np.empty_like(d))",
        "out = np.divide(d, np.float32(DEFAULT_MAX_DEPTH_M), out=np.empty_like(d))",
        ("tests/runtime/test_frames*.py", "tests/agents/test_preprocessing.py")),
    PlantedBug(
        "framebuffer_pads_newest", "`FrameBuffer` padding with the newest frame instead of the oldest",
        "runtime/ldvrl_runtime/frames.py",
        "frames = [frames[0]] * (self.n - len(frames)) + frames",
        "frames = [frames[-1]] * (self.n - len(frames)) + frames",
        ("tests/runtime/test_frames*.py", "tests/runtime/test_pipeline.py")),
    PlantedBug(
        "yolo_lowest_score", "the YOLO detector returning the lowest-scoring box instead of the highest",
        "runtime/ldvrl_runtime/detectors/yolo.py",
        "return dets[0] if dets else None",
        "return dets[-1] if dets else None",
        ("tests/runtime/test_detectors_yolo*.py",)),
    PlantedBug(
        "nms_xyxy_as_xywh", "NMS given (x2, y2) where it expects (w, h)",
        "runtime/ldvrl_runtime/detectors/yolo.py",
        "xywh[:, 2:] = xyxy[:, 2:] - xyxy[:, :2]",
        "xywh[:, 2:] = xyxy[:, 2:]",
        ("tests/runtime/test_detectors_yolo*.py",)),
    PlantedBug(
        "double_dqn_target_argmax", "Double DQN choosing a* with the target network, i.e. silently plain DQN",
        "ldvrl_bench/agents/dqn.py",
        'next_q_online = self.q(t["next_frames"], t["next_bbox"]).float() if cfg.double_dqn else None',
        'next_q_online = self.target_q(t["next_frames"], t["next_bbox"]).float() if cfg.double_dqn else None',
        ("tests/agents/test_dqn.py",)),
    PlantedBug(
        "ddpg_actor_sign", "the DDPG actor loss with its sign flipped (the actor then minimises Q)",
        "ldvrl_bench/agents/ddpg.py",
        'actor_loss = -self.critic(t["frames"], t["bbox"], self.actor(t["frames"], t["bbox"])).float().mean()',
        'actor_loss = self.critic(t["frames"], t["bbox"], self.actor(t["frames"], t["bbox"])).float().mean()',
        ("tests/agents/test_ddpg.py",)),
    PlantedBug(
        "bootstrap_90_as_95", "a 90% bootstrap interval reported as 95%",
        "runtime/ldvrl_runtime/stats.py",
        "alpha = (1.0 - confidence) / 2.0",
        "alpha = 1.0 - confidence",
        ("tests/runtime/test_stats*.py",)),
    PlantedBug(
        "checkpoint_size_unchecked", "the checkpoint size check removed",
        "ldvrl_bench/training/checkpoint.py",
        "        if p.stat().st_size != size:\n            raise ValueError(f\"checkpoint file is truncated: ",
        "        if False:\n            raise ValueError(f\"checkpoint file is truncated: ",
        ("tests/training/test_checkpoint*.py",)),
)


@dataclass
class Outcome:
    """What one planted bug did to its selection."""

    name: str
    status: str  # caught | survived | no-tests | error
    failing_tests: list[str] = field(default_factory=list)
    selection: list[str] = field(default_factory=list)
    missing_selection: list[str] = field(default_factory=list)
    seconds: float = 0.0
    detail: str = ""


class PlantError(Exception):
    """An entry of BUGS no longer matches the code (or the copy is not what gets imported)."""


# --------------------------------------------------------------------------- the copy
def tree_files(root: Path) -> list[str]:
    """Tracked files plus untracked files git does not ignore (other people's new tests count)."""
    out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=root,
                         check=True, capture_output=True).stdout
    return sorted({p for p in out.decode().split("\0") if p and (root / p).is_file()})


def copy_tree(root: Path, dest: Path) -> None:
    for rel in tree_files(root):
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(root / rel, target)


def copy_env(copy: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(copy), str(copy / "runtime")])
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    env.setdefault("OMP_NUM_THREADS", "1")
    env.setdefault("MKL_NUM_THREADS", "1")
    return env


def module_of(path: str) -> str:
    """Dotted module name of a source file (``runtime/`` is the second package root)."""
    p = Path(path).with_suffix("")
    parts = p.parts[1:] if p.parts[0] == "runtime" else p.parts
    return ".".join(parts)


def check_imports_from_copy(copy: Path, module: str, must_contain: str | None = None) -> None:
    """Fail unless ``module`` imported from ``copy`` (not the editable install) and holds ``must_contain``."""
    probe = ("import importlib, json, sys; m = importlib.import_module(sys.argv[1]); "
             "print(json.dumps({'file': m.__file__, 'text': open(m.__file__).read()}))")
    res = subprocess.run([sys.executable, "-c", probe, module], cwd=copy, env=copy_env(copy), capture_output=True,
                         text=True)
    if res.returncode != 0:
        raise PlantError(f"importing {module} from the copy failed: {res.stderr.strip().splitlines()[-1:]}")
    info = json.loads(res.stdout.strip().splitlines()[-1])
    if not Path(info["file"]).resolve().is_relative_to(copy.resolve()):
        raise PlantError(f"{module} was imported from {info['file']}, not from the copy {copy}: the planted bug "
                         f"would be invisible (check PYTHONPATH and the editable install)")
    if must_contain is not None and must_contain not in info["text"]:
        raise PlantError(f"{module} imported from the copy does not contain the planted text")


# --------------------------------------------------------------------------- the edits
def check_edit(root: Path, bug: PlantedBug) -> str:
    """The file's text, after checking that ``bug.old`` occurs exactly once in it."""
    f = root / bug.path
    if not f.is_file():
        raise PlantError(f"planted bug {bug.name!r}: {bug.path} does not exist (the code moved: update its entry "
                         f"in tools/planted_bugs.py)")
    text = f.read_text()
    n = text.count(bug.old)
    if n != 1:
        where = "not found" if n == 0 else f"found {n} times (make it unique)"
        raise PlantError(f"planted bug {bug.name!r}: old text {where} in {bug.path} (the code moved: update its "
                         f"entry in tools/planted_bugs.py): {bug.old!r}")
    return text


def resolve_selection(root: Path, bug: PlantedBug) -> tuple[list[str], list[str]]:
    """(existing pytest targets, entries that matched nothing)."""
    found: list[str] = []
    missing: list[str] = []
    for entry in bug.tests:
        path_part = entry.split("::", 1)[0]
        if any(ch in path_part for ch in "*?["):
            hits = sorted(str(Path(h).relative_to(root)) for h in glob.glob(str(root / path_part)))
            (found.extend(hits) if hits else missing.append(entry))
        elif (root / path_part).exists():
            found.append(entry)
        else:
            missing.append(entry)
    return list(dict.fromkeys(found)), missing


# --------------------------------------------------------------------------- running pytest
def _node_id(copy: Path, classname: str, name: str) -> str:
    """pytest node id from a junit (classname, name): the longest dotted prefix that is a test file."""
    parts = classname.split(".")
    for cut in range(len(parts), 0, -1):
        if (copy / Path(*parts[:cut])).with_suffix(".py").is_file():
            return "::".join(["/".join(parts[:cut]) + ".py", *parts[cut:], name])
    return f"{classname}::{name}"


def run_pytest(copy: Path, targets: list[str], timeout_s: float) -> tuple[int, list[str], str]:
    """(exit code, failing test ids, output tail) of ``pytest targets`` run from the copy."""
    with tempfile.NamedTemporaryFile(suffix=".xml", delete=False) as fh:
        report = Path(fh.name)
    try:
        cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--no-header", "-rN",
               f"--junitxml={report}", *targets]
        try:
            res = subprocess.run(cmd, cwd=copy, env=copy_env(copy), capture_output=True, text=True,
                                 timeout=timeout_s)
        except subprocess.TimeoutExpired:
            return 124, [], f"timed out after {timeout_s:.0f} s"
        failing: list[str] = []
        if report.stat().st_size:
            for case in ET.parse(report).getroot().iter("testcase"):
                if case.find("failure") is not None or case.find("error") is not None:
                    failing.append(_node_id(copy, case.get("classname", ""), case.get("name", "")))
        return res.returncode, failing, (res.stdout + res.stderr)[-2000:]
    finally:
        report.unlink(missing_ok=True)


def plant_and_run(root: Path, copy: Path, bugs: list[PlantedBug], timeout_s: float,
                  log: bool = True) -> tuple[list[Outcome], dict[str, object]]:
    texts = {b.name: check_edit(root, b) for b in bugs}  # every edit checked before anything runs
    selections = {b.name: resolve_selection(root, b) for b in bugs}
    check_imports_from_copy(copy, "ldvrl_bench")
    check_imports_from_copy(copy, "ldvrl_runtime")

    union = list(dict.fromkeys(t for b in bugs for t in selections[b.name][0]))
    t0 = time.perf_counter()
    clean_rc, clean_failing, clean_tail = run_pytest(copy, union, timeout_s) if union else (0, [], "")
    clean = {"targets": union, "exit_code": clean_rc, "failing_tests": clean_failing,
             "seconds": round(time.perf_counter() - t0, 1)}
    if log:
        print(f"clean run of the selections: exit {clean_rc}, {len(clean_failing)} failing, "
              f"{clean['seconds']} s", file=sys.stderr)
    if clean_rc not in (0, 5):
        clean["output_tail"] = clean_tail

    outcomes: list[Outcome] = []
    for bug in bugs:
        targets, missing = selections[bug.name]
        out = Outcome(bug.name, "no-tests", selection=targets, missing_selection=missing)
        if not targets:
            outcomes.append(out)
            continue
        target_file = copy / bug.path
        original = texts[bug.name]
        t0 = time.perf_counter()
        try:
            target_file.write_text(original.replace(bug.old, bug.new, 1))
            check_imports_from_copy(copy, module_of(bug.path), must_contain=bug.new)
            rc, failing, tail = run_pytest(copy, targets, timeout_s)
        finally:
            target_file.write_text(original)
        out.seconds = round(time.perf_counter() - t0, 1)
        new_failures = [t for t in failing if t not in clean_failing]
        out.failing_tests = new_failures
        if rc == 124:
            out.status, out.detail = "error", tail
        elif new_failures:
            out.status = "caught"
        elif rc in (0, 5) or not failing:
            out.status = "survived"
        else:
            out.status, out.detail = "error", f"pytest exit {rc} with only clean-run failures\n{tail}"
        outcomes.append(out)
        if log:
            print(f"{bug.name}: {out.status} ({out.seconds} s)", file=sys.stderr)
    return outcomes, clean


# --------------------------------------------------------------------------- output
def table(outcomes: list[Outcome]) -> str:
    by_name = {b.name: b for b in BUGS}
    lines = ["| bug | as the audit words it | result | caught by | s |", "|---|---|---|---|---|"]
    for o in outcomes:
        tests = ", ".join(f"`{t}`" for t in o.failing_tests[:3])
        if len(o.failing_tests) > 3:
            tests += f" (+{len(o.failing_tests) - 3} more)"
        if o.status == "no-tests":
            tests = "no selection exists: " + ", ".join(o.missing_selection)
        lines.append(f"| `{o.name}` | {by_name[o.name].issue_text} | {o.status} | {tests or '-'} | {o.seconds} |")
    return "\n".join(lines)


DOCS = REPO / "docs" / "testing.md"
DOC_START, DOC_END = "<!-- planted:start -->", "<!-- planted:end -->"


def write_docs(outcomes: list[Outcome], when: str) -> None:
    """Rewrite docs/testing.md's planted-bug table (between its markers)."""
    text = DOCS.read_text()
    if DOC_START not in text or DOC_END not in text:
        raise PlantError(f"{DOCS} lacks the markers {DOC_START} ... {DOC_END}")
    head, _, rest = text.partition(DOC_START)
    _, _, tail = rest.partition(DOC_END)
    caught = sum(o.status == "caught" for o in outcomes)
    body = (f"{DOC_START}\nMeasured {when} (`python tools/planted_bugs.py --docs`): {caught}/{len(outcomes)} "
            f"caught.\n\n{table(outcomes)}\n{DOC_END}")
    DOCS.write_text(head + body + tail)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", action="append", default=[], metavar="NAME", help="plant only this bug (repeatable)")
    ap.add_argument("--json", action="store_true", help="print the outcomes as JSON")
    ap.add_argument("--list", action="store_true", help="list the bugs and their selections; run nothing")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per pytest run (default 600)")
    ap.add_argument("--keep", action="store_true", help="keep the temporary copy (its path is printed)")
    ap.add_argument("--docs", action="store_true", help="rewrite the planted-bug table in docs/testing.md")
    args = ap.parse_args(argv)

    names = {b.name for b in BUGS}
    unknown = [n for n in args.only if n not in names]
    if unknown:
        print(f"error: unknown bug {', '.join(map(repr, unknown))}; valid: {', '.join(sorted(names))}",
              file=sys.stderr)
        return 2
    bugs = [b for b in BUGS if not args.only or b.name in args.only]
    if args.list:
        for b in bugs:
            print(f"{b.name}: {b.path}: {b.issue_text}\n    tests: {' '.join(b.tests)}")
        return 0

    tmp = Path(tempfile.mkdtemp(prefix="ldvrl-planted-"))
    copy = tmp / "tree"
    started = time.perf_counter()
    try:
        copy_tree(REPO, copy)
        outcomes, clean = plant_and_run(REPO, copy, bugs, args.timeout, log=not args.json)
    except PlantError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        if args.keep:
            print(f"copy kept at {copy}", file=sys.stderr)
        else:
            shutil.rmtree(tmp, ignore_errors=True)
    total = round(time.perf_counter() - started, 1)
    if args.json:
        print(json.dumps({"outcomes": [asdict(o) for o in outcomes], "clean_run": clean, "seconds": total},
                         indent=2))
    else:
        print(table(outcomes))
        caught = sum(o.status == "caught" for o in outcomes)
        print(f"\n{caught}/{len(outcomes)} caught in {total} s (clean run: exit {clean['exit_code']}, "
              f"{len(clean['failing_tests'])} failing)")  # type: ignore[arg-type]
    if args.docs:
        write_docs(outcomes, time.strftime("%Y-%m-%d"))
    ok = all(o.status == "caught" for o in outcomes) and clean["exit_code"] in (0, 5)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
