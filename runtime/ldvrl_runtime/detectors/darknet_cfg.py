"""Darknet ``.cfg`` parser, shape inference and ``.weights`` validation: THE one cfg reader.

The cfg is the architecture's single source of truth: OpenCV DNN reads it directly, the ONNX graph is
built from it (``ldvrl_bench.yolo.onnx_export``), the PyTorch model is built from it
(``ldvrl_bench.yolo.model``), and the detectors read the YOLO heads (anchors, masks, classes) from it.
It lives in the runtime (numpy only) so that the deployable detectors can use it; ``ldvrl_bench``
imports it from here instead of writing a second parser.

Supported layer types are the ones YOLOv4 and YOLOv4-tiny use: ``convolutional``, ``maxpool``,
``route`` (with ``groups``/``group_id``), ``shortcut``, ``upsample`` and ``yolo``. Anything else is a
``ValueError`` naming the section and line, so an unsupported cfg fails before OpenCV sees it.

Darknet ``.weights`` layout (AlexeyAB darknet, which OpenCV reads):

* header: int32 ``major``, int32 ``minor``, int32 ``revision``, then ``seen`` (images seen in
  training) as uint64 when ``major * 10 + minor >= 2`` (and both < 1000), else uint32;
* then, for every convolutional layer in cfg order, float32: biases (``filters``); if
  ``batch_normalize``: BN scales, rolling means, rolling variances (``filters`` each); then the
  convolution kernel (``filters * in_channels / groups * size * size``, OIHW order).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TypeVar

import numpy as np

from ldvrl_runtime.detectors.model_files import check_not_pointer, regenerate_command
from ldvrl_runtime.detectors.yolo_layout import SIZE_MULTIPLE, AnchorHead, YoloLayout, check_net_size

#: Layer types this parser (and the ONNX/PyTorch builders) understand.
SUPPORTED_LAYERS = ("convolutional", "maxpool", "route", "shortcut", "upsample", "yolo")
#: Activations the ONNX/PyTorch builders implement (OpenCV implements all of them too).
SUPPORTED_ACTIVATIONS = ("linear", "leaky", "mish", "relu", "logistic")
#: Batch-norm epsilon of darknet's inference path (``.000001f``), also used by OpenCV's importer.
DARKNET_BN_EPS = 1e-6


T = TypeVar("T", int, float)


@dataclass(frozen=True)
class CfgSection:
    """One ``[section]`` of a cfg: its type, its ``key=value`` options and where it starts.

    Attributes:
        type: the section name, e.g. ``"convolutional"``.
        options: raw option strings by key.
        line: 1-based line number of the ``[section]`` header (for error messages).
    """

    type: str
    options: dict[str, str]
    line: int

    def _raw(self, key: str) -> str | None:
        return self.options.get(key)

    def get_int(self, key: str, default: int | None = None) -> int:
        """Integer option ``key`` (``default`` when absent; ValueError when absent without default)."""
        raw = self._raw(key)
        if raw is None:
            if default is None:
                raise ValueError(f"[{self.type}] at line {self.line}: missing required option {key!r}")
            return default
        try:
            return int(raw)
        except ValueError:
            raise ValueError(f"[{self.type}] at line {self.line}: option {key}={raw!r} is not an integer") \
                from None

    def get_float(self, key: str, default: float) -> float:
        """Float option ``key`` (``default`` when absent)."""
        raw = self._raw(key)
        if raw is None:
            return default
        try:
            return float(raw)
        except ValueError:
            raise ValueError(f"[{self.type}] at line {self.line}: option {key}={raw!r} is not a number") \
                from None

    def get_str(self, key: str, default: str) -> str:
        """String option ``key`` (``default`` when absent)."""
        raw = self._raw(key)
        return default if raw is None else raw

    def _get_list(self, key: str, convert: Callable[[str], T], what: str) -> list[T]:
        raw = self._raw(key)
        if raw is None:
            raise ValueError(f"[{self.type}] at line {self.line}: missing required option {key!r}")
        try:
            return [convert(v) for v in raw.split(",") if v.strip()]
        except ValueError:
            raise ValueError(f"[{self.type}] at line {self.line}: option {key}={raw!r} is not a list "
                             f"of {what}") from None

    def get_ints(self, key: str) -> list[int]:
        """Comma-separated integer list option ``key`` (ValueError when absent or malformed)."""
        return self._get_list(key, int, "integers")

    def get_floats(self, key: str) -> list[float]:
        """Comma-separated float list option ``key`` (ValueError when absent or malformed)."""
        return self._get_list(key, float, "numbers")


@dataclass(frozen=True)
class ConvSpec:
    """A convolutional layer's parameters, resolved (darknet defaults applied)."""

    index: int
    in_channels: int
    filters: int
    size: int
    stride: int
    padding: int
    groups: int
    batch_normalize: bool
    activation: str

    @property
    def n_weights(self) -> int:
        """Kernel element count (``filters * in_channels / groups * size * size``)."""
        return self.filters * (self.in_channels // self.groups) * self.size * self.size

    @property
    def n_params(self) -> int:
        """Floats this layer contributes to a ``.weights`` file."""
        return self.filters * (4 if self.batch_normalize else 1) + self.n_weights


@dataclass(frozen=True)
class YoloHead(AnchorHead):
    """One ``[yolo]`` output: an ``AnchorHead`` plus which darknet layers it sits on.

    Attributes:
        layer_index: index of the ``[yolo]`` section among the layers.
        input_index: index of the layer whose output it decodes (always ``layer_index - 1``).
    """

    layer_index: int
    input_index: int


@dataclass(frozen=True)
class LayerShape:
    """Output shape of one layer for a given network input size (channels, height, width)."""

    channels: int
    height: int
    width: int


class DarknetCfg:
    """A parsed darknet cfg.

    Args:
        text: the cfg's text.
        source: where it came from (a path, or a description), quoted in error messages.

    Raises:
        ValueError: the text is not a cfg this project supports (no ``[net]``, unknown layer type,
            bad option value, inconsistent head filters...).
    """

    def __init__(self, text: str, source: str = "<cfg text>") -> None:
        self.text = text
        self.source = source
        #: The file it was read from (None when parsed from text, e.g. out of ONNX metadata).
        self.path: Path | None = None
        sections = _parse_sections(text, source)
        if not sections or sections[0].type not in ("net", "network"):
            raise ValueError(f"{source}: a darknet cfg must start with a [net] section")
        self.net = sections[0]
        self.layers: list[CfgSection] = sections[1:]
        if not self.layers:
            raise ValueError(f"{source}: the cfg has no layers after [net]")
        for sec in self.layers:
            if sec.type not in SUPPORTED_LAYERS:
                raise ValueError(f"{source}: layer type [{sec.type}] at line {sec.line} is not supported "
                                 f"(supported: {', '.join(SUPPORTED_LAYERS)})")
        self.width = self.net.get_int("width")
        self.height = self.net.get_int("height")
        self.channels = self.net.get_int("channels", 3)
        if self.width < 1 or self.height < 1 or self.channels < 1:
            raise ValueError(f"{source}: [net] width, height and channels must be >= 1")
        # Channel inference does not depend on the spatial size; do it once (it also validates).
        self._channels = self._infer_channels()
        self.convs: list[ConvSpec] = self._conv_specs()
        self.yolo_heads: list[YoloHead] = self._yolo_heads()
        if not self.yolo_heads:
            raise ValueError(f"{source}: the cfg has no [yolo] layer")
        classes = {h.classes for h in self.yolo_heads}
        if len(classes) != 1:
            raise ValueError(f"{source}: [yolo] layers disagree on classes: {sorted(classes)}")
        self.classes = classes.pop()

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_file(cls, path: str | os.PathLike[str]) -> DarknetCfg:
        """Parse the cfg at ``path``.

        Args:
            path: a ``.cfg`` file.

        Returns:
            The parsed cfg (``.path`` set).

        Raises:
            FileNotFoundError: no such file (the message names the command that writes the cfgs).
            ValueError: not a supported cfg.
        """
        p = Path(path)
        command = regenerate_command("cfgs", folder=p.parent)
        check_not_pointer(p, "a darknet cfg", command)
        if not p.is_file():
            raise FileNotFoundError(f"darknet cfg not found: {p} (the shipped cfgs are in weights/; "
                                    f"regenerate them with `{command}`)")
        raw = p.read_bytes()
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise ValueError(f"{p} is not a text darknet cfg (not UTF-8)") from None
        cfg = cls(text, source=str(p))
        cfg.path = p
        return cfg

    # ------------------------------------------------------------------ queries
    @property
    def param_count(self) -> int:
        """Floats a matching ``.weights`` file holds after its header."""
        return sum(c.n_params for c in self.convs)

    def with_size(self, width: int, height: int) -> str:
        """The cfg text with ``[net]`` width/height replaced (what OpenCV reads for another size).

        Args:
            width: network input width (multiple of 32).
            height: network input height (multiple of 32).

        Returns:
            The modified cfg text; all other lines unchanged.
        """
        check_net_size(width, height)
        out: list[str] = []
        in_net = False
        for line in self.text.splitlines():
            s = line.strip()
            if s.startswith("["):
                in_net = s in ("[net]", "[network]")
            key = s.split("=", 1)[0].strip() if "=" in s and not s.startswith(("#", ";")) else ""
            if in_net and key == "width":
                out.append(f"width={width}")
            elif in_net and key == "height":
                out.append(f"height={height}")
            else:
                out.append(line)
        return "\n".join(out) + "\n"

    def layer_shapes(self, width: int | None = None, height: int | None = None) -> list[LayerShape]:
        """Output shape of every layer for a network input of ``width`` x ``height``.

        Args:
            width: input width (default: the cfg's).
            height: input height (default: the cfg's).

        Returns:
            One LayerShape per layer.

        Raises:
            ValueError: the size does not fit the architecture (e.g. a route joins maps of different
                sizes, which happens when the size is not a multiple of 32).
        """
        w = self.width if width is None else int(width)
        h = self.height if height is None else int(height)
        shapes: list[LayerShape] = []
        prev = LayerShape(self.channels, h, w)
        for i, sec in enumerate(self.layers):
            if sec.type == "convolutional":
                spec = self.convs[self._conv_index[i]]
                oh = (prev.height + 2 * spec.padding - spec.size) // spec.stride + 1
                ow = (prev.width + 2 * spec.padding - spec.size) // spec.stride + 1
                cur = LayerShape(spec.filters, oh, ow)
            elif sec.type == "maxpool":
                size, stride = sec.get_int("size", 1), sec.get_int("stride", 1)
                pad = sec.get_int("padding", size - 1)
                cur = LayerShape(prev.channels, (prev.height + pad - size) // stride + 1,
                                 (prev.width + pad - size) // stride + 1)
            elif sec.type == "upsample":
                s = sec.get_int("stride", 2)
                cur = LayerShape(prev.channels, prev.height * s, prev.width * s)
            elif sec.type == "route":
                srcs = [shapes[j] for j in self._route_sources(i, sec)]
                if len({(s.height, s.width) for s in srcs}) != 1:
                    raise ValueError(f"{self.source}: [route] at line {sec.line} joins maps of different sizes "
                                     f"{[(s.height, s.width) for s in srcs]} at input {w}x{h}; the network "
                                     f"size must be a multiple of {SIZE_MULTIPLE}")
                cur = LayerShape(self._channels[i], srcs[0].height, srcs[0].width)
            elif sec.type == "shortcut":
                src = shapes[self._shortcut_source(i, sec)]
                if (src.height, src.width) != (prev.height, prev.width):
                    raise ValueError(f"{self.source}: [shortcut] at line {sec.line} adds maps of different "
                                     f"sizes at input {w}x{h}")
                cur = prev
            else:  # yolo
                cur = prev
            if cur.height < 1 or cur.width < 1:
                raise ValueError(f"{self.source}: layer {i} ([{sec.type}], line {sec.line}) has an empty "
                                 f"output at input {w}x{h}")
            shapes.append(cur)
            prev = cur
        return shapes

    def layout(self, width: int | None = None, height: int | None = None) -> YoloLayout:
        """The decoder's view of this network at an input of ``width`` x ``height`` (default: the cfg's).

        Raises:
            ValueError: the size is not a multiple of 32 or does not fit the architecture.
        """
        w = self.width if width is None else int(width)
        h = self.height if height is None else int(height)
        check_net_size(w, h)
        shapes = self.layer_shapes(w, h)
        heads = tuple(replace(head, stride=h // shapes[head.input_index].height) for head in self.yolo_heads)
        return YoloLayout(heads, self.channels, (w, h), source=str(self.path or self.source))

    def conv_macs(self, width: int | None = None, height: int | None = None) -> int:
        """Multiply-accumulates of all convolutions for one input (the network's analytic cost).

        Args:
            width: input width (default: the cfg's).
            height: input height (default: the cfg's).

        Returns:
            Sum over convs of ``out_h * out_w * filters * in_channels / groups * size * size``.
        """
        shapes = self.layer_shapes(width, height)
        return sum(shapes[c.index].height * shapes[c.index].width * c.n_weights for c in self.convs)

    def route_sources(self, index: int) -> list[int]:
        """Absolute indices of the layers a ``[route]`` at ``index`` reads."""
        return self._route_sources(index, self.layers[index])

    def shortcut_source(self, index: int) -> int:
        """Absolute index of the layer a ``[shortcut]`` at ``index`` adds to its input."""
        return self._shortcut_source(index, self.layers[index])

    def layer_channels(self, index: int) -> int:
        """Output channels of layer ``index`` (independent of the input size)."""
        return self._channels[index]

    # ------------------------------------------------------------------ internals
    def _abs(self, i: int, ref: int, sec: CfgSection) -> int:
        j = i + ref if ref < 0 else ref
        if not 0 <= j < i:
            raise ValueError(f"{self.source}: [{sec.type}] at line {sec.line} (layer {i}) refers to layer "
                             f"{ref} -> {j}, which is not an earlier layer")
        return j

    def _route_sources(self, i: int, sec: CfgSection) -> list[int]:
        return [self._abs(i, r, sec) for r in sec.get_ints("layers")]

    def _shortcut_source(self, i: int, sec: CfgSection) -> int:
        return self._abs(i, sec.get_int("from"), sec)

    def _infer_channels(self) -> list[int]:
        chans: list[int] = []
        prev = self.channels
        for i, sec in enumerate(self.layers):
            if sec.type == "convolutional":
                c = sec.get_int("filters")
                groups = sec.get_int("groups", 1)
                if c < 1 or groups < 1 or prev % groups or c % groups:
                    raise ValueError(f"{self.source}: [convolutional] at line {sec.line}: filters={c}, "
                                     f"groups={groups} do not divide {prev} input channels")
            elif sec.type == "route":
                groups = sec.get_int("groups", 1)
                group_id = sec.get_int("group_id", 0)
                total = sum(chans[j] for j in self._route_sources(i, sec))
                if groups < 1 or total % groups or not 0 <= group_id < groups:
                    raise ValueError(f"{self.source}: [route] at line {sec.line}: groups={groups}, "
                                     f"group_id={group_id} do not split {total} channels")
                c = total // groups
            elif sec.type == "shortcut":
                src = chans[self._shortcut_source(i, sec)]
                if src != prev:
                    raise ValueError(f"{self.source}: [shortcut] at line {sec.line} adds {src} channels to "
                                     f"{prev} (channel counts must match)")
                if sec.get_str("activation", "linear") != "linear" or "weights_type" in sec.options:
                    raise ValueError(f"{self.source}: [shortcut] at line {sec.line}: only activation=linear "
                                     "without weights_type is supported")
                c = prev
            else:
                c = prev
            chans.append(c)
            prev = c
        return chans

    def _conv_specs(self) -> list[ConvSpec]:
        specs: list[ConvSpec] = []
        self._conv_index: dict[int, int] = {}
        for i, sec in enumerate(self.layers):
            if sec.type != "convolutional":
                continue
            size = sec.get_int("size", 1)
            stride = sec.get_int("stride", 1)
            if "stride_x" in sec.options or "stride_y" in sec.options or "dilation" in sec.options:
                raise ValueError(f"{self.source}: [convolutional] at line {sec.line}: stride_x/stride_y/"
                                 "dilation are not supported")
            pad_flag = sec.get_int("pad", 0)
            padding = size // 2 if pad_flag else sec.get_int("padding", 0)
            activation = sec.get_str("activation", "logistic")
            if activation not in SUPPORTED_ACTIVATIONS:
                raise ValueError(f"{self.source}: [convolutional] at line {sec.line}: activation "
                                 f"{activation!r} is not supported ({', '.join(SUPPORTED_ACTIVATIONS)})")
            if size < 1 or stride < 1:
                raise ValueError(f"{self.source}: [convolutional] at line {sec.line}: size and stride must "
                                 "be >= 1")
            in_ch = self.channels if i == 0 else self._channels[i - 1]
            self._conv_index[i] = len(specs)
            specs.append(ConvSpec(index=i, in_channels=in_ch, filters=sec.get_int("filters"), size=size,
                                  stride=stride, padding=padding, groups=sec.get_int("groups", 1),
                                  batch_normalize=bool(sec.get_int("batch_normalize", 0)),
                                  activation=activation))
        for sec in self.layers:
            if sec.type == "maxpool":
                size, stride = sec.get_int("size", 1), sec.get_int("stride", 1)
                if size < 1 or stride < 1 or "stride_x" in sec.options or "stride_y" in sec.options:
                    raise ValueError(f"{self.source}: [maxpool] at line {sec.line}: size/stride must be >= 1 "
                                     "(stride_x/stride_y unsupported)")
            if sec.type == "upsample" and sec.get_int("stride", 2) < 1:
                raise ValueError(f"{self.source}: [upsample] at line {sec.line}: stride must be >= 1")
        return specs

    def _yolo_heads(self) -> list[YoloHead]:
        heads: list[YoloHead] = []
        shapes = self.layer_shapes(self.width, self.height) if self._size_ok() else None
        for i, sec in enumerate(self.layers):
            if sec.type != "yolo":
                continue
            if i == 0 or self.layers[i - 1].type != "convolutional":
                raise ValueError(f"{self.source}: [yolo] at line {sec.line} must follow a [convolutional]")
            if sec.get_int("new_coords", 0):
                raise ValueError(f"{self.source}: [yolo] at line {sec.line}: new_coords=1 is not supported")
            classes = sec.get_int("classes", 20)
            anchors = sec.get_floats("anchors")
            num = sec.get_int("num", len(anchors) // 2)
            if len(anchors) != 2 * num or num < 1:
                raise ValueError(f"{self.source}: [yolo] at line {sec.line}: num={num} but {len(anchors)} "
                                 "anchor values (need 2 per anchor)")
            mask = sec.get_ints("mask") if "mask" in sec.options else list(range(num))
            if not mask or any(not 0 <= m < num for m in mask):
                raise ValueError(f"{self.source}: [yolo] at line {sec.line}: mask {mask} out of range 0..{num - 1}")
            filters = self._channels[i - 1]
            want = len(mask) * (classes + 5)
            if filters != want:
                raise ValueError(f"{self.source}: [yolo] at line {sec.line}: the conv before it has "
                                 f"filters={filters}, but {len(mask)} anchors x ({classes} classes + 5) = {want}")
            pairs = np.asarray(anchors, dtype=np.float32).reshape(num, 2)[mask]
            stride = 0
            if shapes is not None:
                stride = self.height // shapes[i - 1].height
            heads.append(YoloHead(layer_index=i, input_index=i - 1, anchors=pairs, classes=classes,
                                  scale_x_y=sec.get_float("scale_x_y", 1.0), stride=stride))
        return heads

    def _size_ok(self) -> bool:
        return self.width % SIZE_MULTIPLE == 0 and self.height % SIZE_MULTIPLE == 0


def _parse_sections(text: str, source: str) -> list[CfgSection]:
    sections: list[CfgSection] = []
    cur_type: str | None = None
    cur_opts: dict[str, str] = {}
    cur_line = 0
    for n, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line[0] in "#;":
            continue
        if line.startswith("["):
            if not line.endswith("]"):
                raise ValueError(f"{source}: line {n}: malformed section header {line!r}")
            if cur_type is not None:
                sections.append(CfgSection(cur_type, cur_opts, cur_line))
            cur_type, cur_opts, cur_line = line[1:-1].strip().lower(), {}, n
            continue
        if "=" not in line:
            raise ValueError(f"{source}: line {n}: expected key=value, got {line!r}")
        if cur_type is None:
            raise ValueError(f"{source}: line {n}: option before any [section]")
        key, value = line.split("=", 1)
        # Strip inline comments: darknet itself does not allow them, but they are a common hand-edit.
        value = value.split("#", 1)[0]
        cur_opts[key.strip()] = value.strip()
    if cur_type is not None:
        sections.append(CfgSection(cur_type, cur_opts, cur_line))
    return sections


# ---------------------------------------------------------------------- weights files
@dataclass(frozen=True)
class WeightsHeader:
    """The header of a darknet ``.weights`` file.

    Attributes:
        major: format major version.
        minor: format minor version.
        revision: format revision.
        seen: images seen in training (0 for our untrained weights).
        nbytes: header size in bytes (16 or 20).
    """

    major: int
    minor: int
    revision: int
    seen: int
    nbytes: int


def header_has_uint64_seen(major: int, minor: int) -> bool:
    """Darknet's rule for the width of ``seen``: uint64 when ``major*10+minor >= 2``."""
    return major * 10 + minor >= 2 and major < 1000 and minor < 1000


def parse_weights_header(head: bytes, source: str = "<weights>") -> WeightsHeader:
    """Decode the first 16-20 bytes of a ``.weights`` file.

    Args:
        head: at least the first 20 bytes (or the whole file when shorter).
        source: name quoted in errors.

    Returns:
        The header.

    Raises:
        ValueError: too short to hold a header.
    """
    if len(head) < 12:
        raise ValueError(f"{source}: truncated darknet weights: {len(head)} bytes, shorter than the header")
    major, minor, revision = (int(v) for v in np.frombuffer(head[:12], dtype="<i4"))
    if header_has_uint64_seen(major, minor):
        if len(head) < 20:
            raise ValueError(f"{source}: truncated darknet weights: {len(head)} bytes, header needs 20")
        seen, nbytes = int(np.frombuffer(head[12:20], dtype="<u8")[0]), 20
    else:
        if len(head) < 16:
            raise ValueError(f"{source}: truncated darknet weights: {len(head)} bytes, header needs 16")
        seen, nbytes = int(np.frombuffer(head[12:16], dtype="<u4")[0]), 16
    return WeightsHeader(major, minor, revision, seen, nbytes)


def check_weights_file(path: str | os.PathLike[str], cfg: DarknetCfg) -> WeightsHeader:
    """Validate a ``.weights`` file against its cfg before OpenCV (or anyone) reads it.

    Args:
        path: the ``.weights`` file.
        cfg: the cfg it must match.

    Returns:
        The file's header.

    Raises:
        FileNotFoundError: no such file; the message names the command that creates it.
        ValueError: a git-LFS / git-annex pointer, a truncated file, or a size that does not match
            the cfg's parameter count (wrong cfg for these weights).
    """
    p = Path(path)
    cfg_name = str(cfg.path) if cfg.path is not None else "CFG"
    hint = regenerate_command("weights", cfg=cfg_name, path=p)
    check_not_pointer(p, "darknet weights", hint)
    if not p.is_file():
        raise FileNotFoundError(f"darknet weights not found: {p}; create seeded (untrained) weights with "
                                f"`{hint}`")
    size = p.stat().st_size
    with open(p, "rb") as fh:
        head = fh.read(64)
    header = parse_weights_header(head, str(p))
    expected = header.nbytes + 4 * cfg.param_count
    if size < expected:
        raise ValueError(f"{p}: truncated darknet weights: {size} bytes, but {cfg.source} needs {expected} "
                         f"({cfg.param_count} floats + {header.nbytes}-byte header); regenerate with `{hint}`")
    if size > expected:
        extra = size - expected
        raise ValueError(f"{p}: weights do not match {cfg.source}: the file has {extra} bytes more than the "
                         f"cfg's {cfg.param_count} floats + {header.nbytes}-byte header (wrong cfg for these "
                         "weights?)")
    return header
