"""`train-detector --arch yolo11n` end to end with the network unreachable, and the runtime reading its export.

Needs the ultralytics extra, which lives in a venv of its own (README "Ultralytics detectors"); in the main venv
the module is skipped. Run it there::

    ~/venv-ultra/bin/python -m pytest -q tests/yolo/test_ultralytics_train.py
"""

from __future__ import annotations

import importlib.util
import ipaddress
import json
import socket
import sys
from pathlib import Path

import numpy as np
import pytest

if importlib.util.find_spec("ultralytics") is None:
    pytest.skip("ultralytics is not importable here: it needs the ultralytics extra in its own venv "
                "(README: Ultralytics detectors)", allow_module_level=True)

from ldvrl_bench.yolo.ultralytics_train import (  # noqa: E402
    ULTRA_DIR,
    UltralyticsTrainConfig,
    evaluate_ultralytics_onnx,
    import_ultralytics,
    ship_ultralytics,
    train_ultralytics,
)
from ldvrl_runtime.detectors.model_files import read_sidecar  # noqa: E402
from ldvrl_runtime.detectors.onnx_ultralytics import OnnxUltralyticsDetector  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from tiny_dataset import write_tiny_dataset  # noqa: E402


def _is_local(host: object) -> bool:
    if host in ("localhost", "", None):
        return True
    try:
        return ipaddress.ip_address(str(host)).is_loopback
    except ValueError:
        return False


@pytest.fixture
def no_network(monkeypatch) -> list[str]:
    """Every non-loopback connect / DNS lookup raises and is recorded (the returned list)."""
    attempts: list[str] = []
    real_connect, real_getaddrinfo = socket.socket.connect, socket.getaddrinfo

    def connect(self, address):  # noqa: ANN001
        host = address[0] if isinstance(address, tuple) else address
        if isinstance(address, tuple) and not _is_local(host):
            attempts.append(f"connect {address}")
            raise OSError("network unreachable (test)")
        return real_connect(self, address)

    def getaddrinfo(host, *args, **kwargs):  # noqa: ANN001
        if not _is_local(host):
            attempts.append(f"getaddrinfo {host}")
            raise socket.gaierror("network unreachable (test)")
        return real_getaddrinfo(host, *args, **kwargs)

    def create_connection(address, *args, **kwargs):  # noqa: ANN001
        if not _is_local(address[0]):
            attempts.append(f"create_connection {address}")
            raise OSError("network unreachable (test)")
        return socket.socket.create_connection(address, *args, **kwargs)  # pragma: no cover

    monkeypatch.setattr(socket.socket, "connect", connect)
    monkeypatch.setattr(socket, "getaddrinfo", getaddrinfo)
    monkeypatch.setattr(socket, "create_connection", create_connection)
    return attempts


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    return write_tiny_dataset(tmp_path_factory.mktemp("tiny") / "data", {"train": 16, "val": 4, "test": 4})


def test_a_run_trains_offline_exports_onnx_and_the_runtime_reads_it(tiny, tmp_path, no_network, monkeypatch):
    monkeypatch.setenv("LDVRL_CACHE_DIR", str(tmp_path / "cache"))
    run = tmp_path / "run"
    res = train_ultralytics(UltralyticsTrainConfig(data=str(tiny), epochs=1, batch=8), run)
    assert no_network == []  # nothing tried to reach the network
    for name in ("config.json", "dataset.yaml", "model.onnx", "model.onnx.manifest.json", "summary.json",
                 f"{ULTRA_DIR}/results.csv", f"{ULTRA_DIR}/weights/best.pt"):
        assert (run / name).is_file(), name
    assert not list(tiny.rglob("*.cache"))  # Ultralytics' label caches went into the run's mirror
    assert list((run / "dataset" / "labels").glob("*.cache"))
    assert (tmp_path / "cache" / "ultralytics" / "Ultralytics" / "settings.json").is_file()  # not ~/.config
    assert res["epochs"] == 1 and res["arch"] == "yolo11n"
    side = read_sidecar(run / "model.onnx")
    assert side is not None and side["trained"] is True and side["arch"] == "yolo11n" and side["input_kind"] == "rgb"
    det = OnnxUltralyticsDetector(run / "model.onnx", intra_op_threads=1)
    assert (det.net_w, det.net_h, det.arch, det.trained, det.layout.classes) == (128, 96, "yolo11n", True, 1)
    shipped = ship_ultralytics(run, "yolo11n-target-rgb", tmp_path / "weights")
    ev = evaluate_ultralytics_onnx(shipped["onnx"], tiny, "test")
    assert ev["n_images"] == 4 and 0.0 <= ev["map50"] <= 1.0
    summary = json.loads((run / "summary.json").read_text())
    assert summary["results"]["params"] > 2_000_000 and summary["config"]["arch"] == "yolo11n"


def test_the_runtime_input_and_raw_output_match_ultralytics_own(tiny, tmp_path, monkeypatch):
    """Our letterbox = Ultralytics' LetterBox (centred, 114 grey) bit for bit, and ORT on the export = the PyTorch
    model on that input (the export decodes; our postprocess only thresholds, maps back and runs NMS)."""
    import cv2
    import torch

    monkeypatch.setenv("LDVRL_CACHE_DIR", str(tmp_path / "cache"))
    run = tmp_path / "run"
    train_ultralytics(UltralyticsTrainConfig(data=str(tiny), epochs=1, batch=8), run)
    ultra = import_ultralytics()
    from ultralytics.data.augment import LetterBox

    det = OnnxUltralyticsDetector(run / "model.onnx", intra_op_threads=1)
    net = ultra.YOLO(str(run / ULTRA_DIR / "weights" / "best.pt")).model.float().eval()
    for png in sorted((tiny / "rgb" / "images" / "test").glob("*.png")):
        bgr = cv2.imread(str(png))
        theirs = LetterBox(new_shape=(96, 128), auto=False, center=True)(image=bgr)  # (96, 128, 3) BGR uint8
        expected = theirs[..., ::-1].transpose(2, 0, 1)[None].astype(np.float32) / 255.0
        ours = det.preprocess(np.ascontiguousarray(bgr[..., ::-1])).copy()
        np.testing.assert_allclose(ours, expected, atol=1e-6)
        with torch.no_grad():
            ref = net(torch.from_numpy(ours))[0].numpy()
        got = det.raw_outputs(np.ascontiguousarray(bgr[..., ::-1]))[0]
        assert got.shape == ref.shape == (1, 5, 252)  # 16x12 + 8x6 + 4x3 cells at 128x96
        np.testing.assert_allclose(got, ref, atol=2e-3, rtol=1e-4)
