"""THE default locations: shipped data (checkout or installed copy) and the cache of generated files."""

from __future__ import annotations

from pathlib import Path

import pytest

from ldvrl_runtime import paths
from ldvrl_runtime.detectors.model_files import check_not_pointer, regenerate_command

ROOT = Path(__file__).resolve().parents[2]


def test_cache_dir_precedence(monkeypatch, tmp_path):
    monkeypatch.setenv("LDVRL_CACHE_DIR", str(tmp_path / "mine"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert paths.cache_dir() == tmp_path / "mine"
    assert paths.yolo_cache_dir() == tmp_path / "mine" / "yolo"
    monkeypatch.delenv("LDVRL_CACHE_DIR")
    assert paths.cache_dir() == tmp_path / "xdg" / "ldvrl-bench"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert paths.cache_dir() == tmp_path / "home" / ".cache" / "ldvrl-bench"


def test_shipped_folders_in_a_checkout_and_their_override(monkeypatch, tmp_path):
    monkeypatch.delenv("LDVRL_WEIGHTS_DIR", raising=False)
    monkeypatch.delenv("LDVRL_DATASETS_DIR", raising=False)
    assert paths.checkout_root() == ROOT
    assert paths.weights_dir() == ROOT / "weights" and paths.datasets_dir() == ROOT / "datasets"
    assert paths.shipped_file("manifest.json") == ROOT / "weights" / "manifest.json"
    monkeypatch.setenv("LDVRL_WEIGHTS_DIR", str(tmp_path))
    assert paths.weights_dir() == tmp_path
    (tmp_path / "a.cfg").write_text("x")
    with pytest.raises(FileNotFoundError, match=r"'dqn\.pt' is not a shipped file in .* \(shipped: a\.cfg\)"):
        paths.shipped_file("dqn.pt")
    with pytest.raises(ValueError, match="shipped folder must be one of"):
        paths.shipped_dir("runs")


def test_pointer_files_are_refused_with_the_fetch_and_regenerate_commands(tmp_path):
    cmd = regenerate_command("onnx", path="m.onnx")
    assert cmd == "ldvrl-bench weights export-onnx --cfg CFG --weights WEIGHTS --out m.onnx --force"
    lfs = tmp_path / "m.onnx"
    lfs.write_text("version https://git-lfs.github.com/spec/v1\noid sha256:ab\nsize 5\n")
    with pytest.raises(ValueError, match=r"git-LFS pointer .* not an ONNX model: run `git lfs pull` or regenerate "
                                         r"it with `ldvrl-bench weights export-onnx"):
        check_not_pointer(lfs, "an ONNX model", cmd)
    annex = tmp_path / "w.weights"
    annex.write_text("/annex/objects/SHA256E-s5--ab.weights\n")
    with pytest.raises(ValueError, match="git-annex pointer, not darknet weights: run `git annex get"):
        check_not_pointer(annex, "darknet weights", cmd)
    link = tmp_path / "gone.npz"
    link.symlink_to(tmp_path / ".git" / "annex" / "objects" / "xx" / "gone.npz")
    with pytest.raises(ValueError, match="git-annex link whose content is not here"):
        check_not_pointer(link, "a frame sample", cmd)
    real = tmp_path / "real.bin"
    real.write_bytes(b"\x00" * 100)
    check_not_pointer(real, "anything", cmd)  # a real file passes
    check_not_pointer(tmp_path / "missing", "anything", cmd)  # missing: the caller's FileNotFoundError
    with pytest.raises(ValueError, match="no regenerate command for 'video'"):
        regenerate_command("video")


def test_portable_path_names_no_folder_of_this_machine(monkeypatch, tmp_path):
    """Inside the checkout: relative to it; inside the cache: ``$LDVRL_CACHE_DIR/...``; else the bare name."""
    cache = tmp_path / "cache"
    monkeypatch.setenv("LDVRL_CACHE_DIR", str(cache))
    pp = paths.portable_path
    assert pp(ROOT / "weights" / "yolo11n-target-rgb.onnx") == "weights/yolo11n-target-rgb.onnx"
    assert pp(str(ROOT / "runs" / "dqn-s0" / "model.pt")) == "runs/dqn-s0/model.pt"
    assert pp(ROOT) == "."
    assert pp(cache / "datasets" / "detect-v1") == "$LDVRL_CACHE_DIR/datasets/detect-v1"
    assert pp(cache) == "$LDVRL_CACHE_DIR"
    # inside neither: the bare name
    assert pp(tmp_path / "elsewhere" / "runs" / "yolo-rgb-v1") == "yolo-rgb-v1"
    assert pp("/nowhere/at/all/u1-yolo11n-rgb/") == "u1-yolo11n-rgb"
    assert pp("C:\\Users\\me\\runs\\yolo-depth-v1") == "yolo-depth-v1"
    # already portable: unchanged (applying it twice changes nothing)
    assert pp("$LDVRL_CACHE_DIR/datasets/detect-v1") == "$LDVRL_CACHE_DIR/datasets/detect-v1"
    # a relative path is the current directory's
    monkeypatch.chdir(ROOT)
    assert pp("weights/dqn.onnx") == "weights/dqn.onnx"
    assert pp(Path("runs") / ".." / "weights" / "dqn.onnx") == "weights/dqn.onnx"
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    assert pp("runs/yolo-rgb-v1") == "yolo-rgb-v1"


def test_portable_path_prefers_the_deeper_of_checkout_and_cache(monkeypatch):
    monkeypatch.setenv("LDVRL_CACHE_DIR", str(ROOT / ".cache-of-a-test"))  # a cache inside the checkout
    assert paths.portable_path(ROOT / ".cache-of-a-test" / "yolo" / "a.onnx") == "$LDVRL_CACHE_DIR/yolo/a.onnx"
    assert paths.portable_path(ROOT / "weights" / "a.onnx") == "weights/a.onnx"


def test_portable_path_follows_links(monkeypatch, tmp_path):
    """A path through a link into the cache is named by where it leads."""
    cache = tmp_path / "cache"
    (cache / "datasets").mkdir(parents=True)
    monkeypatch.setenv("LDVRL_CACHE_DIR", str(cache))
    (tmp_path / "link").symlink_to(cache / "datasets")
    assert paths.portable_path(tmp_path / "link" / "detect-v1") == "$LDVRL_CACHE_DIR/datasets/detect-v1"


def test_shipped_or_given(monkeypatch, tmp_path):
    monkeypatch.setenv("LDVRL_WEIGHTS_DIR", str(tmp_path / "w"))
    (tmp_path / "w").mkdir()
    (tmp_path / "w" / "dqn.onnx").write_bytes(b"x")
    assert paths.shipped_or_given(Path("nowhere/dqn.onnx"), "weights") == tmp_path / "w" / "dqn.onnx"
    assert paths.shipped_or_given(Path("nowhere/other.onnx"), "weights") == Path("nowhere/other.onnx")
    here = tmp_path / "dqn.onnx"
    here.write_bytes(b"y")
    assert paths.shipped_or_given(here, "weights") == here
