"""Loop-lag monitor: how long the asyncio loop was blocked, measured on the real clock.

A task sleeps a fixed short interval and measures how late it wakes up. Any stretch in which
the loop ran something without yielding (a slow callback, GIL contention with the TTA worker)
shows up as overshoot. It always uses real time, whatever Clock the mission runs on, because a
blocked loop is a real-time problem (telemetry and commands stall).
"""

from __future__ import annotations

import time

from onboard.clock import RealClock

INTERVAL_S = 0.005


class LoopLagMonitor:
    def __init__(self, interval_s: float = INTERVAL_S) -> None:
        self.interval_s = interval_s
        self.max_lag_s = 0.0
        self.samples = 0
        self.over_50ms = 0
        self._sum = 0.0
        self._clock = RealClock()
        self.worst: list[tuple[float, float]] = []  # (lag_s, time.time() at wake-up), the 5 largest

    async def run(self) -> None:
        while True:
            t0 = time.perf_counter()
            await self._clock.sleep(self.interval_s)
            lag = max(0.0, time.perf_counter() - t0 - self.interval_s)
            self.samples += 1
            self._sum += lag
            self.max_lag_s = max(self.max_lag_s, lag)
            self.over_50ms += lag > 0.05
            if len(self.worst) < 5 or lag > self.worst[-1][0]:
                self.worst = sorted([*self.worst, (lag, time.time())], reverse=True)[:5]

    @property
    def mean_lag_s(self) -> float:
        return self._sum / self.samples if self.samples else 0.0

    def report(self) -> dict:
        return {
            "loop_lag_max_ms": round(1000.0 * self.max_lag_s, 3),
            "loop_lag_mean_ms": round(1000.0 * self.mean_lag_s, 3),
            "loop_lag_samples": self.samples,
            "loop_lag_over_50ms": self.over_50ms,
            "loop_lag_worst": [{"ms": round(1000.0 * lag, 3), "wall": round(t, 4)} for lag, t in self.worst],
        }
