"""`evaluate --detector`: the alternative framework flown by the toolkit, equal to `ldvrl-run --detector`."""

from __future__ import annotations

import json

import pytest
from cli_output import one_line_error
from typer.testing import CliRunner

from ldvrl_bench.cli import app
from ldvrl_runtime.cli import app as run_app

runner = CliRunner(env={"COLUMNS": "250"})
FAST = ["--episodes", "2", "--seeds", "0", "--no-progress", "--n-boot", "100"]


def _evaluate(tmp_path, name, *args):
    out = tmp_path / f"{name}.json"
    res = runner.invoke(app, ["evaluate", *args, *FAST, "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout), json.loads(out.read_text())


def test_the_seg_detector_flies_exactly_the_envs_own_box_and_scores_perfectly(tmp_path):
    plain, plain_rec = _evaluate(tmp_path, "plain", "--policy", "servo")
    seg, seg_rec = _evaluate(tmp_path, "seg", "--policy", "servo", "--detector", "seg")
    fields = ("env_seed", "outcome", "length", "return")
    assert [{k: e[k] for k in fields} for e in seg_rec["results"]["episodes"]] == \
        [{k: e[k] for k in fields} for e in plain_rec["results"]["episodes"]]
    d = seg["detector"]
    assert d["model"] == "seg (segmentation)" and seg["config"]["detector"]["model"] == d["model"]
    assert (d["missed"], d["false_boxes"], d["iou_mean"], d["iou_p10"]) == (0, 0, 1.0, 1.0)
    # decisions: every step but the last of each episode, plus each reset's observation = the lengths
    assert d["decisions"] == sum(e["length"] for e in seg_rec["results"]["episodes"])
    assert [e["detector"]["env_seed"] for e in seg_rec["results"]["episodes"]] == \
        [e["env_seed"] for e in seg_rec["results"]["episodes"]]
    assert seg["per_source"][0]["summary"]["detector"]["decisions"] == d["decisions"]
    assert "detector" not in plain and "detector" not in plain["config"]


@pytest.fixture(scope="module")
def seeded_rgb_yolo():
    """The seeded untrained YOLOv4-tiny (RGB) in the test cache (conftest points the cache at a temp folder)."""
    from ldvrl_bench.yolo.files import ensure_model

    return ensure_model("yolov4-tiny", 1, "rgb", seed=0, onnx=True)


@pytest.mark.slow
def test_evaluate_and_ldvrl_run_fly_the_same_yolo_to_the_same_outcomes(tmp_path, seeded_rgb_yolo):
    # the shipped DQN (torch in evaluate, its ONNX export in ldvrl-run), an RGB YOLO under the depth policy,
    # the seeded weights in both (--detector-seed 0, so shipped trained files do not change the test)
    yolo = ["--detector", "yolov4-tiny", "--detector-input", "rgb", "--detector-seed", "0"]
    # ldvrl-run's sim flies the default world; evaluate flies a model in its training env unless told: the
    # shipped model trained with domain randomisation, so put the randomised axes back to the default world
    from ldvrl_bench.evaluation.suite import REFERENCE_ENV

    default_world = [a for k, v in REFERENCE_ENV.items() for a in ("--env-set", f"{k}={v}")]
    ev, ev_rec = _evaluate(tmp_path, "ev", "--run", "weights/dqn-depth-stack.pt", *default_world, *yolo)
    run_out = tmp_path / "run.json"
    res = runner.invoke(run_app, ["--model", "weights/dqn.onnx", *yolo, "--episodes", "2", "--seeds", "0",
                                  "--no-progress", "--json", "--out", str(run_out)])
    assert res.exit_code == 0, res.output
    run_rec = json.loads(run_out.read_text())
    ours = [(e["env_seed"], e["outcome"], e["length"], pytest.approx(e["return"], abs=1e-6))
            for e in ev_rec["results"]["episodes"]]
    theirs = [(e["env_seed"], e["outcome"], e["length"], e["return"]) for e in run_rec["results"]["per_episode"]]
    assert ours == theirs
    model = "yolov4-tiny (rgb, ort): seeded untrained (seed 0: boxes meaningless, for timing)"
    assert ev["detector"]["model"] == model and run_rec["config"]["detector_model"] == model
    # the policy flew the detector's boxes, not the true ones: an untrained YOLO is far from the target's box
    assert ev["detector"]["decisions"] == run_rec["results"]["decisions"]
    assert ev["detector"]["iou_mean"] is None or ev["detector"]["iou_mean"] < 0.5


@pytest.mark.parametrize(("args", "needle"), [
    (["--detector", "sonar"], "unknown detector 'sonar'; choose from seg, yolov4-tiny, yolov4"),
    (["--detector", "yolov4-tiny", "--detector-input", "thermal"],
     "detector 'yolov4-tiny' reads depth or rgb frames, got input 'thermal'"),
    (["--detector", "yolov4-tiny", "--detector-backend", "tensorrt"],
     "detector 'yolov4-tiny' runs on backend ort or opencv, got 'tensorrt'"),
    (["--detector-seed", "0"], "--detector-seed need(s) --detector"),
    (["--detector", "yolov4-tiny", "--detector-onnx", "gone.onnx"], "--detector-onnx gone.onnx does not exist"),
])
def test_bad_detector_options_are_one_line(args, needle, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    msg = one_line_error(runner.invoke(app, ["evaluate", "--policy", "servo", *args, *FAST]))
    assert needle in msg
    assert list(tmp_path.iterdir()) == []


def test_a_detector_with_a_suite_is_refused():
    msg = one_line_error(runner.invoke(app, ["evaluate", "--policy", "servo", "--suite", "smoke", "--detector", "seg"]))
    assert "--detector does not apply with --suite" in msg


def test_ldvrl_run_refuses_a_bad_detector_input_in_one_line():
    msg = one_line_error(runner.invoke(run_app, ["--model", "weights/dqn.onnx", "--detector", "yolov4-tiny",
                                                 "--detector-input", "thermal"]))
    assert "detector 'yolov4-tiny' reads depth or rgb frames, got input 'thermal'" in msg
