"""Pose overlays drawn over a camera image: pure numpy / OpenCV functions, no OpenGL.

The rendering of posed meshes into id maps and depth lives elsewhere (``workbench.export``);
this module turns those maps into a figure:

- the estimated objects blended over the RGB image in their class colour (``alpha`` of the mesh
  colour, shaded by the rendered depth's normals), with a 2 px outline of the same colour;
- the ground-truth silhouettes as 1 px dashed outlines, white and black (``GT_COLOURS``);
- one label per object next to its projected centre (a dot in the class colour, white text on a
  dark box);
- a title band on top and a legend to the right of the view.

Images are RGB ``uint8``; pixel ``(u, v) = (column, row)`` as in ``mv6d/conventions.md``. Text is
drawn with OpenCV's Hershey font, which has ASCII glyphs only: other characters are replaced.

Layout of :func:`compose_overlay`: a title band of ``title_band_height(number of title lines)``
rows on top; below it the view (``H x W``) at column 0 and the legend (``LEGEND_WIDTH_PX`` wide)
to its right. :func:`compose_grid` puts panels (a title band over a view) side by side,
``GRID_GAP_PX`` apart, under one title band, with one legend on the right; the top-left pixel of
each view is given by :func:`grid_view_origin`.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

import cv2
import numpy as np

from mv6d.geometry.camera import Intrinsics
from mv6d.geometry.normals import normals_from_depth
from mv6d.metrics.accuracy import share_below

__all__ = [
    "GT_COLOURS",
    "GT_DASH_PX",
    "LEGEND_WIDTH_PX",
    "GRID_GAP_PX",
    "LegendEntry",
    "class_colour",
    "display_name",
    "shade_from_depth",
    "draw_poses",
    "layout_labels",
    "draw_labels",
    "legend_entries",
    "legend_panel",
    "title_band_height",
    "title_band",
    "compose_overlay",
    "grid_view_origin",
    "compose_grid",
    "summary_text",
]

# One fixed colour per obj_id 1..11 (tab10 without its grey, plus yellow and lime), RGB.
_PALETTE: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (188, 189, 34),
    (23, 190, 207),
    (255, 221, 0),
    (120, 255, 80),
)
GT_COLOURS: tuple[tuple[int, int, int], tuple[int, int, int]] = ((255, 255, 255), (0, 0, 0))
"""RGB colours of the ground-truth outlines: dashes alternate between them every ``GT_DASH_PX``
contour pixels, so the outline shows on dark and bright backgrounds alike."""
GT_DASH_PX = 4
LEGEND_WIDTH_PX = 270
"""Width of the legend panel right of the view."""
GRID_GAP_PX = 6
"""Columns of background between two grid panels."""

_BACKGROUND = (32, 32, 32)
_TEXT = (240, 240, 240)
_MUTED = (150, 150, 150)
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_TITLE_SCALE, _TITLE_LINE_PX, _TITLE_PAD_PX = 0.6, 24, 8
_LABEL_SCALE, _LABEL_PAD_PX, _LABEL_GAP_PX, _DOT_RADIUS_PX = 0.42, 3, 7, 3
_LEGEND_SCALE, _LEGEND_ROW_PX, _LEGEND_X_PX = 0.45, 22, 10
_MIN_SCALE = 0.3
_SHADE_MIN = 0.35  # shade of a surface seen edge-on; 1.0 facing the camera


@dataclass(frozen=True)
class LegendEntry:
    """One legend row: an object's colour, name and whether it was found."""

    obj_id: int
    name: str
    status: str
    """"found", "not found" (ground truth without an estimate) or "no GT" (estimate of a class
    that has no ground truth)."""


def class_colour(obj_id: int) -> tuple[int, int, int]:
    """The fixed RGB colour of an object class (obj_id 1..11 distinct; larger ids cycle)."""
    if isinstance(obj_id, bool) or not isinstance(obj_id, (int, np.integer)) or obj_id < 1:
        raise ValueError(f"obj_id must be an int >= 1, got {obj_id!r}")
    return _PALETTE[(int(obj_id) - 1) % len(_PALETTE)]


def display_name(name: str) -> str:
    """A YCB name for people: ``"003_cracker_box"`` -> ``"cracker box"`` (other names unchanged
    but for underscores)."""
    return re.sub(r"^\d+_", "", str(name)).replace("_", " ")


