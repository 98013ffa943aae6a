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
        ("obstacle_jitter", 1.0),
        ("obstacle_jitter", -0.1),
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


@pytest.mark.parametrize(("field", "value"), [
    ("lost_reward", -0.5),  # above the floor (-0.9): losing the target would beat a bad step
    ("lost_reward", -0.89),
    ("collision_reward", 0.0),
    ("collision_reward", float("nan")),
    ("lost_reward", float("-inf")),
    ("collision_reward", "-10"),
])
def test_terminal_reward_must_be_finite_and_at_most_the_floor(field, value):
    with pytest.raises(ValueError) as e:
        RewardConfig(**{field: value})
    assert str(e.value) == f"RewardConfig.{field} must be a finite number <= penalty_floor (-0.9), got {value!r}"


def test_terminal_reward_may_cost_more_than_minus_one():
    cfg = RewardConfig(lost_reward=-10.0, collision_reward=-0.9)  # -0.9: exactly the floor is allowed
    assert (cfg.lost_reward, cfg.collision_reward) == (-10.0, -0.9)
    assert EnvConfig().replace(reward={"lost_reward": -10.0}).reward.lost_reward == -10.0


@pytest.mark.parametrize(("n", "jitter", "expect"), [(40, 0.0, (40, 40)), (50, 0.6, (20, 80)), (4, 0.25, (3, 5)),
                                                     (10, 0.99, (0, 20)), (0, 0.5, (0, 0))])
def test_obstacle_count_range_is_n_times_one_plus_minus_the_jitter(n, jitter, expect):
    assert EnvConfig(n_obstacles=n, obstacle_jitter=jitter).obstacle_count_range == expect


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


def test_from_dict_rebuilds_the_json_form():
    from ldvrl_runtime.actions import ActionSpeeds

    d = {"area_m": [80, 60], "speeds": {"horizontal_mps": 3}, "reward": {"variant": "paper"}, "n_obstacles": 5}
    cfg = EnvConfig.from_dict(d)
    assert cfg.area_m == (80.0, 60.0) and type(cfg.area_m) is tuple and type(cfg.area_m[0]) is float
    assert cfg.speeds == ActionSpeeds(horizontal_mps=3.0, vertical_mps=1.0, yaw_rate_dps=45.0)
    assert cfg.reward == RewardConfig(variant="paper")
    assert cfg.n_obstacles == 5 and cfg.max_steps == 100  # missing keys take their defaults


def test_from_dict_names_an_unknown_key_and_the_valid_ones():
    with pytest.raises(ValueError) as e:
        EnvConfig.from_dict({"n_obstacle": 3})
    msg = str(e.value)
    assert msg.startswith("EnvConfig: unknown field(s) ['n_obstacle']; valid fields: ['action_duration_s', ")
    assert "'n_obstacles'" in msg


@pytest.mark.parametrize(("changes", "message"), [
    ({"n_obstacles": "5"}, "EnvConfig.n_obstacles must be an integer, got '5'"),
    ({"n_obstacles": True}, "EnvConfig.n_obstacles must be an integer, got True"),
    ({"fov_deg": "wide"}, "EnvConfig.fov_deg must be a number, got 'wide'"),
    ({"area_m": [1.0, 2.0, 3.0]}, "EnvConfig.area_m must have 2 items, got 3: [1.0, 2.0, 3.0]"),
    ({"reward": {"varient": "paper"}}, "EnvConfig.reward: unknown field(s) ['varient']; valid fields: "),
])
def test_replace_type_checks_each_change(changes, message):
    with pytest.raises(ValueError) as e:
        EnvConfig().replace(**changes)
    assert str(e.value).startswith(message)


def test_replace_converts_like_from_dict():
    cfg = EnvConfig().replace(area_m=[90, 80], world_seed=None, fov_deg=60)
    assert cfg.area_m == (90.0, 80.0) and cfg.world_seed is None and type(cfg.fov_deg) is float
