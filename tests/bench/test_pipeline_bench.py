"""The pipeline benchmark's matrix, its JSON schema on a tiny run (with a failing row recorded), its outputs."""

from __future__ import annotations

import csv
import json

import pytest
from typer.testing import CliRunner

from ldvrl_bench.bench import pipeline as pb
from ldvrl_bench.bench.frames_sample import synthetic_sample
from ldvrl_bench.cli import app

TINY = pb.PipelineTiming(warmup=2, min_runs=6, min_time_s=0.0, max_runs=6, rounds=2)
BROKEN = pb.PipelineRow(pb.Pipeline("broken", "depth", "no-such-detector", "stack", "fails to build"), "ort", "numpy")


def test_the_matrix_holds_every_pipeline_backend_and_detector_backend():
    rows = pb.pipeline_rows()
    assert [r.label for r in rows] == [
        "proposed [ort]", "proposed [torch]",
        "alternative [ort det=ort]", "alternative [torch det=ort]",
        "alternative [ort det=opencv]", "alternative [torch det=opencv]",
        "conventional [ort det=ort]", "conventional [torch det=ort]",
        "conventional [ort det=opencv]", "conventional [torch det=opencv]",
        "proposed-lstm [ort]", "proposed-lstm [torch]", "proposed-rgb [ort]", "proposed-rgb [torch]",
        # Ultralytics' YOLO11n runs on ORT only (a trained ONNX): one detector backend, even with opencv asked for
        "alternative-yolo11n [ort det=ort]", "alternative-yolo11n [torch det=ort]"]
    conv = pb.PIPELINES["conventional"]
    assert (conv.frames, conv.detector, conv.encoder) == ("rgb", "yolov4", "lstm")
    prop = pb.PIPELINES["proposed"]
    assert (prop.frames, prop.detector, prop.encoder) == ("depth", "seg", "stack")
    assert len(pb.pipeline_rows(["alternative"], ["ort"], ["opencv"])) == 1


@pytest.mark.parametrize("kwargs, message", [
    ({"names": ["fastest"]}, "unknown pipeline 'fastest'; valid: proposed, alternative"),
    ({"backends": ["tensorrt"]}, "unknown policy backend 'tensorrt'; valid: ort, torch"),
    ({"detector_backends": ["cuda"]}, "unknown detector backend 'cuda'; valid: ort, opencv"),
])
def test_bad_row_selections_name_the_valid_ones(kwargs, message):
    with pytest.raises(ValueError, match=message):
        pb.pipeline_rows(**kwargs)


@pytest.fixture(scope="module")
def tiny_run():
    rows = [*pb.pipeline_rows(["proposed"]), BROKEN]
    return pb.run_pipeline_bench(rows, timing=TINY, sample=synthetic_sample(8), quick_floor=True)


def test_json_schema_and_the_failing_row_is_recorded(tiny_run):
    res = json.loads(json.dumps(tiny_run))  # JSON-serialisable as it stands
    assert res["trained"] is False and "untrained" in res["note"]
    names = [(r["name"], r["backend"]) for r in res["pipelines"]]
    assert names == [("proposed", "ort"), ("proposed", "torch"), ("broken", "ort")]
    for r in res["pipelines"][:2]:
        assert r["error"] is None and r["n"] == 6
        assert 0 < r["p50_ms"] <= r["p90_ms"] <= r["p99_ms"]
        assert set(r["stages"]) == {"ingest", "detect", "preprocess", "infer", "other"}
        assert all(v["p50_ms"] >= 0 for v in r["stages"].values())
        assert r["floor_ms"] > 0 and r["p50_over_floor"] == pytest.approx(r["p50_ms"] / r["floor_ms"])
    broken = res["pipelines"][2]
    assert broken["p50_ms"] is None and broken["stages"] == {}
    assert "unknown detector 'no-such-detector'" in broken["error"]
    assert res["ratios"]["torch/ort (proposed)"] == pytest.approx(
        res["pipelines"][1]["p50_ms"] / res["pipelines"][0]["p50_ms"])
    assert res["ratios"]["conventional/proposed (ort, det ort)"] is None  # not run


def test_outputs_table_csv_chart(tmp_path, tiny_run):
    from ldvrl_runtime.provenance import result_record

    paths = pb.write_outputs(tmp_path, result_record("bench-pipeline", tiny_run))
    assert sorted(p.name for p in paths) == ["pipeline.csv", "pipeline.json", "pipeline.md", "pipeline.png"]
    rows = list(csv.DictReader(open(tmp_path / "pipeline.csv", encoding="utf-8")))
    assert [r["name"] for r in rows] == ["proposed", "proposed", "broken"]
    assert rows[2]["p50_ms"] == "" and "unknown detector" in rows[2]["error"]
    md = (tmp_path / "pipeline.md").read_text()
    assert "untrained" in md and "| proposed | ort |" in md and "## Floor" in md
    assert (tmp_path / "pipeline.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_json_has_the_pipelines_schema():
    r = CliRunner().invoke(app, ["bench", "pipeline", "--json", "--pipelines", "proposed", "--backends", "ort",
                                 "--min-time", "0", "--rounds", "1", "--no-floor"])
    assert r.exit_code == 0, r.output
    res = json.loads(r.output)
    (row,) = res["pipelines"]
    assert {"name", "backend", "p50_ms", "p90_ms", "p99_ms", "stages"} <= set(row)
    assert (row["name"], row["backend"]) == ("proposed", "ort") and "samples_ms" not in row


def test_cli_bad_selection_is_one_line():
    r = CliRunner().invoke(app, ["bench", "pipeline", "--pipelines", "proposed,fast"])
    assert r.exit_code == 2
    assert r.output.strip().splitlines() == ["error: unknown pipeline 'fast'; valid: proposed, alternative, "
                                             "conventional, proposed-lstm, proposed-rgb, alternative-yolo11n"]
