"""What a ground station would show of the companion computer: sitl-lite records the STATUSTEXT,
NAMED_VALUE_INT / _FLOAT and ONBOARD_COMPUTER_STATUS it receives from components other than the
autopilot, so tests assert the operator's view (SitlLite.gcs_texts(), .named_values(), ...).

STATUSTEXT chunks (MAVLink 2: the same non-zero id, chunk_seq counting up, a chunk shorter than
50 characters ends the text) are joined as a ground station joins them.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mav

from onboard.vehicle.sitl_lite.mav_message import MavMessage

KINDS = ("STATUSTEXT", "NAMED_VALUE_INT", "NAMED_VALUE_FLOAT", "ONBOARD_COMPUTER_STATUS")
TEXT_LEN = 50
SEVERITY_NAMES = {
    v: k.removeprefix("MAV_SEVERITY_")
    for k, v in vars(mav).items()
    if k.startswith("MAV_SEVERITY_") and isinstance(v, int)
}


@dataclass(frozen=True)
class ReceivedText:
    wall: float
    component: int
    severity: str  # MAV_SEVERITY name: INFO, NOTICE, WARNING, CRITICAL, ...
    text: str


class GcsView:
    def __init__(self) -> None:
        self.texts: list[ReceivedText] = []
        self.named: dict[str, float] = {}
        self.counts: Counter[str] = Counter()
        self.computer_status: dict[str, Any] | None = None
        self._chunks: dict[tuple[int, int, int], list[str]] = {}

    def record(self, msg: MavMessage, wall_now: float) -> None:
        kind = msg.get_type()
        self.counts[kind] += 1
        comp = msg.get_srcComponent()
        if kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            text = text.split("\x00", 1)[0]
            cid = getattr(msg, "id", 0)
            if cid:
                key = (msg.get_srcSystem(), comp, cid)
                parts = self._chunks.setdefault(key, [])
                parts.append(text)
                if len(text) == TEXT_LEN:
                    return  # more chunks follow
                text = "".join(self._chunks.pop(key))
            self.texts.append(
                ReceivedText(wall_now, comp, SEVERITY_NAMES.get(msg.severity, str(msg.severity)), text)
            )
        elif kind in ("NAMED_VALUE_INT", "NAMED_VALUE_FLOAT"):
            name = msg.name if isinstance(msg.name, str) else msg.name.decode(errors="replace")
            self.named[name.split("\x00", 1)[0]] = msg.value
        elif kind == "ONBOARD_COMPUTER_STATUS":
            d = msg.to_dict()
            d.pop("mavpackettype", None)
            self.computer_status = d
