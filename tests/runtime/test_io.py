"""Sources and sinks: sink output, the sink's rate / heartbeat / failsafe, the recording format and its source."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from ldvrl_runtime.actions import ActionSpeeds
from ldvrl_runtime.frames import FrameSpec, quantize_depth
from ldvrl_runtime.io import (
    HOVER_COMMAND,
    EpisodeEnd,
    EpisodeStart,
    Frame,
    JsonLinesSink,
    NullSink,
    PrintSink,
    RecordedSource,
    Sink,
    make_sink,
    read_recording,
    source_factory,
    write_recording,
)
from ldvrl_runtime.io.recording import RECORDING_FORMAT

FWD = ActionSpeeds().command(6)  # (2, 0, 0, 0)
RIGHT = ActionSpeeds().command(0)  # (0, 2, 0, 0)


# ---------------------------------------------------------------------------------------------------- sinks
def test_jsonl_sink_writes_one_line_per_command_and_ends_with_the_failsafe(tmp_path):
    path = tmp_path / "cmd.jsonl"
    with JsonLinesSink(path) as sink:
        sink.send(FWD, 0.5, 6)
        sink.send(RIGHT, 1.0, 0)
    lines = [json.loads(x) for x in path.read_text().splitlines()]
    assert lines == [
        {"t": 0.5, "kind": "command", "action": 6, "action_name": "MoveForward", "forward": 2.0, "right": 0.0,
         "up": 0.0, "yaw_right": 0.0},
        {"t": 1.0, "kind": "command", "action": 0, "action_name": "MoveRight", "forward": 0.0, "right": 2.0,
         "up": 0.0, "yaw_right": 0.0},
        {"t": 1.0, "kind": "failsafe", "forward": 0.0, "right": 0.0, "up": 0.0, "yaw_right": 0.0},
    ]


def test_jsonl_sink_never_overwrites_a_file(tmp_path):
    path = tmp_path / "cmd.jsonl"
    path.write_text("keep me\n")
    with pytest.raises(ValueError, match="exists: the jsonl sink never overwrites"):
        JsonLinesSink(path)
    assert path.read_text() == "keep me\n"


def test_print_sink_prints_a_readable_line():
    out = io.StringIO()
    sink = PrintSink(out)
    sink.send(ActionSpeeds().command(2), 0.5, 2)
    sink.close()
    first, last = out.getvalue().splitlines()
    assert first == "t=    0.500s TurnRight   forward=+0.00 right=+0.00 up=+0.00 yaw_right=+0.785 rad/s"
    assert last == "t=    0.500s failsafe    forward=+0.00 right=+0.00 up=+0.00 yaw_right=+0.000 rad/s"


def test_null_sink_counts_and_refuses_after_close():
    sink = NullSink()
    sink.send(FWD, 0.0)
    sink.close()
    sink.close()  # idempotent: one failsafe
    assert sink.counts == {"command": 1, "repeat": 0, "heartbeat": 0, "failsafe": 1, "clamped": 0}
    with pytest.raises(RuntimeError, match="closed"):
        sink.send(FWD, 1.0)


class LinkSink(Sink):
    """A MAVLink-like sink: records writes and heartbeats."""

    name = "link"

    def __init__(self, **kw) -> None:
        super().__init__(**kw)
        self.writes: list[tuple[float, str, tuple[float, ...]]] = []
        self.beats: list[float] = []

    def _write(self, command, timestamp_s, kind, action) -> None:
        self.writes.append((timestamp_s, kind, tuple(command)))

    def heartbeat(self, timestamp_s: float) -> None:
        self.beats.append(timestamp_s)


def test_a_rate_limited_sink_repeats_the_last_command_and_beats_its_heartbeat():
    sink = LinkSink(rate_hz=10.0, heartbeat_hz=1.0)
    sink.tick(0.0)  # nothing sent yet: no repeat, first heartbeat
    sink.send(FWD, 0.0)
    for t in (0.05, 0.1, 0.15, 0.2, 0.5, 1.0):
        sink.tick(t)
    sink.send(RIGHT, 1.02)
    sink.tick(1.1)  # 0.08 s after the new command: not due
    sink.close(1.2)
    assert [(t, k) for t, k, _ in sink.writes] == [(0.0, "command"), (0.1, "repeat"), (0.2, "repeat"),
                                                   (0.5, "repeat"), (1.0, "repeat"), (1.02, "command"),
                                                   (1.2, "failsafe")]
    assert sink.writes[1][2] == tuple(FWD) and sink.writes[-1][2] == tuple(HOVER_COMMAND)
    assert sink.beats == [0.0, 1.0]


def test_sink_rates_must_be_positive():
    with pytest.raises(ValueError, match="rate_hz"):
        LinkSink(rate_hz=0.0)


def test_make_sink_by_name(tmp_path):
    assert isinstance(make_sink("null"), NullSink)
    assert isinstance(make_sink("jsonl", out=tmp_path / "a.jsonl"), JsonLinesSink)
    with pytest.raises(ValueError, match="unknown sink 'udp': choose one of print, jsonl, null"):
        make_sink("udp")
    with pytest.raises(ValueError, match="needs a file: add --sink-out"):
        make_sink("jsonl")
    with pytest.raises(ValueError, match="only for the jsonl sink"):
        make_sink("print", out=tmp_path / "b.jsonl")


def test_an_unknown_source_name_says_what_is_installed():
    with pytest.raises(ValueError, match="no source 'camera' is installed"):
        source_factory("camera")


# ----------------------------------------------------------------------------------------------- recordings
SPEC = FrameSpec(width=8, height=6, n_frames=3, max_depth_m=10.0)


def tiny_recording(path, *, q: bool = True):
    """Two episodes (2 and 1 decisions); depth of row r, frame j = r + j metres."""
    n, (h, w) = 3, (SPEC.height, SPEC.width)
    depth = np.array([[np.full((h, w), r + j, np.float32) for j in range(SPEC.n_frames)] for r in range(n)])
    mask = np.zeros((n, h, w), np.uint8)
    mask[:, 1:3, 2:4] = 1
    arrays = {"depth_codes": quantize_depth(depth, SPEC.max_depth_m),
              "boxes": np.tile(np.float32([2, 1, 4, 3]), (n, 1)), "target_mask": mask,
              "actions": np.array([6, 2, 7], np.int16), "episode": np.array([0, 0, 1], np.int32),
              "step": np.array([0, 1, 0], np.int32)}
    if q:
        arrays["q_values"] = np.zeros((n, 8), np.float32)
    header = {"frame_spec": SPEC.to_dict(), "frame_interval_s": 0.1, "action_duration_s": 0.5,
              "recorder": {"policy": "test"},
              "episodes": [{"env_seed": 1, "outcome": "success", "success": True, "length": 2},
                           {"env_seed": 3, "outcome": "lost", "success": False, "length": 1}]}
    return write_recording(path, header, arrays)


def test_a_recording_round_trips_and_replays_as_frames_with_the_recorded_actions(tmp_path):
    path = tiny_recording(tmp_path / "rec.npz")
    rec = read_recording(path)
    assert rec.header["format"] == RECORDING_FORMAT and rec.spec == SPEC and len(rec) == 3
    events = list(RecordedSource(path))
    kinds = [{EpisodeStart: "S", Frame: "F", EpisodeEnd: "E"}[type(e)] for e in events]
    assert "".join(kinds) == "S" + "FFF" * 2 + "E" + "S" + "FFF" + "E"
    frames = [e for e in events if isinstance(e, Frame)]
    # within a decision the frames are 0.1 s apart and the last ends the 0.5 s action
    assert [f.timestamp_s for f in frames[:6]] == [0.3, 0.4, 0.5, 0.8, 0.9, 1.0]
    assert [f.decide for f in frames[:3]] == [False, False, True]
    assert [f.recorded_action for f in frames if f.decide] == [6, 2, 7]
    # depth comes back in metres within the uint8 bound (10 m / 510)
    assert abs(float(frames[4].depth_m[0, 0]) - 2.0) <= 10.0 / 510
    assert frames[2].seg is not None and frames[2].seg[1, 2] == 1 and frames[0].seg is None
    start, end = events[0], events[7]
    assert isinstance(start, EpisodeStart) and start.env_seed == 1 and start.target_id == 1
    assert isinstance(end, EpisodeEnd) and end.outcome == "success" and end.length == 2
    assert len(list(RecordedSource(path, episodes=1))) == 8
    with pytest.raises(ValueError, match="holds 2 episode"):
        RecordedSource(path, episodes=3)


def test_recordings_are_written_atomically_and_never_hold_objects(tmp_path):
    path = tiny_recording(tmp_path / "rec.npz")
    assert [p.name for p in tmp_path.iterdir()] == ["rec.npz"]
    with np.load(path, allow_pickle=False) as z:  # would raise on an object array
        assert sorted(z.files) == ["actions", "boxes", "depth_codes", "episode", "header", "q_values", "step",
                                   "target_mask"]


def test_a_bad_recording_is_not_written(tmp_path):
    good = read_recording(tiny_recording(tmp_path / "good.npz"))
    arrays = dict(good.arrays, actions=good.arrays["actions"].astype(np.int64))
    head = {k: v for k, v in good.header.items() if k not in ("format", "depth_encoding")}
    with pytest.raises(ValueError, match=r"actions is int64 \(3,\), expected int16 \(3,\)"):
        write_recording(tmp_path / "bad.npz", head, arrays)
    assert not (tmp_path / "bad.npz").exists()


@pytest.mark.parametrize("mutate, message", [
    (lambda a: a.pop("header"), "has no 'header'"),
    (lambda a: a.update(header=np.frombuffer(b"{not json", np.uint8)), "header is not valid JSON"),
    (lambda a: a.update(header=np.frombuffer(json.dumps({"format": "v0"}).encode(), np.uint8)),
     "format is 'v0', this runtime reads"),
    (lambda a: a.pop("boxes"), r"missing arrays \['boxes'\]"),
    (lambda a: a.update(extra=np.zeros(3)), r"unknown arrays \['extra'\]"),
    (lambda a: a.update(episode=np.array([1, 0, 1], np.int32)), "episode ids must be sorted"),
])
def test_damaged_recordings_are_refused_with_the_reason(tmp_path, mutate, message):
    with np.load(tiny_recording(tmp_path / "rec.npz")) as z:
        arrays = {k: z[k] for k in z.files}
    mutate(arrays)
    bad = tmp_path / "bad.npz"
    np.savez(bad, **arrays)
    with pytest.raises(ValueError, match=message):
        read_recording(bad)


def test_a_file_that_is_not_an_npz_is_refused(tmp_path):
    p = tmp_path / "x.npz"
    p.write_bytes(b"garbage")
    with pytest.raises(ValueError, match="not a readable .npz recording"):
        read_recording(p)
    with pytest.raises(ValueError, match="recording not found.*dataset episodes"):
        read_recording(tmp_path / "missing.npz")
