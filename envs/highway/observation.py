"""The policy's observation of a Highway state (scalar and batched; identical values).

Layout of the float32 vector (length ``OBS_SIZE`` = 68):

* ``[0, 31)``   lane 0 occupancy, cells ``ego_cell - BEHIND .. ego_cell + AHEAD`` (1 = a car);
* ``[31, 62)``  lane 1 occupancy, same window (every one of its 31 cells is kept);
* ``[62, 64)``  one-hot agent lane;
* ``[64, 67)``  one-hot *real* agent speed (2, 3, 4);
* ``[67]``      distance to go, ``max(0, 100 - ego_cell) / 100``.

Cells outside the road are empty. The published implementation observed a constant speed
and dropped a window column; the tests compare this vector against the state.
"""

from __future__ import annotations

import numpy as np

from envs.highway.dynamics import (
    MAX_SPEED,
    MIN_SPEED,
    ON,
    HighwayState,
    StateBatch,
)
from envs.highway.schema import N_LANES, ROAD_LENGTH

BEHIND = 10
AHEAD = 20
WINDOW = BEHIND + 1 + AHEAD
LANE_OFFSET = N_LANES * WINDOW
SPEED_OFFSET = LANE_OFFSET + N_LANES
N_SPEEDS = MAX_SPEED - MIN_SPEED + 1
DIST_INDEX = SPEED_OFFSET + N_SPEEDS
OBS_SIZE = DIST_INDEX + 1


def observe(state: HighwayState) -> np.ndarray:
    """The observation vector of one state."""
    obs = np.zeros(OBS_SIZE, dtype=np.float32)
    lo = state.ego_cell - BEHIND
    for _, lane, cell, _ in state.cars_on_road():
        i = cell - lo
        if 0 <= i < WINDOW:
            obs[lane * WINDOW + i] = 1.0
    obs[LANE_OFFSET + state.ego_lane] = 1.0
    obs[SPEED_OFFSET + state.ego_speed - MIN_SPEED] = 1.0
    obs[DIST_INDEX] = max(0, ROAD_LENGTH - state.ego_cell) / ROAD_LENGTH
    return obs


def observe_batch(batch: StateBatch) -> np.ndarray:
    """``(B, OBS_SIZE)`` observations, equal row by row to ``observe``."""
    n = len(batch)
    obs = np.zeros((n, OBS_SIZE), dtype=np.float32)
    rows = np.arange(n)
    idx = batch.cell - (batch.ego[:, 1:2] - BEHIND)
    visible = (batch.status == ON) & (idx >= 0) & (idx < WINDOW)
    r, j = np.nonzero(visible)
    obs[r, batch.lane[r, j] * WINDOW + idx[r, j]] = 1.0
    obs[rows, LANE_OFFSET + batch.ego[:, 0]] = 1.0
    obs[rows, SPEED_OFFSET + batch.ego[:, 2] - MIN_SPEED] = 1.0
    obs[:, DIST_INDEX] = np.maximum(0, ROAD_LENGTH - batch.ego[:, 1]) / ROAD_LENGTH
    return obs
