"""FLOP counting by hand on tiny layers, and the floor's arithmetic."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from ldvrl_bench.bench.floor import count_flops, decision_floor, weight_bytes


class _Tiny(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.conv = nn.Conv2d(1, 2, kernel_size=3)  # 5x5 -> 2 x 3x3 outputs, 9 MACs each
        self.fc = nn.Linear(18, 3)
        self.lstm = nn.LSTM(input_size=3, hidden_size=2, batch_first=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.fc(torch.flatten(torch.relu(self.conv(x)), 1))  # (B, 3)
        out, _ = self.lstm(y[:, None, :].repeat(1, 4, 1))  # 4 steps
        return out


def test_flops_of_conv_linear_lstm_by_hand():
    f = count_flops(_Tiny(), torch.zeros(1, 1, 5, 5))
    assert f["conv"] == 2 * (2 * 3 * 3) * (1 * 3 * 3)  # 18 outputs x 9 MACs = 162 MACs
    assert f["linear"] == 2 * 3 * 18  # 54 MACs
    assert f["lstm"] == 2 * 4 * (4 * 2 * (3 + 2))  # 4 steps x 4 gates x hidden 2 x (in 3 + hidden 2) = 160 MACs
    assert f["total"] == 324 + 108 + 320


def test_flops_scale_with_batch():
    assert count_flops(_Tiny(), torch.zeros(3, 1, 5, 5))["total"] == 3 * (324 + 108 + 320)


def test_weight_bytes_are_fp32_parameters():
    m = nn.Linear(10, 4)  # 40 weights + 4 biases
    assert weight_bytes(m) == 44 * 4


def test_floor_is_the_larger_bound():
    rates = {"gemm_gflops": 100.0, "cached_read_gbps": 20.0, "dram_read_gbps": 10.0}
    fl = decision_floor(10_000_000, 11_000_000, rates)
    assert fl["compute_ms"] == pytest.approx(0.1)  # 1e7 / 1e11 s
    assert fl["memory_ms"] == pytest.approx(0.55)  # 1.1e7 / 2e10 s
    assert fl["memory_dram_ms"] == pytest.approx(1.1)
    assert fl["floor_ms"] == pytest.approx(0.55) and fl["bound"] == "memory"
    fl2 = decision_floor(10**9, 1000, rates)
    assert fl2["bound"] == "compute" and fl2["floor_ms"] == pytest.approx(10.0)
