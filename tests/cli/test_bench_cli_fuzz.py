"""Fuzz of `ldvrl-bench`'s option values: any invalid value is one `error:` line and exit 2, never a traceback.

Every value is invalid by construction (each strategy says why), so the expected answer does not come from
the code under test. The commands are ones whose options are all checked before the work starts (no
episode is flown, nothing is trained or exported), which keeps each example to milliseconds.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from ldvrl_bench.cli import app
from ldvrl_runtime.stats import MAX_N_BOOT

runner = CliRunner()
CPUS = len(os.sched_getaffinity(0))
seed = st.integers(0, 50)
# "1" then a non-digit; a suffix of spaces alone is no error (a part is stripped: "1 " is seed 1)
nonnumber = st.text("abcxyz!_ ", min_size=1, max_size=5).filter(lambda t: t.strip()).map(lambda t: f"1{t}")

bad_seeds = st.one_of(
    st.tuples(seed, seed).map(lambda ab: f"{ab[0]},{ab[1]},{ab[0]}"),                    # a seed twice
    st.tuples(seed, seed).map(lambda ab: f"{ab[0]},,{ab[1]}"),                          # an empty part
    st.integers(1, 10**6).map(lambda n: f"-{n}"),                                       # negative
    st.tuples(seed, st.integers(1, 50)).map(lambda ab: f"{ab[0] + ab[1]}-{ab[0]}"),     # reversed
    st.integers(10_000, 10**15).map(lambda n: f"0-{n}"),                                # more than 10,000 seeds
    nonnumber,                                                                          # not an integer
)
bad_threads = st.one_of(st.integers(max_value=0), st.integers(min_value=4 * CPUS + 1, max_value=10**9))
bad_n_boot = st.one_of(st.integers(max_value=99), st.integers(min_value=MAX_N_BOOT + 1, max_value=10**15))
# EnvConfig fields with a value of the wrong type, a field that does not exist, or no '='
bad_env_set = st.one_of(
    st.sampled_from(["n_obstacles", "max_steps", "success_steps"]).flatmap(
        lambda k: nonnumber.map(lambda v: f"{k}={v}")),
    st.sampled_from(["no_such_field=1", "n_obstacles", "=3", "target_speed_mps=fast"]),
)
# DQN config fields beyond their bounds, of the wrong type, or unknown (train's --set)
bad_agent_set = st.one_of(
    st.integers(1_000_001, 10**15).map(lambda n: f"buffer_size={n}"),
    st.sampled_from(["buffer_size=1e11", "no_such_field=1", "network.encoder=transformer", "batch_size=many",
                     "network.no_such_field=3", "gamma"]),
)

EVALUATE = ["evaluate", "--policy", "servo", "--no-progress"]
evaluate_value = st.one_of(
    bad_seeds.map(lambda v: [f"--seeds={v}"]),
    bad_threads.map(lambda v: [f"--threads={v}"]),
    bad_n_boot.map(lambda v: [f"--n-boot={v}"]),
    st.integers(max_value=0).map(lambda v: [f"--episodes={v}"]),
    bad_env_set.map(lambda v: ["--env-set", v]),
    st.sampled_from(["train", "val", "test99", "validation99"]).map(lambda v: ["--suite", "smoke", "--split", v]),
    st.sampled_from(["full", "smoke2"]).map(lambda v: ["--suite", v]),
    st.sampled_from(["as_trained", "obstacles-x3"]).map(lambda v: ["--suite", "smoke", "--condition", v]),
    st.sampled_from(["greedy", "dqn", "servo2"]).map(lambda v: ["--policy", v]),
    st.sampled_from(["yolov5", "segmask"]).map(lambda v: ["--detector", v]),
)
TRAIN = ["train", "--env", "toy", "--episodes", "1", "--no-progress", "--no-tensorboard"]
train_value = st.one_of(
    bad_agent_set.map(lambda v: ["--set", v]),
    bad_env_set.map(lambda v: ["--env-set", v]),
    bad_threads.map(lambda v: [f"--threads={v}"]),
    st.integers(max_value=0).map(lambda v: [f"--episodes={v}"]),
    st.sampled_from(["sac", "ppo", "DQN "]).map(lambda v: [f"--algo={v}"]),
    st.sampled_from(["fp16", "int8", "bf32"]).map(lambda v: [f"--precision={v}"]),
    st.sampled_from(["gru", "transformer"]).map(lambda v: [f"--encoder={v}"]),
    st.sampled_from(["fast", "papers"]).map(lambda v: [f"--preset={v}"]),
    st.sampled_from(["chaos", "domain_random"]).map(lambda v: [f"--env-preset={v}"]),
    st.sampled_from(["ir", "rgbd"]).map(lambda v: [f"--input={v}"]),
)
EXPORT = ["export", "--run", "weights/dqn-depth-stack.pt", "--states", "1"]
export_value = st.one_of(
    st.floats(max_value=0.0, allow_nan=False).map(lambda v: [f"--tolerance={v!r}"]),
    st.sampled_from(["int4", "fp16", "int8"]).map(lambda v: [f"--precision={v}"]),
    st.integers(max_value=0).map(lambda v: [f"--states={v}"]),
)
command_value = st.one_of(
    evaluate_value.map(lambda v: EVALUATE + v),
    train_value.map(lambda v: TRAIN + v),
    export_value.map(lambda v: EXPORT + v),
)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(command_value)
def test_an_invalid_option_value_is_one_line_and_exit_2(argv):
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / ("m.onnx" if argv[0] == "export" else "out")
        res = runner.invoke(app, [*argv, "--out", str(out)] if argv[0] in ("train", "export") else argv)
        assert not (out / "model.pt").exists() and not out.is_file(), (argv, "work was done")
    lines = [x for x in res.output.splitlines() if x.strip()]
    assert res.exit_code == 2, (argv, res.output, res.exception)
    assert len(lines) == 1 and lines[0].startswith("error: "), (argv, res.output)
    assert "Traceback" not in res.output
