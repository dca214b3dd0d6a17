"""What the ground station is told: the mission's records as short STATUSTEXT lines and progress.

Pure: records in (the dicts EventLog hands its sinks), lines and numbers out. The MAVSDK link
(onboard/vehicle/mavsdk_gcs.py) sends them to QGroundControl; the live map shows the same lines.

Every line is at most TEXT_WIDTH characters, so each goes out as one STATUSTEXT that any ground
station shows whole (MAVSDK would chunk a longer text with MAVLink 2's id / chunk_seq, which
only some ground stations join up); a longer one is split at word boundaries. Lines start with
PREFIX so the operator can tell them from PX4's.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

PREFIX = "STTA"
TEXT_WIDTH = 49  # STATUSTEXT holds 50; MAVSDK sends exactly 50 as two chunks (the second empty)
MAX_LINES = 3  # a long detail is cut after this many lines
GCS_TEXT_BURST = 5  # lines that may go at once before the sustained rate applies
MAX_PENDING = 20  # droppable lines waiting beyond this are dropped, oldest first
# MAVLink severities (MAV_SEVERITY), by name: the link maps them onto MAVSDK's enum
SEVERITIES = ("EMERGENCY", "ALERT", "CRITICAL", "ERROR", "WARNING", "NOTICE", "INFO", "DEBUG")


@dataclass(frozen=True)
class GcsLine:
    severity: str  # one of SEVERITIES
    text: str  # what describe() says; GcsReport queues it split into lines of <= TEXT_WIDTH
    keep: bool = True  # False: may be dropped when the rate limit backs up (TTA news)


@dataclass
class Progress:
    """What the mission has done so far, as the records tell it."""

    name: str = ""
    budget: int = 0
    step: int = 0
    found: int = 0  # new targets detected
    maps_applied: int = 0  # TTA maps the planner switched to
    fallbacks: int = 0  # TTA updates that kept the last good map
    battery_pct: float | None = None
    started: bool = False
    ended: bool = False  # the end line has been produced
    end_reason: str | None = None  # budget_end or the safety reaction's reason, once known

    def values(self) -> dict[str, int | float]:
        """Progress as MAVLink named values (names of at most 10 characters)."""
        pct = 100.0 * self.step / self.budget if self.budget else 0.0
        return {
            "STTA_STEP": self.step,
            "STTA_BUDG": self.budget,
            "STTA_FOUND": self.found,
            "STTA_TTA": self.maps_applied,
            "STTA_TTAFB": self.fallbacks,
            "STTA_PCT": round(pct, 1),
        }


def split_text(text: str, width: int = TEXT_WIDTH, max_lines: int = MAX_LINES) -> list[str]:
    """`text` as lines of at most `width` characters, split between words; continuation lines
    start with PREFIX + " ..", and a text cut after `max_lines` ends with "..."."""
    text = " ".join(str(text).split())
    lines: list[str] = []
    cont = f"{PREFIX} .. "
    while text:
        room = width if not lines else width - len(cont)
        if len(text) <= room:
            piece, text = text, ""
        else:
            cut = text.rfind(" ", 0, room + 1)
            if cut <= room // 3:  # one long word: cut it
                cut = room
            piece, text = text[:cut].rstrip(), text[cut:].lstrip()
        lines.append(piece if not lines else cont + piece)
        if len(lines) == max_lines and text:
            lines[-1] = lines[-1][: width - 3].rstrip() + "..."
            break
    return lines


def _f(v: object, fmt: str, none: str = "?") -> str:
    return none if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def describe(rec: dict[str, Any], p: Progress) -> list[GcsLine]:
    """The messages one record gives (after `p` has been updated with it); most give none."""
    ev = rec.get("event")
    if ev == "mission_start":
        k = rec.get("resumed_at_step") or 0
        text = (
            f"{PREFIX} resume {p.name} at {k}/{p.budget}"
            if k
            else f"{PREFIX} start {p.name}: {p.budget} moves, {rec.get('planner')}"
        )
        return _lines("NOTICE", text)
    if ev == "takeoff":
        return _lines("INFO", f"{PREFIX} takeoff to {_f(rec.get('altitude_m'), 'g')} m", keep=False)
    if ev == "detection":
        lat, lon = _f(rec.get("lat"), ".6f"), _f(rec.get("lon"), ".6f")
        return _lines(
            "NOTICE", f"{PREFIX} target {p.found} at {lat},{lon} c{_f(rec.get('confidence'), '.2f')}"
        )
    if ev == "tta_applied":
        return _lines(
            "INFO", f"{PREFIX} TTA map {p.maps_applied} applied, step {rec.get('applied_step')}", keep=False
        )
    if ev == "tta_fallback":
        return _lines(
            "NOTICE",
            f"{PREFIX} TTA fallback ({rec.get('reason')}) step {rec.get('step')}: map kept",
            keep=False,
        )
    if ev == "budget_capped":
        return _lines("NOTICE", f"{PREFIX} budget capped to {rec.get('budget')} moves (battery)")
    if ev == "budget_end":
        return _lines("INFO", f"{PREFIX} budget flown: {rec.get('steps')} moves")
    if ev == "safety_reaction":
        return _lines("CRITICAL", f"{PREFIX} SAFETY {rec.get('reason')}: {rec.get('detail', '')}")
    if ev == "px4_fence_missing":
        return _lines("WARNING", f"{PREFIX} PX4 dropped the fence: runtime fence only")
    if ev == "liveness_lapsed":
        return _lines("WARNING", f"{PREFIX} mission loop late: watchdog not fed", keep=False)
    if ev == "return_to_launch":
        return _lines("NOTICE", f"{PREFIX} returning to launch")
    if ev == "yielded":
        return _lines("WARNING", f"{PREFIX} yielded (pilot / PX4 failsafe): watching")
    if ev == "rtl_not_delivered":
        return _lines("CRITICAL", f"{PREFIX} RTL not delivered: vehicle unreachable")
    if ev == "landed":
        return _lines("NOTICE", f"{PREFIX} landed {_f(rec.get('home_distance_m'), '.0f')} m from home")
    if ev == "landing_timeout":
        return _lines("WARNING", f"{PREFIX} not landed in time: {rec.get('detail', '')}")
    if ev == "mission_abort":
        return _lines("CRITICAL", f"{PREFIX} abort {rec.get('reason')}: {rec.get('detail', '')}")
    if ev == "mission_end":
        return end_lines(p)
    return []


def end_lines(p: Progress) -> list[GcsLine]:
    return _lines("NOTICE", f"{PREFIX} end {p.end_reason or '?'}: {p.step}/{p.budget}, {p.found} found")


def _lines(severity: str, text: str, keep: bool = True) -> list[GcsLine]:
    return [GcsLine(severity, " ".join(text.split()), keep)]


def radio_lines(messages: list[GcsLine]) -> list[GcsLine]:
    """Messages as STATUSTEXT lines: each split into lines of at most TEXT_WIDTH characters."""
    return [GcsLine(m.severity, piece, m.keep) for m in messages for piece in split_text(m.text)]


def follow(p: Progress, rec: dict[str, Any]) -> list[GcsLine]:
    """Update `p` with one record; returns the lines it gives (the ground station's and the live map's)."""
    ev = rec.get("event")
    if ev == "mission_start":
        p.name, p.budget, p.started, p.ended = (
            str(rec.get("name", "")),
            int(rec.get("budget") or 0),
            True,
            False,
        )
        p.step = int(rec.get("resumed_at_step") or 0)
    elif ev == "step":
        p.step = int(rec.get("step") or 0)
        p.battery_pct = rec.get("battery_pct")
    elif ev == "detection":
        p.found += 1
    elif ev == "tta_applied":
        p.maps_applied += 1
    elif ev == "tta_fallback":
        p.fallbacks += 1
    elif ev == "budget_capped":
        p.budget = p.step + int(rec.get("budget") or 0)  # the moves that fit, from where it stands
    elif ev == "budget_end":
        p.end_reason = p.end_reason or "budget_end"
    elif ev == "safety_reaction":
        p.end_reason = str(rec.get("reason"))
    elif ev == "mission_end":
        p.end_reason = rec.get("reason") or p.end_reason
        if p.ended:  # already announced when the vehicle link closed
            return []
    lines = describe(rec, p)
    if ev == "mission_end":
        p.ended = True
    return lines


class GcsReport:
    """Follows the records: keeps `progress` and queues the lines for the ground station."""

    def __init__(
        self, text_rate_hz: float, burst: int = GCS_TEXT_BURST, max_pending: int = MAX_PENDING
    ) -> None:
        self.progress = Progress()
        self.queue = TextQueue(text_rate_hz, burst, max_pending)
        self.changed = False  # progress changed since the last progress_values()

    def observe(self, rec: dict[str, Any], now: float) -> list[GcsLine]:
        """Take one record (wall time `now`); returns the lines it queued."""
        lines = radio_lines(follow(self.progress, rec))
        self.changed = True
        for line in lines:
            self.queue.push(line, now)
        return lines

    def closing(self, now: float) -> list[GcsLine]:
        """The vehicle link is closing: the end line now (the mission_end record comes after it)."""
        p = self.progress
        if not p.started or p.ended:
            return []
        p.ended = True
        lines = radio_lines(end_lines(p))
        for line in lines:
            self.queue.push(line, now)
        return lines

    def progress_values(self) -> dict[str, int | float]:
        self.changed = False
        return self.progress.values()


class TextQueue:
    """Lines waiting for the radio, released by a token bucket (`rate_hz`, bursts of `burst`).

    Beyond `max_pending` waiting lines the oldest droppable one goes; lines with keep=True
    (mission, detections, safety) are never dropped. After drops, one line says how many."""

    def __init__(self, rate_hz: float, burst: int = GCS_TEXT_BURST, max_pending: int = MAX_PENDING) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self.rate_hz, self.burst, self.max_pending = rate_hz, burst, max_pending
        self._tokens = float(burst)
        self._t: float | None = None
        self.pending: deque[GcsLine] = deque()
        self.dropped = 0  # in all
        self._unreported = 0

    def push(self, line: GcsLine, now: float) -> None:
        self.pending.append(line)
        if len(self.pending) > self.max_pending:
            for old in self.pending:
                if not old.keep:
                    self.pending.remove(old)
                    self.dropped += 1
                    self._unreported += 1
                    break

    def due(self, now: float) -> list[GcsLine]:
        """The lines that may go out now (removed from the queue)."""
        if self._t is not None:
            self._tokens = min(float(self.burst), self._tokens + (now - self._t) * self.rate_hz)
        self._t = now
        out = []
        while self._tokens >= 1.0:
            if not self.pending and self._unreported:
                self.pending.append(
                    GcsLine("INFO", f"{PREFIX} {self._unreported} lines dropped (rate limit)")
                )
                self._unreported = 0
            if not self.pending:
                break
            out.append(self.pending.popleft())
            self._tokens -= 1.0
        return out

    def drain(self) -> list[GcsLine]:
        """Everything that must still go (closing): the kept lines, regardless of the rate."""
        out = [line for line in self.pending if line.keep]
        self.pending.clear()
        return out
