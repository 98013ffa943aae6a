"""The update precision for the CPU: bf16 only with hardware bfloat16, an explicit choice always wins."""

from __future__ import annotations

from ldvrl_bench.agents.common import choose_precision

NO_BF16 = frozenset({"avx2", "avx512f"})


def test_bf16_needs_hardware_bf16_and_the_fallback_is_announced():
    assert choose_precision("bf16", None, NO_BF16, "the tuned preset") == ("fp32", (
        "precision: fp32 (the tuned preset's bf16 needs hardware bfloat16 (AVX512-BF16 or AMX), which this CPU "
        "lacks: ~8x slower per update here; --precision bf16 forces it)"))
    assert choose_precision("bf16", None, frozenset({"avx512_bf16"})) == ("bf16", None)
    assert choose_precision("bf16", None, frozenset({"amx_bf16"})) == ("bf16", None)


def test_an_explicit_precision_wins_and_fp32_stays_fp32():
    assert choose_precision("bf16", "bf16", NO_BF16) == ("bf16", None)
    assert choose_precision("fp32", "bf16", frozenset({"avx512_bf16"})) == ("bf16", None)
    assert choose_precision("fp32", None, frozenset({"avx512_bf16"})) == ("fp32", None)
