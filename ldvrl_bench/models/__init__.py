"""Model files made from trained ones: derivation (ensemble, average, mirror), shipping, ONNX export, int8."""
