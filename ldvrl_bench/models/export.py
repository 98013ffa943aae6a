"""The trained Q-network as an ONNX model the runtime can serve (``ldvrl-bench export``).

The exported file follows the contract in :mod:`ldvrl_runtime.policy`: inputs ``depth_frames`` (or
``rgb_frames``) float32 (batch, channels, H, W) and ``bounding_box`` float32 (batch, 4), already
normalised; output ``q_values`` float32 (batch, n_actions); a dynamic batch axis; metadata properties
under :data:`ldvrl_runtime.policy.METADATA_KEYS`, so that the model file alone says how to feed it.

Exporter: PyTorch's TorchScript-based exporter (``torch.onnx.export(..., dynamo=False)``). Why this
one (docs/deployment.md says more):

* it traces the very ``QNetwork`` that was trained, so the architecture has one definition (a graph
  built by hand with ``onnx.helper``, as the YOLO exporter does from a darknet cfg, would be a second
  definition of the Q-network to keep in step);
* it needs nothing beyond torch and onnx (the dynamo exporter, torch's default since 2.9, needs
  ``onnxscript``, which is not a dependency), and it emits plain ``Conv``/``Gemm``/``LSTM`` nodes that
  ONNX Runtime's CPU provider fuses well;
* it is deprecated upstream: the export is therefore checked, every time, against the torch network
  on recorded states (:func:`parity`), so a silent change in the exporter cannot ship a wrong model;
  moving to ``dynamo=True`` is one argument once ``onnxscript`` is a dependency.

Export checks itself: ONNX Runtime and torch Q-values on a few hundred states from real episodes
(:func:`recorded_states`: the model itself and the servo baseline flying the simulator) must agree
within ``tolerance`` and pick the same action; the figures go in the command's output and in the
model's sidecar (``<file>.manifest.json``, with the file's sha256, so that the runtime's
``verify_model_file`` checks it).
"""

from __future__ import annotations

import copy
import io
import json
import os
import tempfile
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ldvrl_bench.agents.baselines import make_policy
from ldvrl_bench.agents.networks import QEnsemble, QFunction, QNetwork
from ldvrl_bench.evaluation.evaluate import model_source
from ldvrl_bench.models.int8 import blockwise_int8
from ldvrl_bench.models.ship import shipped_evaluation
from ldvrl_bench.runs.model_files import load_model
from ldvrl_bench.sim.episodes import EpisodeStep, run_episode
from ldvrl_runtime.actions import ActionSpeeds
from ldvrl_runtime.detectors.model_files import DIR_MANIFEST_NAME, sha256_file, sidecar_path, update_dir_manifest
from ldvrl_runtime.fileio import write_bytes_atomic, write_json_atomic
from ldvrl_runtime.frames import FrameSpec, codes_to_input, normalize_bbox, obs_to_arrays
from ldvrl_runtime.io.recording import read_recording
from ldvrl_runtime.ort_session import open_session, session_options
from ldvrl_runtime.paths import portable_path
from ldvrl_runtime.policy import BBOX_INPUT, FRAMES_INPUT, MODEL_FORMAT, Q_OUTPUT
from ldvrl_runtime.provenance import result_record

#: ONNX opset of exported models (ONNX Runtime 1.16+ runs it; LSTM and Gemm are stable there).
OPSET = 17
#: Largest |Q_ort - Q_torch| an export may show on the check states.
DEFAULT_TOLERANCE = 1e-4
#: Check states collected by default (a few hundred steps of real episodes).
DEFAULT_CHECK_STATES = 300
#: Policies that fly the simulator while check states are collected, episode by episode in turn.
STATE_POLICIES = ("model", "servo")
#: Precisions an export can be written in: the exact fp32 graph, or its big fully connected layer as
#: blockwise int8 weights (``models/int8.blockwise_int8``; docs/deployment.md, quantisation).
PRECISIONS = ("fp32", "int8-blockwise-fc")
#: Action agreement with torch that a reduced-precision export needs (fp32 needs every action and 1e-4).
DEFAULT_MIN_AGREEMENT = 0.99
#: Command that regenerates the shipped ONNX model (quoted in errors and docs).
SHIP_COMMAND = "ldvrl-bench export --run weights/dqn-depth-stack.pt --out weights/dqn.onnx --force"


