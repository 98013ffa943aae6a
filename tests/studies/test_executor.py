"""The executors: the serial one and a local Ray instance run the same trial function, retry a failing trial
a bounded number of times, and report (never drop) one that keeps failing."""

import sys
from pathlib import Path

import pytest

from ldvrl_bench.studies.executor import RayExecutor, SerialExecutor, make_executor


def flaky(task):
    """Fails the first time it sees a task whose marker file is missing, then succeeds (works across processes)."""
    marker = Path(task["marker"])
    if task.get("always_fail"):
        raise RuntimeError(f"{task['name']} is broken")
    if not marker.exists():
        marker.write_text("seen")
        raise RuntimeError(f"{task['name']} failed once")
    return {"name": task["name"], "value": task["x"] * 2}


def _run(executor, tasks):
    done, failed = {}, {}
    executor.run(tasks, flaky, lambda t, r: done.__setitem__(t["name"], r),
                 lambda t, err, n: failed.__setitem__(t["name"], (err, n)))
    return done, failed


def _tasks(tmp_path):
    return [{"name": "a", "x": 1, "marker": str(tmp_path / "a")},
            {"name": "b", "x": 5, "marker": str(tmp_path / "b")},
            {"name": "c", "x": 0, "marker": str(tmp_path / "c"), "always_fail": True}]


def test_serial_retries_then_reports(tmp_path):
    done, failed = _run(SerialExecutor(retries=2), _tasks(tmp_path))
    assert done == {"a": {"name": "a", "value": 2, "attempts": 2}, "b": {"name": "b", "value": 10, "attempts": 2}}
    assert failed == {"c": ("RuntimeError: c is broken", 3)}


def test_serial_without_retries_reports_the_first_failure(tmp_path):
    done, failed = _run(SerialExecutor(retries=0), _tasks(tmp_path))
    assert done == {} and failed == {"a": ("RuntimeError: a failed once", 1), "b": ("RuntimeError: b failed once", 1),
                                     "c": ("RuntimeError: c is broken", 1)}


@pytest.mark.slow
def test_a_local_ray_instance_gives_the_same_results(tmp_path):
    cloudpickle = pytest.importorskip("ray.cloudpickle")
    cloudpickle.register_pickle_by_value(sys.modules[flaky.__module__])  # a test module is not importable there
    ex = RayExecutor(retries=2, cpus=1, local_cpus=2)
    try:
        done, failed = _run(ex, _tasks(tmp_path))
    finally:
        ex.shutdown()
    assert done == {"a": {"name": "a", "value": 2, "attempts": 2}, "b": {"name": "b", "value": 10, "attempts": 2}}
    assert failed == {"c": ("RuntimeError: c is broken", 3)}


@pytest.mark.parametrize(("kwargs", "says"), [
    ({"name": "slurm"}, "--executor 'slurm': choose one of serial, ray"),
    ({"name": "serial", "address": "127.0.0.1:6379"}, "--address names a Ray cluster"),
    ({"name": "ray", "retries": 11}, "--retries must be an integer in 0-10, got 11"),
    ({"name": "ray", "cpus": 0}, "--cpus-per-trial must be in (0, 256], got 0"),
])
def test_bad_executor_options_are_refused(kwargs, says):
    name = kwargs.pop("name")
    with pytest.raises(ValueError) as e:
        make_executor(name, **kwargs)
    assert says in str(e.value)
