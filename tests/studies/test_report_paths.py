"""A study report's rerun command names no folder of the machine that wrote it when the study lives in the cache."""

import os
import shlex

from ldvrl_bench.studies.report import _rerun


def test_a_study_in_the_cache_is_named_through_the_cache_variable_that_a_shell_expands(tmp_path):
    cache = tmp_path / "cache"  # the studies' conftest points LDVRL_CACHE_DIR here
    out = cache / "studies" / "light weight"
    cmd = _rerun(str(out / "spec.toml"), out, "quick", only="a-s0")
    # a name a shell would split cannot ride inside the double quotes: it keeps its own path, quoted
    assert shlex.split(cmd)[3] == str(out / "spec.toml") and shlex.split(cmd)[-3:] == ["quick", "--only", "a-s0"]
    plain = cache / "studies" / "lightweight"
    cmd = _rerun(str(plain / "spec.toml"), plain, None)
    assert str(tmp_path) not in cmd
    assert cmd == ('ldvrl-bench study run "$LDVRL_CACHE_DIR/studies/lightweight/spec.toml" '
                   '--out "$LDVRL_CACHE_DIR/studies/lightweight"')
    expanded = os.path.expandvars(shlex.split(cmd)[-1])
    assert expanded == str(plain)


def test_a_study_elsewhere_keeps_the_path_it_was_given(tmp_path):
    out = tmp_path / "elsewhere" / "s"
    assert _rerun(str(out / "spec.toml"), out, None) == f"ldvrl-bench study run {out}/spec.toml --out {out}"
