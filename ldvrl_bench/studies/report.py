"""A study's report, from its store alone: ``report.md``, a self-contained ``report.html`` (the figure embedded),
``table.csv`` and ``figure.png`` (``ldvrl-bench study report DIR``; ``study run`` writes it too).

It shows every trial (training summary, validation summary with 95% CIs), every candidate pooled over its
seeds beside the paper's number where the spec gives one, the choice and its rule, the one test read with the
baselines on the same episodes, how many candidates each split has judged, the machine and versions, and the
command that reruns the study or any one trial.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import json
import re
import shlex
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402 (the Agg backend first: no display here)

from ldvrl_bench.evaluation.evaluate import format_ci  # noqa: E402
from ldvrl_bench.studies.spec import StudySpec  # noqa: E402
from ldvrl_bench.studies.store import Store  # noqa: E402
from ldvrl_bench.studies.study import candidates, spread_over_seeds, status, trial_states  # noqa: E402
from ldvrl_runtime.fileio import atomic_open, write_text_atomic  # noqa: E402
from ldvrl_runtime.paths import CACHE_VARIABLE, checkout_root, portable_path  # noqa: E402
from ldvrl_runtime.provenance import read_json_key  # noqa: E402

METRIC_LABELS = {"success_rate": "success", "mean_length": "mean length (steps)", "mean_return": "mean return"}


def _rule_changes(record: dict[str, Any]) -> str:
    """"held / climbed" summed over a distillation trial's rounds (its run's ``rounds.jsonl``, beside its model);
    "-" where the run predates the rules or its folder is gone."""
    rounds_file = Path(record.get("model") or "").parent / "rounds.jsonl"
    if not record.get("model") or not rounds_file.is_file():
        return "-"
    rows = [json.loads(line) for line in rounds_file.read_text(encoding="utf-8").splitlines() if line.strip()]
    if not rows or "held" not in rows[0]:
        return "-"
    return f"{sum(r['held'] for r in rows):,} / {sum(r.get('climbs', 0) for r in rows):,}"


def _fmt(v: Any, digits: int = 2) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def _shown_path(path: str | Path) -> str:
    """A path as the report prints it in a command: inside the cache as ``"$LDVRL_CACHE_DIR/..."`` (double-quoted,
    so a shell expands it), inside the checkout relative to it, elsewhere as given: a committed report names no
    folder of the machine that wrote it when the study lives in the cache or the checkout."""
    portable = portable_path(path)
    if portable == CACHE_VARIABLE or portable.startswith(CACHE_VARIABLE + "/"):
        return f'"{portable}"' if shlex.quote(portable[len(CACHE_VARIABLE):]) == portable[len(CACHE_VARIABLE):] \
            else shlex.quote(str(path))
    root = checkout_root()
    if root is not None and not portable.startswith("/") and Path(path).resolve().is_relative_to(root.resolve()):
        return shlex.quote(portable)
    return shlex.quote(str(path))


def _rerun(spec_path: str, out: Path, budget: str | None, only: str | None = None) -> str:
    argv = ["ldvrl-bench", "study", "run", _shown_path(spec_path), "--out", _shown_path(out)]
    if budget:
        argv += ["--budget", shlex.quote(budget)]
    if only:
        argv += ["--only", shlex.quote(only)]
    return " ".join(argv)


def build(spec: StudySpec, store: Store, spec_path: str) -> dict[str, Any]:
    """The report's content: its Markdown, its table rows and the figure's data."""
    path = store.dir / "study.json"
    cfg = read_json_key(path, "config", "study record")
    machine, versions = read_json_key(path, "machine", "study record"), read_json_key(path, "versions", "study record")
    st = status(spec, store)
    paper = spec.report.get("paper", {})
    paper_metric = spec.report.get("paper_metric", "mean_length")
    lines = [f"# Study `{spec.name}`", "", spec.description.strip(), "",
             f"Spec sha256 `{spec.sha256[:16]}`, budget `{cfg.get('budget') or 'as written'}`, code "
             f"`{str(cfg.get('code_version'))[:12]}`. Machine: {machine.get('cpu_model', '?')} "
             f"({machine.get('usable_cpus', '?')} usable cores), {machine.get('system', '')}; python "
             f"{machine.get('python', '?')}, torch {versions.get('torch', '-')}. Rerun (resumes; finished trials are "
             f"kept): "
             f"`{_rerun(spec_path, store.dir, cfg.get('budget'))}`.", ""]
    lines += ["## Trials", "", f"{st['counts']['done']} done, {st['counts']['failed']} failed, "
              f"{st['counts']['pending']} pending. Validation: split `{spec.validate.split}`, conditions "
              f"{', '.join(spec.validate.conditions)}, {spec.validate.episodes} episodes each.", "",
              "| trial | state | training episodes | training mean length (last 50) | training success (last 50) | "
              "validation success [95% CI] | validation mean length [95% CI] | attempts |", "|---" * 8 + "|"]
    for s in trial_states(spec, store):
        if s["state"] == "done":
            r = s["record"]
            t = r.get("training") or {}
            v = r["validation"]["summary"]
            done = "done" if s.get("current_code", True) else "done (older code)"
            lines.append(f"| {s['name']} | {done} | {t.get('episodes', '-')} | "
                         f"{_fmt(t.get('mean_length_last_50'), 1)} | "
                         f"{_fmt(t.get('success_rate_last_50'))} | {format_ci(v, 'success_rate')} | "
                         f"{format_ci(v, 'mean_length', 1)} | {r.get('attempts', 1)} |")
        elif s["state"] == "failed":
            lines.append(f"| {s['name']} | **failed**: {s['failure']['error']} | | | | | | "
                         f"{s['failure']['attempts']} |")
        else:
            lines.append(f"| {s['name']} | pending | | | | | | |")
    distilled = [s for s in trial_states(spec, store) if s["state"] == "done"
                 and "rounds" in (s["record"].get("training") or {})]
    if distilled:  # a distillation trial's training summary is its rounds, not RL episodes
        lines += ["", "Distillation trials (`ldvrl-bench agent distill`): rounds, the teacher-labelled states, the "
                  "labels the hold and climb rules changed (- : a run from before the rules), the student's agreement "
                  "with the labels on the last round's states, wall time.", "",
                  "| trial | rounds | labelled states | labels held / climbed | agreement (last round) | wall s |",
                  "|---" * 6 + "|"]
        for s in distilled:
            t = s["record"]["training"]
            lines.append(f"| {s['name']} | {t['rounds']} | {t['states']:,} | {_rule_changes(s['record'])} "
                         f"| {_fmt(t.get('agreement_last_round'), 3)} | {_fmt(t.get('wall_s'), 0)} |")
    cands = candidates(spec, store)
    rows = []
    for c in cands:
        train_lengths = [(st_r.get("training") or {}).get("mean_length_last_50")
                         for st_r in (store.record(t) or {} for t in c["trials"])]
        tl = [x for x in train_lengths if x is not None]
        spread = spread_over_seeds(tl) if tl else None
        rows.append({"candidate": c["candidate"], "seeds": len(c["trials"]),
                     "training_mean_length": spread[0] if spread else None,
                     "training_mean_length_lo": spread[1] if spread else None,
                     "training_mean_length_hi": spread[2] if spread else None,
                     "validation_success": c["summary"]["success_rate"],
                     "validation_success_lo": c["summary"]["success_rate_ci95"][0],
                     "validation_success_hi": c["summary"]["success_rate_ci95"][1],
                     "validation_mean_length": c["summary"]["mean_length"],
                     "validation_mean_length_lo": c["summary"]["mean_length_ci95"][0],
                     "validation_mean_length_hi": c["summary"]["mean_length_ci95"][1],
                     "paper": paper.get(c["candidate"])})
    if rows:
        lines += ["", "## Candidates (validation)", "",
                  "Each candidate's validation episodes pooled over its seeds (95% bootstrap CI over episodes); "
                  "training mean length: mean over seeds [95% bootstrap band over seeds]."
                  + (f" Paper: {spec.report.get('paper_source', 'the paper')}, "
                     f"{METRIC_LABELS.get(paper_metric, paper_metric)}." if paper else ""), "",
                  "| candidate | seeds | training mean length | validation success | validation mean length |"
                  + (" paper |" if paper else ""), "|---" * (5 + bool(paper)) + "|"]
        for r in rows:
            tml = "-" if r["training_mean_length"] is None else (
                f"{r['training_mean_length']:.1f} [{r['training_mean_length_lo']:.1f}, "
                f"{r['training_mean_length_hi']:.1f}]")
            lines.append(f"| {r['candidate']} | {r['seeds']} | {tml} | {r['validation_success']:.2f} "
                         f"[{r['validation_success_lo']:.2f}, {r['validation_success_hi']:.2f}] | "
                         f"{r['validation_mean_length']:.1f} [{r['validation_mean_length_lo']:.1f}, "
                         f"{r['validation_mean_length_hi']:.1f}] |" + (f" {_fmt(r['paper'])} |" if paper else ""))
    choice, test = st["choice"], st["test"]
    lines += ["", "## Choice and the sealed test split", ""]
    if choice:
        lines.append(f"Chosen on `{choice['split']}`: **{choice['chosen']}** ({choice['rule']}).")
    else:
        lines.append("No choice yet: every trial must be done first.")
    if test:
        lines += ["", f"Read once on `{test['split']}` ({', '.join(test['conditions'])}): "
                  f"{test['candidate']} success {format_ci(test['summary'], 'success_rate')}, mean length "
                  f"{format_ci(test['summary'], 'mean_length', 1)}" +
                  "".join(f"; {p} on the same episodes: success {format_ci(s, 'success_rate')}"
                          for p, s in test["baselines"].items()) + "."]
    elif spec.test is not None:
        lines += ["", f"The test split `{spec.test.split}` has not been read."]
    looks = st["looks"]
    lines += ["", "## Looks per split", "", "| split | role | candidates judged | reads |", "|---|---|---|---|",
              f"| {spec.validate.split} | validation (choice) | {len(cands)} | every trial once |"]
    for split, d in looks.items():
        lines.append(f"| {split} | sealed test | {d['candidates']} | {d['reads']} |")
    if spec.test is not None and spec.test.split not in looks:
        lines.append(f"| {spec.test.split} | sealed test | 0 | 0 |")
    lines += ["", "Rerun one trial (kept if its record is current): "
              f"`{_rerun(spec_path, store.dir, cfg.get('budget'), '<trial>')}`.", ""]
    return {"markdown": "\n".join(lines) + "\n", "rows": rows, "paper_metric": paper_metric, "paper": paper}


def _figure(content: dict[str, Any], path: Path) -> bool:
    rows = content["rows"]
    if not rows:
        return False
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    names = [r["candidate"] for r in rows]
    x = range(len(rows))
    for ax, key, label in ((axes[0], "validation_success", "validation success"),
                           (axes[1], "training_mean_length", "training mean length (last 50)")):
        vals = [r[key] if r[key] is not None else 0.0 for r in rows]
        lo = [v - (r[f"{key}_lo"] if r[f"{key}_lo"] is not None else v) for v, r in zip(vals, rows, strict=True)]
        hi = [(r[f"{key}_hi"] if r[f"{key}_hi"] is not None else v) - v for v, r in zip(vals, rows, strict=True)]
        ax.bar(x, vals, yerr=[lo, hi], capsize=3, color="#4C72B0", label="ours (95% CI)")
        if key == "training_mean_length" and content["paper"] and content["paper_metric"] == "mean_length":
            ax.scatter(x, [content["paper"].get(n, float("nan")) for n in names], color="#C44E52", zorder=3,
                       label="paper")
            ax.legend(fontsize=8)
        ax.set_xticks(list(x), names, rotation=45, ha="right", fontsize=8)
        ax.set_title(label, fontsize=10)
    fig.tight_layout()
    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, format="png", dpi=110)
    plt.close(fig)
    return True


def markdown_to_html(markdown: str, images: list[tuple[str, bytes]], title: str) -> str:
    """A self-contained page: the Markdown's headings, paragraphs, lists and tables as HTML, and ``images``
    ((caption, PNG bytes)) embedded under the first heading."""
    out, table = [], False
    for line in markdown.splitlines():
        cell_line = line.startswith("|")
        if table and not cell_line:
            out.append("</table>")
            table = False
        if cell_line:
            cells = [c.strip() for c in line.strip("|").split("|")]
            if all(re.fullmatch(r"-+", c) for c in cells):
                continue
            tag = "th" if not table else "td"
            if not table:
                out.append("<table>")
                table = True
            out.append("<tr>" + "".join(f"<{tag}>{_inline(c)}</{tag}>" for c in cells) + "</tr>")
        elif line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            out.append(f"<h{level}>{_inline(line.lstrip('#').strip())}</h{level}>")
            if level == 1:
                for caption, png in images:
                    out.append(f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,'
                               f'{base64.b64encode(png).decode()}"><figcaption>{html.escape(caption)}</figcaption>'
                               f'</figure>')
        elif line.lstrip().startswith("- "):
            depth = (len(line) - len(line.lstrip())) // 2
            out.append(f'<li style="margin-left:{1.5 * depth + 1}em">{_inline(line.lstrip()[2:])}</li>')
        elif line.strip():
            out.append(f"<p>{_inline(line)}</p>")
    if table:
        out.append("</table>")
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto}table{border-collapse:collapse}"
             "td,th{border:1px solid #ccc;padding:3px 7px;font-size:13px}img{max-width:100%}")
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title><style>{style}"
            f"</style></head><body>{''.join(out)}</body></html>\n")


def _inline(text: str) -> str:
    t = html.escape(text)
    t = re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", t)
    return re.sub(r"`(.+?)`", r"<code>\1</code>", t)


def write_report(spec: StudySpec, store: Store, spec_path: str) -> list[Path]:
    """Write report.md, report.html, table.csv and figure.png into the study folder; returns the paths."""
    content = build(spec, store, spec_path)
    d = store.dir
    written = [d / "report.md", d / "report.html"]
    png_path = d / "figure.png"
    png = png_path.read_bytes() if _figure(content, png_path) else None
    if png is not None:
        written.append(png_path)
    write_text_atomic(d / "report.md", content["markdown"])
    write_text_atomic(d / "report.html", markdown_to_html(content["markdown"], [] if png is None else
                                                          [("the candidates", png)], f"Study {spec.name}"))
    trial_rows = []
    for st in trial_states(spec, store):
        rec = st.get("record") or {}
        t, v = rec.get("training") or {}, (rec.get("validation") or {}).get("summary") or {}
        trial_rows.append({"trial": st["name"], "state": st["state"], "attempts": rec.get("attempts"),
                           "training_episodes": t.get("episodes"), "env_steps": t.get("global_step"),
                           "training_wall_s": t.get("wall_s"), "training_mean_length": t.get("mean_length_last_50"),
                           "validation_success": v.get("success_rate"), "validation_mean_length": v.get("mean_length"),
                           "distill_states": t.get("states"), "distill_agreement": t.get("agreement_last_round")})
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(trial_rows[0]))
    w.writeheader()
    w.writerows(trial_rows)
    write_text_atomic(d / "trials.csv", buf.getvalue())
    written.append(d / "trials.csv")
    if content["rows"]:
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=list(content["rows"][0]))
        w.writeheader()
        w.writerows(content["rows"])
        write_text_atomic(d / "table.csv", buf.getvalue())
        written.append(d / "table.csv")
    return written
