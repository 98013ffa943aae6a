"""Flight recordings for Foxglove (``ldvrl-run --record FLIGHT.mcap``): three episodes of the simulator through the
real command, read back with the mcap reader: channels, schemas, counts per decision, log times, contents; the
refusals; what a Ctrl-C and a SIGKILL leave."""

from __future__ import annotations

import base64
import json
import os
import signal
import subprocess
import sys
import textwrap
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/runtime: the hand-made policy
from cli_output import one_line_error  # noqa: E402
from policy_models import write_policy  # noqa: E402

from ldvrl_runtime.cli import app  # noqa: E402
from ldvrl_runtime.io.base import EpisodeEnd, EpisodeStart, Frame  # noqa: E402

mcap_reader = pytest.importorskip("mcap.reader", reason="mcap is the optional [foxglove] extra")
from ldvrl_runtime.io.flight_mcap import FlightRecorder, mcap_summary  # noqa: E402

runner = CliRunner()
#: What each channel must be (the docs' table), written out here rather than read from the module.
EXPECTED_CHANNELS = {
    "/camera/depth": "foxglove.RawImage", "/camera/rgb": "foxglove.RawImage",
    "/camera/annotations": "foxglove.ImageAnnotations", "/tracker/decision": "ldvrl.Decision",
    "/vehicle/setpoint": "ldvrl.VelocitySetpoint", "/vehicle/pose": "foxglove.PoseInFrame",
    "/target/pose": "foxglove.PoseInFrame", "/scene": "foxglove.SceneUpdate", "/episode": "ldvrl.EpisodeEvent",
}
#: Foxglove's required fields (foxglove-sdk schemas/jsonschema/*.json), by schema.
FOXGLOVE_REQUIRED = {
    "foxglove.RawImage": {"timestamp", "frame_id", "width", "height", "encoding", "step", "data"},
    "foxglove.PoseInFrame": {"timestamp", "frame_id", "pose"},
    "foxglove.ImageAnnotations": {"circles", "points", "texts"},
    "foxglove.SceneUpdate": {"deletions", "entities"},
}
SCENE_ENTITY_REQUIRED = {"timestamp", "frame_id", "id", "lifetime", "frame_locked", "metadata", "arrows", "cubes",
                         "spheres", "cylinders", "lines", "triangles", "texts", "models"}
#: Paper Table 1 as shipped (forward, right, up m/s; yaw right rad/s), by action id.
TABLE = {0: (0, 2, 0, 0), 1: (0, -2, 0, 0), 2: (0, 0, 0, 0.785398), 3: (0, 0, 0, -0.785398), 4: (0, 0, 1, 0),
         5: (0, 0, -1, 0), 6: (2, 0, 0, 0), 7: (0, 0, 0, 0)}
FRAMES_PER_STEP, PERIOD_NS = 5, 100_000_000


def read_all(path: Path) -> list[tuple[str, str, int, dict]]:
    """(topic, schema name, log time, decoded message) in file order."""
    with open(path, "rb") as fh:
        return [(ch.topic, schema.name, msg.log_time, json.loads(msg.data))
                for schema, ch, msg in mcap_reader.make_reader(fh).iter_messages(log_time_order=False)]


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    pytest.importorskip("pybullet", reason="the simulator source is the [sim] extra")
    tmp = tmp_path_factory.mktemp("flight")
    model, out = write_policy(tmp / "p.onnx"), tmp / "flight.mcap"
    res = runner.invoke(app, ["--model", str(model), "--episodes", "3", "--record", str(out), "--json",
                              "--no-progress"])
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout), out, read_all(out)


def test_three_episodes_have_every_channel_with_its_schema_and_a_message_per_frame_or_decision(flight):
    summary, out, msgs = flight
    decisions = summary["decisions"]
    assert summary["episodes"] == 3 and decisions > 0
    topics = {t: s for t, s, _, _ in msgs}
    assert topics == EXPECTED_CHANNELS
    counts = Counter(t for t, _, _, _ in msgs)
    lengths = [m["length"] for t, _, _, m in msgs if t == "/episode" and m["event"] == "end"]
    assert len(lengths) == 3 and sum(lengths) == decisions  # one decision per env step
    assert counts["/camera/depth"] == counts["/camera/rgb"] == FRAMES_PER_STEP * decisions
    for per_decision in ("/tracker/decision", "/camera/annotations", "/vehicle/setpoint", "/vehicle/pose",
                         "/target/pose", "/scene"):
        assert counts[per_decision] == decisions, per_decision
    assert counts["/episode"] == 6
    assert summary["recording"]["messages"] == dict(counts)
    # the summary section agrees with what was read message by message
    info = mcap_summary(out)
    assert {c["topic"]: (c["schema"], c["messages"]) for c in info["channels"]} == {
        t: (s, counts[t]) for t, s in EXPECTED_CHANNELS.items()}
    assert all(c["message_encoding"] == "json" and c["schema_encoding"] == "jsonschema" for c in info["channels"])
    assert info["metadata"]["ldvrl"]["ended"] == "complete"
    assert [e["length"] for e in info["episodes"]] == lengths and [e["env_seed"] for e in info["episodes"]] == [1, 3, 5]


