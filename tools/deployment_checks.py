"""Three deployment checks whose outputs the docs state, each into one result record (machine and versions in its
envelope, every command as run, the load average around each run):

    python tools/deployment_checks.py parity --out docs/results/deployment/parity.json
    python tools/deployment_checks.py cost --out docs/results/deployment/single-vs-ensemble.json
    python tools/deployment_checks.py int8 --out docs/results/deployment/int8-closed-loop.json

``parity``: ``ldvrl-run`` flies the shipped ONNX export (``weights/dqn.onnx``) in the embedded sim and ``evaluate``
flies the torch model (``weights/dqn-depth-stack.pt``) on the same 20 episodes of the default world (evaluation
seed 0; ``evaluate`` given the default world's ``--env-set``s, since a plain ``evaluate --run`` flies a model in
its training env), and the two are compared episode by episode (outcome, length, return).

``cost``: the ensemble's inference against a single network's, side by side: ``ldvrl-run --source sim
--episodes 3 --sink null`` on each model, alternated (``--rounds`` times each), the ``infer`` stage's and the whole
decision's p50 / p99 per run and the ratio of the medians. By default the single network is the shipped
``weights/dqn.onnx`` (the distilled network) and the ensemble ``weights/dqn-ensemble.onnx``; ``--single`` takes
another, e.g. member 0 of the ensemble (``ldvrl-bench agent member weights/dqn-ensemble.pt --index 0 --out M.pt``,
then ``ldvrl-bench export --run M.pt --out SINGLE.onnx``). On a shared machine only the ratio measured side by side
means much.

``int8``: the int8 export (``weights/dqn-int8.onnx``) against its fp32 source (``weights/dqn.onnx``) in closed
loop: both flown by ``ldvrl-run`` on the same episodes, compared episode by episode, with the int8 file's own
action agreement from its sidecar.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "runtime"))

from ldvrl_runtime.detectors.model_files import sha256_file  # noqa: E402
from ldvrl_runtime.paths import portable_path  # noqa: E402
from ldvrl_runtime.provenance import result_record, write_json_atomic  # noqa: E402

#: The default world, as ``ldvrl-run --source sim`` flies it; ``evaluate`` needs it spelled out.
DEFAULT_WORLD = ["--env-set", "world_seed=0", "--env-set", "mirror_path=never", "--env-set", "target_speed_mps=1.5",
                 "--env-set", "speed_jitter=0"]


def _bin(name: str) -> str:
    """The console script ``name`` beside this interpreter (the venv's), else on PATH."""
    here = Path(sys.executable).with_name(name)
    return str(here) if here.exists() else name


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def _shown(cmd: list[str], tmp: Path) -> str:
    """The command as the record keeps it: console scripts by name, the scratch folder as TMP, no folder of
    this machine."""
    out = []
    for c in cmd:
        if c.startswith(str(tmp)):
            out.append("TMP" + c[len(str(tmp)):])
        elif os.path.isabs(c):
            out.append(Path(c).name if Path(c).parent == Path(sys.executable).parent else portable_path(c))
        else:
            out.append(c)
    return " ".join(out)


def _run(cmd: list[str], tmp: Path) -> dict[str, Any]:
    before, t0 = _load(), time.perf_counter()
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise SystemExit(f"error: {_shown(cmd, tmp)} exited {res.returncode}: {res.stderr.strip()[-400:]}")
    return {"command": _shown(cmd, tmp), "wall_s": round(time.perf_counter() - t0, 1), "load_before": before,
            "load_after": _load()}


def compare_episodes(run_eps: list[dict[str, Any]], eval_eps: list[dict[str, Any]]) -> dict[str, Any]:
    """Episode by episode (matched by env seed): how many share the outcome and the length, the largest
    |return difference|, and the decisions both flew. Raises ValueError when the two flew other env seeds."""
    by_seed = {int(e["env_seed"]): e for e in eval_eps}
    seeds = [int(e["env_seed"]) for e in run_eps]
    if sorted(seeds) != sorted(by_seed) or len(set(seeds)) != len(seeds):
        raise ValueError(f"the two flew other episodes: env seeds {sorted(seeds)} vs {sorted(by_seed)}")
    rows: list[dict[str, Any]] = []
    for r in run_eps:
        e = by_seed[int(r["env_seed"])]
        rows.append({"env_seed": int(r["env_seed"]), "outcome": [r["outcome"], e["outcome"]],
                     "length": [int(r["length"]), int(e["length"])], "return": [float(r["return"]), float(e["return"])],
                     "abs_return_diff": abs(float(r["return"]) - float(e["return"]))})
    return {"episodes": len(rows),
            "same_outcome": sum(x["outcome"][0] == x["outcome"][1] for x in rows),
            "same_length": sum(x["length"][0] == x["length"][1] for x in rows),
            "max_abs_return_diff": max(x["abs_return_diff"] for x in rows),
            "decisions": sum(int(r["decisions"]) for r in run_eps),
            "per_episode": rows}


def parity(out: Path, episodes: int) -> None:
    with tempfile.TemporaryDirectory(prefix="ldvrl-parity-") as d:
        tmp = Path(d)
        run_cmd = [_bin("ldvrl-run"), "--model", "weights/dqn.onnx", "--episodes", str(episodes), "--seeds", "0",
                   "--sink", "null", "--no-progress", "--out", str(tmp / "run.json")]
        eval_cmd = [_bin("ldvrl-bench"), "evaluate", "--run", "weights/dqn-depth-stack.pt", "--episodes",
                    str(episodes), "--seeds", "0", *DEFAULT_WORLD, "--no-progress", "--out", str(tmp / "evaluate.json")]
        runs = [_run(run_cmd, tmp), _run(eval_cmd, tmp)]
        run_rec = json.loads((tmp / "run.json").read_text())["results"]
        eval_rec = json.loads((tmp / "evaluate.json").read_text())["results"]
    cmp = compare_episodes(run_rec["per_episode"], eval_rec["episodes"])
    results = {"runs": runs, **cmp,
               "ldvrl_run": {"success_rate": run_rec["success_rate"], "success_ci95": run_rec["success_ci95"],
                             "mean_length": run_rec["mean_length"], "decisions": run_rec["decisions"]},
               "evaluate": {k: eval_rec["pooled"][k] for k in ("success_rate", "success_rate_ci95", "mean_length",
                                                               "mean_return")}}
    write_json_atomic(out, result_record("deployment-parity", results, config={
        "onnx": "weights/dqn.onnx", "onnx_sha256": sha256_file(ROOT / "weights/dqn.onnx"),
        "torch": "weights/dqn-depth-stack.pt", "torch_sha256": sha256_file(ROOT / "weights/dqn-depth-stack.pt"),
        "episodes": episodes, "seeds": [0]}))
    print(f"{cmp['same_outcome']}/{cmp['episodes']} same outcome, {cmp['same_length']} same length, max |d return| "
          f"{cmp['max_abs_return_diff']:.3g}, {cmp['decisions']} decisions -> {out}")


def ratio_of_medians(single: list[float], ensemble: list[float]) -> float:
    """median(ensemble) / median(single)."""
    return statistics.median(ensemble) / statistics.median(single)


def cost(single: Path, ensemble: Path, out: Path, rounds: int, episodes: int) -> None:
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="ldvrl-cost-") as d:
        tmp = Path(d)
        for k in range(rounds):
            for label, model in (("single", single), ("ensemble", ensemble)):
                dst = tmp / f"{label}-{k}.json"
                cmd = [_bin("ldvrl-run"), "--model", str(model), "--source", "sim", "--episodes", str(episodes),
                       "--sink", "null", "--no-progress", "--out", str(dst)]
                row = {"model": label, "round": k, **_run(cmd, tmp)}
                res = json.loads(dst.read_text())["results"]
                row.update(infer_p50_ms=res["stages"]["infer"]["p50_ms"], infer_p99_ms=res["stages"]["infer"]["p99_ms"],
                           total_p50_ms=res["p50_ms"], total_p99_ms=res["p99_ms"], decisions=res["decisions"])
                rows.append(row)
    def median(model: str, key: str) -> float:
        return statistics.median(r[key] for r in rows if r["model"] == model)

    p50 = {m: [r["infer_p50_ms"] for r in rows if r["model"] == m] for m in ("single", "ensemble")}
    results = {"rows": rows, "infer_p50_ratio": ratio_of_medians(p50["single"], p50["ensemble"]),
               # total: a decision's whole time in ldvrl-run (box, preprocessing, inference); medians over the rounds
               **{f"{m}_{k}_ms": median(m, f"{k}_ms") for m in ("single", "ensemble")
                  for k in ("infer_p50", "infer_p99", "total_p50", "total_p99")}}
    write_json_atomic(out, result_record("ensemble-cost", results, config={
        "single": portable_path(single), "single_sha256": sha256_file(single), "ensemble": portable_path(ensemble),
        "ensemble_sha256": sha256_file(ensemble), "rounds": rounds, "episodes": episodes}))
    print(f"infer p50: single {results['single_infer_p50_ms']:.3f} ms, ensemble {results['ensemble_infer_p50_ms']:.3f} "
          f"ms, x{results['infer_p50_ratio']:.2f} -> {out}")


