"""Why a replay disagrees with its recording: each disagreeing decision's voters, one line each.

    python tools/replay_disagreements.py MODEL.pt RECORDING.npz

Feeds every decision of an episode recording (``ldvrl-bench dataset episodes``) to MODEL, from the recording's uint8
depth codes exactly as ``ldvrl-run --source RECORDING`` does, and prints each decision where the model's action
differs from the recorded one (taken on float depth when it was recorded), with each voter's first two actions and
their margin: a single network (the shipped ``weights/dqn-depth-stack.pt``) is one voter; a Q-ensemble (e.g.
``weights/dqn-ensemble.pt``) has one per member, and a mirrored ensemble the mirror twins too: a voter whose margin is a
near-tie is one the codes' 0.04 m depth error can flip, and under the vote rules one voter's flip can move the
ensemble's action however large its output margin (docs/runtime.md). Prints a JSON object: the decision count, and per
disagreement the recorded and replayed actions and the voters."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ldvrl_bench.agents.dqn import DQNAgent
from ldvrl_bench.agents.networks import QEnsemble
from ldvrl_bench.runs.model_files import load_model
from ldvrl_runtime.actions import ACTION_NAMES
from ldvrl_runtime.frames import codes_to_input, normalize_bbox
from ldvrl_runtime.io.recording import read_recording


def disagreements(model: Path, recording: Path) -> dict[str, Any]:
    agent, _ = load_model(model)
    if not isinstance(agent, DQNAgent):
        raise ValueError(f"{model} holds a {type(agent).__name__}; only a DQN's voters can be listed")
    q = agent.q.eval()
    rec = read_recording(recording)
    if rec.spec != agent.spec:
        raise ValueError(f"{recording} has frames {rec.spec}, {model} reads {agent.spec}")
    data, spec = rec.arrays, rec.spec
    frames = torch.from_numpy(np.stack([codes_to_input(c, spec) for c in data["depth_codes"]]).astype(np.float32))
    bbox = torch.from_numpy(np.stack([normalize_bbox(b) for b in data["boxes"]]).astype(np.float32))
    with torch.no_grad():
        actions = q(frames, bbox).argmax(dim=1).numpy()
        per_voter = q.voter_q(frames, bbox).numpy() if isinstance(q, QEnsemble) else q(frames, bbox).numpy()[None]
    recorded = np.asarray(data["actions"])
    rows = []
    for i in np.flatnonzero(actions != recorded):
        rows.append({"decision": int(i), "recorded": ACTION_NAMES[int(recorded[i])],
                     "replayed": ACTION_NAMES[int(actions[i])],
                     "voters": [_ranked(v[i]) for v in per_voter]})
    return {"model": str(model), "recording": str(recording), "decisions": int(len(recorded)),
            "disagreements": rows}


def _ranked(qv: np.ndarray) -> dict[str, Any]:
    first, second = np.argsort(qv)[::-1][:2]
    return {"first": ACTION_NAMES[int(first)], "second": ACTION_NAMES[int(second)],
            "margin": round(float(qv[first] - qv[second]), 4)}


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print("usage: python tools/replay_disagreements.py MODEL.pt RECORDING.npz", file=sys.stderr)
        return 2
    try:
        print(json.dumps(disagreements(Path(argv[0]), Path(argv[1])), indent=1))
    except (ValueError, OSError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    torch.set_num_threads(1)
    raise SystemExit(main(sys.argv[1:]))
