"""The YOLO detectors: shared pre/post-processing, OpenCV DNN and ONNX Runtime backends, bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ldvrl_bench.yolo.cfgs import micro_cfg
from ldvrl_bench.yolo.files import export_onnx_file, init_weights_file
from ldvrl_bench.yolo.weights_io import ConvParams, write_darknet_weights
from ldvrl_runtime.detectors import DarknetYoloDetector, Detection, InputKind, OnnxYoloDetector
from ldvrl_runtime.detectors.darknet_cfg import DarknetCfg
from ldvrl_runtime.detectors.model_files import sidecar_path
from ldvrl_runtime.detectors.yolo import YoloDetector, head_candidates, letterbox, nms
from ldvrl_runtime.detectors.yolo_layout import AnchorHead, YoloLayout


@pytest.fixture(scope="module")
def micro(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Micro YOLO files (depth and RGB): cfg, seeded weights, dynamic-size ONNX, fixed-size ONNX."""
    d = tmp_path_factory.mktemp("micro")
    out: dict[str, Path] = {}
    for kind, ch in (("depth", 1), ("rgb", 3)):
        cfg = d / f"micro-{kind}.cfg"
        cfg.write_text(micro_cfg(128, 96, channels=ch, classes=2))
        w = init_weights_file(cfg, seed=1, out_path=d / f"micro-{kind}.weights")
        out[f"{kind}_cfg"], out[f"{kind}_weights"] = cfg, w
        out[f"{kind}_onnx"] = export_onnx_file(cfg, w, d / f"micro-{kind}.onnx", dynamic_size=True)
        out[f"{kind}_onnx_fixed"] = export_onnx_file(cfg, w, d / f"micro-{kind}-fixed.onnx", size=(128, 96))
    return out


def _depth_frame(seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0.5, 25.0, (72, 128)).astype(np.float32)


def _rgb_frame(seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (72, 128, 3), dtype=np.uint8)


# ---------------------------------------------------------------------- letterbox and mapping back
def test_letterbox_128x72_in_128x96_pads_12_rows_without_scaling():
    g = letterbox(128, 72, 128, 96)
    assert (g.scale, g.new_w, g.new_h, g.pad_x, g.pad_y) == (1.0, 128, 72, 0, 12)


def test_letterbox_416_scales_and_centres():
    g = letterbox(128, 72, 416, 416)
    assert g.scale == pytest.approx(3.25)
    assert (g.new_w, g.new_h, g.pad_x, g.pad_y) == (416, 234, 0, 91)


def test_to_frame_inverts_the_letterbox_and_clips():
    g = letterbox(128, 72, 256, 160)  # scale 2, 256x144 centred: pad_y 8
    net = np.array([[2 * 10, 8 + 2 * 5, 2 * 30, 8 + 2 * 25], [-50, -50, 1000, 1000]], dtype=np.float32)
    np.testing.assert_allclose(g.to_frame(net), [[10, 5, 30, 25], [0, 0, 128, 72]])


def test_preprocess_depth_fills_padding_with_far_and_normalises(micro):
    det = DarknetYoloDetector(micro["depth_cfg"], micro["depth_weights"])
    frame = np.full((72, 128), 5.0, dtype=np.float32)
    frame[0, 0] = np.nan
    blob = det.preprocess(frame)
    assert blob.shape == (1, 1, 96, 128)
    np.testing.assert_allclose(blob[0, 0, :12], 1.0)  # padding = max depth
    np.testing.assert_allclose(blob[0, 0, 84:], 1.0)
    np.testing.assert_allclose(blob[0, 0, 12, 1:], 0.25)  # 5 m / 20 m
    assert blob[0, 0, 12, 0] == 1.0  # NaN depth reads as far


def test_preprocess_rgb_is_chw_over_255_with_grey_padding(micro):
    det = OnnxYoloDetector(micro["rgb_onnx"])
    frame = np.zeros((72, 128, 3), dtype=np.uint8)
    frame[..., 0], frame[..., 1], frame[..., 2] = 255, 51, 0
    blob = det.preprocess(frame)
    np.testing.assert_allclose(blob[0, :, 12, 5], [1.0, 0.2, 0.0], atol=1e-6)
    np.testing.assert_allclose(blob[0, :, 0, 0], 0.5)


# ---------------------------------------------------------------------- decoding, NMS
def decode_head(raw: np.ndarray, head: AnchorHead, net_w: int, net_h: int) -> np.ndarray:
    """Reference decoder (every cell, OpenCV's ``[yolo]`` output layout), written out the slow way.

    Rows ordered (row, col, anchor): cx, cy, w, h normalised to the network input, objectness, then
    objectness x class probability; what OpenCV's own [yolo] layer returns.
    """
    a, nc = head.n_anchors, head.classes
    _, _, gh, gw = raw.shape
    r = raw.reshape(a, 5 + nc, gh, gw).astype(np.float64)
    sig = lambda x: 1.0 / (1.0 + np.exp(-x))  # noqa: E731
    rows = []
    for i in range(gh):
        for j in range(gw):
            for k in range(a):
                t = r[k, :, i, j]
                obj = sig(t[4])
                rows.append([(j + (sig(t[0]) - 0.5) * head.scale_x_y + 0.5) / gw,
                             (i + (sig(t[1]) - 0.5) * head.scale_x_y + 0.5) / gh,
                             np.exp(min(t[2], 20.0)) * head.anchors[k, 0] / net_w,
                             np.exp(min(t[3], 20.0)) * head.anchors[k, 1] / net_h, obj,
                             *(sig(t[5:]) * obj)])
    return np.asarray(rows, dtype=np.float32)


def opencv_yolo_layer_outputs(det: DarknetYoloDetector, frame: np.ndarray) -> list[np.ndarray]:
    """OpenCV's own decoded ``[yolo]`` outputs for a frame (an independent decoder to check ours against)."""
    names = [det._layer_output_name(h.layer_index) for h in det.cfg.yolo_heads]
    det.net.setInput(det.preprocess(frame))
    return list(det.net.forward(names))


