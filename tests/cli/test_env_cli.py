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


def _lines(text):
    return [line for line in text.splitlines() if line.strip()]


def test_rollout_unknown_policy_is_one_line_naming_the_valid_ones():
    res = runner.invoke(app, ["env", "rollout", "--policy", "psychic"])
    assert res.exit_code == 2
    assert _lines(res.output) == ["error: unknown baseline policy 'psychic': choose one of ('random', 'servo')"]


def test_rollout_refuses_to_overwrite_a_gif_unless_forced(tmp_path):
    gif = tmp_path / "ep.gif"
    gif.write_bytes(b"the user's own file")
    res = runner.invoke(app, ["env", "rollout", "--policy", "random", "--episodes", "1", "--gif", str(gif)])
    assert res.exit_code == 2
    assert _lines(res.output) == [f"error: --gif {gif} exists; pass --force to replace it"]
    assert gif.read_bytes() == b"the user's own file"
    res = runner.invoke(app, ["env", "rollout", "--policy", "random", "--episodes", "1", "--gif", str(gif),
                              "--force"])
    assert res.exit_code == 0, res.output
    assert Image.open(gif).n_frames >= 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ep.gif"]  # no temp file left


def test_rollout_gif_must_be_a_gif(tmp_path):
    res = runner.invoke(app, ["env", "rollout", "--episodes", "1", "--gif", str(tmp_path / "ep.png")])
    assert res.exit_code == 2
    assert _lines(res.output) == [f"error: --gif must name a .gif file, got '{tmp_path / 'ep.png'}'"]
    assert list(tmp_path.iterdir()) == []


def test_map_writes_a_png(tmp_path):
    out = tmp_path / "map.png"
    res = runner.invoke(app, ["env", "map", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert Image.open(out).size[0] > 300


def test_map_refuses_to_overwrite_unless_forced(tmp_path):
    out = tmp_path / "map.png"
    out.write_bytes(b"mine")
    res = runner.invoke(app, ["env", "map", "--out", str(out)])
    assert res.exit_code == 2
    assert _lines(res.output) == [f"error: --out {out} exists; pass --force to replace it"]
    assert out.read_bytes() == b"mine"
    res = runner.invoke(app, ["env", "map", "--out", str(out), "--force"])
    assert res.exit_code == 0, res.output
    assert Image.open(out).format == "PNG"


def test_map_writes_svg_and_refuses_other_formats(tmp_path):
    res = runner.invoke(app, ["env", "map", "--out", str(tmp_path / "map.svg")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "map.svg").read_text().lstrip().startswith("<?xml")
    res = runner.invoke(app, ["env", "map", "--out", str(tmp_path / "map.bmp")])
    assert res.exit_code == 2
    assert _lines(res.output) == [f"error: --out must end in one of ['.png', '.pdf', '.svg'], got "
                                  f"'{tmp_path / 'map.bmp'}'"]


def test_map_default_writes_under_the_gitignored_out_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(app, ["env", "map"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "out" / "map.png").is_file()
    assert _lines(res.output) == ["wrote out/map.png"]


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
