"""Frame layout and THE depth/RGB normalisation, shared by the env, training, export and runtime.

Conventions (documented in docs/architecture.md):

* A frame is H x W = 72 x 128 (the paper's AirSim resolution). Frame stacks are ordered oldest to
  newest along the first axis: ``depth_frames[-1]`` is the frame the bounding box refers to.
* Depth is planar depth (distance along the optical axis) in metres, clipped to ``max_depth_m``.
  The network sees ``depth / max_depth_m`` in [0, 1].
* A bounding box is (x1, y1, x2, y2) in pixel-edge coordinates of the newest frame: the box covers
  columns x1 .. x2-1 and rows y1 .. y2-1, so ``x2 - x1`` is its width in pixels. "Target not visible"
  is encoded as all four values = -1 (``NO_BOX``). The network sees coordinates divided by
  (W, H, W, H), so a visible box is in [0, 1] and a missing one stays -1.
* The replay buffer and recorded datasets store depth as uint8 over [0, max_depth_m]:
  the quantisation error is at most ``max_depth_m / 510`` metres (0.039 m at 20 m).
"""

from __future__ import annotations

from collections import deque
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

FRAME_WIDTH = 128
FRAME_HEIGHT = 72
N_FRAMES = 5
DEFAULT_MAX_DEPTH_M = 20.0
#: Encoding of "target not visible" in ``bounding_box``.
NO_BOX = np.array([-1.0, -1.0, -1.0, -1.0], dtype=np.float32)
#: THE list of frame kinds a Q-network reads (``FrameSpec.input_kind``, a YOLO detector's input).
INPUT_KINDS = ("depth", "rgb")
#: Every frame kind the simulator and the detectors know: the network's kinds plus the segmentation mask
#: (what the ``seg`` detector reads). ``ldvrl_runtime.detectors.InputKind`` has exactly these values.
FRAME_KINDS = (*INPUT_KINDS, "segmentation")


