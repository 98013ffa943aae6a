"""The shared sensor rules (io/sensor.py) and the OpenCV sources (io/video.py): exact values by hand."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/runtime: the hand-made policies
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # tests: cli_output

from cli_output import one_line_error  # noqa: E402
from policy_models import write_policy  # noqa: E402

from ldvrl_runtime.cli import app  # noqa: E402
from ldvrl_runtime.frames import FrameSpec  # noqa: E402
from ldvrl_runtime.io.base import EpisodeEnd, EpisodeStart, Frame  # noqa: E402
from ldvrl_runtime.io.dispatch import open_sensor_source  # noqa: E402
from ldvrl_runtime.io.sensor import (  # noqa: E402
    CameraAdapter,
    CameraSource,
    FrameSchedule,
    SensorFrame,
    check_channels,
    crop_box,
    decode_depth,
    decode_rgb,
    depth_holes,
    fit_to_spec,
    image_from_buffer,
)
from ldvrl_runtime.io.video import ImageFolderSource, VideoFileSource, parse_camera  # noqa: E402

SPEC = FrameSpec()  # 128 x 72, 20 m
runner = CliRunner()


def frames_of(events):
    return [e for e in events if isinstance(e, Frame)]


# -- THE crop / resize rule ---------------------------------------------------------------------------------
def test_crop_box_of_the_worked_example_and_of_a_wide_image():
    # 640 x 480 -> 16:9: rows round(640 * 72 / 128) = 360, starting at (480 - 360) // 2 = 60
    assert crop_box(480, 640, SPEC) == (60, 420, 0, 640)
    # 1920 x 800 is wider than 16:9: columns round(800 * 128 / 72) = round(1422.2) = 1422, from (1920 - 1422) // 2
    assert crop_box(800, 1920, SPEC) == (0, 800, 249, 1671)
    # exactly 16:9 keeps everything
    assert crop_box(720, 1280, SPEC) == (0, 720, 0, 1280)


def test_depth_is_the_pixel_under_each_output_centre_of_the_cropped_image():
    rows, cols = np.mgrid[0:480, 0:640]
    depth = (rows * 1000 + cols).astype(np.float32)  # every pixel says where it came from
    out = fit_to_spec(depth, SPEC, "depth")
    assert out.shape == (72, 128)
    # output (r, c) = cropped (5r + 2, 5c + 2) = source (60 + 5r + 2, 5c + 2)
    assert out[0, 0] == 62 * 1000 + 2
    assert out[71, 127] == (60 + 5 * 71 + 2) * 1000 + (5 * 127 + 2)  # row 417, column 637
    want = (62 + 5 * np.arange(72))[:, None] * 1000 + (2 + 5 * np.arange(128))[None, :]
    np.testing.assert_array_equal(out, want.astype(np.float32))


def test_depth_resize_never_invents_a_depth_at_an_edge():
    depth = np.full((480, 640), 2.0, np.float32)
    depth[:, 320:] = 18.0  # a near wall and far space, edge at column 320 (output column 64)
    out = fit_to_spec(depth, SPEC, "depth")
    assert set(np.unique(out).tolist()) == {2.0, 18.0}
    assert out[0, 63] == 2.0 and out[0, 64] == 18.0  # source columns 317 and 322


def test_rgb_is_the_mean_of_each_5x5_block_and_ignores_the_cropped_rows():
    img = np.zeros((480, 640, 3), np.uint8)
    img[..., 0] = (np.arange(640) % 5 * 10)[None, :]  # 0, 10, 20, 30, 40 in each block: mean 20
    img[..., 1] = 255  # the rows the crop removes stay 255...
    img[60:420, :, 1] = ((np.arange(360) // 5) % 256)[:, None]  # ...the kept ones are the output row index
    img[..., 2] = 100
    img[60, 0, 2] = 225  # one pixel of block (0, 0): mean (24 * 100 + 225) / 25 = 105
    out = fit_to_spec(img, SPEC, "rgb")
    assert out.shape == (72, 128, 3) and out.dtype == np.uint8
    assert np.all(out[..., 0] == 20)
    np.testing.assert_array_equal(out[:, 0, 1], np.arange(72))
    assert out[0, 0, 2] == 105 and out[0, 1, 2] == 100 and out[1, 0, 2] == 100


def test_a_frame_of_the_spec_size_is_passed_through_untouched():
    img = np.ones((72, 128), np.float32)
    assert fit_to_spec(img, SPEC, "depth") is img


# -- encodings ----------------------------------------------------------------------------------------------
def test_16uc1_is_millimetres_and_its_zero_stays_0_m():
    px = np.array([[0, 1, 1500, 65535]], np.uint16)
    np.testing.assert_allclose(decode_depth(px, "16UC1", 20.0), [[0.0, 0.001, 1.5, 65.535]], rtol=1e-6)
    assert depth_holes(px, "16UC1") == 1


def test_32fc1_no_reading_and_too_close_read_0_m_and_beyond_range_reads_max_depth():
    px = np.array([[np.nan, -np.inf, np.inf, 2.5]], np.float32)
    np.testing.assert_array_equal(decode_depth(px, "32FC1", 20.0), [[0.0, 0.0, 20.0, 2.5]])
    assert depth_holes(px, "32FC1") == 2


def test_bgr8_is_reordered_and_rgb8_kept():
    px = np.array([[[1, 2, 3]]], np.uint8)
    np.testing.assert_array_equal(decode_rgb(px, "bgr8"), [[[3, 2, 1]]])
    np.testing.assert_array_equal(decode_rgb(px, "rgb8"), [[[1, 2, 3]]])


def test_image_buffers_with_padded_rows_and_big_endian_pixels():
    # 2 x 2 16UC1 big-endian, step 6 (2 bytes of padding per row): 0x0102 = 258, 0x0001 = 1, ...
    data = bytes([1, 2, 0, 1, 9, 9, 0, 0, 255, 255, 9, 9])
    img = image_from_buffer(data, 2, 2, 6, "16UC1", is_bigendian=True)
    np.testing.assert_array_equal(img, [[258, 1], [0, 65535]])
    rgb = image_from_buffer(bytes(range(6)), 1, 2, 6, "rgb8")
    np.testing.assert_array_equal(rgb, [[[0, 1, 2], [3, 4, 5]]])


def test_an_unknown_encoding_or_a_short_buffer_is_refused_by_name():
    with pytest.raises(ValueError, match=r"encoding 'yuv422'; valid: 16UC1 \(depth\), 32FC1 \(depth\), rgb8"):
        image_from_buffer(b"\0" * 8, 2, 2, 4, "yuv422")
    with pytest.raises(ValueError, match="7 bytes cannot hold 2 x 2 16UC1 rows of step 4"):
        image_from_buffer(b"\0" * 7, 2, 2, 4, "16UC1")


# -- time and decisions -------------------------------------------------------------------------------------
def schedule_of(times):
    s = FrameSchedule(0.1, 0.5)
    return [s.offer(t) for t in times]


def test_a_10_hz_stream_keeps_every_frame_and_decides_on_the_fifth_and_tenth():
    out = schedule_of([i / 10 for i in range(12)])
    assert all(keep for keep, _, _ in out)
    assert [i for i, (_, d, _) in enumerate(out) if d] == [4, 9]


def test_a_30_hz_stream_keeps_every_third_frame_and_decides_at_0_4_and_0_9_s():
    out = schedule_of([i / 30 for i in range(31)])
    assert [i for i, (k, _, _) in enumerate(out) if k] == list(range(0, 31, 3))
    assert [i for i, (_, d, _) in enumerate(out) if d] == [12, 27]  # slots 4 and 9: t = 12/30, 27/30


def test_jitter_within_a_quarter_period_keeps_every_frame():
    # 0.38 s is 20 ms early for slot 4: floor(3.8 + 0.25) = 4; 0.098 is slot floor(0.98 + 0.25) = 1
    out = schedule_of([0.0, 0.098, 0.205, 0.302, 0.38, 0.51])
    assert [k for k, _, _ in out] == [True] * 6
    assert [d for _, d, _ in out] == [False, False, False, False, True, False]


def test_a_missing_decision_frame_decides_on_the_next_one_never_twice():
    # slot 4 (0.4 s) is missing: decide at 0.5 s (slot 5); the next decision stays at slot 9, not 10
    out = schedule_of([0.0, 0.1, 0.2, 0.3, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0])
    assert [round(t, 3) for _, d, t in out if d] == [0.5, 0.9]


def test_duplicates_are_dropped_and_times_count_from_the_first_frame():
    out = schedule_of([100.0, 100.0, 100.1])
    assert [(k, round(t, 6)) for k, _, t in out] == [(True, 0.0), (False, 0.0), (True, 0.1)]


def test_a_decision_period_that_is_not_a_whole_number_of_frames_is_refused():
    with pytest.raises(ValueError, match=r"action_duration_s \(0.25\) must be a whole multiple"):
        FrameSchedule(0.1, 0.25)


# -- video files --------------------------------------------------------------------------------------------
def write_video(path: Path, n: int, fps: float = 30.0) -> Path:
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (64, 48))
    assert w.isOpened()
    for i in range(n):
        w.write(np.full((48, 64, 3), 8 * i, np.uint8))
    w.release()
    return path


def test_a_30_fps_video_is_subsampled_to_0_1_s_and_fitted_to_the_spec(tmp_path):
    spec = FrameSpec(width=32, height=18)  # 64 x 48 -> crop 64 x 36 (rows 6..42) -> 32 x 18
    src = VideoFileSource(write_video(tmp_path / "v.avi", 15), spec)
    events = list(src)
    frames = frames_of(events)
    assert isinstance(events[0], EpisodeStart) and isinstance(events[-1], EpisodeEnd)
    np.testing.assert_allclose([f.timestamp_s for f in frames], [0.0, 0.1, 0.2, 0.3, 0.4], atol=1e-6)
    assert [f.decide for f in frames] == [False, False, False, False, True]
    assert all(f.rgb.shape == (18, 32, 3) and f.depth_m is None for f in frames)
    # video frames 0, 3, 6, 9, 12 were grey 8 * i (MJPG keeps a flat grey within a level or two)
    np.testing.assert_allclose([float(f.rgb.mean()) for f in frames], [0, 24, 48, 72, 96], atol=2.0)
    assert events[-1].length == 1 and src.describe()["frames_read"] == 15


@pytest.mark.parametrize("stuck_ms", [0.0, 250.0, -1.0, float("nan")])
def test_a_video_whose_clock_does_not_advance_is_timed_from_its_fps(tmp_path, monkeypatch, stuck_ms):
    """A container whose CAP_PROP_POS_MSEC never moves (or is unusable): frame i is at i / fps. At 20 fps
    (1 / fps = 0.05 s, not the 0.1 s frame period) the 0.1 s grid keeps video frames 0, 2, 4, 6, 8."""
    real = cv2.VideoCapture

    class StuckClock:
        def __init__(self, *args):
            self._cap = real(*args)

        def get(self, prop):
            return stuck_ms if prop == cv2.CAP_PROP_POS_MSEC else self._cap.get(prop)

        def __getattr__(self, name):
            return getattr(self._cap, name)

    monkeypatch.setattr(cv2, "VideoCapture", StuckClock)
    src = VideoFileSource(write_video(tmp_path / "v.avi", 10, fps=20.0), FrameSpec(width=32, height=18))
    assert src.fps == 20.0
    frames = frames_of(list(src))
    # times count from the first frame (a stuck 250 ms reads as 0)
    np.testing.assert_allclose([f.timestamp_s for f in frames], [0.0, 0.1, 0.2, 0.3, 0.4], atol=1e-6)
    np.testing.assert_allclose([float(f.rgb.mean()) for f in frames], [0, 16, 32, 48, 64], atol=2.0)
    assert src.describe()["frames_read"] == 10


def test_a_missing_or_corrupt_video_is_refused(tmp_path):
    with pytest.raises(ValueError, match="video file not found"):
        VideoFileSource(tmp_path / "none.mp4", SPEC)
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"not a video" * 50)
    with pytest.raises(ValueError, match=r"bad.mp4 is not a readable video \(OpenCV decodes no frame of it\)"):
        VideoFileSource(bad, SPEC)


# -- image folders ------------------------------------------------------------------------------------------
def test_a_folder_of_16_bit_pngs_is_depth_in_millimetres_in_natural_name_order(tmp_path):
    for i in range(1, 11):  # frame1 .. frame10: frame10 comes last, not second
        img = np.full((72, 128), 1000 * i, np.uint16)
        img[0, 0] = 0  # one hole per frame
        cv2.imwrite(str(tmp_path / f"frame{i}.png"), img)
    src = ImageFolderSource(tmp_path, SPEC)
    frames = frames_of(src)
    assert [float(f.depth_m[1, 1]) for f in frames] == pytest.approx([float(i) for i in range(1, 11)])
    assert [f.depth_m[0, 0] for f in frames] == [0.0] * 10
    np.testing.assert_allclose([f.timestamp_s for f in frames], np.arange(10) / 10)
    assert [i for i, f in enumerate(frames) if f.decide] == [4, 9]
    assert src.describe()["hole_fraction"] == pytest.approx(1 / (72 * 128))


def test_colour_images_are_rgb(tmp_path):
    cv2.imwrite(str(tmp_path / "a.png"), np.full((72, 128, 3), (10, 20, 30), np.uint8))  # BGR on disk
    (f,) = frames_of(ImageFolderSource(tmp_path, SPEC))
    np.testing.assert_array_equal(f.rgb[0, 0], [30, 20, 10])


def test_folders_without_images_with_grey_images_or_mixed_kinds_are_refused(tmp_path):
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(ValueError, match=r"has no images \(.png, .jpg"):
        ImageFolderSource(tmp_path, SPEC)
    grey = tmp_path / "grey"
    grey.mkdir()
    cv2.imwrite(str(grey / "g.png"), np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match=r"g.png is uint8 with 1 channel\(s\); valid: 16-bit single channel"):
        ImageFolderSource(grey, SPEC)
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    cv2.imwrite(str(mixed / "1.png"), np.zeros((4, 4), np.uint16))
    cv2.imwrite(str(mixed / "2.png"), np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(ValueError, match="2.png is a rgb image, but 1.png made .* a folder of depth images"):
        list(ImageFolderSource(mixed, SPEC))


# -- cameras ------------------------------------------------------------------------------------------------
class FakeDepthCamera:
    """A depth camera adapter (what a RealSense adapter would be): 640 x 480 frames at 10 Hz, then the end."""

    def __init__(self, n: int) -> None:
        self.n, self.i, self.closed = n, 0, False

    def read(self) -> SensorFrame | None:
        if self.i >= self.n:
            return None
        self.i += 1
        return SensorFrame(1000.0 + 0.1 * self.i, depth_m=np.full((480, 640), float(self.i), np.float32))

    def close(self) -> None:
        self.closed = True

    def describe(self) -> dict[str, str]:
        return {"camera": "fake-depth"}


def test_a_depth_camera_adapter_flies_through_camera_source():
    cam = FakeDepthCamera(7)
    assert isinstance(cam, CameraAdapter)
    src = CameraSource(cam, SPEC, ("depth",))
    frames = frames_of(src)
    assert [f.depth_m.shape for f in frames] == [(72, 128)] * 7
    assert [float(f.depth_m[0, 0]) for f in frames] == [1, 2, 3, 4, 5, 6, 7]
    np.testing.assert_allclose([f.timestamp_s for f in frames], np.arange(7) / 10, atol=1e-9)
    assert [i for i, f in enumerate(frames) if f.decide] == [4]
    assert cam.closed and src.describe()["camera"] == "fake-depth"


def test_max_frames_stops_a_live_camera():
    cam = FakeDepthCamera(100)
    assert len(frames_of(CameraSource(cam, SPEC, ("depth",), max_frames=3))) == 3 and cam.closed


def test_camera_names_and_a_camera_that_does_not_open():
    assert parse_camera("camera:2") == 2
    with pytest.raises(ValueError, match="'camera:x': a camera is camera:N"):
        parse_camera("camera:x")
    with pytest.raises(ValueError, match=r"camera:97 does not open \(OpenCV VideoCapture\(97\) gives no frame\)"):
        open_sensor_source("camera:97", FrameSpec(input_kind="rgb"), policy_kind="rgb", detector_name="yolov4-tiny",
                           detector_kind="rgb")


# -- which pipelines a source can feed ---------------------------------------------------------------------
def test_the_seg_detector_on_a_source_without_segmentation_names_the_yolo_detector():
    with pytest.raises(ValueError, match="which v.avi does not have .* use --detector yolov4-tiny"):
        check_channels("v.avi", ("rgb",), "rgb", "seg", "segmentation")
    with pytest.raises(ValueError, match="the model reads depth frames; v.avi has rgb"):
        check_channels("v.avi", ("rgb",), "depth", "yolov4-tiny", "depth")
    check_channels("frames/", ("depth",), "depth", "yolov4-tiny", "depth")  # the real-vehicle pipeline: fine


def test_ldvrl_run_refuses_bad_sensor_sources_in_one_line(tmp_path):
    model = write_policy(tmp_path / "p.onnx")  # a depth policy
    video = write_video(tmp_path / "v.avi", 3)
    line = one_line_error(runner.invoke(app, ["--model", str(model), "--source", str(video)]))
    assert "the model reads depth frames" in line and "v.avi has rgb" in line
    depth_dir = tmp_path / "depth"
    depth_dir.mkdir()
    cv2.imwrite(str(depth_dir / "0.png"), np.zeros((72, 128), np.uint16))
    line = one_line_error(runner.invoke(app, ["--model", str(model), "--source", str(depth_dir)]))
    assert "detector 'seg' reads a segmentation image" in line and "--detector yolov4-tiny" in line
    line = one_line_error(runner.invoke(app, ["--model", str(model), "--source", str(tmp_path / "gone.mp4")]))
    assert "video file not found" in line
    line = one_line_error(runner.invoke(app, ["--model", str(model), "--source", str(tmp_path / "no" / "dir")]))
    assert "source not found" in line
    line = one_line_error(runner.invoke(app, ["--model", str(model), "--source", str(depth_dir),
                                              "--depth-topic", "/d"]))
    assert "--depth-topic /d: topics belong to ROS 2 bags" in line
