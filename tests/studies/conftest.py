"""A toy-sized study (the tiny toy task, a small replay and network): the whole protocol in seconds."""

from pathlib import Path

import pytest

TOY_SPEC = """
format = 1
name = "toy"
description = "the toy task, two settings"
[train]
env = "toy"
episodes = 2
env_set = ["width=32", "height=32", "n_frames=2", "max_steps=20", "success_steps=15"]
agent_set = ["learning_starts=30", "buffer_size=300", "batch_size=8", "network.fc_dims=[16]"]
[[variants]]
name = "a"
seeds = [0, 1]
[[variants]]
name = "b"
agent_set = ["learning_rate=0.01"]
seeds = [0]
[[models]]
name = "servo"
policy = "servo"
[validate]
split = "validation"
conditions = ["as-trained"]
episodes = 3
[select]
metric = "success_rate"
[test]
split = "test3"
episodes = 3
[budgets.tiny]
episodes = 1
seeds = [5]
"""


@pytest.fixture(autouse=True)
def own_cache(tmp_path, monkeypatch):
    """A cache of its own per test: the machine's ledger of test reads lives there, and one test's read of a
    sealed split must not spend it for the next test."""
    monkeypatch.setenv("LDVRL_CACHE_DIR", str(tmp_path / "cache"))


@pytest.fixture()
def toy_spec_file(tmp_path: Path) -> Path:
    p = tmp_path / "toy.toml"
    p.write_text(TOY_SPEC)
    return p
