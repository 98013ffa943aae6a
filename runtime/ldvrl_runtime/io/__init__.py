"""Sources (frames in) and sinks (commands out) of the tracker; see :mod:`ldvrl_runtime.io.base`.

Sources other than a recorded file are found through the entry-point group
``ldvrl_runtime.sources`` (:func:`source_factory`): the toolkit registers its simulator there as
``sim``, so the runtime flies the embedded simulator without importing the toolkit.
"""

from __future__ import annotations

from collections.abc import Callable
from importlib import metadata
from typing import Any

from ldvrl_runtime.io.base import (
    HOVER_COMMAND,
    ClosedLoopSource,
    EpisodeEnd,
    EpisodeStart,
    Event,
    Frame,
    Sink,
    Source,
)
from ldvrl_runtime.io.recording import RecordedSource, read_recording, write_recording
from ldvrl_runtime.io.sinks import SINKS, ActionLog, JsonLinesSink, NullSink, PrintSink, make_sink

__all__ = ["HOVER_COMMAND", "SINKS", "SOURCE_GROUP", "ActionLog", "ClosedLoopSource", "EpisodeEnd", "EpisodeStart",
           "Event", "Frame", "JsonLinesSink", "NullSink", "PrintSink", "RecordedSource", "Sink", "Source", "make_sink",
           "read_recording", "source_factory", "source_names", "write_recording"]

#: Entry-point group of source factories: ``name = "package.module:factory"``.
SOURCE_GROUP = "ldvrl_runtime.sources"
#: What to install for each source the toolkit provides.
SOURCE_EXTRAS = {"sim": "pip install 'ldvrl-bench[sim]'", "sim-mavlink": "pip install 'ldvrl-bench[sim,mavlink]'"}


def source_names() -> list[str]:
    """Names registered in the ``ldvrl_runtime.sources`` entry-point group."""
    return sorted(ep.name for ep in metadata.entry_points(group=SOURCE_GROUP))


def source_factory(name: str) -> Callable[..., Any]:
    """The factory registered as ``name`` (called with keyword options, returns a Source).

    Raises:
        ValueError: nothing is registered under ``name``, or it cannot be imported (its extra is not
            installed); the message names what to install.
    """
    eps = [ep for ep in metadata.entry_points(group=SOURCE_GROUP) if ep.name == name]
    install = SOURCE_EXTRAS.get(name)
    if not eps:
        known = source_names()
        hint = f"; install it with `{install}`" if install else ""
        raise ValueError(f"no source {name!r} is installed (registered: {known or 'none'}; or give a recording "
                         f"file){hint}")
    try:
        return eps[0].load()  # type: ignore[no-any-return]
    except ImportError as exc:
        hint = install or "reinstall the package that registers it"
        raise ValueError(f"source {name!r} needs packages that are not installed ({exc}); {hint}") from None
