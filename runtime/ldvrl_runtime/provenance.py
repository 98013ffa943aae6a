"""Machine, versions and the one result-file format (JSON with machine, versions, seed, config).

``write_json_atomic`` is re-exported from :mod:`ldvrl_runtime.fileio` (THE atomic writes).
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
from importlib import metadata
from pathlib import Path
from typing import Any

from ldvrl_runtime.fileio import write_json_atomic

__all__ = ["cpu_flags", "cpu_model", "machine_info", "native_bf16", "peak_rss_bytes", "read_json_key", "result_record",
           "rss_bytes", "versions", "write_json_atomic"]

_LIBS = ("numpy", "opencv-python-headless", "onnxruntime", "onnx", "torch", "pybullet", "gymnasium",
         "ldvrl-bench")


def _cpuinfo_value(key: str) -> str | None:
    """The first ``key : value`` of /proc/cpuinfo (Linux), or None where there is none."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.lower().startswith(key):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def cpu_model() -> str:
    """The CPU's model name (from /proc/cpuinfo on Linux, platform.processor() elsewhere)."""
    return _cpuinfo_value("model name") or platform.processor() or platform.machine()


def cpu_flags() -> frozenset[str]:
    """The CPU's feature flags (``flags`` of /proc/cpuinfo on Linux; empty elsewhere)."""
    return frozenset((_cpuinfo_value("flags") or "").split())


def native_bf16(flags: frozenset[str] | None = None) -> bool:
    """Whether the CPU computes bfloat16 in hardware (AVX512-BF16 or AMX-BF16).

    Without it torch's CPU bf16 autocast still runs, converting in software: a tuned DQN training step's
    sample + update took 743 ms instead of 97 ms in fp32 on an AVX2-only AMD EPYC (docs/agents.md, speed).
    """
    f = cpu_flags() if flags is None else flags
    return bool({"avx512_bf16", "amx_bf16"} & f)


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask on Linux): THE default thread count of the benchmarks."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not on Linux
        return os.cpu_count() or 1


def machine_info() -> dict[str, Any]:
    """Where a result was measured."""
    return {
        "cpu_model": cpu_model(),
        "logical_cpus": os.cpu_count(),
        "usable_cpus": usable_cpus(),
        "native_bf16": native_bf16(),
        "machine": platform.machine(),
        "system": f"{platform.system()} {platform.release()}",
        "python": platform.python_version(),
        "hostname": platform.node(),
    }


def rss_bytes() -> int:
    """This process's resident memory now, in bytes (Linux ``/proc/self/statm``; 0 where unavailable)."""
    try:
        with open("/proc/self/statm", encoding="ascii") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):  # pragma: no cover - not Linux
        return 0


def peak_rss_bytes() -> int:
    """This process's peak resident memory so far, in bytes (``getrusage``; Linux reports KiB)."""
    try:
        import resource
    except ImportError:  # pragma: no cover - Windows
        return 0
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def versions() -> dict[str, str | None]:
    """Installed versions of the libraries results depend on (None when absent); imports nothing."""
    out: dict[str, str | None] = {}
    for lib in _LIBS:
        try:
            out[lib] = metadata.version(lib)
        except metadata.PackageNotFoundError:
            out[lib] = None
    return out


def result_record(kind: str, results: Any, *, config: dict[str, Any] | None = None,
                  seed: int | None = None) -> dict[str, Any]:
    """Wrap ``results`` in the project's result-file envelope."""
    return {
        "kind": kind,
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine_info(),
        "versions": versions(),
        "seed": seed,
        "config": config or {},
        "results": results,
    }


def read_json_key(path: str | os.PathLike[str], key: str, what: str) -> Any:
    """``json.load(path)[key]``, or a ValueError naming ``what`` and the file when it is corrupt/truncated."""
    p = Path(path)
    try:
        return json.loads(p.read_text(encoding="utf-8"))[key]
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise ValueError(f"{what} is corrupt or truncated: {p} ({e})") from e
