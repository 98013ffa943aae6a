"""YOLO model files: the cfgs, darknet weights I/O, seeded init, ONNX export and the PyTorch model.

The cfg parser is the runtime's (``ldvrl_runtime.detectors.darknet_cfg``); this package writes and
reads what the runtime's detectors load. ``ldvrl_bench.yolo.model`` (PyTorch) is imported on demand
only, so that generating weights or ONNX files does not need torch.
"""
