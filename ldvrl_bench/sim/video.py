"""Pictures of the world: GIF frames of an episode and the top-view map (paper Fig. 5)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ldvrl_bench.sim.config import EnvConfig
from ldvrl_bench.sim.path import TargetPath
from ldvrl_bench.sim.world import plan_obstacles
from ldvrl_runtime.fileio import atomic_open
from ldvrl_runtime.frames import normalize_depth


def _upscale(img: np.ndarray, k: int) -> np.ndarray:
    return np.repeat(np.repeat(img, k, axis=0), k, axis=1)


def episode_frame(obs: dict[str, np.ndarray], target_id: int, chase: np.ndarray | None,
                  scale: int = 3) -> np.ndarray:
    """One animation frame: newest depth (grey, near = bright), segmentation with the box, chase view."""
    depth = obs["depth_frames"][-1]
    grey = ((1.0 - normalize_depth(depth)) * 255).astype(np.uint8)
    depth_rgb = np.repeat(grey[..., None], 3, axis=2)
    seg = obs["seg_frames"][-1]
    seg_rgb = np.full((*seg.shape, 3), 40, np.uint8)
    seg_rgb[seg >= 0] = (90, 90, 90)
    seg_rgb[seg == target_id] = (230, 40, 40)
    box = obs["bounding_box"]
    if box[2] > box[0]:
        x1, y1, x2, y2 = (int(v) for v in box)
        for img in (depth_rgb, seg_rgb):
            img[y1, x1:x2] = img[y2 - 1, x1:x2] = (40, 230, 40)
            img[y1:y2, x1] = img[y1:y2, x2 - 1] = (40, 230, 40)
    panels = [_upscale(depth_rgb, scale), _upscale(seg_rgb, scale)]
    h = panels[0].shape[0]
    if chase is not None:
        from PIL import Image

        w = int(round(chase.shape[1] * h / chase.shape[0]))
        panels.append(np.asarray(Image.fromarray(chase).resize((w, h), Image.Resampling.BILINEAR)))
    return np.concatenate(panels, axis=1)


def write_gif(path: str | Path, frames: list[np.ndarray], fps: float = 4.0) -> Path:
    """Write frames (H, W, 3) uint8 as an animated GIF (atomically: a killed write leaves no half file)."""
    from PIL import Image

    if not frames:
        raise ValueError("write_gif needs at least one frame")
    imgs = [Image.fromarray(f) for f in frames]
    with atomic_open(path, "wb") as fh:
        imgs[0].save(fh, format="GIF", save_all=True, append_images=imgs[1:], duration=int(1000 / fps), loop=0)
    return Path(path)


MAP_FORMATS = (".png", ".pdf", ".svg")


def draw_map(out: str | Path, world_seed: int = 0, mirrored: bool = False) -> Path:
    """Top view of the world of ``world_seed`` (default config): area, obstacles, path, legs 1-4."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle


    cfg = EnvConfig()
    path = TargetPath(scale=cfg.path_scale, mirrored=mirrored)
    obstacles = plan_obstacles(cfg.area_m, path, cfg.n_obstacles, cfg.obstacle_clearance_m, world_seed)
    fig, ax = plt.subplots(figsize=(7, 6.3))
    hx, hy = cfg.area_m[0] / 2, cfg.area_m[1] / 2
    ax.add_patch(Rectangle((-hx, -hy), 2 * hx, 2 * hy, fill=False, lw=2, color="k"))
    colors = {"box": "#888888", "cylinder": "#8c6d46", "sphere": "#7f86a0", "tree": "#3f8f3f"}
    for o in obstacles:
        ax.add_patch(Circle((o.x, o.y), o.radius, color=colors[o.kind], alpha=0.8))
    loop = np.vstack([path.vertices, path.vertices[:1]])
    ax.plot(loop[:, 0], loop[:, 1], "r-", lw=2, label="target path")
    ax.plot(*path.vertices[0], "ro", ms=8)
    n = len(path.vertices) // 4
    for leg in range(4):
        mid = path.vertices[leg * n: (leg + 1) * n].mean(axis=0)
        ax.annotate(str(leg + 1), mid * 0.8, fontsize=16, color="darkred", ha="center", va="center")
    for kind, c in colors.items():
        ax.plot([], [], "o", color=c, label=kind)
    ax.set_aspect("equal")
    ax.set_xlim(-hx - 3, hx + 3)
    ax.set_ylim(-hy - 3, hy + 3)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    turns = path.turns()
    ax.set_title(f"world seed {world_seed}: {cfg.area_m[0]:.0f} x {cfg.area_m[1]:.0f} m, "
                 f"{len(obstacles)} obstacles, {sum(t < 0 for t in turns)} right / {sum(t > 0 for t in turns)} "
                 "left turns")
    ax.legend(loc="upper right", fontsize=8)
    p = Path(out)
    fig.tight_layout()
    with atomic_open(p, "wb") as fh:
        fig.savefig(fh, format=p.suffix.lstrip(".").lower() if p.suffix.lower() in MAP_FORMATS else "png", dpi=100)
    plt.close(fig)
    return p
