"""The newcomer's timings on this machine: the README's main command before and after the thread policy, with
the default thread count and with ``OMP_NUM_THREADS=1``; a fresh venv's install; and ``train --preset tuned``'s
seconds per update and the precision it chose. Every figure is wall clock beside the load average around it
(other engineers' tests and a background study share the machine), in one result record.

    python tools/newcomer_timings.py --out docs/results/newcomer/timings.json [--before COMMIT] [--skip-install]
    python tools/newcomer_timings.py --tests --out docs/results/newcomer/tests.json   # the unit suite, timed

``--before`` is the commit before the thread policy (its tree is unpacked with ``git archive`` into a
temporary folder and run with ``PYTHONPATH``, the same venv): the "before" rows.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "runtime"))

from ldvrl_runtime.provenance import result_record, write_json_atomic  # noqa: E402

MAIN = ["evaluate", "--suite", "generalisation", "--condition", "as-trained", "--run", "weights/dqn-depth-stack.pt",
        "--policy", "servo", "--episodes", "20", "--no-progress"]


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def _shown(cmd: list[str]) -> str:
    """The command as a result file records it: no folder of this machine (the interpreter as ``python``, a
    temporary folder as ``TMP``)."""
    tmp = re.compile(r"^" + re.escape(tempfile.gettempdir()) + r"/[^/]+")
    return " ".join("python" if c == sys.executable else tmp.sub("TMP", c) for c in cmd)


#: A local folder or file URL in a log line (pip names this machine's package index in its warnings).
_LOCAL_LOCATION = re.compile(r"file://(/[^'\"\s]*)")


def _portable_line(line: str) -> str:
    """A log line as a result file keeps it: a local file URL reduced to its last part, the temp folder as TMP."""
    line = _LOCAL_LOCATION.sub(lambda m: "file://.../" + m.group(1).rstrip("/").rsplit("/", 1)[-1] + "/", line)
    return re.sub(re.escape(tempfile.gettempdir()) + r"/[^/\s]+", "TMP", line)


def _timed(cmd: list[str], env: dict[str, str], cwd: Path, log: Path) -> dict[str, Any]:
    before = _load()
    t0 = time.perf_counter()
    with open(log, "w") as f:
        res = subprocess.run(cmd, cwd=cwd, env=env, stdout=f, stderr=subprocess.STDOUT, check=False)
    wall = time.perf_counter() - t0
    return {"command": _shown(cmd), "rc": res.returncode, "wall_s": round(wall, 1), "load_before": before,
            "load_after": _load(), "log_tail": [_portable_line(x) for x in log.read_text().strip().splitlines()[-3:]]}


def _time_tests(out: Path, extra: list[str]) -> None:
    """The unit suite as the README runs it: how many tests, how long, under what load."""
    import re

    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *extra]
    log = Path(tempfile.mkdtemp(prefix="newcomer-tests-")) / "pytest.log"
    row = _timed(cmd, {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}, ROOT, log)
    tail = log.read_text().strip().splitlines()[-1]
    counts = {k: int(n) for n, k in re.findall(r"(\d+) (passed|failed|skipped|errors?|xfailed|deselected)", tail)}
    row.update(counts=counts, tests=sum(v for k, v in counts.items() if k != "deselected"), summary=tail)
    write_json_atomic(out, result_record("newcomer-tests", row, config={
        "command": " ".join(["python", "tools/newcomer_timings.py", *sys.argv[1:]]), "pytest": " ".join(cmd[1:])}))
    print(json.dumps(row, indent=2))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--before", default=None, help="commit of the 'before' rows")
    ap.add_argument("--skip-install", action="store_true")
    ap.add_argument("--train-episodes", type=int, default=20)
    ap.add_argument("--tests", action="store_true", help="time the full unit suite (count and wall clock) instead")
    ap.add_argument("--pytest-arg", action="append", default=[], help="an extra pytest argument (repeatable)")
    a = ap.parse_args()
    if a.tests:
        _time_tests(a.out, a.pytest_arg)
        return
    work = Path(tempfile.mkdtemp(prefix="newcomer-"))
    bench = [sys.executable, "-m", "ldvrl_bench.cli"]
    base_env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "PYTHONPATH")}
    rows: dict[str, Any] = {}
    trees = {"after": ROOT}
    if a.before:
        before = work / "before"
        before.mkdir()
        archive = subprocess.run(["git", "archive", a.before], cwd=ROOT, capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(before)], input=archive, check=True)
        for name in ("weights", "datasets"):  # shipped files (git-lfs-free here) from the checkout
            if not (before / name).exists():
                shutil.copytree(ROOT / name, before / name)
        trees["before"] = before
    for label, tree in trees.items():
        env = dict(base_env, PYTHONPATH=f"{tree}{os.pathsep}{tree / 'runtime'}")
        for threads_label, extra in (("default threads", {}), ("OMP_NUM_THREADS=1", {"OMP_NUM_THREADS": "1"})):
            key = f"main command, {label}, {threads_label}"
            print(f"timing: {key}", flush=True)
            rows[key] = _timed(bench + MAIN, dict(env, **extra), tree, work / f"{label}-{len(rows)}.log")
    if not a.skip_install:
        venv = work / "fresh-venv"
        print("timing: fresh venv install", flush=True)
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        rows["fresh venv: pip install -e .[all]"] = _timed(
            [str(venv / "bin" / "pip"), "install", "-q", "-e", ".[all]"], base_env, ROOT, work / "install.log")
        print("timing: main command in the fresh venv", flush=True)
        rows["main command, fresh venv"] = _timed([str(venv / "bin" / "ldvrl-bench"), *MAIN], base_env, ROOT,
                                                  work / "fresh-main.log")
    run_dir = work / "tuned"
    print("timing: train --preset tuned", flush=True)
    rows["train --preset tuned"] = _timed(bench + ["train", "--preset", "tuned", "--episodes",
                                                   str(a.train_episodes), "--out", str(run_dir), "--no-progress"],
                                          base_env, ROOT, work / "train.log")
    summary = json.loads((run_dir / "summary.json").read_text())["results"]
    agent = json.loads((run_dir / "config.json").read_text())["config"]["agent"]
    rows["train --preset tuned"].update(
        precision_chosen=agent["precision"], update_ms_per_train_step=round(summary["update_ms_per_train_step"], 1),
        env_ms_per_step=round(summary["env_ms_per_step"], 2))
    write_json_atomic(a.out, result_record("newcomer-timings", rows, config={
        "command": " ".join(["python", "tools/newcomer_timings.py", *sys.argv[1:]]), "before": a.before,
        "main": " ".join(["ldvrl-bench", *MAIN])}))
    print(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
