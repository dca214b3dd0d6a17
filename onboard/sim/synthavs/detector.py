"""A detector model for SynthAVS: what an onboard object detector reports, instead of the paper's
perfect sensor.

    det = EpisodeDetector(DetectorModel(recall=0.8, fp_per_step=0.02), ep.targets, seed=key)
    report = det.observe(cell)        # on every arrival at a cell, the start cell included
    report.new_true, report.weight    # targets reported for the first time; sum of new confidences

On every visit to a cell, each target inside its sensor window (reference rule: 22x22 px, never on
the 2-px border) that has not been reported yet is reported with probability `recall`; on top,
the detector reports Poisson(`fp_per_step`) false positives per visit. Every report carries a
confidence: true positives Beta(TP_CONFIDENCE), false positives Beta(FP_CONFIDENCE), so a false
positive is usually, not always, less confident. A report of an already reported target is a
duplicate (the runtime's fusion matches it by track / distance) and adds nothing; every false
positive is new. `weight` - the sum of the new reports' confidences - is the count c_i that the
sample enters the SPPP loss with. Defaults: the perfect sensor (recall 1, no false positives,
confidence 1), the paper's and the reference's setting.

Draws are common random numbers: the outcome of the k-th visit to a cell comes from a generator
seeded by (episode key, cell, k), so two arms that fly the same episode (TTA vs none) meet the
same detector wherever their paths agree, and the arms' difference is only where they fly.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from onboard.core.grid import BORDER_PX, GRID_N
from onboard.core.sensor import observing_cells

TP_CONFIDENCE = (6.0, 2.0)  # Beta(a, b) of a true positive's confidence: mean 0.75
FP_CONFIDENCE = (2.0, 3.0)  # Beta(a, b) of a false positive's confidence: mean 0.40
MAX_FP_PER_STEP = 5.0


@dataclass(frozen=True)
class DetectorModel:
    recall: float = 1.0  # P(a target in the window is reported on one visit)
    fp_per_step: float = 0.0  # expected false positives per visited cell

    def __post_init__(self) -> None:
        if not (0.0 < self.recall <= 1.0):
            raise ValueError(f"detector recall must be in (0, 1], got {self.recall}")
        if not (0.0 <= self.fp_per_step <= MAX_FP_PER_STEP):
            raise ValueError(
                f"detector false positives per step must be in [0, {MAX_FP_PER_STEP:g}], "
                f"got {self.fp_per_step}"
            )

    @property
    def perfect(self) -> bool:
        return self.recall == 1.0 and self.fp_per_step == 0.0


@dataclass(frozen=True)
class Report:
    new_true: int  # targets reported for the first time on this visit
    false_positives: int
    weight: float  # sum of the confidences of the new reports (the SPPP count c_i)
    confidences: tuple[float, ...] = ()


@dataclass
class EpisodeDetector:
    model: DetectorModel
    targets: np.ndarray  # (N, 2) [row, col] px
    seed: Sequence[int] = (0,)  # the episode's key (e.g. world seed, split code, index)
    n: int = GRID_N
    border_px: int = BORDER_PX
    reported: set[int] = field(default_factory=set)

    def __post_init__(self) -> None:
        self.targets = np.asarray(self.targets, dtype=float).reshape(-1, 2)
        self._in_window: dict[tuple[int, int], list[int]] = {}
        for t, (r, c) in enumerate(self.targets):
            for cell in observing_cells(r, c, self.n, border=self.border_px):
                self._in_window.setdefault(cell, []).append(t)
        self._visits: dict[tuple[int, int], int] = {}
        self.true_per_step: list[int] = []  # new true targets per observe() call
        self.weight_per_step: list[float] = []
        self.reports_per_step: list[int] = []  # new reports (true + false) per observe() call
        self.false_positives = 0

    def observe(self, cell: tuple[int, int]) -> Report:
        cell = (int(cell[0]), int(cell[1]))
        k = self._visits.get(cell, 0)
        self._visits[cell] = k + 1
        pending = [t for t in self._in_window.get(cell, ()) if t not in self.reported]
        if self.model.perfect:
            self.reported.update(pending)
            report = Report(len(pending), 0, float(len(pending)), (1.0,) * len(pending))
        else:
            report = self._draw(cell, k, pending)
        self.true_per_step.append(report.new_true)
        self.weight_per_step.append(report.weight)
        self.reports_per_step.append(report.new_true + report.false_positives)
        self.false_positives += report.false_positives
        return report

    def _draw(self, cell: tuple[int, int], k: int, pending: list[int]) -> Report:
        rng = np.random.default_rng(np.random.SeedSequence([*map(int, self.seed), cell[0], cell[1], k]))
        # Fixed draw order (every target in the window, then the false positives), so one visit's
        # outcome does not depend on what earlier visits reported.
        window = self._in_window.get(cell, [])
        hit = rng.random(len(window)) < self.model.recall
        tp_conf = rng.beta(*TP_CONFIDENCE, size=len(window))
        new = [(t, float(c)) for t, h, c in zip(window, hit, tp_conf, strict=True) if h and t in pending]
        self.reported.update(t for t, _ in new)
        n_fp = int(rng.poisson(self.model.fp_per_step)) if self.model.fp_per_step > 0 else 0
        fp_conf = rng.beta(*FP_CONFIDENCE, size=n_fp)
        confs = tuple(c for _, c in new) + tuple(float(c) for c in fp_conf)
        return Report(len(new), n_fp, float(sum(confs)), confs)
