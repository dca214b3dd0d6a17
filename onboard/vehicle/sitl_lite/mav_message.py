"""The type of a pymavlink message: pymavlink ships no type information, so a message is `Any`
(a `pymavlink.dialects.v20.common.MAVLink_message`: get_type(), get_srcSystem(), fields)."""

from __future__ import annotations

from typing import Any, TypeAlias

MavMessage: TypeAlias = Any
