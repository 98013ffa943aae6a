"""What ``ultralytics_train.export_onnx`` keeps of Ultralytics' own ONNX metadata: no absolute machine path.

Runs in the main venv (no Ultralytics needed): the rewrite is applied to a hand-made model's metadata.
"""

from __future__ import annotations

from onnx import TensorProto, helper

from ldvrl_bench.yolo.ultralytics_train import portable_metadata


def _model(meta: dict[str, str]):
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [1])
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, [1])
    proto = helper.make_model(helper.make_graph([helper.make_node("Identity", ["x"], ["y"])], "g", [x], [y]))
    helper.set_model_props(proto, meta)
    return proto


def test_the_description_names_no_folder_of_this_machine(monkeypatch, tmp_path):
    monkeypatch.setenv("LDVRL_CACHE_DIR", str(tmp_path / "cache"))
    proto = portable_metadata(_model({
        "description": "Ultralytics YOLO11n model trained on /work/runs/u1-yolo11n-rgb/dataset.yaml",
        "names": "{0: 'target'}", "author": "Ultralytics"}))
    meta = {p.key: p.value for p in proto.metadata_props}
    assert meta == {"description": "Ultralytics YOLO11n model trained on dataset.yaml", "names": "{0: 'target'}",
                    "author": "Ultralytics"}
    cached = portable_metadata(_model({"description": f"trained on {tmp_path}/cache/datasets/detect-v1/data.yaml"}))
    assert cached.metadata_props[0].value == "trained on $LDVRL_CACHE_DIR/datasets/detect-v1/data.yaml"
    plain = portable_metadata(_model({"description": "Ultralytics YOLOv8n model trained on data.yaml"}))
    assert plain.metadata_props[0].value == "Ultralytics YOLOv8n model trained on data.yaml"