@dataclass
class LoadedQNetwork:
    """A trained Q-network and what its model file says about it.

    Attributes:
        net: the Q-network, fp32, contiguous memory format, eval mode, on the CPU.
        spec: the frames it reads.
        encoder: "stack" or "lstm".
        algo: the training algorithm ("dqn").
        speeds: the action speeds of the environment it was trained in.
        source: the ``.pt`` file it was loaded from.
        source_sha256: that file's sha256.
        record: the model file's saved record (configs, episode).
    """

    net: QFunction
    spec: FrameSpec
    encoder: str
    algo: str
    speeds: ActionSpeeds
    source: Path
    source_sha256: str
    record: dict[str, Any]

    @property
    def n_actions(self) -> int:
        return int(self.net.n_actions)


def resolve_model_file(run_or_pt: str | os.PathLike[str]) -> Path:
    """A run directory (its ``model.pt``) or a ``.pt`` model file -> the model file.

    Raises:
        ValueError: neither a run directory with a model.pt nor an existing .pt file.
    """
    p = Path(run_or_pt)
    if p.is_dir():
        model = p / "model.pt"
        if not model.is_file():
            raise ValueError(f"--run {p} is a directory without a model.pt (not a training run directory)")
        return model
    if not p.exists():
        raise ValueError(f"--run {p} does not exist (give a run directory or a .pt model file)")
    if p.suffix != ".pt":
        raise ValueError(f"--run {p} is not a .pt model file or a run directory")
    return p


def _speeds_from_record(rec: dict[str, Any]) -> ActionSpeeds:
    env_cfg = rec.get("env_config") or (rec.get("run_config") or {}).get("env_kwargs") or {}
    sp = env_cfg.get("speeds") if isinstance(env_cfg, dict) else None
    if sp is None:
        return ActionSpeeds()  # the env's default, which the run did not override
    return sp if isinstance(sp, ActionSpeeds) else ActionSpeeds(**sp)


def load_q_network(run_or_pt: str | os.PathLike[str]) -> LoadedQNetwork:
    """Load a trained DQN through the toolkit's model loader.

    Raises:
        ValueError: not a model file, or not a DQN (a DDPG actor has no Q-values to export).
    """
    path = resolve_model_file(run_or_pt)
    agent, rec = load_model(path)
    algo = str(rec.get("algo"))
    net = getattr(agent, "q", None)
    if algo != "dqn" or not isinstance(net, (QNetwork, QEnsemble)):
        raise ValueError(f"{path} holds a {algo!r} agent; export writes a DQN's Q-network (algo 'dqn')")
    # the stubs omit Module.to(memory_format=...); training may have made it channels_last
    net = copy.deepcopy(net).float().to(memory_format=torch.contiguous_format).eval()  # type: ignore[call-overload]
    return LoadedQNetwork(net=net, spec=net.spec, encoder=net.config.encoder, algo=algo,
                          speeds=_speeds_from_record(rec), source=path, source_sha256=sha256_file(path), record=rec)


def onnx_metadata(spec: FrameSpec, encoder: str, n_actions: int, speeds: ActionSpeeds, algo: str,
                  source_run: str, source_sha256: str) -> dict[str, str]:
    """The metadata properties of an exported policy (keys: ``ldvrl_runtime.policy.METADATA_KEYS``)."""
    return {
        "ldvrl.format": MODEL_FORMAT,
        "ldvrl.frame_spec": json.dumps(spec.to_dict(), sort_keys=True),
        "ldvrl.encoder": encoder,
        "ldvrl.n_actions": str(int(n_actions)),
        "ldvrl.action_speeds": json.dumps(asdict(speeds), sort_keys=True),
        "ldvrl.algo": algo,
        "ldvrl.source_run": source_run,
        "ldvrl.source_sha256": source_sha256,
    }