def test_decode_head_matches_opencv_yolo_layer(micro):
    """Our decoder against OpenCV's own [yolo] implementation (an independent one)."""
    det = DarknetYoloDetector(micro["rgb_cfg"], micro["rgb_weights"])
    frame = _rgb_frame(3)
    raws = det.raw_outputs(frame)
    theirs = opencv_yolo_layer_outputs(det, frame)
    for raw, head, ref in zip(raws, det.cfg.yolo_heads, theirs, strict=True):
        mine = decode_head(raw, head, det.net_w, det.net_h)
        assert mine.shape == ref.shape
        np.testing.assert_allclose(mine[:, :5], ref[:, :5], atol=2e-6)
        # OpenCV zeroes class scores below its region threshold; compare where it kept them.
        kept = ref[:, 5:] > 0
        assert kept.any()
        np.testing.assert_allclose(mine[:, 5:][kept], ref[:, 5:][kept], atol=2e-6)


@pytest.mark.parametrize("target_class", [0, 1, None])
def test_head_candidates_equal_the_thresholded_full_decode(micro, target_class):
    det = DarknetYoloDetector(micro["depth_cfg"], micro["depth_weights"])
    for raw, head in zip(det.raw_outputs(_depth_frame(2)), det.cfg.yolo_heads, strict=True):
        full = decode_head(raw, head, det.net_w, det.net_h)
        scores = full[:, 5:].max(axis=1) if target_class is None else full[:, 5 + target_class]
        want = np.sort(scores[scores >= 0.2])
        xyxy, got, _ = head_candidates(raw, head, det.net_w, det.net_h, target_class, 0.2)
        np.testing.assert_allclose(np.sort(got), want, rtol=1e-6)
        assert want.size > 0
        keep = scores >= 0.2
        ref = full[keep][np.argsort(scores[keep])]
        ref_xyxy = np.stack([(ref[:, 0] - ref[:, 2] / 2) * det.net_w, (ref[:, 1] - ref[:, 3] / 2) * det.net_h,
                             (ref[:, 0] + ref[:, 2] / 2) * det.net_w, (ref[:, 1] + ref[:, 3] / 2) * det.net_h], 1)
        np.testing.assert_allclose(xyxy[np.argsort(got)], ref_xyxy, rtol=1e-5, atol=1e-3)


def test_nms_suppresses_overlaps_and_keeps_best_first():
    # Boxes away from the origin, so that (x2, y2) is not (w, h): box 1 overlaps box 0 (IoU 81 / 119 = 0.68) and
    # not box 2 (x 111 < 120). Read as (x, y, w, h) = (x1, y1, x2, y2), box 1 would reach x 212 and swallow box 2
    # (IoU 0.61): box 2 would be suppressed.
    boxes = np.array([[100, 200, 110, 210], [101, 201, 111, 211], [120, 200, 130, 210]], dtype=np.float32)
    scores = np.array([0.6, 0.9, 0.7], dtype=np.float32)
    assert nms(boxes, scores, 0.1, 0.45).tolist() == [1, 2]
    assert nms(boxes, scores, 0.65, 0.45).tolist() == [1, 2]
    assert nms(boxes, scores, 0.1, 0.99).tolist() == [1, 2, 0]
    assert nms(boxes, scores, 0.75, 0.45).tolist() == [1]  # box 2 (0.7) is below the score threshold
    assert nms(np.empty((0, 4), np.float32), np.empty(0, np.float32), 0.1, 0.5).size == 0


def test_nms_threshold_boundary_on_a_hand_computed_iou():
    # (100, 100)-(120, 120) and (110, 100)-(130, 120): intersection 10 x 20 = 200, union 400 + 400 - 200 = 600,
    # IoU 1/3: suppressed above a 0.33 threshold, kept at 0.34. (As x, y, w, h they would overlap 0.79.)
    boxes = np.array([[100, 100, 120, 120], [110, 100, 130, 120]], dtype=np.float32)
    scores = np.array([0.5, 0.8], dtype=np.float32)
    assert nms(boxes, scores, 0.1, 0.33).tolist() == [1]
    assert nms(boxes, scores, 0.1, 0.34).tolist() == [1, 0]


class _FakeBackend(YoloDetector):
    """A YOLO detector whose 'network' returns hand-made head tensors (tests the post-processing)."""

    name = "fake"

    def __init__(self, layout: DarknetCfg | YoloLayout, outs: list[np.ndarray], **kw: Any) -> None:
        super().__init__(layout.layout() if isinstance(layout, DarknetCfg) else layout, **kw)
        self.outs = outs

    def _forward(self, blob: np.ndarray) -> list[np.ndarray]:
        return self.outs

    def backend_info(self) -> dict[str, Any]:
        return {"backend": "fake"}


