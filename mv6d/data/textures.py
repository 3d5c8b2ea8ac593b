"""Procedural vertex colours for the 11 MV-YCB objects (the real YCB textures are not available).

How the colours are made
------------------------
Each object has a painter: a pure function of the vertex positions (metres, object frame:
origin at the bounding-box centre, z up as in the YCB scans) and vertex normals that returns one
RGB colour per vertex. A painter starts from a base colour and paints layers of flat shapes in a
2-D chart of the surface: rectangles, ellipses, rings, barcode stripes and "text" (rows of
word-like blocks whose widths come from ``np.random.default_rng(obj_id)``, so the result is
deterministic and the same on every run). Design sizes are in millimetres; the 16k-face meshes
have vertices every 2-4 mm, so marks of 5 mm and more survive the per-vertex sampling. Every
shape has a soft outline (a 3 mm linear ramp of its coverage, blended over the layers below), so
that the colours interpolated across the triangles draw straight, slightly blurred edges rather
than ragged ones.

The colours are sRGB, like a texture image. Note for rendering: pyrender multiplies vertex
colours in after lighting without decoding them from sRGB (it does decode textures), which washes
them out; decode them to linear first (``scripts/build_models.py`` does so for its contact sheet).

Charts:

- Cans (002 master chef, 005 tomato soup, 007 tuna): cylindrical chart about the z axis through
  the origin: arc length ``s = R * theta`` (theta from +x towards +y) and height ``z``. A vertex is
  on the side where its normal is nearly horizontal and it lies near the radius ``R``; the other
  vertices belong to the lid (z > 0) or the bottom (z < 0).
- Boxes (003 cracker, 004 sugar, 008 pudding, 009 gelatin), the potted meat can (010) and the
  mustard bottle (006): box chart. The box axes are the model axes turned about z by the yaw
  that minimises the footprint area (some YCB boxes are turned by up to ~28 degrees in their scan
  frame). A vertex belongs to the face of the axis with the largest ``|p_i| / h_i`` (``h`` the half
  extents), with in-face coordinates ``(u, v)``: u to the right and v up as seen from outside the
  face (v = z on the side faces).
- Banana (011): distance to its two ends, the pair of vertices farthest apart.
- Power drill (035): part regions (chuck, body, grip, battery) by position in the model frame.

Symmetry breaking: the shapes of the cans (any rotation about z, and a 180-degree flip) and of
the boxes (180 degrees about each box axis) map onto themselves, so every painter makes the
colours differ under those rotations: can labels cover only part of the circumference and carry
logos at one azimuth, lid and bottom differ; each box face has its own layout, placed off-centre
so that it is not symmetric under a 180-degree turn within the face.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from mv6d.data.models import YCB_OBJECTS, diameter_pair


def _hex(colour: str) -> np.ndarray:
    """``"#rrggbb"`` -> (3,) float64 in [0, 1]."""
    return np.array([int(colour[i : i + 2], 16) for i in (1, 3, 5)], dtype=np.float64) / 255.0


# ----------------------------------------------------------------------------------------------
# Shapes in a 2-D chart (u, v), millimetres. Each returns an (N,) float coverage in [0, 1] with
# a linear ramp of _EDGE_MM across the outline: vertices 2-4 mm apart cannot hold a sharp edge,
# and a soft one, interpolated across the triangles, renders as a straight, slightly blurred
# outline instead of a ragged one.

_EDGE_MM = 3.0


def _soft(inside_mm: np.ndarray) -> np.ndarray:
    """Coverage from a signed distance (mm, positive inside)."""
    return np.clip(0.5 + inside_mm / _EDGE_MM, 0.0, 1.0)


def _above(x: np.ndarray, x0: float) -> np.ndarray:
    return _soft(x - x0)


def _below(x: np.ndarray, x0: float) -> np.ndarray:
    return _soft(x0 - x)


def _rect(u: np.ndarray, v: np.ndarray, u0: float, u1: float, v0: float, v1: float) -> np.ndarray:
    return _soft(np.minimum(np.minimum(u - u0, u1 - u), np.minimum(v - v0, v1 - v)))


def _ellipse(u: np.ndarray, v: np.ndarray, cu: float, cv: float, ru: float, rv: float) -> np.ndarray:
    rho = np.hypot((u - cu) / ru, (v - cv) / rv)
    return _soft((1.0 - rho) * min(ru, rv))


def _ring(u: np.ndarray, v: np.ndarray, cu: float, cv: float, r_in: float, r_out: float) -> np.ndarray:
    r = np.hypot(u - cu, v - cv)
    return _soft(np.minimum(r - r_in, r_out - r))


def _text(
    u: np.ndarray,
    v: np.ndarray,
    rng: np.random.Generator,
    u0: float,
    u1: float,
    v_top: float,
    line_mm: float,
    n_lines: int,
) -> np.ndarray:
    """Text-like blocks: ``n_lines`` rows of ``line_mm`` high "words" from ``v_top`` downwards."""
    cover = np.zeros(u.shape)
    for line in range(n_lines):
        top = v_top - line * 1.7 * line_mm
        x = u0
        while x < u1:
            width = min(rng.uniform(1.5, 5.0) * line_mm, u1 - x)
            cover = np.maximum(cover, _rect(u, v, x, x + width, top - line_mm, top))
            x += width + 0.9 * line_mm
    return cover


def _barcode(
    u: np.ndarray, v: np.ndarray, rng: np.random.Generator, u0: float, u1: float, v0: float, v1: float
) -> np.ndarray:
    """Vertical bars of random width (3-5 mm, so that the vertex spacing resolves them)."""
    cover = np.zeros(u.shape)
    x = u0
    while x < u1:
        width = rng.uniform(3.0, 5.0)
        cover = np.maximum(cover, _rect(u, v, x, min(x + width, u1), v0, v1))
        x += width + rng.uniform(3.0, 5.0)
    return cover


# ----------------------------------------------------------------------------------------------
# Charts. Each is fitted to the model's vertices once.


class _CanChart:
    """Cylindrical chart of a can whose axis is the z axis through the origin.

    Attributes (all (N,) arrays, millimetres unless said): ``s`` arc length from +x towards +y,
    ``z`` height, ``x``/``y`` position, ``side``/``top``/``bottom`` bool masks; ``radius`` and
    ``half_height`` (floats, mm); ``circ`` the circumference (mm).
    """

    def __init__(self, p_mm: np.ndarray, normals: np.ndarray) -> None:
        self.x, self.y, self.z = p_mm[:, 0], p_mm[:, 1], p_mm[:, 2]
        r = np.hypot(self.x, self.y)
        self.radius = float(np.percentile(r, 95))
        self.half_height = float(self.z.max() - self.z.min()) / 2.0
        self.circ = 2.0 * np.pi * self.radius
        theta = np.mod(np.arctan2(self.y, self.x), 2.0 * np.pi)
        self.s = theta * self.radius
        # Side: normal nearly horizontal and near the full radius; the rest is lid or bottom.
        self.side = (np.abs(normals[:, 2]) < 0.6) & (r > self.radius - 4.0)
        self.top = ~self.side & (self.z > 0.0)
        self.bottom = ~self.side & (self.z <= 0.0)

    def arc(self, f0: float, f1: float, z0: float, z1: float) -> np.ndarray:
        """Side region between circumference fractions f0..f1 (0..1) and heights z0..z1 (mm)."""
        return self.side * _rect(self.s, self.z, f0 * self.circ, f1 * self.circ, z0, z1)

    def text(
        self, rng: np.random.Generator, f0: float, f1: float, z_top: float, line_mm: float, n_lines: int
    ) -> np.ndarray:
        """Text-like blocks on the side between circumference fractions f0..f1."""
        return self.side * _text(self.s, self.z, rng, f0 * self.circ, f1 * self.circ, z_top, line_mm, n_lines)

    def disc(self, f: float, z: float, ru: float, rv: float) -> np.ndarray:
        """Ellipse on the side centred at circumference fraction f and height z (radii mm)."""
        return self.side * _ellipse(self.s, self.z, f * self.circ, z, ru, rv)


class _BoxChart:
    """Box chart: box axes turned by a yaw about z, faces 0..5 = +x, -x, +y, -y, +z, -z.

    Attributes: ``pb`` (N, 3) box-frame positions (mm), ``face`` (N,) int face index, ``u``/``v``
    (N,) in-face coordinates (mm; u right, v up seen from outside), ``half`` (3,) half extents (mm).
    """

    def __init__(self, p_mm: np.ndarray) -> None:
        yaws = np.radians(np.arange(-45.0, 45.0, 0.25))
        c, s = np.cos(yaws)[:, None], np.sin(yaws)[:, None]
        xr = c * p_mm[None, :, 0] + s * p_mm[None, :, 1]
        yr = -s * p_mm[None, :, 0] + c * p_mm[None, :, 1]
        best = int(np.argmin(np.ptp(xr, axis=1) * np.ptp(yr, axis=1)))  # smallest footprint
        pb = np.stack([xr[best], yr[best], p_mm[:, 2]], axis=1)
        pb = pb - 0.5 * (pb.min(axis=0) + pb.max(axis=0))
        self.pb = pb
        self.half = 0.5 * np.ptp(pb, axis=0)
        axis = np.argmax(np.abs(pb) / self.half, axis=1)
        positive = pb[np.arange(len(pb)), axis] > 0.0
        self.face = 2 * axis + (~positive).astype(np.int64)
        x, y, z = pb[:, 0], pb[:, 1], pb[:, 2]
        self.u = np.choose(self.face, [y, -y, -x, x, x, x])
        self.v = np.choose(self.face, [z, z, z, z, y, -y])

    def faces(self) -> tuple[np.ndarray, ...]:
        """Bool masks of the faces +x, -x, +y, -y, +z, -z."""
        return tuple(self.face == i for i in range(6))


# ----------------------------------------------------------------------------------------------
# Painters: (positions mm (N, 3), normals (N, 3), rng) -> colours (N, 3) float in [0, 1].

Painter = Callable[[np.ndarray, np.ndarray, np.random.Generator], np.ndarray]


def _paint(rgb: np.ndarray, cover: np.ndarray, colour: str) -> None:
    """Blend ``colour`` over ``rgb`` (N, 3) in place with ``cover`` (N,) in [0, 1] (or bool)."""
    a = np.asarray(cover, dtype=np.float64)[:, None]
    rgb *= 1.0 - a
    rgb += a * _hex(colour)


def _base(n: int, colour: str) -> np.ndarray:
    return np.tile(_hex(colour), (n, 1))


def _master_chef_can(p: np.ndarray, n: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    c = _CanChart(p, n)
    h = c.half_height
    rgb = _base(len(p), "#1d3f94")  # royal blue body
    _paint(rgb, c.arc(0.0, 0.68, -12.0, 22.0), "#7fb2e5")  # lighter band on 2/3 of the way round
    _paint(rgb, c.text(rng, 0.04, 0.42, 52.0, 12.0, 2), "#f4f4f0")  # "Master Chef"
    _paint(rgb, c.disc(0.53, 5.0, 17.0, 14.0), "#f1e3c6")  # coffee cup ...
    _paint(rgb, c.disc(0.53, 5.0, 11.0, 9.0), "#5b3419")  # ... with coffee
    _paint(rgb, c.text(rng, 0.06, 0.36, 0.0, 8.0, 1), "#1d3f94")
    _paint(rgb, c.arc(0.60, 0.97, -36.0, -29.0), "#d23a2a")  # red stripe on the far side
    _paint(rgb, c.text(rng, 0.70, 0.95, -44.0, 6.0, 2), "#e8e8e8")
    _paint(rgb, c.side * (_above(c.z, h - 7.0) + _above(-c.z, h - 7.0)), "#a7acb2")  # metal rims
    _paint(rgb, c.top, "#34373c")  # dark plastic lid
    _paint(rgb, c.top * _rect(c.x, c.y, 12.0, 36.0, -7.0, 7.0), "#8a8f96")  # tab, off-centre
    _paint(rgb, c.bottom, "#b4b9bf")  # bare metal bottom
    return rgb


def _tomato_soup_can(p: np.ndarray, n: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    c = _CanChart(p, n)
    h = c.half_height
    rgb = _base(len(p), "#f3f1ea")  # white bottom half
    _paint(rgb, c.side * _above(c.z, 0.0), "#c8102e")  # red top half
    _paint(rgb, c.text(rng, 0.05, 0.42, 38.0, 10.0, 2), "#f6f3ea")  # script logo
    _paint(rgb, c.text(rng, 0.08, 0.40, -12.0, 10.0, 1), "#c8102e")  # "TOMATO"
    _paint(rgb, c.disc(0.24, -36.0, 8.0, 8.0), "#d4a017")  # gold medal
    _paint(rgb, c.text(rng, 0.58, 0.92, -8.0, 5.0, 4), "#6a6a6a")  # recipe text on the back
    _paint(rgb, c.arc(0.50, 0.54, 3.0, 44.0), "#f3f1ea")  # white seam on the red
    _paint(rgb, c.side * (_above(c.z, h - 5.0) + _above(-c.z, h - 5.0)), "#b9bcc0")  # rims
    _paint(rgb, c.top, "#c9ccd0")
    _paint(rgb, c.top * _ring(c.x, c.y, 0.0, 0.0, 19.0, 24.0), "#9ea2a7")
    _paint(rgb, c.top * _ring(c.x, c.y, 10.0, 0.0, 5.0, 10.0), "#7b7f85")  # pull ring, off-centre
    _paint(rgb, c.top * _text(c.x, c.y, rng, -16.0, 0.0, -8.0, 4.0, 2), "#6b6f75")  # stamped code
    _paint(rgb, c.bottom, "#8d9196")
    return rgb


def _tuna_fish_can(p: np.ndarray, n: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    c = _CanChart(p, n)
    h = c.half_height
    rgb = _base(len(p), "#c4c8cd")  # silver metal
    _paint(rgb, c.arc(0.0, 0.86, -h + 4.0, h - 4.0), "#1f4e9c")  # blue label, a gap left
    _paint(rgb, c.disc(0.28, 0.0, 18.0, 7.5), "#f2f2f2")  # fish
    _paint(rgb, c.disc(0.28, 0.0, 7.0, 5.0), "#e8b923")
    _paint(rgb, c.text(rng, 0.46, 0.72, 9.0, 6.0, 2), "#f5d033")
    _paint(rgb, c.arc(0.04, 0.40, -12.0, -7.0), "#d22b2b")  # red stripe
    _paint(rgb, c.top * _ring(c.x, c.y, 0.0, 0.0, 29.0, 34.0), "#9ea3a9")
    _paint(rgb, c.top * _ring(c.x, c.y, 16.0, 0.0, 5.0, 10.0), "#8a8f96")  # pull ring, off-centre
    _paint(rgb, c.top * _text(c.x, c.y, rng, -24.0, 2.0, 18.0, 5.0, 3), "#2a5ab0")  # print on the lid
    _paint(rgb, c.bottom, "#5d6574")
    return rgb


def _cracker_box(p: np.ndarray, n: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    b = _BoxChart(p)
    u, v = b.u, b.v
    rgb = _base(len(p), "#c8102e")
    front, back, right, left, top, bottom = b.faces()
    # The large faces are the +-x ones (164 x 213 mm); the front gets the yellow logo panel.
    _paint(rgb, front * _rect(u, v, -72.0, 72.0, 44.0, 98.0), "#f6c81a")
    _paint(rgb, front * _text(u, v, rng, -64.0, 62.0, 90.0, 16.0, 2), "#c8102e")  # "CHEEZ-IT"
    _paint(rgb, front * _rect(u, v, -42.0, 42.0, 20.0, 36.0), "#f7f4ee")  # "ORIGINAL" band
    _paint(rgb, front * _text(u, v, rng, -34.0, 34.0, 33.0, 10.0, 1), "#c8102e")
    for i in range(3):  # crackers
        for j in range(2):
            cu, cv = -52.0 + 32.0 * i, -28.0 - 34.0 * j
            _paint(rgb, front * _rect(u, v, cu - 13.0, cu + 13.0, cv - 13.0, cv + 13.0), "#e59a3a")
            _paint(rgb, front * _ellipse(u, v, cu, cv, 4.0, 4.0), "#a55a1a")
    _paint(rgb, front * _rect(u, v, 48.0, 76.0, -100.0, -78.0), "#f7f4ee")  # corner badge
    _paint(rgb, back * _rect(u, v, -70.0, 62.0, -88.0, 55.0), "#f7f4ee")  # white back panel
    _paint(rgb, back * _text(u, v, rng, -62.0, 54.0, 46.0, 10.0, 7), "#303030")
    _paint(rgb, back * _rect(u, v, -70.0, 25.0, 66.0, 94.0), "#f6c81a")
    _paint(rgb, right * _rect(u, v, -36.0, 36.0, 40.0, 70.0), "#f6c81a")
    _paint(rgb, right * _text(u, v, rng, -26.0, 26.0, 20.0, 8.0, 4), "#f7f4ee")
    _paint(rgb, left * _rect(u, v, -30.0, 30.0, -96.0, 6.0), "#f7f4ee")  # nutrition panel
    _paint(rgb, left * _text(u, v, rng, -24.0, 24.0, 0.0, 7.0, 7), "#303030")
    _paint(rgb, top * _rect(u, v, -30.0, 6.0, 10.0, 72.0), "#f6c81a")
    _paint(rgb, bottom, "#a30d25")
    _paint(rgb, bottom * _barcode(u, v, rng, 2.0, 30.0, -62.0, -34.0), "#111111")
    return rgb


def _sugar_box(p: np.ndarray, n: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    b = _BoxChart(p)
    u, v = b.u, b.v
    rgb = _base(len(p), "#f7f6f0")  # white
    front, back, right, left, top, bottom = b.faces()
    # The large faces are the +-x ones (93 x 176 mm): white top, yellow bottom, blue lettering.
    _paint(rgb, front * _below(v, 15.0), "#f2d40c")
    _paint(rgb, front * _text(u, v, rng, -40.0, 36.0, 72.0, 16.0, 1), "#1f3c88")  # "Domino"
    _paint(rgb, front * _ellipse(u, v, -30.0, 80.0, 5.0, 5.0), "#d12b2b")  # red star
    _paint(rgb, front * _text(u, v, rng, -28.0, 28.0, 6.0, 12.0, 1), "#1f3c88")  # "SUGAR"
    _paint(rgb, front * _rect(u, v, -44.0, 44.0, -72.0, -62.0), "#f7f6f0")
    _paint(rgb, back * _text(u, v, rng, -36.0, 36.0, 40.0, 6.0, 8), "#555555")
    _paint(rgb, back * _rect(u, v, -44.0, 0.0, 52.0, 74.0), "#f2d40c")
    _paint(rgb, right * _below(v, 0.0), "#f2d40c")
    _paint(rgb, right * _text(u, v, rng, -18.0, 18.0, 52.0, 9.0, 2), "#1f3c88")
    _paint(rgb, left * _rect(u, v, 7.0, 18.0, -86.0, 86.0), "#1f3c88")  # vertical blue stripe
    _paint(rgb, left * _barcode(u, v, rng, -19.0, 2.0, -76.0, -54.0), "#111111")
    _paint(rgb, top * _rect(u, v, 4.0, 22.0, 18.0, 44.0), "#1f3c88")
    _paint(rgb, bottom, "#f2d40c")
    return rgb


def _pudding_box(p: np.ndarray, n: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    b = _BoxChart(p)
    u, v = b.u, b.v
    rgb = _base(len(p), "#5a3220")  # chocolate brown
    end_x, end_xn, side_y, side_yn, top, bottom = b.faces()
    # The large faces are top and bottom (113 x 90 mm): red logo, white border, a pudding picture.
    _paint(rgb, top * _rect(u, v, -53.0, 3.0, 6.0, 41.0), "#f5f1e8")
    _paint(rgb, top * _rect(u, v, -49.0, -1.0, 10.0, 37.0), "#c8102e")
    _paint(rgb, top * _text(u, v, rng, -44.0, -6.0, 32.0, 9.0, 2), "#f5f1e8")  # "JELL-O"
    _paint(rgb, top * _ellipse(u, v, 26.0, -12.0, 24.0, 18.0), "#8b5a3c")
    _paint(rgb, top * _ellipse(u, v, 22.0, -5.0, 13.0, 7.0), "#e9dcc6")  # whipped cream
    _paint(rgb, top * _text(u, v, rng, -50.0, -10.0, -26.0, 6.0, 2), "#f5f1e8")
    _paint(rgb, bottom, "#7a4a30")
    _paint(rgb, bottom * _rect(u, v, -50.0, 22.0, -38.0, 32.0), "#efe7d8")
    _paint(rgb, bottom * _text(u, v, rng, -44.0, 16.0, 26.0, 5.0, 7), "#4a2a1a")
    _paint(rgb, bottom * _barcode(u, v, rng, 30.0, 52.0, -32.0, -8.0), "#111111")
    _paint(rgb, side_y * _rect(u, v, -56.0, 56.0, -15.0, -9.0), "#f5f1e8")
    _paint(rgb, side_y * _rect(u, v, -52.0, -24.0, -4.0, 15.0), "#c8102e")
    _paint(rgb, side_yn * _text(u, v, rng, -40.0, 40.0, 8.0, 6.0, 2), "#f5f1e8")
    _paint(rgb, end_x * _rect(u, v, -12.0, 26.0, -11.0, 13.0), "#c8102e")
    _paint(rgb, end_xn * _barcode(u, v, rng, -32.0, 0.0, -13.0, 11.0), "#f5f1e8")
    return rgb


def _gelatin_box(p: np.ndarray, n: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    b = _BoxChart(p)
    u, v = b.u, b.v
    rgb = _base(len(p), "#d0202c")  # strawberry red
    end_x, end_xn, side_y, side_yn, top, bottom = b.faces()
    # The large faces are top and bottom (73 x 89 mm).
    _paint(rgb, top * _rect(u, v, -32.0, 26.0, 10.0, 39.0), "#f7f3ee")  # white logo
    _paint(rgb, top * _text(u, v, rng, -27.0, 21.0, 34.0, 8.0, 2), "#d0202c")
    _paint(rgb, top * _ellipse(u, v, -12.0, -16.0, 16.0, 14.0), "#f27a93")  # dessert picture
    _paint(rgb, top * _ellipse(u, v, -12.0, -16.0, 8.0, 7.0), "#a3101e")
    _paint(rgb, top * _text(u, v, rng, 10.0, 33.0, -20.0, 5.0, 3), "#f7f3ee")
    _paint(rgb, bottom * _rect(u, v, -34.0, 14.0, -40.0, 30.0), "#f7f3ee")
    _paint(rgb, bottom * _text(u, v, rng, -30.0, 10.0, 25.0, 5.0, 6), "#5a5a5a")
    _paint(rgb, side_y * _rect(u, v, -37.0, 10.0, -5.0, 6.0), "#f7f3ee")
    _paint(rgb, side_yn * _rect(u, v, 4.0, 30.0, -9.0, 9.0), "#f27a93")
    _paint(rgb, end_x * _text(u, v, rng, -40.0, 30.0, 7.0, 6.0, 2), "#f7f3ee")
    _paint(rgb, end_xn * _barcode(u, v, rng, -22.0, 6.0, -11.0, 10.0), "#f7f3ee")
    return rgb


def _potted_meat_can(p: np.ndarray, n: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    b = _BoxChart(p)
    u, v = b.u, b.v
    rgb = _base(len(p), "#1d3f8f")  # blue
    end_x, end_xn, front, back, top, bottom = b.faces()
    # Faces: +-x the narrow ends (57 x 84 mm), +-y front/back (102 x 84 mm), +-z lid/bottom.
    _paint(rgb, (front | end_x) * _rect(u, v, -60.0, 60.0, -6.0, 22.0), "#f5c518")  # yellow band
    _paint(rgb, front * _text(u, v, rng, -40.0, 40.0, 19.0, 13.0, 1), "#1d3f8f")  # "SPAM"
    _paint(rgb, front * _ellipse(u, v, 26.0, -24.0, 17.0, 10.0), "#d98c8c")  # meat slice picture
    _paint(rgb, back * _rect(u, v, -42.0, 8.0, -30.0, 26.0), "#f3f3ef")  # white back panel
    _paint(rgb, back * _text(u, v, rng, -37.0, 3.0, 20.0, 5.0, 6), "#444444")
    _paint(rgb, end_xn * _barcode(u, v, rng, -18.0, 10.0, -28.0, -8.0), "#f3f3ef")
    rim = ~(top | bottom) * (_above(b.pb[:, 2], b.half[2] - 4.0) + _above(-b.pb[:, 2], b.half[2] - 4.0))
    _paint(rgb, rim, "#b8b090")
    _paint(rgb, bottom, "#9aa0a6")  # bare metal bottom
    _paint(rgb, top, "#a89b55")  # gold lid ...
    _paint(rgb, top * _ring(u, v, 24.0, -4.0, 10.0, 16.0), "#6f6634")  # ... with its key ring
    return rgb


def _mustard_bottle(p: np.ndarray, n: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    b = _BoxChart(p)
    u, v = b.u, b.v
    z = b.pb[:, 2]
    rgb = _base(len(p), "#f2c200")  # mustard yellow
    _, _, front, back, _, _ = b.faces()
    _paint(rgb, front * _rect(u, v, -30.0, 30.0, 18.0, 37.0), "#1f4ea0")  # blue banner
    _paint(rgb, front * _text(u, v, rng, -24.0, 24.0, 33.0, 7.0, 1), "#f5d33a")
    _paint(rgb, front * _rect(u, v, -28.0, 24.0, -20.0, 12.0), "#d2232a")  # red pennant
    _paint(rgb, front * _text(u, v, rng, -22.0, 18.0, 7.0, 8.0, 2), "#f7f3ee")  # "French's"
    _paint(rgb, back * _rect(u, v, -28.0, 28.0, -62.0, 22.0), "#f4f2ea")  # white back label
    _paint(rgb, back * _text(u, v, rng, -23.0, 23.0, 16.0, 5.0, 6), "#555555")
    _paint(rgb, back * _barcode(u, v, rng, -19.0, 9.0, -58.0, -40.0), "#111111")
    _paint(rgb, _above(z, 58.0), "#c8102e")  # red cap ...
    _paint(rgb, _above(z, 88.0), "#8e0b20")  # ... with a darker nozzle tip
    return rgb


def _banana(p: np.ndarray, n: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    rgb = _base(len(p), "#f0d23c")
    d_end = np.min([np.linalg.norm(p - p[i], axis=1) for i in diameter_pair(p)], axis=0)
    t = np.clip((24.0 - d_end) / 16.0, 0.0, 1.0)  # yellow -> olive towards both ends ...
    _paint(rgb, t, "#7a6428")
    _paint(rgb, _soft(9.0 - d_end), "#4a3216")  # ... and brown tips
    for i in rng.choice(len(p), size=30, replace=False):  # a few brown speckles
        _paint(rgb, _soft(rng.uniform(2.0, 4.0) - np.linalg.norm(p - p[i], axis=1)), "#8a6a2a")
    return rgb


def _power_drill(p: np.ndarray, n: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    # The drill lies on its side: chuck towards -x, body along +x at the top (+y), grip down
    # to the battery pack at -y.
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    rgb = _base(len(p), "#1b1c1e")  # black grip (the region left over)
    body = _above(y, 42.0) * _above(x, -38.0)
    battery = _below(y, -57.0)
    _paint(rgb, body, "#17797f")  # teal housing
    _paint(rgb, body * _above(y, 84.0), "#3b4047")  # dark grey top strip
    _paint(rgb, body * _above(x, 62.0), "#3b4047")  # dark grey motor cap ...
    for k in range(4):  # ... with vents
        vent = _rect(x, np.abs(z), 64.0 + 7.0 * k, 68.0 + 7.0 * k, 8.0, 40.0)
        _paint(rgb, body * vent, "#111214")
    _paint(rgb, body * _above(z, 20.0) * _rect(x, y, 0.0, 40.0, 56.0, 76.0), "#e8e4d8")  # logo, +z only
    _paint(rgb, _below(x, -38.0) * _above(y, 40.0), "#222325")  # chuck ...
    _paint(rgb, _below(x, -88.0) * _above(y, 40.0), "#9ea3a8")  # ... with a metal nose
    _paint(rgb, _rect(x, y, -16.0, 4.0, 8.0, 42.0), "#4a4f56")  # trigger
    _paint(rgb, battery, "#17797f")
    _paint(rgb, battery * _below(y, -84.0), "#3b4047")
    _paint(rgb, battery * _above(z, 20.0) * _rect(x, y, 5.0, 45.0, -81.0, -65.0), "#e8e4d8")
    return rgb


_PAINTERS: dict[str, Painter] = {
    "002_master_chef_can": _master_chef_can,
    "003_cracker_box": _cracker_box,
    "004_sugar_box": _sugar_box,
    "005_tomato_soup_can": _tomato_soup_can,
    "006_mustard_bottle": _mustard_bottle,
    "007_tuna_fish_can": _tuna_fish_can,
    "008_pudding_box": _pudding_box,
    "009_gelatin_box": _gelatin_box,
    "010_potted_meat_can": _potted_meat_can,
    "011_banana": _banana,
    "035_power_drill": _power_drill,
}


def procedural_vertex_colors(obj_id: int, vertices: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Product-like colours that break the shape symmetries of one of the 11 objects.

    Args:
        obj_id: BOP object id, 1..11 (see ``mv6d.data.models.YCB_OBJECTS``); it also seeds the
            random layout of text-like marks.
        vertices: ``(N, 3)`` vertex positions in the object frame (origin at the bounding-box
            centre, z up as in the YCB scans), metres.
        normals: ``(N, 3)`` unit vertex normals in the same frame.

    Returns:
        ``(N, 3)`` uint8 RGB colours, the same on every call with the same arguments.
    """
    if isinstance(obj_id, bool) or not isinstance(obj_id, (int, np.integer)):
        raise ValueError(f"obj_id must be an int in 1..{len(YCB_OBJECTS)}, got {obj_id!r}")
    if not 1 <= obj_id <= len(YCB_OBJECTS):
        raise ValueError(f"obj_id must be in 1..{len(YCB_OBJECTS)}, got {obj_id}")
    p = np.asarray(vertices, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 4:
        raise ValueError(f"vertices must have shape (N, 3) with N >= 4, got {p.shape}")
    if nrm.shape != p.shape:
        raise ValueError(f"normals must have the shape of vertices {p.shape}, got {nrm.shape}")
    rng = np.random.default_rng(int(obj_id))
    rgb = _PAINTERS[YCB_OBJECTS[obj_id - 1]](p * 1000.0, nrm, rng)
    return np.round(np.clip(rgb, 0.0, 1.0) * 255.0).astype(np.uint8)
