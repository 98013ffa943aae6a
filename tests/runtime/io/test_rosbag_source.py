"""ROS 2 bags (io/rosbag.py): topics, encodings, stamps, episodes and recorded actions, replayed by ldvrl-run.

The replay bag is built by hand for the steering policy of tests/runtime/policy_models.py, whose action is
known: a box at x1 = 32 px with a far (20 m) newest frame -> 6; the same box with a near (0 m) one -> 3;
no box and a near frame -> 0. Three decisions in two episodes:

=======  =====  ==========================  ==============  ===============
episode  frame  decision frame              policy's action  recorded action
=======  =====  ==========================  ==============  ===============
0        4      20 m, target at x 32..47    6               6
0        9      0 m, target at x 32..47     3               2 (disagrees)
1        4      0 m, no target              0               0
=======  =====  ==========================  ==============  ===============

So the replay agrees on 2 of 3 decisions and episode 0 of 2 succeeded (0.5).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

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
from ldvrl_runtime.io.rosbag import BagSource, BagWriter  # noqa: E402

SPEC = FrameSpec()
runner = CliRunner()
S = 1_000_000_000  # ns per second
P = 100_000_000  # ns per 0.1 s frame


def mask() -> np.ndarray:
    m = np.zeros((72, 128), np.uint16)
    m[10:20, 32:48] = 1
    return m


def known_bag(path: Path, storage: str = "mcap", depth_encoding: str = "32FC1") -> Path:
    episodes = [  # (start ns, decision frame depths, target visible, recorded actions, outcome)
        (1 * S, {4: 20.0, 9: 0.0}, True, [6, 2], ("success", True)),
        (3 * S, {4: 0.0}, False, [0], ("lost", False)),
    ]
    with BagWriter(path, storage=storage) as bag:
        for e, (base, decisive, visible, actions, (outcome, success)) in enumerate(episodes):
            bag.episode(base, {"event": "start", "episode": e, "env_seed": 2 * e + 1, "target_id": 1})
            n = max(decisive) + 1
            for i in range(n):
                ns = base + (i + 1) * P
                bag.image("/camera/depth/image", ns, np.full((72, 128), decisive.get(i, 10.0), np.float32),
                          depth_encoding)
                bag.image("/ldvrl/segmentation", ns, mask() if visible else np.zeros((72, 128), np.uint16), "mono16")
            for (i, _), a in zip(sorted(decisive.items()), actions, strict=True):
                bag.action(base + (i + 1) * P, a)
            bag.episode(base + (n + 1) * P, {"event": "end", "outcome": outcome, "success": success, "length": n})
    return path


def run_json(*args: str) -> dict:
    res = runner.invoke(app, [*args, "--json", "--no-progress"])
    assert res.exit_code == 0, res.output
    return json.loads(res.output[res.output.index("{"):])


@pytest.mark.parametrize("name,storage", [("bag.mcap", "mcap"), ("bag.db3", "mcap"), ("bagdir", "mcap"),
                                          ("bagdir", "sqlite3")])
def test_a_bag_replays_with_the_recorded_actions_outcomes_and_episodes(tmp_path, name, storage):
    bag = known_bag(tmp_path / name, storage)
    assert bag.is_file() == name.endswith((".mcap", ".db3"))
    if bag.is_dir():
        assert (bag / "metadata.yaml").is_file()
    out = run_json("--model", str(write_policy(tmp_path / "p.onnx")), "--source", str(bag))
    assert out["decisions"] == 3 and out["compared_decisions"] == 3
    assert out["agreement"] == pytest.approx(2 / 3)
    assert out["episodes"] == 2 and out["success_rate"] == 0.5
    assert out["outcomes"] == {"success": 1, "lost": 1} and out["outcomes_from"] == "recording"


def test_the_events_of_a_bag_carry_its_times_seeds_and_target(tmp_path):
    src = BagSource(known_bag(tmp_path / "b.mcap"), SPEC)
    src.select(("depth", "segmentation"))
    events = list(src)
    starts = [e for e in events if isinstance(e, EpisodeStart)]
    assert [(s.episode, s.env_seed, s.target_id) for s in starts] == [(0, 1, 1), (1, 3, 1)]
    ep0 = [e for e in events[: events.index(starts[1])] if isinstance(e, Frame)]
    np.testing.assert_allclose([f.timestamp_s for f in ep0], np.arange(10) / 10, atol=1e-9)  # from its first frame
    assert [f.recorded_action for f in ep0 if f.decide] == [6, 2]
    assert all(f.recorded_action is None for f in ep0 if not f.decide)
    assert ep0[4].seg[10, 32] == 1 and ep0[4].seg[9, 32] == 0 and float(ep0[4].depth_m[0, 0]) == 20.0
    ends = [e for e in events if isinstance(e, EpisodeEnd)]
    assert [(e.outcome, e.success, e.length) for e in ends] == [("success", True, 2), ("lost", False, 1)]


def test_episodes_limits_the_replay(tmp_path):
    src = BagSource(known_bag(tmp_path / "b.mcap"), SPEC, episodes=1)
    src.select(("depth",))
    assert sum(isinstance(e, EpisodeStart) for e in src) == 1


def test_16uc1_millimetres_at_640x480_are_cropped_and_resized_by_the_rule(tmp_path):
    rows, cols = np.mgrid[0:480, 0:640]
    depth_mm = (rows * 10 + cols % 10).astype(np.float64) / 1000.0  # metres that are whole millimetres
    depth_mm[0:60] = 0.0  # rows the crop removes
    with BagWriter(tmp_path / "b.mcap") as bag:
        bag.image("/cam/depth", 5 * S, depth_mm, "16UC1")
    src = BagSource(tmp_path / "b.mcap", SPEC)
    src.select(("depth",))
    (f,) = [e for e in src if isinstance(e, Frame)]
    # output (r, c) = source (60 + 5r + 2, 5c + 2): (10 (62 + 5r) + (5c + 2) % 10) mm
    want = (10 * (62 + 5 * np.arange(72))[:, None] + ((5 * np.arange(128) + 2) % 10)[None, :]) / 1000.0
    np.testing.assert_allclose(f.depth_m, want, rtol=1e-6)
    # BagWriter never writes a real reading as the 0 of "no reading": 0.0 m was clipped to 1 mm
    assert src.describe()["hole_fraction"] == 0.0


def test_a_colour_frame_joins_the_depth_frame_nearest_within_half_a_period(tmp_path):
    with BagWriter(tmp_path / "b.mcap") as bag:
        for i, rgb_offset_ms in enumerate((0, 20, 80)):  # 80 ms is further than 50 ms: no colour for frame 2
            ns = S + i * P
            bag.image("/d", ns, np.full((72, 128), 5.0, np.float32), "32FC1")
            bag.image("/c", ns + rgb_offset_ms * 1_000_000, np.full((72, 128, 3), i, np.uint8), "bgr8")
    src = BagSource(tmp_path / "b.mcap", SPEC)
    src.select(("depth", "rgb"))
    frames = [e for e in src if isinstance(e, Frame)]
    assert [None if f.rgb is None else int(f.rgb[0, 0, 0]) for f in frames] == [0, 1, None]


def test_a_zero_header_stamp_falls_back_to_the_log_time(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    with Writer(tmp_path / "raw", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection("/d", "sensor_msgs/msg/Image", typestore=ts)
        for i in range(2):
            msg = T["sensor_msgs/msg/Image"](header=T["std_msgs/msg/Header"](
                stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=""), height=1, width=1,
                encoding="32FC1", is_bigendian=0, step=4, data=np.array([1.0], "<f4").view(np.uint8))
            w.write(c, 7 * S + i * 3 * P, ts.serialize_cdr(msg, "sensor_msgs/msg/Image"))
    src = BagSource(tmp_path / "raw", FrameSpec(width=1, height=1))
    src.select(("depth",))
    np.testing.assert_allclose([e.timestamp_s for e in src if isinstance(e, Frame)], [0.0, 0.3], atol=1e-9)


# -- topics -------------------------------------------------------------------------------------------------
def two_depth_topics(path: Path, seg: bool = False) -> Path:
    with BagWriter(path) as bag:
        bag.image("/camera/depth/image_rect_raw", S, np.ones((72, 128)), "16UC1")
        bag.image("/camera/aligned_depth_to_color/image_raw", S, np.full((72, 128), 2.0), "16UC1")
        bag.image("/camera/color/image_raw", S, np.zeros((72, 128, 3), np.uint8), "rgb8")
        if seg:  # the seg detector needs the target id: an episode start event gives it
            bag.image("/seg", S, mask(), "mono16")
            bag.episode(S - 1, {"event": "start", "episode": 0, "target_id": 1})
    return path


def test_two_depth_topics_are_refused_with_both_named_until_one_is_chosen(tmp_path):
    bag = two_depth_topics(tmp_path / "rs.mcap")
    src = BagSource(bag, SPEC)
    with pytest.raises(ValueError, match="has 2 depth topics \\(/camera/depth/image_rect_raw, "
                                         "/camera/aligned_depth_to_color/image_raw\\): choose one with --depth-topic"):
        src.select(("depth",))
    src = BagSource(bag, SPEC, topics={"depth": "/camera/aligned_depth_to_color/image_raw"})
    src.select(("depth",))
    (f,) = [e for e in src if isinstance(e, Frame)]
    assert float(f.depth_m[0, 0]) == 2.0


def test_a_named_topic_that_is_missing_or_of_another_kind_is_refused(tmp_path):
    bag = two_depth_topics(tmp_path / "rs.mcap")
    with pytest.raises(ValueError, match=r"--depth-topic /nope is not an image topic .* topics: "
                                         r"/camera/depth/image_rect_raw \(sensor_msgs/msg/Image 16UC1\)"):
        BagSource(bag, SPEC, topics={"depth": "/nope"}).select(("depth",))
    with pytest.raises(ValueError, match="--depth-topic /camera/color/image_raw is a rgb topic \\(rgb8\\), not depth"):
        BagSource(bag, SPEC, topics={"depth": "/camera/color/image_raw"}).select(("depth",))


def test_ldvrl_run_takes_depth_topic_and_lists_the_topics_when_ambiguous(tmp_path):
    model = str(write_policy(tmp_path / "p.onnx"))
    with_seg = str(two_depth_topics(tmp_path / "rs-seg.mcap", seg=True))
    line = one_line_error(runner.invoke(app, ["--model", model, "--source", with_seg]))
    assert "has 2 depth topics" in line and "--depth-topic" in line
    res = runner.invoke(app, ["--model", model, "--source", with_seg, "--depth-topic", "/camera/depth/image_rect_raw",
                              "--json", "--no-progress"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.output[res.output.index("{"):])["decisions"] == 0  # one frame: no decision due yet
    bag = str(two_depth_topics(tmp_path / "rs.mcap"))
    line = one_line_error(runner.invoke(app, ["--model", model, "--source", bag]))
    assert "detector 'seg' reads a segmentation image" in line and "use --detector yolov4-tiny" in line


def write_raw_image_bag(path: Path, encoding: str) -> Path:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection("/cam/image", "sensor_msgs/msg/Image", typestore=ts)
        msg = T["sensor_msgs/msg/Image"](header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id=""), height=2, width=2,
            encoding=encoding, is_bigendian=0, step=4, data=np.zeros(8, np.uint8))
        w.write(c, S, ts.serialize_cdr(msg, "sensor_msgs/msg/Image"))
    return path


def test_an_unknown_encoding_is_named_with_the_valid_ones(tmp_path):
    src = BagSource(write_raw_image_bag(tmp_path / "yuv", "yuv422"), SPEC)
    with pytest.raises(ValueError, match=r"no depth image topic .*/cam/image yuv422: valid encodings are 16UC1 "
                                         r"\(depth\), 32FC1 \(depth\), rgb8 \(rgb\), bgr8 \(rgb\), mono16"):
        src.select(("depth",))
    with pytest.raises(ValueError, match=r"--depth-topic /cam/image has encoding 'yuv422'; valid: 16UC1"):
        BagSource(tmp_path / "yuv", SPEC, topics={"depth": "/cam/image"}).select(("depth",))


def test_a_bag_without_image_topics_missing_corrupt_or_without_rosbags_is_one_line(tmp_path, monkeypatch):
    model = str(write_policy(tmp_path / "p.onnx"))
    with BagWriter(tmp_path / "actions.mcap") as bag:
        bag.action(S, 3)
    line = one_line_error(runner.invoke(app, ["--model", model, "--source", str(tmp_path / "actions.mcap")]))
    assert "has no sensor_msgs/msg/Image topics (topics: /ldvrl/action (std_msgs/msg/UInt8))" in line
    line = one_line_error(runner.invoke(app, ["--model", model, "--source", str(tmp_path / "gone.mcap")]))
    assert "bag not found" in line and "gone.mcap" in line
    (tmp_path / "junk.mcap").write_bytes(b"\x89MCAP0\r\n" + b"garbage" * 20)
    line = one_line_error(runner.invoke(app, ["--model", model, "--source", str(tmp_path / "junk.mcap")]))
    assert "junk.mcap is not a readable ROS 2 bag" in line
    monkeypatch.setitem(sys.modules, "rosbags", None)
    line = one_line_error(runner.invoke(app, ["--model", model, "--source", str(tmp_path / "actions.mcap")]))
    assert line == "error: ROS 2 bags need the rosbags package: pip install 'ldvrl-bench[ros]'"


def test_the_writer_never_overwrites_and_leaves_nothing_on_failure(tmp_path):
    known_bag(tmp_path / "b.mcap")
    with pytest.raises(ValueError, match="exists; pass --force"):
        BagWriter(tmp_path / "b.mcap")
    with pytest.raises(RuntimeError), BagWriter(tmp_path / "c.mcap") as bag:
        bag.action(S, 1)
        raise RuntimeError("stop")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.mcap"]  # no c.mcap, no temporary folder
    with pytest.raises(ValueError, match="image for /x has encoding 'mono8'"), BagWriter(tmp_path / "d.mcap") as bag:
        bag.image("/x", S, np.zeros((2, 2), np.uint8), "mono8")


@pytest.mark.parametrize("offset", [100, 250, 1300])  # inside its chunks: the zstd (or rosbags') reader fails
def test_a_bag_damaged_mid_stream_is_one_line_naming_the_file(tmp_path, offset):
    bag = known_bag(tmp_path / "bag.mcap")
    data = bytearray(bag.read_bytes())
    data[offset:offset + 32] = bytes(b ^ 0xFF for b in data[offset:offset + 32])
    bag.write_bytes(bytes(data))
    res = runner.invoke(app, ["--model", str(write_policy(tmp_path / "p.onnx")), "--source", str(bag),
                              "--no-progress"])
    assert res.exit_code == 2, res.output
    line = one_line_error(res)
    assert line.startswith(f"error: {bag} is damaged past its header (") and line.endswith("record or copy the bag "
                                                                                           "again")


def test_force_into_a_bag_folder_replaces_the_bag_and_keeps_the_users_other_files(tmp_path):
    folder = tmp_path / "bagdir"
    known_bag(folder, storage="mcap")
    (folder / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="already holds files; pass --force"):
        BagWriter(folder, storage="sqlite3")
    with BagWriter(folder, storage="sqlite3", force=True) as bag:
        bag.action(1, 3)
    names = sorted(p.name for p in folder.iterdir())
    assert names == ["bagdir.db3", "metadata.yaml", "notes.txt"]  # the old bagdir.mcap went, the user's file stayed
    assert (folder / "notes.txt").read_text() == "mine"
