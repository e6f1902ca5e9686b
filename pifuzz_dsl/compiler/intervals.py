"""Closed-interval arithmetic over numbers: how the compiler bounds expressions.

Every numeric expression of a spec gets an interval that contains every value it can
take, given the declared bounds of state variables, parameter domains and helper return
types. Open endpoints of a float parameter (``(0.0, 1.0]``) are widened to closed ones:
that only makes the analysis more conservative.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Interval:
    lo: float
    hi: float
    is_int: bool = False

    @staticmethod
    def point(v: float, is_int: bool = False) -> Interval:
        return Interval(v, v, is_int)

    @property
    def is_point(self) -> bool:
        return self.lo == self.hi

    def __add__(self, o: Interval) -> Interval:
        return Interval(self.lo + o.lo, self.hi + o.hi, self.is_int and o.is_int)

    def __sub__(self, o: Interval) -> Interval:
        return Interval(self.lo - o.hi, self.hi - o.lo, self.is_int and o.is_int)

    def __neg__(self) -> Interval:
        return Interval(-self.hi, -self.lo, self.is_int)

    def __mul__(self, o: Interval) -> Interval:
        ps = [_mul(a, b) for a in (self.lo, self.hi) for b in (o.lo, o.hi)]
        return Interval(min(ps), max(ps), self.is_int and o.is_int)

    def contains_zero(self) -> bool:
        return self.lo <= 0 <= self.hi

    def div(self, o: Interval) -> Interval:
        """``self / o``; the caller has checked that ``o`` does not contain zero."""
        inv = Interval(1.0 / o.hi, 1.0 / o.lo)
        return (self * inv).as_float()

    def as_float(self) -> Interval:
        return Interval(self.lo, self.hi, False)

    def join(self, o: Interval) -> Interval:
        return Interval(min(self.lo, o.lo), max(self.hi, o.hi), self.is_int and o.is_int)

    def abs(self) -> Interval:
        if self.lo >= 0:
            return self
        if self.hi <= 0:
            return -self
        return Interval(0, max(-self.lo, self.hi), self.is_int)

    def within(self, o: Interval) -> bool:
        return o.lo <= self.lo and self.hi <= o.hi

    @property
    def width(self) -> float:
        return self.hi - self.lo

    def text(self) -> str:
        return f"[{_fmt(self.lo)}, {_fmt(self.hi)}]"


def _mul(a: float, b: float) -> float:
    # 0 * inf is 0 here: a zero factor pins the product whatever the other bound is.
    if a == 0 or b == 0:
        return 0.0
    return a * b


def _fmt(v: float) -> str:
    if math.isfinite(v) and float(v).is_integer():
        return str(int(v))
    return f"{v:.6g}"


def imin(a: Interval, b: Interval) -> Interval:
    return Interval(min(a.lo, b.lo), min(a.hi, b.hi), a.is_int and b.is_int)


def imax(a: Interval, b: Interval) -> Interval:
    return Interval(max(a.lo, b.lo), max(a.hi, b.hi), a.is_int and b.is_int)


def iclamp(x: Interval, lo: Interval, hi: Interval) -> Interval:
    return imin(imax(x, lo), hi)
