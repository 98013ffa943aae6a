"""A tiny synthetic detection dataset in the layout ``ldvrl-bench dataset detect`` writes (datasets/README.md).

A red rectangle (the "target", nearer in depth) on a noisy background; every fourth frame has no target.
Deterministic from its seed. For the training tests, which must not wait for the simulator.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

SPLITS = {"train": 0, "val": 1, "test": 2}


def write_tiny_dataset(root: Path, n_per_split: dict[str, int] | None = None, seed: int = 0,
                       size: tuple[int, int] = (128, 72)) -> Path:
    """Write the dataset under ``root`` and return ``root``."""
    n_per_split = n_per_split or {"train": 16, "val": 8, "test": 8}
    w, h = size
    rng = np.random.default_rng(seed)
    stem = 0
    counts = {}
    (root / "annotations").mkdir(parents=True, exist_ok=True)
    for split, n in n_per_split.items():
        coco: dict = {"images": [], "annotations": [], "categories": [{"id": 1, "name": "target"}]}
        for kind in ("rgb", "depth"):
            (root / kind / "images" / split).mkdir(parents=True, exist_ok=True)
            (root / kind / "labels" / split).mkdir(parents=True, exist_ok=True)
        for i in range(n):
            rgb = rng.integers(60, 120, size=(h, w, 3), dtype=np.uint8)
            depth = np.full((h, w), 200, dtype=np.uint8)
            depth[h // 2:] = np.linspace(120, 250, h - h // 2, dtype=np.uint8)[:, None]
            label = ""
            if i % 4 != 3:
                bw, bh = int(rng.integers(6, 30)), int(rng.integers(6, 24))
                x1, y1 = int(rng.integers(0, w - bw + 1)), int(rng.integers(0, h - bh + 1))
                rgb[y1:y1 + bh, x1:x1 + bw] = (220, 30, 30)
                depth[y1:y1 + bh, x1:x1 + bw] = 40
                label = f"0 {(x1 + bw / 2) / w:.6f} {(y1 + bh / 2) / h:.6f} {bw / w:.6f} {bh / h:.6f}\n"
                coco["annotations"].append({"id": len(coco["annotations"]) + 1, "image_id": stem + 1,
                                            "category_id": 1, "bbox": [x1, y1, bw, bh], "area": bw * bh,
                                            "iscrowd": 0})
            name = f"{stem:06d}"
            coco["images"].append({"id": stem + 1, "file_name": f"{name}.png", "width": w, "height": h})
            cv2.imwrite(str(root / "rgb" / "images" / split / f"{name}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
            cv2.imwrite(str(root / "depth" / "images" / split / f"{name}.png"), depth)
            for kind in ("rgb", "depth"):
                (root / kind / "labels" / split / f"{name}.txt").write_text(label, encoding="utf-8")
            stem += 1
        counts[split] = n
        (root / "annotations" / f"{split}.json").write_text(json.dumps(coco), encoding="utf-8")
    manifest = {"format": "ldvrl-detect-dataset v1", "classes": ["target"], "image_size": [w, h],
                "inputs": ["rgb", "depth"], "seed": seed, "n_images": counts,
                "world_seeds": {s: [SPLITS[s]] for s in n_per_split}, "files": {}}
    (root / "manifest.json").write_text(json.dumps(manifest), encoding="utf-8")
    return root
