"""Installed, not only checked out: build the wheel, install it into a fresh environment, run the commands
from a folder outside the checkout.

The fresh venv gets the wheel alone (``--no-deps``, no index); the heavy dependencies (torch, pybullet,
onnxruntime...) come from the current environment through a plain path line in a ``.pth`` file, which puts
its site-packages on ``sys.path`` *after* the fresh one and does not run its ``.pth`` files, so the
editable install of this checkout stays invisible. What the commands find must therefore be the wheel's own
files: the shipped cfgs, sample, DQN and manifest (``<venv>/share/ldvrl-bench``), and the cache for what they
generate (``$LDVRL_CACHE_DIR``).

Takes ~35 s (the wheel build, one YOLOv4-tiny export, one evaluation episode, two ldvrl-run runs); marked slow.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: What a fresh clone holds that the wheel build needs (no .venv, .git, runs or caches).
SOURCES = ("pyproject.toml", "README.md", "ldvrl_bench", "runtime", "weights", "datasets")

pytestmark = pytest.mark.slow


def _run(cmd: list[str], cwd: Path, env: dict[str, str], timeout: float = 300) -> subprocess.CompletedProcess[str]:
    res = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout, check=False)
    assert res.returncode == 0, f"{' '.join(cmd)} failed ({res.returncode}):\n{res.stdout}\n{res.stderr}"
    return res


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A fresh venv with the wheel of this working tree installed; returns its paths."""
    base = tmp_path_factory.mktemp("wheel")
    src = base / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "generated", "*.egg-info", "build")
    for name in SOURCES:
        p = ROOT / name
        if p.is_dir():
            shutil.copytree(p, src / name, ignore=ignore)
        else:
            src.mkdir(exist_ok=True)
            shutil.copy2(p, src / name)
    env = {**os.environ, "PIP_DISABLE_PIP_VERSION_CHECK": "1"}
    dist = base / "dist"
    # Build with this environment's setuptools when it has one (no download); else pip's isolated build.
    isolation = [] if importlib.util.find_spec("setuptools") is None else ["--no-build-isolation"]
    _run([sys.executable, "-m", "pip", "wheel", "-q", *isolation, "--no-deps", "-w", str(dist), str(src)], base, env)
    wheel = next(dist.glob("ldvrl_bench-*.whl"))
    env["PIP_NO_INDEX"] = "1"  # the install itself downloads nothing
    venv = base / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], base, env)
    py = venv / "bin" / "python"
    _run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps", str(wheel)], base, env)
    fresh_site = Path(_run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], base,
                           env).stdout.strip())
    (fresh_site / "_ldvrl_test_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    outside = base / "elsewhere"
    outside.mkdir()
    return {"venv": venv, "bin": venv / "bin", "outside": outside, "cache": base / "cache", "site": fresh_site}


def _env(installed: dict[str, Path]) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "LDVRL_WEIGHTS_DIR", "LDVRL_DATASETS_DIR")}
    env.update(PATH=f"{installed['bin']}{os.pathsep}{env.get('PATH', '')}", LDVRL_CACHE_DIR=str(installed["cache"]),
               PYTHONDONTWRITEBYTECODE="1")
    return env


def test_the_installed_package_is_the_wheel_and_finds_its_shipped_files(installed):
    out = _run([str(installed["bin"] / "ldvrl-bench"), "weights", "shipped", "--json"], installed["outside"],
               _env(installed)).stdout
    info = json.loads(out)
    share = installed["venv"] / "share" / "ldvrl-bench"
    assert Path(info["weights_dir"]).resolve() == (share / "weights").resolve()
    assert Path(info["datasets_dir"]).resolve() == (share / "datasets").resolve()
    assert {"manifest.json", "dqn-depth-stack.pt", "dqn-depth-stack.json", "yolov4-tiny-1cls-rgb.cfg"} <= set(
        info["files"])
    assert Path(info["cache_dir"]) == installed["cache"]
    where = _run([str(installed["bin"] / "python"), "-c", "import ldvrl_bench, ldvrl_runtime; "
                  "print(ldvrl_bench.__file__); print(ldvrl_runtime.__file__)"], installed["outside"],
                 _env(installed)).stdout.split()
    assert all(Path(p).is_relative_to(installed["site"]) for p in where), where


