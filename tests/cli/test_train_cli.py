"""`train`, `evaluate`, `plot`, `models` and `bench replay` on tiny budgets (the toy task)."""

import json
import os

from cli_output import one_line_error
from typer.testing import CliRunner

from ldvrl_bench.agents.dqn import DQNConfig
from ldvrl_bench.cli import app
from ldvrl_runtime.fileio import output_lock

runner = CliRunner(env={"COLUMNS": "250"})  # wide: no wrapping inside paths


def flat(output: str) -> str:
    """CLI output without rich's box drawing and line wrapping, for substring checks."""
    return " ".join(output.replace("│", " ").replace("╭", " ").replace("╰", " ").split())
TINY = ["--env", "toy", "--env-set", "width=32", "--env-set", "height=32", "--env-set", "n_frames=2",
        "--env-set", "max_steps=15", "--threads", "1", "--no-progress", "--no-tensorboard",
        "--set", "learning_starts=20", "--set", "buffer_size=200", "--set", "batch_size=4",
        "--set", "network.fc_dims=[16]"]


def test_train_resume_evaluate_plot(tmp_path):
    out = tmp_path / "run"
    res = runner.invoke(app, ["train", "--out", str(out), "--episodes", "2", "--seed", "1",
                              "--checkpoint-every", "1", *TINY])
    assert res.exit_code == 0, res.output
    assert "done: 2 episodes" in flat(res.output)
    cfg = json.loads((out / "config.json").read_text())["config"]
    assert cfg["agent"]["learning_starts"] == 20 and cfg["agent"]["network"]["fc_dims"] == [16]
    assert cfg["env"]["width"] == 32 and cfg["run"]["seed"] == 1
    # same --out without --resume is refused; --resume extends the run
    again = runner.invoke(app, ["train", "--out", str(out), "--episodes", "2", *TINY])
    assert one_line_error(again) == (f"error: run directory {out} already holds a run: pass resume=True (--resume) "
                                     f"or choose another --out")
    # a second writer of the run is refused, naming the holder
    with output_lock(out):
        busy = runner.invoke(app, ["train", "--out", str(out), "--resume", "--episodes", "3", "--no-progress"])
    assert one_line_error(busy) == (f"error: --out {out} is in use by another process (PID {os.getpid()}, lock "
                                    f"{tmp_path / '.run.lock'}): wait for it to finish or choose another --out")
    # what a writer killed mid-checkpoint leaves (a dead PID's temp folder and file) is removed by --resume
    stale = [out / "checkpoints" / ".ckpt-000009.tmp4194000", out / ".model.pt.tmp4194000"]
    stale[0].mkdir()
    (stale[0] / "agent.pt").write_bytes(b"half")
    stale[1].write_bytes(b"half")
    (out / "notes.txt").write_text("mine")
    res = runner.invoke(app, ["train", "--out", str(out), "--resume", "--episodes", "3", "--no-progress"])
    assert res.exit_code == 0, res.output
    assert len((out / "episodes.csv").read_text().strip().splitlines()) == 1 + 3
    assert not any(p.exists() for p in stale) and (out / "notes.txt").read_text() == "mine"

    ev = runner.invoke(app, ["evaluate", "--run", str(out), "--episodes", "2", "--seeds", "0,1", "--json",
                             "--n-boot", "200", "--out", str(tmp_path / "eval.json")])
    assert ev.exit_code == 0, ev.output
    data = json.loads(ev.output)
    assert data["episodes"] == 4
    for key in ("success_rate", "mean_length", "mean_return", "collision_rate", "lost_rate"):
        assert key in data and len(data[f"{key}_ci95"]) == 2
    rec = json.loads((tmp_path / "eval.json").read_text())
    assert rec["kind"] == "evaluate" and len(rec["results"]["episodes"]) == 4 and "versions" in rec

    # a shipped model file (weights/NAME.pt) evaluates exactly like its run directory
    from ldvrl_bench.models.ship import ship_model

    shipped = ship_model(out, tmp_path / "weights", "tiny")
    assert set(shipped) == {"tiny.pt", "tiny.json"}
    ev2 = runner.invoke(app, ["evaluate", "--run", str(tmp_path / "weights" / "tiny.pt"), "--episodes", "2",
                              "--seeds", "0,1", "--json", "--n-boot", "200"])
    assert ev2.exit_code == 0, ev2.output
    data2 = json.loads(ev2.output)
    assert (data2["success_rate"], data2["mean_return"]) == (data["success_rate"], data["mean_return"])

    table = runner.invoke(app, ["evaluate", "--policy", "servo", "--env", "toy", "--episodes", "2",
                                "--n-boot", "200", "--no-progress"])
    assert table.exit_code == 0, table.output
    assert "success_rate" in table.output

    pl = runner.invoke(app, ["plot", str(out), "--out", str(tmp_path / "plots"), "--window", "2"])
    assert pl.exit_code == 0, pl.output
    assert (tmp_path / "plots" / "fig8_dqn_length.png").is_file()
    assert (tmp_path / "plots" / "fig10_dqn_return.png").is_file()


