"""The base install (``pip install ldvrl-bench``: numpy, OpenCV, ONNX Runtime, Typer, Rich; no extra): every
``--help`` runs, and each command group's command that needs an extra says which in one line and exits 2.

The venv gets the base dependencies from the package index pip is configured with (they are in its cache
or a local mirror) and this working tree through a ``.pth`` line (the code under test, no wheel build), so it
sees exactly the modules a base install has. Skipped when the dependencies cannot be installed here.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import typer

from ldvrl_bench.cli import app

ROOT = Path(__file__).resolve().parents[2]
BASE = ("numpy>=1.24", "opencv-python-headless>=4.10,<5", "onnxruntime>=1.17", "typer>=0.12", "rich>=13")

pytestmark = pytest.mark.slow

#: command group -> a command of it that needs an extra (its arguments get past the option parser).
NEEDS_AN_EXTRA: dict[str, list[str]] = {
    "ablation": ["ablation", "plan"],
    "agent": ["agent", "ship"],
    "bench": ["bench", "env"],
    "dataset": ["dataset", "detect", "--out", "out"],
    "detector": ["detector", "train", "--data", "x", "--out", "out"],
    "env": ["env", "rollout"],
    "evaluate": ["evaluate", "--policy", "random", "--episodes", "1"],
    "export": ["export", "--run", "x", "--out", "x.onnx"],
    "models": ["models"],
    "plot": ["plot", "x", "--out", "x.png"],
    "reproduce": ["reproduce", "--out", "out"],
    "sim": ["sim", "serve"],
    "study": ["study", "list"],
    "suite": ["suite", "choose", "--record", "x"],
    "train": ["train", "--out", "out", "--episodes", "1"],
    "weights": ["weights", "ensure"],
    "detect": ["detect", "--method", "seg"],  # the old spelling the README once used
}
MISSING_LINE = re.compile(r"error: this command needs (\w+), which is not installed: "
                          r"pip install 'ldvrl-bench\[(sim|train|sim,train)\]'")


def _pip(py: Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PIP_DISABLE_PIP_VERSION_CHECK": "1", "PIP_NO_INPUT": "1"}
    return subprocess.run([str(py), "-m", "pip", *args], capture_output=True, text=True, env=env, timeout=300,
                          check=False)


@pytest.fixture(scope="module")
def base_python(tmp_path_factory: pytest.TempPathFactory) -> Path:
    venv = tmp_path_factory.mktemp("base") / "venv"
    made = subprocess.run([sys.executable, "-m", "venv", str(venv)], capture_output=True, text=True, timeout=120,
                          check=False)
    py = venv / "bin" / "python"
    if made.returncode != 0:
        pytest.skip(f"no venv with pip here: {made.stderr.strip()[-200:]}")
    res = _pip(py, "install", "-q", *BASE)
    if res.returncode != 0:
        pytest.skip(f"the base dependencies cannot be installed here: {res.stderr.strip()[-300:]}")
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True).stdout.strip()
    (Path(site) / "_ldvrl_checkout.pth").write_text(f"{ROOT}\n{ROOT / 'runtime'}\n")
    for extra_module in ("torch", "gymnasium", "pybullet", "onnx", "matplotlib"):  # the venv really is bare
        probe = subprocess.run([str(py), "-c", f"import {extra_module}"], capture_output=True, check=False)
        assert probe.returncode != 0, f"{extra_module} is importable in the base venv"
    return py


def _run(py: Path, args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["LDVRL_CACHE_DIR"] = str(cwd / "cache")
    return subprocess.run([str(py), "-m", "ldvrl_bench.cli", *args], cwd=cwd, capture_output=True, text=True,
                          env=env, timeout=120, check=False)


def test_every_command_group_has_a_case():
    group = typer.main.get_command(app)
    names = {n for n, c in group.commands.items() if not c.hidden} | {"detect"}  # type: ignore[attr-defined]
    assert names == set(NEEDS_AN_EXTRA)


@pytest.mark.parametrize("group", sorted(NEEDS_AN_EXTRA))
def test_a_command_needing_an_extra_names_it_in_one_line(group: str, base_python: Path, tmp_path: Path):
    res = _run(base_python, NEEDS_AN_EXTRA[group], tmp_path)
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1, res.stderr
    assert MISSING_LINE.fullmatch(lines[0]), lines[0]
    # torch and the simulator are both missing here: the line names the one install that fixes both
    assert lines[0].endswith("pip install 'ldvrl-bench[sim,train]'"), lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) in ([], ["cache"])  # nothing written


def test_help_runs_in_the_base_install(base_python: Path, tmp_path: Path):
    res = _run(base_python, ["--help"], tmp_path)
    assert res.returncode == 0 and "evaluate" in res.stdout, res.stderr
    res = _run(base_python, ["evaluate", "--help"], tmp_path)
    assert res.returncode == 0 and "--threads" in res.stdout, res.stderr
