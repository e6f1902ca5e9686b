"""Exact JSON round-trip of Highway states, validated at the boundary (pydantic).

The JSON form is a plain object of integers, so ``state_from_json(state_to_json(s)) == s``
holds bit for bit and a state written by one process restores exactly in another.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from envs.highway.dynamics import (
    EMPTY,
    MAX_SPEED,
    MIN_SPEED,
    ON,
    WAITING,
    HighwayState,
)
from envs.highway.schema import MAX_CARS, N_LANES, ROAD_LENGTH

FORMAT = "pifuzz.highway.state/1"


class _StateModel(BaseModel):
    model_config = ConfigDict(extra="forbid")

    format: str = FORMAT
    t: int = Field(ge=0)
    ego: tuple[int, int, int]
    status: list[int] = Field(min_length=MAX_CARS, max_length=MAX_CARS)
    lane: list[int] = Field(min_length=MAX_CARS, max_length=MAX_CARS)
    cell: list[int] = Field(min_length=MAX_CARS, max_length=MAX_CARS)
    speed: list[int] = Field(min_length=MAX_CARS, max_length=MAX_CARS)

    @model_validator(mode="after")
    def _check(self) -> _StateModel:
        if self.format != FORMAT:
            raise ValueError(f"format must be {FORMAT!r}, got {self.format!r}")
        lane, cell, speed = self.ego
        if not 0 <= lane < N_LANES:
            raise ValueError(f"ego lane {lane} outside 0..{N_LANES - 1}")
        if not 0 <= cell < ROAD_LENGTH + MAX_SPEED + 1:
            raise ValueError(f"ego cell {cell} outside 0..{ROAD_LENGTH + MAX_SPEED}")
        if not MIN_SPEED <= speed <= MAX_SPEED:
            raise ValueError(f"ego speed {speed} outside {MIN_SPEED}..{MAX_SPEED}")
        for j in range(MAX_CARS):
            st, ln, c, w = self.status[j], self.lane[j], self.cell[j], self.speed[j]
            if st == EMPTY:
                if (ln, c, w) != (0, 0, 0):
                    raise ValueError(f"slot {j}: an empty slot has lane, cell, speed 0")
            elif st in (ON, WAITING):
                if not 0 <= ln < N_LANES or not 1 <= w <= 5:
                    raise ValueError(f"slot {j}: lane {ln} or speed {w} out of range")
                if st == ON and not 0 <= c < ROAD_LENGTH:
                    raise ValueError(f"slot {j}: cell {c} outside 0..{ROAD_LENGTH - 1}")
                if st == WAITING and c != 0:
                    raise ValueError(f"slot {j}: a waiting car has cell 0")
            else:
                raise ValueError(f"slot {j}: status {st} is not 0 (empty), 1 (on), 2 (waiting)")
        return self


def state_to_json(state: HighwayState) -> dict[str, Any]:
    return {
        "format": FORMAT,
        "t": state.t,
        "ego": [state.ego_lane, state.ego_cell, state.ego_speed],
        "status": list(state.status),
        "lane": list(state.lane),
        "cell": list(state.cell),
        "speed": list(state.speed),
    }


def state_from_json(data: Any) -> HighwayState:
    """Parse and validate; raises ``ValueError`` with the offending field on bad input."""
    try:
        m = _StateModel.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(x) for x in first.get("loc", ())) or "state"
        raise ValueError(f"invalid Highway state at {where}: {first['msg']}") from None
    return HighwayState(
        t=m.t,
        ego_lane=m.ego[0],
        ego_cell=m.ego[1],
        ego_speed=m.ego[2],
        status=tuple(m.status),
        lane=tuple(m.lane),
        cell=tuple(m.cell),
        speed=tuple(m.speed),
    )
