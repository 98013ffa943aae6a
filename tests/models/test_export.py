"""`ldvrl-bench export`: contract names and metadata, parity on recorded states, the runtime loads the file,
bad inputs give one line, and the shipped weights/dqn.onnx matches its source and manifest."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from table_networks import constant_q_model
from typer.testing import CliRunner

from ldvrl_bench.agents.ddpg import DDPGAgent, DDPGConfig
from ldvrl_bench.agents.dqn import DQNAgent, DQNConfig
from ldvrl_bench.agents.networks import NetworkConfig
from ldvrl_bench.cli import app
from ldvrl_bench.models import export as ex
from ldvrl_bench.runs.config import RunConfig
from ldvrl_bench.runs.model_files import save_model
from ldvrl_runtime.detectors.model_files import sidecar_path, verify_model_file
from ldvrl_runtime.frames import FrameSpec
from ldvrl_runtime.policy import METADATA_KEYS, MODEL_FORMAT, OnnxPolicy

WEIGHTS = Path(__file__).resolve().parents[2] / "weights"
TINY_NET = NetworkConfig(conv_layers=((4, 5, 4), (8, 3, 2)), fc_dims=(32, 16), head_hidden=(16,))
TOY_SPEC = {"depth": FrameSpec(width=64, height=36, input_kind="depth"),
            "rgb": FrameSpec(width=64, height=36, input_kind="rgb")}


def _tiny_model(tmp_path: Path, encoder: str = "stack", kind: str = "depth", seed: int = 0) -> Path:
    torch.manual_seed(seed)
    net = NetworkConfig(encoder=encoder, conv_layers=TINY_NET.conv_layers, fc_dims=TINY_NET.fc_dims,
                        head_hidden=TINY_NET.head_hidden)
    agent = DQNAgent(DQNConfig(network=net), TOY_SPEC[kind])
    path = tmp_path / f"tiny-{encoder}-{kind}.pt"
    save_model(path, agent, RunConfig(env="toy", input_kind=kind), TOY_SPEC[kind], episode=1)
    return path


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    d = tmp_path_factory.mktemp("export")
    pt = _tiny_model(d)
    res = ex.export_model(pt, d / "tiny.onnx", n_states=60, seed=0)
    return pt, d / "tiny.onnx", res


def test_export_matches_torch_on_recorded_toy_states(tiny):
    _, onnx_path, res = tiny
    par = res["parity"]
    assert par["ok"] and par["n_states"] == 60
    assert par["max_abs_dq"] <= 1e-4
    assert par["disagreements_outside_ties"] == 0
    assert "real episodes" in par["states"]


def test_metadata_is_exactly_the_contract(tiny):
    pt, onnx_path, _ = tiny
    model = onnx.load(str(onnx_path))
    meta = {p.key: p.value for p in model.metadata_props}
    assert set(meta) == set(METADATA_KEYS)
    assert meta["ldvrl.format"] == MODEL_FORMAT
    assert json.loads(meta["ldvrl.frame_spec"]) == {"width": 64, "height": 36, "n_frames": 5, "max_depth_m": 20.0,
                                                    "input_kind": "depth"}
    assert meta["ldvrl.encoder"] == "stack" and meta["ldvrl.n_actions"] == "8" and meta["ldvrl.algo"] == "dqn"
    assert json.loads(meta["ldvrl.action_speeds"]) == {"horizontal_mps": 2.0, "vertical_mps": 1.0,
                                                       "yaw_rate_dps": 45.0}
    assert meta["ldvrl.source_sha256"] == hashlib.sha256(pt.read_bytes()).hexdigest()
    assert meta["ldvrl.source_run"] == "tiny-stack-depth.pt"  # outside checkout and cache: its name
    ins = [(i.name, [d.dim_param or d.dim_value for d in i.type.tensor_type.shape.dim]) for i in model.graph.input]
    assert ins == [("depth_frames", ["batch", 5, 36, 64]), ("bounding_box", ["batch", 4])]
    outs = [(o.name, [d.dim_param or d.dim_value for d in o.type.tensor_type.shape.dim]) for o in model.graph.output]
    assert outs == [("q_values", ["batch", 8])]


def test_sidecar_carries_sha256_and_parity_and_verifies(tiny):
    _, onnx_path, res = tiny
    side = json.loads(sidecar_path(onnx_path).read_text())
    assert side["sha256"] == hashlib.sha256(onnx_path.read_bytes()).hexdigest() == res["sha256"]
    assert side["trained"] is True and side["kind"] == "export-onnx"
    assert side["results"]["parity"]["max_abs_dq"] == res["parity"]["max_abs_dq"]
    assert "onnxruntime" in side["versions"]
    assert verify_model_file(onnx_path, "x")["sha256"] == res["sha256"]


def test_runtime_onnx_policy_loads_the_export_and_acts_like_torch(tiny):
    pt, onnx_path, _ = tiny
    policy = OnnxPolicy(onnx_path)
    assert policy.spec == TOY_SPEC["depth"] and policy.n_actions == 8 and policy.encoder == "stack"
    net = ex.load_q_network(pt).net
    frames, bbox = ex.recorded_states(pt, n_states=10, seed=3)
    for f, b in zip(frames, bbox, strict=True):
        q_t = net(torch.from_numpy(f[None]), torch.from_numpy(b[None]))[0].detach().numpy()
        np.testing.assert_allclose(policy.q_values(f, b), q_t, atol=1e-4)
        assert policy.act(f, b) == int(np.argmax(q_t))


@pytest.mark.parametrize("encoder, kind", [("lstm", "depth"), ("stack", "rgb"), ("lstm", "rgb")])
def test_both_encoders_and_inputs_export_with_a_dynamic_batch(tmp_path, encoder, kind):
    pt = _tiny_model(tmp_path, encoder, kind, seed=1)
    out = tmp_path / "m.onnx"
    res = ex.export_model(pt, out, n_states=20)
    assert res["parity"]["ok"]
    sess = ex.ort_session(out)
    names = [i.name for i in sess.get_inputs()]
    assert names == [{"depth": "depth_frames", "rgb": "rgb_frames"}[kind], "bounding_box"]
    spec = TOY_SPEC[kind]
    x = np.random.default_rng(0).random((3, spec.channels, 36, 64), dtype=np.float32)
    b = np.array([[0.1, 0.2, 0.3, 0.4], [-1, -1, -1, -1], [0.0, 0.0, 1.0, 1.0]], np.float32)
    (q,) = sess.run(["q_values"], {names[0]: x, "bounding_box": b})
    q_t = ex.load_q_network(pt).net(torch.from_numpy(x), torch.from_numpy(b)).detach().numpy()
    assert q.shape == (3, 8)
    np.testing.assert_allclose(q, q_t, atol=1e-5)


def test_export_refuses_and_writes_nothing_when_parity_fails(tmp_path, monkeypatch):
    pt = _tiny_model(tmp_path)
    real = ex.torch_q_values
    monkeypatch.setattr(ex, "torch_q_values", lambda *a, **k: real(*a, **k) + np.float32(1e-3))
    out = tmp_path / "bad.onnx"
    with pytest.raises(RuntimeError, match="disagrees with torch"):
        ex.export_model(pt, out, n_states=10)
    assert not out.exists() and not sidecar_path(out).exists()


def test_manifest_beside_the_output_gets_the_new_sha256(tmp_path):
    pt = _tiny_model(tmp_path)
    out_dir = tmp_path / "w"
    out_dir.mkdir()
    (out_dir / "manifest.json").write_text(json.dumps({"files": {"dqn.onnx": {"sha256": "0" * 64, "bytes": 1}}}))
    ex.export_model(pt, out_dir / "dqn.onnx", n_states=5, force=True)
    files = json.loads((out_dir / "manifest.json").read_text())["files"]
    assert files["dqn.onnx"]["sha256"] == hashlib.sha256((out_dir / "dqn.onnx").read_bytes()).hexdigest()
    assert "dqn.onnx.manifest.json" in files


def test_action_agreement_counts_by_hand():
    ref = np.array([[0.0, 1.0, 0.5], [2.0, 2.0, 0.0], [0.0, 0.0, 3.0], [1.0, 0.9999, 0.0]], np.float32)
    other = np.array([[0.0, 1.0, 0.5], [2.0, 2.1, 0.0], [3.1, 0.0, 3.0], [0.9, 1.0, 0.0]], np.float32)
    res = ex.action_agreement(ref, other, tie_tolerance=1e-3)
    # rows 1, 2, 3 disagree; rows 1 (gap 0) and 3 (gap 1e-4) are near-ties, row 2 (gap 3) is not
    assert res == {"n_states": 4, "argmax_agreement": 0.25, "argmax_disagreements": 3, "near_ties": 2,
                   "disagreements_outside_ties": 1}


@pytest.mark.parametrize(("other_row", "ok", "near_ties", "outside"), [
    # the reference's best two differ by 0.5e-4 (a near-tie under tol 1e-4): a flip within |dQ| <= tol is
    # float noise on equally good actions, accepted
    ([1.00003, 1.00001, 0.0], True, 1, 0),
    # the same flip with |dQ| 1.2e-4 > tol: refused on |dQ| alone
    ([1.00003, 0.99993, 0.0], False, 1, 0),
])
def test_parity_accepts_a_flip_on_a_near_tie_within_the_tolerance(monkeypatch, other_row, ok, near_ties, outside):
    ref = np.array([[1.0, 1.00005, 0.0], [0.0, 0.0, 3.0]], np.float64)
    other = np.array([other_row, [0.0, 0.0, 3.0]], np.float64)
    monkeypatch.setattr(ex, "torch_q_values", lambda net, frames, bbox: ref)
    monkeypatch.setattr(ex, "ort_q_values", lambda session, frames, bbox: other)
    res = ex.parity(None, None, np.zeros((2, 1)), np.zeros((2, 4)), tolerance=1e-4)
    assert res["ok"] is ok
    assert (res["argmax_disagreements"], res["near_ties"], res["disagreements_outside_ties"]) == (1, near_ties,
                                                                                                   outside)


def test_parity_refuses_a_flip_outside_a_near_tie_even_when_max_dq_is_within_the_tolerance(monkeypatch):
    """Best two 1.5e-4 apart (not a tie under tol 1e-4), each moved 0.9e-4 towards the other: max |dQ| passes,
    the argmax flips on a state where one action is better: refused."""
    ref = np.array([[1.0, 1.00015, 0.0], [0.0, 0.0, 3.0]], np.float64)
    other = np.array([[1.00009, 1.00006, 0.0], [0.0, 0.0, 3.0]], np.float64)
    monkeypatch.setattr(ex, "torch_q_values", lambda net, frames, bbox: ref)
    monkeypatch.setattr(ex, "ort_q_values", lambda session, frames, bbox: other)
    res = ex.parity(None, None, np.zeros((2, 1)), np.zeros((2, 4)), tolerance=1e-4)
    assert res["max_abs_dq"] == pytest.approx(0.9e-4, abs=1e-9) and res["max_abs_dq"] <= 1e-4
    assert (res["ok"], res["near_ties"], res["disagreements_outside_ties"]) == (False, 0, 1)


# ------------------------------------------------------------------------------------------ CLI errors


def _cli(*args: str):
    return CliRunner().invoke(app, ["export", *args])


def test_cli_refuses_to_overwrite_without_force(tmp_path):
    pt = _tiny_model(tmp_path)
    out = tmp_path / "exists.onnx"
    out.write_bytes(b"keep me")
    r = _cli("--run", str(pt), "--out", str(out))
    assert r.exit_code == 2
    assert r.output.strip().splitlines() == [f"error: --out {out} exists; pass --force to replace it"]
    assert out.read_bytes() == b"keep me"


@pytest.mark.parametrize("case, message", [
    ("missing", "does not exist"),
    ("not_pt", "is not a .pt model file or a run directory"),
    ("empty_dir", "is a directory without a model.pt"),
    ("ddpg", "export writes a DQN's Q-network"),
    ("bad_out", "must end in .onnx"),
    ("tolerance", "tolerance must be > 0"),
    ("precision", "precision must be one of fp32, int8-blockwise-fc, got 'int4'"),
])
def test_cli_bad_inputs_are_one_line(tmp_path, case, message):
    out, extra = tmp_path / "m.onnx", []
    run = tmp_path / "nope.pt"
    if case == "not_pt":
        run = tmp_path / "model.txt"
        run.write_text("x")
    elif case == "empty_dir":
        run = tmp_path / "run"
        run.mkdir()
    elif case == "ddpg":
        run = tmp_path / "ddpg.pt"
        agent = DDPGAgent(DDPGConfig(network=TINY_NET), TOY_SPEC["depth"])
        save_model(run, agent, RunConfig(algo="ddpg", env="toy"), TOY_SPEC["depth"], episode=1)
    elif case == "bad_out":
        run, out = _tiny_model(tmp_path), tmp_path / "m.pt"
    elif case == "tolerance":
        run, extra = _tiny_model(tmp_path), ["--tolerance", "0"]
    elif case == "precision":
        run, extra = _tiny_model(tmp_path), ["--precision", "int4"]
    r = _cli("--run", str(run), "--out", str(out), *extra)
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], r.output
    assert not out.exists()


def test_cli_reports_parity_in_its_output(tmp_path):
    pt = _tiny_model(tmp_path)
    r = _cli("--run", str(pt), "--out", str(tmp_path / "m.onnx"), "--states", "12", "--json")
    assert r.exit_code == 0, r.output
    res = json.loads(r.output)
    assert res["parity"]["n_states"] == 12 and res["parity"]["argmax_agreement"] == 1.0
    assert res["parity"]["max_abs_dq"] <= 1e-4


# ------------------------------------------------------------------------------------- the shipped file


def test_shipped_onnx_matches_its_source_manifest_and_sidecar():
    onnx_path, pt = WEIGHTS / "dqn.onnx", WEIGHTS / "dqn-depth-stack.pt"
    digest = hashlib.sha256(onnx_path.read_bytes()).hexdigest()
    files = json.loads((WEIGHTS / "manifest.json").read_text())["files"]
    assert files["dqn.onnx"]["sha256"] == digest
    side = json.loads(sidecar_path(onnx_path).read_text())
    assert side["sha256"] == digest
    par = side["results"]["parity"]
    assert par["ok"] and par["n_states"] >= 200 and par["max_abs_dq"] <= 1e-4 and par["argmax_agreement"] == 1.0
    policy = OnnxPolicy(onnx_path)
    assert policy.source_sha256 == hashlib.sha256(pt.read_bytes()).hexdigest()
    assert policy.spec == FrameSpec() and policy.encoder == "stack"


def test_check_states_can_come_from_a_recording(tmp_path):
    recording = Path(__file__).resolve().parents[2] / "datasets" / "dqn-episodes.npz"
    res = ex.export_model(WEIGHTS / "dqn-depth-stack.pt", tmp_path / "dqn.onnx", states_from=recording)
    par = res["parity"]
    with np.load(recording) as z:
        decisions = len(z["actions"])  # the recording's own count, read from its arrays
    assert par["ok"] and par["n_states"] == decisions
    assert par["states"].startswith(f"{decisions} decisions of the recording")
    # a recording of other frames is refused, naming both layouts
    with pytest.raises(ValueError, match="has frames .* the model reads"):
        ex.export_model(_tiny_model(tmp_path), tmp_path / "tiny.onnx", states_from=recording)


# ------------------------------------------------------------------------------------ reduced precision

BIG_FC_NET = NetworkConfig(conv_layers=((4, 3, 2), (16, 3, 1)), fc_dims=(16,), head_hidden=())  # K = 16*15*29


def test_int8_blockwise_export_is_checked_by_agreement_and_loads_in_the_runtime(tmp_path):
    torch.manual_seed(0)
    agent = DQNAgent(DQNConfig(network=BIG_FC_NET), TOY_SPEC["depth"])
    pt = tmp_path / "big.pt"
    save_model(pt, agent, RunConfig(env="toy"), TOY_SPEC["depth"], episode=1)
    out = tmp_path / "big-int8.onnx"
    res = ex.export_model(pt, out, n_states=40, precision="int8-blockwise-fc", min_agreement=0.5)
    assert res["precision"] == "int8-blockwise-fc" and res["parity"]["min_agreement"] == 0.5
    assert res["parity"]["ok"] == (res["parity"]["argmax_agreement"] >= 0.5)
    ops = [n.op_type for n in onnx.load(str(out)).graph.node]
    assert ops.count("MatMulNBits") == 1 and ops.count("Gemm") == 1  # the 6960-wide layer; the head stays fp32
    assert {p.key for p in onnx.load(str(out)).metadata_props} == set(METADATA_KEYS)
    assert OnnxPolicy(out).n_actions == 8
    assert json.loads(sidecar_path(out).read_text())["results"]["precision"] == "int8-blockwise-fc"


def test_int8_export_below_the_agreement_bar_writes_nothing(tmp_path, monkeypatch):
    torch.manual_seed(0)
    agent = DQNAgent(DQNConfig(network=BIG_FC_NET), TOY_SPEC["depth"])
    pt = tmp_path / "big.pt"
    save_model(pt, agent, RunConfig(env="toy"), TOY_SPEC["depth"], episode=1)
    real = ex.torch_q_values

    def shuffled(*a, **k):  # torch "prefers" a different action in every state
        q = real(*a, **k)
        return np.roll(q, 1, axis=1) + np.eye(8, dtype=np.float32)[(q.argmax(1) + 3) % 8] * 100

    monkeypatch.setattr(ex, "torch_q_values", shuffled)
    out = tmp_path / "bad-int8.onnx"
    with pytest.raises(RuntimeError, match=r"agrees with torch on 0\.00% of 20 states \(needs 99\.00%\)"):
        ex.export_model(pt, out, n_states=20, precision="int8-blockwise-fc")
    assert not out.exists()


def test_shipped_int8_onnx_matches_its_manifest_and_passed_its_check():
    path = WEIGHTS / "dqn-int8.onnx"
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    assert json.loads((WEIGHTS / "manifest.json").read_text())["files"]["dqn-int8.onnx"]["sha256"] == digest
    side = json.loads(sidecar_path(path).read_text())
    assert side["sha256"] == digest and side["results"]["precision"] == "int8-blockwise-fc"
    par = side["results"]["parity"]
    assert par["ok"] and par["n_states"] >= 200 and par["argmax_agreement"] >= 0.99
    policy = OnnxPolicy(path)
    assert policy.source_sha256 == hashlib.sha256((WEIGHTS / "dqn-depth-stack.pt").read_bytes()).hexdigest()


def test_a_q_ensemble_exports_as_one_graph_that_serves_the_members_mean(tmp_path):
    """`weights ensemble` of two tiny models: the ONNX file's Q-values are the mean of the two sources' own,
    and vote, cautious and mirrored ensembles' graphs export too (parity with torch on the recorded states)."""
    from ldvrl_bench.models.derive import ensemble_models

    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a, b = _tiny_model(tmp_path / "a", seed=3), _tiny_model(tmp_path / "b", seed=4)
    ensemble_models([a, b], tmp_path / "ens.pt")
    res = ex.export_model(tmp_path / "ens.pt", tmp_path / "ens.onnx", n_states=20)
    assert res["parity"]["ok"]
    ensemble_models([a, b], tmp_path / "vote.pt", rule="vote")
    vote = ex.export_model(tmp_path / "vote.pt", tmp_path / "vote.onnx", n_states=20)
    assert vote["parity"]["ok"] and vote["parity"]["max_abs_dq"] <= 1e-4
    ensemble_models([a, b], tmp_path / "cautious.pt", rule="cautious")  # its Hover lift is in the graph too
    cautious = ex.export_model(tmp_path / "cautious.pt", tmp_path / "cautious.onnx", n_states=20)
    assert cautious["parity"]["ok"] and cautious["parity"]["max_abs_dq"] <= 1e-4
    ensemble_models([a, b], tmp_path / "mirror.pt", rule="cautious", mirror=True)  # the flip is in the graph too
    mirror = ex.export_model(tmp_path / "mirror.pt", tmp_path / "mirror.onnx", n_states=20)
    assert mirror["parity"]["ok"] and mirror["parity"]["max_abs_dq"] <= 1e-4
    x = np.random.default_rng(1).random((2, TOY_SPEC["depth"].channels, 36, 64), dtype=np.float32)
    box = np.array([[0.1, 0.2, 0.3, 0.4], [-1, -1, -1, -1]], np.float32)
    (q,) = ex.ort_session(tmp_path / "ens.onnx").run(["q_values"], {"depth_frames": x, "bounding_box": box})
    with torch.no_grad():
        members = [ex.load_q_network(p).net(torch.from_numpy(x), torch.from_numpy(box)).numpy() for p in (a, b)]
    np.testing.assert_allclose(q, (members[0] + members[1]) / 2, atol=1e-5)


