"""The runtime's YOLO11n (ORT on the shipped ONNX) vs Ultralytics' own predictor (PyTorch, best.pt), same frames.

Ultralytics' predictor letterboxes a 128x72 frame at imgsz 128 to 128x96 (``auto``: padded to a stride multiple,
centred, 114 grey), like the runtime. Prints, as JSON: frames where both / neither / only one find the target
(score >= 0.25, IoU 0.7 NMS) and the largest corner difference of the best box in pixels. Ultralytics venv:

    ~/venv-ultra/bin/python parity.py --pt RUN/ultralytics/weights/best.pt > parity.json
"""
import argparse
import json

import numpy as np

from ldvrl_bench.bench.frames_sample import load_sample
from ldvrl_bench.yolo.ultralytics_train import import_ultralytics
from ldvrl_runtime.detectors import DetectorOptions, build_detector

ap = argparse.ArgumentParser()
ap.add_argument("--pt", required=True)
ap.add_argument("--onnx", default=None, help="default: the shipped weights/yolo11n-target-rgb.onnx")
args = ap.parse_args()

ultra = import_ultralytics()
model = ultra.YOLO(args.pt)
det = build_detector("yolo11n", DetectorOptions(input_kind="rgb", onnx=args.onnx, threads=1))
counts = {"both": 0, "neither": 0, "only_runtime": 0, "only_ultralytics": 0}
diffs = []
for rgb in load_sample().frames("rgb"):
    ours = det.detect(rgb)
    r = model.predict(np.ascontiguousarray(rgb[..., ::-1]), imgsz=128, conf=0.25, iou=0.7, device="cpu",
                      verbose=False)[0]
    theirs = r.boxes.xyxy.numpy()[0] if len(r.boxes) else None
    if ours is not None and theirs is not None:
        counts["both"] += 1
        diffs.append(float(np.abs(ours.as_box() - theirs).max()))
    else:
        counts["neither" if ours is None and theirs is None else "only_runtime" if theirs is None
               else "only_ultralytics"] += 1
print(json.dumps({"frames": sum(counts.values()), **counts, "max_corner_diff_px": max(diffs, default=None),
                  "mean_corner_diff_px": float(np.mean(diffs)) if diffs else None}))
