"""Where a study's trials run: in this process one after another (:class:`SerialExecutor`, for tests and
debugging), or as Ray tasks (:class:`RayExecutor`): a local Ray instance on this machine by default, or an
existing cluster with ``address`` (``--address``, or ``RAY_ADDRESS``). The same trial function runs in both,
so a study writes the same files whichever runs it.

Each trial declares its resources (``cpus``, default 1; one torch thread per trial: on these machines two
trials side by side are the parallelism there is, not two threads per trial). A trial that raises is retried
up to ``retries`` times, then reported as failed with its last error: never dropped. ``on_done`` is called in
the driver as each trial finishes, so the driver writes every record (atomically) as soon as it exists and a
killed study loses only the trials in flight.

Ray is an optional extra (``pip install 'ldvrl-bench[ray]'``). A local instance keeps every Ray process on
127.0.0.1, with the dashboard and usage reports off: these machines may send traffic to loopback addresses
only (Ray otherwise picks the machine's own address).
"""

from __future__ import annotations

import os
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

Task = dict[str, Any]
TrialFn = Callable[[Task], dict[str, Any]]
#: (task, result) for a finished trial; (task, error text, attempts) for one that failed every attempt.
OnDone = Callable[[Task, dict[str, Any]], None]
OnFailed = Callable[[Task, str, int], None]
EXECUTORS = ("serial", "ray")
#: Ray's switch that keeps every process of a single-machine instance on 127.0.0.1 ("0"; it also refuses a second
#: node: a cluster on loopback uses other loopback addresses, 127.0.0.2 and up, which Ray keeps; docs/studies.md).
LOOPBACK_ONLY = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


def _error_text(exc: BaseException) -> str:
    last = traceback.format_exception_only(type(exc), exc)[-1].strip()
    return " ".join(last.split())


@dataclass(frozen=True)
class SerialExecutor:
    """Trials one after another in this process."""

    retries: int = 1

    name = "serial"

    def run(self, tasks: Sequence[Task], fn: TrialFn, on_done: OnDone, on_failed: OnFailed) -> None:
        for task in tasks:
            for attempt in range(1, self.retries + 2):
                try:
                    result = fn(task)
                except Exception as exc:  # a trial's own failure: retried, then reported
                    if attempt == self.retries + 1:
                        on_failed(task, _error_text(exc), attempt)
                    continue
                on_done(task, dict(result, attempts=attempt))
                break


@dataclass(frozen=True)
class RayExecutor:
    """Trials as Ray tasks, ``cpus`` CPUs each, on a local instance (``address`` None) or a cluster."""

    address: str | None = None
    cpus: float = 1.0
    retries: int = 1
    local_cpus: int | None = None
    """CPUs of the local instance (default: this machine's); ignored with an ``address``"""

    name = "ray"

    def _init(self) -> Any:
        local = not (self.address or os.environ.get("RAY_ADDRESS"))
        # Ray resolves 127.0.0.1 to the machine's own address unless told it runs a single-machine cluster,
        # and would report usage statistics over the network: neither may happen here.
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        if local:
            os.environ.setdefault(LOOPBACK_ONLY, "0")
        try:
            import ray
            from ray._private import ray_constants
        except ImportError:
            raise ValueError("--executor ray needs Ray, which is not installed: pip install 'ldvrl-bench[ray]'") \
                from None
        if local:  # read when ray is first imported: set it too where it was imported before
            ray_constants.ENABLE_RAY_CLUSTER = os.environ[LOOPBACK_ONLY] not in ("0", "false", "False")
        if not ray.is_initialized():
            address = self.address or os.environ.get("RAY_ADDRESS") or None
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False,
                                      "runtime_env": {"env_vars": {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}}}
            if address is None:
                kwargs.update(num_cpus=self.local_cpus or os.cpu_count() or 1, _node_ip_address="127.0.0.1")
            try:
                ray.init(address=address, **kwargs)
            except ConnectionError as e:
                raise ValueError(f"--address {address}: no Ray cluster answers there ({e})") from None
        return ray

    def run(self, tasks: Sequence[Task], fn: TrialFn, on_done: OnDone, on_failed: OnFailed) -> None:
        ray = self._init()
        remote = ray.remote(num_cpus=self.cpus, max_retries=0)(fn)
        pending: dict[Any, tuple[Task, int]] = {remote.remote(t): (t, 1) for t in tasks}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            ref = done[0]
            task, attempt = pending.pop(ref)
            try:
                result = ray.get(ref)
            except Exception as exc:  # RayTaskError wraps the trial's own exception
                cause = getattr(exc, "cause", None) or exc
                if attempt <= self.retries:
                    pending[remote.remote(task)] = (task, attempt + 1)
                else:
                    on_failed(task, _error_text(cause), attempt)
                continue
            on_done(task, dict(result, attempts=attempt))

    @staticmethod
    def shutdown() -> None:
        try:
            import ray
        except ImportError:
            return
        if ray.is_initialized():
            ray.shutdown()


def make_executor(name: str, *, address: str | None = None, retries: int = 1, cpus: float = 1.0,
                  local_cpus: int | None = None) -> SerialExecutor | RayExecutor:
    """The executor named ``name`` ("serial" or "ray"); ValueError naming the valid ones."""
    if name not in EXECUTORS:
        raise ValueError(f"--executor {name!r}: choose one of {', '.join(EXECUTORS)}")
    if not isinstance(retries, int) or not 0 <= retries <= 10:
        raise ValueError(f"--retries must be an integer in 0-10, got {retries!r}")
    if name == "serial":
        if address is not None:
            raise ValueError("--address names a Ray cluster: give it with --executor ray")
        return SerialExecutor(retries=retries)
    if not 0 < cpus <= 256:
        raise ValueError(f"--cpus-per-trial must be in (0, 256], got {cpus!r}")
    return RayExecutor(address=address, cpus=cpus, retries=retries, local_cpus=local_cpus)
