"""TTAScheduler: triggers, deferral, deadline fallback, late results, rejection, warm-up, stats.

The worker is a real thread; ordering is forced with threading.Event (no sleeps racing a
deadline): an update blocks until the test releases it.
"""

from __future__ import annotations

import asyncio
import threading

import numpy as np
import pytest

from onboard.core.sppp import TRIGGER_PERIOD, should_trigger
from onboard.runtime.tta_scheduler import TTAScheduler, TTAStats

GOOD = np.linspace(0.0, 1.0, 576).reshape(24, 24)


class Log:
    def __init__(self) -> None:
        self.events: list[tuple[str, dict]] = []

    def __call__(self, kind: str, **fields) -> None:
        self.events.append((kind, fields))

    def kinds(self) -> list[str]:
        return [k for k, _ in self.events]


class Worker:
    """An update that waits for `release` (when given) and returns `result`."""

    def __init__(self, result=GOOD, release: threading.Event | None = None, error: Exception | None = None):
        self.result, self.release, self.error = result, release, error
        self.calls: list[tuple[int, int]] = []  # (step, samples)
        self.started = threading.Event()

    def __call__(self, samples, step):
        self.calls.append((step, len(samples)))
        self.started.set()
        if self.release is not None:
            assert self.release.wait(10), "test never released the worker"
        if self.error is not None:
            raise self.error
        return self.result


async def _until(cond, what: str, timeout: float = 10.0) -> None:
    """Yield to the loop until cond() holds (the worker's done-callback runs on the loop)."""
    for _ in range(int(timeout / 0.005)):
        if cond():
            return
        await asyncio.sleep(0.005)
    raise AssertionError(f"timed out waiting for {what}")


def samples(k: int) -> list:
    return [((0, i % 24), 0) for i in range(k)]


def test_the_scheduler_and_the_bench_share_one_trigger_rule():
    """on_step submits exactly when core.sppp.should_trigger says so (the bench's rule)."""

    async def main():
        log, worker = Log(), Worker()
        s = TTAScheduler(worker, TRIGGER_PERIOD, 5.0, log)
        last = 0
        positives = {3, 4, 30}
        for step in range(1, 70):
            pos = step in positives
            expect = should_trigger(step, int(pos), last, TRIGGER_PERIOD)
            before = s.stats.submitted
            s.on_step(step, samples(step), pos)
            assert (s.stats.submitted > before) == expect, step
            if expect:
                last = step
                await _until(lambda: not s.busy, "the update")
                s.take_new_map(step)
        await s.close()
        return [c[0] for c in worker.calls]

    assert asyncio.run(main()) == [3, 4, 24, 30, 50]


def test_on_positive_off_triggers_only_on_the_period():
    async def main():
        worker = Worker()
        s = TTAScheduler(worker, 10, 5.0, Log(), on_positive=False)
        for step in range(1, 25):
            s.on_step(step, samples(step), True)
            await _until(lambda: not s.busy, "the update")
        await s.close()
        return [c[0] for c in worker.calls]

    assert asyncio.run(main()) == [10, 20]


def test_a_trigger_while_busy_is_deferred_and_then_carries_every_sample():
    async def main():
        release = threading.Event()
        log, worker = Log(), Worker(release=release)
        s = TTAScheduler(worker, 5, 30.0, log)
        s.on_step(1, samples(1), True)  # submitted, blocks
        await asyncio.get_running_loop().run_in_executor(None, worker.started.wait, 10)
        s.on_step(2, samples(2), True)  # deferred
        s.on_step(3, samples(3), True)  # still deferred, counted once
        assert s.stats.deferred == 1 and log.kinds().count("tta_deferred") == 1
        worker.release = None
        release.set()
        await _until(lambda: not s.busy, "the first update")
        s.on_step(4, samples(4), False)  # the deferred update goes now, with all 4 samples
        await _until(lambda: not s.busy, "the deferred update")
        await s.close()
        return worker.calls, s.stats

    calls, stats = asyncio.run(main())
    assert calls == [(1, 1), (4, 4)] and stats.submitted == 2 and stats.completed == 2


def test_a_late_result_falls_back_then_is_discarded_and_the_map_stays():
    async def main():
        release = threading.Event()
        log, worker = Log(), Worker(release=release)
        s = TTAScheduler(worker, 20, 0.05, log)
        s.on_step(1, samples(1), True)
        await _until(lambda: "tta_fallback" in log.kinds(), "the deadline")
        release.set()
        await _until(lambda: "tta_late_result_discarded" in log.kinds(), "the late result")
        new = s.take_new_map(2)
        await s.close()
        return new, s.stats, log

    new, stats, log = asyncio.run(main())
    assert new is None
    assert stats.fallbacks == 1 and stats.fallback_reasons == {"deadline": 1} and stats.applied == 0
    assert stats.completed == 0  # a discarded result is not a completed update


@pytest.mark.parametrize(
    ("result", "error", "reason"),
    [
        (np.full((24, 24), np.nan), None, "guard"),
        (np.zeros((12, 12)), None, "guard"),
        (GOOD * 3.0, None, "guard"),  # outside [0, 1]
        (GOOD, RuntimeError("boom"), "error"),
    ],
)
def test_a_bad_or_failing_update_falls_back_and_the_map_stays(result, error, reason):
    async def main():
        log, worker = Log(), Worker(result=result, error=error)
        s = TTAScheduler(worker, 20, 5.0, log)
        s.on_step(1, samples(1), True)
        await _until(lambda: not s.busy, "the update")
        await asyncio.sleep(0)
        new = s.take_new_map(2)
        await s.close()
        return new, s.stats, log

    new, stats, log = asyncio.run(main())
    assert new is None and stats.fallback_reasons == {reason: 1} and stats.applied == 0
    detail = [f["detail"] for k, f in log.events if k == "tta_fallback"][0]
    assert detail  # the log says why


