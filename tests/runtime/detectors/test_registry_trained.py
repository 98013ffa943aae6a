"""The registry prefers the shipped TRAINED YOLO files; seeded untrained ones stay the fallback (and timing's)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from ldvrl_bench.yolo.cfgs import micro_cfg
from ldvrl_bench.yolo.files import export_onnx_file, init_weights_file
from ldvrl_runtime import paths
from ldvrl_runtime.detectors import DarknetYoloDetector, DetectorOptions, OnnxYoloDetector, build_detector
from ldvrl_runtime.detectors import registry as reg
from ldvrl_runtime.detectors.model_files import sha256_file, sidecar_path


@pytest.fixture(scope="module")
def micro(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Micro YOLO networks (RGB and depth): cfg, seeded weights, ONNX; the stand-ins for trained files."""
    d = tmp_path_factory.mktemp("micro")
    out: dict[str, Path] = {}
    for kind, ch in (("rgb", 3), ("depth", 1)):
        cfg = d / f"micro-{kind}.cfg"
        cfg.write_text(micro_cfg(128, 96, channels=ch, classes=1))
        w = init_weights_file(cfg, seed=1, out_path=d / f"micro-{kind}.weights")
        out[f"{kind}_cfg"], out[f"{kind}_weights"] = cfg, w
        out[f"{kind}_onnx"] = export_onnx_file(cfg, w, d / f"micro-{kind}.onnx", dynamic_size=True)
    return out


@pytest.fixture
def weights(tmp_path, monkeypatch) -> Path:
    """An empty shipped-weights folder named ``weights`` (summaries show ``weights/<file>``) and an empty cache."""
    d = tmp_path / "weights"
    d.mkdir()
    monkeypatch.setenv(paths.ENV_FOLDER["weights"], str(d))
    monkeypatch.setenv(paths.ENV_CACHE_DIR, str(tmp_path / "cache"))
    return d


def _ship(src: Path, folder: Path, name: str, **record) -> Path:
    """Copy ``src`` into ``folder`` as ``name`` with a sidecar holding its sha256 and ``record``."""
    p = folder / name
    shutil.copyfile(src, p)
    sidecar_path(p).write_text(json.dumps({"sha256": sha256_file(p), **record}))
    return p


def test_a_trained_onnx_is_preferred_and_the_summary_says_so(micro, weights):
    p = _ship(micro["rgb_onnx"], weights, "yolov4-tiny-target-rgb.onnx", trained=True)
    files = reg.yolo_files("yolov4-tiny", DetectorOptions(input_kind="rgb"))
    assert (files.source, files.backend, files.onnx, files.seed) == ("trained", "ort", p, None)
    det = build_detector("yolov4-tiny", DetectorOptions(input_kind="rgb"))
    assert isinstance(det, OnnxYoloDetector) and det.file_check["sha256"] == sha256_file(p)
    assert reg.model_summary("yolov4-tiny", DetectorOptions(input_kind="rgb")) == \
        "yolov4-tiny (rgb, ort): trained weights/yolov4-tiny-target-rgb.onnx"


def test_an_explicit_seed_picks_the_seeded_files_even_when_trained_ones_are_shipped(micro, weights, tmp_path):
    _ship(micro["rgb_onnx"], weights, "yolov4-tiny-target-rgb.onnx", trained=True)
    files = reg.yolo_files("yolov4-tiny", DetectorOptions(input_kind="rgb", seed=0))
    assert (files.source, files.seed) == ("seeded", 0)
    assert files.onnx == tmp_path / "cache" / "yolo" / "yolov4-tiny-1cls-rgb.seed0.onnx"
    assert files.label() == "seeded untrained (seed 0: boxes meaningless, for timing)"
    with pytest.raises(FileNotFoundError, match=r"`ldvrl-bench weights ensure --arch yolov4-tiny --classes 1 "
                                                r"--input rgb --seed 0`"):
        build_detector("yolov4-tiny", DetectorOptions(input_kind="rgb", seed=0))


def test_without_a_trained_file_of_that_kind_arch_or_backend_the_seeded_ones_are_used(micro, weights):
    _ship(micro["rgb_onnx"], weights, "yolov4-tiny-target-rgb.onnx", trained=True)
    for opts, arch in ((DetectorOptions(input_kind="depth"), "yolov4-tiny"),  # no trained depth model
                       (DetectorOptions(input_kind="depth", backend="opencv"), "yolov4-tiny"),
                       (DetectorOptions(input_kind="rgb"), "yolov4"),  # a yolov4-tiny file is no yolov4
                       (DetectorOptions(input_kind="rgb", classes=80), "yolov4-tiny")):  # trained: 1 class only
        files = reg.yolo_files(arch, opts)
        assert (files.source, files.seed) == ("seeded", 0), (arch, opts)


def test_given_files_beat_trained_ones(micro, weights):
    _ship(micro["rgb_onnx"], weights, "yolov4-tiny-target-rgb.onnx", trained=True)
    files = reg.yolo_files("yolov4-tiny", DetectorOptions(input_kind="rgb", onnx=str(micro["rgb_onnx"])))
    assert (files.source, files.onnx) == ("given", micro["rgb_onnx"])
    assert files.label() == f"given {micro['rgb_onnx']}"


def test_untrained_or_unlabelled_files_are_not_trained_models(micro, weights):
    _ship(micro["rgb_onnx"], weights, "yolov4-tiny-target-rgb.onnx", trained=False)
    _ship(micro["rgb_onnx"], weights, "yolov4-tiny-rgb-depth.onnx", trained=True)  # which kind? neither
    _ship(micro["rgb_onnx"], weights, "tiny-target-rgb.onnx", trained=True)  # which architecture? none
    _ship(micro["rgb_onnx"], weights, "yolov4-tiny-other-rgb.onnx")  # no "trained" at all
    assert reg.trained_models() == []


