"""The camera over ZeroMQ: the message schema round trip, the endpoint rule, the source over real loopback TCP."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest

from ldvrl_runtime.frames import FrameSpec
from ldvrl_runtime.io.base import EpisodeEnd, EpisodeStart, Frame
from ldvrl_runtime.io.zmq_camera import (
    TOPICS,
    check_endpoint,
    decode_event,
    encode_event,
)

zmq = pytest.importorskip("zmq", reason="pyzmq is the optional [zmq] extra")

from ldvrl_runtime.io.zmq_camera import CameraPublisher, ZmqCameraSource  # noqa: E402


def frame(t: float, decide: bool = False, h: int = 72, w: int = 128) -> Frame:
    rng = np.random.default_rng(int(t * 10))
    return Frame(timestamp_s=t, depth_m=rng.random((h, w), dtype=np.float32) * 20,
                 rgb=rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
                 seg=rng.integers(-1, 9, (h, w)).astype(np.int32), decide=decide)


def test_a_frame_round_trips_bit_exact_with_its_header():
    f = frame(1.3, decide=True)
    parts = [bytes(p) for p in encode_event(f, seq=41)]
    assert parts[0] == TOPICS["frame"] and len(parts) == 5
    back, head = decode_event(parts)
    assert head["seq"] == 41 and head["v"] == 1 and back.decide is True and back.timestamp_s == 1.3
    assert [c["kind"] for c in head["channels"]] == ["depth", "rgb", "segmentation"]
    np.testing.assert_array_equal(back.depth_m, f.depth_m)
    np.testing.assert_array_equal(back.rgb, f.rgb)
    np.testing.assert_array_equal(back.seg, f.seg)
    assert back.depth_m.dtype == np.float32 and back.seg.dtype == np.int32


def test_episode_events_and_the_stream_end_round_trip():
    start = EpisodeStart(3, env_seed=7, target_id=5, frame_period_s=0.1, info={"world_seed": 0})
    back, _ = decode_event([bytes(p) for p in encode_event(start)])
    assert back == start
    end = EpisodeEnd(3, outcome="lost", success=False, length=12, info={"env_seed": 7})
    assert decode_event([bytes(p) for p in encode_event(end)])[0] == end
    assert decode_event([bytes(p) for p in encode_event(None)])[0] is None


def test_a_frame_whose_parts_disagree_with_its_header_is_refused():
    parts = [bytes(p) for p in encode_event(frame(0.1))]
    with pytest.raises(ValueError, match="names 3 image"):
        decode_event(parts[:3])
    with pytest.raises(ValueError, match="'depth': 100 values for shape"):
        decode_event([parts[0], parts[1], parts[2][:400], parts[3], parts[4]])
    with pytest.raises(ValueError, match="schema version 2"):
        decode_event([parts[0], parts[1].replace(b'"v": 1', b'"v": 2'), *parts[2:]])


def test_endpoints_are_tcp_host_port_only():
    assert check_endpoint("tcp://127.0.0.1:5570") == "tcp://127.0.0.1:5570"
    for bad in ("tcp://127.0.0.1", "udp://127.0.0.1:5570", "tcp://*:5570", "tcp://999.1.1.1:5570",
                "tcp://127.0.0.1:0", "epgm://239.0.0.1:5570", "ipc:///tmp/x"):
        with pytest.raises(ValueError, match="is not tcp://HOST:PORT") as e:
            check_endpoint(bad)
        assert repr(bad) in str(e.value)


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_the_source_yields_what_the_publisher_sends_from_the_first_episode_start():
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    pub = CameraPublisher(endpoint)
    src = ZmqCameraSource(f"zmq:{endpoint}", FrameSpec(), idle_timeout_s=5.0, log=None)
    got: list = []
    reader = threading.Thread(target=lambda: got.extend(src), daemon=True)
    reader.start()
    try:
        # the slow joiner: frames published before the subscription took hold, then one before any start
        deadline = time.monotonic() + 5.0
        while not got and time.monotonic() < deadline:
            pub.publish(frame(0.0))
            time.sleep(0.02)
            if src.counts["skipped_before_start"]:
                break
        pub.publish(EpisodeStart(0, env_seed=1, target_id=4))
        sent = [frame(0.1 * (k + 1), decide=k == 4) for k in range(5)]
        for k, f in enumerate(sent):
            if k == 2:
                pub.seq += 2  # two frames lost on the way: counted as missed
            pub.publish(f)
        pub.publish(EpisodeEnd(0, outcome="success", success=True, length=1))
        pub.publish(None)
        reader.join(timeout=5.0)
    finally:
        pub.close()
    assert not reader.is_alive() and src.ended_by == "stream_end"
    assert isinstance(got[0], EpisodeStart) and got[0].target_id == 4
    frames = [e for e in got if isinstance(e, Frame)]
    assert [f.timestamp_s for f in frames] == [f.timestamp_s for f in sent] and frames[-1].decide
    np.testing.assert_array_equal(frames[2].depth_m, sent[2].depth_m)
    assert isinstance(got[-1], EpisodeEnd) and got[-1].outcome == "success"
    assert src.counts["frames"] == 5 and src.counts["missed_frames"] == 2 and src.counts["skipped_before_start"] >= 1


def test_frames_of_another_size_are_refused_naming_both():
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    pub = CameraPublisher(endpoint)
    src = ZmqCameraSource(endpoint, FrameSpec(), idle_timeout_s=3.0, log=None)
    errors: list = []

    def read() -> None:
        try:
            list(src)
        except ValueError as exc:
            errors.append(str(exc))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 3.0
        while reader.is_alive() and time.monotonic() < deadline:
            pub.publish(EpisodeStart(0))
            pub.publish(frame(0.1, h=48, w=64))
            time.sleep(0.05)
        reader.join(timeout=3.0)
    finally:
        pub.close()
    assert errors and "depth frames are 64x48, the model reads 128x72" in errors[0]


def test_a_silent_publisher_ends_the_stream_after_the_idle_timeout():
    src = ZmqCameraSource(f"tcp://127.0.0.1:{free_tcp_port()}", FrameSpec(), idle_timeout_s=0.2, log=None)
    assert list(src) == [] and src.ended_by == "idle_timeout"


def test_ldvrl_run_labels_the_outcomes_of_a_stream_as_the_stream_s_not_a_recording_s(tmp_path):
    """`ldvrl-run --source zmq:...`: the success rate comes from the publisher's episode ends (sim serve's world),
    so the summary says `stream` (it said `recording`, which is a replay's)."""
    import json
    import sys
    from pathlib import Path

    from typer.testing import CliRunner

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/runtime: the hand-made policy
    from policy_models import write_policy

    from ldvrl_runtime.cli import app

    model = write_policy(tmp_path / "p.onnx")
    endpoint = f"tcp://127.0.0.1:{free_tcp_port()}"
    pub = CameraPublisher(endpoint)
    stop = threading.Event()

    def publish() -> None:  # whole episodes over and over: the subscriber's first complete one is flown
        deadline = time.monotonic() + 20.0
        while not stop.is_set() and time.monotonic() < deadline:
            pub.publish(EpisodeStart(0, env_seed=7, target_id=4))
            for k in range(5):
                pub.publish(frame(0.1 * (k + 1), decide=k == 4))
            pub.publish(EpisodeEnd(0, outcome="success", success=True, length=1))
            time.sleep(0.05)

    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    try:
        runner = CliRunner()
        res = runner.invoke(app, ["--model", str(model), "--source", f"zmq:{endpoint}", "--episodes", "1", "--json",
                                  "--no-progress"])
        table = runner.invoke(app, ["--model", str(model), "--source", f"zmq:{endpoint}", "--episodes", "1",
                                    "--no-progress"])
    finally:
        stop.set()
        thread.join(timeout=5.0)
        pub.close()
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert (out["outcomes_from"], out["outcomes"], out["success_rate"]) == ("stream", {"success": 1}, 1.0)
    assert table.exit_code == 0, table.output
    assert "success rate (stream)" in table.stdout and "recording" not in table.stdout
