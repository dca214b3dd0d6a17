"""What the map and the TTA engines read from a satellite encoder, as typing Protocols.

Two levels, so each user asks only for what it uses (no duck typing, no `getattr`):

    PatchEncoder       a tile's L2-normalised patch embeddings, the grid and the logit scale:
                       score maps, regions, `OnboardTTA` (onboard/vision/tta_onboard.py)
    TorchHeadEncoder   + the cached trunk tokens, a fresh torch copy of the head and the model's
                       manifest extra (its TTA learning-rate scales): the reference `TTAEngine`
                       (onboard/vision/tta.py) adapts that head

`SatelliteEncoder`, `TorchTrunkEncoder` (and test fakes) satisfy them structurally; nothing needs
to inherit from them. Attributes are read-only properties, so a plain attribute (``self.grid =
24``) satisfies them too.

    def make_map(encoder: PatchEncoder, query: np.ndarray) -> ScoreMap:
        return ScoreMap.from_embeddings(encoder.patch_embeddings(), query, encoder.grid, encoder.logit_scale)
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:  # torch and the ViT only for the annotations: importing this module stays cheap
    import torch

    from onboard.vision.vit import ClipVisionHead


@runtime_checkable
class PatchEncoder(Protocol):
    """Satellite tile -> (grid * grid, embedding_dim) patch embeddings, one tile at a time."""

    @property
    def grid(self) -> int:
        """Cells per side of the patch grid (GRID_N for the Search-TTA encoder)."""
        ...

    @property
    def embedding_dim(self) -> int:
        """Width of a patch embedding (and of the query)."""
        ...

    @property
    def logit_scale(self) -> float:
        """s in p = sigmoid(s * cos(patch, query))."""
        ...

    def encode(self, rgb: np.ndarray) -> None:
        """Set the current tile (RGB uint8, H x W x 3) and compute its base embeddings."""
        ...

    def patch_embeddings(self) -> np.ndarray:
        """(grid * grid, embedding_dim) L2-normalised base embeddings of the current tile, row-major."""
        ...


@runtime_checkable
class TorchHeadEncoder(PatchEncoder, Protocol):
    """A `PatchEncoder` whose head the reference TTA adapts in torch."""

    def trunk_tokens(self) -> torch.Tensor:
        """The cached trunk output (1, num_tokens, hidden) of the current tile."""
        ...

    def build_torch_head(self) -> ClipVisionHead:
        """A new fp32 torch head initialised to the base weights (an independent copy)."""
        ...

    @property
    def manifest_extra(self) -> Mapping[str, Any]:
        """The model bundle's free-form manifest `extra` ({} without a bundle): `TTAEngine` reads
        the learning-rate scale per scope the model states there (`extra.tta_lr_scale`)."""
        ...
