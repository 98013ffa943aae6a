"""The claims registry (``docs/claims.toml``): loading, the JSON path language, and the two checks.

Used by ``tests/test_claims.py`` (which documents the rules); kept apart so its own tests can feed it a
planted registry and planted docs.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomllib

ROOT = Path(__file__).resolve().parents[1]
REGISTRY = ROOT / "docs" / "claims.toml"
#: The docs whose every number must be a registered claim (or a registered parameter).
CHECKED_DOCS = ("README.md", "docs/results.md")

_NUM = re.compile(r"-?\d+(?:\.\d+)?")


@dataclass(frozen=True)
class Claim:
    """One stated number: ``value`` as printed (a string keeps its printed digits), optional CI as printed."""

    id: str
    value: str
    unit: str
    command: str
    file: str
    path: str
    machine: str
    ci: tuple[str, str] | None = None
    ci_path: str | None = None
    scale: float = 1.0
    tolerance: float | None = None
    model_sha256: str | None = None
    stated_in: tuple[str, ...] = ()
    note: str = ""

    @property
    def printed(self) -> str:
        """The claim's text in a doc: ``0.96`` or ``0.96 [0.90, 1.00]``."""
        return self.value if self.ci is None else f"{self.value} [{self.ci[0]}, {self.ci[1]}]"


@dataclass
class Registry:
    claims: list[Claim]
    parameters: dict[str, str] = field(default_factory=dict)  # printed value -> what it is


def _suite_claims(entry: dict[str, Any]) -> list[Claim]:
    """A ``[[suite]]`` entry: one success-rate claim with CI per condition of one policy in a suite.json."""
    out = []
    for cond, printed in entry["success"].items():
        m = re.fullmatch(r"(\S+)(?: \[(\S+), (\S+)\])?", printed)
        if m is None:
            raise ValueError(f"{entry['id']}.{cond}: success must read 'V' or 'V [L, U]', got {printed!r}")
        sel = f"results.cells[policy={entry['policy']},condition={cond}].summary"
        ci = None if m.group(2) is None else (m.group(2), m.group(3))
        out.append(Claim(id=f"{entry['id']}.{cond}", value=m.group(1), ci=ci,
                         unit="success rate", command=entry["command"], file=entry["file"],
                         path=f"{sel}.success_rate", ci_path=None if ci is None else f"{sel}.success_rate_ci95",
                         machine=entry["machine"], model_sha256=entry.get("model_sha256"),
                         stated_in=tuple(entry.get("stated_in", ()))))
    return out


def load(text: str | None = None) -> Registry:
    """The registry from ``docs/claims.toml`` (or from ``text``), ``[[suite]]`` entries expanded."""
    data = tomllib.loads(REGISTRY.read_text(encoding="utf-8") if text is None else text)
    claims = []
    for c in data.get("claim", []):
        c = dict(c)
        if "ci" in c:
            c["ci"] = tuple(c["ci"])
        c["stated_in"] = tuple(c.get("stated_in", ()))
        claims.append(Claim(**c))
    for s in data.get("suite", []):
        claims.extend(_suite_claims(s))
    params = {str(p["value"]): p["what"] for p in data.get("parameter", [])}
    return Registry(claims, params)


# --- the JSON path language -----------------------------------------------------------------------------
# ``a.b[2].c[key=value,key2=value2].d['x/y.z']``: keys, list indexes, the list element whose keys equal the
# values (exactly one must match; values may hold dots, slashes and commas, no brackets or '='), and a quoted
# key for one that holds other characters.
_STEP = re.compile(r"\.?([A-Za-z_][\w-]*)|\[(\d+)\]|\['([^']+)'\]|\[([^\]]+)\]")


def resolve(doc: Any, path: str) -> Any:
    """The value at ``path`` in ``doc``; KeyError naming the step that fails."""
    pos, cur = 0, doc
    while pos < len(path):
        m = _STEP.match(path, pos)
        if m is None:
            raise KeyError(f"{path!r}: cannot parse at {path[pos:]!r}")
        key, index, quoted, select = m.groups()
        key = quoted if quoted is not None else key
        if key is not None:
            if not isinstance(cur, dict) or key not in cur:
                raise KeyError(f"{path!r}: no key {key!r}")
            cur = cur[key]
        elif index is not None:
            cur = cur[int(index)]
        else:
            want = dict(kv.split("=", 1) for kv in re.split(r",(?=[\w-]+=)", select))
            hits = [e for e in cur if isinstance(e, dict) and all(str(e.get(k)) == v for k, v in want.items())]
            if len(hits) != 1:
                raise KeyError(f"{path!r}: {len(hits)} elements match [{select}]")
            cur = hits[0]
        pos = m.end()
    return cur


def _decimals(printed: str) -> int:
    return len(printed.split(".")[1]) if "." in printed else 0


def _number(printed: str) -> float:
    return float(printed.replace(",", ""))


