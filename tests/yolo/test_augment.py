"""Augmentation: exact box transforms, seeded, and depth left a distance."""

from __future__ import annotations

import numpy as np
import pytest

from ldvrl_bench.yolo.augment import NO_AUGMENT, AugmentConfig, affine_boxes, augment, flip_boxes
from ldvrl_bench.yolo.data import boxes_to_network, to_network_input

BOX = np.array([[0, 10, 20, 30, 40]], dtype=np.float32)


def _rgb(seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=(72, 128, 3), dtype=np.uint8)


def test_flip_mirrors_boxes():
    # width 128: x1' = 128 - 30 = 98, x2' = 128 - 10 = 118; y unchanged
    np.testing.assert_array_equal(flip_boxes(BOX, 128), [[0, 98, 20, 118, 40]])


def test_affine_moves_clips_and_drops_boxes():
    m = np.array([[2.0, 0, -64.0], [0, 2.0, -36.0]])  # zoom x2 about the centre of 128x72
    # x: 2*10-64 = -44 -> 0, 2*30-64 = -4 -> 0: 0 px wide -> dropped
    assert affine_boxes(BOX, m, 128, 72, 2.0).shape == (0, 5)
    b = np.array([[0, 40, 30, 70, 40]], dtype=np.float32)
    # x: 16, 76; y: 24, 44
    np.testing.assert_allclose(affine_boxes(b, m, 128, 72, 2.0), [[0, 16, 24, 76, 44]])
    edge = np.array([[0, 62, 30, 66, 40]], dtype=np.float32)  # -> x 60..68, y 24..44: kept, 8 px wide
    np.testing.assert_allclose(affine_boxes(edge, m, 128, 72, 9.0), np.zeros((0, 5)))  # below min 9 px


class _TopDraws:
    """A generator stand-in: every probability check passes, every uniform draw is its upper bound."""

    def random(self) -> float:
        return 0.0

    def uniform(self, low: float, high: float) -> float:
        return high


def test_a_zoomed_and_shifted_box_near_the_bottom_edge_is_clipped_to_the_frame_height():
    """A 128 x 72 frame (wider than high, so a clip to the width in y would let the box out): zoom 1.5 about
    the centre and shift +10 % of each side: x' = 1.5 x - 19.2, y' = 1.5 y - 10.8 (tx = 12.8 - 32, ty = 7.2 - 18)."""
    cfg = AugmentConfig(flip_p=0.0, affine_p=1.0, scale=0.5, translate=0.1, min_box_px=2.0, hue=0.0,
                        saturation=0.0, value=0.0)
    bottom = np.array([[0, 40, 40, 60, 60]], dtype=np.float32)  # y 40..60 -> 49.2..79.2: past the bottom (72)
    _, boxes = augment(_rgb(), bottom, "rgb", _TopDraws(), cfg)
    np.testing.assert_allclose(boxes, [[0, 40.8, 49.2, 70.8, 72.0]], atol=1e-4)
    m = np.array([[1.0, 0, 0.0], [0, 1.0, 10.0]])  # shifted 10 px down only
    np.testing.assert_allclose(affine_boxes(np.array([[0, 5, 55, 20, 70]], np.float32), m, 128, 72, 2.0),
                               [[0, 5, 65, 20, 72]])
    # shifted 70 px down: y 5..8 -> 75..78, 0 px high inside the frame: dropped, never kept below it
    assert affine_boxes(np.array([[0, 5, 5, 20, 8]], np.float32), np.array([[1.0, 0, 0], [0, 1.0, 70.0]]),
                        128, 72, 2.0).shape == (0, 5)


def test_no_augment_is_the_plain_normalisation():
    img = _rgb()
    out, boxes = augment(img, BOX, "rgb", np.random.default_rng(0), NO_AUGMENT)
    np.testing.assert_array_equal(out, img.astype(np.float32) * np.float32(1 / 255))
    np.testing.assert_array_equal(boxes, BOX)


def test_seeded():
    img, cfg = _rgb(), AugmentConfig(flip_p=0.5, affine_p=1.0)
    a = augment(img, BOX, "rgb", np.random.default_rng(7), cfg)
    b = augment(img, BOX, "rgb", np.random.default_rng(7), cfg)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    c = augment(img, BOX, "rgb", np.random.default_rng(8), cfg)
    assert not np.array_equal(a[0], c[0])


