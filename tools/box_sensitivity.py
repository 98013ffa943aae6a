"""How much the shipped DQN reads the box: its greedy action with the true box vs with other boxes, same frames.

Flies the DQN with the env's own (segmentation) boxes on the test seeds and, at every decision, asks it again
with the box replaced: no box (NO_BOX), the box shifted 16 px sideways, and the RGB YOLOv4-tiny's box on the
same frame (the shipped trained one; with --yolo-seed the seeded untrained one). Prints, as JSON, the fraction
of decisions whose action is unchanged.

    python tools/box_sensitivity.py --episodes 10 > docs/results/detect-closed-loop/box_sensitivity.json
"""
import argparse
import json

import numpy as np

from ldvrl_bench.evaluation.evaluate import model_source
from ldvrl_bench.sim import TrackingEnv
from ldvrl_bench.sim.episodes import run_episode
from ldvrl_runtime.detectors import DetectorOptions, build_detector, detection_to_box
from ldvrl_runtime.detectors.registry import model_summary
from ldvrl_runtime.fileio import json_default
from ldvrl_runtime.frames import NO_BOX
from ldvrl_runtime.paths import shipped_file
from ldvrl_runtime.provenance import result_record
from ldvrl_runtime.seeds import eval_env_seeds

ap = argparse.ArgumentParser()
ap.add_argument("--model", default=str(shipped_file("dqn-depth-stack.pt")), help="default: the shipped DQN")
ap.add_argument("--seeds", default="200")
ap.add_argument("--episodes", type=int, default=10)
ap.add_argument("--yolo-seed", type=int, default=None, help="seeded untrained YOLO; default: the shipped trained one")
args = ap.parse_args()

trained_env, policy = model_source(args.model)
tracking = trained_env.unwrapped
assert isinstance(tracking, TrackingEnv), "the model must fly the tracking env"
cfg = tracking.config  # the env the model was trained in
trained_env.close()
env = TrackingEnv(config=cfg, obs_mode="depth+rgb")  # the YOLO reads RGB; the policy only depth and the box
yolo_options = DetectorOptions(input_kind="rgb", seed=args.yolo_seed)
yolo = build_detector("yolov4-tiny", yolo_options)
same = {"no_box": 0, "shift_16px": 0, "yolo_box": 0}
n = 0


def probe(obs):
    global n
    a = policy(obs)
    box = obs["bounding_box"]
    variants = {"no_box": NO_BOX.copy(),
                "shift_16px": np.clip(box + np.array([16, 0, 16, 0], np.float32), 0, cfg.frame_width),
                "yolo_box": detection_to_box(yolo.detect(obs["rgb_frames"][-1]))}
    for k, b in variants.items():
        same[k] += int(policy({**obs, "bounding_box": b}) == a)
    n += 1
    return a


for s in eval_env_seeds([int(x) for x in args.seeds.split(",")], args.episodes):
    policy.reset()
    run_episode(env, probe, s)
config = {"model": args.model, "seeds": args.seeds, "episodes": args.episodes, "yolo_seed": args.yolo_seed}
results = {"decisions": n, "yolo": model_summary("yolov4-tiny", yolo_options),
           "same_action_fraction": {k: v / n for k, v in same.items()}}
print(json.dumps(result_record("box-sensitivity", results, config=config, seed=int(args.seeds.split(",")[0])),
                 indent=2, default=json_default))
