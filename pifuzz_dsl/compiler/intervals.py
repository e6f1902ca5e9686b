"""Closed-interval arithmetic over numbers: how the compiler bounds expressions.

Every numeric expression of a spec gets an interval that contains every value it can
take, given the declared bounds of state variables, parameter domains and helper return
types. Open endpoints of a float parameter (``(0.0, 1.0]``) are widened to closed ones:
that only makes the analysis more conservative.

Why the bounds are sound although the runtime rounds: each endpoint is computed with the
very operation the runtime performs (Python ``+ - * /`` on the same kinds of numbers), and
those operations, rounding included, are monotone in each argument on the regions used
here. So a value computed at run time from inputs inside the intervals lies inside the
interval computed from their endpoints. That only holds if the compiler computes what the
runtime computes: ints stay Python ints (exact, as at run time, never floats that round
beyond 2**53), and ``a / c`` divides by the endpoints of ``c`` (never ``a * (1/c)``, which
rounds twice). An endpoint that is not finite means the expression can overflow; the
checker rejects it (``finite``).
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
        """``self / o``; the caller has checked that ``o`` does not contain zero, so the
        quotient is monotone in each argument and its extremes lie at the corners."""
        qs = [a / b for a in (self.lo, self.hi) for b in (o.lo, o.hi)]
        return Interval(min(qs), max(qs), False)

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

    @property
    def finite(self) -> bool:
        return _isfinite(self.lo) and _isfinite(self.hi)

    def within(self, o: Interval) -> bool:
        return o.lo <= self.lo and self.hi <= o.hi

    @property
    def width(self) -> float:
        return self.hi - self.lo

    def text(self) -> str:
        return f"[{_fmt(self.lo)}, {_fmt(self.hi)}]"


def _mul(a: float, b: float) -> float:
    return a * b


def _isfinite(v: float) -> bool:
    return isinstance(v, int) or math.isfinite(v)  # an int is exact, however large


def _fmt(v: float) -> str:
    if isinstance(v, int):
        return str(v) if abs(v) < 10**15 else f"{v:.6e}"
    if math.isfinite(v) and float(v).is_integer():
        return str(int(v))
    return f"{v:.6g}"


def imin(a: Interval, b: Interval) -> Interval:
    return Interval(min(a.lo, b.lo), min(a.hi, b.hi), a.is_int and b.is_int)


def imax(a: Interval, b: Interval) -> Interval:
    return Interval(max(a.lo, b.lo), max(a.hi, b.hi), a.is_int and b.is_int)


def iclamp(x: Interval, lo: Interval, hi: Interval) -> Interval:
    return imin(imax(x, lo), hi)
