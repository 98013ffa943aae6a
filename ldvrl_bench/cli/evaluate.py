"""`ldvrl-bench evaluate`: greedy evaluation of trained runs, or of a baseline, on held-out seeds; ``--suite``
flies them through the generalisation suite's conditions (``agents/suite.py``, docs/generalisation.md);
``--detector`` replaces the env's segmentation box with a runtime detector's (``sim.wrappers.DetectorBox``,
docs/detectors.md "Closed loop with YOLO") and adds the detector's statistics to the result."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.table import Table

from ldvrl_bench.cli.options import plural, threads_option, use_threads
from ldvrl_runtime.configs import check_threads
from ldvrl_runtime.errors import CommandFailure, Interrupted, interruptible
from ldvrl_runtime.fileio import check_new_file, output_lock
from ldvrl_runtime.seeds import parse_seeds
from ldvrl_runtime.stats import MAX_N_BOOT

#: Requests with more episodes than this in total say how many they will run before starting.
ANNOUNCE_EPISODES = 1_000


def evaluate(
    run: list[Path] = typer.Option([], "--run", help="Run dir with a model.pt, or a .pt model file (repeatable)."),
    policy: str | None = typer.Option(None, help="Evaluate a baseline instead: random or servo."),
    episodes: int | None = typer.Option(None, min=1, help="Episodes per (run or baseline, seed) [default 20; "
                                         "with --suite, the suite's, e.g. 50]."),
    seeds: str = typer.Option("0", help="Held-out evaluation seeds, e.g. 0,1,2 or 0-2."),
    env: str = typer.Option("uav", help="Env for baselines: uav, toy or a Gymnasium id (runs use their own)."),
    as_json: bool = typer.Option(False, "--json", help="Print the results as JSON."),
    out: Path | None = typer.Option(None, help="Also write the result record (with every episode) here; with "
                                     "--suite, a folder for suite.md/.csv/.png/.json (rerun to resume)."),
    env_set: list[str] = typer.Option([], "--env-set", help="Env config field, KEY=VALUE (repeatable), set on top "
                                      "of each run's own env config and of the baseline's."),
    suite: str | None = typer.Option(None, help="Fly a named suite of conditions: generalisation or smoke."),
    split: str = typer.Option("test", help="With --suite: the seed set, test / test2 (report; test2 confirms once "
                                             "what test reported) or validation / validation2 / validation3 / "
                                             "validation4 (select; each next one for a choice the ones before have "
                                             "already informed)."),
    condition: list[str] = typer.Option([], "--condition", help="With --suite: fly only this condition "
                                        "(repeatable, e.g. as-trained; default: all of the suite's)."),
    n_boot: int = typer.Option(10_000, min=100, max=MAX_N_BOOT, help="Bootstrap resamples for the 95% CIs."),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out file (not with --suite: its "
                               "folder is resumed)."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
    threads: int = threads_option(),
    detector: str | None = typer.Option(None, help="Fly a runtime detector's box instead of the env's segmentation "
                                        "box: seg, yolov4-tiny or yolov4 (the shipped trained model when there is "
                                        "one). Outcomes stay judged on the true target.", rich_help_panel="Detector"),
    detector_input: str | None = typer.Option(None, help="Frames the YOLO reads: rgb or depth [default: the "
                                              "policy's].", rich_help_panel="Detector"),
    detector_backend: str | None = typer.Option(None, help="YOLO backend: ort or opencv [default: ort].",
                                                rich_help_panel="Detector"),
    detector_onnx: Path | None = typer.Option(None, help="YOLO ONNX model to run (backend ort).",
                                              rich_help_panel="Detector"),
    detector_cfg: Path | None = typer.Option(None, help="Darknet cfg of --detector-weights (backend opencv).",
                                             rich_help_panel="Detector"),
    detector_weights: Path | None = typer.Option(None, help="Darknet .weights to run (backend opencv).",
                                                 rich_help_panel="Detector"),
    detector_seed: int | None = typer.Option(None, min=0, help="Run the seeded UNTRAINED YOLO of this seed even "
                                             "when a trained one is shipped (timing only).",
                                             rich_help_panel="Detector"),
    detector_threads: int = typer.Option(1, min=1, help="Detector threads (ORT intra-op / OpenCV).",
                                         rich_help_panel="Detector"),
    executor: str = typer.Option("serial", help="With --suite and --out: serial (cells one after another) or ray "
                                                "(one Ray task per condition, 1 CPU each: a local instance, or "
                                                "$RAY_ADDRESS)."),
) -> None:
    """Success rate, mean length and return, collisions, target losses, each with a 95% bootstrap CI."""
    from ldvrl_bench.evaluation.evaluate import evaluate as run_eval
    from ldvrl_bench.evaluation.evaluate import summarize
    from ldvrl_bench.runs.config import parse_assignments
    from ldvrl_runtime.provenance import result_record, write_json_atomic

    threads = use_threads(threads)
    overrides = parse_assignments(env_set, "--env-set")
    detector_threads = check_threads(detector_threads, "--detector-threads")
    det_options = _detector_options(detector, detector_input, detector_backend, detector_onnx, detector_cfg,
                                    detector_weights, detector_seed, detector_threads)
    if suite is not None:
        if detector is not None:
            raise ValueError("--detector does not apply with --suite: a suite condition names its own wrappers")
        if force:
            raise ValueError("--force does not apply with --suite: its --out folder is resumed, never replaced")
        _run_suite(suite, run, policy, episodes, seeds, split, env, overrides, out, n_boot, as_json,
                   condition or None, threads=threads, progress=progress, executor=executor)
        return
    if executor != "serial":
        raise ValueError("--executor only applies with --suite (its cells run as tasks)")
    if condition:
        raise ValueError("--condition only applies with --suite")
    if split != "test":
        raise ValueError("--split only applies with --suite")
    episodes = episodes or 20
    seed_list = parse_seeds(seeds)
    total = (len(run) + (1 if policy else 0)) * episodes * len(seed_list)
    if total > ANNOUNCE_EPISODES:
        typer.echo(f"evaluate: running {plural(total, 'episode')} ({episodes} per source and seed, "
                   f"{plural(len(seed_list), 'seed')}); Ctrl-C to stop", err=True)
    if out is not None:
        check_new_file(out, force=force)
    collected: list[Any] = []
    wrappers: tuple[tuple[str, dict[str, Any]], ...] = ()
    if detector is not None:
        wrappers = (("detector_box", {"detector": detector, "on_episode": collected.append, **det_options}),)
    config: dict[str, Any] = {"runs": [str(r) for r in run], "policy": policy, "episodes": episodes, "seeds": seed_list,
              "env": env, "n_boot": n_boot, "env_overrides": overrides, "threads": threads}
    if detector is not None:
        config["detector"] = {"name": detector, **dict(det_options)}
    finished: list[dict[str, Any]] = []
    with interruptible(), output_lock(out) if out is not None else contextlib.nullcontext():
        try:
            res = run_eval([str(r) for r in run], policy, episodes=episodes, seeds=seed_list, env=env,
                           n_boot=n_boot, progress=progress and not as_json, env_overrides=overrides,
                           wrappers=wrappers, on_episode=finished.append)
        except Interrupted as exc:
            if out is not None:
                write_json_atomic(out, result_record("evaluate", {
                    "interrupted": True, "reason": exc.reason, "episodes": finished,
                    "pooled": summarize(finished, n_boot=n_boot) if finished else None}, config=config,
                    seed=seed_list[0]))
            raise exc.with_message(f"{len(finished)} finished episode(s) " + (
                f"written to {out} (interrupted: true)" if out is not None else "not written (no --out)")) from None
        _report(res, config, collected, detector, out, as_json, seed_list, policy)


def _report(res: dict[str, Any], config: dict[str, Any], collected: list[Any], detector: str | None,
            out: Path | None, as_json: bool, seed_list: list[int], policy: str | None) -> None:
    """The finished evaluation: the detector's statistics, the record, the tables."""
    from ldvrl_bench.evaluation.evaluate import METRICS
    from ldvrl_runtime.provenance import result_record, write_json_atomic

    if detector is not None:
        _attach_detector_stats(res, collected)
        config["detector"]["model"] = res["pooled"]["detector"]["model"]
        typer.echo(f"detector: {res['pooled']['detector']['model']}", err=True)
    record = result_record("evaluate", res, config=config, seed=seed_list[0])
    if out is not None:
        write_json_atomic(out, record)
    if as_json:
        flat = {**res["pooled"], "per_source": res["per_source"], "config": config,
                "machine": record["machine"], "versions": record["versions"]}
        typer.echo(json.dumps(flat, indent=2))
        return
    pooled = res["pooled"]
    t = Table(title=f"evaluation: {', '.join(config['runs']) or policy} ({plural(pooled['episodes'], 'episode')})")
    t.add_column("metric")
    t.add_column("mean", justify="right")
    t.add_column("95% CI", justify="right")
    for m in METRICS:
        lo, hi = pooled[f"{m}_ci95"]
        t.add_row(m, f"{pooled[m]:.3f}", f"[{lo:.3f}, {hi:.3f}]")
    Console().print(t)
    if detector is not None:
        d = pooled["detector"]
        td = Table(title=f"detector: {d['model']}")
        td.add_column("statistic")
        td.add_column("value", justify="right")
        for key, label in (("miss_rate", "missed (true box, no detection)"),
                           ("false_box_rate", "false boxes (detection, no true box)"),
                           ("iou_mean", "IoU with the true box, mean"), ("iou_p10", "IoU, 10th percentile"),
                           ("detect_ms_p50", "detect ms p50"), ("detect_ms_p99", "detect ms p99")):
            v = d[key]
            td.add_row(label, "n/a" if v is None else f"{v:.3f}")
        Console().print(td)
    if len(res["per_source"]) > 1:
        ts = Table(title="per run")
        for col in ("source", "success_rate", "mean_length", "mean_return"):
            ts.add_column(col)
        for s in res["per_source"]:
            ts.add_row(s["source"], *(f"{s['summary'][k]:.3f}" for k in ("success_rate", "mean_length",
                                                                          "mean_return")))
        Console().print(ts)


