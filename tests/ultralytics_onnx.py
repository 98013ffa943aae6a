"""A hand-built ONNX file shaped like an Ultralytics detection export, with a known constant output (tests)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

#: The metadata keys an Ultralytics export carries that the runtime reads.
META = {"task": "detect", "names": "{0: 'target'}", "stride": "32", "imgsz": "[128, 128]", "author": "Ultralytics"}


def constant_model(path: Path, output: np.ndarray, meta: dict[str, str], *, channels: int = 3,
                   fixed: tuple[int, int] | None = None) -> Path:
    """An ONNX file: input ``images`` (batch, C, H, W) -> ``output0`` = ``output`` + 0 x mean(images)."""
    h, w = fixed if fixed is not None else ("height", "width")
    inp = helper.make_tensor_value_info("images", TensorProto.FLOAT, ["batch", channels, h, w])
    out = helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(output.shape))
    nodes = [helper.make_node("ReduceMean", ["images"], ["m"], keepdims=0),
             helper.make_node("Mul", ["m", "zero"], ["z"]),
             helper.make_node("Add", ["const", "z"], ["output0"])]
    inits = [numpy_helper.from_array(output.astype(np.float32), "const"),
             numpy_helper.from_array(np.zeros((), np.float32), "zero")]
    graph = helper.make_graph(nodes, "constant", [inp], [out], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    for k, v in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    onnx.checker.check_model(model)
    path.write_bytes(model.SerializeToString())
    return path
