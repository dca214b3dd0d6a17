"""Drawing one frame of a mission: the map in use, track, vehicle, detections, true targets,
with a header (mission, planner, step, map version in words) and a legend panel.

Frames are RGB uint8. The legend is drawn with the same primitives as the map, so a symbol in
the legend is exactly what it stands for on the map. Used for map_start.png / map_end.png and
every frame of mission.gif (onboard.runtime.outputs).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np

HEADER_PX = 48
PANEL_PX = 176  # legend panel, right of the map
FONT = cv2.FONT_HERSHEY_SIMPLEX
AA = cv2.LINE_AA
PLANNER_TITLES = {"is": "Information Surfing (is)", "lawnmower": "lawnmower", "greedy": "greedy"}

# RGB
WHITE = (255, 255, 255)
DARK = (18, 18, 24)
TEXT_DIM = (190, 190, 200)
TRACK = (255, 255, 255)
START = (60, 220, 60)
VEHICLE = (0, 200, 255)
DETECTION = (255, 235, 0)
TARGET_FOUND = (0, 255, 0)
TARGET_MISSED = (210, 210, 210)
OUTLINE = (0, 0, 0)
PALETTE_COLOURS = (
    WHITE,
    DARK,
    TEXT_DIM,
    TRACK,
    START,
    VEHICLE,
    DETECTION,
    TARGET_FOUND,
    TARGET_MISSED,
    OUTLINE,
)


def planner_title(name: str) -> str:
    return PLANNER_TITLES.get(name, name)


def map_version_words(versions: list[int], version: int) -> str:
    """'initial map' or 'TTA map 3 (applied at step 60)': which map the planner flies on."""
    if version == 0:
        return "initial map"
    k = sorted(set(versions)).index(version)
    return f"TTA map {k} (applied at step {version})"


def colour_map(values: np.ndarray) -> np.ndarray:
    """[0, 1] values -> RGB (inferno), the scale of the map and of the legend's colour bar."""
    grey = (np.clip(values, 0.0, 1.0) * 255).astype(np.uint8)
    rgb: np.ndarray = cv2.cvtColor(cv2.applyColorMap(grey, cv2.COLORMAP_INFERNO), cv2.COLOR_BGR2RGB)
    return rgb


# symbols (shared by map and legend) ---------------------------------------------------------
def draw_track(img: np.ndarray, pts: np.ndarray) -> None:
    if len(pts) > 1:
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, OUTLINE, 4, AA)
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, TRACK, 2, AA)


def draw_start(img: np.ndarray, xy: tuple[int, int]) -> None:
    cv2.circle(img, xy, 7, OUTLINE, 4, AA)
    cv2.circle(img, xy, 7, START, 2, AA)


def draw_vehicle(img: np.ndarray, xy: tuple[int, int]) -> None:
    cv2.circle(img, xy, 7, OUTLINE, -1, AA)
    cv2.circle(img, xy, 6, VEHICLE, -1, AA)


def draw_detection(img: np.ndarray, xy: tuple[int, int]) -> None:
    cv2.circle(img, xy, 10, OUTLINE, 4, AA)
    cv2.circle(img, xy, 10, DETECTION, 2, AA)


def draw_target(img: np.ndarray, xy: tuple[int, int], found: bool) -> None:
    cv2.drawMarker(img, xy, OUTLINE, cv2.MARKER_TILTED_CROSS, 11, 3, AA)
    cv2.drawMarker(img, xy, TARGET_FOUND if found else TARGET_MISSED, cv2.MARKER_TILTED_CROSS, 10, 1, AA)


def _text(
    img: np.ndarray,
    text: str,
    xy: tuple[int, int],
    scale: float = 0.45,
    colour: tuple[int, int, int] = WHITE,
    thickness: int = 1,
) -> None:
    cv2.putText(img, text, xy, FONT, scale, colour, thickness, AA)


# frame ---------------------------------------------------------------------------------------
@dataclass
class FrameInfo:
    """What a frame shows besides the map: everything is already resolved to pixels."""

    step: int
    budget: int
    map_words: str
    track_px: np.ndarray  # (k, 2) int32 x, y: the cells flown so far, start first
    detections_px: list[tuple[int, int]]
    targets_px: list[tuple[int, int, bool]]  # x, y, found by then; empty without ground truth


