import numpy as np
import pytest

from ldvrl_bench.sim import EnvConfig, TargetPath


def _turn_counts(path):
    turns = path.turns()
    return sum(t > 1 for t in turns), sum(t < -1 for t in turns), sum(turns)


def test_path_has_eight_left_and_eight_right_turns_and_closes():
    path = TargetPath()
    left, right, total = _turn_counts(path)
    assert (left, right) == (8, 8)
    assert total == pytest.approx(-360.0)  # one clockwise loop
    assert np.allclose(path.position(0.0), path.position(path.length))


def test_mirrored_path_turns_the_other_way():
    left, right, total = _turn_counts(TargetPath(mirrored=True))
    assert (left, right) == (8, 8)
    assert total == pytest.approx(360.0)


def test_path_fits_the_default_area():
    cfg = EnvConfig()
    v = TargetPath().vertices
    assert np.all(np.abs(v[:, 0]) < cfg.area_m[0] / 2)
    assert np.all(np.abs(v[:, 1]) < cfg.area_m[1] / 2)
    assert cfg.area_m[0] * cfg.area_m[1] == pytest.approx(11_500)


def test_positions_move_at_unit_speed_along_the_path():
    path = TargetPath()
    a, b = path.position(10.0), path.position(11.0)
    assert np.linalg.norm(b - a) == pytest.approx(1.0)
    assert path.distance_to(path.position(123.4)) == pytest.approx(0.0, abs=1e-9)
