"""The target's predefined closed path (paper Fig. 5): four legs, 8 right and 8 left turns."""

from __future__ import annotations

import math

import numpy as np

# One leg as (heading change before the segment in degrees, segment length in metres). The first entry
# is the leg's long side; the next three form a bevelled corner: left 45, right 90, right 90, then left
# 45 at the start of the next leg. Each leg thus has 2 left and 2 right turns and a net right turn of
# 90 degrees; four copies rotated by -90 degrees close the loop exactly (their displacements cancel).
_LEG = ((0.0, 50.0), (45.0, 8.0), (-90.0, 14.0), (-90.0, 6.0))
_LEG_END_TURN = 45.0  # the left 45 that starts the next leg


class TargetPath:
    """A closed polyline the target drives along at constant speed.

    Args:
        scale: multiplies every segment length.
        mirrored: mirror left-right (x -> -x), which swaps left and right turns.
        origin: (x, y) the path's bounding box is centred on.
    """

    def __init__(self, scale: float = 1.0, mirrored: bool = False,
                 origin: tuple[float, float] = (0.0, 0.0)) -> None:
        if not scale > 0:
            raise ValueError(f"TargetPath scale must be > 0, got {scale!r}")
        pts = [np.zeros(2)]
        heading = 0.0
        for leg in range(4):
            for k, (turn, length) in enumerate(_LEG):
                if k == 0 and leg > 0:
                    heading += _LEG_END_TURN
                heading += turn
                h = math.radians(heading)
                pts.append(pts[-1] + scale * length * np.array([math.cos(h), math.sin(h)]))
        v = np.array(pts[:-1])  # the last point equals the first (closed loop)
        if mirrored:
            v[:, 0] = -v[:, 0]
        v = v - (v.min(axis=0) + v.max(axis=0)) / 2.0 + np.asarray(origin, dtype=float)
        self.vertices = v
        self.mirrored = mirrored
        seg = np.roll(v, -1, axis=0) - v
        self._seg = seg
        self._seg_len = np.linalg.norm(seg, axis=1)
        self._cum = np.concatenate([[0.0], np.cumsum(self._seg_len)])
        self.length = float(self._cum[-1])

    def _locate(self, s: float) -> tuple[int, float]:
        s = s % self.length
        i = int(np.searchsorted(self._cum, s, side="right") - 1)
        i = min(max(i, 0), len(self._seg_len) - 1)
        return i, s - self._cum[i]

    def position(self, s: float) -> np.ndarray:
        """(x, y) at arc length ``s`` (wraps around the loop)."""
        i, rem = self._locate(s)
        return self.vertices[i] + self._seg[i] * (rem / self._seg_len[i])

    def pose(self, s: float) -> tuple[np.ndarray, float]:
        """(position, heading) at arc length ``s`` with one segment lookup."""
        i, rem = self._locate(s)
        seg = self._seg[i]
        return self.vertices[i] + seg * (rem / self._seg_len[i]), math.atan2(seg[1], seg[0])

    def heading(self, s: float) -> float:
        """Heading in radians (atan2 convention) at arc length ``s``."""
        i, _ = self._locate(s)
        return math.atan2(self._seg[i, 1], self._seg[i, 0])

    def turns(self) -> list[float]:
        """Signed heading change at every vertex in degrees (+ left, - right)."""
        out = []
        n = len(self.vertices)
        for i in range(n):
            a = self._seg[i - 1]
            b = self._seg[i]
            ang = math.degrees(math.atan2(a[0] * b[1] - a[1] * b[0], a @ b))
            out.append(ang)
        return out

    def distance_to(self, xy: np.ndarray) -> np.ndarray:
        """Distance from each point of ``xy`` (..., 2) to the path polyline."""
        p = np.asarray(xy, dtype=float)[..., None, :]  # (..., 1, 2)
        a = self.vertices  # (n, 2)
        d = self._seg
        t = np.clip(((p - a) * d).sum(-1) / (self._seg_len ** 2), 0.0, 1.0)
        closest = a + t[..., None] * d
        return np.linalg.norm(p - closest, axis=-1).min(axis=-1)
