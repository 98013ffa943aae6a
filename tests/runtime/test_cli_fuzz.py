"""Fuzz of `ldvrl-run`'s option values: any invalid value is one `error:` line and exit 2, never a traceback.

Every value is invalid by construction (the strategies say why), so the expected answer does not come
from the code under test.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from ldvrl_runtime.cli import app

runner = CliRunner()
CPUS = len(os.sched_getaffinity(0))
seed = st.integers(0, 50)

bad_seeds = st.one_of(
    st.tuples(seed, seed).map(lambda ab: f"{ab[0]},{ab[1]},{ab[0]}"),                    # a seed twice
    st.tuples(seed, st.integers(1, 5)).map(lambda ab: f"{ab[0]}-{ab[0] + ab[1]},{ab[0]}"),  # inside a range
    st.tuples(seed, seed).map(lambda ab: f"{ab[0]},,{ab[1]}"),                          # an empty part
    st.integers(1, 10**6).map(lambda n: f"-{n}"),                                       # negative
    st.tuples(seed, st.integers(1, 50)).map(lambda ab: f"{ab[0] + ab[1]}-{ab[0]}"),     # reversed
    st.integers(10_000, 10**15).map(lambda n: f"0-{n}"),                                # more than 10,000 seeds
    st.text("abcxyz.!_ ", min_size=1, max_size=6).map(lambda t: f"1{t}"),               # not an integer
)
bad_speed = st.one_of(st.floats(max_value=0.0, allow_nan=False), st.floats(min_value=90.01, max_value=1e300),
                      st.just(float("nan")), st.just(float("inf")))
bad_threads = st.one_of(st.integers(max_value=0), st.integers(min_value=4 * CPUS + 1, max_value=10**9))
option_value = st.one_of(
    bad_seeds.map(lambda v: ("--seeds", v)),
    bad_speed.map(lambda v: ("--max-horizontal-mps", repr(v))),
    bad_speed.map(lambda v: ("--max-vertical-mps", repr(v))),
    bad_speed.map(lambda v: ("--max-yaw-rate-dps", repr(v))),
    bad_threads.map(lambda v: ("--threads", str(v))),
    st.integers(max_value=0).map(lambda v: ("--episodes", str(v))),
    st.sampled_from(["udpout:999.1.1.1:1", "udp:1.2.3.4:0", "tcp:host:70000", "/dev/shm/x", "/dev/../tmp/bin/x",
                     "file:/etc/passwd"]).map(lambda v: ("--mavlink", v)),
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(option_value)
def test_an_invalid_option_value_is_one_line_and_exit_2(ov):
    option, value = ov
    extra = ["--sink", "mavlink"] if option == "--mavlink" else []
    res = runner.invoke(app, ["--model", "weights/dqn.onnx", "--source", "recording-that-is-not-read.npz",
                              "--no-progress", *extra, f"{option}={value}"])
    lines = [x for x in res.output.splitlines() if x.strip()]
    assert res.exit_code == 2, (option, value, res.output, res.exception)
    assert len(lines) == 1 and lines[0].startswith("error: "), (option, value, res.output)
    assert "Traceback" not in res.output
