"""ldvrl_runtime: the deployable layer of ldvrl-bench.

Depends on numpy, OpenCV and ONNX Runtime only (no torch, no pybullet, no gymnasium), so that it fits
a companion computer. The toolkit (`ldvrl_bench`) imports this package; never the reverse.

Things that must exist exactly once live here: the action table (paper Table 1), the frame layout and
depth normalisation, and the detector interface.
"""

from ldvrl_runtime.actions import ACTION_NAMES, N_ACTIONS, Action, ActionSpeeds, VelocityCommand
from ldvrl_runtime.frames import (
    DEFAULT_MAX_DEPTH_M,
    FRAME_HEIGHT,
    FRAME_WIDTH,
    N_FRAMES,
    NO_BOX,
    FrameBuffer,
    FrameSpec,
)

__version__ = "0.1.0"

__all__ = [
    "ACTION_NAMES",
    "N_ACTIONS",
    "Action",
    "ActionSpeeds",
    "VelocityCommand",
    "DEFAULT_MAX_DEPTH_M",
    "FRAME_HEIGHT",
    "FRAME_WIDTH",
    "N_FRAMES",
    "NO_BOX",
    "FrameBuffer",
    "FrameSpec",
    "__version__",
]
