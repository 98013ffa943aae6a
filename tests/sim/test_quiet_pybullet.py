"""The simulator's import prints nothing (pybullet's C extension prints a build-time banner at import)."""

from __future__ import annotations

import subprocess
import sys


def test_importing_the_world_prints_no_banner_and_output_after_it_still_flows():
    code = ("import sys; import ldvrl_bench.sim.world as w; print('out'); print('err', file=sys.stderr); "
            "print(w.p.connect(w.p.DIRECT) >= 0)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert (res.stdout, res.stderr) == ("out\nTrue\n", "err\n")


def test_a_plain_import_of_pybullet_does_print_the_banner():  # what the module exists for (fails if it stops)
    res = subprocess.run([sys.executable, "-c", "import pybullet"], capture_output=True, text=True, timeout=120,
                         check=True)
    assert "pybullet build time" in res.stdout + res.stderr
