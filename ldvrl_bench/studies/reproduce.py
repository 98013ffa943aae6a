"""``ldvrl-bench reproduce``: the paper's section 5 as one resumable job, each item an ``ldvrl-bench`` command
whose result file the report reads, with the paper's number or claim beside ours.

Items (:func:`items`), in order: Fig. 12 (model sizes), Fig. 1 (one decision per pipeline), Figs. 13-14
(detection time; depth vs RGB), the success rates the paper lacks (the shipped model against the servo and
random baselines, 95% CIs), the YOLO detector in the loop, Table 2 (the centre-band sweep, a study), Figs.
8-11 (DQN vs DDPG learning, a study, and its curves), and the depth/RGB and stack/LSTM learning comparison (a
study). Each runs as a subprocess (``python -m ldvrl_bench.cli ...``: exactly the command the report prints),
one after another: the timing items must not share the CPU with anything, so the parallelism is inside the
studies (their trials run on the executor: a local Ray instance, or a cluster with ``address``).

A finished item (``items/NAME/item.json`` with the same command) is kept, so a killed ``reproduce`` continues
where it stopped; a study item resumes its own trials. ``--budget quick`` reuses the shipped weights, times
the pipelines briefly and runs each study at its ``quick`` budget (one seed, a few episodes: the pipeline end
to end, not a result); ``--budget full`` is the real reproduction (hours to days on 2 cores: see
docs/studies.md for what a cluster changes).
"""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ldvrl_bench.studies.report import markdown_to_html
from ldvrl_bench.studies.store import study_lock
from ldvrl_runtime.fileio import write_json_atomic, write_text_atomic
from ldvrl_runtime.paths import shipped_file
from ldvrl_runtime.provenance import machine_info, result_record, versions

BUDGETS = ("quick", "full")
ITEM_FILE = "item.json"


@dataclass(frozen=True)
class Item:
    """One reproduced figure or table: the commands that make it, and how its numbers are read back."""

    name: str
    title: str
    paper: str
    """what the paper reports (its number or claim, with the figure or table it comes from)"""
    commands: tuple[tuple[str, ...], ...]
    """``ldvrl-bench`` argument lists, run in order"""
    read: Callable[[Path], list[str]]
    """the item's folder -> lines of "ours" for the report"""
    figures: tuple[str, ...] = ()
    """PNG files (relative to the item's folder) the report embeds"""
    stdout_file: str | None = None
    """write the last command's standard output here (for commands that print their result as JSON)"""


def _json(path: Path, key: str = "results") -> Any:
    return json.loads(path.read_text(encoding="utf-8"))[key]


def _read_models(d: Path) -> list[str]:
    rows = _json(d / "models.json")
    return [f"{r['algo'].upper()}: {r['total_parameters']:,} parameters over {len(r['networks'])} network(s) "
            f"({r['size_mb']:.2f} MB)" for r in rows]


def _read_pipeline(d: Path) -> list[str]:
    res = _json(d / "pipeline.json")
    rows = [p for p in res["pipelines"] if p.get("p50_ms") is not None and p["backend"] == "ort"]
    best: dict[str, dict[str, Any]] = {}
    for p in rows:
        if p["name"] not in best or p["p50_ms"] < best[p["name"]]["p50_ms"]:
            best[p["name"]] = p
    out = [f"{name}: {p['p50_ms']:.2f} ms p50, {p['p99_ms']:.2f} ms p99 ({p['label']})" for name, p in best.items()]
    ratios = res.get("ratios", {})
    for key in ("conventional/proposed (ort, det ort)", "proposed-lstm/proposed infer (ort)"):
        if key in ratios:
            out.append(f"{key}: x{ratios[key]:.2f}")
    return out


def _read_detect(d: Path) -> list[str]:
    res = _json(d / "compare.json")
    out = []
    for r in res["rows"]:
        if r.get("figure") in ("fig13", "fig14") and r.get("p50_ms") is not None:
            out.append(f"{r['figure']} {r['label']}: {r['p50_ms']:.3f} ms p50")
    ratios = res.get("ratios", {})
    for key in ("tiny_over_seg_ort", "yolov4_rgb_over_depth_ort"):
        if key in ratios:
            out.append(f"{key}: x{ratios[key]:.2f}")
    return out


def _suite_lines(path: Path, label_of: Callable[[str], str] = lambda s: s) -> list[str]:
    res = _json(path)
    out = []
    for c in res["cells"]:
        s = c["summary"]
        lo, hi = s["success_rate_ci95"]
        out.append(f"{label_of(c['policy'])} / {c['condition']} ({res['split']}, {s['episodes']} episodes): success "
                   f"{s['success_rate']:.2f} [{lo:.2f}, {hi:.2f}], mean length {s['mean_length']:.1f}, collisions "
                   f"{s['collision_rate']:.2f}")
    return out


