"""Darknet ``.weights`` writer and reader, and seeded (untrained) weight initialisation.

The format and its validation live in ``ldvrl_runtime.detectors.darknet_cfg`` (the runtime's
detectors check files before OpenCV sees them); this module reads and writes the contents.

Seeded initialisation is for latency work and parity tests: it is NOT a trained detector. Every file
written by ``init_weights_file`` gets a sidecar manifest saying ``"trained": false``. The scheme keeps
activations of order 1 through all 162 layers of YOLOv4 so that the heads' outputs are finite and
the decoded boxes plausible (needed for meaningful OpenCV vs ONNX parity):

* conv kernels ~ N(0, 2 / fan_in) (He), so that a conv + leaky/mish roughly preserves the scale;
* BN: rolling mean 0, rolling variance U(0.5, 1.5), scale U(0.8, 1.2), bias N(0, 0.1) - except the
  convolution that feeds a ``[shortcut]``, whose BN scale is x0.1 (the "zero-init residual" trick):
  otherwise each residual add doubles the variance and YOLOv4's 23 residual blocks overflow;
* the YOLO head convs (linear, no BN): kernels ~ N(0, 0.25 / fan_in), biases 0, so that objectness
  and class probabilities spread around 0.5 and ``exp(tw)`` stays near 1.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ldvrl_runtime.detectors.darknet_cfg import (
    ConvSpec,
    DarknetCfg,
    WeightsHeader,
    check_weights_file,
    header_has_uint64_seen,
)
from ldvrl_runtime.fileio import atomic_open

#: Header we write: darknet 0.2.5 with a uint64 ``seen`` (what AlexeyAB darknet writes today).
DEFAULT_VERSION = (0, 2, 5)


@dataclass
class ConvParams:
    """The parameters of one convolutional layer, in darknet's order.

    Attributes:
        biases: (filters,) biases (BN beta when batch-normalised).
        weights: (filters, in_channels / groups, size, size) kernel.
        bn_scales: (filters,) BN gamma, or None without batch_normalize.
        bn_mean: (filters,) BN rolling mean, or None.
        bn_var: (filters,) BN rolling variance, or None.
    """

    biases: np.ndarray
    weights: np.ndarray
    bn_scales: np.ndarray | None = None
    bn_mean: np.ndarray | None = None
    bn_var: np.ndarray | None = None

    def arrays(self) -> list[np.ndarray]:
        """The arrays in file order: biases, [scales, mean, var], weights."""
        out = [self.biases]
        if self.bn_scales is not None:
            out += [self.bn_scales, self.bn_mean, self.bn_var]  # type: ignore[list-item]
        return out + [self.weights]


def _check_params(cfg: DarknetCfg, params: list[ConvParams]) -> None:
    if len(params) != len(cfg.convs):
        raise ValueError(f"{cfg.source} has {len(cfg.convs)} convolutional layers, got params for {len(params)}")
    for spec, p in zip(cfg.convs, params, strict=True):
        want_w = (spec.filters, spec.in_channels // spec.groups, spec.size, spec.size)
        if tuple(p.weights.shape) != want_w or p.biases.shape != (spec.filters,):
            raise ValueError(f"layer {spec.index}: expected kernel {want_w} and {spec.filters} biases, got "
                             f"{tuple(p.weights.shape)} and {tuple(p.biases.shape)}")
        if spec.batch_normalize != (p.bn_scales is not None):
            raise ValueError(f"layer {spec.index}: batch_normalize={int(spec.batch_normalize)} in the cfg but "
                             f"BN params {'missing' if p.bn_scales is None else 'given'}")


def write_darknet_weights(path: str | os.PathLike[str], cfg: DarknetCfg, params: list[ConvParams], *,
                          version: tuple[int, int, int] = DEFAULT_VERSION, seen: int = 0) -> Path:
    """Write a darknet ``.weights`` file atomically (``ldvrl_runtime.fileio``).

    Args:
        path: destination.
        cfg: the cfg the params belong to.
        params: one ConvParams per convolutional layer, in cfg order.
        version: header (major, minor, revision).
        seen: images seen in training.

    Returns:
        The written path.

    Raises:
        ValueError: params do not match the cfg.
    """
    _check_params(cfg, params)
    major, minor, revision = version
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(p, "wb") as fh:
        fh.write(np.array([major, minor, revision], dtype="<i4").tobytes())
        fh.write(np.array([seen], dtype="<u8" if header_has_uint64_seen(major, minor) else "<u4").tobytes())
        for layer in params:
            for arr in layer.arrays():
                fh.write(np.ascontiguousarray(arr, dtype="<f4").tobytes())
    return p


def read_darknet_weights(path: str | os.PathLike[str], cfg: DarknetCfg) -> tuple[WeightsHeader, list[ConvParams]]:
    """Read a ``.weights`` file, validated against ``cfg`` first.

    Args:
        path: the ``.weights`` file.
        cfg: its cfg.

    Returns:
        (header, one ConvParams per convolutional layer).

    Raises:
        FileNotFoundError: missing file (the message names the command that creates it).
        ValueError: git-LFS pointer, truncated file, or a size that does not match the cfg.
    """
    header = check_weights_file(path, cfg)
    data = np.fromfile(path, dtype="<f4", offset=header.nbytes)
    params: list[ConvParams] = []
    pos = 0

    def take(n: int) -> np.ndarray:
        nonlocal pos
        out = data[pos:pos + n]
        pos += n
        return out

    for spec in cfg.convs:
        biases = take(spec.filters)
        bn = [take(spec.filters) for _ in range(3)] if spec.batch_normalize else [None, None, None]
        w = take(spec.n_weights).reshape(spec.filters, spec.in_channels // spec.groups, spec.size, spec.size)
        params.append(ConvParams(biases, w, bn[0], bn[1], bn[2]))
    return header, params


def _is_head(cfg: DarknetCfg, spec: ConvSpec) -> bool:
    return any(h.input_index == spec.index for h in cfg.yolo_heads)


def init_params(cfg: DarknetCfg, seed: int) -> list[ConvParams]:
    """Seeded (untrained) parameters for every conv of ``cfg`` (scheme in the module docstring).

    Args:
        cfg: the cfg.
        seed: RNG seed; same seed and cfg -> identical arrays.

    Returns:
        One ConvParams per convolutional layer.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    rng = np.random.default_rng(int(seed))
    # The residual branch's last conv is the layer just before each [shortcut].
    feeds_shortcut = {i - 1 for i, s in enumerate(cfg.layers) if s.type == "shortcut"}
    out: list[ConvParams] = []
    f32 = np.float32
    for spec in cfg.convs:
        fan_in = (spec.in_channels // spec.groups) * spec.size * spec.size
        shape = (spec.filters, spec.in_channels // spec.groups, spec.size, spec.size)
        if _is_head(cfg, spec):
            w = rng.standard_normal(shape, dtype=f32) * f32(np.sqrt(0.25 / fan_in))
            out.append(ConvParams(np.zeros(spec.filters, dtype=f32), w))
            continue
        w = rng.standard_normal(shape, dtype=f32) * f32(np.sqrt(2.0 / fan_in))
        if not spec.batch_normalize:
            out.append(ConvParams(rng.standard_normal(spec.filters, dtype=f32) * f32(0.1), w))
            continue
        beta = rng.standard_normal(spec.filters, dtype=f32) * f32(0.1)
        gamma = rng.uniform(0.8, 1.2, spec.filters).astype(f32)
        if spec.index in feeds_shortcut:
            gamma *= f32(0.1)
        mean = np.zeros(spec.filters, dtype=f32)
        var = rng.uniform(0.5, 1.5, spec.filters).astype(f32)
        out.append(ConvParams(beta, w, gamma, mean, var))
    return out
