"""What every CLI test asserts about a user error (tests/conftest.py's folder is on sys.path)."""


def one_line_error(res) -> str:
    """The CLI error style: exit 2 and exactly one line ``error: ...``, no traceback; returns the line."""
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in res.output, res.output
    return lines[0]
