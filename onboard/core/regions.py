"""Regions for the SPPP negative weights: k-means over the initial patch embeddings, once per
episode, with the reference's k-selection (reference section 3).

k = 1 if the relative inertia drop from k=1 to k=2 is < 0.15 or the k=2 silhouette is < 0.15;
otherwise fit k = 2..8, k_sil = argmax silhouette, k_elbow = the kneedle elbow of inertia vs k
(convex, decreasing; none -> 1); agree -> min(k_sil, 4), else min(ceil((k_sil + k_elbow) / 2), 4).
k-means is OpenCV's (k-means++ init, seeded); silhouette and kneedle are small numpy routines (the
kneedle rule is kneed 0.8.5's, the version the reference pins).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike

MIN_INERTIA_DROP = 0.15
MIN_SILHOUETTE = 0.15
K_RANGE = range(2, 9)
K_MAX = 4


@dataclass(frozen=True)
class Regions:
    labels: np.ndarray  # (N,) region id per patch, row-major
    k: int
    k_sil: int | None = None
    k_elbow: int | None = None

    def sizes(self) -> np.ndarray:
        return np.bincount(self.labels, minlength=self.k)


def kmeans(x: np.ndarray, k: int, seed: int = 0, attempts: int = 2) -> tuple[np.ndarray, float]:
    """(labels, inertia) of OpenCV k-means++ with `attempts` restarts."""
    data = np.ascontiguousarray(x, dtype=np.float32)
    if k == 1:
        return np.zeros(len(data), dtype=np.int64), float(((data - data.mean(0)) ** 2).sum())
    cv2.setRNGSeed(seed)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    inertia, labels, _ = cv2.kmeans(data, k, None, criteria, attempts, cv2.KMEANS_PP_CENTERS)
    return labels.reshape(-1).astype(np.int64), float(inertia)


def pairwise_distances(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    sq = (x * x).sum(1)
    d2 = np.maximum(sq[:, None] + sq[None, :] - 2.0 * x @ x.T, 0.0)
    np.fill_diagonal(d2, 0.0)
    dist: np.ndarray = np.sqrt(d2)
    return dist


def silhouette(dist: np.ndarray, labels: np.ndarray) -> float:
    """Mean silhouette coefficient (Euclidean, as scikit-learn; singleton clusters score 0)."""
    ks = np.unique(labels)
    if len(ks) < 2:
        return 0.0
    n = len(labels)
    sums = np.stack([dist[:, labels == k].sum(1) for k in ks], axis=1)  # (n, k)
    counts = np.array([(labels == k).sum() for k in ks], dtype=np.float64)
    own = np.searchsorted(ks, labels)
    own_count = counts[own]
    a = np.where(own_count > 1, sums[np.arange(n), own] / np.maximum(own_count - 1, 1), 0.0)
    mean_other = sums / counts[None, :]
    mean_other[np.arange(n), own] = np.inf
    b = mean_other.min(1)
    s = np.where(own_count > 1, (b - a) / np.maximum(np.maximum(a, b), 1e-12), 0.0)
    return float(s.mean())


def _local_extrema(y: np.ndarray, comparator: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> np.ndarray:
    prev = np.concatenate([y[:1], y[:-1]])
    nxt = np.concatenate([y[1:], y[-1:]])
    return np.nonzero(comparator(y, prev) & comparator(y, nxt))[0]


def kneedle_elbow(x: ArrayLike, y: ArrayLike, sensitivity: float = 1.0) -> float | None:
    """The Kneedle elbow of a convex, decreasing curve, as kneed 0.8.5's offline KneeLocator
    (the version the reference pins); None if none.

    Walking the difference curve from its first local maximum, each local maximum sets the
    threshold and each local minimum resets it to 0; the first point after which the curve
    falls below the threshold gives the elbow at the last maximum. After a minimum, kneed
    0.8.5 keeps testing against threshold 0 (0.9.0 stops testing until the next maximum).
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    if len(x) < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return None
    xn = (x - x.min()) / np.ptp(x)
    yn = (y - y.min()) / np.ptp(y)
    yn = yn.max() - yn  # convex decreasing -> knee of an increasing concave curve
    diff = yn - xn
    maxima = _local_extrema(diff, np.greater_equal)
    minima = _local_extrema(diff, np.less_equal)
    if maxima.size == 0:
        return None
    tmx = diff[maxima] - sensitivity * np.abs(np.diff(xn).mean())
    threshold, threshold_index, mx = 0.0, 0, 0
    for i in range(maxima[0], len(x) - 1):
        if i in maxima:
            threshold, threshold_index = tmx[mx], i
            mx += 1
        if i in minima:
            threshold = 0.0
        if diff[i + 1] < threshold:
            return float(x[threshold_index])
    return None


def select_regions(patch_embeddings: np.ndarray, seed: int = 0) -> Regions:
    """Reference k-selection and the final labels (fixed for the episode)."""
    x = np.asarray(patch_embeddings, dtype=np.float64)
    if x.ndim != 2 or len(x) < 9 or not np.all(np.isfinite(x)):
        raise ValueError(f"need >= 9 finite embeddings (N x D), got shape {x.shape}")
    dist = pairwise_distances(x)
    _, i1 = kmeans(x, 1, seed)
    labels2, i2 = kmeans(x, 2, seed)
    drop = (i1 - i2) / i1 if i1 > 0 else 0.0
    if drop < MIN_INERTIA_DROP or silhouette(dist, labels2) < MIN_SILHOUETTE:
        return Regions(np.zeros(len(x), dtype=np.int64), 1)
    fits = {k: kmeans(x, k, seed) for k in K_RANGE}
    sils = {k: silhouette(dist, fits[k][0]) for k in K_RANGE}
    k_sil = max(K_RANGE, key=lambda k: (sils[k], -k))
    elbow = kneedle_elbow(list(K_RANGE), [fits[k][1] for k in K_RANGE])
    k_elbow = int(elbow) if elbow is not None else 1
    k = min(k_sil, K_MAX) if k_sil == k_elbow else min(math.ceil((k_sil + k_elbow) / 2), K_MAX)
    labels = fits[k][0] if k in fits else kmeans(x, k, seed)[0]
    return Regions(_relabel(labels), k, k_sil, k_elbow)


def _relabel(labels: np.ndarray) -> np.ndarray:
    """Region ids 0..k-1 in order of first appearance (stable across k-means label permutations)."""
    _, first = np.unique(labels, return_index=True)
    order = labels[np.sort(first)]
    mapping = {int(old): new for new, old in enumerate(order)}
    return np.array([mapping[int(v)] for v in labels], dtype=np.int64)
