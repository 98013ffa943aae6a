"""Networks of the LDVRL agents (paper 4.3, Figs. 6-7) and of the Fig. 12 model-size comparison.

The state representation (Fig. 7) is a 128-d vector computed from the frames by an *encoder*,
concatenated with the 4 normalised bounding-box coordinates. Two interchangeable encoders:

* :class:`FrameStackEncoder` (the paper's choice): the ``n_frames`` frames as input channels of one CNN
  (16@5x5/4, 32@3x3/2, 64@3x3/1), then three fully connected layers down to 128.
* :class:`LSTMEncoder` (the "conventional" sequence model the paper replaces): the same CNN applied to
  each frame separately, fully connected layers, then an LSTM over the frames; its last hidden state
  (128) is the state vector.

Heads on top of ``concat(state, bbox)``:

* :class:`QNetwork` (DQN): 8 Q-values; with ``dueling=True`` (a DQN option, off in both presets) a
  value stream V(s) and an advantage stream A(s, a), Q = V + A - mean_a A (Wang et al. 2016); with
  ``mirror_symmetric=True`` (a DQN option, off in both presets) Q(s, a) averaged with Q(mirror(s),
  mirror(a)), so the policy flies a left-right mirrored world exactly as its mirror image.
* :class:`DeterministicActor` (DDPG/TD3): 8 action scores in [-1, 1] (tanh); the executed action is
  their argmax.
* :class:`Critic` (DDPG/TD3/SAC): Q(s, a) for an 8-d action vector.
* :class:`GaussianActor` (SAC): mean and log-std of an 8-d Gaussian (squashed by tanh).

Inputs are the *normalised* tensors of :mod:`ldvrl_runtime.frames`: frames (B, n_frames *
channels_per_frame, H, W) in [0, 1], frame-major channels, and boxes (B, 4).
:func:`ldvrl_runtime.frames.obs_to_arrays` (THE preprocessing) turns an environment observation into
exactly these arrays; the replay buffer's batches go through the same module.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import torch
from torch import nn

from ldvrl_runtime.actions import MIRRORED_ACTION, N_ACTIONS, Action
from ldvrl_runtime.configs import config_from_dict
from ldvrl_runtime.frames import FrameSpec

ENCODERS = ("stack", "lstm")
BBOX_DIM = 4

#: The paper's three convolution layers: (out_channels, kernel, stride).
PAPER_CONV_LAYERS: tuple[tuple[int, int, int], ...] = ((16, 5, 4), (32, 3, 2), (64, 3, 1))
#: Three fully connected layers down to the 128-d state vector (the paper gives only the 128).
PAPER_FC_DIMS: tuple[int, ...] = (512, 256, 128)


@dataclass(frozen=True)
class NetworkConfig:
    """Architecture of one agent network (encoder + head).

    Attributes:
        encoder: "stack" (frames as channels, paper) or "lstm" (per-frame CNN, then an LSTM).
        conv_layers: (out_channels, kernel, stride) per convolution layer.
        fc_dims: widths of the fully connected layers after the CNN; the last one is the state size.
            For the LSTM encoder, all but the last are per-frame layers and the last is the LSTM size.
        head_hidden: hidden layer widths between concat(state, bbox) and the output (() = linear head,
            the paper's Fig. 7 reading).
    """

    encoder: str = "stack"
    conv_layers: tuple[tuple[int, int, int], ...] = PAPER_CONV_LAYERS
    fc_dims: tuple[int, ...] = PAPER_FC_DIMS
    head_hidden: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if self.encoder not in ENCODERS:
            raise ValueError(f"NetworkConfig.encoder must be one of {ENCODERS}, got {self.encoder!r}")
        conv = tuple(tuple(int(v) for v in layer) for layer in self.conv_layers)
        if not conv or any(len(layer) != 3 or min(layer) < 1 for layer in conv):
            raise ValueError(f"NetworkConfig.conv_layers must be non-empty (out, kernel, stride) triples "
                             f">= 1, got {self.conv_layers!r}")
        object.__setattr__(self, "conv_layers", conv)
        for name in ("fc_dims", "head_hidden"):
            dims = tuple(int(v) for v in getattr(self, name))
            if any(d < 1 for d in dims):
                raise ValueError(f"NetworkConfig.{name} must hold positive widths, got {dims!r}")
            object.__setattr__(self, name, dims)
        if not self.fc_dims:
            raise ValueError("NetworkConfig.fc_dims must have at least one layer (the state size)")

    @property
    def state_dim(self) -> int:
        """Size of the encoder's output (the paper's 128-d state vector)."""
        return self.fc_dims[-1]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> NetworkConfig:
        """THE config rule: unknown keys refused by name, missing ones get their defaults, lists -> tuples."""
        return config_from_dict(cls, d)


def check_inputs(frames: torch.Tensor, bbox: torch.Tensor, spec: FrameSpec) -> None:
    """Raise a clear ValueError unless ``frames``/``bbox`` are a batch the network accepts."""
    want = (spec.channels, spec.height, spec.width)
    if frames.dim() != 4 or tuple(frames.shape[1:]) != want:
        raise ValueError(f"frames must have shape (B, {want[0]}, {want[1]}, {want[2]}), got {tuple(frames.shape)}")
    if not frames.is_floating_point():
        raise ValueError(f"frames must be floating point (normalised to [0, 1]), got {frames.dtype}")
    if bbox.dim() != 2 or bbox.shape[1] != BBOX_DIM or bbox.shape[0] != frames.shape[0]:
        raise ValueError(f"bbox must have shape ({frames.shape[0]}, 4), got {tuple(bbox.shape)}")


# ---------------------------------------------------------------------------------------------- encoders


def _conv_trunk(in_channels: int, layers: Sequence[tuple[int, int, int]]) -> nn.Sequential:
    mods: list[nn.Module] = []
    c = in_channels
    for out, k, s in layers:
        mods += [nn.Conv2d(c, out, kernel_size=k, stride=s), nn.ReLU()]
        c = out
    return nn.Sequential(*mods)


def conv_output_shape(spec_hw: tuple[int, int], layers: Sequence[tuple[int, int, int]]) -> tuple[int, int]:
    """Spatial size after the (unpadded) convolution layers; ValueError if the frame is too small."""
    h, w = spec_hw
    for out, k, s in layers:
        h, w = (h - k) // s + 1, (w - k) // s + 1
        if h < 1 or w < 1:
            raise ValueError(f"frames of {spec_hw[0]}x{spec_hw[1]} are too small for conv layer "
                             f"{(out, k, s)} of {list(layers)}")
    return h, w


def _mlp(in_dim: int, dims: Sequence[int], *, last_activation: bool) -> tuple[nn.Sequential, int]:
    mods: list[nn.Module] = []
    d = in_dim
    for i, width in enumerate(dims):
        mods.append(nn.Linear(d, width))
        if last_activation or i < len(dims) - 1:
            mods.append(nn.ReLU())
        d = width
    return nn.Sequential(*mods), d


class FrameStackEncoder(nn.Module):
    """The paper's encoder: the frame stack as channels -> 3 conv layers -> FC layers -> state vector.

    Args:
        spec: input frames (size, number of frames, depth or RGB).
        config: conv/FC layer sizes (``config.encoder`` is not consulted).
    """

    def __init__(self, spec: FrameSpec, config: NetworkConfig) -> None:
        super().__init__()
        self.spec = spec
        h, w = conv_output_shape((spec.height, spec.width), config.conv_layers)
        self.cnn = _conv_trunk(spec.channels, config.conv_layers)
        self.fc, out_dim = _mlp(config.conv_layers[-1][0] * h * w, config.fc_dims, last_activation=True)
        self.out_dim: int = out_dim

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        return self.fc(torch.flatten(self.cnn(frames), 1))


class LSTMEncoder(nn.Module):
    """Per-frame CNN + FC layers, then an LSTM over the ``n_frames`` steps (oldest first).

    The state vector is the LSTM's last hidden state, of size ``config.fc_dims[-1]`` (same as the
    frame-stack encoder's output).

    Args:
        spec: input frames (size, number of frames, depth or RGB).
        config: conv layers; ``fc_dims[:-1]`` per-frame FC layers, ``fc_dims[-1]`` the LSTM size.
    """

    def __init__(self, spec: FrameSpec, config: NetworkConfig) -> None:
        super().__init__()
        self.spec = spec
        h, w = conv_output_shape((spec.height, spec.width), config.conv_layers)
        self.cnn = _conv_trunk(spec.channels_per_frame, config.conv_layers)
        self.fc, feat = _mlp(config.conv_layers[-1][0] * h * w, config.fc_dims[:-1], last_activation=True)
        self.lstm = nn.LSTM(input_size=feat, hidden_size=config.fc_dims[-1], batch_first=True)
        self.out_dim: int = config.fc_dims[-1]

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        b = frames.shape[0]
        n, c = self.spec.n_frames, self.spec.channels_per_frame
        x = frames.reshape(b * n, c, frames.shape[-2], frames.shape[-1])  # frame-major channels
        x = self.fc(torch.flatten(self.cnn(x), 1)).reshape(b, n, -1)
        _, (h_n, _) = self.lstm(x)
        return h_n[-1]


def make_encoder(spec: FrameSpec, config: NetworkConfig) -> FrameStackEncoder | LSTMEncoder:
    """The encoder named by ``config.encoder``."""
    return FrameStackEncoder(spec, config) if config.encoder == "stack" else LSTMEncoder(spec, config)


# ------------------------------------------------------------------------------------------------- heads


class _EncoderHead(nn.Module):
    """encoder(frames) ++ bbox [++ action] -> MLP head -> ``out_dim`` outputs."""

    def __init__(self, spec: FrameSpec, config: NetworkConfig, out_dim: int, extra_in: int = 0) -> None:
        super().__init__()
        self.spec = spec
        self.config = config
        self.encoder: FrameStackEncoder | LSTMEncoder = make_encoder(spec, config)
        in_dim = self.encoder.out_dim + BBOX_DIM + extra_in
        self.head, _ = _mlp(in_dim, (*config.head_hidden, out_dim), last_activation=False)

    def features(self, frames: torch.Tensor, bbox: torch.Tensor) -> torch.Tensor:
        """concat(state vector, bbox) in float32 (under bf16 autocast only the encoder runs in bf16)."""
        return torch.cat([self.encoder(frames).float(), bbox.float()], dim=1)

    def run_head(self, x: torch.Tensor) -> torch.Tensor:
        """The head in float32 even under autocast: Q-values and action gaps keep full precision."""
        with torch.autocast("cpu", enabled=False):
            return self.head(x.float())


class QNetwork(_EncoderHead):
    """DQN's Q-network: (frames, bbox) -> Q-values of the ``n_actions`` actions (paper Figs. 6-7).

    Args:
        spec: input frames.
        config: encoder and head sizes.
        n_actions: number of Q-values.
        dueling: a dueling head (Wang et al. 2016): ``head`` becomes the advantage stream A(s, .) and a
            second stream of the same hidden widths, ``value_head``, gives V(s); Q = V + A - mean(A).
            Subtracting the mean makes V and A identifiable. False (the paper's single head) builds
            exactly the modules it always did, so a seeded network is unchanged.
        mirror_symmetric: Q(s, a) = 1/2 [q(s, a) + q(mirror(s), mirror(a))], with q the network above,
            mirror(s) the frames flipped left-right and the box mirrored (:func:`mirror_boxes`) and
            mirror(a) :data:`ldvrl_runtime.actions.MIRRORED_ACTION`. The tracking task is left-right
            symmetric (a centred camera, a symmetric action set), so the exact Q-function is too; a
            trained q is not, and a domain-randomised run still flew the mirrored path worse than its
            own (docs/generalisation.md). Adds no parameters (the same state dict loads either way) and
            doubles the forward cost; the ONNX export carries the flip, so the runtime serves it as is.
    """

    def __init__(self, spec: FrameSpec, config: NetworkConfig, n_actions: int = N_ACTIONS,
                 dueling: bool = False, mirror_symmetric: bool = False) -> None:
        super().__init__(spec, config, n_actions)
        self.n_actions = n_actions
        self.dueling = bool(dueling)
        self.mirror_symmetric = bool(mirror_symmetric)
        if self.mirror_symmetric and n_actions != N_ACTIONS:
            raise ValueError(f"mirror_symmetric needs the {N_ACTIONS} actions of paper Table 1 (their mirror "
                             f"table), got n_actions={n_actions}")
        self.value_head: nn.Sequential | None = None
        if self.dueling:
            self.value_head, _ = _mlp(self.encoder.out_dim + BBOX_DIM, (*config.head_hidden, 1),
                                      last_activation=False)

    def forward(self, frames: torch.Tensor, bbox: torch.Tensor) -> torch.Tensor:
        q = self._q(frames, bbox)
        if not self.mirror_symmetric:
            return q
        q_mirror = self._q(torch.flip(frames, dims=(3,)), mirror_boxes(bbox))
        return 0.5 * (q + q_mirror[:, list(MIRRORED_ACTION)])

    def _q(self, frames: torch.Tensor, bbox: torch.Tensor) -> torch.Tensor:
        """The network's own Q-values (no mirror average)."""
        x = self.features(frames, bbox)
        if self.value_head is None:
            return self.run_head(x)
        advantage = self.run_head(x)
        with torch.autocast("cpu", enabled=False):
            value = self.value_head(x.float())
        return value + advantage - advantage.mean(dim=1, keepdim=True)


#: How a Q-ensemble's members choose together (``DQNConfig.ensemble_rule``).
ENSEMBLE_RULES = ("mean", "vote", "cautious")


class QEnsemble(nn.Module):
    """Separately trained Q-networks of one setting acting as one policy (a DQN's ``ensemble_members``).

    Why: independently trained seeds fail on different episodes (docs/experiments/generalisation.md), and
    together they are a policy that needs neither a choice among seeds nor shared weights (unlike a weight
    average of two runs, which is no policy). ``rule``:

    * "mean": the mean of the members' Q-values.
    * "vote": the action most members rank first, ties broken by the mean Q. The output is a score, not a
      Q-value: the number of first-rank votes plus the mean Q rescaled to [0, 0.5] across the actions, so
      its argmax is the vote's action. Why: where one member values waiting (Hover) and the others value
      pursuit by a wider margin, the mean pursues; a vote counts each member once.
    * "cautious": the vote, except Hover wherever any member ranks it first (Hover's score is then raised
      above every vote count). Why: behind a slow target each member waits in its own states, and a vote
      still outvotes the one that waits, so the ensemble closes in and loses the target.

    ``mirror``: each member votes twice, on the observation and on its left-right mirror image (frames flipped,
    box mirrored, its Q-values read back through :data:`ldvrl_runtime.actions.MIRRORED_ACTION`), so every rule
    counts 2N voters and the policy is exactly mirror-symmetric. Why: a weakness on one turning direction
    that two of three members share outvotes the third (collisions on the mirrored path); each member's
    mirror twin flies that direction as the member flies the other. Under "mean" it is the mean of the members'
    ``QNetwork(mirror_symmetric=True)`` Q-values; under the vote rules it averages nothing away: a twin that
    ranks Hover first counts as one whole voter.

    The forward cost is the members' sum (twice that with ``mirror``); the ONNX export is one graph, so the
    runtime serves any rule as any Q-network (it acts on the argmax). Members are ``members.0``, ``members.1``,
    ... in the state dict.
    """

    def __init__(self, members: Sequence[QNetwork], rule: str = "mean", mirror: bool = False) -> None:
        super().__init__()
        if len(members) < 2:
            raise ValueError(f"a Q-ensemble needs two or more members, got {len(members)}")
        if rule not in ENSEMBLE_RULES:
            raise ValueError(f"unknown ensemble rule {rule!r}: choose one of {ENSEMBLE_RULES}")
        self.rule = rule
        self.mirror = bool(mirror)
        self.members = nn.ModuleList(members)
        # what the export reads of a Q-network
        self.spec, self.config, self.n_actions = members[0].spec, members[0].config, members[0].n_actions
        if self.mirror and self.n_actions != N_ACTIONS:
            raise ValueError(f"a mirrored ensemble needs the {N_ACTIONS} actions of paper Table 1 (their mirror "
                             f"table), got n_actions={self.n_actions}")
        # "cautious": the lift any voter's first-rank Hover gives Hover, more than the largest vote count; built
        # once, not per decision, and not saved (it follows from the voter count)
        lift = torch.zeros(self.n_actions)
        lift[int(Action.HOVER)] = float(len(members) * (2 if self.mirror else 1))
        self.hover_lift: torch.Tensor
        self.register_buffer("hover_lift", lift, persistent=False)

    def voter_q(self, frames: torch.Tensor, bbox: torch.Tensor) -> torch.Tensor:
        """Each voter's Q-values, (voters, batch, actions): the members, then (``mirror``) their mirror twins."""
        voters = [m(frames, bbox) for m in self.members]
        if self.mirror:
            flipped, boxes = torch.flip(frames, dims=(3,)), mirror_boxes(bbox)
            voters += [m(flipped, boxes)[:, list(MIRRORED_ACTION)] for m in self.members]
        return torch.stack(voters)

    def forward(self, frames: torch.Tensor, bbox: torch.Tensor) -> torch.Tensor:
        qs = self.voter_q(frames, bbox)
        mean = qs.mean(dim=0)
        if self.rule == "mean":
            return mean
        first = (qs == qs.max(dim=2, keepdim=True).values).to(mean.dtype)  # (voters, batch, actions): 1 = ranked first
        low = mean.min(dim=1, keepdim=True).values
        span = (mean.max(dim=1, keepdim=True).values - low).clamp_min(1e-12)
        score = first.sum(dim=0) + 0.5 * (mean - low) / span
        if self.rule == "vote":
            return score
        return score + first[:, :, int(Action.HOVER)].amax(dim=0, keepdim=True).T * self.hover_lift.to(mean.dtype)


#: A DQN's policy network: one Q-network or an ensemble of them (what ``DQNAgent.q`` and the export take).
QFunction = QNetwork | QEnsemble


def mirror_boxes(bbox: torch.Tensor) -> torch.Tensor:
    """Normalised boxes (B, 4) mirrored left-right: (x1, y1, x2, y2) -> (1 - x2, y1, 1 - x1, y2).

    Pixel-edge coordinates make this exact: a frame flipped left-right puts column edge x at W - x.
    A missing box (all -1, :func:`ldvrl_runtime.frames.normalize_bbox`) stays missing.
    """
    x1, y1, x2, y2 = bbox.unbind(dim=1)
    mirrored = torch.stack([1.0 - x2, y1, 1.0 - x1, y2], dim=1)
    return torch.where((x1 < 0).unsqueeze(1), bbox, mirrored)


class DeterministicActor(_EncoderHead):
    """DDPG/TD3 actor: (frames, bbox) -> ``n_actions`` scores in [-1, 1]; the action is their argmax."""

    def __init__(self, spec: FrameSpec, config: NetworkConfig, n_actions: int = N_ACTIONS) -> None:
        super().__init__(spec, config, n_actions)
        self.n_actions = n_actions

    def forward(self, frames: torch.Tensor, bbox: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.run_head(self.features(frames, bbox)))


class Critic(_EncoderHead):
    """Q(s, a) critic: (frames, bbox, action scores (B, n_actions)) -> (B,) values."""

    def __init__(self, spec: FrameSpec, config: NetworkConfig, n_actions: int = N_ACTIONS) -> None:
        super().__init__(spec, config, 1, extra_in=n_actions)
        self.n_actions = n_actions

    def forward(self, frames: torch.Tensor, bbox: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        x = torch.cat([self.features(frames, bbox), action.float()], dim=1)
        return self.run_head(x).squeeze(1)


class GaussianActor(_EncoderHead):
    """SAC actor: (frames, bbox) -> mean and log-std (clamped to [-20, 2]) of an 8-d Gaussian."""

    def __init__(self, spec: FrameSpec, config: NetworkConfig, n_actions: int = N_ACTIONS) -> None:
        super().__init__(spec, config, 2 * n_actions)
        self.n_actions = n_actions

    def forward(self, frames: torch.Tensor, bbox: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_std = self.run_head(self.features(frames, bbox)).chunk(2, dim=1)
        return mean, log_std.clamp(-20.0, 2.0)


# ------------------------------------------------------------------------------- Fig. 12: model sizes


@dataclass
class AlgorithmNetworks:
    """The networks one algorithm carries (online and target), for the Fig. 12 comparison."""

    algo: str
    networks: dict[str, nn.Module] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        per = {name: count_parameters(m) for name, m in self.networks.items()}
        online = {k: v for k, v in per.items() if not k.startswith("target_")}
        total = sum(per.values())
        return {
            "algo": self.algo,
            "n_networks": len(per),
            "n_online_networks": len(online),
            "networks": per,
            "online_parameters": sum(online.values()),
            "total_parameters": total,
            "size_mb": total * 4 / 1e6,  # float32 weights, MB = 10^6 bytes
            "online_size_mb": sum(online.values()) * 4 / 1e6,
        }


def count_parameters(module: nn.Module) -> int:
    """Number of parameters (trainable or not) of ``module``."""
    return sum(p.numel() for p in module.parameters())


def algorithm_networks(algo: str, spec: FrameSpec, config: NetworkConfig,
                       n_actions: int = N_ACTIONS) -> AlgorithmNetworks:
    """Build every network ``algo`` carries, all from the same encoder architecture.

    DQN: Q and target Q. DDPG: actor, critic and their targets. TD3: actor, twin critics and the
    three targets. SAC (v2, Haarnoja et al. 2018b): Gaussian actor, twin critics and two target critics.

    Raises:
        ValueError: for an unknown ``algo``.
    """
    a = algo.lower()
    nets: dict[str, nn.Module] = {}
    if a == "dqn":
        nets["q"] = QNetwork(spec, config, n_actions)
        nets["target_q"] = copy.deepcopy(nets["q"])
    elif a in ("ddpg", "td3"):
        nets["actor"] = DeterministicActor(spec, config, n_actions)
        critics = ["critic"] if a == "ddpg" else ["critic_1", "critic_2"]
        for c in critics:
            nets[c] = Critic(spec, config, n_actions)
        for k in ["actor", *critics]:
            nets[f"target_{k}"] = copy.deepcopy(nets[k])
    elif a == "sac":
        nets["actor"] = GaussianActor(spec, config, n_actions)
        for c in ("critic_1", "critic_2"):
            nets[c] = Critic(spec, config, n_actions)
            nets[f"target_{c}"] = copy.deepcopy(nets[c])
    else:
        raise ValueError(f"algo must be one of dqn, ddpg, td3, sac; got {algo!r}")
    return AlgorithmNetworks(a, nets)


def model_size_table(spec: FrameSpec | None = None, config: NetworkConfig | None = None,
                     algos: Sequence[str] = ("dqn", "ddpg", "td3", "sac")) -> list[dict[str, Any]]:
    """Fig. 12: parameter counts and sizes of every algorithm, all built from the same encoder."""
    spec = spec or FrameSpec()
    config = config or NetworkConfig()
    return [algorithm_networks(a, spec, config).summary() for a in algos]
