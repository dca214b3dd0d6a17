"""SitlLite: the PX4-compatible test vehicle running in a background thread.

    with SitlLite(target_port=14540, speedup=5) as sitl:
        ...  # MAVSDK connects with udpin://127.0.0.1:14540
        sitl.stop_heartbeats()          # inject faults at run time
        sitl.state().mode, sitl.fence_polygons()

All methods are thread-safe; the vehicle runs until stop() (the context manager calls it).
"""

from __future__ import annotations

import math
import select
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from onboard.vehicle import px4_modes
from onboard.vehicle.sitl_lite.link import SitlLink
from onboard.vehicle.sitl_lite.mission_transfer import fence_polygons
from onboard.vehicle.sitl_lite.model import COMMAND_NAMES, PARAM_DEFAULTS, VehicleModel

PX4_SITL_HOME = (47.397742, 8.545594, 488.0)  # PX4 SITL's default home (Zurich)
TICK_S = 0.01
MAX_STEP_WALL_S = 0.2


@dataclass(frozen=True)
class SitlState:
    mode: str
    armed: bool
    in_air: bool
    lat: float
    lon: float
    alt_amsl_m: float
    rel_alt_m: float
    ned_m: tuple[float, float, float]
    speed_m_s: float
    battery_pct: float
    home: tuple[float, float, float]
    sim_time_s: float
    target_ned_m: tuple[float, float, float]  # where HOLD / takeoff / a reposition is heading


