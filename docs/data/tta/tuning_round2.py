"""Issue 13, tuning harness of rounds 2-4 (tuning world seeds 101-104 only; never 2000/3000/4000).

    python docs/data/tta/tuning_round2.py SPLIT SEED N ARM [recall=0.8 fp=0.02] [k=v ...]

ARM `none` flies no TTA (cached per split/seed/detector; the paired baseline of every other arm);
any other ARM is a label: the onboard engine is OnboardTTA(**k=v) built by make_engine's own
code path (so the arm is exactly what `searchtta bench --tta` would fly with those keywords).
Per-episode (found_frac, rmse_first, rmse_last) go to /tmp/t13/*.npy; the paired difference
against `none` is printed. Every update's record (episode, step, accepted, reason, gain, scale,
and how much better the query's map explains the samples than a flat map, nats; round 6: the kept
map's planner-map RMSE to the query's) goes to /tmp/t13/*.updates.json (round 4).
Round 6 keys: hybrid=1 (make_engine's habitat_fallback), hab_gain=X (the fallback's margin),
direction=gradt (the gradient's direction; sign otherwise, as F), max_move=X (a trust region on
the planner map), budget=384 (file names gain _b384).
Round 8 keys: hab_revert=1 (HabitatTTA(revert=True), the round-8 default), hab_prec=X (the fallback's prior
precision), hab_occam=X (the fallback's gain less X * the Laplace Occam factor), eng_fp=X (the false-positive
rate the engines take), tta_conf=X (only reports this confident enter TTA's counts), noisy_scales=a,b,c.
Round 9 keys: loss_floor=X (the step's SPPP loss takes log(p + X * phi), phi the false-positive floor in score
units that the acceptance test uses; 1e-6 for the perfect sensor, so its arms are unchanged); step_loss=profile
(the step descends minus the acceptance test's own scale-free likelihood of every visit, floor phi);
unit_counts=1 (every report enters TTA's counts as 1, not its confidence); oracle_counts=1 (a diagnostic: TTA
gets the perfect sensor's counts and triggers, found % stays the detector's reports).
Round 10 keys: post_w=X (TTA's count of a report is P(true | confidence) under the detector model's two Beta laws,
prior odds X; found % unchanged), beat_hab=X (the perfect sensor's step is kept only if its gain beats the habitat
fit's refit on the same samples by X nats, as well as its own margin; the raised margin enters its revert test too), loo=1 (a noisy detector's gain - acceptance and
revert - is the least of the gains with any one positive sample's count set to 0: no kept map hinges on one report).
Round 11 key: mix=X (soft acceptance: an accepted map, the step's or the fallback's, reaches the planner as the mixture
w * its map + (1 - w) * the query's, w = sigmoid(gain - X): the two maps' posterior weights with prior odds e^-X; the
acceptance and revert tests are unchanged and still see the unmixed map); freeze=F (no TTA update after step F x the
budget: the map flown then stays to the end); union=1 (an accepted map reaches the planner as max(its map, the query's),
cell by cell: TTA may raise a habitat the query missed but never lower one the query saw); union=2 (the same flight -
the IS planner gets the union - with the bench's RMSE read on the kept map, the estimate, instead of the map flown).
Round 12 key: planner=rl (the arm flies the rl planner; file names gain _rl; union=2 hands rl the union as it does IS).
Seeds 5000 and 6000 are test seeds too; 7000 is kept for the next default's test.
"""
import json
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
import sys
import time
from pathlib import Path

import numpy as np

OUT = Path("/tmp/t13")
FORBIDDEN = {2000, 3000, 4000, 5000, 6000, 7000}