def agrees(printed: str, actual: float, scale: float = 1.0, tolerance: float | None = None) -> bool:
    """Whether the printed value is the file's value (times ``scale``) rounded to the printed digits, or
    within ``tolerance`` of it where the claim sets one."""
    if not isinstance(actual, (int, float)) or isinstance(actual, bool) or not math.isfinite(actual):
        return False
    want = actual * scale
    allowed = tolerance if tolerance is not None else 0.5 * 10 ** -_decimals(printed) + 1e-9
    return abs(_number(printed) - want) <= allowed


def mismatches(claim: Claim, root: Path = ROOT) -> list[str]:
    """What is wrong with one claim against its file (empty when it holds)."""
    try:
        doc = json.loads((root / claim.file).read_text(encoding="utf-8"))
        actual = resolve(doc, claim.path)
    except (OSError, ValueError, KeyError, IndexError, TypeError) as exc:
        return [f"{claim.id}: {claim.file}: {exc}"]
    out = []
    if not agrees(claim.value, actual, claim.scale, claim.tolerance):
        out.append(f"{claim.id}: registered {claim.value}, {claim.file}:{claim.path} holds {actual!r}")
    if claim.ci is not None:
        try:
            lo, hi = resolve(doc, claim.ci_path or "")
        except (KeyError, IndexError, TypeError, ValueError) as exc:
            return out + [f"{claim.id}: CI: {exc}"]
        for p, a in zip(claim.ci, (lo, hi), strict=True):
            if not agrees(p, a, claim.scale, claim.tolerance):
                out.append(f"{claim.id}: registered CI bound {p}, {claim.file}:{claim.ci_path} holds {a!r}")
    machine = doc.get("machine", {}).get("cpu_model") if isinstance(doc.get("machine"), dict) else None
    if machine is not None and claim.machine.lower() not in str(machine).lower():
        out.append(f"{claim.id}: machine {claim.machine!r}, the file records {machine!r}")
    return out


# --- numbers in the docs --------------------------------------------------------------------------------
_TOKEN = re.compile(
    r"(?<![\w.\-])-?\d+\.\d+(?!\d|\.\d)"      # a decimal: 0.96, -2.1, 743.4 (a sentence's full stop ends it)
    r"|(?<![\w.\-])\d{1,3}(?:,\d{3})+(?![\d])"   # a grouped integer: 2,746,856
    r"|(?<![\w.\-])\d+(?:\.\d+)?(?=%)"           # a percentage: 99.8%, 95%
)


def _strip(line: str) -> str:
    line = re.sub(r"`[^`]*`", lambda m: " " * len(m.group(0)), line)  # commands, paths, options
    line = line.replace("**", "")  # bold: **0.88** [0.78, 0.96] is 0.88 [0.78, 0.96]
    line = re.sub(r"\]\([^)]*\)", lambda m: " " * len(m.group(0)), line)  # link targets
    line = re.sub(r"(?<=\d)-(?=\d)", " ", line)  # a range 5.1-5.3 is two numbers
    line = re.sub(r"(?<![A-Za-z])x(?=\d)", " ", line)  # a ratio x0.130
    return line


def numbers(text: str) -> list[tuple[int, int, str]]:
    """Every checked number of a doc: (line number, column, token); fenced code and inline code skipped."""
    out, fence = [], False
    for i, raw in enumerate(text.splitlines(), 1):
        if raw.lstrip().startswith("```"):
            fence = not fence
            continue
        if fence:
            continue
        for m in _TOKEN.finditer(_strip(raw)):
            out.append((i, m.start(), m.group(0)))
    return out


def _occurrences(line: str, printed: str) -> list[tuple[int, int]]:
    pattern = r"(?<![\w.])" + re.escape(printed) + r"(?![\d])"
    return [(m.start(), m.end()) for m in re.finditer(pattern, line)]


_TRIPLE = re.compile(r"-?\d[\d.,]*\** \[-?\d[\d.]*, -?\d[\d.]*\]")


def in_triple(text: str, line_no: int, col: int) -> bool:
    """Whether the number at ``col`` of line ``line_no`` is part of a printed ``V [L, U]``."""
    line = _strip(text.splitlines()[line_no - 1])
    return any(m.start() <= col < m.end() for m in _TRIPLE.finditer(line))


def uncovered(doc: str, text: str, registry: Registry) -> list[str]:
    """Numbers of ``text`` that no claim with a CI printed whole on the same line, and no parameter, covers."""
    lines = text.splitlines()
    by_line: dict[int, list[tuple[int, str]]] = {}
    for i, col, tok in numbers(text):
        by_line.setdefault(i, []).append((col, tok))
    printed = sorted({c.printed for c in registry.claims if c.ci is not None}, key=len, reverse=True)
    out = []
    for i, toks in by_line.items():
        line = _strip(lines[i - 1])
        spans = [s for p in printed for s in _occurrences(line, p)]
        for col, tok in toks:
            if any(a <= col < b for a, b in spans):
                continue
            if tok.replace(",", "") in registry.parameters or tok in registry.parameters:
                continue
            out.append(f"{doc}:{i}:{col}: {tok}  | {lines[i - 1].strip()[:110]}")
    return out


def _nums(s: str) -> list[str]:
    return _NUM.findall(s)
