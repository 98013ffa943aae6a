"""The docs and ``docs/results/`` stay in step: what a current doc cites exists, and what is kept is cited.

Current docs: ``README.md``, every ``docs/**/*.md`` except ``docs/experiments/`` and the files under
``docs/results/`` other than their ``README.md`` indexes. ``docs/experiments/`` is excluded entirely: it is the
dated record, and it cites removed result files on purpose, in the form ``git show COMMIT:docs/results/...``.
The generated result files under ``docs/results/`` (``suite.md``, ``pooled.md``, ...) are excluded too: they
record the paths they were written to at the time, which is not a citation by a doc.

A citation is any ``docs/results/...`` path in the text (brace groups such as ``s{0,1}`` expanded) or a
relative markdown link from a file under ``docs/`` that resolves into ``docs/results/``. A cited folder covers
every tracked file under it; the bare folder ``docs/results/`` itself covers nothing.

(a) every cited path is a tracked file or a folder holding tracked files;
(b) every tracked file under ``docs/results/`` is covered by a citation of a current doc, except the index
    ``docs/results/README.md`` (cited from ``docs/results.md`` like any other, but it may not cite itself).

"Tracked" is ``git ls-files``. Both assertions name the offending paths.
"""

from __future__ import annotations

import itertools
import posixpath
import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RESULTS = "docs/results"

# A path character: not whitespace, quote, backtick, bracket or parenthesis.
_PATH = r"[^\s`'\"()<>\[\]|]"
_CITATION = re.compile(rf"docs/results/{_PATH}*")
_LINK = re.compile(r"\]\(([^)\s#]+)(?:#[^)]*)?\)")


def _tracked() -> list[str]:
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("needs a git checkout")
    out = subprocess.run(["git", "ls-files", "-z", "--", "README.md", "docs"], cwd=ROOT, check=True,
                         capture_output=True).stdout.decode()
    return [p for p in out.split("\0") if p]


def _current_docs(tracked: list[str]) -> list[str]:
    docs = []
    for p in tracked:
        if not p.endswith(".md") or not (ROOT / p).is_file():
            continue
        if p == "README.md":
            docs.append(p)
        elif p.startswith("docs/experiments/"):
            continue
        elif p.startswith(RESULTS + "/"):
            if posixpath.basename(p) == "README.md":
                docs.append(p)
        elif p.startswith("docs/"):
            docs.append(p)
    return docs


def _expand_braces(path: str) -> list[str]:
    parts = re.split(r"(\{[^{}]*\})", path)
    options = [p[1:-1].split(",") if p.startswith("{") and p.endswith("}") else [p] for p in parts]
    return ["".join(c) for c in itertools.product(*options)]


def _clean(path: str) -> str:
    path = path.rstrip(".,;:")
    return path.rstrip("/")


def citations(doc: str, text: str) -> set[str]:
    """Every ``docs/results/...`` path ``doc`` cites, normalised (no trailing slash or punctuation)."""
    found: set[str] = set()
    for m in _CITATION.finditer(text):
        start = m.start()
        if text[max(0, start - 1):start] == ":" and re.search(r"\b[0-9a-f]{7,40}:$", text[max(0, start - 41):start]):
            continue  # a `git show COMMIT:docs/results/...` reference to a removed file
        for p in _expand_braces(m.group(0)):
            found.add(_clean(p))
    if doc.startswith("docs/"):
        base = posixpath.dirname(doc)
        for m in _LINK.finditer(text):
            target = m.group(1)
            if "://" in target:
                continue
            resolved = posixpath.normpath(posixpath.join(base, target))
            if resolved == RESULTS or resolved.startswith(RESULTS + "/"):
                found.add(_clean(resolved))
    found.discard(RESULTS)
    return found


def _all_citations(tracked: list[str]) -> dict[str, set[str]]:
    return {d: citations(d, (ROOT / d).read_text(encoding="utf-8")) for d in _current_docs(tracked)}


def _exists(path: str, results: set[str]) -> bool:
    return path in results or any(r.startswith(path + "/") for r in results)


def test_every_cited_result_path_is_tracked() -> None:
    tracked = _tracked()
    results = {p for p in tracked if p.startswith(RESULTS + "/")}
    missing = sorted(f"{doc}: {path}" for doc, paths in _all_citations(tracked).items() for path in paths
                     if not _exists(path, results))
    assert not missing, "cited but not a tracked file or folder under docs/results:\n" + "\n".join(missing)


def test_every_tracked_result_file_is_cited_by_a_current_doc() -> None:
    tracked = _tracked()
    results = sorted(p for p in tracked if p.startswith(RESULTS + "/"))
    cited: set[str] = set()
    for doc, paths in _all_citations(tracked).items():
        # the index may not vouch for the files it lists; it is itself cited from docs/results.md
        if doc.startswith(RESULTS + "/"):
            paths = {p for p in paths if p == RESULTS + "/README.md"}
        cited |= paths
    uncited = [p for p in results if not any(p == c or p.startswith(c + "/") for c in cited)]
    assert not uncited, "tracked under docs/results but cited by no current doc:\n" + "\n".join(uncited)


@pytest.mark.parametrize(("doc", "text", "want"), [
    ("docs/x.md", "see `docs/results/a/b.json`.", {"docs/results/a/b.json"}),
    ("docs/x.md", "in docs/results/phase9/val5-rep-s{6,7}/ there", {"docs/results/phase9/val5-rep-s6",
                                                                     "docs/results/phase9/val5-rep-s7"}),
    ("docs/x.md", "`git show d930326:docs/results/phase7/x.md`", set()),
    ("docs/x.md", "![map](results/suite-test/suite.png)", {"docs/results/suite-test/suite.png"}),
    ("docs/x.md", "[index](results/README.md) and [r](results.md)", {"docs/results/README.md"}),
    ("README.md", "the folder docs/results/ itself", set()),
])
def test_citations_are_read_as_documented(doc: str, text: str, want: set[str]) -> None:
    assert citations(doc, text) == want
