"""The PyTorch model built from a darknet cfg (what the later YOLOv4-tiny training issue trains).

``DarknetYolo(cfg)`` has one module per cfg layer; ``forward`` returns the raw head tensors, exactly
what OpenCV's darknet importer and the ONNX export compute (tested to agree). Weights move in and out
as darknet ``.weights`` (``load_darknet_weights`` / ``save_darknet_weights``), so a trained model is
exported to OpenCV and ONNX through the same files and the same exporter (``ldvrl_bench.yolo.onnx_export``).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F  # noqa: N812 - the usual alias

from ldvrl_bench.yolo.weights_io import ConvParams, read_darknet_weights, write_darknet_weights
from ldvrl_runtime.detectors.darknet_cfg import DARKNET_BN_EPS, ConvSpec, DarknetCfg

#: Darknet's rolling-average update is ``0.99 * old + 0.01 * new``, i.e. torch momentum 0.01.
DARKNET_BN_MOMENTUM = 0.01


class _Mish(nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.mish(x)


def _activation(name: str) -> nn.Module:
    return {"linear": nn.Identity(), "leaky": nn.LeakyReLU(0.1), "mish": _Mish(), "relu": nn.ReLU(),
            "logistic": nn.Sigmoid()}[name]


class ConvBlock(nn.Module):
    """Darknet ``[convolutional]``: conv (+ BN) + activation."""

    def __init__(self, spec: ConvSpec) -> None:
        super().__init__()
        self.spec = spec
        self.conv = nn.Conv2d(spec.in_channels, spec.filters, spec.size, spec.stride, spec.padding,
                              groups=spec.groups, bias=not spec.batch_normalize)
        self.bn = (nn.BatchNorm2d(spec.filters, eps=DARKNET_BN_EPS, momentum=DARKNET_BN_MOMENTUM)
                   if spec.batch_normalize else None)
        self.act = _activation(spec.activation)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.conv(x)
        if self.bn is not None:
            x = self.bn(x)
        return self.act(x)


class MaxPoolBlock(nn.Module):
    """Darknet ``[maxpool]``: the window starts ``padding // 2`` before the map; the rest pads the end."""

    def __init__(self, size: int, stride: int, padding: int) -> None:
        super().__init__()
        self.size, self.stride = size, stride
        self.begin, self.end = padding // 2, padding - padding // 2

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.begin or self.end:
            x = F.pad(x, (self.begin, self.end, self.begin, self.end), value=float("-inf"))
        return F.max_pool2d(x, self.size, self.stride)


class DarknetYolo(nn.Module):
    """A YOLO network built from a parsed darknet cfg.

    Args:
        cfg: the parsed cfg (``DarknetCfg.from_file(path)``).
    """

    def __init__(self, cfg: DarknetCfg) -> None:
        super().__init__()
        self.cfg = cfg
        blocks: list[nn.Module] = []
        conv_iter = iter(cfg.convs)
        for sec in cfg.layers:
            if sec.type == "convolutional":
                blocks.append(ConvBlock(next(conv_iter)))
            elif sec.type == "maxpool":
                size = sec.get_int("size", 1)
                blocks.append(MaxPoolBlock(size, sec.get_int("stride", 1), sec.get_int("padding", size - 1)))
            elif sec.type == "upsample":
                blocks.append(nn.Upsample(scale_factor=sec.get_int("stride", 2), mode="nearest"))
            else:  # route, shortcut, yolo: wiring only, handled in forward
                blocks.append(nn.Identity())
        self.blocks = nn.ModuleList(blocks)
        self._heads = [h.input_index for h in cfg.yolo_heads]

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """(N, C, H, W) in [0, 1] -> the raw head tensors, one per ``[yolo]`` layer in cfg order."""
        outs: list[torch.Tensor] = []
        for i, (sec, block) in enumerate(zip(self.cfg.layers, self.blocks, strict=True)):
            if sec.type == "route":
                srcs = [outs[j] for j in self.cfg.route_sources(i)]
                y = srcs[0] if len(srcs) == 1 else torch.cat(srcs, dim=1)
                groups, gid = sec.get_int("groups", 1), sec.get_int("group_id", 0)
                if groups > 1:
                    y = torch.chunk(y, groups, dim=1)[gid]
            elif sec.type == "shortcut":
                y = x + outs[self.cfg.shortcut_source(i)]
            elif sec.type == "yolo":
                y = x
            else:
                y = block(x)
            outs.append(y)
            x = y
        return [outs[j] for j in self._heads]

    def conv_blocks(self) -> list[ConvBlock]:
        return [b for b in self.blocks if isinstance(b, ConvBlock)]

    def load_conv_params(self, params: list[ConvParams]) -> None:
        """Set every conv/BN from darknet-ordered parameters (e.g. ``read_darknet_weights``)."""
        blocks = self.conv_blocks()
        if len(blocks) != len(params):
            raise ValueError(f"model has {len(blocks)} convs, got {len(params)} parameter sets")
        with torch.no_grad():
            for blk, p in zip(blocks, params, strict=True):
                blk.conv.weight.copy_(torch.from_numpy(np.ascontiguousarray(p.weights)))
                if blk.bn is None:
                    blk.conv.bias.copy_(torch.from_numpy(np.ascontiguousarray(p.biases)))  # type: ignore[union-attr]
                else:
                    blk.bn.bias.copy_(torch.from_numpy(np.ascontiguousarray(p.biases)))
                    blk.bn.weight.copy_(torch.from_numpy(np.ascontiguousarray(p.bn_scales)))
                    blk.bn.running_mean.copy_(torch.from_numpy(np.ascontiguousarray(p.bn_mean)))  # type: ignore[union-attr]
                    blk.bn.running_var.copy_(torch.from_numpy(np.ascontiguousarray(p.bn_var)))  # type: ignore[union-attr]

    def conv_params(self) -> list[ConvParams]:
        """The model's parameters in darknet order (for ``write_darknet_weights`` / ONNX export)."""
        out: list[ConvParams] = []
        for blk in self.conv_blocks():
            w = blk.conv.weight.detach().cpu().numpy().astype(np.float32)
            if blk.bn is None:
                out.append(ConvParams(blk.conv.bias.detach().cpu().numpy().astype(np.float32), w))  # type: ignore[union-attr]
            else:
                bn = blk.bn
                out.append(ConvParams(bn.bias.detach().cpu().numpy().astype(np.float32), w,
                                      bn.weight.detach().cpu().numpy().astype(np.float32),
                                      bn.running_mean.detach().cpu().numpy().astype(np.float32),  # type: ignore[union-attr]
                                      bn.running_var.detach().cpu().numpy().astype(np.float32)))  # type: ignore[union-attr]
        return out

    def load_darknet_weights(self, path: str | os.PathLike[str]) -> None:
        """Load a ``.weights`` file (validated against the cfg first)."""
        _, params = read_darknet_weights(path, self.cfg)
        self.load_conv_params(params)

    def save_darknet_weights(self, path: str | os.PathLike[str], seen: int = 0) -> Path:
        """Write the model as a darknet ``.weights`` file (readable by OpenCV and the ONNX exporter)."""
        return write_darknet_weights(path, self.cfg, self.conv_params(), seen=seen)
