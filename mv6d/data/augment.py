"""Photometric augmentation of training RGB images (paper Sec. IV-B, after PVN3D).

A random combination of colour jitter, sharpening, motion blur, Gaussian blur and Gaussian noise,
each applied with its own probability, in that fixed order. Only RGB images are changed: depth
maps, and with them the point clouds, are never augmented. Everything is drawn from the numpy
``Generator`` passed in, so an image and a generator state give the same output every time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import cv2
import numpy as np

__all__ = ["AugmentConfig", "augment_rgb", "motion_blur_kernel"]


@dataclass(frozen=True)
class AugmentConfig:
    """Probabilities and ranges of the RGB augmentations; a range ``(lo, hi)`` is drawn uniformly."""

    p_color_jitter: float = 0.8
    """Probability of the colour jitter (brightness, contrast, saturation and hue, together)."""
    brightness: tuple[float, float] = (0.75, 1.25)
    """Factor multiplying every channel."""
    contrast: tuple[float, float] = (0.75, 1.25)
    """Factor scaling each pixel's distance to the image's mean grey level."""
    saturation: tuple[float, float] = (0.75, 1.25)
    """Factor scaling each pixel's distance to its own grey level (0 gives a grey image)."""
    hue_shift_deg: tuple[float, float] = (-10.0, 10.0)
    """Rotation of the hue circle, degrees."""
    p_sharpen: float = 0.2
    """Probability of sharpening by an unsharp mask."""
    sharpen_amount: tuple[float, float] = (0.5, 1.5)
    """Unsharp-mask weight: ``out = img + amount * (img - gaussian_blur(img, sigma 1 px))``."""
    p_motion_blur: float = 0.2
    """Probability of a linear motion blur."""
    motion_blur_length_px: tuple[int, int] = (3, 9)
    """Length of the blur line in pixels, an integer drawn from the closed range."""
    p_gaussian_blur: float = 0.2
    """Probability of a Gaussian blur."""
    gaussian_blur_sigma_px: tuple[float, float] = (0.5, 1.5)
    """Standard deviation of the Gaussian blur kernel, pixels."""
    p_gaussian_noise: float = 0.2
    """Probability of additive Gaussian noise."""
    noise_std: tuple[float, float] = (2.0, 8.0)
    """Standard deviation of the noise, in 8-bit grey levels (0..255 scale)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name.startswith("p_"):
                if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
                    raise ValueError(f"AugmentConfig.{f.name} must be a probability in [0, 1], got {value!r}")
                continue
            if not (isinstance(value, tuple) and len(value) == 2 and all(np.isfinite(value))):
                raise ValueError(
                    f"AugmentConfig.{f.name} must be a (lo, hi) tuple of finite numbers, got {value!r}"
                )
            lo, hi = value
            if lo > hi:
                raise ValueError(f"AugmentConfig.{f.name} must have lo <= hi, got {value!r}")
            if f.name != "hue_shift_deg" and lo < 0:
                raise ValueError(f"AugmentConfig.{f.name} must be >= 0, got {value!r}")
        lo, hi = self.motion_blur_length_px
        if not (float(lo).is_integer() and float(hi).is_integer() and lo >= 1):
            raise ValueError(
                f"AugmentConfig.motion_blur_length_px must be integers >= 1, got {self.motion_blur_length_px!r}"
            )


def _grey(img: np.ndarray) -> np.ndarray:
    """``(H, W)`` ITU-R 601 luma of an ``(H, W, 3)`` float RGB image."""
    return 0.299 * img[..., 0] + 0.587 * img[..., 1] + 0.114 * img[..., 2]


def _color_jitter(img: np.ndarray, rng: np.random.Generator, cfg: AugmentConfig) -> np.ndarray:
    """Brightness, contrast, saturation, then hue, on a float32 image in [0, 255]."""
    brightness, contrast, saturation = (
        rng.uniform(*r) for r in (cfg.brightness, cfg.contrast, cfg.saturation)
    )
    hue = rng.uniform(*cfg.hue_shift_deg)
    img = np.clip(img * brightness, 0.0, 255.0)
    mean = _grey(img).mean()
    img = np.clip(mean + contrast * (img - mean), 0.0, 255.0)
    grey = _grey(img)[..., None]
    img = np.clip(grey + saturation * (img - grey), 0.0, 255.0)
    if hue != 0.0:
        # cv2's float HSV: H in [0, 360) degrees, S and V in [0, 1] for RGB in [0, 1].
        hsv = cv2.cvtColor((img / 255.0).astype(np.float32), cv2.COLOR_RGB2HSV)
        hsv[..., 0] = np.mod(hsv[..., 0] + hue, 360.0)
        img = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB) * 255.0
    return img


def motion_blur_kernel(length_px: int, angle_deg: float) -> np.ndarray:
    """Normalised kernel of a straight motion blur.

    Args:
        length_px: length of the blur line, pixels (>= 1); 1 gives the identity kernel.
        angle_deg: direction of the motion, degrees from the image's u axis towards v.

    Returns:
        ``(k, k)`` float32 kernel, ``k = length_px`` rounded up to odd, summing to 1, symmetric
        about its centre (the blur does not shift the image).
    """
    if isinstance(length_px, bool) or int(length_px) != length_px or length_px < 1:
        raise ValueError(f"length_px must be an integer >= 1, got {length_px!r}")
    k = int(length_px) | 1
    centre = (k - 1) / 2.0
    # length_px samples 1 px apart along the line, each splatted bilinearly: a box of length_px
    # pixels at 0 degrees, and unlike a rasterised line the same length at every angle.
    t = np.arange(int(length_px)) - (length_px - 1) / 2.0
    a = math.radians(angle_deg)
    x, y = centre + t * math.cos(a), centre + t * math.sin(a)
    kernel = np.zeros((k, k), dtype=np.float64)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    corners = ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy))
    for dx, dy, w in corners:
        xi, yi = np.clip(x0 + dx, 0, k - 1), np.clip(y0 + dy, 0, k - 1)
        np.add.at(kernel, (yi, xi), w)
    kernel = 0.5 * (kernel + kernel[::-1, ::-1])  # exact point symmetry despite rounding
    return (kernel / kernel.sum()).astype(np.float32)


def augment_rgb(rgb: np.ndarray, rng: np.random.Generator, cfg: AugmentConfig) -> np.ndarray:
    """Apply a random combination of photometric augmentations to one RGB image.

    Each operation is applied with its probability from ``cfg``, in the order colour jitter,
    sharpening, motion blur, Gaussian blur, Gaussian noise. The random draws depend only on
    ``rng``'s state and ``cfg``, so the same inputs give the same image.

    Args:
        rgb: ``(H, W, 3)`` uint8 RGB image.
        rng: numpy random generator (advanced by the call).
        cfg: probabilities and ranges.

    Returns:
        ``(H, W, 3)`` uint8 augmented image (a new array; ``rgb`` is not modified). With every
        probability 0 it equals ``rgb``.
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be a uint8 array of shape (H, W, 3), got {rgb.dtype} {rgb.shape}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if not isinstance(cfg, AugmentConfig):
        raise ValueError(f"cfg must be an AugmentConfig, got {type(cfg).__name__}")
    # Draw every coin first, so that the decisions do not depend on which operations ran.
    apply = rng.random(5) < np.array(
        [cfg.p_color_jitter, cfg.p_sharpen, cfg.p_motion_blur, cfg.p_gaussian_blur, cfg.p_gaussian_noise]
    )
    if not apply.any():
        return rgb.copy()
    img = rgb.astype(np.float32)
    if apply[0]:
        img = _color_jitter(img, rng, cfg)
    if apply[1]:
        amount = rng.uniform(*cfg.sharpen_amount)
        blurred = cv2.GaussianBlur(img, (0, 0), sigmaX=1.0, borderType=cv2.BORDER_REFLECT_101)
        img = np.clip(img + amount * (img - blurred), 0.0, 255.0)
    if apply[2]:
        lo, hi = cfg.motion_blur_length_px
        kernel = motion_blur_kernel(int(rng.integers(int(lo), int(hi) + 1)), rng.uniform(0.0, 180.0))
        img = cv2.filter2D(img, -1, kernel, borderType=cv2.BORDER_REFLECT_101)
    if apply[3]:
        sigma = rng.uniform(*cfg.gaussian_blur_sigma_px)
        if sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), sigmaX=sigma, borderType=cv2.BORDER_REFLECT_101)
    if apply[4]:
        std = rng.uniform(*cfg.noise_std)
        img = img + rng.normal(0.0, std, size=img.shape).astype(np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
