"""A recording whose replay through the hand-made steering policy is known by hand (tests of ldvrl-run).

Four decisions in two episodes, at the default frame spec (128 x 72, 5 frames, 20 m):

====  =========  ===========================  ==============  ===============
row   episode    newest frame / target mask   policy's action  recorded action
====  =========  ===========================  ==============  ===============
0     0          20 m, box at x1 = 32 px      6 (q6 0.5)      6
1     0          0 m, box at x1 = 32 px       3 (q3 0.25)     3
2     1          0 m, no target               0 (all <= 0)    0
3     1          20 m, box at x1 = 32 px      6               2 (disagrees)
====  =========  ===========================  ==============  ===============

So the replay agrees on 3 of 4 decisions (0.75); episode 0 succeeded and episode 1 was lost (0.5).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ldvrl_runtime.frames import FrameSpec, quantize_depth
from ldvrl_runtime.io import write_recording

SPEC = FrameSpec()
POLICY_ACTIONS = [6, 3, 0, 6]
RECORDED_ACTIONS = [6, 3, 0, 2]


def known_recording(path: Path) -> Path:
    n, h, w = 4, SPEC.height, SPEC.width
    newest_m = [20.0, 0.0, 0.0, 20.0]
    depth = np.full((n, SPEC.n_frames, h, w), 10.0, np.float32)
    depth[:, -1] = np.array(newest_m, np.float32)[:, None, None]
    mask = np.zeros((n, h, w), np.uint8)
    for r in (0, 1, 3):
        mask[r, 10:20, 32:48] = 1
    boxes = np.array([[32, 10, 48, 20]] * n, np.float32)
    boxes[2] = -1
    arrays = {"depth_codes": quantize_depth(depth, SPEC.max_depth_m), "boxes": boxes, "target_mask": mask,
              "actions": np.array(RECORDED_ACTIONS, np.int16), "episode": np.array([0, 0, 1, 1], np.int32),
              "step": np.array([0, 1, 0, 1], np.int32)}
    header = {"frame_spec": SPEC.to_dict(), "frame_interval_s": 0.1, "action_duration_s": 0.5,
              "recorder": {"policy": "hand-made"},
              "episodes": [{"env_seed": 1, "outcome": "success", "success": True, "length": 2},
                           {"env_seed": 3, "outcome": "lost", "success": False, "length": 2}]}
    return write_recording(path, header, arrays)