def int8_check(fp32: Path, int8: Path, out: Path, episodes: int) -> None:
    """The int8 export against its fp32 source in closed loop: both flown by ``ldvrl-run`` on the same episodes,
    compared episode by episode; the int8 file's own action agreement read from its sidecar."""
    with tempfile.TemporaryDirectory(prefix="ldvrl-int8-") as d:
        tmp = Path(d)
        runs, recs = [], {}
        for label, model in (("fp32", fp32), ("int8", int8)):
            cmd = [_bin("ldvrl-run"), "--model", str(model), "--episodes", str(episodes), "--seeds", "0",
                   "--sink", "null", "--no-progress", "--out", str(tmp / f"{label}.json")]
            runs.append({"model": label, **_run(cmd, tmp)})
            recs[label] = json.loads((tmp / f"{label}.json").read_text())["results"]
    same = sum(a["outcome"] == b["outcome"] and a["length"] == b["length"]
               for a, b in zip(recs["fp32"]["per_episode"], recs["int8"]["per_episode"], strict=True))
    side = json.loads(Path(str(int8) + ".manifest.json").read_text())["results"]["parity"]
    results = {"runs": runs, "episodes": episodes, "same_outcome_and_length": same,
               **{f"{k}_success_rate": recs[k]["success_rate"] for k in ("fp32", "int8")},
               **{f"{k}_success_ci95": recs[k]["success_ci95"] for k in ("fp32", "int8")},
               "int8_argmax_agreement": side["argmax_agreement"], "int8_agreement_states": side["n_states"]}
    write_json_atomic(out, result_record("int8-closed-loop", results, config={
        "fp32": portable_path(fp32), "fp32_sha256": sha256_file(fp32), "int8": portable_path(int8),
        "int8_sha256": sha256_file(int8), "episodes": episodes, "seeds": [0]}))
    print(f"fp32 {results['fp32_success_rate']:.2f}, int8 {results['int8_success_rate']:.2f}; {same}/{episodes} "
          f"episodes the same; int8 agrees with torch on {side['argmax_agreement']:.4f} of {side['n_states']} states "
          f"-> {out}")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    p = sub.add_parser("parity", help="ldvrl-run (ONNX) vs evaluate (torch), the same episodes")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--episodes", type=int, default=20)
    c = sub.add_parser("cost", help="the ensemble's inference against a single network's, side by side")
    c.add_argument("--single", type=Path, default=Path("weights/dqn.onnx"), help="a single network's ONNX export")
    c.add_argument("--ensemble", type=Path, default=Path("weights/dqn-ensemble.onnx"))
    c.add_argument("--out", type=Path, required=True)
    c.add_argument("--rounds", type=int, default=2)
    c.add_argument("--episodes", type=int, default=3)
    q = sub.add_parser("int8", help="the int8 export against its fp32 source, closed loop on the same episodes")
    q.add_argument("--fp32", type=Path, default=Path("weights/dqn.onnx"))
    q.add_argument("--int8", type=Path, default=Path("weights/dqn-int8.onnx"))
    q.add_argument("--out", type=Path, required=True)
    q.add_argument("--episodes", type=int, default=50)
    args = ap.parse_args(argv)
    if args.what == "parity":
        parity(args.out, args.episodes)
    elif args.what == "int8":
        for p_ in (args.fp32, args.int8):
            if not p_.is_file():
                ap.error(f"{p_} is no file: give an exported policy (.onnx)")
        int8_check(args.fp32.resolve(), args.int8.resolve(), args.out, args.episodes)
    else:
        for p_ in (args.single, args.ensemble):
            if not p_.is_file():
                ap.error(f"{p_} is no file: give an exported policy (.onnx)")
        cost(args.single.resolve(), args.ensemble.resolve(), args.out, args.rounds, args.episodes)


if __name__ == "__main__":
    main()
