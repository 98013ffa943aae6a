"""`ldvrl-bench detector train|eval|ship|darknet`: our YOLO detectors, from a detection dataset to a shipped file."""

from __future__ import annotations

import typer

from ldvrl_bench.cli.detector_eval import eval_detector
from ldvrl_bench.cli.detector_train import darknet_detector, ship_detector, train_detector

detector_app = typer.Typer(no_args_is_help=True, help="YOLO detectors: train on a detection dataset, evaluate "
                                                      "(COCO mAP), ship, convert to darknet .weights.")
detector_app.command("train")(train_detector)
detector_app.command("eval")(eval_detector)
detector_app.command("ship")(ship_detector)
detector_app.command("darknet")(darknet_detector)
