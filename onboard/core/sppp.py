"""The Spatial-Poisson-Point-Process TTA loss and its schedule (reference section 4). Pure maths.

loss = sum_i [ a_neg_i * p_i - a_pos * c_i * log(p_i + 1e-6) ]       (summed, not averaged)
a_pos = 4;  a_neg_i = min(1, beta * (O_r / L_r) ** gamma), beta = 1/9, gamma = 2,
r = region of sample i, L_r = patches in r, O_r = distinct visited patches in r.
Samples are every visited cell of the trajectory (revisits included) with c_i = new targets
found on the step that reached it. lr = 1e-6 + (1e-5 - 1e-6) * t / 576 at step t.

The onboard mode (docs/tta.md) uses the same process with its scale profiled out. Counts c_i at
the visited samples are Poisson with intensity kappa * (p_i + phi): kappa (targets per unit
score, times the detector's recall) is unknown and is maximised out, phi is the detector's
false-positive floor in score units. What is left is the scale-free SPPP log-likelihood

    ll = sum_i c_i log(p_i + phi) - C log sum_i (p_i + phi),   C = sum_i c_i

(the detections' distribution over the visited samples; no detections, no information). It is
fitted in a low-dimensional correction of the query's logits (`fit_readout`; the onboard engine,
onboard/vision/tta_onboard.py, uses one offset per habitat cluster).
"""

from __future__ import annotations

from collections.abc import Sequence
from types import ModuleType
from typing import TYPE_CHECKING, overload

import numpy as np

if TYPE_CHECKING:
    import torch

A_POS = 4.0
BETA = 1.0 / 9.0
GAMMA = 2.0
LOG_EPS = 1e-6
LR_START, LR_END, LR_STEPS = 1e-6, 1e-5, 576
TRIGGER_PERIOD = 20
# How an update adapts (onboard/vision/tta.py, tta_onboard.py): "reference" = the procedure above,
# exactly; "onboard" = the default: the reference step, kept only if the scale-free likelihood of
# the samples gains a margin over the query's map; "habitat" = one logit offset per habitat cluster.
TTA_MODES = ("onboard", "habitat", "reference")
DEFAULT_TTA_MODE = "onboard"
# The onboard mode's flight rule (issue 13 round 12, tuning seeds only; onboard/vision/tta_onboard.py):
# "union" - the planner flies max(estimate, query's map), the estimate is what is scored and recorded;
# "estimate" - the planner flies the estimate itself (rounds 2-11).
FLIGHT_RULES = ("union", "estimate")
FLIGHT_RULE = "union"

Sample = tuple[tuple[int, int], float]  # (cell, count: new targets, or their summed confidences)


def sample_indices(samples: Sequence[Sample], n: int) -> tuple[np.ndarray, np.ndarray]:
    """(patch index per sample, count per sample) from (cell, count) samples."""
    idx = np.array([r * n + c for (r, c), _ in samples], dtype=np.int64)
    counts = np.array([k for _, k in samples], dtype=np.float64)
    if idx.size and (idx.min() < 0 or idx.max() >= n * n):
        raise ValueError("sample cell outside the grid")
    if counts.size and (np.any(counts < 0) or not np.all(np.isfinite(counts))):
        raise ValueError("sample counts must be finite and >= 0")
    return idx, counts


def negative_weights(
    sample_patches: np.ndarray, region_labels: np.ndarray, beta: float = BETA, gamma: float = GAMMA
) -> np.ndarray:
    """a_neg per sample: min(1, beta * (O_r / L_r) ** gamma) for the sample's region r."""
    labels = np.asarray(region_labels)
    k = int(labels.max()) + 1
    sizes = np.bincount(labels, minlength=k).astype(np.float64)
    visited = np.unique(sample_patches)
    observed = np.bincount(labels[visited], minlength=k).astype(np.float64)
    ratio = observed / np.maximum(sizes, 1.0)
    weights: np.ndarray = np.minimum(1.0, beta * ratio**gamma)[labels[sample_patches]]
    return weights


