"""The `harder when` order evaluated on two concrete state views.

The compiler proves, over intervals, that every effect of a ``relax`` moves the state
down this order and every ``unrelax`` moves it up. This module is the same order computed
on real values: the runtime checks each candidate with it (so a hole in the proof rejects
a candidate instead of producing a false bug), replay checks recorded witnesses with it,
and the differential tests compare the proof against it.

Each entry ranks one reference (``cars``, ``ego.cell``, ``terrain[*].height``):

- ``more S`` / ``fewer S``: the number of elements of the set ``S``;
- ``higher X`` / ``lower X``: the value of ``X``;
- ``farther X from B``: ``abs(X - B)``.

A reference through a list compares element by element (lists keep their positions). A
reference through a set compares multisets: the second view is no harder than the first
when its values, sorted from hardest to easiest, can be matched one to one against the
first's, each no harder than its partner (so removing an element, or making one easier, is
easier). The views are easier, equal, harder or incomparable overall by combining every
entry: all entries no harder and one strictly easier is "easier", and so on.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from functools import lru_cache
from typing import Any, Literal

Relation = Literal["easier", "equal", "harder", "incomparable"]

_SIGN: dict[Relation, int] = {"easier": -1, "equal": 0, "harder": 1}


class OrderError(ValueError):
    """A view does not have the shape the order's references need."""


@lru_cache(maxsize=1024)
def _steps(ref: str) -> tuple[str, ...]:
    """``terrain[*].height`` -> ``["terrain", "*", "height"]``."""
    out: list[str] = []
    for part in ref.split("."):
        while part.endswith("[*]"):
            part = part[:-3]
            if part:
                out.append(part)
            out.append("*")
            part = ""
        if part:
            out.append(part)
    return tuple(out)


def _collect(node: Any, steps: Sequence[str], through_set: bool, sets: frozenset[str],
             prefix: str) -> tuple[list[Any], bool]:
    """All values the reference reaches, in view order, and whether a set was crossed."""
    frontier: list[Any] = [node]
    path = prefix
    for step in steps:
        nxt: list[Any] = []
        if step == "*":
            if path in sets:
                through_set = True
            for x in frontier:
                if not isinstance(x, (list, tuple)):
                    raise OrderError(f"`{path}` is not a collection in the view")
                nxt.extend(x)
            path += "[*]"
        else:
            for x in frontier:
                if not isinstance(x, dict) or step not in x:
                    raise OrderError(f"the view has no `{step}` under `{path or '<root>'}`")
                nxt.append(x[step])
            path = f"{path}.{step}" if path else step
        frontier = nxt
    return frontier, through_set


def _difficulty(x: Any, direction: str, baseline: float | None) -> float:
    """A number that is larger when the value is harder under the entry."""
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise OrderError(f"value {x!r} is not a number")
    try:
        if direction == "higher":
            d = float(x)
        elif direction == "lower":
            d = -float(x)
        else:
            d = abs(float(x) - float(baseline or 0.0))
    except OverflowError:
        raise OrderError(f"value {x!r} is too large to rank") from None
    if math.isnan(d):
        raise OrderError("a value is NaN")
    return d


def _combine(signs: Iterable[Relation]) -> Relation:
    seen = set(signs)
    if "incomparable" in seen or {"easier", "harder"} <= seen:
        return "incomparable"
    if "easier" in seen:
        return "easier"
    if "harder" in seen:
        return "harder"
    return "equal"


def _dominated(small: list[float], big: list[float]) -> bool:
    """Can every value of ``small`` be matched to its own value of ``big`` that is at least
    as hard? (Sorted greedy matching decides it.)"""
    if len(small) > len(big):
        return False
    a, b = sorted(small, reverse=True), sorted(big, reverse=True)
    return all(x <= y for x, y in zip(a, b, strict=False))


def _entry(before: dict[str, Any], after: dict[str, Any], entry: dict[str, Any],
           sets: frozenset[str]) -> Relation:
    direction = entry["direction"]
    steps = _steps(entry["ref"])
    xs, through_set = _collect(before, steps, False, sets, "")
    ys, _ = _collect(after, steps, False, sets, "")
    if direction in ("more", "fewer"):
        if len(xs) != 1 or len(ys) != 1:
            raise OrderError(f"`{entry['ref']}` does not name one set")
        if not isinstance(xs[0], (list, tuple)) or not isinstance(ys[0], (list, tuple)):
            raise OrderError(f"`{entry['ref']}` is not a collection in the view")
        n, m = len(xs[0]), len(ys[0])
        if direction == "fewer":
            n, m = -n, -m
        return "easier" if m < n else "harder" if m > n else "equal"
    baseline = entry.get("baseline")
    dx = [_difficulty(x, direction, baseline) for x in xs]
    dy = [_difficulty(y, direction, baseline) for y in ys]
    if not through_set:
        if len(dx) != len(dy):
            return "incomparable"
        return _combine("easier" if b < a else "harder" if b > a else "equal"
                        for a, b in zip(dx, dy, strict=True))
    down, up = _dominated(dy, dx), _dominated(dx, dy)
    if down and up:
        return "equal"
    return "easier" if down else "harder" if up else "incomparable"


def set_paths(variables: dict[str, Any]) -> frozenset[str]:
    """The references (``cars``, ``a.b[*].c``) that name sets, from the IR's variables."""
    out: set[str] = set()

    def walk(t: dict[str, Any], path: str) -> None:
        kind = t.get("kind")
        if kind == "record":
            for name, sub in t["fields"].items():
                walk(sub, f"{path}.{name}")
        elif kind in ("list", "set"):
            if kind == "set":
                out.add(path)
            walk(t["element"], path + "[*]")

    for name, t in variables.items():
        walk(t, name)
    return frozenset(out)


def compare_views(before: dict[str, Any], after: dict[str, Any],
                  harder: list[dict[str, Any]], variables: dict[str, Any] | None = None,
                  *, sets: frozenset[str] | None = None) -> Relation:
    """How ``after`` relates to ``before`` under the spec's ``harder when`` entries
    (the IR's ``harder`` list; ``variables`` is the IR's, to know which paths are sets,
    or pass ``sets`` from ``set_paths`` once). Raises ``OrderError`` when a view lacks a
    referenced value or holds a non-number."""
    if sets is None:
        sets = set_paths(variables or {})
    return _combine(_entry(before, after, e, sets) for e in harder)


def direction_holds(direction: str, relation: Relation) -> bool:
    """A ``relax`` may only go down the order (or stay), an ``unrelax`` only up."""
    if direction == "relax":
        return relation in ("easier", "equal")
    return relation in ("harder", "equal")


__all__ = ["OrderError", "Relation", "compare_views", "direction_holds", "set_paths"]
