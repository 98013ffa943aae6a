"""Policy distillation (DAgger): one Q-network-shaped student learns to act as a teacher model acts, in the
states the student itself visits (``ldvrl-bench agent distill``; a study's ``recipe = "distill"``).

Why: the Q-ensemble (``weights/dqn-ensemble.pt``, the shipped tracker until its distilled network replaced it)
is three networks voting on the frames and on their mirror image under a cautious rule
(:class:`ldvrl_bench.agents.networks.QEnsemble`): six forward passes per decision. Its policy is what
generalises; its cost is not the paper's one small network. Distillation keeps the policy and drops the cost:
the student has the members' architecture (the paper's frame-stack network) and is trained by supervised
learning on the teacher's actions, which needs no reward, no replay and no exploration schedule.

The recipe, read top to bottom in :func:`distill`:

1. **Round 0**: the teacher flies ``episodes_per_round`` episodes of its own training distribution (its
   recorded env config and sensor wrappers: new worlds, both paths, jittered speeds, stereo-depth noise, box
   noise, dropped frames), plus ``extra_conditions`` (suite conditions whose changes are applied on top, for
   a share ``extra_fraction`` of the episodes). Every state is kept with the teacher's action, corrected by the
   hold rule when ``hold_distance_m`` is set (:func:`hold_label`: no MoveForward into a near target) and the
   climb rule when ``climb_depth_m`` is set (:func:`climb_label`: MoveUp when something is near ahead).
2. **Round k >= 1** (DAgger, Ross et al. 2011): each step the teacher acts with probability
   ``teacher_mix ** k``, else the student; the teacher labels every state either way. So the data comes to
   cover the states the *student's* mistakes lead to, which behaviour cloning alone never sees.
3. After each round the student is trained for ``epochs`` passes over everything gathered so far: cross-entropy
   on the teacher's action (a Hover label weighing ``hover_weight``), each sample flipped left-right with
   probability 1/2 (``mirror_augment``: frames
   flipped, box mirrored, action through :data:`ldvrl_runtime.actions.MIRRORED_ACTION`). The teacher votes on
   both mirror images, so its policy is exactly symmetric and the flipped label is its label: the mirror twins
   of the ensemble become data instead of inference.

The student starts from a teacher member's weights (``init = "member"``: member ``seed % members``), or from a
seeded fresh network (``init = "fresh"``). Its outputs are action scores (logits of the teacher's action),
not Q-values: everything downstream acts on their argmax (the runtime, evaluation, the export), as it does
for the ensemble's vote score.

Outputs in the run folder: ``model.pt`` (a plain single-network DQN model file: the teacher's run, env and frame
configs, one network, ``derived_from`` naming the teacher and its sha256), ``rounds.jsonl`` (per round: states,
the student's agreement with the labels on the states it flew, its rollouts' success, the labels the hold and
climb rules changed, the training loss and wall time), ``distill.json`` (the config), and ``data/round-K.npz`` +
``checkpoints/round-K.pt``: a killed run resumes after its last finished round, exactly (each round's env seeds
and sampling come from ``(seed, round)``).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from ldvrl_bench.agents.baselines import obstacle_ahead
from ldvrl_bench.agents.common import seed_everything, set_torch_threads, to_tensor_frames
from ldvrl_bench.agents.networks import QEnsemble, QNetwork, mirror_boxes
from ldvrl_bench.evaluation.suite import CONDITIONS
from ldvrl_bench.runs.config import RunConfig, apply_env_overrides, parse_assignments
from ldvrl_bench.runs.model_files import load_model, load_torch_file, save_torch_file
from ldvrl_bench.sim.envs import make_env
from ldvrl_bench.sim.wrappers import wrap
from ldvrl_runtime.actions import MIRRORED_ACTION, Action
from ldvrl_runtime.configs import check_value
from ldvrl_runtime.detectors.model_files import sha256_file
from ldvrl_runtime.fileio import atomic_open, write_json_atomic
from ldvrl_runtime.frames import FrameSpec, codes_to_input, normalize_bbox, obs_to_codes
from ldvrl_runtime.paths import checkout_root, portable_path
from ldvrl_runtime.progress import JobProgress
from ldvrl_runtime.seeds import train_env_seed

#: Where the collection episodes' env seeds start (``train_env_seed(seed, EPISODE_OFFSET + n)``): even seeds,
#: so never an evaluation episode, and past any RL run's own training episodes of the same seed.
EPISODE_OFFSET = 100_000
INITS = ("member", "fresh")


@dataclass(frozen=True)
class DistillConfig:
    """One distillation run (``--set FIELD=VALUE`` / a study's ``distill_set``, type-checked per field)."""

    teacher: str = "weights/dqn-ensemble.pt"
    """the model file whose greedy actions are learned (the ensemble, ``weights/dqn-ensemble.pt``, by default;
    relative paths are tried as given, then against the checkout)"""
    seed: int = 0
    """seeds the student's initialisation (``fresh``), its member (``member``), the episodes and the sampling"""
    init: str = "member"
    """"member": start from the teacher's member ``seed % members`` (a trained network of the same shape, so
    far fewer labels are needed); "fresh": a seeded new network"""
    rounds: int = 6
    """DAgger rounds after round 0 (the teacher's own flights)"""
    episodes_per_round: int = 40
    """episodes flown (and labelled) per round"""
    teacher_mix: float = 0.5
    """round k's per-step probability that the teacher acts is ``teacher_mix ** k`` (round 0: always)"""
    epochs: int = 3
    """passes over all the data gathered so far, after each round"""
    batch_size: int = 64
    """states per gradient step"""
    learning_rate: float = 1e-4
    """Adam's step size (a warm start needs a small one; the members were trained at 2.5e-4)"""
    mirror_augment: bool = True
    """flip each sample left-right with probability 1/2 (exact: the teacher is mirror-symmetric)"""
    hover_weight: float = 1.0
    """the weight of a Hover label in the cross-entropy (the others weigh 1). The cautious teacher hovers wherever
    any of its voters ranks Hover first, a rule one network reproduces least well: unweighted, a student
    under-hovers (it misses many of the teacher's Hovers on held-out states), and under-hovering behind a slow
    target closes in and loses it. A weight above 1 moves the student's boundary toward Hover, the cautious
    preference built into the training targets instead of a vote"""
    hold_distance_m: float = 0.0
    """a teacher's MoveForward label becomes Hover while the target is nearer than this (metres on the ground, the
    env's ``target_distance_m``; 0: off): the hold rule, a correction of the teacher instead of a copy. Behind a
    slow target the teacher (and every student of it) flies on into the last 3 m, the target passes under the
    camera and is lost; the servo, which holds once the box is tall, never loses it
    (docs/experiments/lightweight.md). The labels use the simulator's distance; the student sees only the frames
    and the box, whose depth shows how near the target is"""
    climb_depth_m: float = 0.0
    """the climb rule: any label becomes MoveUp while something other than the target is nearer than this in the
    central window of the newest depth frame (:func:`ldvrl_bench.agents.baselines.obstacle_ahead`, the servo's
    obstacle test, which the servo runs at 2.5 m; 0: off). The teacher never trained with beams across the path,
    so its labels there are no guide; the servo, which climbs, scores as the teacher does on beams and obstacles
    near the path. The rule reads only the observation, so the student can learn it exactly (the window is one
    column off the frame's centre, so a mirrored sample's label can differ at that column)"""
    extra_conditions: tuple[str, ...] = ()
    """suite conditions (``ldvrl_bench.evaluation.suite.CONDITIONS``) whose env changes and wrappers are put on
    top of the teacher's training world for ``extra_fraction`` of the episodes, each condition equally often
    (e.g. "on-path", "speed-2.5": beams and faster targets no member trained on)"""
    extra_fraction: float = 0.0
    """the share of each round's episodes flown under ``extra_conditions`` (0: none)"""
    threads: int = 1
    """torch threads (1 on a shared 2-core machine)"""

    def __post_init__(self) -> None:
        def bad(name: str, valid: str) -> ValueError:
            return ValueError(f"distill {name}={getattr(self, name)!r} is invalid: {valid}")

        if self.init not in INITS:
            raise bad("init", f"choose one of {list(INITS)}")
        for name, low in (("rounds", 0), ("episodes_per_round", 1), ("epochs", 1), ("batch_size", 1),
                          ("threads", 1), ("seed", 0)):
            if getattr(self, name) < low:
                raise bad(name, f"must be an integer >= {low}")
        if not 0.0 <= self.teacher_mix <= 1.0:
            raise bad("teacher_mix", "must be in [0, 1]")
        if not 0.0 <= self.extra_fraction <= 1.0:
            raise bad("extra_fraction", "must be in [0, 1]")
        if not self.learning_rate > 0:
            raise bad("learning_rate", "must be > 0")
        if not self.hover_weight > 0:
            raise bad("hover_weight", "must be > 0")
        if not 0.0 <= self.hold_distance_m < float("inf"):
            raise bad("hold_distance_m", "must be a distance in metres >= 0 (0: no hold rule)")
        if not 0.0 <= self.climb_depth_m < float("inf"):
            raise bad("climb_depth_m", "must be a distance in metres >= 0 (0: no climb rule)")
        unknown = [c for c in self.extra_conditions if c not in CONDITIONS]
        if unknown:
            raise bad("extra_conditions", f"{unknown} are not suite conditions: choose from {list(CONDITIONS)}")
        if self.extra_fraction > 0 and not self.extra_conditions:
            raise bad("extra_fraction", "needs extra_conditions to fly (none given)")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def distill_config(overrides: list[str] | tuple[str, ...] = (), **values: Any) -> DistillConfig:
    """THE merge of a distillation's settings: defaults, then ``values`` (keyword fields), then ``overrides``
    (``["rounds=4", "extra_conditions=[\\"on-path\\"]"]``), each type-checked against its field (an unknown field
    or a bad value is one ValueError naming it and what is valid)."""
    merged: dict[str, Any] = dict(values)
    merged.update(parse_assignments(list(overrides), "--set"))
    names = {f.name for f in fields(DistillConfig)}
    checked = {}
    for key, value in merged.items():
        if key not in names:
            raise ValueError(f"distill: unknown setting {key!r}; valid settings: {sorted(names)}")
        checked[key] = check_value(DistillConfig, key, value)
    return DistillConfig(**checked)


def resolve_teacher(path: str) -> Path:
    """The teacher's model file: as given, else relative to the checkout (``weights/NAME.pt``)."""
    p = Path(path)
    if not p.is_file() and not p.is_absolute() and checkout_root() is not None:
        p = checkout_root() / p  # type: ignore[operator]
    if not p.is_file():
        raise ValueError(f"distill teacher {path} does not exist (give a DQN model file, e.g. "
                         f"weights/dqn-ensemble.pt)")
    return p


class _Teacher:
    """The teacher's greedy action on a batch of normalised inputs."""

    def __init__(self, q: nn.Module, channels_last: bool) -> None:
        self.q, self.channels_last = q.eval(), channels_last

    @torch.no_grad()
    def actions(self, frames: np.ndarray, boxes: np.ndarray) -> np.ndarray:
        out = self.q(to_tensor_frames(frames, self.channels_last), torch.from_numpy(boxes))
        return out.argmax(dim=1).numpy().astype(np.int64)


def _student_from(teacher_q: nn.Module, cfg: DistillConfig, spec: FrameSpec) -> QNetwork:
    """The student network: the members' architecture, warm-started from a member or freshly seeded."""
    members: list[QNetwork] = [m for m in teacher_q.members if isinstance(m, QNetwork)] \
        if isinstance(teacher_q, QEnsemble) else [teacher_q] if isinstance(teacher_q, QNetwork) else []
    if not members:
        raise ValueError(f"distill teacher holds a {type(teacher_q).__name__}: give a DQN's Q-network or Q-ensemble")
    first = members[0]
    student = QNetwork(spec, first.config, first.n_actions, dueling=first.dueling)
    if cfg.init == "member":
        student.load_state_dict(members[cfg.seed % len(members)].state_dict())
    return student


def _episode_settings(cfg: DistillConfig, round_k: int) -> list[str | None]:
    """Each episode's extra condition (None: the teacher's training world), in a seeded order."""
    n_extra = round(cfg.episodes_per_round * cfg.extra_fraction) if cfg.extra_conditions else 0
    extra = [cfg.extra_conditions[i % len(cfg.extra_conditions)] for i in range(n_extra)]
    order: list[str | None] = [*extra, *([None] * (cfg.episodes_per_round - n_extra))]
    rng = np.random.default_rng([cfg.seed, round_k, 1])
    return [order[i] for i in rng.permutation(len(order))]


_NO_DISTANCE = ("distill hold_distance_m needs an env that reports target_distance_m (the tracking env does; the toy "
                "task does not): set hold_distance_m=0")


def hold_label(label: int, distance_m: float | None, hold_distance_m: float) -> int:
    """THE hold rule: Hover instead of a MoveForward ``label`` while the target is nearer than ``hold_distance_m``
    (strictly); any other label, a farther target, or the rule off (0) keep ``label``.

    >>> [hold_label(int(Action.MOVE_FORWARD), d, 4.0) == int(Action.HOVER) for d in (3.99, 4.0)]
    [True, False]
    """
    if hold_distance_m <= 0 or label != int(Action.MOVE_FORWARD):
        return label
    if distance_m is None:
        raise ValueError(_NO_DISTANCE)
    return int(Action.HOVER) if distance_m < hold_distance_m else label


def climb_label(label: int, depth_m: np.ndarray, box: np.ndarray, climb_depth_m: float) -> int:
    """THE climb rule: MoveUp instead of ``label`` while something other than the target (pixel ``box``; a box
    with x2 <= x1 is none) is nearer than ``climb_depth_m`` in the central window of the depth frame ``depth_m``
    (H, W, metres: :func:`ldvrl_bench.agents.baselines.obstacle_ahead`); ``label`` otherwise, or with the rule off
    (0)."""
    if climb_depth_m <= 0:
        return label
    visible = box if float(box[2]) > float(box[0]) else None
    return int(Action.MOVE_UP) if obstacle_ahead(depth_m, visible, climb_depth_m) else label


def _round_path(out: Path, kind: str, k: int) -> Path:
    return out / ("data" if kind == "data" else "checkpoints") / f"round-{k:03d}.{'npz' if kind == 'data' else 'pt'}"


def _collect(cfg: DistillConfig, k: int, envs: dict[str | None, Any], spec: FrameSpec, teacher: _Teacher,
             student: QNetwork, progress: JobProgress | None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Round ``k``'s episodes: (arrays {codes, boxes, labels}, stats)."""
    rng = np.random.default_rng([cfg.seed, k, 0])
    beta = cfg.teacher_mix ** k
    codes, boxes, labels, student_acts, flown_by_student = [], [], [], [], []
    successes, held, climbs = [], 0, 0
    student.eval()
    for i, setting in enumerate(_episode_settings(cfg, k)):
        env = envs[setting]
        obs, info = env.reset(seed=train_env_seed(cfg.seed, EPISODE_OFFSET + k * cfg.episodes_per_round + i))
        if cfg.hold_distance_m > 0 and "target_distance_m" not in info:  # refused even if no MoveForward comes
            raise ValueError(_NO_DISTANCE)
        while True:
            c, box = obs_to_codes(obs, spec)
            frames = codes_to_input(c, spec)[None]
            nbox = normalize_bbox(box, spec.width, spec.height)[None].astype(np.float32)
            teacher_label = int(teacher.actions(frames, nbox)[0])
            climbed = climb_label(teacher_label, np.asarray(obs["depth_frames"])[-1], box, cfg.climb_depth_m) \
                if spec.input_kind == "depth" else teacher_label
            label = hold_label(climbed, info.get("target_distance_m"), cfg.hold_distance_m)
            held += label != climbed
            climbs += climbed != teacher_label
            with torch.no_grad():
                mine = int(student(to_tensor_frames(frames, teacher.channels_last), torch.from_numpy(nbox))
                           .argmax(dim=1)[0])
            teacher_acts = bool(rng.random() < beta)
            codes.append(c)
            boxes.append(box.astype(np.float32))
            labels.append(label)
            student_acts.append(mine)
            flown_by_student.append(not teacher_acts)
            obs, _r, term, trunc, info = env.step(label if teacher_acts else mine)
            if term or trunc:
                successes.append(bool(info.get("is_success", False)))
                break
        if progress is not None:
            progress.update(1)
    labels_a, mine_a, flown = np.array(labels), np.array(student_acts), np.array(flown_by_student)
    stats = {"round": k, "teacher_mix": beta, "episodes": len(successes), "states": len(labels),
             "success_rate": float(np.mean(successes)),
             "agreement": float(np.mean(labels_a == mine_a)),
             "agreement_on_student_steps": float(np.mean(labels_a[flown] == mine_a[flown])) if flown.any() else None,
             "student_steps": int(flown.sum()), "held": held, "climbs": climbs}
    return {"codes": np.stack(codes), "boxes": np.stack(boxes), "labels": labels_a.astype(np.int64)}, stats


def mirror_batch(frames: torch.Tensor, boxes: torch.Tensor, actions: torch.Tensor, flip: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The samples where ``flip`` (B,) is true mirrored left-right: frames (B, C, H, W) flipped, normalised boxes
    (B, 4) mirrored (:func:`ldvrl_bench.agents.networks.mirror_boxes`), actions through
    :data:`ldvrl_runtime.actions.MIRRORED_ACTION`; the others as they are. A mirror-symmetric teacher's action on
    a mirrored state is the mirrored action, so a flipped sample keeps a true label."""
    mirror = torch.tensor(MIRRORED_ACTION, dtype=torch.long)
    return (torch.where(flip[:, None, None, None], torch.flip(frames, dims=(3,)), frames),
            torch.where(flip[:, None], mirror_boxes(boxes), boxes),
            torch.where(flip, mirror[actions], actions))


def label_loss(cfg: DistillConfig, n_actions: int) -> nn.CrossEntropyLoss:
    """THE student's loss: cross-entropy on the teacher's action, a Hover label weighing ``cfg.hover_weight``
    (a batch's loss is its weighted mean, ``sum(w_i * l_i) / sum(w_i)``)."""
    weights = torch.ones(n_actions)
    weights[int(Action.HOVER)] = cfg.hover_weight
    return nn.CrossEntropyLoss(weight=weights)


def _train_round(cfg: DistillConfig, k: int, data: list[dict[str, np.ndarray]], spec: FrameSpec,
                 student: QNetwork, optimiser: torch.optim.Optimizer, channels_last: bool) -> dict[str, Any]:
    """``epochs`` passes over every round's data so far; the mean loss and accuracy of the last pass."""
    codes = np.concatenate([d["codes"] for d in data])
    boxes = np.concatenate([d["boxes"] for d in data])
    labels = np.concatenate([d["labels"] for d in data])
    rng = np.random.default_rng([cfg.seed, k, 2])
    torch.manual_seed(int(rng.integers(2**31)))
    loss_fn = label_loss(cfg, student.n_actions)
    student.train()
    last_loss, last_acc = [], []
    for epoch in range(cfg.epochs):
        order = rng.permutation(len(labels))
        for start in range(0, len(order), cfg.batch_size):
            idx = np.sort(order[start:start + cfg.batch_size])
            frames = torch.from_numpy(codes_to_input(codes[idx], spec))
            nbox = torch.from_numpy(np.stack([normalize_bbox(b, spec.width, spec.height) for b in boxes[idx]])
                                    .astype(np.float32))
            y = torch.from_numpy(labels[idx])
            if cfg.mirror_augment:
                frames, nbox, y = mirror_batch(frames, nbox, y, torch.from_numpy(rng.random(len(idx)) < 0.5))
            if channels_last:
                frames = frames.contiguous(memory_format=torch.channels_last)
            logits = student(frames, nbox)
            loss = loss_fn(logits, y)
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            if epoch == cfg.epochs - 1:
                last_loss.append(float(loss.detach()))
                last_acc.append(float((logits.argmax(dim=1) == y).float().mean()))
    student.eval()
    return {"states_trained": int(len(labels)), "loss": float(np.mean(last_loss)),
            "train_accuracy": float(np.mean(last_acc))}


def _save_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    with atomic_open(path, "wb") as fh:
        np.savez(fh, **arrays)  # type: ignore[arg-type]  # numpy's stub types the keywords as savez's own


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:  # plain arrays only: never a pickled object
        return {k: z[k] for k in z.files}


def distill(cfg: DistillConfig, out_dir: str | os.PathLike[str], *, resume: bool = False,
            progress: bool = True) -> dict[str, Any]:
    """Run (or, with ``resume``, continue) the distillation ``cfg`` into ``out_dir``; returns its summary.

    Raises:
        ValueError: the teacher is missing or no DQN model file, ``out_dir`` holds another run (or any run
            without ``resume``), or its config differs from the one the folder was started with.
    """
    out = Path(out_dir)
    teacher_path = resolve_teacher(cfg.teacher)
    agent, rec = load_model(teacher_path)
    if rec["algo"] != "dqn":
        raise ValueError(f"distill teacher {cfg.teacher} holds a {rec['algo']!r} agent: give a DQN model file")
    record = {"distill": cfg.to_dict(), "teacher_sha256": sha256_file(teacher_path)}
    cfg_file = out / "distill.json"
    if cfg_file.is_file():
        if not resume:
            raise ValueError(f"--out {out} already holds a distillation: resume it, or name a new folder")
        saved = json.loads(cfg_file.read_text(encoding="utf-8"))
        # a setting added since the folder was started, at its default, changes nothing that run did
        defaults = json.loads(json.dumps(DistillConfig().to_dict()))
        saved["distill"] = {**{k: v for k, v in defaults.items() if k not in saved.get("distill", {})},
                            **saved.get("distill", {})}
        if saved != json.loads(json.dumps(record)):
            raise ValueError(f"--out {out} holds a distillation of another config or teacher: name a new folder")
    elif out.exists() and any(out.iterdir()):
        raise ValueError(f"--out {out} exists and is not a distillation folder: name a new folder")
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(cfg_file, record)

    set_torch_threads(cfg.threads)
    seed_everything(cfg.seed)
    spec, rc = agent.spec, RunConfig.from_dict(rec["run_config"])
    channels_last = bool(rec["agent_config"].get("channels_last", False))
    teacher_q: nn.Module = agent.q  # type: ignore[attr-defined]  # a DQN agent (checked above)
    teacher = _Teacher(teacher_q, channels_last)
    student = _student_from(teacher_q, cfg, spec)
    if channels_last:
        student = student.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    optimiser = torch.optim.Adam(student.parameters(), lr=cfg.learning_rate)
    base_env = rec.get("env_config") or rc.env_kwargs
    envs: dict[str | None, Any] = {None: wrap(make_env(rc.env, base_env, rc.input_kind), rc.wrappers)}
    for name in cfg.extra_conditions:
        c = CONDITIONS[name]
        envs[name] = wrap(make_env(rc.env, apply_env_overrides(rc.env, base_env, c.env_overrides), rc.input_kind),
                          tuple(rc.wrappers) + tuple(c.wrappers))

    rounds_file = out / "rounds.jsonl"
    rows = [json.loads(line) for line in rounds_file.read_text(encoding="utf-8").splitlines()] \
        if rounds_file.is_file() else []
    done = 0
    while done <= cfg.rounds and _round_path(out, "ckpt", done).is_file() and done < len(rows):
        done += 1
    rows = rows[:done]
    if done:
        state = load_torch_file(_round_path(out, "ckpt", done - 1), "distillation checkpoint")
        student.load_state_dict(state["student"])
        optimiser.load_state_dict(state["optimiser"])
    data = [_load_npz(_round_path(out, "data", k)) for k in range(done)]
    bar = JobProgress("distill", (cfg.rounds + 1) * cfg.episodes_per_round, "episodes",
                      initial=done * cfg.episodes_per_round) if progress else None
    try:
        for k in range(done, cfg.rounds + 1):
            t0 = time.perf_counter()
            arrays, stats = _collect(cfg, k, envs, spec, teacher, student, bar)
            _save_npz(_round_path(out, "data", k), arrays)
            data.append(arrays)
            t1 = time.perf_counter()
            stats.update(_train_round(cfg, k, data, spec, student, optimiser, channels_last))
            stats.update(collect_s=t1 - t0, train_s=time.perf_counter() - t1)
            save_torch_file({"student": student.state_dict(), "optimiser": optimiser.state_dict()},
                            _round_path(out, "ckpt", k))
            rows.append(stats)
            with atomic_open(rounds_file, "w", encoding="utf-8") as fh:
                fh.write("".join(json.dumps(r) + "\n" for r in rows))
            if bar is not None:
                bar.note(f"round {k}: {stats['states']} states, student agrees {stats['agreement']:.3f}, "
                         f"rollouts {stats['success_rate']:.2f}, loss {stats['loss']:.3f}")
    finally:
        if bar is not None:
            bar.close()

    student_state = {k: v.contiguous() for k, v in student.state_dict().items()}
    model = dict(rec, agent_config={**rec["agent_config"], "ensemble_members": 1, "ensemble_rule": "mean",
                                    "ensemble_mirror": False, "mirror_symmetric": False},
                 policy={"q": student_state}, episode=(cfg.rounds + 1) * cfg.episodes_per_round,
                 derived_from={"model": portable_path(teacher_path), "sha256": record["teacher_sha256"],
                               "distill": cfg.to_dict(),
                               "change": "policy distillation (DAgger): one network trained on the teacher's "
                                         "greedy actions in the states it and the student flew; outputs are "
                                         "action scores (logits), not Q-values"})
    save_torch_file(model, out / "model.pt")
    load_model(out / "model.pt")  # the written file rebuilds
    collect_s, train_s = float(sum(r["collect_s"] for r in rows)), float(sum(r["train_s"] for r in rows))
    return {"model": str(out / "model.pt"), "sha256": sha256_file(out / "model.pt"), "rounds": rows,
            "states": int(sum(r["states"] for r in rows)),
            "time_s": {"collect_s": collect_s, "train_s": train_s, "wall_s": collect_s + train_s}}


__all__ = ["DistillConfig", "climb_label", "distill", "distill_config", "hold_label", "label_loss", "mirror_batch",
           "resolve_teacher"]