def _detector_options(detector: str | None, input_kind: str | None, backend: str | None, onnx: Path | None,
                      cfg: Path | None, weights: Path | None, seed: int | None, threads: int) -> dict[str, Any]:
    """The ``DetectorBox`` options of the ``--detector-*`` flags, checked before any episode runs."""
    given = {"--detector-input": input_kind, "--detector-backend": backend, "--detector-onnx": onnx,
             "--detector-cfg": cfg, "--detector-weights": weights, "--detector-seed": seed}
    if detector is None:
        used = [k for k, v in given.items() if v is not None]
        if used:
            raise ValueError(f"{', '.join(used)} need(s) --detector")
        return {}
    from ldvrl_runtime.detectors.registry import DetectorOptions, get_detector

    entry = get_detector(detector)  # an unknown name lists the registered ones
    opts: dict[str, Any] = {"threads": threads}
    if input_kind is not None:
        entry.frame_kind(DetectorOptions(input_kind=input_kind))  # rgb or depth (seg reads its mask anyway)
        opts["input_kind"] = input_kind
    if backend is not None:
        entry.backend(DetectorOptions(backend=backend))
        opts["backend"] = backend
    for key, path in (("onnx", onnx), ("cfg", cfg), ("weights", weights)):
        if path is not None:
            if not path.is_file():
                raise ValueError(f"--detector-{key} {path} does not exist")
            opts[key] = str(path)
    if seed is not None:
        opts["seed"] = seed
    return opts


