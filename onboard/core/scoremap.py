"""Score-map post-processing (reference section 2), pure numpy + OpenCV.

    p = sigmoid(s * cos(patch, query)),  s = 1 / 0.07          (patch scores, row-major 24x24)
    planner map = GaussianBlur 5x5, sigma 0 (kernel [1,4,6,4,1]/16), BORDER_REFLECT_101
                  -> min-max normalise to [0, 1]

A constant (or numerically collapsed) map cannot be min-max normalised; `min_max_normalise`
returns all zeros for it (no cell is preferred, and nothing divides by ~0), and `map_problem` /
`map_is_valid` flag such maps - and any NaN/inf - so callers (e.g. the TTA scheduler) can keep
the last good map instead of flying on a broken one. Work is done in float64.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from onboard.core.grid import GRID_N

LOGIT_SCALE = 1.0 / 0.07  # CLIP temperature used by the reference: 14.2857
BLUR_KSIZE = (5, 5)
COLLAPSED_RANGE = 1e-12  # below this max-min, min-max normalisation is undefined -> zeros
MIN_VALID_RANGE = 1e-6  # default: a map whose raw range is below this carries no information


def cosine_similarity(patch_embeddings: np.ndarray, query_embedding: np.ndarray) -> np.ndarray:
    """(N, D) x (D,) -> (N,) cosines; inputs need not be normalised (zero vectors -> ValueError)."""
    patches = np.asarray(patch_embeddings, dtype=np.float64)
    query = np.asarray(query_embedding, dtype=np.float64).reshape(-1)
    if patches.ndim != 2 or patches.shape[1] != query.shape[0]:
        raise ValueError(f"patch embeddings {patches.shape} and query {query.shape} do not match")
    p_norm = np.linalg.norm(patches, axis=1)
    q_norm = np.linalg.norm(query)
    if q_norm == 0 or np.any(p_norm == 0):
        raise ValueError("zero-length embedding: cosine undefined")
    cosines: np.ndarray = (patches @ query) / (p_norm * q_norm)
    return cosines


def patch_scores(
    patch_embeddings: np.ndarray, query_embedding: np.ndarray, logit_scale: float = LOGIT_SCALE
) -> np.ndarray:
    """Patch probabilities p = sigmoid(logit_scale * cos), shape (N,)."""
    logits = logit_scale * cosine_similarity(patch_embeddings, query_embedding)
    return np.asarray(1.0 / (1.0 + np.exp(-logits)))


def to_grid(scores: np.ndarray, grid: int = GRID_N) -> np.ndarray:
    """Row-major (grid*grid,) -> (grid, grid); row = image y."""
    scores = np.asarray(scores, dtype=np.float64)
    if scores.shape != (grid * grid,):
        raise ValueError(f"expected {grid * grid} patch scores, got shape {scores.shape}")
    return scores.reshape(grid, grid)


def blur(grid_scores: np.ndarray) -> np.ndarray:
    """5x5 Gaussian, sigma 0 (OpenCV derives 1.1 -> kernel [1,4,6,4,1]/16), BORDER_REFLECT_101."""
    return cv2.GaussianBlur(
        np.asarray(grid_scores, dtype=np.float64), BLUR_KSIZE, 0, borderType=cv2.BORDER_REFLECT_101
    )


def min_max_normalise(values: np.ndarray) -> np.ndarray:
    """Affine map onto [0, 1]; a map with max - min < COLLAPSED_RANGE (or non-finite) -> zeros."""
    values = np.asarray(values, dtype=np.float64)
    if not np.all(np.isfinite(values)):
        return np.zeros_like(values)
    lo, hi = float(values.min()), float(values.max())
    if hi - lo < COLLAPSED_RANGE:
        return np.zeros_like(values)
    return np.asarray((values - lo) / (hi - lo))


def planner_map(grid_scores: np.ndarray) -> np.ndarray:
    """(grid, grid) patch scores -> blurred, min-max normalised planner map."""
    return min_max_normalise(blur(grid_scores))


def map_problem(
    values: object, n: int | None = None, min_range: float = MIN_VALID_RANGE, unit_range: bool = False
) -> str | None:
    """Why a map must not be used (None if it is fine): the one map guard of the project.

    Checks, in order: an array, 2-D and non-empty, `n` x `n` when n is given, numeric, no
    NaN/inf, value range >= min_range (0: a flat map is allowed), and with unit_range values
    within [0, 1] (a planner map is min-max normalised). The planners' input check
    (planners/base.check_map), the TTA scheduler and the bench (`planner_map_problem`) all ask
    here."""
    if not isinstance(values, np.ndarray):
        return f"not an array ({type(values).__name__})"
    if values.ndim != 2 or values.size == 0:
        return f"map must be a non-empty 2-D array, got shape {values.shape}"
    if n is not None and values.shape != (n, n):
        return f"shape {values.shape}, expected ({n}, {n})"
    if not np.issubdtype(values.dtype, np.number):
        return f"map has non-numeric dtype {values.dtype}"
    if not np.all(np.isfinite(values)):
        return f"map has {int(np.count_nonzero(~np.isfinite(values)))} NaN/inf values"
    spread = float(values.max() - values.min())
    if min_range > 0 and spread < min_range:
        return f"map collapsed: value range {spread:.3g} < {min_range:.3g}"
    if unit_range and (values.min() < -1e-6 or values.max() > 1 + 1e-6):
        return f"values outside [0, 1] ({values.min():.3g}..{values.max():.3g})"
    return None


def planner_map_problem(values: object, n: int) -> str | None:
    """Why a new map may not replace the planner map (TTA in the flight and the bench alike)."""
    return map_problem(values, n, unit_range=True)


def map_is_valid(values: np.ndarray, min_range: float = MIN_VALID_RANGE) -> bool:
    return map_problem(np.asarray(values), min_range=min_range) is None


@dataclass(frozen=True, eq=False)
class NewMap:
    """A new map's two planner maps: `flown`, what the planner flies from now on, and `estimate`,
    the adapted map itself (the bench's RMSE, the flight's maps/estimate_NNNN.npy). They are one
    map unless the onboard TTA flies the union of its estimate and the query's map."""

    flown: np.ndarray
    estimate: np.ndarray


@dataclass(frozen=True)
class ScoreMap:
    """Raw patch probabilities (grid x grid, for the SPPP loss and RMSE) and the planner map."""

    probabilities: np.ndarray
    planner: np.ndarray

    @classmethod
    def from_probabilities(cls, grid_probabilities: np.ndarray) -> ScoreMap:
        probs = np.asarray(grid_probabilities, dtype=np.float64)
        return cls(probabilities=probs, planner=planner_map(probs))

    @classmethod
    def from_embeddings(
        cls,
        patch_embeddings: np.ndarray,
        query_embedding: np.ndarray,
        grid: int = GRID_N,
        logit_scale: float = LOGIT_SCALE,
    ) -> ScoreMap:
        return cls.from_probabilities(
            to_grid(patch_scores(patch_embeddings, query_embedding, logit_scale), grid)
        )

    def problem(self, min_range: float = MIN_VALID_RANGE) -> str | None:
        """Checks the raw probabilities (the planner map is min-max scaled, so its range says nothing)."""
        return map_problem(self.probabilities, min_range=min_range)