def test_detect_runs_from_outside_the_checkout_and_generates_into_the_cache(installed):
    res = _run([str(installed["bin"] / "ldvrl-bench"), "detect", "--method", "yolov4-tiny", "--input", "rgb",
                "--threads", "1", "--warmup", "1", "--min-runs", "3", "--max-runs", "3", "--min-time", "0",
                "--json"], installed["outside"], _env(installed))
    record = json.loads(res.stdout)
    assert record["method"] == "yolov4-tiny" and record["input"] == "rgb" and record["n"] == 3
    generated = sorted(p.name for p in (installed["cache"] / "yolo").iterdir())
    assert "yolov4-tiny-1cls-rgb.seed0.onnx" in generated and "yolov4-tiny-1cls-rgb.seed0.weights" in generated
    assert list(installed["outside"].iterdir()) == []  # nothing written where the command ran


def test_the_shipped_study_specs_are_installed_and_listed_from_outside_the_checkout(installed):
    out = _run([str(installed["bin"] / "ldvrl-bench"), "study", "list"], installed["outside"], _env(installed)).stdout
    assert [line.split(":")[0] for line in out.strip().splitlines()] == ["dqn-vs-ddpg", "input-encoder",
                                                                       "lightweight-hold", "lightweight", "table2"]


def test_evaluate_runs_the_shipped_model_from_outside_the_checkout(installed):
    info = json.loads(_run([str(installed["bin"] / "ldvrl-bench"), "weights", "shipped", "--json"],
                           installed["outside"], _env(installed)).stdout)
    res = _run([str(installed["bin"] / "ldvrl-bench"), "evaluate", "--run", info["files"]["dqn-depth-stack.pt"],
                "--episodes", "1", "--n-boot", "100", "--no-progress", "--json"], installed["outside"],
               _env(installed), timeout=600)
    result = json.loads(res.stdout[res.stdout.index("{"):])  # pybullet prints a banner line first
    assert result["episodes"] == 1 and 0.0 <= result["success_rate"] <= 1.0
    assert list(installed["outside"].iterdir()) == []


def test_ldvrl_run_serves_the_shipped_onnx_on_the_shipped_recording_and_the_sim(installed):
    """The deployable half installed: the shipped ONNX model (manifest-checked), the shipped recording, and
    the simulator source found through the installed ``ldvrl_runtime.sources`` entry point."""
    env = _env(installed)
    info = json.loads(_run([str(installed["bin"] / "ldvrl-bench"), "weights", "shipped", "--json"],
                           installed["outside"], env).stdout)
    if "dqn.onnx" not in info["files"]:
        pytest.skip("weights/dqn.onnx is not shipped in this tree")
    model = info["files"]["dqn.onnx"]
    rec = Path(info["datasets_dir"]) / "dqn-episodes.npz"
    run = str(installed["bin"] / "ldvrl-run")
    if rec.is_file():
        out = json.loads(_run([run, "--model", model, "--source", str(rec), "--sink", "null", "--json",
                               "--no-progress"], installed["outside"], env).stdout)
        assert out["episodes"] >= 1 and out["policy"]["checked_against_manifest"] is True
    res = _run([run, "--model", model, "--episodes", "1", "--sink", "null", "--json", "--no-progress"],
               installed["outside"], env)
    out = json.loads(res.stdout[res.stdout.index("{"):])
    assert out["episodes"] == 1 and 0.0 <= out["success_rate"] <= 1.0
    assert list(installed["outside"].iterdir()) == []


def test_the_installed_runtime_flies_the_shipped_trained_yolo_and_lists_the_mavlink_source(installed):
    """What issues 11-13 added to the install: the trained YOLOv4-tiny among the shipped weights (chosen over the
    seeded one from outside the checkout) and the ``sim-mavlink`` entry point."""
    env = _env(installed)
    info = json.loads(_run([str(installed["bin"] / "ldvrl-bench"), "weights", "shipped", "--json"],
                           installed["outside"], env).stdout)
    if "yolov4-tiny-target-rgb.onnx" not in info["files"]:
        pytest.skip("the trained YOLOv4-tiny is not shipped in this tree")
    run = str(installed["bin"] / "ldvrl-run")
    version = _run([run, "--version"], installed["outside"], env).stdout
    assert "sources: sim, sim-mavlink " in version
    res = _run([run, "--model", info["files"]["dqn.onnx"], "--detector", "yolov4-tiny", "--detector-input", "rgb",
                "--episodes", "1", "--sink", "null", "--json", "--no-progress"], installed["outside"], env)
    out = json.loads(res.stdout[res.stdout.index("{"):])
    assert out["config"]["detector_model"] == "yolov4-tiny (rgb, ort): trained weights/yolov4-tiny-target-rgb.onnx"
    assert out["episodes"] == 1 and list(installed["outside"].iterdir()) == []
