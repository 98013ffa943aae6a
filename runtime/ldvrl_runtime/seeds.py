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


#: Most seeds one ``--seeds`` may name: each is a set of episodes (evaluate flies 20 per seed); a range past this is
#: a typo, and building it would exhaust memory before any episode ran.
MAX_SEEDS = 10_000
#: The largest seed: seeds index env seeds ``2 * (seed * SEED_STRIDE + episode) + 1``, kept below 2**63.
MAX_SEED = 2**62 // SEED_STRIDE


def parse_seeds(text: str, option: str = "--seeds") -> list[int]:
    """"0,1,2" or "0-4" or "3" -> list of distinct non-negative ints, in the order written.

    Raises:
        ValueError: naming ``option`` and the bad part: not an integer, negative, an empty part ("1,,2"), a
            reversed range, a seed named twice ("0-3,2": its episodes would count twice in a CI), more than
            :data:`MAX_SEEDS` seeds, or a seed above :data:`MAX_SEED`.
    """
    out: list[int] = []
    parts = [p.strip() for p in text.split(",")]
    if len(parts) > 1 and not all(parts):
        raise ValueError(f"{option} has an empty part in {text!r}: write seeds like 0,1,2 or 0-4")
    for part in parts:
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
        if a < 0:
            break
        if b > MAX_SEED:
            raise ValueError(f"{option} seed {b} is too large: seeds go up to {MAX_SEED}, got {text!r}")
        if len(out) + (b - a + 1) > MAX_SEEDS:
            raise ValueError(f"{option} {text!r} names {len(out) + (b - a + 1):,} seeds; at most {MAX_SEEDS:,}")
        out += range(a, b + 1)
    if not out or min(out) < 0 or any(p.strip().startswith("-") for p in parts):
        raise ValueError(f"{option} must be non-negative integers like 0,1,2 or 0-4, got {text!r}")
    seen: set[int] = set()
    for s in out:
        if s in seen:
            raise ValueError(f"{option} names seed {s} twice in {text!r}: each seed once")
        seen.add(s)
    return out
