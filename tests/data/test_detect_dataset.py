"""`ldvrl-bench dataset detect`: the layout of the dataset contract, labels = the env's box, determinism."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from cli_output import one_line_error
from typer.testing import CliRunner

from ldvrl_bench.cli import app
from ldvrl_bench.data.detect import (
    SPLITS,
    DetectDatasetConfig,
    LabelledFrame,
    _DatasetWriter,
    build_detect_dataset,
    content_digest,
    draw_world_seeds,
    flight_frames,
    frame_quotas,
    regenerate_command,
    source_quotas,
    split_worlds,
    yolo_label_line,
)
from ldvrl_runtime.detectors import Detection

# 12 frames in 3 worlds (one per split): 4 per world = 2 random poses + 1 servo + 1 DQN frame each
TINY = DetectDatasetConfig(n=12, seed=3, worlds=3, servo_fraction=0.25, dqn_fraction=0.25, flight_stride=1)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("detect") / "ds"
    return out, build_detect_dataset(TINY, out)


def sha_tree(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


# ------------------------------------------------------------------ the pieces, by hand
def test_split_worlds_by_hand():
    # val / test = round(0.15 * n), at least 1; train the rest
    assert split_worlds(60, (0.7, 0.15, 0.15)) == {"train": 42, "val": 9, "test": 9}  # 9.0 -> 9
    assert split_worlds(7, (0.7, 0.15, 0.15)) == {"train": 5, "val": 1, "test": 1}  # 1.05 -> 1
    assert split_worlds(3, (0.7, 0.15, 0.15)) == {"train": 1, "val": 1, "test": 1}  # 0.45 -> 0 -> 1
    with pytest.raises(ValueError, match="leave no training world"):
        split_worlds(2, (0.7, 0.15, 0.15))


def test_quotas_by_hand():
    assert frame_quotas(10, 3) == [4, 3, 3]
    assert frame_quotas(6000, 60) == [100] * 60
    assert source_quotas(100, 0.2, 0.2) == {"random_pose": 60, "servo_flight": 20, "dqn_flight": 20}
    assert source_quotas(4, 0.25, 0.25) == {"random_pose": 2, "servo_flight": 1, "dqn_flight": 1}
    assert source_quotas(1, 0.0, 1.0) == {"random_pose": 0, "servo_flight": 0, "dqn_flight": 1}


def test_world_seeds_are_distinct_and_seeded():
    a = draw_world_seeds(0, 50)
    assert len(set(a)) == 50 and all(0 <= s < 2**31 - 1 for s in a)
    assert draw_world_seeds(0, 50) == a
    assert draw_world_seeds(0, 10) == a[:10]  # more worlds extend the list, they do not reshuffle it
    assert draw_world_seeds(1, 10) != a[:10]


def test_yolo_label_line_by_hand():
    # box (10, 20) - (30, 56) in 128x72: cx = 20 / 128 = 0.15625, cy = 38 / 72 = 0.527777..., w = 20 / 128,
    # h = 36 / 72 = 0.5
    assert yolo_label_line(Detection(10, 20, 30, 56), 128, 72) == "0 0.156250 0.527778 0.156250 0.500000\n"
    # the whole frame: centre (0.5, 0.5), size (1, 1)
    assert yolo_label_line(Detection(0, 0, 128, 72), 128, 72) == "0 0.500000 0.500000 1.000000 1.000000\n"


def test_writer_encodes_depth_codes_and_rgb_in_rgb_order(tmp_path):
    cfg = DetectDatasetConfig(n=3, worlds=3)
    w = _DatasetWriter(tmp_path, cfg, 128, 72, 20.0)
    rgb = np.zeros((72, 128, 3), np.uint8)
    rgb[..., 0] = 200  # red
    depth = np.full((72, 128), 5.0, np.float32)
    depth[0, 0] = 25.0  # beyond the range: clipped to the max, code 255
    w.add("val", 7, LabelledFrame(rgb, depth, Detection(10, 20, 30, 56), 720, "random_pose", "around"))
    w.add("val", 7, LabelledFrame(rgb, depth, None, 0, "servo_flight", "servo"))
    back = cv2.imread(str(tmp_path / "rgb/images/val/000001.png"))[..., ::-1]
    np.testing.assert_array_equal(back, rgb)
    code = cv2.imread(str(tmp_path / "depth/images/val/000001.png"), cv2.IMREAD_UNCHANGED)
    # 5 m of 20: 255 * 0.25 = 63.75 -> 64; 25 m -> 255
    assert code.dtype == np.uint8 and code.shape == (72, 128)
    assert int(code[5, 5]) == 64 and int(code[0, 0]) == 255
    assert (tmp_path / "rgb/labels/val/000001.txt").read_text() == "0 0.156250 0.527778 0.156250 0.500000\n"
    assert (tmp_path / "depth/labels/val/000001.txt").read_text() == "0 0.156250 0.527778 0.156250 0.500000\n"
    assert (tmp_path / "rgb/labels/val/000002.txt").read_text() == ""  # no target: an empty file
    ann = w.coco["val"]["annotations"]
    assert ann == [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [10, 20, 20, 36], "area": 720, "iscrowd": 0}]
    assert [im["id"] for im in w.coco["val"]["images"]] == [1, 2]
    assert w.files["rgb/labels/val/000002.txt"] == hashlib.sha256(b"").hexdigest()


# ------------------------------------------------------------------ a whole tiny dataset
def test_layout_counts_and_splits(tiny):
    root, m = tiny
    assert m["format"] == "ldvrl-detect-dataset v1" and m["classes"] == ["target"]
    assert m["image_size"] == [128, 72] and m["inputs"] == ["depth", "rgb"]
    assert m["n_images"] == {"train": 4, "val": 4, "test": 4}
    assert m["sources"] == {"random_pose": 6, "servo_flight": 3, "dqn_flight": 3}
    ws = m["world_seeds"]
    assert [len(ws[s]) for s in SPLITS] == [1, 1, 1] and len({ws[s][0] for s in SPLITS}) == 3
    for s in SPLITS:
        for kind in ("rgb", "depth"):
            imgs = sorted(p.stem for p in (root / kind / "images" / s).iterdir())
            labels = sorted(p.stem for p in (root / kind / "labels" / s).iterdir())
            assert imgs == labels and len(imgs) == 4
        coco = json.loads((root / "annotations" / f"{s}.json").read_text())
        assert [im["world_seed"] for im in coco["images"]] == ws[s] * 4  # every frame of a split is from its worlds
        assert coco["categories"] == [{"id": 1, "name": "target"}]
    # stems are unique across splits: 000001 .. 000012
    stems = sorted(p.stem for s in SPLITS for p in (root / "rgb" / "images" / s).iterdir())
    assert stems == [f"{i:06d}" for i in range(1, 13)]
    assert (root / "box_sizes.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| train | 1 | 4 | 2 | 1 | 1 |" in (root / "README.md").read_text()


def test_coco_boxes_and_yolo_labels_agree(tiny):
    root, _ = tiny
    for s in SPLITS:
        coco = json.loads((root / "annotations" / f"{s}.json").read_text())
        boxes = {a["image_id"]: a for a in coco["annotations"]}
        for im in coco["images"]:
            text = (root / "rgb" / "labels" / s / im["file_name"].replace(".png", ".txt")).read_text()
            a = boxes.get(im["id"])
            assert (a is None) == (text == "") == (im["target_pixels"] == 0)
            if a is not None:
                x, y, w, h = a["bbox"]
                assert 0 <= x and 0 <= y and x + w <= 128 and y + h <= 72 and w >= 1 and h >= 1
                assert a["area"] == w * h
                assert text == yolo_label_line(Detection(x, y, x + w, y + h), 128, 72)
                assert im["target_pixels"] <= w * h


def test_manifest_files_are_the_files(tiny):
    root, m = tiny
    on_disk = sha_tree(root)
    del on_disk["manifest.json"]
    assert m["files"] == on_disk
    assert m["content_sha256"] == content_digest(on_disk)


def test_same_config_same_bytes_other_seed_other_bytes(tiny, tmp_path):
    root, m = tiny
    again = build_detect_dataset(TINY, tmp_path / "again")
    assert again["files"] == m["files"]  # images, labels, annotations, card, histogram: byte-identical
    a, b = sha_tree(root), sha_tree(tmp_path / "again")
    del a["manifest.json"], b["manifest.json"]  # the manifest alone carries a timestamp (provenance)
    assert a == b
    other = build_detect_dataset(DetectDatasetConfig(n=3, seed=4, worlds=3, servo_fraction=0, dqn_fraction=0),
                                 tmp_path / "other")
    assert other["world_seeds"]["train"] != m["world_seeds"]["train"]


def test_flight_labels_are_the_envs_own_boxes():
    """The dataset's label of a flight frame is exactly obs['bounding_box'] (same detector rule as the env)."""
    from ldvrl_bench.agents.baselines import ServoPolicy
    from ldvrl_bench.sim import TrackingEnv

    env = TrackingEnv(obs_mode="full", world_seed=5)
    seen: list[np.ndarray] = []
    servo = ServoPolicy()

    def policy(obs: dict) -> int:
        seen.append(obs["bounding_box"].copy())
        return servo(obs)

    try:
        frames = list(flight_frames(env, policy, "servo_flight", 8, 1, np.random.default_rng(0)))
    finally:
        env.close()
    # stride 1 keeps every observation: the reset's and those of steps 1..7; the policy saw the first 7 of them
    # (the episode stops as the 8th frame is taken, before the policy is asked again)
    assert len(frames) == 8 and len(seen) == 7
    for fr, box in zip(frames[:7], seen, strict=True):
        want = None if box[0] < 0 else tuple(float(v) for v in box)
        got = None if fr.box is None else (fr.box.x1, fr.box.y1, fr.box.x2, fr.box.y2)
        assert got == want
    assert any(fr.box is not None for fr in frames)


