import json

from PIL import Image
from typer.testing import CliRunner

from ldvrl_bench.cli import app

runner = CliRunner()


def test_rollout_servo_json():
    res = runner.invoke(app, ["env", "rollout", "--policy", "servo", "--episodes", "2", "--seed", "3", "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.output)
    assert [e["seed"] for e in data["episodes"]] == [3, 4]
    for e in data["episodes"]:
        assert 1 <= e["length"] <= 100
        assert e["outcome"] in {"success", "collision", "lost", "out_of_bounds", "truncated"}
    assert 0.0 <= data["summary"]["success_rate"] <= 1.0


def test_rollout_table_and_gif(tmp_path):
    gif = tmp_path / "ep.gif"
    res = runner.invoke(app, ["env", "rollout", "--policy", "random", "--episodes", "1", "--gif", str(gif)])
    assert res.exit_code == 0, res.output
    assert "random policy" in res.output
    im = Image.open(gif)
    assert im.n_frames >= 2 and im.size[0] > 3 * 128


def test_rollout_unknown_policy_is_a_clear_error():
    res = runner.invoke(app, ["env", "rollout", "--policy", "psychic"])
    assert res.exit_code != 0
    assert "unknown baseline policy" in res.output


def test_map_writes_a_png(tmp_path):
    out = tmp_path / "map.png"
    res = runner.invoke(app, ["env", "map", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert Image.open(out).size[0] > 300


def test_bench_env_json_keys(tmp_path):
    out = tmp_path / "bench.json"
    res = runner.invoke(app, ["bench", "env", "--steps", "20", "--json", "--out", str(out)])
    assert res.exit_code == 0, res.output
    data = json.loads(res.output)
    for key in ("steps_per_s", "frames_per_s", "renderer_frames_per_s"):
        assert data[key] > 0
    assert data["frames"] >= 5 * 20
    record = json.loads(out.read_text())
    assert record["kind"] == "bench-env" and record["seed"] == 0 and "cpu_model" in record["machine"]
    assert record["config"]["env"]["n_frames"] == 5
