"""Per-scene domain randomisation: a procedural panorama, a bowl texture and the lights.

The paper picks one of 379 real 360 x 180 degree panorama photos and a bowl texture per scene
and slightly varies the lights. Those photos are not available here, so each scene gets a
procedurally generated equirectangular panorama instead (a room: walls with a colour gradient,
noise and window-like bright panels over a tiled floor; or a coloured fractal-noise world), a
procedural bowl texture (glazed noise, wood-like rings, checker, stripes or marble) and a few
lights of random intensity and colour temperature. Everything is a pure function of the
generator state; nothing here knows the renderer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

__all__ = ["EnvironmentConfig", "Light", "Environment", "sample_environment", "fractal_noise"]


@dataclass(frozen=True)
class EnvironmentConfig:
    """Ranges of the per-scene randomisation."""

    panorama_size: tuple[int, int] = (1024, 512)
    """(width, height) of the equirectangular panorama, pixels (360 x 180 degrees)."""
    bowl_texture_px: int = 512
    """Side of the square bowl texture, pixels (mapped top-down onto the bowl)."""
    ambient_range: tuple[float, float] = (0.15, 0.35)
    """Ambient light level (times a tint), uniform."""
    key_intensity_range: tuple[float, float] = (2.0, 4.5)
    """Intensity of the directional key light, uniform (pyrender units)."""
    key_elevation_range_deg: tuple[float, float] = (35.0, 85.0)
    """Elevation of the direction the key light comes from, degrees."""
    num_point_lights: tuple[int, int] = (1, 3)
    """Number of point lights, uniform integer in [lo, hi]."""
    point_intensity_range: tuple[float, float] = (1.0, 5.0)
    """Point light intensity, uniform (pyrender units, falls off with squared distance)."""
    point_distance_range_m: tuple[float, float] = (0.6, 1.3)
    """Horizontal distance of the point lights from the bowl centre, metres."""
    point_height_range_m: tuple[float, float] = (0.4, 1.2)
    """Height of the point lights above the bowl bottom, metres."""
    max_tint: float = 0.25
    """Largest departure of a light's colour from white towards warm or cool (0 = always white)."""
    panorama_brightness_range: tuple[float, float] = (0.6, 1.1)
    """Scale of the panorama's brightness, uniform."""

    def __post_init__(self) -> None:
        w, h = self.panorama_size
        if w < 16 or h < 8 or w != 2 * h:
            raise ValueError(f"EnvironmentConfig.panorama_size must be (2h, h) with h >= 8, got {self.panorama_size}")
        if self.bowl_texture_px < 16:
            raise ValueError(f"EnvironmentConfig.bowl_texture_px must be >= 16, got {self.bowl_texture_px}")
        for name in ("ambient_range", "key_intensity_range", "key_elevation_range_deg", "point_intensity_range",
                     "point_distance_range_m", "point_height_range_m", "panorama_brightness_range"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise ValueError(f"EnvironmentConfig.{name} must satisfy 0 <= lo <= hi, got {(lo, hi)}")
        lo, hi = self.num_point_lights
        if not 0 <= lo <= hi:
            raise ValueError(f"EnvironmentConfig.num_point_lights must satisfy 0 <= lo <= hi, got {(lo, hi)}")
        if not 0 <= self.max_tint <= 1:
            raise ValueError(f"EnvironmentConfig.max_tint must be in [0, 1], got {self.max_tint}")


@dataclass(frozen=True)
class Light:
    """One light of a scene."""

    kind: str
    """"directional" or "point"."""
    color_rgb: tuple[float, float, float]
    """Colour, components in [0, 1]."""
    intensity: float
    """pyrender intensity (directional: lux-like; point: candela-like)."""
    position_m: tuple[float, float, float]
    """Point light: position in the world; directional: a point on the ray the light comes
    from (the light shines from here towards the world origin). Metres."""


@dataclass(frozen=True)
class Environment:
    """Everything that varies per scene apart from the objects and cameras."""

    panorama: np.ndarray
    """(H, 2H, 3) uint8 equirectangular background; row 0 looks straight up (world +z),
    column 0 looks along world +x, columns increase counter-clockwise seen from above."""
    bowl_texture: np.ndarray
    """(S, S, 3) uint8 texture, mapped top-down: column = x, row = y over the bowl's outer diameter."""
    bowl_roughness: float
    """Metallic-roughness material roughness of the bowl, [0, 1]."""
    ambient_rgb: tuple[float, float, float]
    """Ambient light."""
    lights: tuple[Light, ...] = field(default_factory=tuple)
    """Directional key light first, then point lights."""


def fractal_noise(
    rng: np.random.Generator, shape: tuple[int, int], base_cells: int, octaves: int, wrap_x: bool = False
) -> np.ndarray:
    """Smooth value noise in [0, 1] (fractal sum of bicubically upsampled random grids).

    Args:
        rng: random generator.
        shape: (H, W) of the output.
        base_cells: grid cells across the width at the coarsest octave (>= 1).
        octaves: number of octaves (>= 1), each with twice the cells and half the amplitude.
        wrap_x: make the left and right borders meet smoothly (panoramas).

    Returns:
        (H, W) float32 in [0, 1].
    """
    h, w = shape
    if h < 1 or w < 1 or base_cells < 1 or octaves < 1:
        raise ValueError(f"fractal_noise needs positive shape, base_cells and octaves, got {shape}, {base_cells}, {octaves}")
    out = np.zeros((h, w), dtype=np.float32)
    total = 0.0
    for o in range(octaves):
        cells_x = base_cells * 2**o
        cells_y = max(1, round(cells_x * h / w))
        grid = rng.random((cells_y + 1, cells_x + 1)).astype(np.float32)
        if wrap_x:
            grid[:, -1] = grid[:, 0]
        amplitude = 0.5**o
        out += amplitude * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
        total += amplitude
    out /= total
    lo, hi = float(out.min()), float(out.max())
    return (out - lo) / max(hi - lo, 1e-6)


def _random_color(rng: np.random.Generator, sat_range: tuple[float, float], val_range: tuple[float, float]) -> np.ndarray:
    """(3,) RGB in [0, 1] from a uniformly random hue and the given saturation/value ranges."""
    hsv = np.array([[[rng.uniform(0, 180), rng.uniform(*sat_range) * 255, rng.uniform(*val_range) * 255]]], np.float32)
    return cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2RGB)[0, 0].astype(np.float64) / 255.0