def test_log_times_never_go_back_and_frames_are_one_camera_period_apart(flight):
    _, _, msgs = flight
    times = [t for _, _, t, _ in msgs]
    assert times == sorted(times)  # in file order: the recorder writes on one timeline
    episodes: list[list[int]] = []
    for topic, _, t, m in msgs:
        if topic == "/episode" and m["event"] == "start":
            episodes.append([])
        elif topic == "/camera/depth":
            episodes[-1].append(t)
    assert len(episodes) == 3
    for depth in episodes:
        assert all(abs(b - a - PERIOD_NS) <= 1_000 for a, b in zip(depth, depth[1:], strict=False))
    for prev, nxt in zip(episodes, episodes[1:], strict=False):  # the sim's clock restarts: 1 s between episodes
        assert abs(nxt[0] - prev[-1] - 1_000_000_000) <= 1_000
    # each decision sits on its decide frame (the 5th of each step), and so do its set-point, box and poses
    decide_times = [t for ep in episodes for t in ep[FRAMES_PER_STEP - 1::FRAMES_PER_STEP]]
    for topic in ("/tracker/decision", "/vehicle/setpoint", "/camera/annotations", "/vehicle/pose"):
        assert [t for tp, _, t, _ in msgs if tp == topic] == decide_times, topic
    # the timestamp inside a message is its log time
    for _, _, t, m in msgs:
        if "timestamp" in m:
            assert m["timestamp"]["sec"] * 1_000_000_000 + m["timestamp"]["nsec"] == t


def test_messages_carry_what_a_viewer_needs(flight):
    _, _, msgs = flight
    for _, schema, _, m in msgs:
        if schema in FOXGLOVE_REQUIRED:
            assert FOXGLOVE_REQUIRED[schema] <= set(m), schema
        if schema == "foxglove.SceneUpdate":
            assert [e["id"] for e in m["entities"]] == ["vehicle", "target"]
            assert all(SCENE_ENTITY_REQUIRED <= set(e) for e in m["entities"])
    depth = next(m for t, _, _, m in msgs if t == "/camera/depth")
    assert (depth["width"], depth["height"], depth["encoding"], depth["step"]) == (128, 72, "32FC1", 512)
    px = np.frombuffer(base64.b64decode(depth["data"]), dtype="<f4").reshape(72, 128)
    assert 0.0 <= px.min() and px.max() <= 20.0 and px.max() > px.min()  # planar metres, clipped at 20 m
    rgb = next(m for t, _, _, m in msgs if t == "/camera/rgb")
    assert (rgb["encoding"], rgb["step"], len(base64.b64decode(rgb["data"]))) == ("rgb8", 384, 72 * 128 * 3)
    decisions = [m for t, _, _, m in msgs if t == "/tracker/decision"]
    setpoints = [m for t, _, _, m in msgs if t == "/vehicle/setpoint"]
    for d, s in zip(decisions, setpoints, strict=True):
        assert len(d["q_values"]) == 8 and d["reason"] == "policy"
        assert d["action"] == int(np.argmax(d["q_values"])) and d["q_max"] == max(d["q_values"])
        got = (s["forward_mps"], s["right_mps"], s["up_mps"], s["yaw_right_rad_s"])
        assert got == pytest.approx(TABLE[d["action"]], abs=1e-6) and s["source"] == "sink"
        assert (len(d["box"]) == 4) == d["target_visible"]
    assert any(d["target_visible"] for d in decisions)
    boxes = [m for t, _, _, m in msgs if t == "/camera/annotations"]
    for d, b in zip(decisions, boxes, strict=True):
        assert len(b["points"]) == (1 if d["target_visible"] else 0)
        if b["points"]:
            x1, y1, x2, y2 = d["box"]
            assert [(p["x"], p["y"]) for p in b["points"][0]["points"]] == [(x1, y1), (x2, y1), (x2, y2), (x1, y2)]
    vehicle = [m for t, _, _, m in msgs if t == "/vehicle/pose"]
    assert all(v["frame_id"] == "world" and v["pose"]["position"]["z"] > 0.5 for v in vehicle)  # it flies
    q = vehicle[0]["pose"]["orientation"]
    assert q["x"] == q["y"] == 0.0 and q["z"] ** 2 + q["w"] ** 2 == pytest.approx(1.0)  # a yaw about z


