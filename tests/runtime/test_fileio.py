"""THE atomic writes: a failed write changes nothing and leaves no debris; JSON of numpy values."""

import json
import os
from pathlib import Path

import numpy as np
import pytest

from ldvrl_runtime.fileio import (
    atomic_directory,
    atomic_open,
    json_default,
    write_bytes_atomic,
    write_json_atomic,
    write_text_atomic,
)


class Boom(Exception):
    pass


def _names(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def test_write_bytes_and_text_replace_the_file(tmp_path):
    target = tmp_path / "a.bin"
    target.write_bytes(b"old")
    assert write_bytes_atomic(target, b"\x00new") == target
    assert target.read_bytes() == b"\x00new"
    text = tmp_path / "t.txt"
    write_text_atomic(text, "caf\u00e9\n")
    assert text.read_bytes() == b"caf\xc3\xa9\n"  # UTF-8, newline untranslated
    assert _names(tmp_path) == ["a.bin", "t.txt"]


def test_parent_folders_are_created(tmp_path):
    target = tmp_path / "x" / "y" / "z.txt"
    write_text_atomic(target, "hi")
    assert target.read_text() == "hi"


def test_failed_write_leaves_the_old_file_and_no_temp_file(tmp_path):
    target = tmp_path / "model.pt"
    target.write_bytes(b"old contents")
    with pytest.raises(Boom), atomic_open(target, "wb") as fh:
        fh.write(b"half of the new")
        raise Boom
    assert target.read_bytes() == b"old contents"
    assert _names(tmp_path) == ["model.pt"]


def test_failed_first_write_leaves_nothing(tmp_path):
    target = tmp_path / "new.json"
    with pytest.raises(Boom), atomic_open(target, "w") as fh:
        fh.write("{")
        raise Boom
    assert _names(tmp_path) == []


def test_json_that_cannot_be_serialised_leaves_the_old_file(tmp_path):
    target = tmp_path / "r.json"
    target.write_text('{"ok": 1}')
    with pytest.raises(TypeError, match="not JSON serialisable: object"):
        write_json_atomic(target, {"bad": object()})
    assert target.read_text() == '{"ok": 1}'
    assert _names(tmp_path) == ["r.json"]


def test_temporary_file_is_a_hidden_sibling_until_the_rename(tmp_path):
    target = tmp_path / "f.txt"
    with atomic_open(target, "w") as fh:
        fh.write("x")
        assert not target.exists()
        assert _names(tmp_path) == [f".f.txt.tmp{os.getpid()}"]
    assert _names(tmp_path) == ["f.txt"]


@pytest.mark.parametrize("mode", ["r", "rb", "a"])
def test_atomic_open_refuses_a_non_write_mode(tmp_path, mode):
    with pytest.raises(ValueError, match=f"write mode.*got '{mode}'"), atomic_open(tmp_path / "f", mode):
        pass


def test_json_of_numpy_values_and_paths(tmp_path):
    target = tmp_path / "r.json"
    write_json_atomic(target, {"i": np.int64(3), "f": np.float32(0.5), "b": np.bool_(True),
                               "a": np.arange(3, dtype=np.int16), "m": np.eye(2), "p": Path("runs/x")})
    text = target.read_text()
    assert text.endswith("}\n")
    assert json.loads(text) == {"i": 3, "f": 0.5, "b": True, "a": [0, 1, 2], "m": [[1.0, 0.0], [0.0, 1.0]],
                                "p": "runs/x"}
    assert type(json.loads(text)["i"]) is int


def test_json_default_refuses_other_objects():
    with pytest.raises(TypeError, match="set"):
        json_default({1, 2})


def test_atomic_directory_replaces_the_whole_folder(tmp_path):
    ckpt = tmp_path / "checkpoint"
    ckpt.mkdir()
    (ckpt / "old_only.bin").write_bytes(b"1")
    (ckpt / "state.json").write_text("old")
    with atomic_directory(ckpt) as tmp:
        assert tmp != ckpt and tmp.parent == tmp_path and tmp.name.startswith(".")
        (tmp / "state.json").write_text("new")
        (tmp / "replay.npz").write_bytes(b"2")
        assert (ckpt / "state.json").read_text() == "old"  # readers still see the old one
    assert _names(ckpt) == ["replay.npz", "state.json"]  # old_only.bin is gone: replaced whole
    assert (ckpt / "state.json").read_text() == "new"
    assert _names(tmp_path) == ["checkpoint"]  # neither the temp nor the moved-aside old folder remains


def test_atomic_directory_creates_a_new_folder(tmp_path):
    with atomic_directory(tmp_path / "sub" / "ckpt") as tmp:
        (tmp / "a").write_text("a")
    assert _names(tmp_path / "sub") == ["ckpt"]
    assert (tmp_path / "sub" / "ckpt" / "a").read_text() == "a"


def test_exception_inside_atomic_directory_leaves_the_old_folder(tmp_path):
    ckpt = tmp_path / "checkpoint"
    ckpt.mkdir()
    (ckpt / "state.json").write_text("old")
    with pytest.raises(Boom), atomic_directory(ckpt) as tmp:
        (tmp / "state.json").write_text("half")
        raise Boom
    assert _names(ckpt) == ["state.json"]
    assert (ckpt / "state.json").read_text() == "old"
    assert _names(tmp_path) == ["checkpoint"]


def test_atomic_directory_clears_a_stale_temp_folder(tmp_path):
    ckpt = tmp_path / "ckpt"
    stale = tmp_path / f".ckpt.tmp{os.getpid()}"
    stale.mkdir()
    (stale / "debris").write_text("from a killed run")
    with atomic_directory(ckpt) as tmp:
        assert _names(tmp) == []
        (tmp / "a").write_text("a")
    assert _names(ckpt) == ["a"]


def test_check_new_file_refuses_an_existing_file_unless_forced(tmp_path):
    from ldvrl_runtime.fileio import check_new_file

    f = tmp_path / "out.png"
    assert check_new_file(f, force=False) == f  # not there yet: fine
    f.write_bytes(b"user data")
    with pytest.raises(ValueError) as e:
        check_new_file(f, force=False, option="--gif")
    assert str(e.value) == f"--gif {f} exists; pass --force to replace it"
    assert check_new_file(str(f), force=True) == f
    with pytest.raises(ValueError) as e:
        check_new_file(tmp_path, force=True)
    assert str(e.value) == f"--out {tmp_path} is a folder; name a file"
    assert f.read_bytes() == b"user data"  # it only checks


def test_check_new_folder_allows_missing_and_empty_and_refuses_files_and_full_folders(tmp_path):
    from ldvrl_runtime.fileio import check_new_folder

    assert check_new_folder(tmp_path / "new", force=False) == tmp_path / "new"
    (tmp_path / "empty").mkdir()
    assert check_new_folder(tmp_path / "empty", force=False) == tmp_path / "empty"
    full = tmp_path / "full"
    full.mkdir()
    (full / "mine.txt").write_text("mine")
    with pytest.raises(ValueError) as e:
        check_new_folder(full, force=False, option="--models-out")
    assert str(e.value) == f"--models-out {full} already holds files; pass --force to write into it"
    assert check_new_folder(full, force=True) == full
    a_file = tmp_path / "f.json"
    a_file.write_text("{}")
    with pytest.raises(ValueError) as e:
        check_new_folder(a_file, force=True)
    assert str(e.value) == f"--out {a_file} is a file; name a folder"