def main() -> None:
    split, seed, n, arm = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
    if seed in FORBIDDEN:
        raise SystemExit(f"seed {seed} is a test seed")
    params: dict = {}
    for kv in sys.argv[5:]:
        k, v = kv.split("=")
        try:
            params[k] = float(v)
        except ValueError:
            params[k] = v
    recall, fp = float(params.pop("recall", 1.0)), float(params.pop("fp", 0.0))
    direction = str(params.pop("direction", "sign"))  # round 5: the step's direction (see steepest_step)
    max_move = params.pop("max_move", None)  # round 6: a trust region on the planner map (see gain below)
    hybrid = int(params.pop("hybrid", 0))  # round 6: make_engine's habitat_fallback (0: F, the round-2 default)
    hab_gain = float(params.pop("hab_gain", 1.0))  # the fallback's margin (nats)
    budget = int(params.pop("budget", 256))  # round 6: B = 384 too (file names gain _b384)
    hab_lower = int(params.pop("hab_lower", 0))  # round 7: the fallback may only lower habitats (beta <= 0)
    hab_prec = params.pop("hab_prec", None)  # round 8: the fallback's prior precision (HabitatTTA's 0.3 otherwise)
    hab_revert = int(params.pop("hab_revert", 0))  # round 8: a kept fallback map that no longer passes reverts
    hab_occam = float(params.pop("hab_occam", 0.0))  # round 8: the fallback's gain less x * the Laplace Occam factor
    eng_fp = params.pop("eng_fp", None)  # round 8: the false-positive rate the engines take (the detector's otherwise)
    tta_conf = float(params.pop("tta_conf", 0.0))  # round 8: only reports this confident enter TTA's counts
    loss_floor = float(params.pop("loss_floor", 0.0))  # round 9: the step's SPPP loss takes x * the false-positive floor
    unit_counts = int(params.pop("unit_counts", 0))  # round 9: every report counts 1 in TTA (no confidence weights)
    oracle_counts = int(params.pop("oracle_counts", 0))  # round 9: TTA gets the perfect sensor's counts; found stays the detector's
    step_loss = str(params.pop("step_loss", "sppp"))  # round 9: "profile": the step descends the acceptance likelihood
    post_w = float(params.pop("post_w", 0.0))  # round 10: TTA's count of a report is P(true | confidence), prior odds x
    loo = int(params.pop("loo", 0))  # round 10: a noisy detector's gain is the least gain with any one report left out
    beat_hab = params.pop("beat_hab", None)  # round 10: the perfect sensor's step must beat the habitat refit by x nats
    freeze = params.pop("freeze", None)  # round 11: no update after step freeze x budget (the map then stays)
    union = int(params.pop("union", 0))  # round 11: the planner flies max(accepted map, query's map)
    planner = str(params.pop("planner", "is"))  # round 12: the rl planner too (file names gain _rl)
    mix = params.pop("mix", None)  # round 11: an accepted map reaches the planner mixed with the query's, w = sigmoid(gain - x)
    import torch

    torch.set_num_threads(1)
    import onboard.vision.tta_onboard as TO
    from onboard.bench import synth_suite
    from onboard.bench.suites import BenchOptions

    orig = TO.make_engine
    engines: list = []

    def me(encoder, query, mode="onboard", **kw):  # the arm's keywords reach OnboardTTA
        eng = orig(encoder, query, mode=mode, habitat_fallback=bool(hybrid), **kw)
        if hasattr(eng, "direction"):  # the onboard engine: sign (F, rounds 2-4) unless direction=gradt
            eng.direction = "gradient" if direction == "gradt" else "sign"
        for k, v in params.items():
            setattr(eng, k, tuple(float(t) for t in str(v).split(",")) if k in ("scales", "noisy_scales") else v)
        if eng_fp is not None:
            eng.fp_per_step = float(eng_fp)
            if getattr(eng, "fallback", None) is not None:
                eng.fallback.fp_per_step = float(eng_fp)
        engines.append(eng)
        if getattr(eng, "fallback", None) is not None:
            eng.fallback.min_gain = hab_gain
            eng.fallback.revert = bool(hab_revert)  # round 8: HabitatTTA(revert=...), the package's rule
            if hab_prec is not None:
                eng.fallback.precision = float(hab_prec)
        return eng

    TO.make_engine = me
    if hab_occam:  # log evidence ratio (Laplace): penalised gain - 0.5 log det(H / precision) at the MAP
        from onboard.core.sppp import readout_objective

        orig_fit2 = TO.fit_readout

        def fit_occam(z0, basis, visits, counts, phi, precision, iterations=20):
            beta, g = orig_fit2(z0, basis, visits, counts, phi, precision, iterations)
            h = readout_objective(beta, z0, basis, visits, counts, phi, precision)[2]
            sign, logdet = np.linalg.slogdet(h / precision)
            return beta, g - hab_occam * 0.5 * (logdet if sign > 0 else np.inf)

        TO.fit_readout = fit_occam
    if tta_conf > 0:
        from onboard.sim.synthavs import detector as D

        orig_draw = D.EpisodeDetector._draw

        def draw(self, cell, k, pending):  # the found count is the detector's; TTA's weight drops weak reports
            r = orig_draw(self, cell, k, pending)
            return D.Report(r.new_true, r.false_positives, float(sum(c for c in r.confidences if c >= tta_conf)), r.confidences)

        D.EpisodeDetector._draw = draw
    if unit_counts:
        from onboard.sim.synthavs import detector as D

        orig_draw_u = D.EpisodeDetector._draw

        def draw_unit(self, cell, k, pending):  # TTA's count is the number of reports, not their confidences
            r = orig_draw_u(self, cell, k, pending)
            return D.Report(r.new_true, r.false_positives, float(len(r.confidences)), r.confidences)

        D.EpisodeDetector._draw = draw_unit
    if post_w > 0:  # round 10: a calibrated confidence: P(true | c) from the detector model's two Beta laws
        import math

        from onboard.sim.synthavs import detector as D

        def log_beta_pdf(c, a, b):
            return (a - 1) * math.log(c) + (b - 1) * math.log1p(-c) - (math.lgamma(a) + math.lgamma(b) - math.lgamma(a + b))

        def posterior(c):
            c = min(max(c, 1e-6), 1 - 1e-6)
            lr = math.exp(log_beta_pdf(c, *D.TP_CONFIDENCE) - log_beta_pdf(c, *D.FP_CONFIDENCE))
            return post_w * lr / (1.0 + post_w * lr)

        orig_draw_p = D.EpisodeDetector._draw

        def draw_post(self, cell, k, pending):  # found stays the detector's; TTA's count is each report's P(true | c)
            r = orig_draw_p(self, cell, k, pending)
            return D.Report(r.new_true, r.false_positives, float(sum(posterior(c) for c in r.confidences)), r.confidences)

        D.EpisodeDetector._draw = draw_post
    if loo:  # round 10: no kept map may hinge on one report (a lone false positive): jackknife the gain
        orig_gain_l = TO.OnboardTTA.gain

        def gain_loo(self, p, idx, counts):
            g = orig_gain_l(self, p, idx, counts)
            if not self.noisy(counts):
                return g
            for j in np.flatnonzero(counts > 0):
                c = counts.copy()
                c[j] = 0.0
                if c.sum() > 0:
                    g = min(g, orig_gain_l(self, p, idx, c))
            return g

        TO.OnboardTTA.gain = gain_loo
    if beat_hab is not None:  # round 10: nested models: the step is kept only if it beats the habitat fit's own refit
        from onboard.core.sppp import visit_table

        orig_step_b = TO.OnboardTTA._step_update
        orig_margin = TO.OnboardTTA.margin

        def step_update_b(self, samples, step):
            self._hab_now = None
            idx, counts = TO.sample_indices(samples, self.grid)
            fb = self.fallback
            if fb is not None and counts.sum() > 0 and not self.noisy(counts):
                patches, visits, summed = visit_table(idx, counts)
                _, g = TO.fit_readout(fb.z0[patches], fb.basis[patches], visits, summed, fb._phi(idx, counts),
                                      fb.precision, TO.NEWTON_ITERATIONS)
                self._hab_now = float(g)
            return orig_step_b(self, samples, step)

        def margin_b(self, counts):
            m = orig_margin(self, counts)
            h = getattr(self, "_hab_now", None)
            return m if h is None else max(m, h + float(beat_hab))

        TO.OnboardTTA._step_update = step_update_b
        TO.OnboardTTA.margin = margin_b
    if oracle_counts:  # a diagnostic: how much of the recall's cost is the found metric's and how much TTA's evidence
        from onboard.sim.synthavs.detector import DetectorModel

        class PerfectView:  # the package's adapter sees a perfect model (its counts and triggers); reports still drawn
            model = DetectorModel()

            def __init__(self, detector):
                self._detector = detector

            def __getattr__(self, name):
                return getattr(self._detector, name)

        orig_adapter = synth_suite._adapter
        synth_suite._adapter = lambda engine, detector: orig_adapter(engine, PerfectView(detector))
    if hab_lower:
        from onboard.core.sppp import readout_objective

        orig_fit = TO.fit_readout

        def fit_lower(z0, basis, visits, counts, phi, precision, iterations=20):  # projected onto beta <= 0
            beta, _ = orig_fit(z0, basis, visits, counts, phi, precision, iterations)
            beta = np.minimum(beta, 0.0)
            start = readout_objective(np.zeros_like(beta), z0, basis, visits, counts, phi, precision)[0]
            return beta, start - readout_objective(beta, z0, basis, visits, counts, phi, precision)[0]

        TO.fit_readout = fit_lower
    if direction == "grad":  # round 5's all-tensor variant (gradt is the package's gradient_step now)
        import onboard.vision.tta as TT

        def steepest_step(params_, lr, eps=1e-8):  # round 5: the gradient's own direction, not its sign
            # the same L2 length as the sign step (lr * sqrt(n)), over all tensors at once
            grads = [q.grad for q in params_]
            total = sum(float(g.square().sum()) for g in grads if g is not None) ** 0.5
            n_all = sum(g.numel() for g in grads if g is not None)
            out = []
            with torch.no_grad():
                for q, g in zip(params_, grads):
                    if g is None:
                        out.append(None)
                        continue
                    step = g * (-lr * n_all ** 0.5 / (total + eps))
                    q.add_(step)
                    q.grad = None
                    out.append(step)
            return out

        TT.first_adam_step = steepest_step
    if loss_floor or step_loss != "sppp":  # round 9: log(p + x * phi) in the step's loss, phi the acceptance test's false-positive floor
        import onboard.vision.tta as TT
        from onboard.core.sppp import A_POS, LOG_EPS

        floor_now = {"phi": LOG_EPS}

        def sppp_loss_floor(p, counts, a_neg, a_pos=A_POS, xp=np):
            lam = p + floor_now["phi"]
            if step_loss == "profile":  # minus the scale-free SPPP log-likelihood of the samples (every visit)
                return -(counts * xp.log(lam)).sum() + counts.sum() * xp.log(lam.sum())
            return (a_neg * p - a_pos * counts * xp.log(lam)).sum()

        TT.sppp_loss = sppp_loss_floor
        orig_step = TO.OnboardTTA._step_update

        def step_update(self, samples, step):
            idx, counts = TO.sample_indices(samples, self.grid)
            phi = TO.false_positive_floor(self.p0, idx, counts, self.fp_per_step, self.floor) if counts.sum() > 0 else 0.0
            floor_now["phi"] = max(LOG_EPS, (loss_floor or 1.0) * phi)
            try:
                return orig_step(self, samples, step)
            finally:
                floor_now["phi"] = LOG_EPS

        TO.OnboardTTA._step_update = step_update
    orig_update = TO.OnboardTTA.update

    def update(self, samples, step):  # also record how much better the query explains the samples than a flat map
        idx, counts = TO.sample_indices(samples, self.grid)
        q = float("nan")
        if counts.sum() > 0:
            phi = TO.false_positive_floor(self.p0, idx, counts, self.fp_per_step, self.floor)
            flat = np.full_like(self.p0, float(self.p0.mean()))
            q = -TO.likelihood_gain(flat, self.p0, idx, counts, phi) / TO.report_weight(counts)
        before = len(self.history)
        out = orig_update(self, samples, step)
        # one q per history record (a fallback arm's update appends two: the step's and the fallback's)
        self.query_vs_flat = getattr(self, "query_vs_flat", []) + [q] * (len(self.history) - before)
        h = self.history[-1]
        if h.reason == "accepted" and self.last_scores is not None:  # round 6: the kept map's move
            self.moves = getattr(self, "moves", {})
            self.moves[len(self.history) - 1] = self.move(self.last_scores.probabilities.reshape(-1))
        return out

    TO.OnboardTTA.update = update
    from onboard.core.metrics import rmse
    from onboard.core.scoremap import planner_map

    def move(self, p):  # round 6: how far a map moves the planner map from the query's (RMSE, the metric's units)
        if getattr(self, "_q_planner", None) is None:
            self._q_planner = planner_map(TO.to_grid(self.p0, self.grid))
        return rmse(planner_map(TO.to_grid(np.asarray(p), self.grid)), self._q_planner)

    TO.OnboardTTA.move = move
    if max_move is not None:
        orig_gain = TO.OnboardTTA.gain

        def gain(self, p, idx, counts):  # a candidate beyond the trust region is never kept
            return orig_gain(self, p, idx, counts) if self.move(p) <= max_move else -np.inf

        TO.OnboardTTA.gain = gain
    from onboard.core.scoremap import ScoreMap

    def accepted_map(self):  # round 11: the map this update kept (the step's or the fallback's), else None
        h = self.history[-1] if self.history else None
        if h is None or h.reason != "accepted":
            return None, None
        return h, self.last_scores if h.source == "step" else self.fallback.last_scores

    if mix is not None:  # round 11: soft acceptance (the planner flies the two maps' posterior mixture)
        orig_update_m = TO.OnboardTTA.update

        def update_mix(self, samples, step):
            out = orig_update_m(self, samples, step)
            h, kept = accepted_map(self)
            if out is None or kept is None or h.gain is None:
                return out  # rejected (the current, mixed map stays) or reverted (the query's)
            w = 1.0 / (1.0 + np.exp(-(float(h.gain) - float(mix))))
            p = w * kept.probabilities + (1.0 - w) * TO.to_grid(self.p0, self.grid)
            return ScoreMap.from_probabilities(p).planner

        TO.OnboardTTA.update = update_mix
    if union:  # round 11: TTA only adds to the query's map (raises missed habitats, never lowers seen ones)
        orig_update_u = TO.OnboardTTA.update
        union_of: dict = {}  # union=2: id(kept planner map) -> (that map, the union flown instead)

        def update_union(self, samples, step):
            out = orig_update_u(self, samples, step)
            _, kept = accepted_map(self)
            if out is None or kept is None:
                return out
            flown = ScoreMap.from_probabilities(np.maximum(kept.probabilities, TO.to_grid(self.p0, self.grid))).planner
            if union == 1:
                return flown
            union_of[id(out)] = (out, flown)  # union=2: the episode keeps (and RMSEs) the kept map, IS flies the union
            return out

        TO.OnboardTTA.update = update_union
        if union == 2:
            from onboard.planners.info_surfing import InformationSurfingPlanner as ISP
            from onboard.planners.rl import RLPlanner

            cls = RLPlanner if planner == "rl" else ISP
            orig_update_map = cls.update_map

            def update_map_u(self, score_map, state):
                kept_map, flown = union_of.pop(id(score_map), (None, None))
                orig_update_map(self, flown if kept_map is score_map else score_map, state)

            cls.update_map = update_map_u
    if freeze is not None:  # round 11: late updates cannot pay back: the map flown at step F x B stays
        orig_update_f = TO.OnboardTTA.update

        def update_freeze(self, samples, step):
            return None if step > float(freeze) * budget else orig_update_f(self, samples, step)

        TO.OnboardTTA.update = update_freeze
    extra = {"tta_mode": "onboard", "detector_recall": recall, "detector_fp_rate": fp}
    opts = BenchOptions("synth", split, planner, budget, seed=seed, tta=(arm != "none"), tta_scope="mlp", extra=extra)
    det = f"r{recall:g}_fp{fp:g}" + ("" if budget == 256 else f"_b{budget}") + ("" if planner == "is" else f"_{planner}")
    tag = f"{split}_{seed}_{n}_{det}_{arm}"
    t = time.time()
    res = []
    records = []
    for i in range(n):
        m = synth_suite.run_synth_episode(synth_suite.SynthJob(i, f"{split}{i}", split), opts)
        res.append((m.found_frac, m.rmse_first, m.rmse_last))
        for e in engines:
            qs = getattr(e, "query_vs_flat", [])
            mv = getattr(e, "moves", {})
            for j, h in enumerate(getattr(e, "history", [])):
                records.append(
                    (i, h.step, int(h.accepted), h.reason, h.gain, h.scale, qs[j] if j < len(qs) else None, mv.get(j))
                )
        engines.clear()
    r = np.array(res, dtype=float)
    OUT.mkdir(exist_ok=True)
    np.save(OUT / f"{tag}.npy", r)
    (OUT / f"{tag}.updates.json").write_text(json.dumps(records))
    hist = [h for h in records if h[3] != "no_detections"]
    if hist:
        print(f"  updates {len(hist)} accepted {sum(h[2] for h in hist) / len(hist):.2f}", flush=True)
    line = f"{tag:60s} found {100 * np.nanmean(r[:, 0]):.2f} rmse_last {np.nanmean(r[:, 2]):.4f} wall {time.time() - t:.0f}s"
    base = OUT / f"{split}_{seed}_{n}_{det}_none.npy"
    if arm != "none" and base.exists():
        b = np.load(base)
        d = 100 * (r[:, 0] - b[:, 0])
        dr = r[:, 2] - b[:, 2]
        hw = 1.96 * d.std(ddof=1) / np.sqrt(n)
        line += f"  d={d.mean():+.2f} +- {hw:.2f}  rmse_last_d={np.nanmean(dr):+.4f} +- {1.96 * np.nanstd(dr, ddof=1) / np.sqrt(n):.4f}"
    print(line, flush=True)
    with open(OUT / "log.txt", "a") as f:
        f.write(line + "  " + " ".join(sys.argv[5:]) + "\n")


if __name__ == "__main__":
    main()
