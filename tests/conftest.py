"""Session-wide test settings and fixtures.

Generated artefacts (seeded YOLO weights, ONNX exports) go to THE cache (``ldvrl_runtime.paths.cache_dir()``);
tests point it at a fresh temporary folder so that they never read a stale file from, or write ~250 MB into,
the user's ``~/.cache/ldvrl-bench``.
"""

from __future__ import annotations

import os
import tempfile

import pytest

os.environ["LDVRL_CACHE_DIR"] = tempfile.mkdtemp(prefix="ldvrl-test-cache-")

try:  # one torch thread for the learning tests: on a shared 2-core machine a second thread waiting on a busy
    import torch  # core makes every update several times slower (docs/agents.md, speed section)

    torch.set_num_threads(1)
except ImportError:  # the runtime-only install
    pass


@pytest.fixture(scope="session")
def shipped_sample():  # -> ldvrl_bench.bench.frames_sample.FrameSample
    """The shipped detection frames (``datasets/sim_sample.npz``); a missing file names the record command."""
    from ldvrl_bench.bench.frames_sample import load_sample

    return load_sample()
