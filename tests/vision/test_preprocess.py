"""Preprocessing: resize, scaling and ImageNet normalisation, and input validation."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.errors import UserError
from onboard.vision.preprocess import IMAGENET_MEAN, IMAGENET_STD, preprocess_rgb


def test_constant_image_channels_use_imagenet_stats():
    rgb = np.zeros((512, 512, 3), np.uint8)
    rgb[..., 0], rgb[..., 1], rgb[..., 2] = 255, 0, 128
    x = preprocess_rgb(rgb)
    assert x.shape == (1, 3, 336, 336) and x.dtype == np.float32
    for c, v in enumerate((1.0, 0.0, 128 / 255)):
        np.testing.assert_allclose(x[0, c], (v - IMAGENET_MEAN[c]) / IMAGENET_STD[c], atol=1e-6)


def test_resize_is_antialiased_not_nearest():
    # A 1-px checkerboard at 512 px averages to ~grey when antialiased; bilinear without antialias
    # or nearest sampling keeps most of the contrast.
    yy, xx = np.mgrid[:512, :512]
    rgb = np.repeat((((yy + xx) % 2) * 255).astype(np.uint8)[..., None], 3, axis=2)
    x = preprocess_rgb(rgb)[0, 0] * IMAGENET_STD[0] + IMAGENET_MEAN[0]
    assert abs(float(x.mean()) - 0.5) < 0.01
    assert float(x.std()) < 0.1


def test_linear_ramp_stays_linear_in_interior():
    ramp = np.tile(np.linspace(0, 255, 672).astype(np.float64), (672, 1))
    rgb = np.repeat(np.round(ramp).astype(np.uint8)[..., None], 3, axis=2)
    x = preprocess_rgb(rgb, image_size=336)[0, 1] * IMAGENET_STD[1] + IMAGENET_MEAN[1]
    row = x[100, 10:-10]
    np.testing.assert_allclose(np.diff(row), np.full(row.size - 1, 2 / 671), atol=2e-3)


def test_native_size_is_not_resampled():
    rgb = np.random.default_rng(0).integers(0, 256, (56, 56, 3), dtype=np.uint8)
    x = preprocess_rgb(rgb, image_size=56)
    want = (rgb.transpose(2, 0, 1) / 255.0 - np.array(IMAGENET_MEAN)[:, None, None]) / np.array(IMAGENET_STD)[
        :, None, None
    ]
    np.testing.assert_allclose(x[0], want, atol=1e-6)


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.zeros((64, 64, 3), np.float32), "uint8"),
        (np.zeros((64, 64), np.uint8), r"\(H, W, 3\)"),
        (np.zeros((64, 64, 4), np.uint8), r"\(H, W, 3\)"),
        (np.zeros((1, 64, 3), np.uint8), "too small"),
        ([[0, 0, 0]], "numpy array"),
    ],
)
def test_bad_inputs_are_user_errors(bad, match):
    with pytest.raises(UserError, match=match):
        preprocess_rgb(bad)