@overload
def sppp_loss(
    p: np.ndarray, counts: np.ndarray, a_neg: np.ndarray, a_pos: float = ..., xp: ModuleType = ...
) -> np.float64: ...
@overload
def sppp_loss(
    p: torch.Tensor, counts: torch.Tensor, a_neg: torch.Tensor, a_pos: float = ..., xp: ModuleType = ...
) -> torch.Tensor: ...
def sppp_loss(
    p: np.ndarray | torch.Tensor,
    counts: np.ndarray | torch.Tensor,
    a_neg: np.ndarray | torch.Tensor,
    a_pos: float = A_POS,
    xp: ModuleType = np,
) -> np.float64 | torch.Tensor:
    """Summed SPPP loss; works on numpy arrays or torch tensors (pass xp=torch)."""
    loss: np.float64 | torch.Tensor = (a_neg * p - a_pos * counts * xp.log(p + LOG_EPS)).sum()
    return loss


def learning_rate(step: int, scale: float = 1.0) -> float:
    """Reference schedule 1e-6 -> 1e-5 over 576 steps (held after), times a per-scope `scale`."""
    t = min(max(step, 0), LR_STEPS)
    return scale * (LR_START + (LR_END - LR_START) * t / LR_STEPS)


def should_trigger(step: int, new_targets: int, last_update_step: int, period: int = TRIGGER_PERIOD) -> bool:
    """Update after a step that found >= 1 new target, or `period` steps since the last update."""
    return new_targets >= 1 or step - last_update_step >= period


def tta_samples(trajectory: Sequence[tuple[int, int]], new_per_step: Sequence[float]) -> list[Sample]:
    """TTA samples: every trajectory entry (revisits included) with the new targets found on
    the step that reached it; the start sample counts 0, as in the reference (targets in the
    start window count as found but do not enter the loss as positives). The bench and the
    flight both build their samples here."""
    return [
        (tuple(cell), 0 if i == 0 else _count(c))  # type: ignore[misc]
        for i, (cell, c) in enumerate(zip(trajectory, new_per_step, strict=True))
    ]


def _count(c: float) -> float:
    """A count stays an int when it is one (perfect sensor); confidence-weighted counts are floats."""
    return int(c) if float(c).is_integer() else float(c)


# -- scale-free SPPP likelihood and the read-out fit (onboard mode) ------------------------------
def _sigmoid(z: np.ndarray) -> np.ndarray:
    return np.asarray(0.5 * (1.0 + np.tanh(0.5 * z)))  # no overflow warnings for large |z|


