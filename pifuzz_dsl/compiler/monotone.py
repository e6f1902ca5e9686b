"""The monotonicity proof: does an effect make a state harder, easier, or can't we tell?

An effect is summarised as a *change* (a shift by an interval, a scaling toward or away
from a baseline by a factor interval, one element more or fewer) on one state key
(``terrain[*].height``, ``ego.cell``, ``cars``). The ``harder when`` entries on that key
say which direction is harder. The verdict is proven over the whole parameter domain
and the variable's declared bounds, or it is ``unknown``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from pifuzz_dsl.compiler.intervals import Interval

Verdict = Literal["harder", "easier", "neutral", "unknown", "unmentioned"]


@dataclass(frozen=True)
class Shift:
    amount: Interval


@dataclass(frozen=True)
class Scale:
    mode: Literal["toward", "away"]
    base: Interval
    factor: Interval


@dataclass(frozen=True)
class Count:
    delta: int


@dataclass(frozen=True)
class Opaque:
    why: str


Change = Shift | Scale | Count | Opaque


@dataclass(frozen=True)
class Entry:
    direction: Literal["more", "fewer", "higher", "lower", "farther"]
    baseline: float | None = None


def _flip(v: Verdict) -> Verdict:
    return {"harder": "easier", "easier": "harder"}.get(v, v)  # type: ignore[return-value]


def _up(change: Change, dom: Interval) -> tuple[Verdict, str]:
    """Does the change move the value up ('harder' here means 'higher')?"""
    if isinstance(change, Shift):
        a = change.amount
        if a.lo == 0 and a.hi == 0:
            return "neutral", "the amount is always 0"
        if a.lo >= 0:
            return "harder", ""
        if a.hi <= 0:
            return "easier", ""
        return "unknown", f"the amount ranges over {a.text()}, both signs"
    if isinstance(change, Scale):
        if not change.base.is_point:
            return "unknown", "the baseline is not a constant"
        b = change.base.lo
        if dom.lo >= b:
            toward = "easier"
        elif dom.hi <= b:
            toward = "harder"
        else:
            return "unknown", (f"the variable's domain {dom.text()} lies on both sides of the "
                               f"baseline {b:g}")
        return (toward, "") if change.mode == "toward" else (_flip(toward), "")
    return "unknown", change.why if isinstance(change, Opaque) else "not a scalar change"


def _farther(change: Change, dom: Interval, baseline: float) -> tuple[Verdict, str]:
    if isinstance(change, Scale):
        if not (change.base.is_point and change.base.lo == baseline):
            return "unknown", (f"scaling is relative to {change.base.text()}, but difficulty is "
                               f"the distance from {baseline:g}")
        return ("easier", "") if change.mode == "toward" else ("harder", "")
    if isinstance(change, Shift):
        a = change.amount
        if a.lo == 0 and a.hi == 0:
            return "neutral", "the amount is always 0"
        if a.lo >= 0 and dom.lo >= baseline:
            return "harder", ""
        if a.hi <= 0 and dom.hi <= baseline:
            return "harder", ""
        return "unknown", "a shift can cross the baseline, so its effect on the distance is unknown"
    return "unknown", change.why if isinstance(change, Opaque) else "not a scalar change"


def verdict(change: Change, entries: list[Entry], dom: Interval | None) -> tuple[Verdict, str]:
    """Combine every entry on the key; disagreeing entries give ``unknown``."""
    if not entries:
        return "unmentioned", ""
    if isinstance(change, Opaque):
        return "unknown", change.why
    results: list[tuple[Verdict, str]] = []
    for e in entries:
        if e.direction in ("more", "fewer"):
            if not isinstance(change, Count):
                results.append(("unknown", "a count entry does not rank a value change"))
                continue
            v: Verdict = "harder" if change.delta > 0 else "easier"
            results.append((v if e.direction == "more" else _flip(v), ""))
            continue
        if isinstance(change, Count) or dom is None:
            results.append(("unknown", "an element count change on a value entry"))
            continue
        if e.direction == "higher":
            results.append(_up(change, dom))
        elif e.direction == "lower":
            v, why = _up(change, dom)
            results.append((_flip(v), why))
        else:
            results.append(_farther(change, dom, e.baseline or 0.0))
    kinds = {v for v, _ in results if v != "neutral"}
    if not kinds:
        return "neutral", results[0][1]
    if "unknown" in kinds:
        return "unknown", next(w for v, w in results if v == "unknown")
    if len(kinds) > 1:
        return "unknown", "the `harder when` entries on this variable disagree"
    return kinds.pop(), ""
