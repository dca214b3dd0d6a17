"""`searchtta sitl-lite`: run the PX4-compatible test vehicle on 127.0.0.1 until Ctrl-C."""

from __future__ import annotations

import argparse
import json
import textwrap
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from onboard.errors import UserError
from onboard.vehicle.sitl_lite.model import COMMAND_NAMES
from onboard.vehicle.sitl_lite.server import PX4_SITL_HOME, SitlLite, resolve_command

STATUS_PERIOD_S = 2.0


class _Help(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """The epilog as written, and each option's default once (none for flags and unset options)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        if action.default in (None, False, []) or "default" in (action.help or ""):
            return action.help or ""
        return super()._get_help_string(action) or ""


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "sitl-lite",
        help="PX4-compatible MAVLink test vehicle (dry-run the MAVLink path without PX4)",
        description=textwrap.fill(
            "Run a PX4-compatible MAVLink vehicle (point-mass quadrotor, PX4 modes, health, home, "
            "battery, takeoff/hold/RTL/land/offboard/reposition, mission + geofence upload, failsafes) "
            "on 127.0.0.1. Like PX4 SITL's onboard link it sends to UDP --port, where the runtime listens: "
            "`searchtta run --vehicle udpin://127.0.0.1:14540`. Stop with Ctrl-C.",
            100,
        ),
        formatter_class=_Help,
        epilog=textwrap.fill(
            "home: PX4 SITL's default (Zurich 47.397742, 8.545594; PX4's SIH airframe uses Montreal) "
            "unless --home LAT,LON or --mission puts it at a mission's start cell. The runtime refuses to "
            "arm farther than the mission's flight.max_transit_m (2 km) from the search area, as it "
            "would on a real vehicle. The bundled demo: `searchtta sitl-lite --mission demo`.",
            100,
        )
        + "\n\n"
        + textwrap.fill(
            "time: --speedup S flies S times faster than real time; run the mission with the same "
            "--speedup so that both share one time base (MAVLink timing stays real time).",
            100,
        ),
    )
    p.add_argument(
        "--port", type=int, default=14540, help="UDP port the runtime listens on (udpin://127.0.0.1:PORT)"
    )
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--home",
        default=None,
        help=f"home position LAT,LON[,ALT_AMSL] in degrees / metres (default {PX4_SITL_HOME[0]},{PX4_SITL_HOME[1]})",
    )
    where.add_argument(
        "--mission",
        default=None,
        metavar="PATH|demo",
        help="put home at this mission's start cell ('demo': the bundled demo mission)",
    )
    p.add_argument("--speedup", type=float, default=1.0, help="simulated time runs this many times faster")
    p.add_argument(
        "--takeoff-alt",
        type=float,
        default=None,
        help="MIS_TAKEOFF_ALT in metres (PX4's own is 2.5; the runtime sets its altitude)",
    )
    p.add_argument(
        "--ready-after",
        type=float,
        default=0.0,
        metavar="S",
        help="simulated seconds from start until healthy and armable (default 0; real PX4 SIH: about 35)",
    )
    p.add_argument(
        "--endurance-min",
        type=float,
        default=25.0,
        help="battery endurance: minutes from full to empty while armed",
    )
    f = p.add_argument_group("fault injection")
    f.add_argument(
        "--drop", type=float, default=0.0, metavar="FRACTION", help="drop this fraction of packets"
    )
    f.add_argument(
        "--no-heartbeat", action="store_true", help="never send HEARTBEAT (MAVSDK will not connect)"
    )
    f.add_argument(
        "--refuse",
        action="append",
        default=[],
        metavar="COMMAND",
        help=f"answer DENIED to this command (one of {', '.join(sorted(COMMAND_NAMES))} or a MAV_CMD id); repeatable",
    )
    f.add_argument("--gps-unhealthy", action="store_true", help="report GPS unhealthy (not armable)")
    f.add_argument(
        "--discard-fence",
        action="store_true",
        help="drop every uploaded fence at arming, as PX4 does an invalid one",
    )
    f.add_argument(
        "--battery", type=float, default=None, metavar="PCT", help="start with this battery charge"
    )
    f.add_argument(
        "--drain",
        type=float,
        default=None,
        metavar="PCT_PER_S",
        help="battery drain per simulated second (overrides --endurance-min)",
    )
    f.add_argument("--quiet", action="store_true", help="only print vehicle messages, no periodic status")
    p.add_argument(
        "--json",
        action="store_true",
        help='print JSON lines for scripts: {"event": "start" | "text" | "gcs_text" | "status" | "stop", ...}',
    )
    p.set_defaults(func=run)


def parse_home(text: str) -> tuple[float, float, float]:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise UserError(f"--home must be LAT,LON[,ALT], got {text!r}") from None
    if len(vals) not in (2, 3) or not (-90 <= vals[0] <= 90 and -180 <= vals[1] <= 180):
        raise UserError(f"--home must be LAT,LON[,ALT] with a valid latitude/longitude, got {text!r}")
    return vals[0], vals[1], vals[2] if len(vals) == 3 else PX4_SITL_HOME[2]


def mission_home(mission: str) -> tuple[float, float, float]:
    """Home at the start cell of a mission file ('demo': the bundled demo)."""
    from onboard.config import load_mission
    from onboard.runtime.assemble import mission_start_latlon
    from onboard.runtime.cli import DEMO_MISSION_FILE

    path = DEMO_MISSION_FILE if mission == "demo" else Path(mission)
    lat, lon = mission_start_latlon(load_mission(path))
    return lat, lon, PX4_SITL_HOME[2]


def run(args: argparse.Namespace) -> int:
    if args.mission is not None:
        home = mission_home(args.mission)
    else:
        home = parse_home(args.home or f"{PX4_SITL_HOME[0]},{PX4_SITL_HOME[1]}")
    if not 1 <= args.port <= 65535:
        raise UserError(f"--port must be 1..65535, got {args.port}")
    if not 0.0 <= args.drop <= 1.0:
        raise UserError(f"--drop must be in [0, 1], got {args.drop}")
    if not args.endurance_min > 0 or not args.ready_after >= 0:
        raise UserError("--endurance-min must be > 0 and --ready-after >= 0")
    params = {} if args.takeoff_alt is None else {"MIS_TAKEOFF_ALT": args.takeoff_alt}
    try:
        refused = [resolve_command(c) for c in args.refuse]
        out: Callable[[Any], None] = _json_out if args.json else _print
        say, gcs = (_json_text, _json_gcs_text) if args.json else (_print, _print_gcs_text)
        sitl = SitlLite(
            args.port,
            home=home,
            speedup=args.speedup,
            params=params,
            log=say,
            ready_after_s=args.ready_after,
            on_gcs_text=gcs,
        )
    except ValueError as exc:
        raise UserError(str(exc)) from None
    with sitl:
        sitl.drop_packets(args.drop)
        sitl.stop_heartbeats(args.no_heartbeat)
        sitl.set_gps_healthy(not args.gps_unhealthy)
        sitl.discard_fences(args.discard_fence)
        sitl.drain_battery(100.0 / (args.endurance_min * 60.0))
        for cmd in refused:
            sitl.refuse_command(cmd)
        if args.battery is not None:
            sitl.set_battery(args.battery)
        if args.drain is not None:
            sitl.drain_battery(args.drain)
        speed = "" if args.speedup == 1.0 else f" --speedup {args.speedup:g}"
        url = f"udpin://127.0.0.1:{args.port}"
        local_port = sitl.local_port
        if args.json:
            start = {
                "home": list(home),
                "url": url,
                "speedup": args.speedup,
                "endurance_min": args.endurance_min,
            }
            out({"event": "start", **start, "local_port": local_port})
        else:
            out(
                f"sitl-lite: PX4-compatible vehicle at {home[0]:.6f},{home[1]:.6f} sending to udp 127.0.0.1:{args.port} "
                f"(from port {local_port}), speed-up x{args.speedup:g}, battery {args.endurance_min:g} min. "
                f"Fly it with: searchtta run --vehicle {url}{speed}. Ctrl-C stops."
            )
        try:
            while True:
                time.sleep(STATUS_PERIOD_S)
                sitl.check()
                if args.quiet:
                    continue
                s = sitl.state()
                if args.json:
                    out({"event": "status", **{k: getattr(s, k) for k in STATUS_KEYS}})
                    continue
                out(
                    f"[t={s.sim_time_s:7.1f}s] {s.mode:<16} {'ARMED' if s.armed else 'disarmed':<8} "
                    f"alt {s.rel_alt_m:6.1f} m  speed {s.speed_m_s:4.1f} m/s  "
                    f"N {s.ned_m[0]:7.1f} E {s.ned_m[1]:7.1f}  battery {s.battery_pct:5.1f}%"
                )
        except KeyboardInterrupt:
            out({"event": "stop"} if args.json else "sitl-lite: stopping")
    return 0


STATUS_KEYS = ("sim_time_s", "mode", "armed", "in_air", "lat", "lon", "rel_alt_m", "speed_m_s", "battery_pct")


def _json_out(record: dict[str, Any]) -> None:
    print(json.dumps(record), flush=True)


def _print(text: str) -> None:
    print(text, flush=True)


def _json_text(text: str) -> None:
    _json_out({"event": "text", "text": text})


def _json_gcs_text(severity: str, text: str) -> None:
    _json_out({"event": "gcs_text", "severity": severity, "text": text})


def _print_gcs_text(severity: str, text: str) -> None:
    _print(f"ground station <- companion [{severity}] {text}")
