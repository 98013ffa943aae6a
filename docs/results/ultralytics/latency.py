"""CPU latency of the trained RGB detectors, YOLOv4-tiny vs YOLO11n, through ORT and OpenCV DNN, side by side.

One timed call = one whole ``detect(frame)`` (letterbox, network, decode, NMS, box mapping), cycling through the
shipped sample's RGB frames, one thread each (ORT intra-op / ``cv2.setNumThreads``). The rows take turns in
``--rounds`` alternating rounds and their samples are pooled, so all see the same (shared) machine. OpenCV DNN runs
YOLOv4-tiny from the darknet weights regenerated from the shipped ONNX (``ldvrl-bench darknet-detector``) and
YOLO11n from a fixed-size export of the same weights (``cv2.dnn.readNetFromONNX``; OpenCV 4.14 cannot import the
dynamic-shape file: a Concat in the neck) behind the same pre/post-processing as the ORT detector; its raw output
is checked against ORT's on the first frame (``max_abs_diff_vs_ort``).

    cd docs/results/ultralytics && python latency.py > latency.json
"""
import argparse
import itertools
import json
import sys

import cv2
import numpy as np

from ldvrl_bench.bench.frames_sample import load_sample
from ldvrl_runtime.detectors import DetectorOptions, build_detector
from ldvrl_runtime.detectors.onnx_ultralytics import OnnxUltralyticsDetector
from ldvrl_runtime.paths import shipped_file
from ldvrl_runtime.provenance import result_record
from ldvrl_runtime.timing import TimingResult, time_callable

ap = argparse.ArgumentParser()
ap.add_argument("--yolo11n", default=None, help="default: the shipped weights/yolo11n-target-rgb.onnx")
ap.add_argument("--yolov8n", default=None, help="also time a YOLOv8n export (e.g. weights/yolov8n-target-rgb.onnx)")
ap.add_argument("--opencv-onnx", action="append", default=[], metavar="[ARCH:]WxH=PATH",
                help="a fixed-size export per size for OpenCV DNN (it cannot import the dynamic-shape one); ARCH "
                     "yolo11n (default) or yolov8n")
ap.add_argument("--rounds", type=int, default=5)
ap.add_argument("--min-time", type=float, default=1.0, help="timed seconds per row per round")
args = ap.parse_args()
args.yolo11n = args.yolo11n or str(shipped_file("yolo11n-target-rgb.onnx"))
fixed = {(k if ":" in k else f"yolo11n:{k}"): v for k, v in (item.split("=", 1) for item in args.opencv_onnx)}
ultra = {"yolo11n": args.yolo11n, **({"yolov8n": args.yolov8n} if args.yolov8n else {})}

cv2.setNumThreads(1)
frames = load_sample().frames("rgb")


def opencv_ultralytics(path: str, size: tuple[int, int]) -> OnnxUltralyticsDetector:
    det = OnnxUltralyticsDetector(path, size=size, intra_op_threads=1)  # its ORT session only checks the file
    net = cv2.dnn.readNetFromONNX(path)
    net.setPreferableBackend(cv2.dnn.DNN_BACKEND_OPENCV)
    names = net.getUnconnectedOutLayersNames()

    def forward(blob: np.ndarray) -> list[np.ndarray]:
        net.setInput(blob)
        return [np.asarray(net.forward(names[0]))]

    det._forward = forward  # type: ignore[method-assign]
    return det


def build(arch: str, backend: str, size: tuple[int, int]):
    if arch in ultra:
        if backend == "ort":
            return build_detector(arch, DetectorOptions(input_kind="rgb", onnx=ultra[arch], size=size, threads=1))
        return opencv_ultralytics(fixed.get(f"{arch}:{size[0]}x{size[1]}", ultra[arch]), size)
    return build_detector("yolov4-tiny", DetectorOptions(input_kind="rgb", backend=backend, size=size, threads=1))


rows, errors, diffs = {}, {}, {}
for arch, backend, size in itertools.product(("yolov4-tiny", *ultra), ("ort", "opencv"), ((128, 96), (416, 416))):
    label = f"{arch}/{backend}/{size[0]}x{size[1]}"
    try:
        det = build(arch, backend, size)
        det.detect(frames[0])
        rows[label] = det
        if arch in ultra and backend == "opencv":
            ref = build(arch, "ort", size).raw_outputs(frames[0])[0]
            diffs[label] = float(np.abs(det.raw_outputs(frames[0])[0] - ref).max())
    except Exception as e:  # a backend that cannot load the file is a result too
        errors[label] = f"{type(e).__name__}: {str(e).splitlines()[0][:300]}"
        print(f"{label}: {errors[label]}", file=sys.stderr)

samples: dict[str, list[float]] = {k: [] for k in rows}
for r in range(args.rounds):
    for label, det in rows.items():
        it = itertools.cycle(frames)
        res = time_callable(lambda d=det, i=it: d.detect(next(i)), warmup=3, min_runs=10, min_time_s=args.min_time)
        samples[label] += res.samples_ms
    print(f"round {r + 1}/{args.rounds}", file=sys.stderr)
results = {k: {"n": len(v), "p50_ms": TimingResult(samples_ms=v).p50_ms, "p90_ms": TimingResult(samples_ms=v).p90_ms,
               "mean_ms": float(np.mean(v))} for k, v in samples.items()}
results["errors"] = errors
results["max_abs_diff_vs_ort"] = diffs
print(json.dumps(result_record("ultralytics-latency", results, config=vars(args)), indent=2, default=str))