def _read_success(d: Path) -> list[str]:
    return _suite_lines(d / "shipped-servo" / "suite.json", lambda s: Path(s).name) + \
        _suite_lines(d / "random" / "suite.json")


def _read_yolo(d: Path) -> list[str]:
    out = []
    for name, label in (("seg", "segmentation-mask box"), ("yolo", "YOLOv4-tiny (RGB) box")):
        s = _json(d / f"{name}.json")["pooled"]
        lo, hi = s["success_rate_ci95"]
        out.append(f"the shipped model with the {label}, its training distribution, {s['episodes']} episodes: success "
                   f"{s['success_rate']:.2f} [{lo:.2f}, {hi:.2f}], mean length {s['mean_length']:.1f}")
    return out


def _read_study(d: Path) -> list[str]:
    table = d / "table.csv"
    out = []
    if table.is_file():
        lines = table.read_text(encoding="utf-8").splitlines()
        head = lines[0].split(",")
        for line in lines[1:]:
            row = dict(zip(head, line.split(","), strict=False))
            paper = f", paper {row['paper']}" if row.get("paper") else ""
            out.append(f"{row['candidate']} ({row['seeds']} seed(s)): training mean length "
                       f"{float(row['training_mean_length']):.1f}, validation success "
                       f"{float(row['validation_success']):.2f}{paper}" if row["training_mean_length"] else
                       f"{row['candidate']}: validation success {float(row['validation_success']):.2f}")
    test = d / "test.json"
    if test.is_file():
        t = _json(test)
        lo, hi = t["summary"]["success_rate_ci95"]
        out.append(f"chosen: {t['candidate']}; read once on {t['split']}: success {t['summary']['success_rate']:.2f} "
                   f"[{lo:.2f}, {hi:.2f}]")
    return out


def _read_curves(d: Path) -> list[str]:
    summary = d / "curves" / "curves_summary.md"
    if not summary.is_file():
        return []
    return [ln for ln in summary.read_text(encoding="utf-8").splitlines() if ln.startswith("|")]


