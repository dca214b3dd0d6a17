"""The live map: a small read-only web page of the flight, served by the runtime (aiohttp).

    server = LiveMapServer(cfg.live_map, grid, satellite_rgb, out_dir, name, budget, start_cell)
    url = server.start()        # binds before the flight: a port in use is one line, exit 2
    parts.sinks.append(server)  # every mission record: server(record), on the mission loop
    ...
    server.stop()

The page shows the satellite tile with the probability map the planner flies on, the track, the
vehicle, the detections and the mission's TTA / safety events (the same lines the ground station
gets), and updates over a websocket as the mission flies. GET only: nothing on the page or its
API changes the mission. It listens on 127.0.0.1 unless `live_map.host` says otherwise; on any
other address every request needs the token (`?token=...`, a random one unless given).

The server runs in a thread with its own event loop: the sink only hands the record over
(call_soon_threadsafe), so neither a slow browser nor PNG encoding ever holds up the mission
loop. The current map is read from the run directory's maps/map_NNNN.npy (written by the
runner when a TTA map is applied), so the page needs nothing from the runner but its records.

Why ~410 lines: the page (HTML, canvas drawing and websocket client, as one string) is served
from this module so a flashed install needs no static files; the server part is small.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import hmac
import json
import secrets
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import cv2
import numpy as np

from onboard.config import LiveMapConfig, MissionConfig
from onboard.core.episode import Cell
from onboard.core.grid import GeoGrid
from onboard.errors import UserError
from onboard.runtime.gcs_report import PREFIX, Progress, follow
from onboard.runtime.map_render import colour_map
from onboard.runtime.run_dir import MAP_GLOB, RunDir

if TYPE_CHECKING:  # aiohttp is imported in the server's thread, when it starts
    from aiohttp import web
    from aiohttp.typedefs import Handler, Middleware

    from onboard.runtime.mission import MissionParts

PAGE = Path(__file__).with_name("live_map_page.html")
LOOPBACK = ("127.0.0.1", "::1", "localhost")
MAP_ALPHA = 150  # of 255: the tile shows through the probability map
MAX_EVENTS = 40  # the newest events the page lists
BROADCAST_MIN_S = 0.2  # at most 5 updates a second to each browser
MAP_POLL_S = 0.5  # while a new map's file is expected
START_TIMEOUT_S = 10.0
SEND_TIMEOUT_S = 2.0


def map_png(values: np.ndarray) -> bytes:
    """A (24, 24) map as an RGBA PNG of 24 x 24 pixels, coloured as the run's PNG outputs."""
    rgb = colour_map(np.asarray(values, dtype=np.float64))
    bgra = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGRA)
    bgra[..., 3] = MAP_ALPHA
    png: bytes = cv2.imencode(".png", bgra)[1].tobytes()
    return png


class LiveMapState:
    """What the page shows, built from the mission's records (runs on the server's loop)."""

    def __init__(
        self, grid: GeoGrid, out_dir: Path, name: str, budget: int, start_cell: tuple[int, int]
    ) -> None:
        self.grid, self.run_dir = grid, RunDir(out_dir)
        self.maps_dir = self.run_dir.maps
        self.progress = Progress(name=name, budget=budget)
        row, col = grid.cell_to_pixel(cast(Cell, tuple(start_cell)))
        self.doc: dict[str, Any] = {
            "mission": name,
            "budget": budget,
            "step": 0,
            "found": 0,
            "battery_pct": None,
            "status": "waiting for the mission",
            "map_version": 0,
            "map_step": None,
            "maps_applied": 0,
            "fallbacks": 0,
            "track": [],
            "vehicle": None,
            "start": self._xy_px(row, col),
            "detections": [],
            "events": [],
            "updated_wall": time.time(),
        }
        self.map_png: bytes | None = None
        self._map_wanted: int | None = -1  # a map file to load: -1 the newest, k the one applied at step k

    def _xy_px(self, row: float, col: float) -> list[float]:
        n = float(self.grid.frame_px)
        return [round(col / n, 5), round(row / n, 5)]

    def _xy(self, lat: float | None, lon: float | None) -> list[float] | None:
        if lat is None or lon is None:
            return None
        return self._xy_px(*self.grid.latlon_to_pixel(float(lat), float(lon)))

    def apply(self, rec: dict[str, Any]) -> bool:
        """Take one record; True if the page should be updated."""
        d, ev = self.doc, rec.get("event")
        lines = follow(self.progress, rec)
        p = self.progress
        d.update(
            step=p.step,
            budget=p.budget,
            found=p.found,
            maps_applied=p.maps_applied,
            fallbacks=p.fallbacks,
            battery_pct=p.battery_pct,
        )
        if ev == "mission_start":
            d["mission"], d["status"] = p.name, "starting"
            self._map_wanted = -1
        elif ev == "takeoff":
            d["status"] = "taking off"
        elif ev == "step":
            xy = self._xy(rec.get("lat"), rec.get("lon"))
            if xy is not None:
                d["track"].append(xy)
                d["vehicle"] = xy
            d["status"] = "searching"
        elif ev == "detection":
            xy = self._xy(rec.get("lat"), rec.get("lon"))
            if xy is not None:
                d["detections"].append(
                    {"xy": xy, "confidence": rec.get("confidence"), "step": rec.get("step")}
                )
        elif ev == "tta_applied":
            self._map_wanted = int(rec.get("applied_step") or 0)
        elif ev == "return_to_launch":
            d["status"] = "returning to launch"
        elif ev == "safety_reaction":
            d["status"] = f"safety reaction: {rec.get('reason')}"
        elif ev == "landed":
            d["status"] = "landed"
            d["vehicle"] = self._xy(rec.get("lat"), rec.get("lon")) or d["vehicle"]  # home, after the RTL
        elif ev == "mission_end":
            d["status"] = f"mission ended: {rec.get('reason')}"
        for line in lines:
            text = line.text.removeprefix(PREFIX + " ")
            d["events"].append({"t": rec.get("t"), "severity": line.severity, "text": text})
        del d["events"][:-MAX_EVENTS]
        changed = self.load_map() or bool(lines) or ev in ("step", "detection", "takeoff", "mission_start")
        if changed:
            d["updated_wall"] = time.time()
        return changed

    def load_map(self) -> bool:
        """Load the map the records announced once its file is there; True if a new one was loaded."""
        if self._map_wanted is None:
            return False
        try:
            files = sorted(self.maps_dir.glob(MAP_GLOB))
        except OSError:
            return False
        if self._map_wanted >= 0:
            files = [f for f in files if f == self.run_dir.map_file(self._map_wanted)]
        if not files:
            return False
        try:
            values = np.load(files[-1], allow_pickle=False)
        except (OSError, ValueError):
            return False  # being replaced: the next poll has it
        self.map_png = map_png(values)
        self.doc["map_version"] += 1
        self.doc["map_step"] = int(files[-1].stem.split("_")[1])
        self._map_wanted = None
        return True

    @property
    def map_pending(self) -> bool:
        return self._map_wanted is not None