def test_an_existing_file_or_another_suffix_is_refused_in_one_line_and_left_alone(tmp_path):
    model = write_policy(tmp_path / "p.onnx")
    kept = tmp_path / "flight.mcap"
    kept.write_bytes(b"someone's flight")
    for extra in ([], ["--force"]):  # --force replaces --out files, never a recording
        line = one_line_error(runner.invoke(app, ["--model", str(model), "--record", str(kept), *extra]))
        assert line == f"error: --record {kept} exists; a recording is never overwritten: name a new file"
    assert kept.read_bytes() == b"someone's flight"
    line = one_line_error(runner.invoke(app, ["--model", str(model), "--record", str(tmp_path / "flight.bag")]))
    assert "a flight recording is an .mcap file" in line and "flight.bag" in line
    assert not (tmp_path / "flight.bag").exists()


def test_without_the_mcap_package_the_extra_is_named(tmp_path, monkeypatch):
    model = write_policy(tmp_path / "p.onnx")
    monkeypatch.setitem(sys.modules, "mcap", None)  # import mcap -> ImportError, as when it is not installed
    line = one_line_error(runner.invoke(app, ["--model", str(model), "--record", str(tmp_path / "f.mcap")]))
    assert "pip install 'ldvrl-bench[foxglove]'" in line
    assert not (tmp_path / "f.mcap").exists()


def frame(t: float, decide: bool = False) -> Frame:
    return Frame(timestamp_s=t, depth_m=np.full((72, 128), 5.0, np.float32), decide=decide)


def test_an_interrupted_recording_is_kept_finished_and_says_so(tmp_path):
    out = tmp_path / "cut.mcap"
    with pytest.raises(KeyboardInterrupt), FlightRecorder(out) as rec:
        rec.event(EpisodeStart(0, env_seed=1))
        for k in range(3):
            rec.event(frame(0.1 * (k + 1)))
        raise KeyboardInterrupt
    info = mcap_summary(out)
    assert [(c["topic"], c["messages"]) for c in info["channels"]] == [("/camera/depth", 3), ("/episode", 1)]
    assert info["metadata"]["ldvrl"]["ended"] == "interrupted"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.mcap"]  # no temporary left beside it


def test_a_killed_recorder_leaves_no_file_under_the_name(tmp_path):
    out = tmp_path / "killed.mcap"
    script = textwrap.dedent(f"""
        import os, signal, numpy as np
        from ldvrl_runtime.io.base import EpisodeStart, Frame
        from ldvrl_runtime.io.flight_mcap import FlightRecorder
        rec = FlightRecorder({str(out)!r}).__enter__()
        rec.event(EpisodeStart(0))
        for k in range(30):
            rec.event(Frame(timestamp_s=0.1 * (k + 1), depth_m=np.zeros((72, 128), np.float32)))
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=60)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()
    assert not out.exists()
    left = [p.name for p in tmp_path.iterdir()]
    assert len(left) == 1 and left[0].startswith(".killed.mcap.tmp"), left  # hidden, for remove_stale_temps


def test_an_episode_whose_clock_goes_on_keeps_its_own_times(tmp_path):
    """A continuous source clock (sim serve, a bag) is not shifted: only a clock that restarts is."""
    out = tmp_path / "c.mcap"
    with FlightRecorder(out) as rec:
        rec.event(EpisodeStart(0))
        rec.event(frame(0.1))
        rec.event(frame(0.2, decide=True))
        rec.event(EpisodeEnd(0, outcome="success", success=True, length=1))
        rec.event(EpisodeStart(1))
        rec.event(frame(5.0))
    depth = [t for topic, _, t, _ in read_all(out) if topic == "/camera/depth"]
    assert [b - depth[0] for b in depth] == [0, 100_000_000, 4_900_000_000]
    assert os.path.getsize(out) > 0


def test_the_set_point_recorded_is_the_one_the_sink_sent_clamped_into_the_envelope(tmp_path):
    """The shipped model flies MoveForward (2 m/s in its table); with --max-horizontal-mps 1 the sink sends 1 m/s,
    and that is what the recording shows beside the decision's action."""
    pytest.importorskip("pybullet", reason="the simulator source is the [sim] extra")
    out = tmp_path / "slow.mcap"
    res = runner.invoke(app, ["--model", "weights/dqn.onnx", "--episodes", "1", "--max-horizontal-mps", "1",
                              "--record", str(out), "--no-progress"])
    assert res.exit_code == 0, res.output
    msgs = read_all(out)
    decisions = [m for t, _, _, m in msgs if t == "/tracker/decision"]
    setpoints = [m for t, _, _, m in msgs if t == "/vehicle/setpoint"]
    forward = [s for d, s in zip(decisions, setpoints, strict=True) if d["action"] == 6]
    assert forward, "the shipped model flew no MoveForward in its first episode"
    assert all((s["forward_mps"], s["right_mps"]) == pytest.approx((1.0, 0.0)) for s in forward)
    assert all(np.hypot(s["forward_mps"], s["right_mps"]) <= 1.0 + 1e-6 for s in setpoints)