def test_a_cautious_ensembles_onnx_graph_lifts_hover_where_one_member_ranks_it_first(tmp_path):
    """Constant-Q members (two rank MoveRight first, one Hover): the exported graph's scores are the hand-worked
    ones, on every state: MoveRight 2 votes + 0.5 (the highest mean), Hover 1 vote + 1/36 + 3 (the member count)."""
    from ldvrl_bench.models.derive import ensemble_models

    spec = TOY_SPEC["depth"]
    right, hover = [9.0] + [0.0] * 7, [0.0] * 7 + [1.0]
    members = [constant_q_model(tmp_path / f"m{k}.pt", q, seed=k, spec=spec)
               for k, q in enumerate((right, right, hover))]
    ensemble_models(members, tmp_path / "cautious.pt", rule="cautious")
    ex.export_model(tmp_path / "cautious.pt", tmp_path / "cautious.onnx", n_states=5)
    x = np.random.default_rng(2).random((3, spec.channels, spec.height, spec.width), dtype=np.float32)
    box = np.array([[0.1, 0.2, 0.3, 0.4], [-1, -1, -1, -1], [0.5, 0.5, 0.1, 0.1]], np.float32)
    (q,) = ex.ort_session(tmp_path / "cautious.onnx").run(["q_values"], {"depth_frames": x, "bounding_box": box})
    np.testing.assert_allclose(q, [[2.5, 0, 0, 0, 0, 0, 0, 4 + 1 / 36]] * 3, atol=1e-6)
    assert (q.argmax(axis=1) == 7).all()