def test_every_frame_is_rendered_in_its_splits_world_the_dqn_flights_included(monkeypatch):
    """Every frame, of every source, is captured in the World built from the seed it is filed under. The
    shipped DQN was trained with a new world per episode (world_seed None): its flights must still be flown in
    the split's world, which the annotations alone (filed from the loop's seed) would not show."""
    import inspect

    import ldvrl_bench.data.detect as detect
    import ldvrl_bench.sim.env as sim_env

    real_world, real_run, real_poses = sim_env.World, detect.run_episode, detect.random_pose_frames

    class SeededWorld(real_world):
        def __init__(self, *args, **kwargs):
            self.built_from_seed = inspect.signature(real_world).bind(*args, **kwargs).arguments["seed"]
            super().__init__(*args, **kwargs)

    rendered: list[tuple[str, int]] = []  # (source, the seed of the World each frame came from)

    def run_episode(env, policy, seed, *, on_reset, on_step):
        before = len(on_reset.taken)
        out = real_run(env, policy, seed, on_reset=on_reset, on_step=on_step)
        rendered.extend([(on_reset.source, env.world.built_from_seed)] * (len(on_reset.taken) - before))
        return out

    def random_pose_frames(world, *args, **kwargs):
        for fr in real_poses(world, *args, **kwargs):
            rendered.append(("random_pose", world.built_from_seed))
            yield fr

    monkeypatch.setattr(sim_env, "World", SeededWorld)
    monkeypatch.setattr(detect, "run_episode", run_episode)
    monkeypatch.setattr(detect, "random_pose_frames", random_pose_frames)
    filed: list[tuple[str, str, int]] = []
    made = detect.generate_frames(TINY, lambda split, ws, fr: filed.append((split, fr.source, ws)))
    ws = made["world_seeds"]
    assert filed == [(s, src, ws[s][0]) for s in SPLITS
                     for src in ("random_pose", "random_pose", "servo_flight", "dqn_flight")]
    assert rendered == [(src, w) for _, src, w in filed]