class LiveMapServer:
    def __init__(
        self,
        cfg: LiveMapConfig,
        grid: GeoGrid,
        satellite_rgb: np.ndarray | None,
        out_dir: Path,
        name: str,
        budget: int,
        start_cell: tuple[int, int],
    ) -> None:
        self.cfg = cfg
        self.token = cfg.token or (None if cfg.host in LOOPBACK else secrets.token_urlsafe(16))
        self.state = LiveMapState(grid, out_dir, name, budget, start_cell)
        tile = (
            satellite_rgb
            if satellite_rgb is not None
            else np.zeros((grid.frame_px, grid.frame_px, 3), np.uint8)
        )
        bgr = cv2.cvtColor(np.ascontiguousarray(tile), cv2.COLOR_RGB2BGR)
        self._tile_png: bytes = cv2.imencode(".png", bgr)[1].tobytes()
        self._page = PAGE.read_text(encoding="utf-8")
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: OSError | None = None
        self._stopping: asyncio.Event | None = None
        self._clients: set[web.WebSocketResponse] = set()
        self._last_broadcast = 0.0
        self._broadcast_handle: asyncio.TimerHandle | None = None
        self.port: int | None = None
        self.records = 0  # records taken (for tests and the terminal)

    # ----- lifecycle (caller's thread) -----
    @property
    def url(self) -> str:
        host = self.cfg.host if ":" not in self.cfg.host else f"[{self.cfg.host}]"
        shown = "127.0.0.1" if host in ("0.0.0.0", "[::]") else host
        return f"http://{shown}:{self.port}/" + (f"?token={self.token}" if self.token else "")

    def start(self) -> str:
        """Listen (in the server's thread); raises UserError naming the port if it cannot."""
        self._thread = threading.Thread(target=self._serve, name="live-map", daemon=True)
        self._thread.start()
        if not self._ready.wait(START_TIMEOUT_S):
            raise UserError(f"live_map: no answer from the server thread within {START_TIMEOUT_S:g} s")
        if self._error is not None:
            self._thread.join()
            self._thread = None
            where = f"{self.cfg.host}:{self.cfg.port}"
            if self._error.errno == errno.EADDRINUSE:
                raise UserError(
                    f"live_map: port {self.cfg.port} on {self.cfg.host} is in use (live_map.port, --live-map)"
                )
            raise UserError(f"live_map: cannot listen on {where}: {self._error.strerror or self._error}")
        return self.url

    def stop(self) -> None:
        loop, thread = self._loop, self._thread
        if loop is not None and thread is not None:
            with contextlib.suppress(RuntimeError):  # loop already closed
                # _main sets _stopping before the loop gets to anything else
                loop.call_soon_threadsafe(cast(asyncio.Event, self._stopping).set)
            thread.join(10.0)
        self._thread = None

    def __enter__(self) -> LiveMapServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ----- EventLog sink (mission loop) -----
    def __call__(self, record: dict[str, Any]) -> None:
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        with contextlib.suppress(RuntimeError):  # closed in between: the page is gone, the mission goes on
            loop.call_soon_threadsafe(self._take, record)

    # ----- the server's thread -----
    def _serve(self) -> None:
        loop = asyncio.new_event_loop()
        asyncio.set_event_loop(loop)
        self._loop = loop
        try:
            loop.run_until_complete(self._main())
        finally:
            loop.close()

    async def _main(self) -> None:
        from aiohttp import web

        self._stopping = asyncio.Event()
        app = web.Application(middlewares=[self._auth_middleware()])
        app.add_routes(
            [
                web.get("/", self._index),
                web.get("/tile.png", self._tile),
                web.get("/map.png", self._map),
                web.get("/state", self._state),
                web.get("/ws", self._ws),
            ]
        )
        runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await runner.setup()
        site = web.TCPSite(runner, self.cfg.host, self.cfg.port)
        try:
            await site.start()
        except OSError as exc:
            self._error = exc
            self._ready.set()
            await runner.cleanup()
            return
        self.port = runner.addresses[0][1] if runner.addresses else self.cfg.port  # port 0: the one given
        self._ready.set()
        poll = asyncio.ensure_future(self._poll_maps())
        await self._stopping.wait()
        poll.cancel()
        if self._broadcast_handle is not None:  # the last state (mission end) still goes out
            self._broadcast_handle.cancel()
            self._broadcast_handle = None
            data = json.dumps(self.state.doc)
            await asyncio.gather(*(self._send(ws, data) for ws in list(self._clients)))
        for ws in list(self._clients):
            await ws.close(message=b"mission over")
        await runner.cleanup()

    async def _poll_maps(self) -> None:
        while True:
            await asyncio.sleep(MAP_POLL_S)
            if self.state.map_pending and self.state.load_map():
                self._schedule_broadcast()

    def _take(self, record: dict[str, Any]) -> None:
        self.records += 1
        if self.state.apply(record):
            self._schedule_broadcast()

    def _schedule_broadcast(self) -> None:
        if self._broadcast_handle is not None:
            return  # one is already due
        wait = max(0.0, self._last_broadcast + BROADCAST_MIN_S - time.monotonic())
        loop = cast(asyncio.AbstractEventLoop, self._loop)  # runs on the server's loop, so it is set
        self._broadcast_handle = loop.call_later(wait, self._broadcast)

    def _broadcast(self) -> None:
        self._broadcast_handle = None
        self._last_broadcast = time.monotonic()
        data = json.dumps(self.state.doc)
        for ws in list(self._clients):
            asyncio.ensure_future(self._send(ws, data))

    async def _send(self, ws: web.WebSocketResponse, data: str) -> None:
        try:
            await asyncio.wait_for(ws.send_str(data), SEND_TIMEOUT_S)
        except Exception:  # a slow or gone browser: drop it, it reconnects
            self._clients.discard(ws)
            await ws.close()

    # ----- HTTP (GET only) -----
    def _token_ok(self, request: web.Request) -> bool:
        if self.token is None:
            return True
        given = request.query.get("token", "")
        return hmac.compare_digest(given.encode(), self.token.encode())

    def _auth_middleware(self) -> Middleware:
        from aiohttp import web

        @web.middleware
        async def auth(request: web.Request, handler: Handler) -> web.StreamResponse:
            if not self._token_ok(request):
                return web.Response(status=403, text="live map: token required (?token=...)\n")
            return await handler(request)

        return auth

    async def _index(self, request: web.Request) -> web.Response:
        from aiohttp import web

        return web.Response(text=self._page, content_type="text/html", headers={"Cache-Control": "no-store"})

    async def _tile(self, request: web.Request) -> web.Response:
        from aiohttp import web

        return web.Response(body=self._tile_png, content_type="image/png")

    async def _map(self, request: web.Request) -> web.Response:
        from aiohttp import web

        if self.state.map_png is None:
            return web.Response(status=404, text="no map yet\n")
        return web.Response(
            body=self.state.map_png, content_type="image/png", headers={"Cache-Control": "no-store"}
        )

    async def _state(self, request: web.Request) -> web.Response:
        from aiohttp import web

        return web.json_response(self.state.doc)

    async def _ws(self, request: web.Request) -> web.WebSocketResponse:
        from aiohttp import web

        ws = web.WebSocketResponse(heartbeat=10.0)
        await ws.prepare(request)
        self._clients.add(ws)
        try:
            await ws.send_str(json.dumps(self.state.doc))
            async for _ in ws:  # read-only: whatever the browser sends is ignored
                pass
        finally:
            self._clients.discard(ws)
        return ws


def serve_live_map(cfg: MissionConfig, parts: MissionParts, out_dir: Path) -> LiveMapServer | None:
    """Start the live map if the mission asks for it (live_map.enabled, --live-map); None if not."""
    if not cfg.live_map.enabled:
        return None
    server = LiveMapServer(
        cfg.live_map, parts.grid, parts.satellite_rgb, out_dir, cfg.name, cfg.budget, parts.start_cell
    )
    server.start()
    parts.sinks.append(server)
    return server