class FrameRenderer:
    """Draws frames for one mission: `frame(score_map, info)` -> RGB (HEADER + map, + legend panel)."""

    def __init__(
        self,
        frame_px: int,
        mission: str,
        planner: str,
        satellite_rgb: np.ndarray | None,
        has_ground_truth: bool,
    ) -> None:
        self.px, self.mission, self.planner = frame_px, mission, planner_title(planner)
        self.has_gt = has_ground_truth
        self.sat = None
        if satellite_rgb is not None:
            self.sat = cv2.resize(np.ascontiguousarray(satellite_rgb[..., :3]), (frame_px, frame_px))
        self.panel = self._legend()

    def frame(self, score_map: np.ndarray, info: FrameInfo) -> np.ndarray:
        heat = cv2.resize(colour_map(score_map), (self.px, self.px), interpolation=cv2.INTER_NEAREST)
        img = (
            heat if self.sat is None else cv2.addWeighted(self.sat, 0.45, heat, 0.55, 0)
        )  # one block per cell
        img = np.ascontiguousarray(img)
        for x, y, found in info.targets_px:
            draw_target(img, (x, y), found)
        draw_track(img, info.track_px)
        for xy in info.detections_px:
            draw_detection(img, xy)
        if len(info.track_px):
            # track_px is (k, 2): each row is one (x, y) pair
            draw_start(img, cast("tuple[int, int]", tuple(int(v) for v in info.track_px[0])))
            draw_vehicle(img, cast("tuple[int, int]", tuple(int(v) for v in info.track_px[-1])))
        body = np.hstack([img, self.panel])
        return np.vstack([self._header(info, body.shape[1]), body])

    def _header(self, info: FrameInfo, width: int) -> np.ndarray:
        h = np.full((HEADER_PX, width, 3), DARK, np.uint8)
        _text(h, f"{self.mission}  -  planner: {self.planner}", (8, 19), 0.52, WHITE, 1)
        line = f"step {info.step} / {info.budget}   {info.map_words}   detections: {len(info.detections_px)}"
        if self.has_gt:
            line += f"   true targets found: {sum(f for *_, f in info.targets_px)} / {len(info.targets_px)}"
        _text(h, line, (8, 40), 0.45, TEXT_DIM, 1)
        return h

    def _legend(self) -> np.ndarray:
        p = np.full((self.px, PANEL_PX, 3), DARK, np.uint8)
        _text(p, "score map", (12, 22), 0.5)
        _text(p, "(cell probability,", (12, 40), 0.38, TEXT_DIM)
        _text(p, "min-max scaled)", (12, 54), 0.38, TEXT_DIM)
        top, height = 66, 150
        bar = colour_map(np.linspace(1.0, 0.0, height)[:, None].repeat(18, axis=1))
        p[top : top + height, 14:32] = bar
        cv2.rectangle(p, (13, top - 1), (32, top + height), TEXT_DIM, 1)
        _text(p, "1.0  high", (40, top + 10), 0.4)
        _text(p, "0.5", (40, top + height // 2 + 4), 0.4)
        _text(p, "0.0  low", (40, top + height), 0.4)
        if self.sat is not None:
            _text(p, "over the satellite tile", (12, top + height + 20), 0.36, TEXT_DIM)
        items: list[tuple[str, Callable[[tuple[int, int]], None]]] = [
            (
                "track (cells flown)",
                lambda xy: draw_track(
                    p, np.array([[xy[0] - 9, xy[1] + 5], [xy[0] + 9, xy[1] - 5]], np.int32)
                ),
            ),
            ("start", lambda xy: draw_start(p, xy)),
            ("vehicle", lambda xy: draw_vehicle(p, xy)),
            ("detection", lambda xy: draw_detection(p, xy)),
        ]
        if self.has_gt:
            items += [
                ("true target, found", lambda xy: draw_target(p, xy, True)),
                ("true target, not found", lambda xy: draw_target(p, xy, False)),
            ]
        y = top + height + 48
        for label, draw in items:
            draw((24, y))
            _text(p, label, (44, y + 5), 0.4)
            y += 28
        return p
