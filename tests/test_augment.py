"""RGB augmentations: determinism, identity, and the direction each operation moves an image."""

from __future__ import annotations

from dataclasses import fields, replace

import cv2
import numpy as np
import pytest

from mv6d.data.augment import AugmentConfig, augment_rgb, motion_blur_kernel

OFF = AugmentConfig(**{f.name: 0.0 for f in fields(AugmentConfig) if f.name.startswith("p_")})
ALL_ON = AugmentConfig(**{f.name: 1.0 for f in fields(AugmentConfig) if f.name.startswith("p_")})
STILL = dict(brightness=(1, 1), contrast=(1, 1), saturation=(1, 1), hue_shift_deg=(0, 0))
"""Colour-jitter ranges that change nothing; tests override one of them."""


def _image(seed: int = 0, H: int = 48, W: int = 64) -> np.ndarray:
    """A textured colour image: smooth gradients plus a checkerboard and some mid-range noise."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:H, 0:W]
    img = np.stack([60 + 2 * u, 50 + 3 * v, 120 + 40 * (((u // 6) + (v // 6)) % 2)], -1).astype(float)
    img += rng.normal(0, 5, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def _laplacian_var(img: np.ndarray) -> float:
    return float(cv2.Laplacian(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(np.float64), cv2.CV_64F).var())


def _only(op: str, **ranges) -> AugmentConfig:
    return replace(OFF, **{f"p_{op}": 1.0}, **ranges)


def _saturation(img: np.ndarray) -> float:
    return float(cv2.cvtColor(img, cv2.COLOR_RGB2HSV)[..., 1].astype(float).mean())


def test_same_generator_state_gives_the_same_image():
    img, cfg = _image(), ALL_ON
    a = augment_rgb(img, np.random.default_rng(7), cfg)
    b = augment_rgb(img, np.random.default_rng(7), cfg)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, augment_rgb(img, np.random.default_rng(8), cfg))
    assert a.shape == img.shape and a.dtype == np.uint8


def test_all_probabilities_zero_is_the_identity():
    img = _image()
    out = augment_rgb(img, np.random.default_rng(0), OFF)
    np.testing.assert_array_equal(out, img)
    assert out is not img


def test_default_config_keeps_shape_and_dtype_and_leaves_input_alone():
    img = _image(1, 30, 50)
    before = img.copy()
    rng = np.random.default_rng(3)
    outs = [augment_rgb(img, rng, AugmentConfig()) for _ in range(10)]
    np.testing.assert_array_equal(img, before)
    assert all(o.shape == (30, 50, 3) and o.dtype == np.uint8 for o in outs)
    assert sum(not np.array_equal(o, img) for o in outs) >= 5  # p(jitter) = 0.8


def test_brightness_raises_the_mean():
    img = _image()
    out = augment_rgb(img, np.random.default_rng(0), _only("color_jitter", **{**STILL, "brightness": (1.3, 1.3)}))
    expected = np.clip(np.rint(img.astype(np.float64) * 1.3), 0, 255)
    np.testing.assert_allclose(out, expected, atol=1)
    assert out.mean() > img.mean() + 10


def test_contrast_widens_the_spread_and_saturation_zero_greys_out():
    img = _image()
    out = augment_rgb(img, np.random.default_rng(0), _only("color_jitter", **{**STILL, "contrast": (1.5, 1.5)}))
    assert out.astype(float).std() > 1.3 * img.astype(float).std()
    grey = augment_rgb(img, np.random.default_rng(0), _only("color_jitter", **{**STILL, "saturation": (0, 0)}))
    assert np.abs(grey[..., 0].astype(int) - grey[..., 2]).max() <= 1
    assert _saturation(grey) < 2 < _saturation(img)


def test_hue_shift_rotates_the_hue_and_keeps_the_value():
    img = _image()
    out = augment_rgb(img, np.random.default_rng(0), _only("color_jitter", **{**STILL, "hue_shift_deg": (60, 60)}))
    hsv_in = cv2.cvtColor(img.astype(np.float32) / 255, cv2.COLOR_RGB2HSV)
    hsv_out = cv2.cvtColor(out.astype(np.float32) / 255, cv2.COLOR_RGB2HSV)
    saturated = hsv_in[..., 1] > 0.3
    shift = np.mod(hsv_out[..., 0] - hsv_in[..., 0], 360)[saturated]
    assert np.median(np.abs(shift - 60)) < 3
    np.testing.assert_allclose(hsv_out[..., 2], hsv_in[..., 2], atol=2.5 / 255)


def test_blurs_lower_and_sharpening_and_noise_raise_the_laplacian_variance():
    img = _image()
    base = _laplacian_var(img)
    def run(cfg: AugmentConfig) -> np.ndarray:
        return augment_rgb(img, np.random.default_rng(0), cfg)

    assert _laplacian_var(run(_only("gaussian_blur", gaussian_blur_sigma_px=(1.0, 1.0)))) < 0.5 * base
    assert _laplacian_var(run(_only("motion_blur", motion_blur_length_px=(7, 7)))) < 0.7 * base
    assert _laplacian_var(run(_only("sharpen", sharpen_amount=(1.0, 1.0)))) > 1.5 * base
    noisy = run(_only("gaussian_noise", noise_std=(10.0, 10.0)))
    assert _laplacian_var(noisy) > 1.5 * base
    # Noise of std 10 grey levels, minus what clipping at 0 and 255 removes.
    assert 8.5 < (noisy.astype(float) - img).std() < 10.5


def test_motion_blur_kernel_is_a_normalised_centred_line():
    k = motion_blur_kernel(7, 0.0)
    assert k.shape == (7, 7) and k.dtype == np.float32
    np.testing.assert_allclose(k.sum(), 1.0, rtol=1e-6)
    np.testing.assert_allclose(k[3], np.full(7, 1 / 7), atol=0.02)  # a horizontal line through the centre
    assert k[[0, 1, 2, 4, 5, 6]].sum() < 1e-6
    for angle in (0.0, 30.0, 45.0, 90.0, 133.0):
        kk = motion_blur_kernel(6, angle).astype(np.float64)
        assert kk.shape == (7, 7)
        ys, xs = np.mgrid[0:7, 0:7]
        # Centred (no image shift) and spread along the direction of motion.
        np.testing.assert_allclose([(kk * xs).sum(), (kk * ys).sum()], [3.0, 3.0], atol=1e-6)
        d = np.array([np.cos(np.radians(angle)), np.sin(np.radians(angle))])
        along = ((xs - 3) * d[0] + (ys - 3) * d[1]) ** 2
        across = ((xs - 3) * -d[1] + (ys - 3) * d[0]) ** 2
        assert (kk * along).sum() > 5 * (kk * across).sum()
    np.testing.assert_array_equal(motion_blur_kernel(1, 10.0), [[1.0]])


def test_bad_inputs_are_rejected():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="rgb must be a uint8 array of shape"):
        augment_rgb(_image().astype(np.float32), rng, OFF)
    with pytest.raises(ValueError, match="rgb must be a uint8 array of shape"):
        augment_rgb(_image()[..., 0], rng, OFF)
    with pytest.raises(ValueError, match="rng must be a numpy.random.Generator"):
        augment_rgb(_image(), 0, OFF)
    with pytest.raises(ValueError, match="p_sharpen must be a probability"):
        AugmentConfig(p_sharpen=1.5)
    with pytest.raises(ValueError, match="brightness must have lo <= hi"):
        AugmentConfig(brightness=(1.2, 0.8))
    with pytest.raises(ValueError, match="noise_std must be >= 0"):
        AugmentConfig(noise_std=(-1.0, 2.0))
    with pytest.raises(ValueError, match="motion_blur_length_px must be integers"):
        AugmentConfig(motion_blur_length_px=(2.5, 4))
    with pytest.raises(ValueError, match="length_px"):
        motion_blur_kernel(0, 0.0)