def test_depth_gets_no_colour_jitter_and_far_stays_far():
    codes = np.full((72, 128, 1), 255, dtype=np.uint8)
    codes[20:40, 30:60] = 51  # 51/255 * 20 m = 4 m
    hsv_only = AugmentConfig(flip_p=0, affine_p=0, hue=0.5, saturation=0.9, value=0.9, depth_noise_rel=0,
                             dropout_p=0)
    out, _ = augment(codes, BOX, "depth", np.random.default_rng(0), hsv_only)
    np.testing.assert_array_equal(out, codes.astype(np.float32) * np.float32(1 / 255))  # HSV never touches depth
    noisy = AugmentConfig(flip_p=0, affine_p=0, depth_noise_rel=0.05, dropout_p=0)
    out, _ = augment(codes, BOX, "depth", np.random.default_rng(1), noisy)
    assert np.all(out[codes == 255] == 1.0)  # max range stays max range
    near = out[20:40, 30:60, 0]
    assert near.std() > 0 and abs(near.mean() - 0.2) < 0.01  # noise around 4 m / 20 m = 0.2, no bias
    assert near.std() <= 0.05 * 0.2 * 1.2  # std <= 5 % of the depth (+ sampling slack)


def test_depth_dropout_reads_as_far():
    codes = np.full((72, 128, 1), 51, dtype=np.uint8)
    cfg = AugmentConfig(flip_p=0, affine_p=0, depth_noise_rel=0, dropout_p=0.5)
    out, _ = augment(codes, BOX, "depth", np.random.default_rng(2), cfg)
    kept = out[out != 1.0]
    np.testing.assert_allclose(kept, 51 / 255, atol=1e-7)  # the rest untouched: 51/255 (metres / 20 m)
    assert 0 < 1 - kept.size / out.size < 0.55  # a fraction U(0, 0.5) of the pixels lost (+ sampling slack)


def test_affine_border_is_the_letterbox_padding():
    codes = np.full((72, 128, 1), 51, dtype=np.uint8)
    cfg = AugmentConfig(flip_p=0, affine_p=1.0, scale=0.0, translate=0.1, depth_noise_rel=0, dropout_p=0)
    out, _ = augment(codes, BOX, "depth", np.random.default_rng(3), cfg)
    assert np.any(out == 1.0)  # shifted in from outside: "far", as the depth padding
    assert set(np.unique(out)) <= {np.float32(51) * np.float32(1 / 255), np.float32(1.0)}  # nearest: no invented depths


@pytest.mark.parametrize("kind", ["rgb", "depth"])
def test_network_input_is_the_runtime_preprocess(kind):
    """Training feeds what the runtime's YoloDetector.preprocess builds (RGB bit-exact; depth up to float
    rounding: the runtime normalises metres, the dataset holds codes, code * 20/255 / 20 vs code / 255)."""
    import torch

    from ldvrl_bench.yolo.cfgs import micro_cfg
    from ldvrl_bench.yolo.model import DarknetYolo
    from ldvrl_bench.yolo.train import TorchYoloDetector
    from ldvrl_runtime.detectors.darknet_cfg import DarknetCfg
    from ldvrl_runtime.frames import dequantize_depth

    torch.manual_seed(0)
    model = DarknetYolo(DarknetCfg(micro_cfg(128, 96, channels=3 if kind == "rgb" else 1, classes=1)))
    det = TorchYoloDetector(model)
    img = _rgb()
    frame = img if kind == "rgb" else img[:, :, :1]
    x, g = to_network_input(frame, kind, 128, 96)
    want = det.preprocess(img if kind == "rgb" else dequantize_depth(img[:, :, 0]))[0]
    if kind == "rgb":
        np.testing.assert_array_equal(x, want)
    else:
        np.testing.assert_allclose(x, want, rtol=0, atol=1.2e-7)
    # 128x72 in 128x96: no resize, 12 rows of padding above and below (RGB 0.5, depth 1.0)
    pad = 0.5 if kind == "rgb" else 1.0
    assert np.all(x[:, :12] == pad) and np.all(x[:, 84:] == pad)
    np.testing.assert_array_equal(boxes_to_network(BOX, g), [[0, 10, 32, 30, 52]])  # y + 12
