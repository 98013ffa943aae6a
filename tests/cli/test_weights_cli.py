"""`ldvrl-bench weights ...`: init, cfgs, export-onnx, verify."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from ldvrl_bench.cli import app
from ldvrl_bench.yolo.cfgs import micro_cfg
from ldvrl_runtime.detectors import OnnxYoloDetector
from ldvrl_runtime.detectors.model_files import sha256_file, sidecar_path

runner = CliRunner()


def _cfg(tmp_path, channels=3):
    p = tmp_path / "micro.cfg"
    p.write_text(micro_cfg(128, 96, channels=channels, classes=2))
    return p


def test_init_writes_seeded_untrained_weights_with_a_sidecar(tmp_path):
    cfg = _cfg(tmp_path)
    for name in ("a", "b"):
        res = runner.invoke(app, ["weights", "init", "--cfg", str(cfg), "--seed", "7", "--out",
                                  str(tmp_path / f"{name}.weights")])
        assert res.exit_code == 0, res.output
        assert "untrained" in res.output
    a, b = tmp_path / "a.weights", tmp_path / "b.weights"
    assert sha256_file(a) == sha256_file(b)
    side = json.loads(sidecar_path(a).read_text())
    assert side["trained"] is False and side["seed"] == 7 and side["sha256"] == sha256_file(a)


def test_init_refuses_to_overwrite_trained_weights(tmp_path):
    cfg = _cfg(tmp_path)
    out = tmp_path / "w.weights"
    assert runner.invoke(app, ["weights", "init", "--cfg", str(cfg), "--out", str(out)]).exit_code == 0
    side = json.loads(sidecar_path(out).read_text())
    side["trained"] = True
    sidecar_path(out).write_text(json.dumps(side))
    res = runner.invoke(app, ["weights", "init", "--cfg", str(cfg), "--out", str(out)])
    assert res.exit_code == 2 and "trained" in res.output
    assert runner.invoke(app, ["weights", "init", "--cfg", str(cfg), "--out", str(out), "--force"]).exit_code == 0


def test_init_and_export_never_replace_a_file_without_force(tmp_path):
    cfg = _cfg(tmp_path)
    mine = tmp_path / "mine.bin"
    mine.write_text("mine")
    res = runner.invoke(app, ["weights", "init", "--cfg", str(cfg), "--out", str(mine)])
    assert res.exit_code == 2 and f"--out {mine} exists; pass --force" in res.output
    w = tmp_path / "w.weights"
    assert runner.invoke(app, ["weights", "init", "--cfg", str(cfg), "--out", str(w)]).exit_code == 0
    res = runner.invoke(app, ["weights", "export-onnx", "--cfg", str(cfg), "--weights", str(w), "--out", str(mine)])
    assert res.exit_code == 2 and f"--out {mine} exists; pass --force" in res.output
    assert mine.read_text() == "mine"


def test_init_with_a_missing_cfg_is_a_clear_error(tmp_path):
    res = runner.invoke(app, ["weights", "init", "--cfg", str(tmp_path / "no.cfg"), "--out", str(tmp_path / "w")])
    assert res.exit_code == 2
    assert "cfg not found" in res.output and "Traceback" not in res.output


def test_export_onnx_then_verify(tmp_path):
    cfg = _cfg(tmp_path, channels=1)
    w, o = tmp_path / "w.weights", tmp_path / "m.onnx"
    assert runner.invoke(app, ["weights", "init", "--cfg", str(cfg), "--out", str(w)]).exit_code == 0
    res = runner.invoke(app, ["weights", "export-onnx", "--cfg", str(cfg), "--weights", str(w), "--out", str(o),
                              "--size", "256x160"])
    assert res.exit_code == 0, res.output
    det = OnnxYoloDetector(o)
    assert (det.net_w, det.net_h, det.fixed_size) == (256, 160, True)
    res = runner.invoke(app, ["weights", "verify", str(o)])
    assert res.exit_code == 0 and json.loads(res.output)["size"] == "256x160"
    res = runner.invoke(app, ["weights", "verify", str(w), "--cfg", str(cfg)])
    info = json.loads(res.output)
    assert res.exit_code == 0 and info["trained"] is False and info["header"] == "0.2.5"


def test_export_onnx_rejects_bad_size_and_conflicting_options(tmp_path):
    cfg = _cfg(tmp_path)
    w = tmp_path / "w.weights"
    runner.invoke(app, ["weights", "init", "--cfg", str(cfg), "--out", str(w)])
    res = runner.invoke(app, ["weights", "export-onnx", "--cfg", str(cfg), "--weights", str(w), "--out",
                              str(tmp_path / "m.onnx"), "--size", "128x72"])
    assert res.exit_code == 2 and "not a multiple of 32" in res.output
    res = runner.invoke(app, ["weights", "export-onnx", "--cfg", str(cfg), "--weights", str(w), "--out",
                              str(tmp_path / "m.onnx"), "--size", "128x96", "--dynamic-size"])
    assert res.exit_code == 2 and "exclusive" in res.output


def test_verify_reports_truncated_and_lfs_files(tmp_path):
    cfg = _cfg(tmp_path)
    w = tmp_path / "w.weights"
    runner.invoke(app, ["weights", "init", "--cfg", str(cfg), "--out", str(w)])
    cut = tmp_path / "cut.weights"
    cut.write_bytes(w.read_bytes()[:1000])
    res = runner.invoke(app, ["weights", "verify", str(cut), "--cfg", str(cfg)])
    assert res.exit_code == 2 and "truncated" in res.output
    lfs = tmp_path / "lfs.weights"
    lfs.write_text("version https://git-lfs.github.com/spec/v1\noid sha256:00\nsize 1\n")
    res = runner.invoke(app, ["weights", "verify", str(lfs), "--cfg", str(cfg)])
    assert res.exit_code == 2 and "git-LFS pointer" in res.output
    res = runner.invoke(app, ["weights", "verify", str(w)])
    assert res.exit_code == 2 and "--cfg is required" in res.output


def test_cfgs_writes_and_checks(tmp_path):
    res = runner.invoke(app, ["weights", "cfgs", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    assert len(list(tmp_path.glob("*.cfg"))) == 8 and (tmp_path / "manifest.json").is_file()
    assert runner.invoke(app, ["weights", "cfgs", "--out", str(tmp_path), "--check"]).exit_code == 0
    edited = tmp_path / "yolov4-tiny-1cls-rgb.cfg"
    edited.write_text(edited.read_text().replace("filters=512", "filters=500", 1))
    res = runner.invoke(app, ["weights", "cfgs", "--out", str(tmp_path), "--check"])
    assert res.exit_code == 1 and "yolov4-tiny-1cls-rgb.cfg" in res.output


def test_shipped_lists_the_checkout_files_and_the_cache(monkeypatch, tmp_path):
    monkeypatch.setenv("LDVRL_CACHE_DIR", str(tmp_path / "c"))
    monkeypatch.delenv("LDVRL_WEIGHTS_DIR", raising=False)
    res = runner.invoke(app, ["weights", "shipped", "--json"])
    assert res.exit_code == 0, res.output
    info = json.loads(res.output)
    root = Path(__file__).resolve().parents[2]
    assert Path(info["weights_dir"]) == root / "weights" and Path(info["cache_dir"]) == tmp_path / "c"
    assert info["files"]["manifest.json"] == str(root / "weights" / "manifest.json")
    assert "yolov4-tiny-1cls-depth.cfg" in info["files"]


def test_ensure_names_the_valid_architectures():
    res = runner.invoke(app, ["weights", "ensure", "--arch", "yolov9"])
    assert res.exit_code == 2 and res.output.strip() == "error: --arch must be one of yolov4-tiny, yolov4, got 'yolov9'"
    res = runner.invoke(app, ["weights", "ensure", "--classes", "3"])
    assert res.exit_code == 2 and "--classes must be one of 1, 80 (the shipped cfgs), got 3" in res.output


def test_verify_knows_every_shipped_kind():
    root = Path(__file__).resolve().parents[2] / "weights"
    kinds = {}
    for name in ("dqn.onnx", "dqn-depth-stack.pt", "yolov4-tiny-1cls-rgb.cfg"):
        if not (root / name).is_file():
            continue
        res = runner.invoke(app, ["weights", "verify", str(root / name)])
        assert res.exit_code == 0, res.output
        kinds[name] = json.loads(res.output)
    assert kinds["dqn-depth-stack.pt"]["kind"] == "torch-model" and kinds["dqn-depth-stack.pt"]["in_manifest"]
    cfg = kinds["yolov4-tiny-1cls-rgb.cfg"]
    assert cfg["kind"] == "darknet-cfg" and cfg["layers"] == 38 and cfg["in_manifest"]
    if "dqn.onnx" in kinds:
        assert kinds["dqn.onnx"]["kind"] == "policy-onnx" and kinds["dqn.onnx"]["n_actions"] == 8


def test_verify_refuses_an_edited_shipped_model(tmp_path):
    root = Path(__file__).resolve().parents[2] / "weights"
    (tmp_path / "manifest.json").write_bytes((root / "manifest.json").read_bytes())
    edited = tmp_path / "dqn-depth-stack.pt"
    data = bytearray((root / "dqn-depth-stack.pt").read_bytes())
    data[-1] ^= 1  # one bit
    edited.write_bytes(bytes(data))
    res = runner.invoke(app, ["weights", "verify", str(edited)])
    assert res.exit_code == 2 and "does not match" in res.output and "the shipped file was edited" in res.output
    res = runner.invoke(app, ["weights", "verify", str(tmp_path / "nope.weights")])
    assert res.exit_code == 2 and "model file not found" in res.output


def test_cfgs_out_must_be_a_folder(tmp_path):
    mine = tmp_path / "notes.txt"
    mine.write_text("mine")
    res = runner.invoke(app, ["weights", "cfgs", "--out", str(mine)])
    assert res.exit_code == 2 and f"--out must be a folder, but {mine} is a file" in res.output
    assert mine.read_text() == "mine"


def test_average_writes_the_mean_of_snapshots_and_refuses_to_overwrite(tmp_path):
    import torch

    from ldvrl_bench.agents.dqn import DQNAgent, DQNConfig
    from ldvrl_bench.agents.networks import NetworkConfig
    from ldvrl_bench.runs.config import RunConfig
    from ldvrl_bench.runs.model_files import load_model, save_model
    from ldvrl_runtime.frames import FrameSpec

    spec = FrameSpec(width=32, height=32, n_frames=2)
    srcs = []
    for episode, fill in ((500, -1.0), (550, 3.0)):
        agent = DQNAgent(DQNConfig(network=NetworkConfig(fc_dims=(8,))), spec)
        with torch.no_grad():
            for p in agent.q.parameters():
                p.fill_(fill)
        srcs.append(tmp_path / f"model-000{episode}.pt")
        save_model(srcs[-1], agent, RunConfig(env="toy"), spec, episode)
    out = tmp_path / "avg.pt"
    res = runner.invoke(app, ["weights", "average", *map(str, srcs), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "the mean of 2 snapshots (episodes 500, 550)" in res.output
    assert all(torch.equal(t, torch.ones_like(t)) for t in load_model(out)[0].q.state_dict().values())
    again = runner.invoke(app, ["weights", "average", *map(str, srcs), "--out", str(out)])
    assert again.exit_code != 0 and "avg.pt exists" in again.output
    one = runner.invoke(app, ["weights", "average", str(srcs[0]), "--out", str(tmp_path / "one.pt")])
    assert one.exit_code != 0 and "give two or more snapshots of one run to average (got 1)" in one.output


def test_ensemble_writes_the_mean_q_of_models_and_refuses_to_overwrite(tmp_path):
    import torch

    from ldvrl_bench.agents.dqn import DQNAgent, DQNConfig
    from ldvrl_bench.agents.networks import NetworkConfig
    from ldvrl_bench.runs.config import RunConfig
    from ldvrl_bench.runs.model_files import load_model, save_model
    from ldvrl_runtime.frames import FrameSpec

    spec = FrameSpec(width=32, height=32, n_frames=2)
    srcs = []
    for seed, hover_q in ((0, 1.0), (4, 5.0)):
        agent = DQNAgent(DQNConfig(network=NetworkConfig(fc_dims=(8,))), spec)
        with torch.no_grad():
            params = list(agent.q.parameters())
            for p in params:
                p.zero_()
            params[-1][7] = hover_q  # Q(s, Hover) = hover_q, every other Q 0, whatever s
        srcs.append(tmp_path / f"seed{seed}.pt")
        save_model(srcs[-1], agent, RunConfig(env="toy", seed=seed), spec, 300)
    out = tmp_path / "ens.pt"
    res = runner.invoke(app, ["weights", "ensemble", *map(str, srcs), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "the mean of 2 models (run seeds 0, 4)" in res.output
    with torch.no_grad():
        q = load_model(out)[0].q(torch.zeros(1, 2, 32, 32), torch.zeros(1, 4))
    assert q.tolist() == [[0.0] * 7 + [3.0]]  # (1 + 5) / 2
    again = runner.invoke(app, ["weights", "ensemble", *map(str, srcs), "--out", str(out)])
    assert again.exit_code != 0 and "ens.pt exists" in again.output
    mirrored = runner.invoke(app, ["weights", "ensemble", *map(str, srcs), "--rule", "cautious", "--mirror", "--out",
                                   str(tmp_path / "mirror.pt")])
    assert mirrored.exit_code == 0, mirrored.output
    assert "the cautious of 2 models and their mirror images (run seeds 0, 4)" in mirrored.output
    assert load_model(tmp_path / "mirror.pt")[1]["agent_config"]["ensemble_mirror"] is True


def test_mirror_symmetrise_writes_beside_the_model_and_refuses_to_overwrite(tmp_path):
    from ldvrl_bench.agents.dqn import DQNAgent, DQNConfig
    from ldvrl_bench.agents.networks import NetworkConfig
    from ldvrl_bench.runs.config import RunConfig
    from ldvrl_bench.runs.model_files import load_model, save_model
    from ldvrl_runtime.frames import FrameSpec

    spec = FrameSpec(width=32, height=32, n_frames=2)
    src = tmp_path / "model-000450.pt"
    save_model(src, DQNAgent(DQNConfig(network=NetworkConfig(fc_dims=(8,))), spec), RunConfig(env="toy"), spec, 450)
    res = runner.invoke(app, ["weights", "mirror-symmetrise", str(src)])
    assert res.exit_code == 0, res.output
    out = tmp_path / "model-000450-mirror.pt"
    assert load_model(out)[0].q.mirror_symmetric
    again = runner.invoke(app, ["weights", "mirror-symmetrise", str(src)])
    assert again.exit_code != 0 and "model-000450-mirror.pt exists" in again.output
    forced = runner.invoke(app, ["weights", "mirror-symmetrise", str(src), "--out", str(out), "--force"])
    assert forced.exit_code == 0, forced.output