def test_empty_poses_never_show_the_target(tmp_path):
    cfg = DetectDatasetConfig(n=9, seed=0, worlds=3, servo_fraction=0, dqn_fraction=0, empty_fraction=1.0,
                              occluded_fraction=0.0, distance_m=(2.0, 2.0), inputs=("rgb",))
    m = build_detect_dataset(cfg, tmp_path / "empty")
    assert m["recipes"]["empty"] == 9 and sum(m["empty_images"].values()) == 9
    assert m["inputs"] == ["rgb"] and not (tmp_path / "empty" / "depth").exists()


def test_an_existing_folder_with_files_is_never_overwritten(tmp_path):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "mine.txt").write_text("keep")
    with pytest.raises(ValueError, match="already holds files"):
        build_detect_dataset(DetectDatasetConfig(n=3, worlds=3), tmp_path / "full")
    assert (tmp_path / "full" / "mine.txt").read_text() == "keep"
    (tmp_path / "afile").write_text("")
    with pytest.raises(ValueError, match="is a file; name a folder"):
        build_detect_dataset(DetectDatasetConfig(n=3, worlds=3), tmp_path / "afile")


@pytest.mark.parametrize("kwargs, match", [
    ({"n": 2}, "n must be an integer >= 3"),
    ({"n": 10, "worlds": 11}, r"worlds must be an integer in \[3, n=10\]"),
    ({"worlds": 2}, r"worlds must be an integer in \[3, n=6000\]"),
    ({"inputs": ("rgb", "seg")}, "inputs must be distinct kinds"),
    ({"inputs": ()}, "inputs must be distinct kinds"),
    ({"split_fractions": (0.5, 0.25, 0.2)}, "sum to 1"),
    ({"servo_fraction": 0.6, "dqn_fraction": 0.5}, "servo_fraction \\+ dqn_fraction must be <= 1"),
    ({"empty_fraction": 1.5}, r"empty_fraction must be in \[0, 1\]"),
    ({"flight_stride": 0}, "flight_stride must be an integer >= 1"),
    ({"distance_m": (5.0, 2.0)}, "distance_m must be a range"),
])
def test_config_rejects_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DetectDatasetConfig(**kwargs)


