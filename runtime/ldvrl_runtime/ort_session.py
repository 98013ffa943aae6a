"""THE ONNX Runtime session of the runtime: how every ``.onnx`` file (policy, YOLO) is opened.

One place decides the settings that matter on a small companion computer: a fixed intra-op thread
count (so latency does not depend on how many cores the OS happens to report), sequential execution
(one decision is one small graph: the parallel executor only adds scheduling), the CPU provider, and
whether idle worker threads spin (spinning buys a little latency for a lot of wasted CPU that the
flight stack would rather have; the tracker serves with spinning off).
"""

from __future__ import annotations

import os
from pathlib import Path

import onnxruntime as ort

#: ORT graph optimisation levels by name.
GRAPH_OPT_LEVELS = {
    "disable": ort.GraphOptimizationLevel.ORT_DISABLE_ALL,
    "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
    "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
    "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
}


def session_options(*, intra_op_threads: int = 1, inter_op_threads: int = 1, graph_optimization_level: str = "all",
                    allow_spinning: bool = False) -> ort.SessionOptions:
    """Session options with the runtime's conventions (validated; ValueError naming a bad value).

    Args:
        intra_op_threads: threads inside one operator (0 = ORT's default, one per physical core).
        inter_op_threads: threads across operators (only the parallel executor uses them).
        graph_optimization_level: ``"disable"``, ``"basic"``, ``"extended"`` or ``"all"``.
        allow_spinning: let idle intra-op threads spin between calls.
    """
    if graph_optimization_level not in GRAPH_OPT_LEVELS:
        raise ValueError(f"graph_optimization_level must be one of {sorted(GRAPH_OPT_LEVELS)}, "
                         f"got {graph_optimization_level!r}")
    for name, v in (("intra_op_threads", intra_op_threads), ("inter_op_threads", inter_op_threads)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ValueError(f"{name} must be an integer >= 0, got {v!r}")
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = intra_op_threads
    opts.inter_op_num_threads = inter_op_threads
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = GRAPH_OPT_LEVELS[graph_optimization_level]
    opts.add_session_config_entry("session.intra_op.allow_spinning", "1" if allow_spinning else "0")
    opts.log_severity_level = 3
    return opts


def open_session(path: str | os.PathLike[str], options: ort.SessionOptions) -> ort.InferenceSession:
    """An InferenceSession on the CPU provider; a file ORT cannot load is a one-line ValueError.

    Raises:
        ValueError: ORT rejected the file (not ONNX, truncated, invalid graph); the message keeps
            ORT's last line, which names the problem.
    """
    p = Path(path)
    try:
        return ort.InferenceSession(str(p), sess_options=options, providers=["CPUExecutionProvider"])
    except Exception as exc:  # ORT raises its own exception types (Fail, InvalidGraph, InvalidProtobuf...)
        lines = str(exc).strip().splitlines() or [type(exc).__name__]
        raise ValueError(f"ONNX Runtime could not load {p}: {lines[-1]}") from None
