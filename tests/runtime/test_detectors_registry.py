"""THE detector registry: names, the frames each detector reads, backends, and building from options."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ldvrl_bench.yolo.cfgs import micro_cfg
from ldvrl_bench.yolo.files import export_onnx_file, init_weights_file
from ldvrl_runtime.detectors import (
    DarknetYoloDetector,
    DetectorEntry,
    DetectorOptions,
    InputKind,
    OnnxYoloDetector,
    SegMaskDetector,
    build_detector,
    detector_names,
    get_detector,
    register,
)
from ldvrl_runtime.detectors import registry as reg
from ldvrl_runtime.frames import FRAME_KINDS, INPUT_KINDS


@pytest.fixture(scope="module")
def micro_rgb(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("micro")
    cfg = d / "micro-rgb.cfg"
    cfg.write_text(micro_cfg(128, 96, channels=3, classes=2))
    weights = init_weights_file(cfg, seed=0, out_path=d / "micro-rgb.weights")
    return {"cfg": cfg, "weights": weights, "onnx": export_onnx_file(cfg, weights, d / "micro-rgb.onnx",
                                                                       dynamic_size=True)}


def test_the_builtin_detectors_and_what_they_read():
    assert detector_names()[:3] == ("seg", "yolov4-tiny", "yolov4")
    seg, tiny = get_detector("seg"), get_detector("yolov4-tiny")
    assert seg.input_kinds == ("segmentation",) and seg.backends == ("numpy",)
    assert tiny.input_kinds == INPUT_KINDS == ("depth", "rgb") and tiny.backends == ("ort", "opencv")
    assert seg.frame_kind(DetectorOptions(input_kind="rgb")) == "segmentation"  # seg ignores input_kind
    assert tiny.frame_kind(DetectorOptions(input_kind="rgb")) == "rgb"
    assert tiny.backend(DetectorOptions()) == "ort"


def test_one_list_of_frame_kinds():
    assert tuple(k.value for k in InputKind) == FRAME_KINDS == ("depth", "rgb", "segmentation")


def test_unknown_names_kinds_and_backends_are_one_clear_value_error():
    with pytest.raises(ValueError, match=r"unknown detector 'yolo9'; choose from seg, yolov4-tiny, yolov4"):
        get_detector("yolo9")
    with pytest.raises(ValueError, match=r"'yolov4' reads depth or rgb frames, got input 'segmentation'"):
        build_detector("yolov4", DetectorOptions(input_kind="segmentation"))
    with pytest.raises(ValueError, match=r"runs on backend ort or opencv, got 'tensorrt'"):
        build_detector("yolov4-tiny", DetectorOptions(backend="tensorrt"))
    with pytest.raises(ValueError, match="target_id"):
        build_detector("seg")
    with pytest.raises(ValueError, match=r"classes must be one of \(1, 80\)"):
        build_detector("yolov4-tiny", DetectorOptions(classes=3))


def test_seg_is_built_with_the_target_id():
    det = build_detector("seg", DetectorOptions(target_id=7))
    assert isinstance(det, SegMaskDetector) and det.input_kind is InputKind.SEGMENTATION
    mask = np.zeros((72, 128), dtype=np.int32)
    mask[10:20, 30:34] = 7
    box = det.detect(mask)
    assert box is not None and (box.x1, box.y1, box.x2, box.y2) == (30.0, 10.0, 34.0, 20.0)


def test_yolo_files_default_to_the_shipped_cfg_and_the_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("LDVRL_CACHE_DIR", str(tmp_path / "cache"))
    weights, onnx = reg.generated_model_paths("weights/yolov4-tiny-1cls-rgb.cfg", 3)
    assert weights == tmp_path / "cache" / "yolo" / "yolov4-tiny-1cls-rgb.seed3.weights"
    assert onnx == tmp_path / "cache" / "yolo" / "yolov4-tiny-1cls-rgb.seed3.onnx"
    with pytest.raises(FileNotFoundError, match=r"yolov4-tiny-1cls-rgb\.seed3\.onnx.*`ldvrl-bench weights ensure "
                                                r"--arch yolov4-tiny --classes 1 --input rgb --seed 3`"):
        build_detector("yolov4-tiny", DetectorOptions(input_kind="rgb", seed=3))
    with pytest.raises(FileNotFoundError, match=r"yolov4-1cls-depth\.seed0\.weights.*weights ensure --arch yolov4 "):
        build_detector("yolov4", DetectorOptions(backend="opencv"))


def test_a_given_cfg_without_generated_files_names_the_init_and_export_commands(micro_rgb, tmp_path, monkeypatch):
    monkeypatch.setenv("LDVRL_CACHE_DIR", str(tmp_path))
    with pytest.raises(FileNotFoundError, match=r"micro-rgb\.seed0\.onnx.*`ldvrl-bench weights export-onnx --cfg CFG"):
        build_detector("yolov4-tiny", DetectorOptions(input_kind="rgb", cfg=str(micro_rgb["cfg"])))
    with pytest.raises(FileNotFoundError, match=r"`ldvrl-bench weights init --cfg .*micro-rgb\.cfg --seed 0 --out "):
        build_detector("yolov4-tiny", DetectorOptions(input_kind="rgb", backend="opencv", cfg=str(micro_rgb["cfg"])))


def test_yolo_on_given_files_for_both_backends(micro_rgb):
    ort_det = build_detector("yolov4-tiny", DetectorOptions(input_kind="rgb", onnx=str(micro_rgb["onnx"]), threads=1,
                                                            size=(256, 160)))
    assert isinstance(ort_det, OnnxYoloDetector) and ort_det.input_kind is InputKind.RGB
    assert (ort_det.net_w, ort_det.net_h, ort_det.intra_op_threads, ort_det.allow_spinning) == (256, 160, 1, False)
    files = {"cfg": str(micro_rgb["cfg"]), "weights": str(micro_rgb["weights"])}
    cv_det = build_detector("yolov4-tiny", DetectorOptions(input_kind="rgb", backend="opencv", threads=1, **files))
    assert isinstance(cv_det, DarknetYoloDetector) and cv_det.threads == 1
    cv_256 = build_detector("yolov4-tiny", DetectorOptions(input_kind="rgb", backend="opencv", threads=1,
                                                           size=(256, 160), **files))
    frame = np.random.default_rng(0).integers(0, 256, (72, 128, 3), dtype=np.uint8)
    for a, b in zip(ort_det.raw_outputs(frame), cv_256.raw_outputs(frame), strict=True):  # the same network
        np.testing.assert_allclose(a, b, atol=1e-4)


def test_register_adds_a_detector_once():
    entry = DetectorEntry("test-constant", ("depth",), ("numpy",), lambda o: SegMaskDetector(target_id=1), "test")
    try:
        register(entry)
        assert "test-constant" in detector_names()
        assert isinstance(build_detector("test-constant"), SegMaskDetector)
        with pytest.raises(ValueError, match="already registered"):
            register(entry)
        with pytest.raises(ValueError, match="input_kinds"):
            register(DetectorEntry("test-bad", ("thermal",), ("numpy",), entry.build, "bad"))
    finally:
        reg._REGISTRY.pop("test-constant", None)


def test_shipped_cfg_name_is_the_naming_rule_of_weights():
    assert reg.shipped_cfg_name("yolov4-tiny", 80, "rgb") == "yolov4-tiny-80cls-rgb.cfg"
    with pytest.raises(ValueError, match="input_kind must be one of"):
        reg.shipped_cfg_name("yolov4", 1, "segmentation")
