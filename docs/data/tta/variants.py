import numpy as np
from onboard.vision.tta_onboard import OnboardTTA
from onboard.core.regions import kmeans

class RegionTTA(OnboardTTA):
    def __init__(self, encoder, query, k=8, kind="regions", **kw):
        super().__init__(encoder, query, **kw)
        x = np.asarray(encoder.patch_embeddings(), dtype=np.float64)
        x = x / np.linalg.norm(x, axis=1, keepdims=True)
        labels, _ = kmeans(x.astype(np.float32), int(k), seed=0)
        onehot = np.eye(int(k))[np.asarray(labels).reshape(-1)]
        if kind == "regions":
            self.basis = onehot * float(kw.get("unit", 1.0))
        else:
            self.basis = np.concatenate([self.basis, onehot], axis=1)
        self.beta = np.zeros(self.basis.shape[1])


def rbf_basis(n=24, m=5, sigma=None):
    sigma = sigma or n / m
    c = (np.arange(m) + 0.5) * n / m
    r, q = np.mgrid[0:n, 0:n]
    cols = [np.exp(-((r - a) ** 2 + (q - b) ** 2) / (2 * sigma**2)).reshape(-1) for a in c for b in c]
    return np.stack(cols, 1)


class MultiTTA(OnboardTTA):
    """regions at several k (each unit `unit`) + optional spatial RBFs (amplitude `sunit`)."""
    def __init__(self, encoder, query, ks="8", unit=1.0, sunit=0.0, m=5, sigma=0.0, **kw):
        super().__init__(encoder, query, **kw)
        x = np.asarray(encoder.patch_embeddings(), dtype=np.float64)
        x = x / np.linalg.norm(x, axis=1, keepdims=True)
        cols = []
        for k in str(ks).split(","):
            if int(k) > 0:
                labels, _ = kmeans(x.astype(np.float32), int(k), seed=0)
                cols.append(np.eye(int(k))[np.asarray(labels).reshape(-1)] * float(unit))
        if sunit:
            cols.append(rbf_basis(24, int(m), float(sigma) or None) * float(sunit))
        self.basis = np.concatenate(cols, axis=1)
        self.beta = np.zeros(self.basis.shape[1])


class GainRegionTTA(RegionTTA):
    def __init__(self, encoder, query, min_gain=2.0, **kw):
        super().__init__(encoder, query, **kw)
        self.min_gain = float(min_gain)

    def update(self, samples, step):
        from onboard.core.sppp import sample_indices
        from onboard.core.scoremap import ScoreMap, to_grid
        idx, counts = sample_indices(samples, self.grid)
        if not counts.sum() > 0:
            return None
        phi = self._phi(idx, counts)
        beta, gain = self._fit(idx, counts, phi)
        if gain < self.min_gain:
            return None
        self.beta = beta
        self.last_scores = ScoreMap.from_probabilities(to_grid(self.scores(beta), self.grid))
        return self.last_scores.planner
