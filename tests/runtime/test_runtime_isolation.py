"""The runtime runs every detector with torch, pybullet, gymnasium and ldvrl_bench made unimportable.

A subprocess installs a meta-path finder that raises ImportError for those packages before anything
else is imported, then imports ``ldvrl_runtime`` and runs the segmentation, OpenCV-darknet and ONNX
Runtime detectors on files this (parent) process generated.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

from ldvrl_bench.yolo.cfgs import micro_cfg
from ldvrl_bench.yolo.files import export_onnx_file, init_weights_file

BLOCKED = ("torch", "pybullet", "pybullet_data", "gymnasium", "ldvrl_bench")

BLOCKER = textwrap.dedent("""
    import importlib.abc, json, sys

    BLOCKED = {blocked!r}
    attempts = []

    class Block(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                attempts.append(name)
                raise ImportError(f"{{name}} is blocked: the runtime must not need it")
            return None

    sys.meta_path.insert(0, Block())
""")

CHILD = BLOCKER + textwrap.dedent("""
    import numpy as np
    from ldvrl_runtime.detectors import DarknetYoloDetector, OnnxYoloDetector, SegMaskDetector
    from ldvrl_runtime.timing import time_callable
    from ldvrl_runtime.provenance import result_record

    seg = np.zeros((72, 128), dtype=np.int32)
    seg[10:20, 30:40] = 5
    out = {{"seg": SegMaskDetector(target_id=5).detect(seg).as_box().tolist()}}
    depth = np.full((72, 128), 6.0, dtype=np.float32)
    cv = DarknetYoloDetector({cfg!r}, {weights!r}, conf_threshold=0.05)
    ox = OnnxYoloDetector({onnx!r}, conf_threshold=0.05)
    out["darknet"] = cv.detect(depth).as_box().tolist()
    out["onnx"] = ox.detect(depth).as_box().tolist()
    out["timed"] = time_callable(lambda: ox.detect(depth), warmup=1, min_runs=2, min_time_s=0).n
    result_record("isolation", out)
    out["loaded"] = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
    out["attempts"] = attempts
    print(json.dumps(out))
""")


def test_runtime_detectors_run_without_torch_pybullet_gymnasium_or_the_toolkit(tmp_path):
    cfg = tmp_path / "micro.cfg"
    cfg.write_text(micro_cfg(128, 96, channels=1, classes=1))
    weights = init_weights_file(cfg, 0, tmp_path / "micro.weights")
    onnx = export_onnx_file(cfg, weights, tmp_path / "micro.onnx", dynamic_size=True)
    code = CHILD.format(blocked=BLOCKED, cfg=str(cfg), weights=str(weights), onnx=str(onnx))
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["seg"] == [30.0, 10.0, 40.0, 20.0]
    assert max(abs(a - b) for a, b in zip(out["darknet"], out["onnx"], strict=True)) <= 1.0
    assert out["timed"] == 2
    assert out["loaded"] == []
    # Third-party libraries may probe for torch and fall back; the runtime itself never reaches for these.
    assert not [a for a in out["attempts"] if a.split(".")[0] in ("ldvrl_bench", "pybullet", "gymnasium")]


def test_the_blocker_really_blocks():
    """The child's finder must make a blocked import fail (else the test above proves nothing)."""
    code = BLOCKER.format(blocked=BLOCKED) + textwrap.dedent("""
        try:
            import torch  # noqa: F401
        except ImportError as exc:
            print("blocked:", exc)
    """)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert "blocked: torch is blocked" in res.stdout


RUN_CHILD = BLOCKER + textwrap.dedent("""
    sys.argv = ["ldvrl-run", "--model", {model!r}, "--source", {rec!r}, "--json", "--no-progress"]
    from ldvrl_runtime.cli import main
    try:
        main()
    except SystemExit as exc:
        code = exc.code
    loaded = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
    print(json.dumps({{"exit": code, "loaded": loaded, "attempts": attempts}}), file=sys.stderr)
""")


def test_ldvrl_run_replays_a_recording_without_torch_pybullet_gymnasium_or_the_toolkit(tmp_path):
    from policy_models import write_policy
    from run_fixtures import known_recording

    model = write_policy(tmp_path / "p.onnx")
    rec = known_recording(tmp_path / "rec.npz")
    code = RUN_CHILD.format(blocked=BLOCKED, model=str(model), rec=str(rec))
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    child = json.loads(res.stderr.strip().splitlines()[-1])
    assert child["exit"] == 0, res.stderr
    assert child["loaded"] == []
    assert not [a for a in child["attempts"] if a.split(".")[0] in ("ldvrl_bench", "pybullet", "gymnasium")]
    out = json.loads(res.stdout)
    assert out["agreement"] == 0.75 and out["episodes"] == 2 and out["stages"]["infer"]["n"] == 4