def items(budget: str, executor: str, address: str | None) -> list[Item]:
    """The reproduction's items at ``budget``, their studies run on ``executor`` (and ``address``)."""
    if budget not in BUDGETS:
        raise ValueError(f"--budget {budget!r}: choose one of {', '.join(BUDGETS)}")
    quick = budget == "quick"
    study_opts = ["--executor", executor] + (["--address", address] if address else []) + \
        (["--budget", "quick"] if quick else [])
    # quick: the three pipelines of Fig. 1 and the LSTM variant on ONNX Runtime only, briefly
    timing = ["--min-time", "0.3", "--rounds", "2", "--pipelines", "proposed,alternative,conventional,proposed-lstm",
              "--backends", "ort", "--detector-backends", "ort"] if quick else []
    episodes = ["--episodes", "20"] if quick else ["--episodes", "50"]
    conditions = ["--condition", "as-trained"] if quick else []
    shipped = str(shipped_file("dqn-depth-stack.pt"))
    out: list[Item] = [
        Item("fig12", "Fig. 12: model size per algorithm",
             "DQN has the fewest parameters: one network (plus its target) against DDPG's and TD3's two and SAC's "
             "three, with the same network architecture",
             (("models", "--json"),), _read_models, stdout_file="models.json"),
        Item("fig1", "Fig. 1: one decision per pipeline",
             "the proposed framework (DQN, depth, segmentation box, frame stack) has the smallest inference time; "
             "the frame stack instead of an LSTM cuts it by about 50%",
             (("bench", "pipeline", "--threads", "1", "--out", "{dir}", "--force", *timing),), _read_pipeline,
             ("pipeline.png",)),
        Item("fig13-14", "Figs. 13-14: detection time; depth vs RGB",
             "the segmentation-map box is the fastest detector (against YOLOv4-tiny and YOLOv4); YOLOv4 on depth "
             "is faster than on RGB (a third of the pixels)",
             (("bench", "detect", "--compare", "--out", "{dir}", "--force",
               *(["--min-time", "0.2", "--min-runs", "10", "--max-runs", "100", "--sizes", "128x96"] if quick
                 else [])),), _read_detect, ("fig13.png", "fig14.png")),
        Item("success", "Success rates against the baselines (the paper reports none)",
             "no success rate; the paper's task is achieved when the target is held in view for 50 consecutive "
             "steps",
             (("evaluate", "--suite", "generalisation", *conditions, "--run", shipped, "--policy", "servo",
               "--split", "test2", *episodes, "--out", "{dir}/shipped-servo", "--no-progress"),
              ("evaluate", "--suite", "generalisation", *conditions, "--policy", "random", "--split", "test2",
               *episodes, "--out", "{dir}/random", "--no-progress")), _read_success,
             ("shipped-servo/suite.png",)),
        Item("yolo-loop", "The YOLO framework in the loop (the paper's alternative, never flown there)",
             "YOLOv4-tiny is the detector for a UAV without a segmentation camera; the paper times it, it does "
             "not fly with it",
             tuple(("evaluate", "--run", shipped, *det, "--episodes", "10" if quick else "50", "--seeds", "0",
                    "--out", f"{{dir}}/{name}.json", "--no-progress")
                   for name, det in (("seg", ()), ("yolo", ("--detector", "yolov4-tiny", "--detector-input", "rgb")))),
             _read_yolo),
        Item("table2", "Table 2: the centre-band threshold 25%-60%",
             "50% is best: mean episode length 34.50 steps (25%: 21.25, 30%: 24.73, 35%: 25.32, 40%: 28.91, "
             "45%: 27.28, 55%: 32.13, 60%: 28.91)",
             (("study", "run", "table2", "--out", "{dir}", *study_opts),), _read_study, ("figure.png",)),
        Item("fig8-11", "Figs. 8-11: DQN vs DDPG learning curves",
             "DQN converges (episode length plateaus at the 50-step success after ~225-300 epochs, return ~35-37); "
             "DDPG stays unstable and does not converge",
             (("study", "run", "dqn-vs-ddpg", "--out", "{dir}", *study_opts),
              ("plot", "{dir}/trials/*/run", "--out", "{dir}/curves")), lambda d: _read_study(d) + _read_curves(d),
             ("curves/episode_length.png", "figure.png")),
        Item("input-encoder", "Depth vs RGB, frame stack vs LSTM: how they learn",
             "depth frames and a frame stack are chosen to cut computation (Figs. 1, 14); the paper does not "
             "compare how they learn",
             (("study", "run", "input-encoder", "--out", "{dir}", *study_opts),), _read_study, ("figure.png",)),
    ]
    return out


def _command(argv: tuple[str, ...], d: Path) -> list[str]:
    return [a.replace("{dir}", str(d)) for a in argv]


def run_item(item: Item, d: Path, log: Any) -> dict[str, Any]:
    """Run an item's commands (each ``python -m ldvrl_bench.cli ARGV``); the item's record."""
    d.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    for argv in item.commands:
        cmd = _command(argv, d)  # `plot` expands its own run patterns
        proc = subprocess.run([sys.executable, "-m", "ldvrl_bench.cli", *cmd], capture_output=True, text=True,
                              check=False)
        if proc.returncode != 0:
            last = (proc.stderr.strip().splitlines() or ["(no message)"])[-1]
            raise RuntimeError(f"{item.name}: `ldvrl-bench {shlex.join(cmd)}` exited {proc.returncode}: {last}")
        if item.stdout_file is not None:
            write_text_atomic(d / item.stdout_file, proc.stdout)
    return {"name": item.name, "commands": [shlex.join(["ldvrl-bench", *_command(a, d)]) for a in item.commands],
            "seconds": time.perf_counter() - t0}


def reproduce(out: Path, *, budget: str = "quick", executor: str = "ray", address: str | None = None,
              only: tuple[str, ...] = (), log: Any = None) -> Path:
    """Run (or continue) the reproduction into ``out``; writes ``out/report.md`` and ``out/report.html``."""
    stream = sys.stderr if log is None else log
    all_items = items(budget, executor, address)
    unknown = sorted(set(only) - {i.name for i in all_items})
    if unknown:
        raise ValueError(f"--only {unknown[0]!r} is not an item: choose from {[i.name for i in all_items]}")
    with study_lock(out):
        record = out / "reproduce.json"
        if record.is_file():
            have = json.loads(record.read_text(encoding="utf-8"))["config"]
            if have.get("budget") != budget:
                raise ValueError(f"{out} holds a reproduction at --budget {have.get('budget')}: rerun it with that "
                                 f"budget, or choose another --out")
        else:
            write_json_atomic(record, result_record("reproduce", {"status": "started"},
                                                    config={"budget": budget, "executor": executor}))
        selected = [i for i in all_items if not only or i.name in only]
        t_all = time.perf_counter()
        for k, item in enumerate(selected, start=1):
            d = out / "items" / item.name
            done = d / ITEM_FILE
            commands = [shlex.join(["ldvrl-bench", *_command(a, d)]) for a in item.commands]
            if done.is_file() and json.loads(done.read_text(encoding="utf-8"))["results"]["commands"] == commands:
                if stream:
                    print(f"[{k}/{len(selected)}] {item.name}: done before, kept", file=stream, flush=True)
                continue
            if stream:
                print(f"[{k}/{len(selected)}] {item.name}: {item.title} ...", file=stream, flush=True)
            rec = run_item(item, d, stream)
            write_json_atomic(done, result_record("reproduce-item", rec, config={"budget": budget}))
            if stream:
                print(f"[{k}/{len(selected)}] {item.name}: done in {rec['seconds']:.0f} s "
                      f"({time.perf_counter() - t_all:.0f} s in)", file=stream, flush=True)
        write_report(out, all_items, budget)
    return out / "report.md"


