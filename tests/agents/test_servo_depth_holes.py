"""The servo's obstacle check on hand-made frames: a 0 m (or non-finite) pixel is no reading, a near valid
pixel outside the target's box is an obstacle.

The frame is 10 m everywhere (nothing near), the target's box is centred and 10 px tall, so with no obstacle
the servo flies forward; an obstacle ahead makes it climb. The central window is rows 18-53, columns 42-84.
"""

from __future__ import annotations

import numpy as np
import pytest

from ldvrl_bench.agents.baselines import ServoPolicy
from ldvrl_runtime.actions import Action

BOX = np.array([59.0, 31.0, 69.0, 41.0], dtype=np.float32)  # centred on (64, 36), 10 px tall


def _obs(pixels: dict[tuple[int, int], float]) -> dict[str, np.ndarray]:
    depth = np.full((5, 72, 128), 10.0, dtype=np.float32)
    for (row, col), value in pixels.items():
        depth[-1, row, col] = value  # the servo reads the newest frame
    return {"depth_frames": depth, "bounding_box": BOX.copy()}


def test_clear_frame_flies_forward() -> None:
    assert ServoPolicy()(_obs({})) == int(Action.MOVE_FORWARD)


@pytest.mark.parametrize("hole", [0.0, np.nan, np.inf])
def test_a_single_hole_in_the_window_is_no_obstacle(hole: float) -> None:
    # before the fix, np.min over the window saw the 0 m hole as something touching the camera: MOVE_UP
    assert ServoPolicy()(_obs({(20, 45): hole})) == int(Action.MOVE_FORWARD)


def test_many_holes_are_still_no_obstacle() -> None:
    holes = {(r, c): 0.0 for r in range(18, 54, 3) for c in range(42, 85, 3)}
    assert ServoPolicy()(_obs(holes)) == int(Action.MOVE_FORWARD)


def test_a_near_valid_pixel_beside_a_hole_is_an_obstacle() -> None:
    assert ServoPolicy()(_obs({(20, 45): 0.0, (21, 46): 2.0})) == int(Action.MOVE_UP)


def test_threshold_is_strict_and_read_from_the_gains() -> None:
    assert ServoPolicy()(_obs({(20, 45): 2.49})) == int(Action.MOVE_UP)
    assert ServoPolicy()(_obs({(20, 45): 2.5})) == int(Action.MOVE_FORWARD)  # not nearer than 2.5 m


def test_near_pixels_outside_the_window_or_on_the_target_are_ignored() -> None:
    assert ServoPolicy()(_obs({(17, 45): 1.0, (20, 41): 1.0, (54, 60): 1.0})) == int(Action.MOVE_FORWARD)
    assert ServoPolicy()(_obs({(36, 64): 1.0, (30, 58): 1.0})) == int(Action.MOVE_FORWARD)  # box + 1 px
    assert ServoPolicy()(_obs({(29, 58): 1.0})) == int(Action.MOVE_UP)  # just outside the widened box
