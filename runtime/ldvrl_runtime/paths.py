"""THE place every default file location is decided: shipped data and the cache of generated artefacts.

Why one module: the commands must work from a source checkout *and* from ``pip install .`` run in any
directory, and generated files (seeded YOLO weights are ~250 MB each) must never land in the source tree.

**Shipped data** (what git holds once, in the checkout's ``weights/`` and ``datasets/`` folders: the darknet
cfgs, the trained DQN and its JSON config, ``weights/manifest.json``, the recorded frame sample) is found in
this order:

1. ``$LDVRL_WEIGHTS_DIR`` / ``$LDVRL_DATASETS_DIR`` when set;
2. the checkout's ``weights/`` / ``datasets/`` when this module runs from a source checkout (editable install);
3. the installed copy: ``pyproject.toml`` maps both folders into the wheel with setuptools ``data-files``
   (``<prefix>/share/ldvrl-bench/weights`` and ``.../datasets``); the installed distribution's file list
   says where ``<prefix>`` is, so ``pip install --user`` and virtual environments both work.

**Generated artefacts** go to THE cache directory: ``$LDVRL_CACHE_DIR``, else ``$XDG_CACHE_HOME/ldvrl-bench``,
else ``~/.cache/ldvrl-bench``. Seeded YOLO weights and their ONNX exports live in ``cache_dir() / "yolo"``.

Every function reads the environment when called (not at import), so tests and users can redirect them.

**Paths in shipped metadata** (:func:`portable_path`): a sidecar or card that ships in ``weights/`` or
``datasets/`` never records where a file was on the machine that wrote it, only a path that means the same
on every machine: relative to the checkout, relative to the cache (``$LDVRL_CACHE_DIR/...``), or a bare name.
"""

from __future__ import annotations

import functools
import os
import re
import sys
from importlib import metadata
from pathlib import Path

#: The distribution whose installed file list locates the shipped data.
DISTRIBUTION = "ldvrl-bench"
#: ``<prefix>/share/<SHARE_DIR>/{weights,datasets}`` in an installed wheel (pyproject ``data-files``).
SHARE_DIR = "ldvrl-bench"
SHIPPED_FOLDERS = ("weights", "datasets")
ENV_CACHE_DIR = "LDVRL_CACHE_DIR"
ENV_FOLDER = {"weights": "LDVRL_WEIGHTS_DIR", "datasets": "LDVRL_DATASETS_DIR"}


def checkout_root() -> Path | None:
    """The source checkout this module runs from, or None in an installed (non-editable) package."""
    root = Path(__file__).resolve().parents[2]  # <root>/runtime/ldvrl_runtime/paths.py
    if (root / "pyproject.toml").is_file() and (root / "runtime" / "ldvrl_runtime").is_dir():
        return root
    return None


@functools.cache
def _installed_folder(folder: str) -> Path | None:
    """``<prefix>/share/ldvrl-bench/<folder>`` of the installed distribution, when it ships one."""
    try:
        files = metadata.distribution(DISTRIBUTION).files or []
    except metadata.PackageNotFoundError:
        return None
    suffix = ("share", SHARE_DIR, folder)
    for f in files:
        parts = Path(f).parts
        if len(parts) > 3 and parts[-4:-1] == suffix:
            return Path(str(f.locate())).resolve().parent
    return None


def shipped_dir(folder: str) -> Path:
    """Where the shipped ``folder`` (``"weights"`` or ``"datasets"``) is (see the module docstring).

    Args:
        folder: ``"weights"`` or ``"datasets"``.

    Returns:
        The folder (it may not exist: callers name it in their "not found" message).
    """
    if folder not in SHIPPED_FOLDERS:
        raise ValueError(f"shipped folder must be one of {SHIPPED_FOLDERS}, got {folder!r}")
    env = os.environ.get(ENV_FOLDER[folder])
    if env:
        return Path(env)
    root = checkout_root()
    if root is not None:
        return root / folder
    installed = _installed_folder(folder)
    if installed is not None:
        return installed
    return Path(sys.prefix) / "share" / SHARE_DIR / folder  # named in the "not found" message


