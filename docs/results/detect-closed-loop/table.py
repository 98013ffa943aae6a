"""Markdown tables from `evaluate --detector --out` result files: success with CI, detector stats, paired outcomes.

    python table.py LABEL=FILE [LABEL=FILE ...]     (the first is the reference of the paired counts)

"paired vs first: lost / gained": episodes (same env seed) that the reference won and this one lost / the reverse.
"""
import json
import sys
from pathlib import Path


def load(p):
    r = json.loads(Path(p).read_text())["results"]
    return r["pooled"], r["episodes"]


def fmt(v, f="{:.3f}"):
    return "n/a" if v is None else f.format(v)


rows = [a.split("=", 1) for a in sys.argv[1:]]
base_label, base_path = rows[0]
_, base_eps = load(base_path)
base_ok = {e["env_seed"]: e["success"] for e in base_eps}
print("| boxes from | success [95% CI] | outcomes | miss rate | IoU mean | IoU p10 | detect ms p50 / p99 | "
      "paired vs first: lost / gained |")
print("|---|---|---|---|---|---|---|---|")
for label, path in rows:
    p, eps = load(path)
    d = p["detector"]
    lo, hi = p["success_rate_ci95"]
    lost = sum(1 for e in eps if base_ok[e["env_seed"]] and not e["success"])
    gained = sum(1 for e in eps if not base_ok[e["env_seed"]] and e["success"])
    outc = ", ".join(f"{k} {v}" for k, v in sorted(p["outcomes"].items()))
    print(f"| {label} | {p['success_rate']:.2f} [{lo:.2f}, {hi:.2f}] | {outc} | {fmt(d['miss_rate'])} | "
          f"{fmt(d['iou_mean'])} | {fmt(d['iou_p10'])} | {fmt(d['detect_ms_p50'], '{:.2f}')} / "
          f"{fmt(d['detect_ms_p99'], '{:.2f}')} | {lost} / {gained} |")
print()
print("Per target distance (decisions; miss rate; IoU mean):")
print()
labels = [r[0] for r in rows]
print("| distance m | " + " | ".join(labels) + " |")
print("|---|" + "---|" * len(labels))
bins = [load(path)[0]["detector"]["by_distance"] for _, path in rows]
for i, b0 in enumerate(bins[0]):
    lo, hi = b0["distance_m"]
    rng = f"{lo:g}-{'inf' if hi is None else f'{hi:g}'}"
    cells = [f"{b[i]['decisions']}; {fmt(b[i]['miss_rate'], '{:.3f}')}; {fmt(b[i]['iou_mean'], '{:.2f}')}"
             for b in bins]
    print(f"| {rng} | " + " | ".join(cells) + " |")
