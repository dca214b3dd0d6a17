"""The reference sensor rule (reference section 1).

Visiting a cell observes the 22x22 px window rows [y-11, y+11) x cols [x-11, x+11) around its
centre, clipped to the frame. The outer 2-px border of the frame is obstacle: a target there is
never found. A target is found when its pixel has been observed.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from onboard.core.grid import BORDER_PX, FRAME_PX, GRID_N, SENSOR_HALF_PX, cell_centres_px


def sensor_window(
    cell: tuple[int, int], n: int = GRID_N, frame_px: int = FRAME_PX, half: int = SENSOR_HALF_PX
) -> tuple[slice, slice]:
    """Row and column slices of the frame observed from `cell` (clipped to the frame)."""
    centres = cell_centres_px(n, frame_px)
    y, x = int(centres[cell[0]]), int(centres[cell[1]])
    return (
        slice(max(y - half, 0), min(y + half, frame_px)),
        slice(max(x - half, 0), min(x + half, frame_px)),
    )


def is_on_border(row: float, col: float, frame_px: int = FRAME_PX, border: int = BORDER_PX) -> bool:
    r, c = int(row), int(col)
    return r < border or c < border or r >= frame_px - border or c >= frame_px - border


def observing_cells(
    row: float,
    col: float,
    n: int = GRID_N,
    frame_px: int = FRAME_PX,
    half: int = SENSOR_HALF_PX,
    border: int = BORDER_PX,
) -> list[tuple[int, int]]:
    """All cells whose sensor window contains pixel (row, col); empty for border pixels.

    Windows of neighbouring cells overlap by up to a pixel, so a target can be seen from up to
    four cells.
    """
    if is_on_border(row, col, frame_px, border):
        return []
    r, c = int(row), int(col)
    centres = cell_centres_px(n, frame_px)
    rows = np.nonzero((centres - half <= r) & (r < centres + half))[0]
    cols = np.nonzero((centres - half <= c) & (c < centres + half))[0]
    return [(int(a), int(b)) for a in rows for b in cols]


def observed_mask(cells: Iterable[Sequence[int]], n: int = GRID_N, frame_px: int = FRAME_PX) -> np.ndarray:
    """Boolean frame mask of every pixel observed from the given cells."""
    mask = np.zeros((frame_px, frame_px), dtype=bool)
    for row, col in set(map(tuple, cells)):
        rs, cs = sensor_window((row, col), n, frame_px)
        mask[rs, cs] = True
    return mask
