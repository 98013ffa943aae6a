"""The claims registry ``docs/claims.toml`` holds, and README.md and docs/results.md state only its numbers.

(1) **Every registered value equals its file.** A claim's ``value`` (and CI bounds) are the text as printed;
    each must equal the number at ``path`` in ``file`` (times ``scale``) rounded to the printed digits, or lie
    within ``tolerance`` where the claim sets one. A file that records a machine (``machine.cpu_model``) must
    name the claim's ``machine``. Every file must be tracked by git.
(2) **A command that names a shipped weights file flies today's file.** Where a claim's command names
    ``weights/X`` (not as ``git show COMMIT:weights/X``, the form for an older model), the claim must carry the
    ``model_sha256`` the result was made with, and it must equal ``weights/manifest.json``'s sha256 of X: when a
    model is re-shipped, every result of the old one beside the command fails until re-made or re-labelled.
(3) **Every number the two docs state is a registered claim.** A *number* is a decimal (``0.96``, ``-2.1``), a
    comma-grouped integer (``2,746,856``) or a percentage (``99.8%``) outside fenced code blocks, inline code
    (commands, paths, options) and link targets; a range ``5.1-5.3`` is two numbers, ``x0.130`` is ``0.130``.
    Plain integers (episode, seed and condition counts, dates) are not checked. A number is covered when
    (a) it lies inside the full printed form ``V [L, U]`` of a claim with a CI on the same line (a number that
        is part of a printed ``V [L, U]`` is covered by this rule only: the triple must be one claim's); or
    (b) it is the value or a CI bound of a claim whose file lies under a ``docs/results/...`` path (or is a
        weights sidecar) cited in the same section (the text from one heading to the next); or
    (c) it is the value or a CI bound of a claim whose ``stated_in`` names the doc; or
    (d) it is a registered ``[[parameter]]`` (an input: a speed, a threshold, a target); or
    (e) its line is a registered ``[[pending]]`` line (a number with no file yet, with the reason; each pending
        text must still be in its doc, so the list only shrinks).
    Rule (a) binds a CI to its value; (b) binds a bare number to the files its section cites, so a number from
    a file the section does not cite, or from no file, fails.

``tests/test_claims.py::test_a_planted_mismatch_is_caught`` plants a wrong value, a wrong CI bound, a stale
model hash and an unregistered doc number, and checks each is reported.
"""

from __future__ import annotations

import functools
import hashlib
import json
import re
import subprocess

import pytest
import tomllib
from claims import CHECKED_DOCS, REGISTRY, ROOT, Claim, Registry, in_triple, load, mismatches, numbers, uncovered
from test_docs_results import citations

REG = load()
_WEIGHTS = re.compile(r"(?<![0-9a-f]:)\bweights/[\w.-]+\.(?:pt|onnx)\b")


def _pending() -> list[dict[str, str]]:
    return list(tomllib.loads(REGISTRY.read_text(encoding="utf-8")).get("pending", []))


@functools.cache
def _tracked() -> set[str]:
    out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, check=True, capture_output=True).stdout.decode()
    return set(out.split("\0"))


def _sections(text: str) -> list[tuple[int, int]]:
    """(first line, last line) of each section, 1-based: a heading starts one."""
    lines = text.splitlines()
    starts = [i + 1 for i, line in enumerate(lines) if line.startswith("#")] or [1]
    if starts[0] != 1:
        starts.insert(0, 1)
    return [(s, (starts[k + 1] - 1) if k + 1 < len(starts) else len(lines)) for k, s in enumerate(starts)]


def _covered_by_sections(doc: str, text: str, registry: Registry, pending: list[dict[str, str]]) -> list[str]:
    """Rule (3): the numbers of ``doc`` no rule covers, as 'doc:line: token | text'."""
    lines = text.splitlines()
    left = set()
    for m in uncovered(doc, text, registry):
        where, rest = m.split(": ", 1)
        _, line_no, column = where.rsplit(":", 2)
        left.add((int(line_no), int(column), rest.split("  |")[0]))
    stated = {v for c in registry.claims if doc in c.stated_in for v in (c.value, *(c.ci or ()))}
    pending_lines = {i for i, line in enumerate(lines, 1) for p in pending
                     if p["doc"] == doc and p["text"] in line}
    out = []
    for first, last in _sections(text):
        section = "\n".join(lines[first - 1:last])
        cited = citations(doc if doc.startswith("docs/") else "README.md", section)
        cited |= set(re.findall(r"weights/[\w.-]+\.manifest\.json", section.replace("NAME", "*")))
        if "weights/NAME.onnx.manifest.json" in section:
            cited |= {c.file for c in registry.claims if c.file.startswith("weights/")}
        values = {v for c in registry.claims if any(c.file == p or c.file.startswith(p + "/") for p in cited)
                  for v in (c.value, *(c.ci or ()))}
        for i, col, tok in sorted(left):
            if not first <= i <= last or i in pending_lines:
                continue
            if in_triple(text, i, col) or (tok not in values and tok not in stated):
                out.append(f"{doc}:{i}: {tok}  | {lines[i - 1].strip()[:120]}")
    return out