def test_the_dir_manifest_entry_alone_marks_a_trained_file_and_records_beat_names(micro, weights):
    p = weights / "yolov4-tiny-a.onnx"
    shutil.copyfile(micro["depth_onnx"], p)
    (weights / "manifest.json").write_text(json.dumps({"files": {p.name: {
        "sha256": sha256_file(p), "trained": True, "arch": "yolov4-tiny", "input_kind": "depth", "map50": 0.97}}}))
    (m,) = reg.trained_models()
    assert (m.arch, m.input_kind, m.backend, m.path, m.record["map50"]) == ("yolov4-tiny", "depth", "ort", p, 0.97)
    assert reg.yolo_files("yolov4-tiny", DetectorOptions(input_kind="depth")).source == "trained"


def test_a_trained_darknet_weights_file_runs_on_opencv_with_its_cfg(micro, weights):
    shutil.copyfile(micro["rgb_cfg"], weights / "yolov4-tiny-target-rgb.cfg")
    # the sidecar names the cfg where it was trained (a path that does not exist here): found by name
    w = _ship(micro["rgb_weights"], weights, "yolov4-tiny-target-rgb.weights", trained=True,
              cfg="/elsewhere/yolov4-tiny-target-rgb.cfg")
    files = reg.yolo_files("yolov4-tiny", DetectorOptions(input_kind="rgb", backend="opencv"))
    assert (files.source, files.weights, files.cfg) == ("trained", w, weights / "yolov4-tiny-target-rgb.cfg")
    det = build_detector("yolov4-tiny", DetectorOptions(input_kind="rgb", backend="opencv"))
    assert isinstance(det, DarknetYoloDetector)


def test_opencv_runs_a_shipped_trained_onnx_through_its_regenerated_darknet_weights(micro, weights, tmp_path):
    from ldvrl_bench.yolo.ship import darknet_from_onnx

    onnx = _ship(micro["rgb_onnx"], weights, "yolov4-tiny-target-rgb.onnx", trained=True,
                 cfg="yolov4-tiny-target-rgb.cfg")
    shutil.copyfile(micro["rgb_cfg"], weights / "yolov4-tiny-target-rgb.cfg")
    opts = DetectorOptions(input_kind="rgb", backend="opencv")
    files = reg.yolo_files("yolov4-tiny", opts)
    regenerated = tmp_path / "cache" / "yolo" / "yolov4-tiny-target-rgb.weights"
    assert (files.source, files.weights, files.cfg, files.from_onnx) == (
        "trained", regenerated, weights / "yolov4-tiny-target-rgb.cfg", onnx)
    assert files.label() == f"trained {regenerated} (regenerated from weights/yolov4-tiny-target-rgb.onnx)"
    with pytest.raises(FileNotFoundError, match=r"create them with `ldvrl-bench darknet-detector --onnx "
                                                r".*weights/yolov4-tiny-target-rgb\.onnx`"):
        build_detector("yolov4-tiny", opts)
    assert darknet_from_onnx(onnx) == regenerated
    assert isinstance(build_detector("yolov4-tiny", opts), DarknetYoloDetector)
    _ship(micro["rgb_onnx"], weights, "yolov4-tiny-target-rgb.onnx", trained=True, note="re-shipped")  # same bytes
    assert isinstance(build_detector("yolov4-tiny", opts), DarknetYoloDetector)
    other = _ship(micro["depth_onnx"], weights, "yolov4-tiny-target-rgb.onnx", trained=True)  # another file
    with pytest.raises(ValueError, match=rf"{regenerated} was not regenerated from the current {other.name}; "
                                         r"refresh it with `ldvrl-bench darknet-detector --onnx "):
        build_detector("yolov4-tiny", opts)


def test_a_weights_file_without_its_cfg_is_left_out(micro, weights):
    _ship(micro["rgb_weights"], weights, "yolov4-tiny-target-rgb.weights", trained=True)
    assert reg.trained_models() == []


def test_the_first_by_name_wins_among_several(micro, weights):
    _ship(micro["rgb_onnx"], weights, "yolov4-tiny-b-rgb.onnx", trained=True)
    a = _ship(micro["rgb_onnx"], weights, "yolov4-tiny-a-rgb.onnx", trained=True)
    assert reg.find_trained("yolov4-tiny", "rgb", "ort") == reg.trained_models()[0]
    assert reg.find_trained("yolov4-tiny", "rgb", "ort").path == a  # type: ignore[union-attr]


def test_a_trained_file_of_the_wrong_kind_is_refused_when_built(micro, weights):
    _ship(micro["depth_onnx"], weights, "yolov4-tiny-target-rgb.onnx", trained=True)  # says rgb, reads depth
    with pytest.raises(ValueError, match=r"yolov4-tiny-target-rgb\.onnx reads depth frames, not 'rgb'"):
        build_detector("yolov4-tiny", DetectorOptions(input_kind="rgb"))


def test_a_broken_manifest_is_one_clear_error(weights):
    (weights / "manifest.json").write_text("{not json")
    with pytest.raises(ValueError, match=r"manifest\.json: manifest is not a valid JSON object with 'files'"):
        reg.trained_models()


def test_no_folder_means_no_trained_models(tmp_path):
    assert reg.trained_models(tmp_path / "absent") == []
