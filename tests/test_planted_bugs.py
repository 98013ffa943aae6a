"""The planted-bug runner (tools/planted_bugs.py) stays usable: every edit still applies, and a planted bug
in the throwaway copy is what the tests see.

The full replant (eleven bugs, ~80 s) is a documented command (docs/testing.md), not part of this suite;
these checks cost a few seconds and fail the moment the code moves under an entry.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from tool_module import load_tool

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def planted():
    return load_tool("planted_bugs")


def test_there_are_the_eleven_bugs_of_issue_9_with_unique_names(planted):
    names = [b.name for b in planted.BUGS]
    assert len(names) == 11 and len(set(names)) == 11


def test_every_edit_applies_to_todays_code_exactly_once(planted):
    for bug in planted.BUGS:
        text = planted.check_edit(ROOT, bug)  # raises PlantError naming the bug when the code moved
        assert text.replace(bug.old, bug.new, 1) != text, f"{bug.name}: the edit changes nothing"


def test_every_bug_has_an_existing_test_selection(planted):
    for bug in planted.BUGS:
        found, missing = planted.resolve_selection(ROOT, bug)
        assert found, f"{bug.name}: none of {bug.tests} exists"


def test_a_moved_edit_is_an_error_naming_the_bug(planted):
    moved = planted.PlantedBug("moved", "x", "runtime/ldvrl_runtime/stats.py", "no such text", "y", ())
    with pytest.raises(planted.PlantError, match="planted bug 'moved': old text not found in "
                                                  "runtime/ldvrl_runtime/stats.py"):
        planted.check_edit(ROOT, moved)


def test_module_names_follow_both_package_roots(planted):
    assert planted.module_of("runtime/ldvrl_runtime/detectors/yolo.py") == "ldvrl_runtime.detectors.yolo"
    assert planted.module_of("ldvrl_bench/agents/dqn.py") == "ldvrl_bench.agents.dqn"


PROBE = """
import inspect

import ldvrl_runtime.stats


def test_probe():
    assert "PLANTED-BUG" not in inspect.getsource(ldvrl_runtime.stats)
"""


def test_a_planted_bug_in_the_copy_is_what_pytest_sees_and_a_harmless_edit_is_not_caught(planted, tmp_path):
    """End to end: the copy, not the editable install at the checkout, is what the copy's pytest imports.

    A probe test (written into the copy only) fails when the stats module it imports holds the marker; the
    planted edit adds the marker, the harmless one a different comment.
    """
    copy = tmp_path / "tree"
    planted.copy_tree(ROOT, copy)
    (copy / "tests" / "test_probe_planted.py").write_text(PROBE)
    selection = ("tests/test_probe_planted.py",)
    line = "alpha = (1.0 - confidence) / 2.0"
    marked = planted.PlantedBug("marked", "x", "runtime/ldvrl_runtime/stats.py", line, line + "  # PLANTED-BUG",
                                selection)
    harmless = planted.PlantedBug("harmless", "x", "runtime/ldvrl_runtime/stats.py", line, line + "  # no-op",
                                  selection)
    outcomes, clean = planted.plant_and_run(copy, copy, [marked, harmless], timeout_s=300, log=False)
    assert clean["exit_code"] == 0
    assert [o.status for o in outcomes] == ["caught", "survived"]
    assert outcomes[0].failing_tests == ["tests/test_probe_planted.py::test_probe"]
    assert line + "\n" in (copy / "runtime/ldvrl_runtime/stats.py").read_text()  # restored after each bug
    assert "PLANTED-BUG" not in (ROOT / "runtime/ldvrl_runtime/stats.py").read_text()  # the checkout untouched