def test_train_rejects_bad_options(tmp_path):
    x = tmp_path / "x"
    res = runner.invoke(app, ["train", "--out", str(x), "--algo", "ppo", *TINY])
    assert one_line_error(res) == "error: --algo must be dqn or ddpg, got 'ppo'"
    res = runner.invoke(app, ["train", "--out", str(x), *TINY, "--set", "learning_rate=-1"])
    assert one_line_error(res) == "error: DQNConfig.learning_rate must be > 0, got -1.0"
    res = runner.invoke(app, ["train", "--out", str(x), *TINY, "--set", "nonsense=1"])
    assert one_line_error(res).startswith("error: DQNConfig: unknown field 'nonsense'; valid fields: ['adam_eps', ")
    assert not x.exists()  # refused before anything is written
    res = runner.invoke(app, ["train", "--out", str(x), *TINY, "--threads", "100000"])
    assert res.exit_code == 2 and "--threads must be an integer in [1, " in one_line_error(res)
    res = runner.invoke(app, ["train", "--out", str(x), *TINY, "--set", "buffer_size=1000001"])
    assert one_line_error(res).startswith("error: DQNConfig.buffer_size must be at most 1,000,000 transitions")
    assert DQNConfig(buffer_size=1_000_000).buffer_size == 1_000_000  # exactly the bound is valid
    res = runner.invoke(app, ["train", "--out", str(tmp_path / "y"), "--resume"])
    assert one_line_error(res) == (f"error: cannot resume: {tmp_path / 'y' / 'config.json'} does not exist "
                                   f"(not a training run directory)")
    res = runner.invoke(app, ["evaluate", "--policy", "servo", "--env", "toy", "--seeds", "a,b"])
    assert one_line_error(res) == "error: --seeds must be integers like 0,1,2 or 0-4, got 'a,b'"


def test_models_reproduces_fig12():
    res = runner.invoke(app, ["models", "--json"])
    assert res.exit_code == 0, res.output
    rows = {r["algo"]: r for r in json.loads(res.output)["results"]}
    assert set(rows) == {"dqn", "ddpg", "td3", "sac"}
    assert rows["dqn"]["total_parameters"] < rows["ddpg"]["total_parameters"] < rows["td3"]["total_parameters"]
    assert rows["dqn"]["networks"]["q"] == rows["dqn"]["networks"]["target_q"]
    table = runner.invoke(app, ["models", "--encoder", "lstm", "--input", "rgb"])
    assert table.exit_code == 0 and "DQN" in table.output and "lstm" in flat(table.output)
    bad = runner.invoke(app, ["models", "--encoder", "gru"])
    assert one_line_error(bad) == "error: NetworkConfig.encoder must be one of ('stack', 'lstm'), got 'gru'"


