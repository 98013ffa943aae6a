import json

import pytest

from ldvrl_runtime.provenance import read_json_key, result_record, write_json_atomic


def test_result_record_round_trips_and_reads_back(tmp_path):
    path = write_json_atomic(tmp_path / "r.json", result_record("demo", {"x": 1}, config={"a": 2}, seed=3))
    rec = json.loads(path.read_text())
    assert rec["seed"] == 3 and rec["config"] == {"a": 2} and "cpu_model" in rec["machine"]
    assert read_json_key(path, "results", "demo result") == {"x": 1}


@pytest.mark.parametrize("text", ['{"config": {"a"', '{"other": 1}', "[1, 2]"])
def test_read_json_key_names_the_corrupt_file(tmp_path, text):
    p = tmp_path / "config.json"
    p.write_text(text)
    with pytest.raises(ValueError, match="run config is corrupt or truncated: .*config.json"):
        read_json_key(p, "config", "run config")


@pytest.mark.parametrize(("flags", "native"), [
    (frozenset({"avx2", "fma"}), False),  # AVX2-only (the AMD EPYC Zen 2 of docs/agents.md)
    (frozenset({"avx512f", "avx512bw", "avx512_vnni"}), False),  # AVX-512 without its BF16 extension
    (frozenset({"avx512f", "avx512_bf16"}), True),
    (frozenset({"amx_tile", "amx_bf16"}), True),
    (frozenset(), False),  # flags unreadable
])
def test_native_bf16_reads_the_cpu_flags(flags, native):
    from ldvrl_runtime.provenance import native_bf16

    assert native_bf16(flags) is native


def test_the_machine_record_says_whether_bf16_is_native():
    from ldvrl_runtime.provenance import machine_info, native_bf16

    assert machine_info()["native_bf16"] is native_bf16()
