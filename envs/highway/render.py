"""RGB drawing of a Highway state with numpy only (no display, no extra dependency).

Two lane strips of 100 cells; traffic in grey (fast lane) / blue (slow lane), the agent in
red, the finish line in white. Usable on any state, not only a live environment.
"""

from __future__ import annotations

import numpy as np

from envs.highway.dynamics import HighwayState
from envs.highway.schema import N_LANES, ROAD_LENGTH

CELL_PX = 8
LANE_PX = 18
MARGIN = 6
ROAD = np.array([60, 60, 60], dtype=np.uint8)
MARK = np.array([230, 230, 230], dtype=np.uint8)
AGENT = np.array([220, 30, 30], dtype=np.uint8)
CAR_COLOURS = (np.array([170, 170, 170], dtype=np.uint8), np.array([60, 120, 230], dtype=np.uint8))
GRASS = np.array([40, 120, 40], dtype=np.uint8)


def render_state(state: HighwayState) -> np.ndarray:
    """``(H, W, 3) uint8`` image of ``state``."""
    h = 2 * MARGIN + N_LANES * LANE_PX
    w = 2 * MARGIN + ROAD_LENGTH * CELL_PX + CELL_PX
    img = np.empty((h, w, 3), dtype=np.uint8)
    img[:] = GRASS
    img[MARGIN : h - MARGIN, MARGIN : MARGIN + ROAD_LENGTH * CELL_PX] = ROAD
    for ln in range(1, N_LANES):  # dashed lane separator
        y = MARGIN + ln * LANE_PX
        for x in range(MARGIN, MARGIN + ROAD_LENGTH * CELL_PX, 2 * CELL_PX):
            img[y - 1 : y + 1, x : x + CELL_PX] = MARK
    xf = MARGIN + ROAD_LENGTH * CELL_PX
    img[MARGIN : h - MARGIN, xf : xf + 2] = MARK

    def box(lane: int, cell: int, colour: np.ndarray) -> None:
        cell = min(cell, ROAD_LENGTH)
        y0 = MARGIN + lane * LANE_PX + 3
        x0 = MARGIN + cell * CELL_PX + 1
        img[y0 : y0 + LANE_PX - 6, x0 : x0 + CELL_PX - 2] = colour

    for _, lane, cell, _ in state.cars_on_road():
        box(lane, cell, CAR_COLOURS[lane % len(CAR_COLOURS)])
    box(state.ego_lane, state.ego_cell, AGENT)
    return img
