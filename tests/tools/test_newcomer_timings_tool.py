"""tools/newcomer_timings.py: the log lines it keeps name no folder of the machine that ran it."""

import importlib.util
import tempfile
from pathlib import Path

TOOL = Path(__file__).resolve().parents[2] / "tools" / "newcomer_timings.py"


def _tool():
    spec = importlib.util.spec_from_file_location("newcomer_timings", TOOL)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_a_kept_log_line_names_no_local_folder():
    line = _tool()._portable_line
    assert line("WARNING: Location 'file:///opt/pypi-more/simple/certifi/' is ignored") == \
        "WARNING: Location 'file://.../certifi/' is ignored"
    tmp = tempfile.gettempdir()
    assert line(f"wrote {tmp}/ldvrl-abc123/fresh-venv/bin/x") == "wrote TMP/fresh-venv/bin/x"
    assert line("12 passed in 3.1s") == "12 passed in 3.1s"