def write_report(out: Path, all_items: list[Item], budget: str) -> None:
    """report.md and report.html (per item the paper's claim, ours, the command and the result files) and
    summary.json (every finished item's commands and seconds, their total, the looks per test split)."""
    m, v = machine_info(), versions()
    lines = ["# Reproduction of Nguyen et al. (2023), section 5", "",
             f"Budget `{budget}`. Machine: {m.get('cpu_model')} ({m.get('usable_cpus')} usable cores), "
             f"{m.get('system')}; "
             f"python {m.get('python')}, torch {v.get('torch')}, onnxruntime {v.get('onnxruntime')}, pybullet "
             f"{v.get('pybullet')}. Rerun everything (finished items are kept): `ldvrl-bench reproduce --budget "
             f"{budget} --out {out}`; one item: add `--only NAME`.", ""]
    if budget == "quick":
        lines += ["**Quick budget**: the shipped weights, brief timings and one-seed studies of a few episodes. The "
                  "study rows show the pipeline working, not results; `--budget full` is the reproduction.", ""]
    images: list[tuple[str, bytes]] = []
    looks: dict[str, int] = {}
    for item in all_items:
        d = out / "items" / item.name
        done = d / ITEM_FILE
        lines += [f"## {item.title} (`{item.name}`)", "", f"- **Paper**: {item.paper}."]
        if not done.is_file():
            lines += ["- **Ours**: not run yet.", ""]
            continue
        rec = json.loads(done.read_text(encoding="utf-8"))["results"]
        try:
            ours = item.read(d)
        except (OSError, KeyError, ValueError) as e:
            ours = [f"(its result file could not be read: {e})"]
        lines.append("- **Ours**:" + ("" if ours else " (no numbers)"))
        lines += [f"  - {o}" for o in ours]
        lines.append("- **Command**: " + "; ".join(f"`{c}`" for c in rec["commands"]) + f" ({rec['seconds']:.0f} s)")
        lines.append(f"- **Files**: `{d}`")
        lines.append("")
        for f in item.figures:
            p = d / f
            if p.is_file():
                images.append((f"{item.name}: {f}", p.read_bytes()))
        ledger = d / "ledger.jsonl"
        if ledger.is_file():
            for line in ledger.read_text(encoding="utf-8").splitlines():
                if line.strip():
                    split = json.loads(line)["split"]
                    looks[split] = looks.get(split, 0) + 1
    reads = {"success": "test2"}
    for name, split in reads.items():
        if (out / "items" / name / ITEM_FILE).is_file():
            looks[split] = looks.get(split, 0) + 1
    lines += ["## Looks per test split in this reproduction", "",
              "| split | reads here | candidates |", "|---|---|---|"]
    for split, n in sorted(looks.items()):
        who = "the shipped model (its confirmation split)" if split == "test2" else "the study's chosen candidate"
        lines.append(f"| {split} | {n} | {who} |")
    lines.append("")
    md = "\n".join(lines) + "\n"
    summary = {}
    for item in all_items:
        done = out / "items" / item.name / ITEM_FILE
        if done.is_file():
            rec = json.loads(done.read_text(encoding="utf-8"))["results"]
            summary[item.name] = {"seconds": rec["seconds"], "commands": rec["commands"]}
    write_json_atomic(out / "summary.json", result_record("reproduce-summary", {
        "items": summary, "total_seconds": sum(v["seconds"] for v in summary.values()), "looks": looks},
        config={"budget": budget}))
    write_text_atomic(out / "report.md", md)
    write_text_atomic(out / "report.html", markdown_to_html(md, images, "Reproduction"))