def _mix(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Per-pixel blend of colours (3,) a and b with weights t (H, W): (H, W, 3)."""
    return a[None, None, :] * (1.0 - t[..., None]) + b[None, None, :] * t[..., None]


def _room_panorama(rng: np.random.Generator, w: int, h: int) -> np.ndarray:
    """(h, w, 3) float in [0, 1]: walls (gradient, noise, bright panels) over a tiled floor."""
    rows = (np.arange(h) + 0.5) / h * math.pi  # polar angle from straight up
    cols = (np.arange(w) + 0.5) / w * 2.0 * math.pi  # azimuth
    polar, azimuth = np.meshgrid(rows, cols, indexing="ij")
    wall_top, wall_bottom = _random_color(rng, (0.0, 0.5), (0.5, 1.0)), _random_color(rng, (0.0, 0.6), (0.3, 0.9))
    t = np.clip(polar / (math.pi / 2), 0.0, 1.0)
    img = _mix(wall_top, wall_bottom, t) * (0.75 + 0.5 * fractal_noise(rng, (h, w), 6, 4, wrap_x=True))[..., None]
    for _ in range(rng.integers(0, 5)):  # bright panels: windows, lamps, screens
        az0, width = rng.uniform(0, 2 * math.pi), rng.uniform(0.1, 0.6)
        p0, height = rng.uniform(0.3, 1.2), rng.uniform(0.1, 0.4)
        d_az = np.mod(azimuth - az0, 2 * math.pi)
        panel = (d_az < width) & (polar > p0) & (polar < p0 + height)
        img[panel] = _random_color(rng, (0.0, 0.3), (0.85, 1.0))
    # The floor lies 1 m below the bowl: tiles in floor coordinates (perspective-correct).
    below = polar > math.pi / 2 + 1e-3
    dist = 1.0 / np.tan(np.where(below, polar - math.pi / 2, 1.0))
    fx, fy = dist * np.cos(azimuth), dist * np.sin(azimuth)
    tile = rng.uniform(0.2, 0.8)
    checker = ((np.floor(fx / tile) + np.floor(fy / tile)) % 2).astype(np.float64)
    # Far tiles shrink below a pixel: fade them to their mean instead of aliasing into moire.
    checker = 0.5 + (checker - 0.5) * np.exp(-dist / (6.0 * tile))
    c1, c2 = _random_color(rng, (0.0, 0.7), (0.2, 0.9)), _random_color(rng, (0.0, 0.7), (0.2, 0.9))
    floor = _mix(c1, c2, checker) * (0.8 + 0.4 * fractal_noise(rng, (h, w), 16, 3, wrap_x=True))[..., None]
    fade = np.clip((polar - math.pi / 2) / 0.05, 0.0, 1.0)[..., None]  # soft horizon
    return np.where(below[..., None], img * (1 - fade) + floor * fade, img)


def _noise_panorama(rng: np.random.Generator, w: int, h: int) -> np.ndarray:
    """(h, w, 3) float in [0, 1]: three colours blended by two fractal noise fields."""
    colors = [_random_color(rng, (0.2, 1.0), (0.2, 1.0)) for _ in range(3)]
    n1 = fractal_noise(rng, (h, w), int(rng.integers(2, 8)), 5, wrap_x=True)
    n2 = fractal_noise(rng, (h, w), int(rng.integers(2, 8)), 5, wrap_x=True)
    return _mix(colors[0], colors[1], n1) * (1 - n2[..., None]) + colors[2] * n2[..., None]


def _bowl_texture(rng: np.random.Generator, size: int) -> np.ndarray:
    """(size, size, 3) float in [0, 1], one of five procedural styles."""
    c1, c2 = _random_color(rng, (0.0, 0.9), (0.25, 1.0)), _random_color(rng, (0.0, 0.9), (0.25, 1.0))
    g = (np.arange(size) + 0.5) / size * 2.0 - 1.0  # [-1, 1] over the bowl's diameter
    y, x = np.meshgrid(g, g, indexing="ij")
    noise = fractal_noise(rng, (size, size), 4, 5)
    style = int(rng.integers(0, 5))
    if style == 0:  # glazed ceramic: a colour with soft blotches
        t = 0.3 * noise
    elif style == 1:  # turned wood: concentric rings disturbed by noise
        t = 0.5 + 0.5 * np.sin(2 * math.pi * (np.hypot(x, y) * rng.uniform(6, 14) + 1.5 * noise))
    elif style == 2:  # checker
        n = rng.integers(4, 16)
        t = ((np.floor((x + 1) * n / 2) + np.floor((y + 1) * n / 2)) % 2) * 0.8 + 0.2 * noise
    elif style == 3:  # stripes at a random angle
        a = rng.uniform(0, math.pi)
        t = (np.sin(2 * math.pi * rng.uniform(3, 12) * (x * math.cos(a) + y * math.sin(a))) > 0) * 0.8 + 0.2 * noise
    else:  # marble
        t = 0.5 + 0.5 * np.sin(2 * math.pi * (x * rng.uniform(1, 4) + 4.0 * noise))
    return np.clip(_mix(c1, c2, t.astype(np.float64)) * (0.85 + 0.3 * noise)[..., None], 0.0, 1.0)


def _tint(rng: np.random.Generator, max_tint: float) -> tuple[float, float, float]:
    """White moved towards warm (orange) or cool (blue) by up to ``max_tint``."""
    s = rng.uniform(-max_tint, max_tint)
    warm, cool = np.array([1.0, 0.78, 0.55]), np.array([0.7, 0.85, 1.0])
    c = np.ones(3) + abs(s) * ((warm if s > 0 else cool) - 1.0)
    return (float(c[0]), float(c[1]), float(c[2]))


def sample_environment(rng: np.random.Generator, config: EnvironmentConfig | None = None) -> Environment:
    """Draw one scene's environment.

    Args:
        rng: the scene's "environment" stream; the result is a pure function of its state.
        config: randomisation ranges (defaults: ``EnvironmentConfig()``).
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    c = config or EnvironmentConfig()
    w, h = c.panorama_size
    pano = _room_panorama(rng, w, h) if rng.random() < 0.6 else _noise_panorama(rng, w, h)
    pano = np.clip(pano * rng.uniform(*c.panorama_brightness_range), 0.0, 1.0)
    bowl = _bowl_texture(rng, c.bowl_texture_px)

    az = rng.uniform(0, 2 * math.pi)
    el = math.radians(rng.uniform(*c.key_elevation_range_deg))
    key = Light(
        "directional",
        _tint(rng, c.max_tint),
        float(rng.uniform(*c.key_intensity_range)),
        (math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)),
    )
    lights = [key]
    for _ in range(int(rng.integers(c.num_point_lights[0], c.num_point_lights[1] + 1))):
        a, d = rng.uniform(0, 2 * math.pi), rng.uniform(*c.point_distance_range_m)
        lights.append(
            Light(
                "point",
                _tint(rng, c.max_tint),
                float(rng.uniform(*c.point_intensity_range)),
                (d * math.cos(a), d * math.sin(a), float(rng.uniform(*c.point_height_range_m))),
            )
        )
    ambient = float(rng.uniform(*c.ambient_range))
    tint = _tint(rng, c.max_tint)
    return Environment(
        panorama=(pano * 255.0 + 0.5).astype(np.uint8),
        bowl_texture=(bowl * 255.0 + 0.5).astype(np.uint8),
        bowl_roughness=float(rng.uniform(0.3, 0.9)),
        ambient_rgb=(ambient * tint[0], ambient * tint[1], ambient * tint[2]),
        lights=tuple(lights),
    )