def export_onnx_bytes(net: QFunction, metadata: dict[str, str], opset: int = OPSET) -> bytes:
    """Trace ``net`` to an ONNX model (contract names, dynamic batch) with ``metadata`` attached."""
    import onnx

    spec = net.spec
    frames_name = FRAMES_INPUT[spec.input_kind]
    frames = torch.zeros(2, spec.channels, spec.height, spec.width)  # batch 2: nothing specialises on 1
    bbox = torch.full((2, 4), -1.0)
    buf = io.BytesIO()
    with warnings.catch_warnings():
        # the exporter's deprecation notice, and the LSTM's notes on variable-length batches (ours are fixed)
        warnings.simplefilter("ignore")
        torch.onnx.export(net, (frames, bbox), buf, dynamo=False, opset_version=opset,  # type: ignore[arg-type]
                          input_names=[frames_name, BBOX_INPUT], output_names=[Q_OUTPUT],
                          dynamic_axes={frames_name: {0: "batch"}, BBOX_INPUT: {0: "batch"}, Q_OUTPUT: {0: "batch"}})
    model = onnx.load_from_string(buf.getvalue())
    del model.metadata_props[:]
    for k, v in metadata.items():
        model.metadata_props.add(key=k, value=v)
    model.producer_name = "ldvrl-bench export"
    model.doc_string = "LDVRL DQN Q-network: normalised frames + bounding box -> Q-values (ldvrl_runtime.policy)"
    onnx.checker.check_model(model)
    return bytes(model.SerializeToString())


def ort_session(path: str | os.PathLike[str], threads: int = 1) -> Any:
    """The runtime's ONNX Runtime session on ``path`` (its serving settings: fixed threads, no spinning)."""
    return open_session(path, session_options(intra_op_threads=threads))


# --------------------------------------------------------------------------------------- check states


