"""A contact sheet of one scene: each view's RGB, colour-mapped depth and labelled visible masks."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np

from mv6d.data.format import SceneRecord


def mask_overlay(rgb: np.ndarray, masks: np.ndarray, alpha: float = 0.55) -> np.ndarray:
    """Blend one colour per object over an image.

    Args:
        rgb: (H, W, 3) uint8 image.
        masks: (K, H, W) bool visible masks.
        alpha: Opacity of the mask colours.

    Returns:
        (H, W, 3) uint8 image.
    """
    import matplotlib

    colours = (np.asarray(matplotlib.colormaps["tab20"].colors)[: max(len(masks), 1)] * 255).astype(np.float32)
    out = rgb.astype(np.float32)
    for k, mask in enumerate(masks):
        out[mask] = (1 - alpha) * out[mask] + alpha * colours[k % len(colours)]
    return out.clip(0, 255).astype(np.uint8)


def save_contact_sheet(scene: SceneRecord, names: Mapping[int, str], out: Path, title: str | None = None) -> Path:
    """Write a PNG with one row per view: RGB, depth (metres, turbo colour map), masks with names.

    Args:
        scene: The scene to show.
        names: obj_id -> object name, for the labels.
        out: PNG file to write (its folder is created).
        title: Figure title; default "scene N".
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    V = scene.num_views
    fig, axes = plt.subplots(V, 3, figsize=(13.5, 3.5 * V), squeeze=False)
    valid = scene.depth_m[scene.depth_m > 0]
    vmin, vmax = (float(valid.min()), float(valid.max())) if valid.size else (0.0, 1.0)
    fract = scene.visib_fract()
    for v in range(V):
        axes[v, 0].imshow(scene.rgb[v])
        axes[v, 0].set_title(f"view {v}: RGB")
        depth = np.where(scene.depth_m[v] > 0, scene.depth_m[v], np.nan)
        im = axes[v, 1].imshow(depth, cmap="turbo", vmin=vmin, vmax=vmax)
        axes[v, 1].set_title(f"view {v}: depth [m]")
        fig.colorbar(im, ax=axes[v, 1], fraction=0.035)
        axes[v, 2].imshow(mask_overlay(scene.rgb[v], scene.masks_visib[v]))
        axes[v, 2].set_title(f"view {v}: visible masks")
        for k, obj_id in enumerate(scene.obj_ids):
            ys, xs = np.nonzero(scene.masks_visib[v, k])
            if len(xs) == 0:
                continue
            label = f"{names.get(int(obj_id), str(obj_id))} {100 * fract[v, k]:.0f}%"
            axes[v, 2].text(
                float(np.median(xs)), float(np.median(ys)), label, fontsize=6.5, ha="center", va="center",
                color="white", bbox={"facecolor": "black", "alpha": 0.55, "pad": 1.0, "linewidth": 0},
            )
        for ax in axes[v]:
            ax.set_axis_off()
    fig.suptitle(title or f"scene {scene.scene_id}", fontsize=13)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
