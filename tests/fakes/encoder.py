"""FakeEncoder: a deterministic satellite encoder for tests of other components (no model files)."""

from __future__ import annotations

import numpy as np

from onboard.vision.encoder import Encoder
from onboard.vision.preprocess import preprocess_rgb


class FakeEncoder(Encoder):
    """Deterministic stand-in for tests of other components (no model files).

    Embeddings are a fixed random projection of each cell's mean colour plus seeded noise, so
    different tiles give different maps and a query equal to a cell's embedding scores highest there.
    """

    def __init__(self, grid: int = 24, embedding_dim: int = 16, seed: int = 0, noise: float = 0.05) -> None:
        self.grid = grid
        self.embedding_dim = embedding_dim
        rng = np.random.default_rng(seed)
        self._projection = rng.normal(size=(3, embedding_dim))
        self._bias = rng.normal(size=embedding_dim)
        self._noise = noise * rng.normal(size=(grid * grid, embedding_dim))
        self._patches: np.ndarray | None = None
        self.encode_calls = 0

    def encode(self, rgb: np.ndarray) -> None:
        import cv2

        preprocess_rgb(rgb, image_size=max(2, self.grid))  # same input validation as the real one
        cells = cv2.resize(rgb, (self.grid, self.grid), interpolation=cv2.INTER_AREA).reshape(-1, 3) / 255.0
        emb = (cells - 0.5) @ self._projection + 0.1 * self._bias + self._noise
        self._patches = (emb / np.linalg.norm(emb, axis=1, keepdims=True)).astype(np.float32)
        self.encode_calls += 1

    def patch_embeddings(self) -> np.ndarray:
        if self._patches is None:
            raise RuntimeError("no tile encoded yet: call encode(rgb) first")
        return self._patches
