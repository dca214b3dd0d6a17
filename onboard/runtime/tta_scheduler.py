"""TTA scheduling with deadline and fallback: the loop never waits for an update.

Every `period_steps` steps, or after a step that found a target, the scheduler submits an update
with all measurements so far to a single worker thread. The planner keeps the last corrected map
until a new one has arrived in time and passed the guard. An update returns a planner map, or a
NewMap (the map the planner flies and the engine's estimate beside it: the onboard mode's union
flight rule), and take_new_map hands out a NewMap either way. An update may also return None: the
onboard TTA mode rejected it (it did not explain the observations better by its margin); that is logged
as `tta_rejected`, is not a fallback, and the last map stays. An update that misses the deadline
(real seconds, measured from submission), raises, or fails the guard is dropped and logged, and
the last corrected map stays in use. Only one update runs at a time: a trigger while one is
running is deferred to the first step after it finishes (the update then carries all samples).

A thread, not a process, because the torch / onnxruntime kernels release the GIL, the model
stays loaded once, and samples and maps are small. A late update cannot be killed inside a
thread: its result is discarded when it eventually returns, and the worker counts as busy.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TypeAlias

import numpy as np

from onboard.core.grid import GRID_N
from onboard.core.scoremap import NewMap, planner_map_problem
from onboard.core.sppp import Sample, should_trigger
from onboard.runtime.records import JsonDict


@dataclass(frozen=True)
class Rejected:
    """What an update returns when its engine rejected it (the last map stays): why, and figures."""

    reason: str
    detail: dict[str, float | None] = field(default_factory=dict)


@dataclass(frozen=True)
class Reverted:
    """What an update returns when its engine went back to the query's own map (the onboard mode:
    the map kept earlier stopped explaining the samples): applied like any map, logged as such."""

    planner_map: np.ndarray
    detail: dict[str, float | None] = field(default_factory=dict)


UpdateResult: TypeAlias = np.ndarray | NewMap | Rejected | Reverted | None  # None: rejected, no reason
# The worker's update. build_tta's also has warm_up(cell): one real update, the engine put back
# as it was (TTAScheduler.warm_up runs it before take-off; a plain function gets a zero-count call).
MapUpdate = Callable[[list[Sample], int], UpdateResult]
Log = Callable[..., None]


@dataclass
class _Job:
    id: int
    step: int
    n_samples: int
    t_submit: float
    missed_deadline: bool = False
    deadline_handle: asyncio.TimerHandle | None = None


@dataclass
class TTAStats:
    submitted: int = 0
    completed: int = 0
    applied: int = 0
    rejected: int = 0  # the onboard mode kept the last map (no better explanation of the data)
    reverted: int = 0  # the onboard mode went back to the query's map (counted in applied too)
    fallbacks: int = 0
    fallback_reasons: dict[str, int] = field(default_factory=dict)
    deferred: int = 0
    latencies_s: list[float] = field(default_factory=list)
    staleness_steps: list[int] = field(default_factory=list)  # applied step - submitted step

    def restore(self, saved: JsonDict) -> None:
        """Continue the counts of a previous session (from its checkpoint)."""
        self.submitted = int(saved["tta_submitted"])
        self.applied = int(saved["tta_updates_applied"])
        self.fallbacks = int(saved["tta_fallbacks"])
        self.fallback_reasons = dict(saved["tta_fallback_reasons"])
        self.deferred = int(saved["tta_deferred"])
        self.rejected = int(saved.get("tta_rejected", 0))
        self.reverted = int(saved.get("tta_reverted", 0))
        self.latencies_s = [float(x) for x in saved["latencies_s"]]
        self.completed = len(self.latencies_s)
        self.staleness_steps = [int(x) for x in saved.get("staleness_steps", [])]

    def report(self) -> JsonDict:
        lat = self.latencies_s
        return {
            "tta_submitted": self.submitted,
            "tta_updates_applied": self.applied,
            "tta_rejected": self.rejected,
            "tta_reverted": self.reverted,
            "tta_fallbacks": self.fallbacks,
            "tta_fallback_reasons": dict(self.fallback_reasons),
            "tta_deferred": self.deferred,
            "tta_latency_mean_s": float(np.mean(lat)) if lat else None,
            "tta_latency_max_s": float(np.max(lat)) if lat else None,
            "tta_staleness_steps_mean": float(np.mean(self.staleness_steps))
            if self.staleness_steps
            else None,
            "tta_staleness_steps_max": int(np.max(self.staleness_steps)) if self.staleness_steps else None,
            "staleness_steps": list(self.staleness_steps),
        }


class TTAScheduler:
    def __init__(
        self,
        update: MapUpdate,
        period_steps: int,
        deadline_s: float,
        log: Log,
        on_positive: bool = True,
        n: int = GRID_N,
        last_submit_step: int = 0,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.update, self.period_steps, self.deadline_s = update, period_steps, deadline_s
        self.on_positive, self.n, self.log = on_positive, n, log
        self.stats = TTAStats()
        self.clock = clock  # real seconds: deadlines bound compute (injected: tests run a fake one)
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="tta-worker")
        self._running: asyncio.Future[UpdateResult] | None = None
        self._ready: tuple[_Job, NewMap] | None = None
        self._deferred = False
        self._next_id = 0
        self.last_submit_step = last_submit_step

    @property
    def busy(self) -> bool:
        return self._running is not None and not self._running.done()

    def on_step(self, step: int, samples: Sequence[Sample], positive: bool) -> None:
        """Called after every step's measurement: submit an update if one is due."""
        due = should_trigger(
            step, int(positive and self.on_positive), self.last_submit_step, self.period_steps
        )
        if not (due or self._deferred):
            return
        if self.busy:
            if due and not self._deferred:
                self.stats.deferred += 1
                self.log("tta_deferred", step=step, reason="worker busy")
            self._deferred = True
            return
        self._submit(step, list(samples))

    def warm_up(self, cell: tuple[int, int]) -> float | None:
        """Run one update before the mission, in the worker, and wait for it (result discarded).

        The first update pays one-off costs (lazy imports - torch._dynamo and sympy, 800+ modules,
        on the first backward - allocator and thread-pool start-up) that hold the GIL for 100+ ms,
        and the objects they leave make the next full garbage collections 30-40 ms long: loop lag
        mid-flight. The update's own `warm_up(cell)` runs a real step on one detection and puts the
        engine back; a plain update function is called once with no detection. Returns the
        latency in seconds, or None if it raised (logged; in-flight updates will then fall back).
        """
        t0 = self.clock()
        warm: Callable[[tuple[int, int]], None] | None = getattr(self.update, "warm_up", None)
        try:
            if warm is not None:
                self._executor.submit(warm, cell).result()
            else:
                self._executor.submit(self.update, [(cell, 0)], 0).result()
        except Exception as exc:
            self.log("tta_warmup_failed", error=f"{type(exc).__name__}: {exc}"[:200])
            return None
        latency = self.clock() - t0
        self.log(
            "tta_warmup",
            latency_s=round(latency, 4),
            deadline_s=self.deadline_s,
            over_deadline=latency > self.deadline_s,
        )
        return latency

    def take_new_map(self, step: int) -> NewMap | None:
        """The newest guarded map (the planner's and the estimate), once, at a step boundary (None
        if nothing new)."""
        if self._ready is None:
            return None
        job, m = self._ready
        self._ready = None
        self.stats.applied += 1
        self.stats.staleness_steps.append(step - job.step)
        self.log(
            "tta_applied",
            job=job.id,
            submitted_step=job.step,
            applied_step=step,
            staleness_steps=step - job.step,
        )
        return m

    async def close(self) -> None:
        """Stop accepting work; a running update is left to finish in its thread (not awaited)."""
        self._executor.shutdown(wait=False, cancel_futures=True)

    # internals -------------------------------------------------------------------------------
    def _submit(self, step: int, samples: list[Sample]) -> None:
        loop = asyncio.get_running_loop()
        job = _Job(self._next_id, step, len(samples), self.clock())
        self._next_id += 1
        self._deferred = False
        self.last_submit_step = step
        self.stats.submitted += 1
        self.log("tta_submitted", job=job.id, step=step, samples=len(samples))
        fut = loop.run_in_executor(self._executor, self.update, samples, step)
        job.deadline_handle = loop.call_later(self.deadline_s, self._on_deadline, job, fut)
        fut.add_done_callback(lambda f: self._on_done(job, f))
        self._running = fut

    def _fallback(self, job: _Job, reason: str, latency_s: float, detail: str = "") -> None:
        self.stats.fallbacks += 1
        self.stats.fallback_reasons[reason] = self.stats.fallback_reasons.get(reason, 0) + 1
        self.log(
            "tta_fallback",
            job=job.id,
            step=job.step,
            reason=reason,
            latency_s=round(latency_s, 4),
            detail=detail[:200],
        )

    def _on_deadline(self, job: _Job, fut: asyncio.Future[UpdateResult]) -> None:
        if not fut.done():
            job.missed_deadline = True
            self._fallback(
                job,
                "deadline",
                self.clock() - job.t_submit,
                f"no result within {self.deadline_s:g} s; last corrected map kept",
            )

    def _on_done(self, job: _Job, fut: asyncio.Future[UpdateResult]) -> None:
        latency = self.clock() - job.t_submit
        if job.deadline_handle is not None:
            job.deadline_handle.cancel()
        if fut.cancelled():
            return
        if job.missed_deadline:
            self.log("tta_late_result_discarded", job=job.id, latency_s=round(latency, 4))
            return
        exc = fut.exception()
        if exc is not None:
            self._fallback(job, "error", latency, f"{type(exc).__name__}: {exc}")
            return
        if latency > self.deadline_s:  # finished after the deadline but before its timer ran
            self._fallback(job, "deadline", latency, "result arrived after the deadline")
            return
        result = fut.result()
        if result is None or isinstance(result, Rejected):  # not a failure: the last map stays
            self.stats.completed += 1
            self.stats.rejected += 1
            self.stats.latencies_s.append(latency)
            why = result or Rejected("unspecified")
            self.log(
                "tta_rejected",
                job=job.id,
                step=job.step,
                latency_s=round(latency, 4),
                reason=why.reason,
                **why.detail,
            )
            return
        if isinstance(result, Reverted):
            self.stats.reverted += 1
            self.log("tta_reverted", job=job.id, step=job.step, **result.detail)
            result = result.planner_map
        new = result if isinstance(result, NewMap) else NewMap(result, result)
        problem = planner_map_problem(new.flown, self.n) or planner_map_problem(new.estimate, self.n)
        if problem is not None:
            self._fallback(job, "guard", latency, problem)
            return
        self.stats.completed += 1
        self.stats.latencies_s.append(latency)
        self.log("tta_completed", job=job.id, step=job.step, latency_s=round(latency, 4))
        flown = np.asarray(new.flown, dtype=np.float64).copy()
        estimate = flown if new.estimate is new.flown else np.asarray(new.estimate, dtype=np.float64).copy()
        self._ready = (job, NewMap(flown, estimate))
