"""The ground station's view of the search, over the vehicle's own MAVSDK 4.x connection.

    link = MavsdkGcsLink(cfg.gcs)           # onboard.runtime.assemble builds it for a MAVLink vehicle
    vehicle.companions.append(link)         # attach(system) on connect, await detach() before disconnect
    event_log.subscribe(link)               # every mission record: link(record), on the mission loop

The runtime is a companion-computer component of the vehicle (sysid of the vehicle, component
195), so QGroundControl lists what it sends beside PX4's messages, through mavlink-router or
whatever routes the vehicle link:
- STATUSTEXT (ServerUtility.send_status_text): mission start / end, each detection with its
  position, each TTA map applied or fallen back, every safety reaction (onboard.runtime.gcs_report
  words them, at most 49 characters a line, rate-limited);
- NAMED_VALUE_INT / NAMED_VALUE_FLOAT (MavlinkDirect): STTA_STEP, STTA_BUDG, STTA_FOUND, STTA_TTA,
  STTA_TTAFB, STTA_PCT (QGC: MAVLink Inspector, or a telemetry value widget);
- ONBOARD_COMPUTER_STATUS (MavlinkDirect): CPU load per core, temperatures, memory, storage.

The sink only queues (under a lock, no I/O); one thread of the link's own makes every MAVSDK call,
so a slow or failing send never holds up the mission loop, and a failed send is counted, never
raised. The mission_end record comes after the vehicle has disconnected, so the end line is sent
when the link detaches, from what the records said so far.
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from onboard.config import GcsConfig
from onboard.periods import GCS_TICK_S
from onboard.runtime.board_status import BoardStatus
from onboard.runtime.gcs_report import GcsLine, GcsReport

log = logging.getLogger(__name__)
KEEPALIVE_PERIODS = 5  # progress values are repeated at least every this many periods (late GCS)
DETACH_TIMEOUT_S = 3.0


class MavsdkGcsLink:
    def __init__(
        self,
        cfg: GcsConfig | None = None,
        board: BoardStatus | None = None,
        wall: Callable[[], float] = time.monotonic,
    ) -> None:
        self.cfg = cfg or GcsConfig()
        self.board = board if board is not None else BoardStatus()
        self._wall = wall
        self.report = GcsReport(self.cfg.text_rate_hz)
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._text: Any = None  # MAVSDK's ServerUtility and MavlinkDirect, once attached
        self._direct: Any = None
        self._t0 = wall()
        self.sent: list[tuple[float, str, str]] = []  # (wall, severity, text) of every STATUSTEXT sent
        self.send_failures = 0

    # ----- EventLog sink (mission loop) -----
    def __call__(self, record: dict[str, Any]) -> None:
        with self._lock:
            lines = self.report.observe(record, self._wall())
        if lines:
            self._wake.set()

    # ----- MavsdkVehicle companion -----
    def attach(self, system: Any) -> None:
        """The vehicle connected: `system` is MAVSDK's synchronous System (plugins are made here)."""
        if not self.cfg.enabled or self._thread is not None:
            return
        from mavsdk.plugins.mavlink_direct import MavlinkDirect
        from mavsdk.plugins.server_utility import ServerUtility

        try:
            self._text, self._direct = ServerUtility(system), MavlinkDirect(system)
        except Exception as exc:  # the ground station's view must never stop the vehicle connecting
            log.warning("ground station reports off: %s", exc)
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="mavsdk-gcs", daemon=True)
        self._thread.start()

    async def detach(self) -> None:
        """The vehicle is about to disconnect: send the end line and what must still go, then stop."""
        if self._thread is None:
            return
        with self._lock:
            self.report.closing(self._wall())
        await asyncio.to_thread(self._finish)

    def _finish(self) -> None:
        self._stop.set()
        self._wake.set()
        thread, self._thread = self._thread, None
        if thread is None:
            return
        thread.join(DETACH_TIMEOUT_S)
        alive = thread.is_alive()
        if alive:  # a send still in MAVSDK: leave the plugins to the system's own teardown
            log.warning("ground station link did not stop within %g s", DETACH_TIMEOUT_S)
            return
        for plugin in (self._text, self._direct):
            if plugin is not None:
                plugin.destroy()
        self._text = self._direct = None

    # ----- the sending thread -----
    def _run(self) -> None:
        progress_due = status_due = 0.0
        last_progress = -1e9
        period, status_period = self.cfg.progress_period_s, self.cfg.computer_status_period_s
        while True:
            stopping = self._stop.is_set()
            now = self._wall()
            with self._lock:
                lines = self.report.queue.drain() if stopping else self.report.queue.due(now)
                changed = self.report.changed
                values = (
                    self.report.progress_values()
                    if self.report.progress.started
                    and now >= progress_due
                    and (changed or now - last_progress >= KEEPALIVE_PERIODS * period or stopping)
                    else None
                )
            for line in lines:
                self._send_text(line)
            if values is not None:
                self._send_values(values, now)
                last_progress, progress_due = now, now + period
            if status_period > 0 and now >= status_due and not stopping:
                self._send_status()
                status_due = now + status_period
            if stopping:
                return
            self._wake.wait(GCS_TICK_S)
            self._wake.clear()

    def _send_text(self, line: GcsLine) -> None:
        from mavsdk.plugins.server_utility import StatusTextType

        try:
            self._text.send_status_text(StatusTextType[line.severity], line.text)
            self.sent.append((time.time(), line.severity, line.text))
        except Exception as exc:  # link down, plugin gone: the GCS misses a line, the flight goes on
            self._failed("STATUSTEXT", exc)

    def _send_message(self, name: str, fields: dict[str, Any]) -> None:
        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        try:
            self._direct.send_message(MavlinkMessage(message_name=name, fields_json=json.dumps(fields)))
        except Exception as exc:
            self._failed(name, exc)

    def _send_values(self, values: dict[str, Any], now: float) -> None:
        boot_ms = int((now - self._t0) * 1000) & 0xFFFFFFFF
        for name, value in values.items():
            kind = "NAMED_VALUE_FLOAT" if isinstance(value, float) else "NAMED_VALUE_INT"
            self._send_message(kind, {"time_boot_ms": boot_ms, "name": name, "value": value})

    def _send_status(self) -> None:
        try:
            fields = self.board.sample()
        except Exception as exc:  # an odd /proc: skip this one
            self._failed("board status", exc)
            return
        self._send_message("ONBOARD_COMPUTER_STATUS", fields)

    def _failed(self, what: str, exc: Exception) -> None:
        self.send_failures += 1
        if self.send_failures <= 3:
            log.warning("ground station: %s not sent: %s", what, exc)