def test_worlds_default_and_config_round_trip():
    assert DetectDatasetConfig(n=6000).n_worlds == 60  # 6000 // 100 = 60 = the cap
    assert DetectDatasetConfig(n=9000).n_worlds == 60
    assert DetectDatasetConfig(n=1000).n_worlds == 10
    assert DetectDatasetConfig(n=3).n_worlds == 3  # at least one world per split
    assert DetectDatasetConfig.from_dict(TINY.to_dict()) == TINY
    assert regenerate_command(DetectDatasetConfig(n=6000)) == \
        "ldvrl-bench dataset detect --n 6000 --seed 0 --input both --out DIR"


# ------------------------------------------------------------------ the command
def test_cli_writes_a_dataset(tmp_path):
    r = CliRunner().invoke(app, ["dataset", "detect", "--n", "3", "--worlds", "3", "--input", "rgb",
                                 "--out", str(tmp_path / "ds"), "--no-progress"])
    assert r.exit_code == 0, r.output
    assert r.output.startswith(f"wrote {tmp_path / 'ds'}: 3 images (train 1, val 1, test 1)")
    m = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    assert m["command"] == "ldvrl-bench dataset detect --n 3 --seed 0 --input rgb --worlds 3 --out DIR"


def test_cli_refuses_a_bad_input_kind(tmp_path):
    r = CliRunner().invoke(app, ["dataset", "detect", "--n", "3", "--input", "seg", "--out", str(tmp_path / "x")])
    assert r.exit_code == 2
    assert one_line_error(r) == "error: --input must be one of depth, rgb, both, got 'seg'"


def test_the_shipped_card_matches_the_generator():
    """datasets/detect-v1.json names a command the CLI still accepts for the config it describes."""
    card = json.loads((Path(__file__).parents[2] / "datasets" / "detect-v1.json").read_text())
    assert card["command"] == regenerate_command(DetectDatasetConfig(n=6000, seed=0))
    assert sum(card["n_images"].values()) == 6000 == sum(card["sources"].values())
    assert {s: len(v) for s, v in card["world_seeds"].items()} == split_worlds(60, (0.7, 0.15, 0.15))
    assert card["world_seeds"]["train"] + card["world_seeds"]["val"] + card["world_seeds"]["test"] == \
        draw_world_seeds(0, 60)