def _one_update(result, event: str):
    """An update that returns `result`, submitted at step 1 and taken at step 2 once `event` is
    logged: (the map handed out, the stats, the log)."""

    async def main():
        log = Log()
        s = TTAScheduler(Worker(result=result), 20, 5.0, log)
        s.on_step(1, samples(1), True)
        await _until(lambda: event in log.kinds(), event)
        new = s.take_new_map(2)
        await s.close()
        return new, s.stats, log

    return asyncio.run(main())


def test_a_rejected_update_keeps_the_map_and_is_not_a_fallback():
    new, stats, _ = _one_update(None, "tta_rejected")
    assert new is None and stats.rejected == 1 and stats.fallbacks == 0 and stats.completed == 1


def test_an_applied_map_is_handed_out_once_with_its_staleness():
    async def main():
        log, worker = Log(), Worker()
        s = TTAScheduler(worker, 20, 5.0, log)
        s.on_step(7, samples(7), True)
        await _until(lambda: "tta_completed" in log.kinds(), "the update")
        first, second = s.take_new_map(9), s.take_new_map(10)
        await s.close()
        return first, second, s.stats

    first, second, stats = asyncio.run(main())
    assert first is not None and first.estimate is first.flown  # a plain map: flown and estimate are one
    np.testing.assert_array_equal(first.flown, GOOD)
    assert second is None and stats.applied == 1 and stats.staleness_steps == [2]


def test_the_deadline_is_measured_on_the_injected_clock():
    """A result the worker returns in no real time but 2 s on the scheduler's clock is late."""
    now = [100.0]

    def slow_update(smp, step):
        now[0] += 2.0
        return GOOD

    async def main():
        log = Log()
        s = TTAScheduler(slow_update, 20, 1.0, log, clock=lambda: now[0])
        s.on_step(1, samples(1), True)
        await _until(lambda: "tta_fallback" in log.kinds(), "the fallback")
        await s.close()
        return s.stats

    stats = asyncio.run(main())
    assert stats.fallback_reasons == {"deadline": 1} and stats.applied == 0


def test_warm_up_failure_is_logged_and_returns_none():
    async def main():
        log = Log()
        s = TTAScheduler(Worker(error=ValueError("no model")), 20, 5.0, log)
        lat = s.warm_up((3, 3))
        await s.close()
        return lat, log

    lat, log = asyncio.run(main())
    assert lat is None and log.kinds() == ["tta_warmup_failed"]
    assert "no model" in log.events[0][1]["error"]


def test_stats_survive_a_checkpoint_round_trip():
    st = TTAStats(
        submitted=9,
        applied=5,
        rejected=2,
        reverted=1,
        fallbacks=2,
        fallback_reasons={"deadline": 1, "guard": 1},
        deferred=3,
        latencies_s=[0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7],
        staleness_steps=[1, 2, 1, 3, 1],
    )
    st.completed = 7
    report = st.report()
    back = TTAStats()
    back.restore(report | {"latencies_s": st.latencies_s})
    assert back.report() == report and back.completed == st.completed


def test_a_rejection_logs_its_reason_and_figures():
    from onboard.runtime.tta_scheduler import Rejected

    async def main():
        log = Log()
        s = TTAScheduler(Worker(result=Rejected("not_better", {"gain_nats": 0.2})), 20, 5.0, log)
        s.on_step(1, samples(1), True)
        await _until(lambda: "tta_rejected" in log.kinds(), "the rejection")
        await s.close()
        return [f for k, f in log.events if k == "tta_rejected"][0], s.stats

    event, stats = asyncio.run(main())
    assert event["reason"] == "not_better" and event["gain_nats"] == 0.2 and stats.rejected == 1


def test_a_revert_is_logged_and_its_map_applied():
    from onboard.runtime.tta_scheduler import Reverted

    query_map = np.random.default_rng(0).uniform(0.05, 0.95, size=(24, 24))

    applied, stats, log = _one_update(Reverted(query_map, {"gain_nats": 0.4}), "tta_completed")
    event = [f for k, f in log.events if k == "tta_reverted"][0]
    assert event["gain_nats"] == 0.4 and stats.reverted == 1 and stats.rejected == 0
    assert applied is not None and np.array_equal(applied.flown, query_map)
    assert applied.estimate is applied.flown  # a revert's estimate is the query's map it flies


def test_a_map_pair_hands_out_both_maps_copied():
    """The onboard mode's union flight rule returns NewMap(flown, estimate): both come out of
    take_new_map (copies: the engine may reuse its arrays)."""
    from onboard.core.scoremap import NewMap

    estimate = GOOD * 0.5
    new, _, _ = _one_update(NewMap(GOOD, estimate), "tta_completed")
    assert new is not None and new.flown is not GOOD and new.estimate is not estimate
    np.testing.assert_array_equal(new.flown, GOOD)
    np.testing.assert_array_equal(new.estimate, estimate)


def test_a_map_pair_with_a_bad_estimate_fails_the_guard():
    """The guard reads both maps: a NaN estimate is a fallback, and the last map stays."""
    from onboard.core.scoremap import NewMap

    bad = GOOD.copy()
    bad[3, 4] = np.nan
    new, stats, log = _one_update(NewMap(GOOD, bad), "tta_fallback")
    assert new is None and stats.fallbacks == 1 and stats.applied == 0
    assert [f for k, f in log.events if k == "tta_fallback"][0]["reason"] == "guard"
