"""THE seed rules: which environment seeds training and evaluation use, and the ``--seeds`` syntax.

Training run ``seed`` resets its k-th episode with ``train_env_seed(seed, k)`` (always even); evaluation
seed ``s`` flies its i-th episode with ``eval_env_seed(s, i)`` (always odd), so no evaluation episode
is ever a training episode. ``ldvrl-bench evaluate``, ``ldvrl-bench dataset episodes`` and ``ldvrl-run``'s
simulator source all use :func:`eval_env_seeds`, which is why their episodes are the same ones.
Pure arithmetic, numpy-free: the runtime and the toolkit import it without torch.
"""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["eval_env_seed", "eval_env_seeds", "parse_seeds", "train_env_seed"]

#: Episodes per seed are spaced this far apart (a prime larger than any run's episode count).
SEED_STRIDE = 1_000_003


def train_env_seed(seed: int, env_episode: int) -> int:
    """Env seed of the ``env_episode``-th reset of a training run (even; evaluation seeds are odd)."""
    return 2 * (seed * SEED_STRIDE + env_episode)


def eval_env_seed(seed: int, episode: int) -> int:
    """Env seed of evaluation episode ``episode`` under evaluation seed ``seed`` (odd: never trained on)."""
    return 2 * (seed * SEED_STRIDE + episode) + 1


def eval_env_seeds(seeds: Sequence[int], episodes: int) -> list[int]:
    """The env seeds of an evaluation: episodes 0..episodes-1 of each seed in turn."""
    return [eval_env_seed(int(s), i) for s in seeds for i in range(episodes)]


def parse_seeds(text: str, option: str = "--seeds") -> list[int]:
    """"0,1,2" or "0-4" or "3" -> list of non-negative ints; ValueError naming ``option`` and the bad part."""
    out: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        try:
            if "-" in part[1:]:
                a, b = (int(x) for x in part.split("-", 1))
            else:
                a = b = int(part)
        except ValueError:
            raise ValueError(f"{option} must be integers like 0,1,2 or 0-4, got {text!r}") from None
        if b < a:
            raise ValueError(f"{option} range {part!r} is reversed: write it low-high, e.g. {b}-{a}")
        out += list(range(a, b + 1))
    if not out or min(out) < 0:
        raise ValueError(f"{option} must be non-negative integers like 0,1,2 or 0-4, got {text!r}")
    return out