def test_bench_replay_json():
    # a fresh process: inside the test session, memory freed by earlier tests can absorb the buffer and
    # hide its RSS growth
    import subprocess
    import sys

    code = "from ldvrl_bench.cli import main; main()"
    res = subprocess.run([sys.executable, "-c", code, "bench", "replay", "--capacity", "500", "--json"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    data = json.loads(res.stdout[res.stdout.index("{"):])
    assert data["transitions"] == 500
    # uint8 observations stored once: ~46 KB per transition (+10% slack) vs 369 KB naive
    assert data["bytes"] < 0.2 * data["naive_float32_bytes"]
    assert data["rss_delta_bytes"] > 0.5 * data["bytes"]  # the pages are really written
    assert data["sample_transitions_per_s"] > 0 and "machine" in data and "versions" in data



def test_train_out_must_be_a_run_directory(tmp_path):
    f = tmp_path / "notes.txt"
    f.write_text("mine")
    msg = one_line_error(runner.invoke(app, ["train", "--out", str(f), *TINY]))
    assert "is a file" in msg and f.read_text() == "mine"
    folder = tmp_path / "photos"
    folder.mkdir()
    (folder / "a.jpg").write_bytes(b"x")
    msg = one_line_error(runner.invoke(app, ["train", "--out", str(folder), "--episodes", "1", *TINY]))
    assert "not a training run" in msg and "--force" in msg and sorted(p.name for p in folder.iterdir()) == ["a.jpg"]
    ok = runner.invoke(app, ["train", "--out", str(folder), "--episodes", "1", "--force", *TINY])
    assert ok.exit_code == 0, ok.output
    assert (folder / "a.jpg").read_bytes() == b"x" and (folder / "model.pt").is_file()


def test_resume_reads_the_config_clearly_and_refuses_conflicts(tmp_path):
    out = tmp_path / "run"
    assert runner.invoke(app, ["train", "--out", str(out), "--episodes", "2", "--checkpoint-every", "1",
                               *TINY]).exit_code == 0
    for flag in (["--set", "learning_rate=0.1"], ["--algo", "ddpg"], ["--preset", "tuned"], ["--encoder", "lstm"],
                 ["--input", "rgb"], ["--env-set", "width=16"]):
        msg = one_line_error(runner.invoke(app, ["train", "--out", str(out), "--resume", *flag]))
        assert flag[0] in msg and "ignored" in msg
    msg = one_line_error(runner.invoke(app, ["train", "--out", str(out), "--resume", "--episodes", "1"]))
    assert "--episodes 1 is below the 2 episodes" in msg
    cfg = out / "config.json"
    good = cfg.read_text()
    cfg.write_text("{}")
    msg = one_line_error(runner.invoke(app, ["train", "--out", str(out), "--resume", "--no-progress"]))
    assert str(cfg) in msg and "corrupt" in msg
    cfg.write_text(good[: len(good) // 2])
    msg = one_line_error(runner.invoke(app, ["train", "--out", str(out), "--resume", "--no-progress"]))
    assert str(cfg) in msg and "corrupt" in msg


def test_set_values_are_type_checked_against_the_field(tmp_path):
    msg = one_line_error(runner.invoke(app, ["train", "--out", str(tmp_path / "x"), *TINY,
                                             "--set", "learning_rate=abc"]))
    assert "DQNConfig.learning_rate must be a number, got 'abc'" in msg
    msg = one_line_error(runner.invoke(app, ["train", "--out", str(tmp_path / "x"), *TINY,
                                             "--set", "network.fc_dims=wide"]))
    assert "NetworkConfig.fc_dims" in msg
    msg = one_line_error(runner.invoke(app, ["train", "--out", str(tmp_path / "x"), *TINY, "--set", "lr"]))
    assert "KEY=VALUE" in msg
    assert not (tmp_path / "x").exists()


def test_the_toy_envs_env_set_names_and_types_are_checked_before_training(tmp_path):
    msg = one_line_error(runner.invoke(app, ["train", "--out", str(tmp_path / "x"), *TINY,
                                             "--env-set", "n_obstacles=3"]))  # a field of the tracking env only
    assert msg == ("error: ToyTrackingEnv: unknown field 'n_obstacles'; valid fields: ['drift', 'height', "
                   "'lost_reward', 'max_depth_m', 'max_steps', 'n_frames', 'obs_mode', 'reward_delay', "
                   "'success_steps', 'width']")
    msg = one_line_error(runner.invoke(app, ["train", "--out", str(tmp_path / "x"), *TINY,
                                             "--env-set", "max_steps=2.5"]))
    assert msg == "error: ToyTrackingEnv.max_steps must be int, got 2.5"
    assert not (tmp_path / "x").exists()


def test_warm_up_shows_progress(tmp_path):
    args = [a for a in TINY if a != "--no-progress"]
    res = runner.invoke(app, ["train", "--out", str(tmp_path / "r"), "--episodes", "1", *args])
    assert res.exit_code == 0, res.output
    assert "warm-up (20 random steps)" in res.output


def test_snapshots_keep_the_policy_every_n_episodes(tmp_path):
    out = tmp_path / "run"
    res = runner.invoke(app, ["train", "--out", str(out), "--episodes", "5", "--checkpoint-every", "1",
                              "--snapshot-every", "2", *TINY])
    assert res.exit_code == 0, res.output
    from ldvrl_bench.runs.model_files import load_model

    snaps = sorted(p.name for p in (out / "snapshots").iterdir())
    assert snaps == ["model-000002.pt", "model-000004.pt"]  # not 5: the final checkpoint is no multiple of 2
    assert [load_model(out / "snapshots" / n)[1]["episode"] for n in snaps] == [2, 4]
    assert load_model(out / "model.pt")[1]["episode"] == 5
    cfg = json.loads((out / "config.json").read_text())["config"]
    assert cfg["run"]["snapshot_every"] == 2


def test_snapshots_must_fall_on_checkpoints(tmp_path):
    res = runner.invoke(app, ["train", "--out", str(tmp_path / "r"), "--episodes", "5", "--checkpoint-every", "2",
                              "--snapshot-every", "3", *TINY])
    assert one_line_error(res) == ("error: RunConfig.snapshot_every must be 0 or a multiple of checkpoint_every (2), "
                                   "got 3")
    assert not (tmp_path / "r").exists()


def test_train_warns_in_one_line_when_bf16_has_no_hardware_here(tmp_path, monkeypatch):
    import ldvrl_runtime.provenance as prov

    monkeypatch.setattr(prov, "cpu_flags", lambda: frozenset({"avx2"}))
    res = runner.invoke(app, ["train", "--out", str(tmp_path / "slow"), "--episodes", "1", "--precision", "bf16",
                              *TINY])
    assert res.exit_code == 0, res.output
    warned = [line for line in res.output.splitlines() if line.startswith("warning: precision bf16")]
    assert len(warned) == 1 and warned[0].endswith("pass --precision fp32")
    monkeypatch.setattr(prov, "cpu_flags", lambda: frozenset({"avx512_bf16"}))
    quiet = runner.invoke(app, ["train", "--out", str(tmp_path / "fast"), "--episodes", "1", "--precision", "bf16",
                                *TINY])
    assert quiet.exit_code == 0 and "warning: precision" not in quiet.output
    monkeypatch.setattr(prov, "cpu_flags", lambda: frozenset({"avx2"}))
    fp32 = runner.invoke(app, ["train", "--out", str(tmp_path / "fp32"), "--episodes", "1", *TINY])
    assert fp32.exit_code == 0 and "warning: precision" not in fp32.output


def test_the_tuned_preset_trains_in_fp32_without_hardware_bf16_and_says_so(tmp_path, monkeypatch):
    import ldvrl_runtime.provenance as prov

    monkeypatch.setattr(prov, "cpu_flags", lambda: frozenset({"avx2"}))
    res = runner.invoke(app, ["train", "--out", str(tmp_path / "t"), "--preset", "tuned", "--episodes", "1", *TINY])
    assert res.exit_code == 0, res.output
    assert [line for line in res.output.splitlines() if line.startswith("precision:")] == [
        "precision: fp32 (the tuned preset's bf16 needs hardware bfloat16 (AVX512-BF16 or AMX), which this CPU "
        "lacks: ~8x slower per update here; --precision bf16 forces it)"]
    assert json.loads((tmp_path / "t" / "config.json").read_text())["config"]["agent"]["precision"] == "fp32"
    monkeypatch.setattr(prov, "cpu_flags", lambda: frozenset({"avx2", "amx_bf16"}))
    res = runner.invoke(app, ["train", "--out", str(tmp_path / "h"), "--preset", "tuned", "--episodes", "1", *TINY])
    assert res.exit_code == 0 and "precision:" not in res.output, res.output
    assert json.loads((tmp_path / "h" / "config.json").read_text())["config"]["agent"]["precision"] == "bf16"


def test_a_resumed_run_may_switch_precision_and_a_finished_one_says_it_is_finished(tmp_path):
    out = tmp_path / "run"
    assert runner.invoke(app, ["train", "--out", str(out), "--episodes", "2", "--checkpoint-every", "1",
                               "--precision", "bf16", *TINY]).exit_code == 0
    res = runner.invoke(app, ["train", "--out", str(out), "--resume", "--no-progress"])
    assert res.exit_code == 0
    assert res.output.strip().splitlines()[-1] == (f"{out} is finished: 2 of 2 episodes done; pass --episodes N "
                                                   f"with N > 2 to train it further")
    res = runner.invoke(app, ["train", "--out", str(out), "--resume", "--episodes", "3", "--precision", "fp32",
                              "--no-progress"])
    assert res.exit_code == 0, res.output
    assert ("precision: bf16 until episode 2, fp32 from here on (the checkpoint's weights and Adam state are fp32: "
            "only the update's autocast changes)") in res.output.splitlines()
    cfg = json.loads((out / "config.json").read_text())["config"]
    assert cfg["agent"]["precision"] == "fp32"
    assert cfg["precision_switches"] == [{"episode": 2, "from": "bf16", "to": "fp32"}]
    bad = runner.invoke(app, ["train", "--out", str(out), "--resume", "--episodes", "4", "--precision", "fp8"])
    assert one_line_error(bad).startswith("error:") and "fp8" in one_line_error(bad)