def test_postprocess_maps_a_known_head_activation_to_frame_pixels():
    cfg = DarknetCfg(micro_cfg(128, 96, channels=1, classes=2))
    grids = [(96 // h.stride, 128 // h.stride) for h in cfg.layout().heads]
    outs = [np.full((1, 21, gh, gw), -20.0, dtype=np.float32) for gh, gw in grids]
    # Head 1 (stride 16, grid 6x8, anchors 10x14, 23x27, 37x58): anchor 1 at row 3, col 2, target class 1.
    a, row, col = 1, 3, 2
    ch = a * 7
    outs[1][0, ch:ch + 4, row, col] = 0.0   # tx = ty = 0 -> centre of the cell; tw = th = 0 -> the anchor
    outs[1][0, ch + 4, row, col] = 10.0     # objectness ~1
    outs[1][0, ch + 6, row, col] = 10.0     # class 1 ~1
    det = _FakeBackend(cfg, outs, target_class=1)
    found = det.detect(np.full((72, 128), 3.0, dtype=np.float32))
    cx, cy = (col + 0.5) * 16, (row + 0.5) * 16 - 12  # minus the 12-row letterbox padding
    assert found is not None and found.confidence == pytest.approx(1.0, abs=1e-4)
    assert (found.x1, found.y1, found.x2, found.y2) == pytest.approx((cx - 11.5, cy - 13.5, cx + 11.5, cy + 13.5),
                                                                      abs=1e-4)
    assert _FakeBackend(cfg, outs, target_class=0).detect(np.zeros((72, 128), np.float32)) is None
    assert _FakeBackend(cfg, outs, target_class=None).detect(np.zeros((72, 128), np.float32)) is not None


def test_a_detector_from_anchors_and_strides_alone_needs_no_darknet_cfg():
    """An export from another tool describes its heads as anchors + strides: decode, letterbox and NMS apply."""
    layout = YoloLayout.from_anchors([[(20.0, 30.0)]], strides=[32], classes=1, channels=1, default_size=(128, 96),
                                     source="hand-made")
    assert layout.classes == 1 and layout.max_stride == 32 and layout.heads[0].channels == 6
    out = np.full((1, 6, 3, 4), -20.0, dtype=np.float32)  # grid 96/32 x 128/32
    out[0, 0:4, 1, 2] = 0.0  # row 1, col 2: centre of the cell, anchor-sized
    out[0, 4, 1, 2] = out[0, 5, 1, 2] = 10.0
    det = _FakeBackend(layout, [out])
    found = det.detect(np.full((72, 128), 4.0, dtype=np.float32))
    # Centre (2.5 * 32, 1.5 * 32) = (80, 48) in the network; the 128x72 frame sits 12 rows down: y - 12.
    assert found is not None
    assert (found.x1, found.y1, found.x2, found.y2) == pytest.approx((70.0, 21.0, 90.0, 51.0), abs=1e-4)
    assert found.confidence == pytest.approx((1 / (1 + np.exp(-10.0))) ** 2, abs=1e-6)
    assert det.describe()["cfg"] == "hand-made" and det.input_kind is InputKind.DEPTH
    with pytest.raises(ValueError, match="not a multiple of 32"):
        _FakeBackend(layout, [out], size=(100, 96))
    with pytest.raises(ValueError, match="one entry per head"):
        YoloLayout.from_anchors([[(1.0, 1.0)]], strides=[32, 16], classes=1, channels=3, default_size=(64, 64))
    with pytest.raises(ValueError, match="1-channel .* or 3-channel"):
        YoloLayout.from_anchors([[(1.0, 1.0)]], strides=[32], classes=1, channels=2, default_size=(64, 64))


def test_a_box_entirely_in_the_padding_is_dropped():
    cfg = DarknetCfg(micro_cfg(128, 96, channels=1, classes=2))
    outs = [np.full((1, 21, 96 // h.stride, 128 // h.stride), -20.0, dtype=np.float32) for h in cfg.layout().heads]
    outs[1][0, 0:4, 0, 3] = [-20.0, -20.0, -3.0, -3.0]  # tiny box at the very top row: in the padding
    outs[1][0, 4, 0, 3] = outs[1][0, 5, 0, 3] = 10.0
    assert _FakeBackend(cfg, outs).detect(np.zeros((72, 128), np.float32)) is None


# Two heads (strides 32 and 16) on a 128x96 network, 2 anchors each, 2 classes: 2 x (5 + 2) = 14 channels.
TWO_HEADS = YoloLayout.from_anchors([[(20.0, 30.0), (50.0, 10.0)], [(8.0, 8.0), (12.0, 6.0)]], strides=[32, 16],
                                    classes=2, channels=1, default_size=(128, 96), source="two heads",
                                    scale_x_y=[1.2, 1.0])


def _sig(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x))


def _two_head_outputs(second_obj: float) -> list[np.ndarray]:
    """Head 0, anchor 1, row 1, col 1: tx = ln 3, ty = 0, tw = ln 2, th = ln 0.5, objectness 2, class 1 logit 3.
    Head 1, anchor 0, row 4, col 1: t = 0, objectness ``second_obj``, class 1 logit 3. Everything else -20."""
    h0 = np.full((1, 14, 3, 4), -20.0, dtype=np.float32)
    h0[0, 7:14, 1, 1] = [math.log(3.0), 0.0, math.log(2.0), math.log(0.5), 2.0, -20.0, 3.0]
    h1 = np.full((1, 14, 6, 8), -20.0, dtype=np.float32)
    h1[0, 0:7, 4, 1] = [0.0, 0.0, 0.0, 0.0, second_obj, -20.0, 3.0]
    return [h0, h1]


# A 200x90 frame in the 128x96 network: scale min(128/200, 96/90) = 0.64, 128 x round(57.6) = 58 rows, pad_y = 19.
# Head 0 box: cx = (1 + (0.75 - 0.5) * 1.2 + 0.5) * 32 = 57.6, cy = (1 + 0 + 0.5) * 32 = 48, w = 2 * 50 = 100,
#   h = 0.5 * 10 = 5 -> network (7.6, 45.5, 107.6, 50.5) -> frame x / 0.64 = (11.875, 168.125),
#   y: (45.5 - 19) * 90 / 58 = 41.1207, (50.5 - 19) * 90 / 58 = 48.8793 (rows scale by 58/90, what the resize did);
#   score sigmoid(2) * sigmoid(3).
# Head 1 box: cx = 1.5 * 16 = 24, cy = 4.5 * 16 = 72, w = h = 8 -> network (20, 68, 28, 76)
#   -> frame (31.25, (68 - 19) * 90 / 58, 43.75, (76 - 19) * 90 / 58) = (31.25, 76.0345, 43.75, 88.4483).
FIRST = (7.6 / 0.64, 26.5 * 90 / 58, 107.6 / 0.64, 31.5 * 90 / 58)
SECOND = (20 / 0.64, 49 * 90 / 58, 28 / 0.64, 57 * 90 / 58)


def test_decode_sigmoid_anchors_strides_and_letterbox_by_hand():
    det = _FakeBackend(TWO_HEADS, _two_head_outputs(second_obj=1.0), target_class=None, conf_threshold=0.5)
    found = det.detect_all(np.full((90, 200), 5.0, dtype=np.float32))
    assert len(found) == 2
    assert found[0].as_box().tolist() == pytest.approx(FIRST, abs=1e-3)
    assert found[0].confidence == pytest.approx(_sig(2.0) * _sig(3.0), rel=1e-6)
    assert found[1].as_box().tolist() == pytest.approx(SECOND, abs=1e-3)
    assert found[1].confidence == pytest.approx(_sig(1.0) * _sig(3.0), rel=1e-6)
    # class 0 is the target: its probability is sigmoid(-20), nothing passes
    assert _FakeBackend(TWO_HEADS, _two_head_outputs(1.0), target_class=0).detect(np.zeros((90, 200), np.float32)) \
        is None


@pytest.mark.parametrize("second_obj, want", [(1.0, FIRST), (5.0, SECOND)])
def test_detect_returns_the_highest_scoring_box(second_obj, want):
    """Two separate boxes (no NMS between them): ``detect`` is the best one, whichever head it came from."""
    det = _FakeBackend(TWO_HEADS, _two_head_outputs(second_obj), target_class=1)
    best = det.detect(np.full((90, 200), 5.0, dtype=np.float32))
    assert best is not None and best.as_box().tolist() == pytest.approx(want, abs=1e-3)
    assert best.confidence == pytest.approx(_sig(max(2.0, second_obj)) * _sig(3.0), rel=1e-6)


# ---------------------------------------------------------------------- a hand-weighted network, real backends
#: A depth YOLO whose output is known by hand: conv 1x1 (w -1, b 1) turns normalised depth d into nearness 1 - d;
#: five 2x2 max-pools give the nearest pixel of each 32x32 cell (grid 4 x 3); the head conv (1 anchor 20x30, 1 class)
#: has zero weights except objectness = 40 * nearness - 20, and biases tx = ln 3, ty = -ln 3, tw = ln 1.5, th = 0,
#: class logit 10. So a cell whose nearest point is at 8 m (d 0.4, nearness 0.6) has objectness logit 4, at 9 m
#: (nearness 0.55) logit 2, at 20 m logit -20.
HAND_CFG = ("[net]\nbatch=1\nsubdivisions=1\nwidth=128\nheight=96\nchannels=1\n\n"
            "[convolutional]\nfilters=1\nsize=1\nstride=1\npad=1\nactivation=linear\n\n"
            + "[maxpool]\nsize=2\nstride=2\n\n" * 5
            + "[convolutional]\nfilters=6\nsize=1\nstride=1\npad=1\nactivation=linear\n\n"
            "[yolo]\nmask=0\nanchors=20,30\nclasses=1\nnum=1\nscale_x_y=1.0\n")


@pytest.fixture(scope="module")
def hand_model(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("hand")
    cfg_path = d / "hand.cfg"
    cfg_path.write_text(HAND_CFG)
    cfg = DarknetCfg.from_file(cfg_path)
    nearness = ConvParams(biases=np.array([1.0], np.float32), weights=np.full((1, 1, 1, 1), -1.0, np.float32))
    head = ConvParams(biases=np.array([math.log(3), -math.log(3), math.log(1.5), 0.0, -20.0, 10.0], np.float32),
                      weights=np.array([0, 0, 0, 0, 40, 0], np.float32).reshape(6, 1, 1, 1))
    weights = write_darknet_weights(d / "hand.weights", cfg, [nearness, head])
    return {"cfg": cfg_path, "weights": weights, "onnx": export_onnx_file(cfg_path, weights, d / "hand.onnx")}


def _two_targets(left_m: float, right_m: float) -> np.ndarray:
    """A 128x72 depth frame at 20 m with two 32x32 blocks: frame rows 20-51 (network rows 32-63, grid row 1) at
    columns 32-63 (grid col 1) and 64-95 (grid col 2)."""
    f = np.full((72, 128), 20.0, dtype=np.float32)
    f[20:52, 32:64], f[20:52, 64:96] = left_m, right_m
    return f


# Grid row 1: cy = (1 + sigmoid(-ln 3)) * 32 = 1.25 * 32 = 40 -> frame 40 - 12 = 28, h 30 -> y 13..43.
# Col 1: cx = (1 + sigmoid(ln 3)) * 32 = 56, w 1.5 * 20 = 30 -> x 41..71; col 2: cx = 88 -> x 73..103.
LEFT_BOX, RIGHT_BOX = (41.0, 13.0, 71.0, 43.0), (73.0, 13.0, 103.0, 43.0)
SCORE_8M, SCORE_9M = _sig(4.0) * _sig(10.0), _sig(2.0) * _sig(10.0)  # 0.981969, 0.880757


@pytest.mark.parametrize("backend", ["opencv", "ort"])
@pytest.mark.parametrize("left_m, right_m, best, other",
                         [(8.0, 9.0, LEFT_BOX, RIGHT_BOX), (9.0, 8.0, RIGHT_BOX, LEFT_BOX)])
def test_a_hand_weighted_network_finds_the_nearest_target_through_the_real_backend(hand_model, backend, left_m,
                                                                                   right_m, best, other):
    det = (DarknetYoloDetector(hand_model["cfg"], hand_model["weights"]) if backend == "opencv"
           else OnnxYoloDetector(hand_model["onnx"]))
    frame = _two_targets(left_m, right_m)
    found = det.detect(frame)
    assert found is not None
    assert found.as_box().tolist() == pytest.approx(best, abs=1e-3)
    assert found.confidence == pytest.approx(SCORE_8M, abs=1e-5)
    every = det.detect_all(frame)
    assert [d.as_box().tolist() for d in every] == [pytest.approx(best, abs=1e-3), pytest.approx(other, abs=1e-3)]
    assert [d.confidence for d in every] == pytest.approx([SCORE_8M, SCORE_9M], abs=1e-5)
    assert det.detect(np.full((72, 128), 20.0, dtype=np.float32)) is None  # nothing near: no detection


# ---------------------------------------------------------------------- letterbox round trip (property)
@settings(max_examples=200, deadline=None, derandomize=True)
@given(frame_w=st.integers(1, 700), frame_h=st.integers(1, 700), net_w=st.integers(1, 20).map(lambda k: 32 * k),
       net_h=st.integers(1, 20).map(lambda k: 32 * k), corners=st.tuples(*[st.floats(0.0, 1.0)] * 4))
def test_letterbox_unmap_inverts_the_resize(frame_w, frame_h, net_w, net_h, corners):
    """A frame box, mapped the way the resize moves pixel edges (x * new_w / frame_w + pad_x, same in y), comes back
    within 1e-4 px: the letterbox for any frame and network size, not only the shipped 128x72 in 128x96."""
    g = letterbox(frame_w, frame_h, net_w, net_h)
    assert 1 <= g.new_w <= net_w and 1 <= g.new_h <= net_h and g.pad_x >= 0 and g.pad_y >= 0
    u = sorted(corners[0::2])
    v = sorted(corners[1::2])
    box = np.array([[u[0] * frame_w, v[0] * frame_h, u[1] * frame_w, v[1] * frame_h]], dtype=np.float64)
    net = box.copy()
    net[:, 0::2] = box[:, 0::2] * g.new_w / frame_w + g.pad_x
    net[:, 1::2] = box[:, 1::2] * g.new_h / frame_h + g.pad_y
    # float64 in: a float32 network coordinate near 544 alone carries 3e-5 px, x7 when the frame was shrunk 7 times
    np.testing.assert_allclose(g.to_frame(net), box, atol=1e-4, rtol=0)


def test_letterbox_of_a_non_square_non_multiple_frame_by_hand():
    # 200x90 in 128x96: scale 0.64, 128 x round(57.6) = 58 rows, pad_y (96 - 58) // 2 = 19
    g = letterbox(200, 90, 128, 96)
    assert (g.new_w, g.new_h, g.pad_x, g.pad_y) == (128, 58, 0, 19)
    # the bottom-right frame corner (200, 90) is network (128, 19 + 58 = 77)
    np.testing.assert_allclose(g.to_frame(np.array([[0, 19, 128, 77]], np.float32)), [[0, 0, 200, 90]], atol=1e-4)
    # 75x50 in 64x32: scale min(0.853, 0.64) = 0.64, 48 x 32, pad_x (64 - 48) // 2 = 8
    g = letterbox(75, 50, 64, 32)
    assert (g.new_w, g.new_h, g.pad_x, g.pad_y) == (48, 32, 8, 0)
    np.testing.assert_allclose(g.to_frame(np.array([[8, 0, 56, 32]], np.float32)), [[0, 0, 75, 50]], atol=1e-4)


# ---------------------------------------------------------------------- backends agree
@pytest.mark.parametrize("kind", ["depth", "rgb"])
def test_opencv_and_ort_agree_on_raw_outputs_and_boxes(micro, kind):
    cv = DarknetYoloDetector(micro[f"{kind}_cfg"], micro[f"{kind}_weights"], conf_threshold=0.05, threads=1)
    ox = OnnxYoloDetector(micro[f"{kind}_onnx"], conf_threshold=0.05, intra_op_threads=1)
    assert cv.input_kind is ox.input_kind is InputKind(kind)
    n_boxes = 0
    for seed in range(3):
        frame = _depth_frame(seed) if kind == "depth" else _rgb_frame(seed)
        for a, b in zip(cv.raw_outputs(frame), ox.raw_outputs(frame), strict=True):
            assert a.shape == b.shape
            np.testing.assert_allclose(a, b, atol=1e-4)
        da, db = cv.detect_all(frame), ox.detect_all(frame)
        assert len(da) == len(db)
        n_boxes += len(da)
        for p, q in zip(da, db, strict=True):
            assert np.abs(p.as_box() - q.as_box()).max() <= 1.0
            assert p.confidence == pytest.approx(q.confidence, abs=1e-4)
    assert n_boxes > 0  # the comparison was not vacuous


def test_fixed_size_onnx_matches_dynamic(micro):
    frame = _rgb_frame(5)
    a = OnnxYoloDetector(micro["rgb_onnx"]).raw_outputs(frame)
    b = OnnxYoloDetector(micro["rgb_onnx_fixed"]).raw_outputs(frame)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(x, y, atol=1e-5)


@pytest.mark.parametrize("size", [(128, 96), (256, 160), (416, 416)])
def test_other_network_sizes_run_and_agree(micro, size):
    cv = DarknetYoloDetector(micro["rgb_cfg"], micro["rgb_weights"], size=size, conf_threshold=0.05)
    ox = OnnxYoloDetector(micro["rgb_onnx"], size=size, conf_threshold=0.05)
    frame = _rgb_frame(1)
    outs = cv.raw_outputs(frame)
    assert outs[0].shape[2:] == (size[1] // 32, size[0] // 32)
    for a, b in zip(outs, ox.raw_outputs(frame), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-4)
    a, b = cv.detect(frame), ox.detect(frame)
    assert a is not None and b is not None  # untrained weights at threshold 0.05 always leave some box
    assert np.abs(a.as_box() - b.as_box()).max() <= 1.0 and a.confidence == pytest.approx(b.confidence, abs=1e-4)
    assert 0 <= a.x1 < a.x2 <= 128 and 0 <= a.y1 < a.y2 <= 72


def test_describe_records_backend_and_threads(micro):
    cv = DarknetYoloDetector(micro["rgb_cfg"], micro["rgb_weights"], threads=1, winograd=False)
    d = cv.describe()
    assert (d["backend"], d["threads"], d["winograd"], d["size"], d["trained"]) == ("opencv", 1, False, "128x96", False)
    ox = OnnxYoloDetector(micro["rgb_onnx"], intra_op_threads=1, graph_optimization_level="basic")
    d = ox.describe()
    assert (d["backend"], d["intra_op_threads"], d["graph_optimization_level"]) == ("ort", 1, "basic")
    assert d["trained"] is False and d["input_kind"] == "rgb"


# ---------------------------------------------------------------------- bad input
@pytest.mark.parametrize("frame, match", [
    (np.zeros((72, 128, 3), dtype=np.uint8), "use an RGB cfg"),
    (np.zeros((72, 128), dtype=np.uint8), "floating-point depth"),
    (np.zeros((72, 128, 1), dtype=np.float32), "floating-point depth"),
    (np.zeros((0, 128), dtype=np.float32), "empty frame"),
])
def test_depth_detector_rejects_bad_frames(micro, frame, match):
    det = OnnxYoloDetector(micro["depth_onnx"])
    with pytest.raises(ValueError, match=match):
        det.detect(frame)


@pytest.mark.parametrize("frame, match", [
    (np.zeros((72, 128), dtype=np.float32), "use a depth cfg"),
    (np.zeros((72, 128, 3), dtype=np.float32), "uint8 RGB"),
    (np.zeros((72, 128, 4), dtype=np.uint8), "uint8 RGB"),
])
def test_rgb_detector_rejects_bad_frames(micro, frame, match):
    det = DarknetYoloDetector(micro["rgb_cfg"], micro["rgb_weights"])
    with pytest.raises(ValueError, match=match):
        det.detect(frame)


@pytest.mark.parametrize("size, match", [((130, 96), "not a multiple of 32"), ((128, 72), "use 64 or 96"),
                                         ((0, 96), ">= 32")])
def test_size_not_multiple_of_32_is_rejected(micro, size, match):
    with pytest.raises(ValueError, match=match):
        DarknetYoloDetector(micro["rgb_cfg"], micro["rgb_weights"], size=size)
    with pytest.raises(ValueError, match=match):
        OnnxYoloDetector(micro["rgb_onnx"], size=size)


@pytest.mark.parametrize("kwargs, match", [
    ({"target_class": 2}, "out of range"), ({"conf_threshold": 1.5}, "conf_threshold"),
    ({"nms_threshold": 0.0}, "nms_threshold"), ({"threads": 0}, "threads"), ({"backend": "cuda"}, "backend"),
    ({"target": "gpu"}, "target"),
])
def test_darknet_detector_rejects_bad_options(micro, kwargs, match):
    with pytest.raises(ValueError, match=match):
        DarknetYoloDetector(micro["rgb_cfg"], micro["rgb_weights"], **kwargs)


@pytest.mark.parametrize("kwargs, match", [({"graph_optimization_level": "max"}, "graph_optimization_level"),
                                           ({"intra_op_threads": -1}, "intra_op_threads")])
def test_onnx_detector_rejects_bad_options(micro, kwargs, match):
    with pytest.raises(ValueError, match=match):
        OnnxYoloDetector(micro["rgb_onnx"], **kwargs)


def test_missing_cfg_names_the_command(tmp_path, micro):
    with pytest.raises(FileNotFoundError, match=r"nope\.cfg.*ldvrl-bench weights cfgs"):
        DarknetYoloDetector(tmp_path / "nope.cfg", micro["rgb_weights"])


def test_missing_weights_names_the_command(tmp_path, micro):
    with pytest.raises(FileNotFoundError, match=r"nope\.weights.*ldvrl-bench weights init --cfg"):
        DarknetYoloDetector(micro["rgb_cfg"], tmp_path / "nope.weights")


def test_missing_onnx_names_the_command(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"nope\.onnx.*ldvrl-bench weights export-onnx"):
        OnnxYoloDetector(tmp_path / "nope.onnx")


def test_truncated_weights_are_reported_before_opencv(tmp_path, micro):
    bad = tmp_path / "trunc.weights"
    bad.write_bytes(micro["rgb_weights"].read_bytes()[:-40])
    with pytest.raises(ValueError, match="truncated darknet weights"):
        DarknetYoloDetector(micro["rgb_cfg"], bad)
    bad.write_bytes(b"\x00" * 10)
    with pytest.raises(ValueError, match="truncated"):
        DarknetYoloDetector(micro["rgb_cfg"], bad)


def test_weights_for_another_cfg_are_a_mismatch(micro):
    # The depth net's first conv has 1 input channel, the RGB net's 3: same layers, different sizes.
    with pytest.raises(ValueError, match="truncated|do not match"):
        DarknetYoloDetector(micro["rgb_cfg"], micro["depth_weights"])
    with pytest.raises(ValueError, match="do not match"):
        DarknetYoloDetector(micro["depth_cfg"], micro["rgb_weights"])


def test_git_lfs_pointer_is_recognised(tmp_path, micro):
    ptr = tmp_path / "lfs.weights"
    ptr.write_text("version https://git-lfs.github.com/spec/v1\noid sha256:abc\nsize 24251276\n")
    with pytest.raises(ValueError, match="git-LFS pointer.*git lfs pull"):
        DarknetYoloDetector(micro["rgb_cfg"], ptr)
    onnx_ptr = tmp_path / "lfs.onnx"
    onnx_ptr.write_bytes(ptr.read_bytes())
    with pytest.raises(ValueError, match="git-LFS pointer"):
        OnnxYoloDetector(onnx_ptr)


def test_weights_changed_after_their_manifest_are_rejected(tmp_path, micro):
    w = tmp_path / "w.weights"
    w.write_bytes(micro["rgb_weights"].read_bytes())
    side = json.loads(sidecar_path(micro["rgb_weights"]).read_text())
    side["sha256"] = "0" * 64
    sidecar_path(w).write_text(json.dumps(side))
    with pytest.raises(ValueError, match="does not match its sidecar"):
        DarknetYoloDetector(micro["rgb_cfg"], w)


def test_edited_cfg_listed_in_a_folder_manifest_is_rejected(tmp_path, micro):
    cfg = tmp_path / "m.cfg"
    cfg.write_text(micro["rgb_cfg"].read_text())
    (tmp_path / "manifest.json").write_text(json.dumps({"files": {"m.cfg": {"sha256": "f" * 64}}}))
    with pytest.raises(ValueError, match="shipped file was edited"):
        DarknetYoloDetector(cfg, micro["rgb_weights"])


def test_onnx_without_our_metadata_or_garbage_is_rejected(tmp_path, micro):
    model = onnx.load(str(micro["rgb_onnx"]))
    del model.metadata_props[:]
    plain = tmp_path / "plain.onnx"
    onnx.save(model, str(plain))
    with pytest.raises(ValueError, match="not exported by ldvrl-bench"):
        OnnxYoloDetector(plain)
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"\x01\x02 not a model")
    with pytest.raises(ValueError, match="could not load"):
        OnnxYoloDetector(junk)


def test_fixed_size_onnx_refuses_another_size(micro):
    with pytest.raises(ValueError, match="fixed input size 128x96"):
        OnnxYoloDetector(micro["rgb_onnx_fixed"], size=(256, 160))


def test_detection_type_and_box():
    d = Detection(1.0, 2.0, 5.0, 7.0, 0.5)
    np.testing.assert_array_equal(d.as_box(), np.array([1, 2, 5, 7], dtype=np.float32))


# ---------------------------------------------------------------------- exact values at the edges (mutation gaps)
#: one head, stride 32, one anchor 20x30, one class, a 64x32 network: a 1 x 2 grid
ONE_HEAD = YoloLayout.from_anchors([[(20.0, 30.0)]], strides=[32], classes=1, channels=1, default_size=(64, 32),
                                   source="one head")


def _one_box(tx: float = 0.0) -> list[np.ndarray]:
    """Anchor 0 at col 0 with objectness and class logits 10 (score sigmoid(10)^2), col 1 at -20."""
    out = np.full((1, 6, 1, 2), -20.0, dtype=np.float32)
    out[0, 0:4, 0, 0] = [tx, 0.0, 0.0, 0.0]
    out[0, 4:6, 0, 0] = 10.0
    return [out]


def test_head_candidates_keep_a_score_exactly_at_the_threshold_with_their_dtypes():
    # all logits 0: objectness = class probability = sigmoid(0) = 0.5, score 0.25 exactly = the default threshold
    head = AnchorHead(np.array([[10.0, 20.0], [30.0, 6.0]], np.float32), 1, 1.0, 32)
    raw = np.zeros((1, 12, 1, 2), np.float32)  # 2 anchors x (5 + 1) channels, grid 1 x 2 on a 64x32 input
    for target in (None, 0):
        xyxy, score, cls = head_candidates(raw, head, 64, 32, target, 0.25)
        assert (xyxy.dtype, score.dtype, cls.dtype) == (np.float32, np.float32, np.int64)
        # t = 0: centre of the cell, (col + 0.5) * 32 across, 0.5 * 32 down; the anchor's size
        np.testing.assert_array_equal(xyxy, [[11, 6, 21, 26], [43, 6, 53, 26], [1, 13, 31, 19], [33, 13, 63, 19]])
        np.testing.assert_array_equal(score, [0.25] * 4)
        np.testing.assert_array_equal(cls, [0, 0, 0, 0])
    xyxy, score, cls = head_candidates(raw, head, 64, 32, None, 0.2500001)
    assert (xyxy.shape, score.shape, cls.shape) == ((0, 4), (0,), (0,))
    assert (xyxy.dtype, score.dtype, cls.dtype) == (np.float32, np.float32, np.int64)
    with pytest.raises(ValueError, match=r"^head output has 11 channels, expected 2 x \(5 \+ 1\)$"):
        head_candidates(np.zeros((1, 11, 1, 2), np.float32), head, 64, 32, None, 0.25)


def test_nms_top_k_keeps_the_best_k_and_returns_int64():
    boxes = np.array([[0, 0, 10, 10], [20, 0, 30, 10], [40, 0, 50, 10]], np.float32)  # disjoint
    scores = np.array([0.3, 0.9, 0.6], np.float32)
    assert nms(boxes, scores, 0.1, 0.5).tolist() == [1, 2, 0]
    assert nms(boxes, scores, 0.1, 0.5, top_k=1).tolist() == [1]
    keep = nms(boxes, scores, 0.1, 0.5, top_k=2)
    assert keep.dtype == np.int64 and keep.tolist() == [1, 2]
    empty = nms(np.empty((0, 4), np.float32), np.empty((0,), np.float32), 0.1, 0.5)
    assert empty.dtype == np.int64 and empty.shape == (0,)


def test_letterbox_of_a_one_pixel_side_keeps_one_pixel_and_names_a_bad_size():
    # 1x100 in 32x32: scale min(32 / 1, 32 / 100) = 0.32; round(0.32) = 0 -> at least 1 column; pad (32 - 1) // 2
    g = letterbox(1, 100, 32, 32)
    assert (g.net_w, g.net_h, g.new_w, g.new_h, g.pad_x, g.pad_y) == (32, 32, 1, 32, 15, 0)
    g = letterbox(100, 1, 64, 32)  # scale min(0.64, 32) = 0.64: 64 x round(0.64) = 1 row, pad_y (32 - 1) // 2
    assert (g.net_w, g.net_h, g.new_w, g.new_h, g.pad_x, g.pad_y) == (64, 32, 64, 1, 0, 15)
    for w, h in [(0, 5), (5, 0)]:
        with pytest.raises(ValueError, match=rf"^frame size must be positive, got {w}x{h}$"):
            letterbox(w, h, 64, 32)


def test_detector_option_boundaries_and_messages():
    for conf in (0.0, 1.0):  # [0, 1]
        assert _FakeBackend(ONE_HEAD, [], conf_threshold=conf).conf_threshold == conf
    assert _FakeBackend(ONE_HEAD, [], nms_threshold=1.0).nms_threshold == 1.0  # (0, 1]
    assert _FakeBackend(ONE_HEAD, [], max_depth_m=0.5).max_depth_m == 0.5  # any positive range
    with pytest.raises(ValueError, match=r"^nms_threshold must be in \(0, 1\], got 1\.5$"):
        _FakeBackend(ONE_HEAD, [], nms_threshold=1.5)
    with pytest.raises(ValueError, match=r"^max_depth_m must be positive, got 0\.0$"):
        _FakeBackend(ONE_HEAD, [], max_depth_m=0.0)


def test_describe_reports_every_option_it_was_given():
    det = _FakeBackend(ONE_HEAD, [], size=(96, 64), conf_threshold=0.3, nms_threshold=0.5, target_class=0,
                       max_depth_m=12.0, pad_value=0.75)
    d = det.describe()
    assert {k: d[k] for k in ("cfg", "size", "classes", "target_class", "conf_threshold", "nms_threshold",
                              "pad_value", "max_depth_m", "backend")} == {
        "cfg": "one head", "size": "96x64", "classes": 1, "target_class": 0, "conf_threshold": 0.3,
        "nms_threshold": 0.5, "pad_value": 0.75, "max_depth_m": 12.0, "backend": "fake"}
    assert _FakeBackend(ONE_HEAD, [], target_class=None).describe()["target_class"] is None


def test_frame_checks_accept_one_pixel_and_hint_only_at_the_other_kind():
    depth = _FakeBackend(ONE_HEAD, [])
    assert depth.check_frame(np.zeros((1, 1), np.float32)).shape == (1, 1)
    with pytest.raises(ValueError, match=r"^fake expects an \(H, W\) floating-point depth frame in metres, got "
                                         r"dtype uint8 shape \(4, 8\)$"):
        depth.check_frame(np.zeros((4, 8), np.uint8))
    with pytest.raises(ValueError, match=r"got dtype uint8 shape \(4, 8, 3\) \(a 3-channel frame: use an RGB cfg, "
                                         r"channels=3\)$"):
        depth.check_frame(np.zeros((4, 8, 3), np.uint8))
    rgb_layout = YoloLayout.from_anchors([[(20.0, 30.0)]], [32], 1, 3, (64, 32))
    rgb = _FakeBackend(rgb_layout, [])
    assert rgb.check_frame(np.zeros((1, 1, 3), np.uint8)).shape == (1, 1, 3)
    with pytest.raises(ValueError, match=r"^fake expects an \(H, W, 3\) uint8 RGB frame, got dtype uint8 shape "
                                         r"\(4, 8, 4\)$"):
        rgb.check_frame(np.zeros((4, 8, 4), np.uint8))
    with pytest.raises(ValueError, match=r"shape \(4, 8\) \(a 1-channel frame: use a depth cfg, channels=1\)$"):
        rgb.check_frame(np.zeros((4, 8), np.uint8))


def test_postprocess_needs_a_frame_first_and_one_output_per_head():
    det = _FakeBackend(ONE_HEAD, _one_box())
    with pytest.raises(ValueError, match=r"^postprocess\(\) needs a frame preprocessed first$"):
        det.postprocess(_one_box())
    det.preprocess(np.zeros((32, 64), np.float32))
    with pytest.raises(ValueError, match=r"^backend returned 0 outputs for 1 heads$"):
        det.postprocess([])


def test_a_new_frame_size_between_calls_gets_its_own_letterbox():
    # net box: centre (0.5 * 32, 0.5 * 32) = (16, 16), anchor 20x30 -> (6, 1, 26, 31)
    det = _FakeBackend(ONE_HEAD, _one_box())
    for (fw, fh), want in [((64, 32), (6, 1, 26, 31)),      # the net's own size: no scaling
                           ((128, 64), (12, 2, 52, 62)),    # scale 0.5, no padding: x 2
                           ((32, 16), (3, 0.5, 13, 15.5)),  # scale 2: x 0.5
                           ((64, 32), (6, 1, 26, 31))]:
        found = det.detect(np.full((fh, fw), 4.0, np.float32))
        assert found is not None and found.as_box().tolist() == pytest.approx(want, abs=1e-4)


def test_a_box_entirely_in_the_side_padding_is_dropped():
    # a 32x32 frame in the 64x32 net: pad_x 16. tx = -ln 3: sigmoid 0.25, cx = (0 + (0.25 - 0.5) + 0.5) * 32 = 8;
    # anchor width 20: x (-2, 18) is partly in the frame; a 4-wide anchor: x (6, 10), all padding -> dropped
    narrow = YoloLayout.from_anchors([[(4.0, 30.0)]], [32], 1, 1, (64, 32))
    frame = np.full((32, 32), 4.0, np.float32)
    assert _FakeBackend(narrow, _one_box(tx=-math.log(3.0))).detect(frame) is None
    wide = _FakeBackend(ONE_HEAD, _one_box(tx=-math.log(3.0))).detect(frame)
    assert wide is not None and wide.as_box().tolist() == pytest.approx((0, 1, 2, 31), abs=1e-4)  # 18 - 16 = 2


def test_preprocess_resizes_linearly_and_normalises_by_its_own_depth_range():
    # a 2x1 frame [0 m, 10 m] into the 64x32 net: scale 32. Linear resize samples source x = (x + 0.5) / 32 - 0.5
    # (clamped at 0): dest 16 -> 0.015625 of the way, dest 31 -> 0.484375; over max_depth 10 m: the same fractions
    det = _FakeBackend(ONE_HEAD, [], max_depth_m=10.0)
    blob = det.preprocess(np.array([[0.0, 10.0]], np.float32))
    row = blob[0, 0, 0]
    assert row[0] == 0.0 and row[15] == 0.0 and row[63] == 1.0
    assert row[16] == pytest.approx(0.015625, abs=1e-5) and row[31] == pytest.approx(0.484375, abs=1e-5)
    # 5 m over 10 m (not the default 20 m)
    assert det.preprocess(np.full((32, 64), 5.0, np.float32))[0, 0, 5, 5] == pytest.approx(0.5)


def test_to_frame_returns_float32_whatever_it_is_given():
    g = letterbox(128, 72, 256, 160)  # scale 2, pad_y 8 (as above)
    out = g.to_frame(np.array([[20.0, 18.0, 60.0, 58.0]], np.float64))
    assert out.dtype == np.float32 and out.tolist() == [[10.0, 5.0, 30.0, 25.0]]


def test_nms_keeps_a_box_scoring_exactly_the_threshold_and_drops_one_just_below():
    boxes = np.array([[0, 0, 10, 10], [50, 50, 60, 60], [100, 100, 110, 110]], np.float32)  # no overlaps
    below = float(np.nextafter(np.float32(0.25), np.float32(0)))
    scores = np.array([0.9, 0.25, below], np.float32)
    # candidates keep score >= conf (head_candidates): 0.25 itself stays, the next float32 below does not
    assert nms(boxes, scores, 0.25, 0.45).tolist() == [0, 1]