def visit_table(sample_patches: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(distinct patches, visits per patch, summed count per patch) of a sample list."""
    patches, inverse = np.unique(sample_patches, return_inverse=True)
    visits = np.bincount(inverse).astype(np.float64)
    return patches, visits, np.bincount(inverse, weights=counts, minlength=len(patches))


def profile_log_likelihood(p: np.ndarray, visits: np.ndarray, counts: np.ndarray, phi: float) -> float:
    """Scale-free SPPP log-likelihood of summed counts at distinct patches with scores p (visits
    = samples per patch): sum c log(p + phi) - C log sum visits (p + phi). 0 without detections."""
    total = float(counts.sum())
    if total <= 0:
        return 0.0
    lam = np.maximum(p, 0.0) + max(phi, LOG_EPS)
    return float((counts * np.log(lam)).sum() - total * np.log((visits * lam).sum()))


def readout_objective(
    beta: np.ndarray,
    z0: np.ndarray,
    basis: np.ndarray,
    visits: np.ndarray,
    counts: np.ndarray,
    phi: float,
    precision: float,
) -> tuple[float, np.ndarray, np.ndarray]:
    """Negative scale-free log-likelihood of logits z = z0 + basis @ beta (at the distinct visited
    patches) plus the Gaussian prior precision/2 |beta|^2; returns (value, gradient, Hessian)."""
    z = z0 + basis @ beta
    p = _sigmoid(z)
    d1 = p * (1.0 - p)  # dp/dz
    d2 = d1 * (1.0 - 2.0 * p)  # d2p/dz2
    lam = p + max(phi, LOG_EPS)
    total = float(counts.sum())
    mass = float((visits * lam).sum())
    value = -float((counts * np.log(lam)).sum()) + total * np.log(mass) + 0.5 * precision * float(beta @ beta)
    g_z = -counts * d1 / lam + total * visits * d1 / mass
    h_z = -counts * (d2 * lam - d1 * d1) / lam**2 + total * visits * d2 / mass
    v = basis.T @ (visits * d1)
    grad = basis.T @ g_z + precision * beta
    hess = (basis.T * h_z) @ basis - (total / mass**2) * np.outer(v, v) + precision * np.eye(len(beta))
    return value, grad, hess


def fit_readout(
    z0: np.ndarray,
    basis: np.ndarray,
    visits: np.ndarray,
    counts: np.ndarray,
    phi: float,
    precision: float,
    iterations: int = 20,
    tol: float = 1e-7,
) -> tuple[np.ndarray, float]:
    """MAP estimate of beta (damped Newton: the step size comes from the curvature; Levenberg
    damping where the Hessian is not positive definite; backtracking keeps every step downhill).
    Returns (beta, penalised log-likelihood gain over beta = 0)."""
    k = basis.shape[1]
    beta = np.zeros(k)
    value, grad, hess = readout_objective(beta, z0, basis, visits, counts, phi, precision)
    start = value
    eye = np.eye(k)
    for _ in range(iterations):
        if float(np.abs(grad).max()) < tol:
            break
        damping = 0.0
        while True:
            try:
                np.linalg.cholesky(hess + damping * eye)
                break
            except np.linalg.LinAlgError:
                damping = max(2.0 * damping, 1e-3 * precision + 1e-9)
        step = -np.linalg.solve(hess + damping * eye, grad)
        t = 1.0
        while True:
            trial = beta + t * step
            v_new, g_new, h_new = readout_objective(trial, z0, basis, visits, counts, phi, precision)
            if v_new <= value + 1e-4 * t * float(grad @ step) or t < 1e-6:
                break
            t *= 0.5
        if v_new > value:  # no descent left (numerically converged)
            break
        beta, value, grad, hess = trial, v_new, g_new, h_new
    return beta, start - value


def poisson_log_likelihood(
    p: np.ndarray, visits: np.ndarray, counts: np.ndarray, fp_intensity: float
) -> float:
    """SPPP log-likelihood of summed counts at distinct patches with scores p when the detector
    adds a known false-positive intensity `fp_intensity` (count units per visit) and the target
    scale kappa (counts per unit score) is maximised out:

        ll = max_kappa sum c log(kappa p + f) - kappa sum visits p     (constants in p dropped)

    With f = 0 this is profile_log_likelihood with phi = 0 (plus a constant), so a gain between
    two maps is the same; with f > 0 a detection where the map says nothing lives costs at most
    log(f): it can be a false positive, and the fitted kappa, not a fixed floor in score units,
    says how likely. 0 without detections. kappa solves the concave 1-D stationarity equation
    sum c p / (kappa p + f) = sum visits p (bisection on the log scale)."""
    total = float(counts.sum())
    if total <= 0:
        return 0.0
    p = np.maximum(np.asarray(p, dtype=np.float64), 0.0)
    f = max(float(fp_intensity), 0.0)
    mass = float((visits * p).sum())
    if mass <= 0:
        return float((counts * np.log(max(f, LOG_EPS))).sum())
    if f <= 0:
        kappa = total / mass
    else:
        slope0 = float((counts * p).sum()) / f  # d ll / d kappa at kappa = 0 is slope0 - mass
        if slope0 <= mass:
            kappa = 0.0  # the detections are explained by false positives alone
        else:
            lo, hi = 0.0, total / mass  # at kappa = C / mass the derivative is <= 0
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                if float((counts * p / (mid * p + f)).sum()) > mass:
                    lo = mid
                else:
                    hi = mid
            kappa = 0.5 * (lo + hi)
    lam = kappa * np.maximum(p, LOG_EPS) if f <= 0 else kappa * p + f
    return float((counts * np.log(lam)).sum() - kappa * mass)
