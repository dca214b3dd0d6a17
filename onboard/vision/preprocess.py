"""Satellite image -> model pixels, as the reference does (section 2).

RGB uint8 (H, W, 3) -> resize to (S, S) bilinear WITH antialias -> [0, 1] -> ImageNet mean/std
(not CLIP's: the Search-TTA satellite encoder was fine-tuned with ImageNet statistics) ->
float32 (1, 3, S, S).

The resize is `torch.nn.functional.interpolate(mode="bilinear", antialias=True,
align_corners=False)` on float values: the same kernel torchvision's `Resize(antialias=True)`
applies to tensors, which is the reference pipeline. OpenCV's INTER_AREA only matches it for
integer downscale factors and INTER_LINEAR has no antialias; PIL's BILINEAR is close but
rounds to uint8 after resizing. Using torch's kernel keeps the encoder's inputs identical.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from onboard.errors import UserError

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
DEFAULT_IMAGE_SIZE = 336


def preprocess_rgb(
    rgb: np.ndarray,
    image_size: int = DEFAULT_IMAGE_SIZE,
    mean: tuple[float, ...] = IMAGENET_MEAN,  # 3 values, checked below
    std: tuple[float, ...] = IMAGENET_STD,
) -> np.ndarray:
    """RGB uint8 (H, W, 3) -> normalised float32 (1, 3, image_size, image_size)."""
    if not isinstance(rgb, np.ndarray):
        raise UserError(f"satellite image must be a numpy array, got {type(rgb).__name__}")
    if rgb.dtype != np.uint8:
        raise UserError(f"satellite image must be uint8 RGB, got dtype {rgb.dtype}")
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise UserError(f"satellite image must be (H, W, 3) RGB, got shape {rgb.shape}")
    if rgb.shape[0] < 2 or rgb.shape[1] < 2:
        raise UserError(f"satellite image too small: {rgb.shape[0]}x{rgb.shape[1]} px")
    if len(mean) != 3 or len(std) != 3 or min(std) <= 0:
        raise UserError(f"preprocessing: need 3 means and 3 positive stds, got {mean} / {std}")
    x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).unsqueeze(0).float() / 255.0
    if x.shape[-2:] != (image_size, image_size):
        x = F.interpolate(
            x, size=(image_size, image_size), mode="bilinear", antialias=True, align_corners=False
        )
    m = torch.tensor(mean, dtype=torch.float32).view(1, 3, 1, 1)
    s = torch.tensor(std, dtype=torch.float32).view(1, 3, 1, 1)
    return ((x - m) / s).numpy()
