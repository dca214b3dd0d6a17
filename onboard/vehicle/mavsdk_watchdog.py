"""Stall watchdog for the MAVSDK adapter: holds or returns to launch when the application stops
feeding it.

Why a thread and not an asyncio task: MAVSDK keeps re-sending the last offboard setpoint from its
own thread, so PX4's offboard-loss failsafe never fires while the process lives - and the usual way
an application stalls is a blocked event loop (a long synchronous computation, a deadlock), in
which an asyncio watchdog would stall with it. This thread measures wall time and calls MAVSDK's
synchronous plugins directly, which are safe to use from any thread.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from onboard.periods import STALL_WATCHDOG_PERIOD_S

log = logging.getLogger(__name__)

WATCHDOG_ACTIONS = ("hold", "rtl")


class StallWatchdog:
    """Calls `on_expire(starved_s)` once when armed and not fed for `timeout_s` wall seconds.

    `now` is the wall clock (a fake one in tests, which call `check()` instead of starting the
    thread); the thread runs `check()` every `period_s`."""

    def __init__(
        self,
        timeout_s: float,
        on_expire: Callable[[float], None],
        period_s: float = STALL_WATCHDOG_PERIOD_S,
        now: Callable[[], float] = time.monotonic,
    ) -> None:
        if not timeout_s > 0:
            raise ValueError(f"watchdog timeout must be > 0 s, got {timeout_s}")
        self.timeout_s = timeout_s
        self._on_expire = on_expire
        self._period_s = period_s
        self._now = now
        self._lock = threading.Lock()
        self._armed = False
        self._last_feed = now()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="vehicle-watchdog", daemon=True)
        self.expired = False

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)

    def feed(self) -> None:
        with self._lock:
            self._last_feed = self._now()

    def arm(self) -> None:
        with self._lock:
            self._armed, self._last_feed = True, self._now()

    def disarm(self) -> None:
        with self._lock:
            self._armed = False

    @property
    def armed(self) -> bool:
        with self._lock:
            return self._armed

    def _run(self) -> None:
        while not self._stop.wait(self._period_s):
            self.check()

    def check(self) -> bool:
        """One turn: fire (and disarm) if armed and starved beyond the timeout. True if it fired."""
        with self._lock:
            starved = self._now() - self._last_feed
            fire = self._armed and starved > self.timeout_s
            if fire:
                self._armed = False
        if fire:
            self.expired = True
            try:
                self._on_expire(starved)
            except Exception:  # the watchdog must survive whatever the vehicle answers
                log.exception("watchdog action failed")
        return fire
