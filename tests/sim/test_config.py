import pytest

from ldvrl_bench.sim import EnvConfig, RewardConfig, TrackingEnv


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("n_obstacles", -1),
        ("frame_width", 0),
        ("frame_height", -72),
        ("n_frames", 0),
        ("max_depth_m", -5.0),
        ("fov_deg", 200.0),
        ("success_steps", 0),
        ("max_steps", 0),
        ("target_speed_mps", 0.0),
        ("target_kind", "tank"),
        ("mirror_path", "sometimes"),
        ("area_m", (100.0, -3.0)),
        ("world_seed", -2),
        ("speed_jitter", 1.5),
        ("lost_after_steps", 0),
    ],
)
def test_invalid_env_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        EnvConfig(**{field: value})


@pytest.mark.parametrize("fraction", [0.0, 1.0, -0.2, 1.5])
def test_band_fraction_outside_open_unit_interval(fraction):
    with pytest.raises(ValueError, match="center_band_fraction"):
        RewardConfig(center_band_fraction=fraction)


def test_frames_must_fit_in_action_duration():
    with pytest.raises(ValueError, match="action_duration_s"):
        EnvConfig(n_frames=10, frame_interval_s=0.1, action_duration_s=0.5)


def test_unknown_override_is_rejected():
    with pytest.raises(ValueError, match="unknown field"):
        EnvConfig().replace(no_such_thing=1)


def test_unknown_obs_mode_is_rejected():
    with pytest.raises(ValueError, match="obs_mode"):
        TrackingEnv(obs_mode="thermal")


def test_config_round_trips_through_dict():
    cfg = EnvConfig(n_obstacles=7, reward=RewardConfig(center_band_fraction=0.3))
    again = EnvConfig.from_dict(cfg.to_dict())
    assert again == cfg
