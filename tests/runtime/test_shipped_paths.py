"""The shipped metadata (``weights/``, ``datasets/``) names no folder of the machine that wrote it.

A sidecar, card or manifest records paths as ``ldvrl_runtime.paths.portable_path`` writes them: relative to
the checkout, ``$LDVRL_CACHE_DIR/...`` or a bare name. An absolute path of a machine (``/root/...``,
``/home/...``, ``/work/...``, ``/tmp/...``, ``/Users/...``, ``C:\\...``) means nothing on any other one.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ("weights", "datasets")
#: Text files: every one is read. Binary files (models, arrays, images) are not; any other kind fails the test,
#: so that a new text format is added here rather than skipped.
TEXT_SUFFIXES = {".json", ".md", ".cfg", ".txt", ".yaml", ".yml", ".csv"}
BINARY_SUFFIXES = {".pt", ".onnx", ".npz", ".png", ".weights"}
#: An absolute path of a machine: a POSIX home, work or temp folder, or a Windows drive (``C:\`` is ``C:\\`` in
#: JSON). Not preceded by a path or word character, so ``runs/x`` or a URL's ``host/home/`` do not count.
MACHINE_PATH = re.compile(r"(?<![\w.~/$-])(?:/root/|/home/|/work/|/tmp/|/Users/)|(?<![\w])[A-Za-z]:\\")


def machine_paths(folder: Path) -> list[str]:
    """``file:line: text`` of every machine path in the text files under ``folder``."""
    found = []
    for p in sorted(folder.rglob("*")):
        if not p.is_file() or p.suffix.lower() in BINARY_SUFFIXES:
            continue
        assert p.suffix.lower() in TEXT_SUFFIXES, f"{p}: neither a known text nor binary kind; add its suffix here"
        for n, line in enumerate(p.read_text(encoding="utf-8").splitlines(), start=1):
            for m in MACHINE_PATH.finditer(line):
                found.append(f"{p.relative_to(folder.parent)}:{n}: {line[m.start():m.start() + 80].strip()}")
    return found


@pytest.mark.parametrize("folder", SHIPPED)
def test_shipped_files_record_no_absolute_machine_path(folder):
    assert machine_paths(ROOT / folder) == []


@pytest.mark.parametrize("planted", [
    '{"dataset": "/root/.cache/ldvrl-bench/datasets/detect-v1"}',
    '{"source_run": "/work/runs/yolo-rgb-v1"}',
    '{"evaluation": {"file": "/home/me/ldvrl/weights/x.onnx"}}',
    '{"note": "made in /tmp/pytest-of-me/x"}',
    '{"run": "/Users/me/runs/x"}',
    '{"run": "C:\\\\Users\\\\me\\\\runs\\\\x"}',
])
def test_a_planted_machine_path_is_found(tmp_path, planted):
    """The check above would fail: the same scan over a copy of ``weights/``'s text files with one path planted."""
    copy = tmp_path / "weights"
    copy.mkdir()
    for p in (ROOT / "weights").iterdir():
        if p.suffix in TEXT_SUFFIXES:
            shutil.copy2(p, copy / p.name)
    assert machine_paths(copy) == []
    (copy / "planted.onnx.manifest.json").write_text(planted + "\n", encoding="utf-8")
    found = machine_paths(copy)
    assert len(found) == 1 and found[0].startswith("weights/planted.onnx.manifest.json:1: ")


@pytest.mark.parametrize("portable", [
    '{"dataset": "$LDVRL_CACHE_DIR/datasets/detect-v1"}',
    '{"source_run": "runs/dqn-s0", "file": "weights/dqn.onnx"}',
    '{"url": "https://example.org/home/x", "regenerate": "--out ~/.cache/ldvrl-bench/datasets/detect-v1"}',
    '{"note": "mAP:\\u00a00.98"}',
])
def test_portable_paths_are_not_flagged(tmp_path, portable):
    (tmp_path / "weights").mkdir()
    (tmp_path / "weights" / "x.json").write_text(portable, encoding="utf-8")
    assert machine_paths(tmp_path / "weights") == []