class SitlLite:
    def __init__(
        self,
        target_port: int = 14540,
        home: tuple[float, float, float] = PX4_SITL_HOME,
        speedup: float = 1.0,
        params: dict[str, float] | None = None,
        log: Callable[[str], None] | None = None,
        seed: int = 0,
        ready_after_s: float = 0.0,
        on_gcs_text: Callable[[str, str], None] | None = None,
    ) -> None:
        if not (speedup > 0 and math.isfinite(speedup)):
            raise ValueError(f"speedup must be a finite number > 0, got {speedup}")
        unknown = set(params or {}) - set(PARAM_DEFAULTS)
        if unknown:
            raise ValueError(f"unknown PX4 parameter(s) {sorted(unknown)}; known: {sorted(PARAM_DEFAULTS)}")
        self.target_port = target_port
        self.speedup = speedup
        self.model = VehicleModel(*home, ready_after_s=ready_after_s)
        self.model.params.update(params or {})
        self._log = log
        self._on_gcs_text = on_gcs_text  # (severity, text) of each STATUSTEXT from the companion
        self._gcs_seen = 0
        self._seed = seed
        self.link: SitlLink | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.error: BaseException | None = None
        self.texts_sent: list[str] = []  # every STATUSTEXT the vehicle sent, for tests

    # ----- lifecycle -----
    def start(self) -> SitlLite:
        if self._thread is not None:
            raise RuntimeError("SitlLite already started")
        self.link = SitlLink(self.model, self.target_port, seed=self._seed, speedup=self.speedup)
        self._lock = self.link.lock
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="sitl-lite", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self.link is not None:
            self.link.close()

    def __enter__(self) -> SitlLite:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _run(self) -> None:
        link = self.link
        assert link is not None
        last = time.monotonic()
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                dt = min(now - last, MAX_STEP_WALL_S)
                last = now
                with self._lock:
                    link.receive_all(now)
                    self.model.step(dt * self.speedup)
                    self.model.check_failsafes(now)
                    link.missions.tick(now)
                    texts = [t for _, t in self.model.texts]
                    self.texts_sent.extend(texts)
                    link.send_due(now)
                    gcs = link.gcs.texts[self._gcs_seen :]
                    self._gcs_seen += len(gcs)
                if self._log:
                    for text in texts:
                        self._log(text)
                if self._on_gcs_text:
                    for t in gcs:
                        self._on_gcs_text(t.severity, t.text)
                select.select([link.sock], [], [], TICK_S)
        except BaseException as exc:  # surfaced by check() / state() so tests never hang silently
            self.error = exc
            raise

    def check(self) -> None:
        if self.error is not None:
            raise RuntimeError(f"sitl-lite thread died: {self.error!r}") from self.error

    # ----- faults -----
    def drop_packets(self, fraction: float) -> None:
        if not 0.0 <= fraction <= 1.0:
            raise ValueError(f"drop fraction must be in [0, 1], got {fraction}")
        with self._lock:
            self._link().faults.drop_fraction = fraction

    def stop_heartbeats(self, stopped: bool = True) -> None:
        with self._lock:
            self._link().faults.heartbeats_stopped = stopped

    def refuse_command(self, command: str | int, refuse: bool = True) -> None:
        """Answer DENIED to a command: a MAV_CMD id or one of COMMAND_NAMES (arm, takeoff, ...)."""
        cmd = resolve_command(command)
        with self._lock:
            (self.model.faults.refuse_commands.add if refuse else self.model.faults.refuse_commands.discard)(
                cmd
            )

    def discard_fences(self, discard: bool = True) -> None:
        """Drop every uploaded fence at arming with PX4's STATUSTEXT (as PX4 does with an invalid one)."""
        with self._lock:
            self.model.faults.discard_fence = discard

    def set_gps_healthy(self, healthy: bool) -> None:
        with self._lock:
            self.model.faults.gps_ok = healthy

    def set_battery(self, pct: float) -> None:
        with self._lock:
            self.model.battery_pct = min(max(float(pct), 0.0), 100.0)

    def drain_battery(self, pct_per_s: float) -> None:
        """Battery drain in % per simulated second while armed (default: empty in 25 min)."""
        with self._lock:
            self.model.faults.battery_drain_pct_per_s = float(pct_per_s)

    def set_mode(self, name: str) -> None:
        """Switch mode as a pilot on the RC or a PX4 failsafe would (e.g. POSCTL, RETURN_TO_LAUNCH)."""
        if name not in px4_modes.MODES:
            raise ValueError(f"unknown PX4 mode {name!r}; known: {sorted(px4_modes.MODES)}")
        with self._lock:
            self.model.set_mode(name)
            self.model.say(f"Mode switched to {name} (pilot / failsafe)")

    def set_param(self, name: str, value: float) -> None:
        with self._lock:
            if name not in self.model.params:
                raise ValueError(f"unknown PX4 parameter {name!r}")
            self.model.params[name] = value

    # ----- state -----
    def state(self) -> SitlState:
        self.check()
        with self._lock:
            m = self.model
            lat, lon, alt = m.ned_to_global(m.pos)
            return SitlState(
                mode=m.mode,
                armed=m.armed,
                in_air=m.in_air,
                lat=lat,
                lon=lon,
                alt_amsl_m=alt,
                rel_alt_m=m.rel_alt_m,
                ned_m=(float(m.pos[0]), float(m.pos[1]), float(m.pos[2])),
                speed_m_s=float(math.hypot(m.vel[0], m.vel[1])),
                battery_pct=m.battery_pct,
                home=m.ned_to_global(m.home_ned),
                sim_time_s=m.t,
                target_ned_m=m.target_ned,
            )

    def fence_polygons(self) -> list[list[tuple[float, float]]]:
        with self._lock:
            return fence_polygons(self.model.fence_items)

    def received_count(self, message_type: str) -> int:
        with self._lock:
            return self._link().received[message_type]

    def gcs_texts(self, with_severity: bool = False) -> list[str] | list[tuple[str, str]]:
        """The STATUSTEXT lines received from the companion (any component but the autopilot), in
        order: texts, or (severity name, text) pairs."""
        with self._lock:
            texts = list(self._link().gcs.texts)
        return [(t.severity, t.text) for t in texts] if with_severity else [t.text for t in texts]

    def named_values(self) -> dict[str, float]:
        """The latest NAMED_VALUE_INT / _FLOAT received, by name."""
        with self._lock:
            return dict(self._link().gcs.named)

    def computer_status(self) -> dict[str, Any] | None:
        """The latest ONBOARD_COMPUTER_STATUS received (its fields), or None."""
        with self._lock:
            st = self._link().gcs.computer_status
            return None if st is None else dict(st)

    def commands(self) -> list[tuple[float, int, int]]:
        """(wall time, MAV_CMD, MAV_RESULT) of every command answered so far."""
        with self._lock:
            return list(self._link().commands)

    def wait_for(
        self, predicate: Callable[[SitlState], bool], timeout_s: float, what: str = "condition"
    ) -> SitlState:
        """Poll state() until predicate holds (wall timeout), else TimeoutError naming `what`."""
        deadline = time.monotonic() + timeout_s
        while True:
            st = self.state()
            if predicate(st):
                return st
            if time.monotonic() > deadline:
                raise TimeoutError(f"sitl-lite: {what} not reached within {timeout_s} s (state {st})")
            time.sleep(0.02)

    @property
    def local_port(self) -> int:
        """The UDP port the vehicle sends from (once started)."""
        return self._link().local_port

    def _link(self) -> SitlLink:
        if self.link is None:
            raise RuntimeError("SitlLite not started")
        return self.link


def resolve_command(command: str | int) -> int:
    if isinstance(command, int):
        return command
    if command.isdigit():
        return int(command)
    if command not in COMMAND_NAMES:
        raise ValueError(
            f"unknown command {command!r}; use a MAV_CMD number or one of {sorted(COMMAND_NAMES)}"
        )
    return COMMAND_NAMES[command]