def _ascii(text: str) -> str:
    """``text`` with the characters the Hershey font lacks replaced (it has printable ASCII only)."""
    for old, new in (("\u00b7", "|"), ("\u2013", "-"), ("\u2014", "-"), ("\u00b0", " deg"), ("\u2264", "<=")):
        text = text.replace(old, new)
    return "".join(c if " " <= c <= "~" else "?" for c in text)


def _check_image(rgb: np.ndarray, name: str) -> np.ndarray:
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"{name} must be an (H, W, 3) uint8 image, got shape {rgb.shape} dtype {rgb.dtype}")
    return rgb


def _check_ids(ids: np.ndarray, shape: tuple[int, int], name: str) -> np.ndarray:
    ids = np.asarray(ids)
    if ids.shape != shape or not np.issubdtype(ids.dtype, np.integer):
        raise ValueError(f"{name} must be an {shape} integer id map, got shape {ids.shape} dtype {ids.dtype}")
    if ids.size and ids.min() < 0:
        raise ValueError(f"{name} must hold obj_ids >= 1 and 0 for none, got {int(ids.min())}")
    return ids


def shade_from_depth(depth_m: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Lambertian shade of a rendered depth map under a light at the camera.

    Args:
        depth_m: ``(H, W)`` depth, metres, 0 where nothing was rendered.
        intrinsics: the camera of the render.

    Returns:
        ``(H, W)`` float32 in ``[0.35, 1]``: ``0.35 + 0.65 cos(angle between the normal and the
        ray to the camera)``; 1 where the normal is undefined (no depth, silhouette edges).
    """
    normals = normals_from_depth(depth_m, intrinsics)
    u, v = np.meshgrid(np.arange(intrinsics.width, dtype=np.float32), np.arange(intrinsics.height, dtype=np.float32))
    rays = np.stack([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, np.ones_like(u)], -1)
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    cos = -np.einsum("hwc,hwc->hw", normals, rays)  # normals face the camera: cos >= 0
    shade = _SHADE_MIN + (1.0 - _SHADE_MIN) * np.clip(cos, 0.0, 1.0)
    return np.where(np.isfinite(cos), shade, 1.0).astype(np.float32)


def _contours(ids: np.ndarray, obj_id: int) -> Sequence[np.ndarray]:
    mask = np.ascontiguousarray(ids == obj_id, dtype=np.uint8)
    return cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)[0]


def draw_poses(
    rgb: np.ndarray, est_ids: np.ndarray, est_shade: np.ndarray, gt_ids: np.ndarray, alpha: float = 0.6
) -> np.ndarray:
    """Blend the estimated objects over an image and outline them and the ground truth.

    Args:
        rgb: ``(H, W, 3)`` uint8 camera image.
        est_ids: ``(H, W)`` int obj_id of the nearest estimated object at each pixel, 0 for none.
        est_shade: ``(H, W)`` float shade in [0, 1] of the estimated surfaces (``shade_from_depth``).
        gt_ids: ``(H, W)`` int obj_id of the nearest ground-truth object, 0 for none.
        alpha: opacity of the mesh colour where an estimate is drawn, in [0, 1].

    Returns:
        ``(H, W, 3)`` uint8: ``(1 - alpha) rgb + alpha shade colour`` on estimated pixels, the
        estimate outlines (2 px, class colour) and the ground-truth outlines (the boundary pixels
        of each object's region, dashed in ``GT_COLOURS``) on top; other pixels unchanged.
    """
    rgb = _check_image(rgb, "rgb")
    shape = rgb.shape[:2]
    est_ids = _check_ids(est_ids, shape, "est_ids")
    gt_ids = _check_ids(gt_ids, shape, "gt_ids")
    est_shade = np.asarray(est_shade, dtype=np.float32)
    if est_shade.shape != shape:
        raise ValueError(f"est_shade must have shape {shape}, got {est_shade.shape}")
    if not (isinstance(alpha, (int, float)) and 0.0 <= alpha <= 1.0):
        raise ValueError(f"alpha must be a number in [0, 1], got {alpha!r}")
    est_objects = [int(o) for o in np.unique(est_ids) if o > 0]
    lut = np.zeros((int(est_ids.max(initial=0)) + 1, 3), np.float32)
    for obj_id in est_objects:
        lut[obj_id] = class_colour(obj_id)
    drawn = est_ids > 0
    mesh = lut[est_ids[drawn]] * est_shade[drawn, None]
    out = rgb.copy()
    out[drawn] = np.clip((1.0 - alpha) * rgb[drawn] + alpha * mesh + 0.5, 0, 255).astype(np.uint8)
    for obj_id in est_objects:
        cv2.drawContours(out, _contours(est_ids, obj_id), -1, class_colour(obj_id), 2, cv2.LINE_8)
    dashes = np.array(GT_COLOURS, np.uint8)
    for obj_id in (int(o) for o in np.unique(gt_ids) if o > 0):
        for contour in _contours(gt_ids, obj_id):
            xy = contour.reshape(-1, 2)  # every boundary pixel, in order along the contour
            out[xy[:, 1], xy[:, 0]] = dashes[(np.arange(len(xy)) // GT_DASH_PX) % 2]
    return out


def _fit(text: str, max_width: int, scale: float, thickness: int = 1) -> tuple[str, float]:
    """Shrink ``scale`` (down to 0.3), then cut ``text`` with "..." until it is <= ``max_width`` px."""
    text = _ascii(text)
    width = cv2.getTextSize(text, _FONT, scale, thickness)[0][0]
    if width > max_width:
        scale = max(_MIN_SCALE, scale * max_width / width)
    while text and cv2.getTextSize(text, _FONT, scale, thickness)[0][0] > max_width:
        text = text[:-4] + "..." if len(text) > 4 else ""
    return text, scale


@dataclass(frozen=True)
class _Placement:
    text: str
    scale: float
    origin: tuple[int, int]
    """Text baseline start (x, y)."""
    box: tuple[int, int, int, int]
    """The dark text box, half-open (x0, y0, x1, y1)."""
    whole: tuple[int, int, int, int]
    """Every pixel drawing may change: text box, dot, leader line."""
    dot: tuple[int, int]


def _placements(text: str, anchor_uv: tuple[float, float], width: int, height: int) -> list[_Placement]:
    """Candidate places of one label, best first: right of the anchor, left of it, then the same
    moved up and down by whole box heights (kept inside the image)."""
    u, v = (int(math.floor(c + 0.5)) for c in anchor_uv)
    text, scale = _fit(text, max(width - 2 * _LABEL_PAD_PX - _LABEL_GAP_PX, 1), _LABEL_SCALE)
    (tw, th), base = cv2.getTextSize(text, _FONT, scale, 1)
    bw, bh = tw + 2 * _LABEL_PAD_PX, th + base + 2 * _LABEL_PAD_PX
    r = _DOT_RADIUS_PX + 1  # the dot's anti-aliased edge reaches one pixel beyond its radius
    out = []
    for step in (0, -1, 1, -2, 2, -3, 3):
        for x0 in (u + _LABEL_GAP_PX, u - _LABEL_GAP_PX - bw):
            x0 = min(max(x0, 0), max(width - bw, 0))
            y0 = min(max(v - bh // 2 + step * (bh + 2), 0), max(height - bh, 0))
            box = (x0, y0, min(x0 + bw, width), min(y0 + bh, height))
            whole = (
                max(min(box[0], u - r), 0), max(min(box[1], v - r), 0),
                min(max(box[2], u + r + 1), width), min(max(box[3], v + r + 1), height),
            )  # fmt: skip
            out.append(_Placement(text, scale, (x0 + _LABEL_PAD_PX, y0 + _LABEL_PAD_PX + th), box, whole, (u, v)))
    return out


def _overlaps(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def _layout(labels: Sequence[tuple[str, tuple[float, float]]], width: int, height: int) -> list[_Placement]:
    """Greedy placement in the given order: each label takes its first candidate whose text box
    overlaps no earlier one (its first candidate when every one does)."""
    placed: list[_Placement] = []
    for text, anchor in labels:
        if len(anchor) != 2 or not all(math.isfinite(float(c)) for c in anchor):
            raise ValueError(f"label anchor of {text!r} must be a finite (u, v), got {anchor!r}")
        candidates = _placements(text, anchor, width, height)
        free = [c for c in candidates if not any(_overlaps(c.box, p.box) for p in placed)]
        placed.append(free[0] if free else candidates[0])
    return placed


def layout_labels(
    labels: Sequence[tuple[str, tuple[float, float]]], width: int, height: int
) -> list[tuple[int, int, int, int]]:
    """The pixels :func:`draw_labels` may change for each label, as half-open boxes.

    Args:
        labels: ``(text, (u, v) anchor)`` per label, in drawing order (anchors may lie outside
            the image).
        width, height: image size, pixels.

    Returns:
        ``(x0, y0, x1, y1)`` per label: columns ``x0 <= u < x1`` and rows ``y0 <= v < y1``
        (inside the image) covering its text box, its centre dot and the line between them.
    """
    return [p.whole for p in _layout(labels, width, height)]


def draw_labels(image: np.ndarray, labels: Sequence[tuple[int, str, tuple[float, float]]]) -> np.ndarray:
    """Draw object labels: a dot in the class colour at the anchor, text on a dark box beside it.

    Boxes go right of the anchor, or left where there is no room, and move up or down (with a
    line back to the dot) to keep clear of the labels drawn before them; they stay inside the
    image.

    Args:
        image: ``(H, W, 3)`` uint8 image.
        labels: ``(obj_id, text, (u, v) anchor)`` per label, in drawing order.

    Returns:
        ``(H, W, 3)`` uint8 copy; pixels change only inside the boxes of :func:`layout_labels`.
    """
    out = _check_image(image, "image").copy()
    H, W = out.shape[:2]
    for (obj_id, _, _), p in zip(labels, _layout([(t, a) for _, t, a in labels], W, H)):
        colour = class_colour(obj_id)
        x0, y0, x1, y1 = p.box
        u, v = p.dot
        if not (x0 - _LABEL_GAP_PX <= u < x1 + _LABEL_GAP_PX and y0 <= v < y1):  # moved away: a leader line
            end = (min(max(u, x0), x1 - 1), min(max(v, y0), y1 - 1))
            cv2.line(out, (min(max(u, 0), W - 1), min(max(v, 0), H - 1)), end, colour, 1, cv2.LINE_8)
        out[y0:y1, x0:x1] = (out[y0:y1, x0:x1].astype(np.float32) * 0.35).astype(np.uint8)
        cv2.putText(out, p.text, p.origin, _FONT, p.scale, _TEXT, 1, cv2.LINE_AA)
        if 0 <= u < W and 0 <= v < H:
            cv2.circle(out, (u, v), _DOT_RADIUS_PX, colour, -1, cv2.LINE_AA)
            cv2.circle(out, (u, v), _DOT_RADIUS_PX, (0, 0, 0), 1, cv2.LINE_AA)
    return out


def legend_entries(
    found: Iterable[int], ground_truth: Iterable[int], names: Mapping[int, str]
) -> list[LegendEntry]:
    """Legend rows for the objects of an overlay, by ascending obj_id.

    Args:
        found: obj_ids with an estimated pose.
        ground_truth: obj_ids with a ground-truth pose.
        names: obj_id -> name shown (every obj_id above needs one).

    Returns:
        One :class:`LegendEntry` per obj_id of either set: "found", "not found" (ground truth
        only) or "no GT" (estimate only).
    """
    found_set, gt_set = {int(o) for o in found}, {int(o) for o in ground_truth}
    missing = sorted(o for o in found_set | gt_set if o not in names)
    if missing:
        raise ValueError(f"names has no entry for obj_id {missing}")
    entries = []
    for obj_id in sorted(found_set | gt_set):
        status = "found" if obj_id in found_set and obj_id in gt_set else "not found" if obj_id in gt_set else "no GT"
        entries.append(LegendEntry(obj_id=obj_id, name=names[obj_id], status=status))
    return entries


def _legend_height(n_entries: int) -> int:
    return _TITLE_PAD_PX + (n_entries + 4) * _LEGEND_ROW_PX + 2 * _TITLE_PAD_PX


def legend_panel(entries: Sequence[LegendEntry], height: int, width: int = LEGEND_WIDTH_PX) -> np.ndarray:
    """The legend: a colour swatch and name per object ("not found": hollow swatch, grey text),
    then the key of the two styles (estimate: fill + outline; ground truth: dashed outline).

    Args:
        entries: rows from :func:`legend_entries`.
        height: minimum height, pixels (the panel grows to fit its rows).
        width: panel width, pixels.

    Returns:
        ``(max(height, needed), width, 3)`` uint8 panel.
    """
    if width < 80:
        raise ValueError(f"width must be >= 80 px, got {width}")
    panel = np.full((max(int(height), _legend_height(len(entries))), width, 3), _BACKGROUND, np.uint8)
    text_x, max_w, s = _LEGEND_X_PX + 22, width - _LEGEND_X_PX - 22 - 4, 14
    y = _TITLE_PAD_PX

    def row(text: str, colour: tuple[int, int, int]) -> None:
        fitted, scale = _fit(text, max_w, _LEGEND_SCALE)
        cv2.putText(panel, fitted, (text_x, y + 12), _FONT, scale, colour, 1, cv2.LINE_AA)

    fitted, scale = _fit("objects", width - 2 * _LEGEND_X_PX, 0.5)
    cv2.putText(panel, fitted, (_LEGEND_X_PX, y + 13), _FONT, scale, _TEXT, 1, cv2.LINE_AA)
    y += _LEGEND_ROW_PX
    for entry in entries:
        colour = class_colour(entry.obj_id)
        x0 = _LEGEND_X_PX
        if entry.status == "not found":
            cv2.rectangle(panel, (x0, y), (x0 + s - 1, y + s - 1), colour, 1)
            cv2.line(panel, (x0, y), (x0 + s - 1, y + s - 1), colour, 1)
            row(f"{entry.name} - not found", _MUTED)
        else:
            cv2.rectangle(panel, (x0, y), (x0 + s - 1, y + s - 1), colour, -1)
            row(entry.name if entry.status == "found" else f"{entry.name} (no GT)", _TEXT)
        y += _LEGEND_ROW_PX
    y += _LEGEND_ROW_PX // 2
    x0 = _LEGEND_X_PX
    cv2.rectangle(panel, (x0, y), (x0 + s - 1, y + s - 1), (110, 110, 110), -1)
    cv2.rectangle(panel, (x0, y), (x0 + s - 1, y + s - 1), (200, 200, 200), 2)
    row("estimate: fill + outline", _TEXT)
    y += _LEGEND_ROW_PX
    square = np.array([[x0, y], [x0 + s - 1, y], [x0 + s - 1, y + s - 1], [x0, y + s - 1]], np.int32)
    sides = [np.linspace(square[i], square[(i + 1) % 4], s, endpoint=False) for i in range(4)]
    ring = np.concatenate(sides).astype(int)
    panel[ring[:, 1], ring[:, 0]] = np.array(GT_COLOURS, np.uint8)[(np.arange(len(ring)) // GT_DASH_PX) % 2]
    row("ground truth: dashed outline", _TEXT)
    return panel


def title_band_height(n_lines: int) -> int:
    """Rows of a title band of ``n_lines`` lines (>= 1)."""
    if isinstance(n_lines, bool) or not isinstance(n_lines, (int, np.integer)) or n_lines < 1:
        raise ValueError(f"n_lines must be an int >= 1, got {n_lines!r}")
    return 2 * _TITLE_PAD_PX + int(n_lines) * _TITLE_LINE_PX


def title_band(lines: Sequence[str], width: int) -> np.ndarray:
    """A dark band with one text line per entry (the first one bold), shrunk or cut to fit.

    Args:
        lines: the text lines (>= 1; empty strings give empty lines).
        width: band width, pixels.

    Returns:
        ``(title_band_height(len(lines)), width, 3)`` uint8.
    """
    if isinstance(lines, str) or len(lines) == 0:
        raise ValueError(f"lines must be a non-empty sequence of strings, got {lines!r}")
    band = np.full((title_band_height(len(lines)), int(width), 3), _BACKGROUND, np.uint8)
    for i, line in enumerate(lines):
        thickness = 2 if i == 0 else 1
        text, scale = _fit(str(line), int(width) - 2 * _TITLE_PAD_PX, _TITLE_SCALE, thickness)
        baseline_y = _TITLE_PAD_PX + i * _TITLE_LINE_PX + 17
        cv2.putText(band, text, (_TITLE_PAD_PX, baseline_y), _FONT, scale, _TEXT, thickness, cv2.LINE_AA)
    return band


def _pad_rows(image: np.ndarray, height: int) -> np.ndarray:
    if image.shape[0] >= height:
        return image
    pad = np.full((height - image.shape[0], *image.shape[1:]), _BACKGROUND, np.uint8)
    return np.concatenate([image, pad], axis=0)


def compose_overlay(view: np.ndarray, title_lines: Sequence[str], entries: Sequence[LegendEntry]) -> np.ndarray:
    """Title band over [view | legend] (layout in the module docstring).

    Args:
        view: ``(H, W, 3)`` uint8 annotated view.
        title_lines: title text, one string per line.
        entries: legend rows.

    Returns:
        ``(title_band_height(len(title_lines)) + max(H, legend height), W + LEGEND_WIDTH_PX, 3)``
        uint8; the view lies at rows ``[title_band_height(...), + H)``, columns ``[0, W)``.
    """
    view = _check_image(view, "view")
    legend = legend_panel(entries, view.shape[0])
    body = np.concatenate([_pad_rows(view, legend.shape[0]), legend], axis=1)
    return np.concatenate([title_band(title_lines, body.shape[1]), body], axis=0)


def grid_view_origin(index: int, n_title_lines: int, n_panel_lines: int, view_width: int) -> tuple[int, int]:
    """(row, column) of the top-left pixel of panel ``index``'s view in :func:`compose_grid`."""
    row = title_band_height(n_title_lines) + title_band_height(n_panel_lines)
    return row, int(index) * (int(view_width) + GRID_GAP_PX)


def compose_grid(
    panels: Sequence[tuple[Sequence[str], np.ndarray]], title_lines: Sequence[str], entries: Sequence[LegendEntry]
) -> np.ndarray:
    """Panels side by side under one title band, one legend on the right.

    Args:
        panels: ``(panel title lines, (H, W, 3) uint8 view)`` per panel; every view has the same
            shape and every panel the same number of title lines.
        title_lines: the figure's title, one string per line.
        entries: legend rows.

    Returns:
        uint8 image; view ``k`` starts at ``grid_view_origin(k, len(title_lines), panel lines, W)``.
    """
    if len(panels) == 0:
        raise ValueError("panels must hold at least one (title lines, view) pair, got none")
    views = [_check_image(view, f"panels[{k}] view") for k, (_, view) in enumerate(panels)]
    if len({v.shape for v in views}) != 1:
        raise ValueError(f"panel views must share one shape, got {sorted({v.shape for v in views})}")
    if len({len(lines) for lines, _ in panels}) != 1:
        raise ValueError("every panel must have the same number of title lines")
    H, W = views[0].shape[:2]
    columns = []
    for k, (lines, view) in enumerate(panels):
        if k:
            gap_rows = title_band_height(len(lines)) + H
            columns.append(np.full((gap_rows, GRID_GAP_PX, 3), _BACKGROUND, np.uint8))
        columns.append(np.concatenate([title_band(lines, W), view], axis=0))
    row = np.concatenate(columns, axis=1)
    legend = legend_panel(entries, row.shape[0])
    body = np.concatenate([_pad_rows(row, legend.shape[0]), legend], axis=1)
    return np.concatenate([title_band(title_lines, body.shape[1]), body], axis=0)


def summary_text(distances_m: Sequence[float], threshold_m: float = 0.02, metric: str = "ADD(-S)") -> str:
    """One line of scene metrics: mean distance of the found objects and the share below a threshold.

    Args:
        distances_m: ``(n,)`` distances of the ground-truth objects, metres; ``inf`` = not found
            (a failure, kept in the share's denominator).
        threshold_m: threshold of the share, metres.
        metric: the metric's name in the text.

    Returns:
        e.g. ``"mean ADD(-S) 12.3 mm (9/10 found) | ADD(-S) < 2 cm: 7/10 (70%)"``.
    """
    d = np.asarray(distances_m, dtype=np.float64)
    pct = share_below(d, threshold_m)  # validates: 1-D, non-empty, >= 0, no NaN
    finite = d[np.isfinite(d)]
    n = d.size
    if finite.size:
        mean = f"mean {metric} {finite.mean() * 1000:.1f} mm ({finite.size}/{n} found)"
    else:
        mean = f"no object found (0/{n})"
    below = int(np.count_nonzero(d < threshold_m))
    return f"{mean} | {metric} < {threshold_m * 100:g} cm: {below}/{n} ({pct:.0f}%)"
