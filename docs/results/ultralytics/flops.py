"""Parameters and conv FLOPs (2 x multiply-adds, ``ldvrl_bench.bench.floor.count_flops``) of the two detectors.

The same counter for both (forward hooks on every Conv2d; batch norm folded for YOLO11n as in its export):
YOLOv4-tiny from the shipped trained cfg (main venv), YOLO11n from an Ultralytics checkpoint (its venv).

    python flops.py --arch yolov4-tiny                                   # main venv
    ~/venv-ultra/bin/python flops.py --arch yolo11n --pt RUN/ultralytics/weights/best.pt
"""
import argparse
import json

import torch

from ldvrl_bench.bench.floor import count_flops

ap = argparse.ArgumentParser()
ap.add_argument("--arch", choices=("yolov4-tiny", "yolo11n", "yolov8n"), required=True)
ap.add_argument("--pt", help="the Ultralytics checkpoint (read by Ultralytics itself)")
args = ap.parse_args()

if args.arch == "yolov4-tiny":
    from ldvrl_bench.yolo.model import DarknetYolo
    from ldvrl_runtime.detectors.darknet_cfg import DarknetCfg
    from ldvrl_runtime.paths import shipped_file

    net = DarknetYolo(DarknetCfg.from_file(shipped_file("yolov4-tiny-target-rgb.cfg"))).eval()
else:
    from ldvrl_bench.yolo.ultralytics_train import import_ultralytics

    net = import_ultralytics().YOLO(args.pt).model.float().fuse().eval()
out = {"arch": args.arch, "params": sum(p.numel() for p in net.parameters())}
for w, h in ((128, 96), (416, 416)):
    out[f"gflops_{w}x{h}"] = count_flops(net, torch.zeros(1, 3, h, w))["total"] / 1e9
print(json.dumps(out))
