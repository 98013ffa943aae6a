"""THE frame conventions (ldvrl_runtime.frames): depth normalisation and uint8 codes with non-default depth
ranges and frame sizes, box encodings, RGB channel order, the FrameSpec, and the FrameBuffer ring.

Every expected value is worked out by hand in the comment beside it, not by calling the code under test.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ldvrl_runtime.frames import (
    NO_BOX,
    FrameBuffer,
    FrameSpec,
    box_visible,
    codes_to_input,
    dequantize_depth,
    dequantize_to_input,
    normalize_bbox,
    normalize_depth,
    normalize_rgb,
    obs_to_arrays,
    obs_to_codes,
    quantize_depth,
)

PROPERTY = settings(max_examples=200, deadline=None, derandomize=True, database=None)


# ------------------------------------------------------------------------------------------ depth -> [0, 1]
@pytest.mark.parametrize(("max_depth", "depth_m", "want"), [
    (12.5, [0.0, 2.5, 5.0, 6.25, 12.5, 15.0, -1.0], [0.0, 0.2, 0.4, 0.5, 1.0, 1.0, 0.0]),  # d / 12.5, clipped
    (40.0, [0.0, 10.0, 20.0, 30.0, 40.0, 60.0], [0.0, 0.25, 0.5, 0.75, 1.0, 1.0]),  # d / 40: 20 m is 0.5, not 1
    (20.0, [5.0, 20.0, 25.0], [0.25, 1.0, 1.0]),  # the default range
    (1.0, [0.25, 0.999, 1.5], [0.25, 0.999, 1.0]),
])
def test_normalize_depth_divides_by_its_own_range(max_depth, depth_m, want):
    out = normalize_depth(np.array(depth_m, np.float32), max_depth)
    assert out.dtype == np.float32
    np.testing.assert_allclose(out, want, rtol=1e-6, atol=1e-7)


def test_normalize_depth_default_range_is_20_m():
    np.testing.assert_allclose(normalize_depth(np.array([4.0, 10.0], np.float32)), [0.2, 0.5], rtol=1e-6)


def test_normalize_depth_is_float32_for_any_input_and_an_array_for_a_scalar():
    out = normalize_depth(np.array([5.0, 30.0], np.float64), 10.0)  # float64 in: float32 out
    assert out.dtype == np.float32 and out.tolist() == [0.5, 1.0]
    scalar = normalize_depth(np.float32(5.0), 10.0)  # 0-d in: a 0-d array out (not a numpy scalar)
    assert isinstance(scalar, np.ndarray) and scalar.shape == () and scalar.dtype == np.float32 and scalar == 0.5
    assert normalize_depth(np.float32(np.nan), 10.0) == 1.0


def test_non_finite_depth_reads_as_far_and_minus_infinity_as_near():
    out = normalize_depth(np.array([np.nan, np.inf, -np.inf], np.float32), 8.0)
    assert out.tolist() == [1.0, 1.0, 0.0]


# ------------------------------------------------------------------------------------------- uint8 codes
@pytest.mark.parametrize(("max_depth", "depth_m", "codes"), [
    # code = rint(d / max * 255): 12.5 m range: 2.5 m -> 0.2 -> 51; 5 m -> 0.4 -> 102; 12.5 m and beyond -> 255
    (12.5, [0.0, 2.5, 5.0, 12.5, 30.0], [0, 51, 102, 255, 255]),
    # 40 m range: 8 m -> 0.2 -> 51; 20 m -> 0.5 -> 127.5 -> 128 (rint: half to even); 0.07843 m -> 0.5 -> 0
    (40.0, [8.0, 20.0, 0.0784], [51, 128, 0]),
    # 10 m range: 1/510 of it (0.0196 m) is half a code: 0.0195 m rounds down to 0, 0.0197 m up to 1
    (10.0, [0.0195, 0.0197, 10.0], [0, 1, 255]),
])
def test_quantize_depth_codes_with_non_default_ranges(max_depth, depth_m, codes):
    got = quantize_depth(np.array(depth_m, np.float32), max_depth)
    assert got.dtype == np.uint8 and got.tolist() == codes


@pytest.mark.parametrize(("max_depth", "codes", "metres"), [
    (12.5, [0, 51, 102, 255], [0.0, 2.5, 5.0, 12.5]),  # code * 12.5 / 255
    (40.0, [51, 255], [8.0, 40.0]),  # code * 40 / 255
])
def test_dequantize_depth_is_code_times_range_over_255(max_depth, codes, metres):
    got = dequantize_depth(np.array(codes, np.uint8), max_depth)
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, metres, rtol=1e-6)


def test_dequantize_to_input_is_code_over_255_whatever_the_range():
    np.testing.assert_allclose(dequantize_to_input(np.array([0, 51, 255], np.uint8)), [0.0, 0.2, 1.0], rtol=1e-6)


def test_dequantised_values_are_float32_even_from_a_list_of_codes():
    assert dequantize_depth([0, 51, 255], 12.5).dtype == np.float32
    assert dequantize_to_input([0, 51, 255]).dtype == np.float32


@PROPERTY
@given(max_depth=st.floats(0.5, 200.0), fractions=st.lists(st.floats(-0.5, 1.5, width=32), min_size=1, max_size=40))
def test_quantise_round_trip_is_within_half_a_code(max_depth, fractions):
    """Depth -> codes -> metres lands within max_depth / 510 of the clipped depth (and the normalised input
    within 1/510), for any range."""
    depth = np.array(fractions, np.float32) * np.float32(max_depth)
    codes = quantize_depth(depth, max_depth)
    clipped = np.clip(depth, 0.0, max_depth)
    back_m = dequantize_depth(codes, max_depth)
    # exactly half a code in real arithmetic (a depth on a half-code rounds to either side); float32 adds ~1e-7
    assert np.max(np.abs(back_m - clipped)) <= max_depth * (1 / 510 + 1e-6)
    assert np.max(np.abs(dequantize_to_input(codes) - normalize_depth(depth, max_depth))) <= 1 / 510 + 1e-6
    # codes are monotonic in depth: a nearer point never gets a larger code
    order = np.argsort(depth, kind="stable")
    assert np.all(np.diff(codes[order].astype(int)) >= 0)


# -------------------------------------------------------------------------------------------------- boxes
def test_normalize_bbox_divides_by_the_frame_it_came_from():
    # 64 x 36 frame: (16, 9, 48, 27) / (64, 36, 64, 36) = (0.25, 0.25, 0.75, 0.75)
    np.testing.assert_allclose(normalize_bbox(np.array([16, 9, 48, 27], np.float32), 64, 36),
                               [0.25, 0.25, 0.75, 0.75])
    # 200 x 50: (0, 0, 200, 50) -> (0, 0, 1, 1): a box of the whole frame (pixel edges: x2 = W) is 1, not above
    np.testing.assert_allclose(normalize_bbox(np.array([0, 0, 200, 50], np.float32), 200, 50), [0, 0, 1, 1])
    # the defaults are 128 x 72: (32, 18, 96, 54) -> (0.25, 0.25, 0.75, 0.75)
    np.testing.assert_allclose(normalize_bbox(np.array([32, 18, 96, 54], np.float32)), [0.25, 0.25, 0.75, 0.75])


def test_a_missing_box_stays_minus_one_in_a_batch_of_visible_ones():
    batch = np.array([[8, 6, 16, 12], NO_BOX, [0, 0, 4, 3]], np.float32)
    got = normalize_bbox(batch, 32, 24)
    assert got.dtype == np.float32 and got.shape == (3, 4)
    np.testing.assert_allclose(got, [[0.25, 0.25, 0.5, 0.5], [-1, -1, -1, -1], [0, 0, 0.125, 0.125]])


def test_only_negative_boxes_are_missing():
    # NO_BOX is all -1; a box at the origin, even a degenerate or sub-pixel one, is a box: it is divided
    np.testing.assert_array_equal(normalize_bbox(np.zeros(4, np.float32), 8, 4), [0, 0, 0, 0])
    np.testing.assert_allclose(normalize_bbox(np.array([0, 0, 0.5, 0.25], np.float32), 8, 4), [0, 0, 0.0625, 0.0625])


def test_normalize_bbox_refuses_anything_but_four_values():
    with pytest.raises(ValueError, match=r"4 values \(x1, y1, x2, y2\), got shape \(5,\)"):
        normalize_bbox(np.zeros(5, np.float32))


def test_no_box_and_box_visible():
    assert NO_BOX.dtype == np.float32 and NO_BOX.tolist() == [-1.0, -1.0, -1.0, -1.0]
    assert not box_visible(NO_BOX)
    assert box_visible(np.array([127, 71, 128, 72], np.float32))  # one pixel at the corner: x2 - x1 = 1
    assert not box_visible(np.array([5, 5, 5, 9], np.float32))  # zero width


@PROPERTY
@given(w=st.integers(8, 640), h=st.integers(8, 480), data=st.data())
def test_box_encode_decode_round_trip(w, h, data):
    """Any pixel-edge box inside a W x H frame normalises into [0, 1] and back to itself (x W, H)."""
    x1 = data.draw(st.integers(0, w - 1))
    x2 = data.draw(st.integers(x1 + 1, w))
    y1 = data.draw(st.integers(0, h - 1))
    y2 = data.draw(st.integers(y1 + 1, h))
    b = np.array([x1, y1, x2, y2], np.float32)
    n = normalize_bbox(b, w, h)
    assert np.all((n >= 0) & (n <= 1)) and box_visible(b)
    np.testing.assert_allclose(n * np.array([w, h, w, h], np.float32), b, rtol=1e-6, atol=1e-4)
    assert normalize_bbox(NO_BOX, w, h).tolist() == [-1.0] * 4


# --------------------------------------------------------------------------------------------------- RGB
def test_normalize_rgb_is_frame_major_channels_over_255():
    rgb = np.zeros((2, 3, 4, 3), np.uint8)  # 2 frames of 3 x 4
    rgb[0, ..., 0], rgb[0, ..., 1], rgb[0, ..., 2] = 51, 102, 255  # frame 0: R G B
    rgb[1, ..., 1] = 255  # frame 1: G only
    out = normalize_rgb(rgb)
    assert out.shape == (6, 3, 4) and out.dtype == np.float32
    # channels: f0 R, f0 G, f0 B, f1 R, f1 G, f1 B
    np.testing.assert_allclose(out[:, 0, 0], [0.2, 0.4, 1.0, 0.0, 1.0, 0.0], rtol=1e-6)
    with pytest.raises(ValueError, match=r"rgb frames must be uint8 \(\.\.\., n, H, W, 3\), got float32"):
        normalize_rgb(rgb.astype(np.float32))
    with pytest.raises(ValueError, match=r"got uint8 \(2, 3, 4, 4\)"):  # RGBA is not RGB
        normalize_rgb(np.zeros((2, 3, 4, 4), np.uint8))
    with pytest.raises(ValueError, match=r"got uint8 \(3, 4, 3\)"):  # one frame needs its frame axis
        normalize_rgb(np.zeros((3, 4, 3), np.uint8))
    # a batch keeps its leading axis: (B, n, H, W, 3) -> (B, n*3, H, W)
    assert normalize_rgb(np.zeros((5, 2, 3, 4, 3), np.uint8)).shape == (5, 6, 3, 4)


# --------------------------------------------------------------------------------- observations and spec
def test_obs_to_arrays_uses_the_specs_depth_range_and_frame_size():
    spec = FrameSpec(width=40, height=30, n_frames=2, max_depth_m=8.0)
    depth = np.full((2, 30, 40), 2.0, np.float32)
    depth[1] = 10.0
    frames, bbox = obs_to_arrays({"depth_frames": depth, "bounding_box": np.array([10, 6, 30, 24], np.float32)}, spec)
    # 2 m / 8 m = 0.25; 10 m clipped to 1; box / (40, 30, 40, 30)
    assert frames.shape == (2, 30, 40) and np.all(frames[0] == 0.25) and np.all(frames[1] == 1.0)
    np.testing.assert_allclose(bbox, [0.25, 0.2, 0.75, 0.8], rtol=1e-6)
    codes, box = obs_to_codes({"depth_frames": depth, "bounding_box": [10, 6, 30, 24]}, spec)  # a list box too
    assert box.dtype == np.float32
    assert codes.dtype == np.uint8 and np.all(codes[0] == 64) and np.all(codes[1] == 255)  # rint(0.25 * 255)
    np.testing.assert_allclose(codes_to_input(codes, spec)[0], 64 / 255, rtol=1e-6)
    np.testing.assert_array_equal(box, [10, 6, 30, 24])


@pytest.mark.parametrize(("obs", "message"), [
    ({"depth_frames": np.zeros((2, 30, 40), np.int32)}, r"^depth_frames must be float \(2, 30, 40\), got int32 "),
    ({"depth_frames": np.zeros((2, 30, 41), np.float32)}, r"^depth_frames must be float \(2, 30, 40\), got float32 "),
    ({"rgb_frames": np.zeros((2, 30, 40, 3), np.float32)},
     r"^rgb_frames must be uint8 \(2, 30, 40, 3\), got float32 \(2, 30, 40, 3\)$"),
    ({"rgb_frames": np.zeros((2, 30, 40, 4), np.uint8)}, r"^rgb_frames must be uint8 \(2, 30, 40, 3\), got uint8 "),
])
def test_observations_of_the_wrong_dtype_or_shape_are_refused_by_name(obs, message):
    kind = "depth" if "depth_frames" in obs else "rgb"
    spec = FrameSpec(width=40, height=30, n_frames=2, max_depth_m=8.0, input_kind=kind)
    for convert in (obs_to_arrays, obs_to_codes):
        with pytest.raises(ValueError, match=message):
            convert({**obs, "bounding_box": np.zeros(4, np.float32)}, spec)


def test_frame_spec_channels_and_validation():
    assert FrameSpec().to_dict() == {"width": 128, "height": 72, "n_frames": 5, "max_depth_m": 20.0,
                                     "input_kind": "depth"}
    assert FrameSpec(n_frames=4).channels == 4 and FrameSpec(n_frames=4, input_kind="rgb").channels == 12
    assert FrameSpec(width=1, height=1, n_frames=1, max_depth_m=1e-3).channels == 1  # every minimum is valid
    for field, value in (("width", 0), ("height", 2.5), ("n_frames", True)):
        with pytest.raises(ValueError, match=rf"^FrameSpec\.{field} must be an integer >= 1, got {value!r}$"):
            FrameSpec(**{field: value})
    for bad in (0.0, -3.0, math.inf, math.nan):
        with pytest.raises(ValueError, match=r"^FrameSpec\.max_depth_m must be positive"):
            FrameSpec(max_depth_m=bad)
    with pytest.raises(ValueError, match=r"input_kind must be one of \('depth', 'rgb'\), got 'seg'"):
        FrameSpec(input_kind="seg")


# ------------------------------------------------------------------------------------------- FrameBuffer
def test_frame_buffer_pads_with_the_oldest_frame_and_keeps_the_newest_n():
    buf = FrameBuffer(5, (2,))
    with pytest.raises(ValueError, match=r"^FrameBuffer is empty: push at least one frame before stack\(\)$"):
        buf.stack()
    buf.push(np.array([1.0, 1.0]))
    assert buf.stack()[:, 0].tolist() == [1, 1, 1, 1, 1]
    buf.push(np.array([2.0, 2.0]))
    buf.push(np.array([3.0, 3.0]))
    # three frames in a 5-stack: the two missing (older) slots repeat the OLDEST frame, not the newest
    assert buf.stack()[:, 0].tolist() == [1, 1, 1, 2, 3]
    assert len(buf) == 3 and not buf.full
    for v in (4, 5, 6):
        buf.push(np.array([v, v], np.float32))
    assert buf.stack()[:, 0].tolist() == [2, 3, 4, 5, 6] and buf.full and len(buf) == 5
    assert buf.newest.tolist() == [6, 6]
    buf.repeat_newest(2)
    assert buf.stack()[:, 0].tolist() == [4, 5, 6, 6, 6]
    buf.push(np.array([7.0, 7.0]))
    buf.repeat_newest()  # once by default
    assert buf.stack()[:, 0].tolist() == [6, 6, 6, 7, 7]
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        buf.push(np.zeros(3))
    buf.clear()
    assert len(buf) == 0
    with pytest.raises(ValueError, match="^FrameBuffer is empty$"):
        buf.newest  # noqa: B018 - the property raises
    with pytest.raises(ValueError, match="^FrameBuffer is empty: nothing to repeat$"):
        buf.repeat_newest()


def test_frame_buffer_stack_has_the_declared_dtype_and_copies_what_it_is_given():
    buf = FrameBuffer(3, (1, 2), dtype=np.float32)
    a = np.array([[1.0, 2.0]], np.float64)
    buf.push(a)
    a[0, 0] = 9.0
    s = buf.stack()
    assert s.shape == (3, 1, 2) and s.dtype == np.float32 and s[:, 0, 0].tolist() == [1.0, 1.0, 1.0]
    s[0, 0, 0] = 7.0  # the stack is a new array: writing it leaves the buffer alone
    assert buf.newest[0, 0] == 1.0
    same = np.array([[5.0, 6.0]], np.float32)  # already the buffer's dtype: still copied, not kept by reference
    buf.push(same)
    same[0, 0] = 9.0
    assert buf.newest.tolist() == [[5.0, 6.0]]
    with pytest.raises(ValueError, match="n must be an integer >= 1, got 0"):
        FrameBuffer(0, (1,))
    one = FrameBuffer(1, (1,))  # n = 1 is valid: the stack is the newest frame alone
    one.push(np.array([1.0]))
    one.push(np.array([2.0]))
    assert one.stack().tolist() == [[2.0]] and one.full


@PROPERTY
@given(n=st.integers(1, 6), pushes=st.integers(1, 15))
def test_frame_buffer_stack_is_the_last_n_frames_padded_with_the_oldest(n, pushes):
    buf = FrameBuffer(n, (1,))
    for v in range(pushes):
        buf.push(np.array([v], np.float32))
    kept = list(range(max(0, pushes - n), pushes))  # the last n pushed, oldest first
    want = [kept[0]] * (n - len(kept)) + kept
    assert buf.stack()[:, 0].tolist() == want