def weights_dir() -> Path:
    """The shipped model files: darknet cfgs, the trained DQN (.pt + .json, later .onnx), manifest.json."""
    return shipped_dir("weights")


def datasets_dir() -> Path:
    """The shipped recordings (``sim_sample.npz``: the detection benchmarks' frames)."""
    return shipped_dir("datasets")


def shipped_file(name: str, folder: str = "weights") -> Path:
    """A shipped file by name, e.g. ``shipped_file("dqn-depth-stack.pt")``.

    Raises:
        FileNotFoundError: the file is not shipped (the message lists what is).
    """
    d = shipped_dir(folder)
    p = d / name
    if not p.is_file():
        have = sorted(f.name for f in d.iterdir() if f.is_file()) if d.is_dir() else []
        raise FileNotFoundError(f"{name!r} is not a shipped file in {d} (shipped: {', '.join(have) or 'none'})")
    return p


def shipped_or_given(path: Path, folder: str) -> Path:
    """``path``, or the shipped file of that name when ``path`` does not exist (an installed package run from
    anywhere: ``--model weights/dqn.onnx`` finds ``<prefix>/share/ldvrl-bench/weights/dqn.onnx``)."""
    if path.exists():
        return path
    shipped = shipped_dir(folder) / path.name
    return shipped if shipped.is_file() else path


def cache_dir() -> Path:
    """THE cache directory for generated artefacts (not created here).

    ``$LDVRL_CACHE_DIR``, else ``$XDG_CACHE_HOME/ldvrl-bench``, else ``~/.cache/ldvrl-bench``.
    """
    env = os.environ.get(ENV_CACHE_DIR)
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / SHARE_DIR


def yolo_cache_dir() -> Path:
    """Where seeded (untrained) YOLO weights and their ONNX exports are generated."""
    return cache_dir() / "yolo"


#: How :func:`portable_path` names the cache directory (the variable that relocates it).
CACHE_VARIABLE = "$" + ENV_CACHE_DIR
_WINDOWS_ABSOLUTE = re.compile(r"^[A-Za-z]:[\\/]")


def portable_path(path: str | os.PathLike[str]) -> str:
    """``path`` as shipped metadata records it: a string that names no folder of the machine that wrote it.

    * inside the checkout (:func:`checkout_root`): relative to it, e.g. ``weights/dqn.onnx``;
    * inside the cache (:func:`cache_dir`): ``$LDVRL_CACHE_DIR/datasets/detect-v1``;
    * anywhere else: the bare name, e.g. ``yolo-rgb-v1`` for ``/work/runs/yolo-rgb-v1``.

    A relative ``path`` is taken relative to the current directory (what the command was given); when the
    checkout lies inside the cache or the cache inside the checkout, the deeper of the two names it. Already
    portable cache names (``$LDVRL_CACHE_DIR/...``) are returned as they are, so applying it twice changes
    nothing. Separators are always ``/``. Windows absolute paths (``C:\\runs\\x``) become their bare name.
    """
    text = os.fspath(path)
    if text == CACHE_VARIABLE or text.startswith(CACHE_VARIABLE + "/"):
        return text
    if _WINDOWS_ABSOLUTE.match(text):
        return re.split(r"[\\/]", text.rstrip("\\/"))[-1]
    target = Path(os.path.abspath(Path(text).expanduser()))
    root = checkout_root()
    bases = [(cache_dir(), CACHE_VARIABLE)] + ([(root, "")] if root is not None else [])
    named: list[tuple[int, str]] = []  # (depth of the base, name): the deepest base that holds the path wins
    for base, label in bases:
        rel = _relative(target, base)
        if rel is not None:
            named.append((len(Path(os.path.abspath(base)).parts), "/".join(x for x in (label, rel) if x) or "."))
    return max(named)[1] if named else target.name


def _relative(target: Path, base: Path) -> str | None:
    """``target`` relative to ``base`` (``""`` for ``base`` itself), as written or with links resolved; None when
    it lies outside."""
    for t, b in ((target, Path(os.path.abspath(base))), (target.resolve(), base.resolve())):
        try:
            rel = t.relative_to(b).as_posix()
        except ValueError:
            continue
        return "" if rel == "." else rel
    return None
