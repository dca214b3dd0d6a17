"""Image and text queries: BioCLIP's exported ONNX towers (see export/bioclip.py).

    bundle = load_query_bundle("bundles/bioclip")
    ImageQueryEncoder(bundle).embed(rgb)                       # ground photo, RGB uint8 (H, W, 3)
    TextQueryEncoder(bundle).embed("Animalia Chordata Aves Passeriformes Corvidae Corvus corax")

Image preprocessing (reference section 2): resized to 256x256 without keeping the aspect ratio
(bilinear with antialias, torch's kernel as in onboard/vision/preprocess.py), centre crop 224,
[0, 1], ImageNet mean/std.
Text: the raw taxonomy string, CLIP BPE tokenizer (query_tokenizer.py), no prompt template.
Both return 512-d L2-normalised embeddings.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
import torch.nn.functional as F

from onboard.errors import UserError
from onboard.vision.preprocess import IMAGENET_MEAN, IMAGENET_STD
from onboard.vision.query_audio import _unit
from onboard.vision.query_tokenizer import ClipTokenizer

if TYPE_CHECKING:
    from onboard.vision.query_bundle import QueryBundle

IMAGE_INPUT, IMAGE_OUTPUT = "pixels", "image_embeds"
TEXT_INPUT, TEXT_OUTPUT = "tokens", "text_embeds"
RESIZE, CROP = 256, 224


def preprocess_query_image(rgb: np.ndarray, resize: int = RESIZE, crop: int = CROP) -> np.ndarray:
    """RGB uint8 (H, W, 3) -> float32 (1, 3, crop, crop): squash to resize x resize, centre crop,
    normalise (the reference's transform: torchvision Resize((256, 256)), CenterCrop(224))."""
    if not isinstance(rgb, np.ndarray) or rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise UserError("image query must be an RGB uint8 (H, W, 3) array")
    h, w = rgb.shape[:2]
    if min(h, w) < 2:
        raise UserError(f"image query too small: {h}x{w} px")
    if crop > resize:
        raise UserError(f"query crop {crop} px is larger than its resize {resize} px")
    size = (resize, resize)  # squash: the aspect ratio is not kept
    x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).unsqueeze(0).float() / 255.0
    x = F.interpolate(x, size=size, mode="bilinear", antialias=True, align_corners=False)
    top, left = int(round((size[0] - crop) / 2.0)), int(round((size[1] - crop) / 2.0))
    x = x[:, :, top : top + crop, left : left + crop]
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    return ((x - mean) / std).numpy().astype(np.float32)


def read_image(path: str | Path) -> np.ndarray:
    import cv2

    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise UserError(f"{path}: cannot be decoded as an image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


class _Tower:
    role = ""

    def __init__(
        self,
        bundle: QueryBundle,
        providers: Sequence[str] = ("CPUExecutionProvider",),
        threads: int | None = None,
    ) -> None:
        from onboard.vision.encoder import open_session

        if bundle.kind != "image+text":
            raise UserError(
                f"query bundle {bundle.root} is a {bundle.kind} encoder, not BioCLIP (image+text)"
            )
        self.bundle = bundle
        self.session = open_session(bundle.path(self.role), providers, threads)
        self.embedding_dim = bundle.embedding_dim


class ImageQueryEncoder(_Tower):
    role = "image_encoder"

    def embed(self, rgb: np.ndarray) -> np.ndarray:
        pre = self.bundle.preprocessing
        pixels = preprocess_query_image(rgb, int(pre.get("resize", RESIZE)), int(pre.get("crop", CROP)))
        return _unit(self.session.run([IMAGE_OUTPUT], {IMAGE_INPUT: pixels})[0][0], self.embedding_dim)

    def embed_file(self, path: str | Path) -> np.ndarray:
        return self.embed(read_image(path))


class TextQueryEncoder(_Tower):
    role = "text_encoder"

    def __init__(
        self,
        bundle: QueryBundle,
        providers: Sequence[str] = ("CPUExecutionProvider",),
        threads: int | None = None,
    ) -> None:
        super().__init__(bundle, providers, threads)
        context = int(bundle.preprocessing.get("context_length", 77))
        self.tokenizer = ClipTokenizer.from_vocab(bundle.path("tokenizer_vocab"), context)

    def embed(self, text: str) -> np.ndarray:
        tokens = self.tokenizer(text)[None]
        return _unit(self.session.run([TEXT_OUTPUT], {TEXT_INPUT: tokens})[0][0], self.embedding_dim)