def recorded_states(run_or_pt: str | os.PathLike[str], n_states: int = DEFAULT_CHECK_STATES, seed: int = 0,
                    policies: tuple[str, ...] = STATE_POLICIES, max_episode_steps: int = 200,
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Normalised (frames, bbox) of ``n_states`` steps of real episodes.

    The model's own environment (its recorded config) is flown episode by episode through the
    toolkit's episode runner, in turn by each of ``policies`` ("model": the greedy Q-network;
    "servo": the hand-written baseline), from env seeds ``seed * 1000 + k``; every observation goes
    through THE preprocessing (:func:`ldvrl_runtime.frames.obs_to_arrays`), as in training and serving.

    Args:
        run_or_pt: the model (run directory or .pt file).
        n_states: states to collect.
        seed: selects the episodes (different seeds give disjoint episode sets, for held-out checks).
        policies: who flies, in turn.
        max_episode_steps: cut an episode after this many steps (so that every policy contributes).

    Returns:
        frames float32 (n_states, channels, H, W) and bbox float32 (n_states, 4).
    """
    if n_states < 1:
        raise ValueError(f"n_states must be >= 1, got {n_states}")
    for p in policies:
        if p not in STATE_POLICIES:
            raise ValueError(f"state policy must be one of {STATE_POLICIES}, got {p!r}")
    path = resolve_model_file(run_or_pt)
    env, model_policy = model_source(path)
    spec = load_q_network(path).spec
    frames: list[np.ndarray] = []
    boxes: list[np.ndarray] = []

    def keep(obs: dict[str, np.ndarray]) -> bool:
        f, b = obs_to_arrays(obs, spec)
        frames.append(f)
        boxes.append(b)
        return len(frames) >= n_states

    try:
        k = 0
        while len(frames) < n_states:
            who = policies[k % len(policies)]
            pol = model_policy if who == "model" else make_policy(who, seed=seed, env=env)
            pol.reset(seed)

            def on_step(step: EpisodeStep) -> bool:
                return keep(step.obs) or step.t >= max_episode_steps

            run_episode(env, pol, seed * 1000 + k, on_reset=keep, on_step=on_step)
            k += 1
    finally:
        env.close()
    return np.stack(frames[:n_states]).astype(np.float32), np.stack(boxes[:n_states]).astype(np.float32)


def states_from_recording(path: str | os.PathLike[str], spec: FrameSpec) -> tuple[np.ndarray, np.ndarray]:
    """Normalised (frames, bbox) of every decision in a recording (``ldvrl-bench dataset episodes``).

    The recording's depth is the runtime's uint8 codes, so these inputs are exactly what the replay
    (``ldvrl-run --source FILE``) feeds the policy.

    Raises:
        ValueError: not a readable recording, or its frames differ from the model's ``spec``.
    """
    rec = read_recording(path)
    if rec.spec != spec:
        raise ValueError(f"recording {path} has frames {rec.spec.to_dict()}, the model reads {spec.to_dict()}")
    if spec.input_kind != "depth":
        raise ValueError(f"recordings hold depth frames; the model reads {spec.input_kind!r}")
    frames = codes_to_input(rec.arrays["depth_codes"], spec).astype(np.float32)
    return frames, normalize_bbox(rec.arrays["boxes"], spec.width, spec.height)


# ---------------------------------------------------------------------------------------------- parity


def torch_q_values(net: QFunction, frames: np.ndarray, bbox: np.ndarray, batch: int = 64) -> np.ndarray:
    """fp32 torch Q-values of a batch of normalised states."""
    out = []
    with torch.no_grad():
        for i in range(0, len(frames), batch):
            out.append(net(torch.from_numpy(frames[i:i + batch]), torch.from_numpy(bbox[i:i + batch])).numpy())
    return np.concatenate(out).astype(np.float32)


def ort_q_values(session: Any, frames: np.ndarray, bbox: np.ndarray, batch: int = 64) -> np.ndarray:
    """Q-values of a batch of normalised states from an ORT session on an exported policy."""
    names = [i.name for i in session.get_inputs()]
    frames_name = next(n for n in names if n in FRAMES_INPUT.values())
    out = []
    for i in range(0, len(frames), batch):
        out.append(session.run([Q_OUTPUT], {frames_name: frames[i:i + batch], BBOX_INPUT: bbox[i:i + batch]})[0])
    return np.concatenate(out).astype(np.float32)


def action_agreement(q_ref: np.ndarray, q_other: np.ndarray, tie_tolerance: float = 0.0) -> dict[str, Any]:
    """How often ``q_other`` picks the action ``q_ref`` picks.

    States whose best two reference Q-values are within ``tie_tolerance`` are "ties": either action is
    as good, so they are counted apart and do not count as disagreements.
    """
    if q_ref.shape != q_other.shape or q_ref.ndim != 2:
        raise ValueError(f"Q-value arrays must have the same (n, n_actions) shape, got {q_ref.shape}, {q_other.shape}")
    a_ref, a_other = q_ref.argmax(1), q_other.argmax(1)
    top2 = np.sort(q_ref, axis=1)[:, -2:]
    tie = (top2[:, 1] - top2[:, 0]) <= tie_tolerance
    same = a_ref == a_other
    n = len(q_ref)
    return {"n_states": int(n), "argmax_agreement": float(same.mean()), "argmax_disagreements": int((~same).sum()),
            "near_ties": int(tie.sum()), "disagreements_outside_ties": int((~same & ~tie).sum())}


def parity(session: Any, net: QFunction, frames: np.ndarray, bbox: np.ndarray,
           tolerance: float = DEFAULT_TOLERANCE) -> dict[str, Any]:
    """ORT vs torch on the same states: max |dQ| and argmax agreement; ``ok`` when both pass."""
    q_t = torch_q_values(net, frames, bbox)
    q_o = ort_q_values(session, frames, bbox)
    res = action_agreement(q_t, q_o, tie_tolerance=tolerance)
    res["max_abs_dq"] = float(np.max(np.abs(q_t - q_o)))
    res["q_abs_max"] = float(np.max(np.abs(q_t)))
    res["tolerance"] = tolerance
    res["ok"] = bool(res["max_abs_dq"] <= tolerance and res["disagreements_outside_ties"] == 0)
    return res


# ---------------------------------------------------------------------------------------------- export


def export_model(run_or_pt: str | os.PathLike[str], out: str | os.PathLike[str], *, force: bool = False,
                 n_states: int = DEFAULT_CHECK_STATES, seed: int = 0, tolerance: float = DEFAULT_TOLERANCE,
                 states: tuple[np.ndarray, np.ndarray] | None = None,
                 states_from: str | os.PathLike[str] | None = None, precision: str = "fp32",
                 min_agreement: float = DEFAULT_MIN_AGREEMENT) -> dict[str, Any]:
    """Export a trained DQN to ``out`` (ONNX), check it, write it and its sidecar atomically.

    Args:
        run_or_pt: run directory or ``.pt`` model file.
        out: the ``.onnx`` file to write.
        force: replace an existing ``out``.
        n_states: check states to collect from real episodes (ignored when ``states`` is given).
        seed: selects the check episodes.
        tolerance: the largest |dQ| accepted.
        states: check states to use instead of collecting them (normalised frames, bbox).
        states_from: a recording (``ldvrl-bench dataset episodes``) whose decisions are the check states.
        precision: one of :data:`PRECISIONS`. A reduced precision is checked by action agreement with torch
            (at least ``min_agreement``) instead of ``tolerance``; its max |dQ| is reported all the same.
        min_agreement: the agreement a reduced-precision export needs.

    Returns:
        The report (also the sidecar's ``results``): paths, sha256s, parity figures.

    Raises:
        ValueError: bad arguments, an existing ``out`` without ``force``, not a DQN model file.
        RuntimeError: the exported model disagrees with torch (nothing is written).
    """
    dst = Path(out)
    if dst.suffix != ".onnx":
        raise ValueError(f"--out {dst} must end in .onnx")
    if dst.is_dir():
        raise ValueError(f"--out {dst} is a directory; give the .onnx file to write")
    if dst.exists() and not force:
        raise ValueError(f"--out {dst} exists; pass --force to replace it")
    if not tolerance > 0:
        raise ValueError(f"tolerance must be > 0, got {tolerance}")
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if not 0.0 < min_agreement <= 1.0:
        raise ValueError(f"min_agreement must be in (0, 1], got {min_agreement}")
    loaded = load_q_network(run_or_pt)
    meta = onnx_metadata(loaded.spec, loaded.encoder, loaded.n_actions, loaded.speeds, loaded.algo,
                         portable_path(run_or_pt), loaded.source_sha256)
    data = export_onnx_bytes(loaded.net, meta)
    given = "given by the caller" if states is not None else None
    if states is None and states_from is not None:
        states = states_from_recording(states_from, loaded.spec)
        given = f"{len(states[0])} decisions of the recording {states_from}"
    if states is None:
        states = recorded_states(loaded.source, n_states=n_states, seed=seed)
    frames, bbox = states
    with tempfile.TemporaryDirectory(prefix="ldvrl-export-") as tmp:  # check the bytes before they land
        candidate = Path(tmp) / dst.name
        candidate.write_bytes(data)
        if precision != "fp32":

            fp32 = Path(tmp) / f"fp32-{dst.name}"
            candidate.rename(fp32)
            if blockwise_int8(fp32, candidate) == 0:
                raise ValueError(f"{loaded.source} has no fully connected layer large enough for {precision}")
            data = candidate.read_bytes()
        check = parity(ort_session(candidate), loaded.net, frames, bbox, tolerance)
    check["states"] = given or (f"{len(frames)} steps of real episodes (the model and the servo flying its env, "
                                f"seed {seed})")
    if precision != "fp32":
        check["min_agreement"] = min_agreement
        check["ok"] = bool(check["argmax_agreement"] >= min_agreement)
        if not check["ok"]:
            raise RuntimeError(f"{precision} export agrees with torch on {100 * check['argmax_agreement']:.2f}% of "
                               f"{check['n_states']} states (needs {100 * min_agreement:.2f}%); nothing written")
    elif not check["ok"]:
        raise RuntimeError(f"exported model disagrees with torch: max |dQ| {check['max_abs_dq']:.2e} "
                           f"(tolerance {tolerance:g}), {check['disagreements_outside_ties']} action(s) differ "
                           f"on {check['n_states']} states; nothing written")
    dst.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(dst, data)
    digest = sha256_file(dst)
    results = {"onnx": str(dst), "sha256": digest, "bytes": dst.stat().st_size, "source": str(loaded.source),
               "source_sha256": loaded.source_sha256, "opset": OPSET, "exporter": "torch.onnx.export(dynamo=False)",
               "precision": precision, "metadata": meta, "parity": check}
    evaluation = shipped_evaluation(Path(loaded.source), loaded.source_sha256)
    if evaluation is not None:  # what the source model was measured to do (its ship-agent sidecar)
        results["evaluation"] = evaluation
    side = sidecar_path(dst)
    record = result_record("export-onnx", results, config={"run": portable_path(run_or_pt), "tolerance": tolerance,
                                                            "precision": precision, "min_agreement": min_agreement,
                                                            "n_states": len(frames),
                                                            "states_from": None if states_from is None
                                                            else str(states_from)}, seed=seed)
    write_json_atomic(side, {"sha256": digest, "bytes": results["bytes"], "trained": True, **record})
    if (dst.parent / DIR_MANIFEST_NAME).is_file():  # a manifest beside the model must list its new sha256
        update_dir_manifest(dst.parent, [dst.name, side.name])
        results["manifest"] = str(dst.parent / DIR_MANIFEST_NAME)
    results["sidecar"] = str(side)
    return results