@dataclass(frozen=True)
class FrameSpec:
    """What the Q-network's input looks like; travels with exported models as metadata.

    Attributes:
        width: frame width in pixels.
        height: frame height in pixels.
        n_frames: frames per observation (the stack depth / LSTM sequence length).
        max_depth_m: depth clip range; the network sees depth / max_depth_m.
        input_kind: "depth" (1 channel per frame) or "rgb" (3 channels per frame).
    """

    width: int = FRAME_WIDTH
    height: int = FRAME_HEIGHT
    n_frames: int = N_FRAMES
    max_depth_m: float = DEFAULT_MAX_DEPTH_M
    input_kind: str = "depth"

    def __post_init__(self) -> None:
        for name in ("width", "height", "n_frames"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
                raise ValueError(f"FrameSpec.{name} must be an integer >= 1, got {value!r}")
        if not (np.isfinite(self.max_depth_m) and self.max_depth_m > 0):
            raise ValueError(f"FrameSpec.max_depth_m must be positive, got {self.max_depth_m!r}")
        if self.input_kind not in INPUT_KINDS:
            raise ValueError(f"FrameSpec.input_kind must be one of {INPUT_KINDS}, got {self.input_kind!r}")

    @property
    def channels_per_frame(self) -> int:
        return 1 if self.input_kind == "depth" else 3

    @property
    def channels(self) -> int:
        """Channels of the stacked network input."""
        return self.n_frames * self.channels_per_frame

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def normalize_depth(depth_m: np.ndarray, max_depth_m: float = DEFAULT_MAX_DEPTH_M) -> np.ndarray:
    """Depth in metres -> float32 network input in [0, 1] (NaN/inf -> 1, i.e. "far")."""
    d = np.asarray(depth_m, dtype=np.float32)
    out = np.divide(d, np.float32(max_depth_m), out=np.empty_like(d))  # an array even for 0-d input
    np.clip(out, 0.0, 1.0, out=out)  # +inf -> 1, -inf -> 0; NaN passes through the clip
    nan = np.isnan(out)
    if nan.any():  # rare (sensor holes): a mask test is ~3x cheaper per decision than nan_to_num's full pass
        out[nan] = 1.0
    return out


def normalize_rgb(rgb: np.ndarray) -> np.ndarray:
    """RGB frames (..., n, H, W, 3) uint8 -> float32 (..., n*3, H, W) in [0, 1], frame-major channels."""
    x = np.asarray(rgb)
    if x.dtype != np.uint8 or x.ndim < 4 or x.shape[-1] != 3:
        raise ValueError(f"rgb frames must be uint8 (..., n, H, W, 3), got {x.dtype} {x.shape}")
    x = np.moveaxis(x, -1, -3)  # (..., n, 3, H, W)
    x = x.reshape(*x.shape[:-4], x.shape[-4] * 3, x.shape[-2], x.shape[-1])
    return x.astype(np.float32) / np.float32(255.0)


def normalize_bbox(bbox: np.ndarray, width: int = FRAME_WIDTH, height: int = FRAME_HEIGHT) -> np.ndarray:
    """Pixel box(es) (..., 4) -> network input: visible boxes in [0, 1], missing boxes stay -1."""
    b = np.asarray(bbox, dtype=np.float32)
    if b.shape[-1] != 4:
        raise ValueError(f"bounding box must have 4 values (x1, y1, x2, y2), got shape {b.shape}")
    scale = np.array([width, height, width, height], dtype=np.float32)
    missing = np.all(b < 0, axis=-1, keepdims=True)
    return np.where(missing, np.float32(-1.0), b / scale).astype(np.float32)


def box_visible(bbox: np.ndarray) -> bool:
    """True unless ``bbox`` is the "not visible" encoding."""
    return bool(np.asarray(bbox)[..., 2] > np.asarray(bbox)[..., 0])


def quantize_depth(depth_m: np.ndarray, max_depth_m: float = DEFAULT_MAX_DEPTH_M) -> np.ndarray:
    """Depth in metres -> uint8 codes over [0, max_depth_m] (rounded; error <= max_depth_m / 510)."""
    return np.rint(normalize_depth(depth_m, max_depth_m) * 255.0).astype(np.uint8)


def dequantize_depth(codes: np.ndarray, max_depth_m: float = DEFAULT_MAX_DEPTH_M) -> np.ndarray:
    """uint8 codes -> depth in metres (float32)."""
    return np.asarray(codes, dtype=np.float32) * np.float32(max_depth_m / 255.0)


def dequantize_to_input(codes: np.ndarray) -> np.ndarray:
    """uint8 codes -> normalised network input in [0, 1] (skips the metre round-trip)."""
    return np.asarray(codes, dtype=np.float32) * np.float32(1.0 / 255.0)


#: The observation key holding the frames of each input kind (the env's observation dict).
OBS_FRAMES_KEY = {"depth": "depth_frames", "rgb": "rgb_frames"}


def _checked_observation(obs: dict[str, np.ndarray], spec: FrameSpec) -> tuple[np.ndarray, np.ndarray]:
    """The raw frames and the pixel box of ``obs``, validated against ``spec`` (ValueError naming the key)."""
    key = OBS_FRAMES_KEY[spec.input_kind]
    if key not in obs:
        raise ValueError(f"observation has no {key!r} (needed for input_kind={spec.input_kind!r}); "
                         f"keys: {sorted(obs)}")
    if "bounding_box" not in obs:
        raise ValueError(f"observation has no 'bounding_box'; keys: {sorted(obs)}")
    raw = np.asarray(obs[key])
    want: tuple[int, ...] = (spec.n_frames, spec.height, spec.width)
    if spec.input_kind == "depth":
        if raw.shape != want or not np.issubdtype(raw.dtype, np.floating):
            raise ValueError(f"depth_frames must be float {want}, got {raw.dtype} {raw.shape}")
    else:
        want = (*want, 3)
        if raw.shape != want or raw.dtype != np.uint8:
            raise ValueError(f"rgb_frames must be uint8 {want}, got {raw.dtype} {raw.shape}")
    box = np.asarray(obs["bounding_box"], dtype=np.float32)
    if box.shape != (4,):
        raise ValueError(f"bounding_box must have shape (4,), got {box.shape}")
    return raw, box


def obs_to_arrays(obs: dict[str, np.ndarray], spec: FrameSpec) -> tuple[np.ndarray, np.ndarray]:
    """THE preprocessing: one observation -> (frames, bbox), the policy's normalised input (no batch axis).

    Training (acting), export checks and serving all call this; the replay stores
    :func:`obs_to_codes` and decodes with :func:`codes_to_input`, which agree with it within the
    uint8 bound (depth: ``1/510`` of the normalised range; RGB: exact).

    Args:
        obs: an observation dict: ``depth_frames`` float (n, H, W) metres for depth input,
            ``rgb_frames`` uint8 (n, H, W, 3) for RGB input, and ``bounding_box`` (4,) pixels.
        spec: the frame spec the policy was built for.

    Returns:
        frames float32 (spec.channels, H, W) in [0, 1] and bbox float32 (4,) (visible in [0, 1], else -1).

    Raises:
        ValueError: if a needed key is missing or has the wrong shape/dtype.
    """
    raw, box = _checked_observation(obs, spec)
    frames = normalize_depth(raw, spec.max_depth_m) if spec.input_kind == "depth" else normalize_rgb(raw)
    return frames, normalize_bbox(box, spec.width, spec.height)


def obs_to_codes(obs: dict[str, np.ndarray], spec: FrameSpec) -> tuple[np.ndarray, np.ndarray]:
    """One observation -> its compact stored form: (uint8 frames, float32 pixel box).

    Depth becomes :func:`quantize_depth` codes (n, H, W); RGB stays its uint8 pixels (n, H, W, 3).
    :func:`codes_to_input` turns the frames back into the network input.
    """
    raw, box = _checked_observation(obs, spec)
    codes = quantize_depth(raw, spec.max_depth_m) if spec.input_kind == "depth" else np.array(raw, dtype=np.uint8)
    return codes, box


def codes_to_input(codes: np.ndarray, spec: FrameSpec) -> np.ndarray:
    """Stored uint8 frames (..., n, H, W[, 3]) -> normalised float32 input (..., channels, H, W)."""
    return dequantize_to_input(codes) if spec.input_kind == "depth" else normalize_rgb(codes)


class FrameBuffer:
    """The last ``n`` frames, oldest first: what turns a camera stream into a frame stack.

    Args:
        n: how many frames to keep (>= 1).
        shape: shape of one frame, e.g. (72, 128).
        dtype: dtype of the stored frames.
    """

    def __init__(self, n: int = N_FRAMES, shape: tuple[int, ...] = (FRAME_HEIGHT, FRAME_WIDTH),
                 dtype: Any = np.float32) -> None:
        if not isinstance(n, int) or n < 1:
            raise ValueError(f"FrameBuffer n must be an integer >= 1, got {n!r}")
        self.n = n
        self.shape = tuple(shape)
        self.dtype = np.dtype(dtype)
        self._frames: deque[np.ndarray] = deque(maxlen=n)

    def push(self, frame: np.ndarray) -> None:
        """Append one frame (copied), dropping the oldest when full."""
        f = np.asarray(frame)
        if f.shape != self.shape:
            raise ValueError(f"frame must have shape {self.shape}, got {f.shape}")
        self._frames.append(f.astype(self.dtype, copy=True))

    def repeat_newest(self, times: int = 1) -> None:
        """Fill ``times`` missing slots with the newest frame (the tracker's answer to a dropped frame)."""
        if not self._frames:
            raise ValueError("FrameBuffer is empty: nothing to repeat")
        for _ in range(times):
            self._frames.append(self._frames[-1])

    @property
    def newest(self) -> np.ndarray:
        """The most recent frame (ValueError when empty)."""
        if not self._frames:
            raise ValueError("FrameBuffer is empty")
        return self._frames[-1]

    def clear(self) -> None:
        self._frames.clear()

    def __len__(self) -> int:
        return len(self._frames)

    @property
    def full(self) -> bool:
        return len(self._frames) == self.n

    def stack(self) -> np.ndarray:
        """The frames as one (n, *shape) array, oldest first; pads by repeating the oldest frame."""
        if not self._frames:
            raise ValueError("FrameBuffer is empty: push at least one frame before stack()")
        frames = list(self._frames)
        frames = [frames[0]] * (self.n - len(frames)) + frames
        return np.stack(frames, axis=0)