def _attach_detector_stats(res: dict[str, Any], collected: list[Any]) -> None:
    """Each episode's ``DetectorStats`` into its record, pooled ones into each source's and the pooled summary."""
    from ldvrl_bench.sim.wrappers import pool_detector_stats

    records = res["episodes"]
    if len(collected) != len(records) or any(s.env_seed != r["env_seed"] for s, r in zip(collected, records,
                                                                                        strict=False)):
        raise RuntimeError(f"detector statistics of {len(collected)} episodes do not line up with the "
                           f"{len(records)} episode records")
    model = collected[0].detector if collected else None
    for s, r in zip(collected, records, strict=True):
        r["detector"] = s.summary()
    for src in res["per_source"]:
        mine = [s for s, r in zip(collected, records, strict=True) if r["source"] == src["source"]]
        src["summary"]["detector"] = {"model": model, **pool_detector_stats(mine)}
    res["pooled"]["detector"] = {"model": model, **pool_detector_stats(collected)}


def _run_suite(suite: str, run: list[Path], policy: str | None, episodes: int | None, seeds: str, split: str,
               env: str, overrides: dict[str, Any], out: Path | None, n_boot: int, as_json: bool,
               only: list[str] | None = None, *, threads: int = 1, progress: bool = True,
               executor: str = "serial") -> None:
    """``evaluate --suite``: every run and the baseline in every condition; the table, CSV and heat map."""
    from ldvrl_bench.evaluation.evaluate import POLICIES
    from ldvrl_bench.evaluation.suite import SEED_SETS, run_suite, suite_conditions, suite_markdown, write_report
    from ldvrl_bench.runs.config import apply_env_overrides
    from ldvrl_bench.runs.rundir import model_file_of
    from ldvrl_runtime.provenance import result_record, write_json_atomic

    conditions, default_episodes = suite_conditions(suite)
    if only is not None:
        from ldvrl_bench.evaluation.suite import CONDITIONS

        unknown = [c for c in only if c not in CONDITIONS]
        if unknown:
            raise ValueError(f"--condition {unknown[0]!r} is no suite condition; choose from {', '.join(CONDITIONS)}")
        conditions = [CONDITIONS[c] for c in only]
    if seeds != "0":
        raise ValueError(f"--seeds does not apply with --suite: its seeds are the --split sets {SEED_SETS}")
    if split not in SEED_SETS:
        raise ValueError(f"--split must be one of {sorted(SEED_SETS)}, got {split!r}")
    if policy is not None and policy not in POLICIES:
        raise ValueError(f"--policy must be one of {POLICIES}, got {policy!r}")
    for r in run:
        model_file_of(r)  # a missing model fails now, not after an hour of other cells
    apply_env_overrides(env, {}, overrides)
    if executor not in ("serial", "ray"):
        raise ValueError(f"--executor {executor!r}: choose one of serial, ray")
    if executor == "ray" and out is None:
        raise ValueError("--executor ray needs --out: the conditions' tasks write their cells there")
    if out is not None:
        if out.exists() and not out.is_dir():
            raise ValueError(f"--out {out} is a file: with --suite it names a folder for the suite's files")
        if out.is_dir() and any(out.iterdir()) and not ((out / "cells").is_dir()
                                                        or (out / "interrupted.json").is_file()):
            raise ValueError(f"--out {out} is a non-empty folder that holds no suite cells: choose a new folder")
    n_ep = episodes or default_episodes
    n_cells = (len(run) + (1 if policy else 0)) * len(conditions)
    typer.echo(f"evaluate --suite {suite}: {plural(n_cells, 'cell')} x {plural(n_ep, 'episode')} ({split} seeds "
               f"{list(SEED_SETS[split])}); Ctrl-C to stop{', rerun to resume' if out else ''}", err=True)
    config: dict[str, Any] = {"suite": suite, "runs": [str(r) for r in run], "policy": policy, "episodes": n_ep,
                              "split": split, "seeds": list(SEED_SETS[split]), "env": env,
                              "env_overrides": overrides, "n_boot": n_boot, "conditions": only, "threads": threads}
    in_flight: list[dict[str, Any]] = []

    def on_episode(rec: dict[str, Any]) -> None:
        if in_flight and (in_flight[-1]["source"], in_flight[-1]["condition"]) != (rec["source"], rec["condition"]):
            in_flight.clear()  # the cell before is finished and kept in cells/
        in_flight.append(rec)

    with interruptible(), output_lock(out) if out is not None else contextlib.nullcontext():
        if executor == "ray" and out is not None:  # each condition a task; the run below then finds every cell
            _cells_on_ray(suite, [str(r) for r in run], [policy] if policy else [], n_ep, split, env, overrides,
                          n_boot, out, [c.name for c in conditions], threads)
        try:
            res = run_suite(suite, runs=[str(r) for r in run], policies=[policy] if policy else [], episodes=n_ep,
                            split=split, env=env, env_overrides=overrides, n_boot=n_boot,
                            out_dir=out, log=None, conditions=only, on_episode=on_episode, progress=progress)
        except Interrupted as exc:
            if out is None:
                raise exc.with_message(f"{len(in_flight)} episode(s) of the cell in flight not written "
                                       f"(no --out)") from None
            partial = out / "interrupted.json"
            write_json_atomic(partial, result_record("evaluate-suite", {
                "interrupted": True, "reason": exc.reason, "episodes": in_flight}, config=config,
                seed=SEED_SETS[split][0]))
            raise exc.with_message(f"finished cells kept in {out / 'cells'}, the {len(in_flight)} finished "
                                   f"episode(s) of the cell in flight written to {partial} (interrupted: true); "
                                   f"rerun to resume") from None
    if out is not None:  # a finished suite leaves no record of an earlier interruption
        (out / "interrupted.json").unlink(missing_ok=True)
    record = result_record("evaluate-suite", res, config=config, seed=SEED_SETS[split][0])
    if out is not None:
        for p in write_report(res, out, record):
            typer.echo(f"wrote {p}", err=True)
    if as_json:
        typer.echo(json.dumps({"config": config, "cells": [{k: c[k] for k in ("policy", "condition", "summary")}
                                                           for c in res["cells"]]}, indent=2))
    else:
        typer.echo(suite_markdown(res))


def _cells_on_ray(suite: str, runs: list[str], policies: list[str], episodes: int, split: str, env: str,
                  overrides: dict[str, Any], n_boot: int, out: Path, conditions: list[str], threads: int) -> None:
    """Fly each condition's cells as one Ray task (``studies.trials.suite_condition_task``) into ``out/cells``."""
    from ldvrl_bench.studies.executor import RayExecutor
    from ldvrl_bench.studies.trials import suite_condition_task

    tasks = [{"suite": suite, "runs": runs, "policies": policies, "episodes": episodes, "split": split, "env": env,
              "env_overrides": overrides, "n_boot": n_boot, "out": str(out), "condition": c, "threads": threads}
             for c in conditions]
    failed: list[str] = []
    ex = RayExecutor(retries=1)
    try:
        ex.run(tasks, suite_condition_task,
               lambda t, r: typer.echo(f"{t['condition']}: {plural(r['cells'], 'cell')} done", err=True),
               lambda t, err, n: failed.append(f"{t['condition']} ({err})"))
    finally:
        ex.shutdown()
    if failed:
        raise CommandFailure(f"{plural(len(failed), 'condition')} failed on Ray: {'; '.join(failed)}")