@pytest.mark.parametrize("claim", REG.claims, ids=lambda c: c.id)
def test_every_registered_value_equals_its_file(claim: Claim) -> None:
    assert claim.file in _tracked(), f"{claim.id}: {claim.file} is not a tracked file"
    assert claim.command and claim.machine and claim.unit, f"{claim.id}: needs a command, a machine and a unit"
    assert mismatches(claim) == []


def test_claim_ids_are_unique() -> None:
    ids = [c.id for c in REG.claims]
    assert len(ids) == len(set(ids)), sorted({i for i in ids if ids.count(i) > 1})


def _stale_commands(registry: Registry) -> list[str]:
    manifest = json.loads((ROOT / "weights" / "manifest.json").read_text(encoding="utf-8"))["files"]
    out = []
    for c in registry.claims:
        for w in sorted(set(_WEIGHTS.findall(c.command))):
            name = w.split("/", 1)[1]
            today = manifest.get(name, {}).get("sha256")
            if today is None or c.model_sha256 != today:
                out.append(f"{c.id}: its command flies {w} (today {str(today)[:12]}), "
                           f"the result was made with {str(c.model_sha256)[:12]}")
    return out


def test_a_command_naming_shipped_weights_flies_todays_file() -> None:
    assert _stale_commands(REG) == []


def test_the_manifest_hash_is_the_shipped_file() -> None:
    manifest = json.loads((ROOT / "weights" / "manifest.json").read_text(encoding="utf-8"))["files"]
    digest = hashlib.sha256((ROOT / "weights" / "dqn-depth-stack.pt").read_bytes()).hexdigest()
    assert manifest["dqn-depth-stack.pt"]["sha256"] == digest


@pytest.mark.parametrize("doc", CHECKED_DOCS)
def test_every_number_the_doc_states_is_registered(doc: str) -> None:
    text = (ROOT / doc).read_text(encoding="utf-8")
    bad = _covered_by_sections(doc, text, REG, _pending())
    assert not bad, "numbers with no registered claim (docs/claims.toml):\n" + "\n".join(bad)


def test_every_pending_line_is_still_in_its_doc() -> None:
    gone = [f"{p['doc']}: {p['text']!r}" for p in _pending()
            if p["text"] not in (ROOT / p["doc"]).read_text(encoding="utf-8")]
    assert not gone, "pending entries whose text left the doc (remove them from docs/claims.toml):\n" + "\n".join(gone)


# --- the checker itself ---------------------------------------------------------------------------------

def test_numbers_are_read_as_documented() -> None:
    text = ("a 0.96 [0.90, 1.00] b 0.71. `--env-set x=2.0` 5.1-5.3 ms (x0.130) 2,746,856 99.8% speed-2.0 14 runs\n"
            "```\n0.55\n```\n[f](docs/results/a-1.5/x.json)")
    want = ["0.96", "0.90", "1.00", "0.71", "5.1", "5.3", "0.130", "2,746,856", "99.8"]
    assert [t for _, _, t in numbers(text)] == want


def test_a_planted_mismatch_is_caught() -> None:
    good = next(c for c in REG.claims if c.id == "ensemble.test.as-trained")
    assert mismatches(good) == []
    wrong_value = Claim(**{**good.__dict__, "value": "0.98"})
    wrong_ci = Claim(**{**good.__dict__, "ci": ("1.00", "0.98")})
    assert mismatches(wrong_value) and "registered 0.98" in mismatches(wrong_value)[0]
    assert mismatches(wrong_ci) and "CI bound 0.98" in mismatches(wrong_ci)[0]
    stale = Registry([Claim(**{**good.__dict__, "model_sha256": "0" * 64})])
    assert _stale_commands(stale) and "weights/dqn-ensemble.pt" in _stale_commands(stale)[0]
    doc = ("## S\n\nFile `docs/results/phase9/test-mirror/suite.json`: as trained 1.00 [1.00, 1.00], "
           "mirrored 0.96, on-path 0.71, speed-2.5 0.46 [0.34, 0.62].\n")
    found = [m.split(": ")[1].split()[0] for m in _covered_by_sections("docs/results.md", doc, REG, [])]
    assert found == ["0.71", "0.46", "0.34", "0.62"]  # 0.46 is a value elsewhere; 0.48 [0.34, 0.62] is the claim
