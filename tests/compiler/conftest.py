"""Shared fixtures for compiler tests: repository paths and a Highway view."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"


@pytest.fixture
def highway_view() -> dict:
    return json.loads((FIXTURES / "views" / "highway_view.json").read_text())


def _lane_speed(view: dict, lane: int) -> int:
    return 5 if lane == 0 else 1


def _free(view: dict, lane: int, cell: int) -> bool:
    return all(not (c["lane"] == lane and c["cell"] == cell) for c in view["cars"])


@pytest.fixture
def highway_helpers() -> dict:
    return {"lane_speed": _lane_speed, "free": _free}
