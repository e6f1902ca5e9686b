"""The direction proof: does each effect make the state easier (relax) or harder (unrelax)?

The pure half turns an effect into the ``monotone.Change`` it is (a shift by an interval,
a scale toward or away from a base, or opaque with the reason), and judges a change
against the ``harder when`` entries on its key (``judge``: RLX401 wrong direction,
RLX402 no entry, RLX403 not provable). ``ProofRules`` (mixed into the checker's walk)
reports those verdicts, the element-count rule for ``add``/``remove`` on a set ranked by
its elements' values, and how far one application can move a variable (RLX503, a
warning: the proof holds, but the step is large).
"""

from __future__ import annotations

from typing import Any

from pifuzz_dsl.compiler.intervals import Interval
from pifuzz_dsl.compiler.monotone import Change, Entry, Opaque, Scale, Shift, verdict
from pifuzz_dsl.compiler.opinfo import Reporter
from pifuzz_dsl.language import ast

LARGE_STEP_FRACTION = 0.25
"""RLX503: a single effect may move a variable by at most this share of its domain."""

ASSIGNMENT = ("an assignment's direction cannot be proven; write `x += e`, `x -= e`, "
              "`x = clamp(x ± e, lo, hi)` or `scale`")


# ---- the pure half ---------------------------------------------------------------------
def scale_change(mode: str, base: Interval, fac: Interval) -> Change:
    """``scale x toward/away base by fac``: a scale when the factor fits the mode."""
    if mode == "toward" and not (fac.lo >= 0 and fac.hi <= 1):
        return Opaque(f"`scale toward` needs a factor in [0, 1], this one ranges "
                      f"over {fac.text()}")
    if mode == "away" and fac.lo < 1:
        return Opaque(f"`scale away` needs a factor >= 1, this one ranges over "
                      f"{fac.text()}")
    return Scale(mode, base, fac)


def scale_step(mode: str, base: Interval, fac: Interval, dom: Interval) -> float | None:
    """The furthest a scale moves a value of ``dom`` (known for a fixed base only)."""
    if not base.is_point:
        return None
    dev = max(abs(dom.lo - base.lo), abs(dom.hi - base.lo))
    return (1 - fac.lo) * dev if mode == "toward" else (fac.hi - 1) * dev


def clamp_change(shift: Interval, lo_i: Interval, hi_i: Interval, dom: Interval) -> Change:
    """``x = clamp(x + e, lo, hi)``, i.e. ``min(max(x + e, lo), hi)``, for x in ``dom``.

    For ``e >= 0`` the result never falls below x when the upper bound cannot bind below
    the domain (``hi >= dom.hi``); the lower bound can then only *raise* x, so the change
    lies in ``[0, max(e, lo - dom.lo)]``. Symmetrically for ``e <= 0``. A zero shift is
    neutral only when neither bound can bind: ``x = clamp(x + 0, 0, p)`` lowers x
    whenever ``p < x``, and so is no shift at all. Otherwise clamping can move the value
    against the shift."""
    up = shift.lo >= 0 and hi_i.lo >= dom.hi
    down = shift.hi <= 0 and lo_i.hi <= dom.lo
    if up and down:  # a zero shift whose bounds both lie outside the domain
        return Shift(shift)
    if up:
        return Shift(Interval(0, max(shift.hi, lo_i.hi - dom.lo, 0)))
    if down:
        return Shift(Interval(min(shift.lo, hi_i.lo - dom.hi, 0), 0))
    return Opaque("the clamp bounds lie inside the variable's domain, so "
                  "clamping can move the value against the shift")


def clamp_step(shift: Interval, lo_i: Interval, hi_i: Interval, dom: Interval) -> float:
    """The clamp can move the value further than the shift: to ``hi`` from above it, or
    to ``lo`` from below it."""
    return max(shift.abs().hi, dom.hi - hi_i.lo, lo_i.hi - dom.lo, 0)


def judge(change: Change, entries: list[Entry], dom: Interval | None, direction: str,
          key: str) -> tuple[str, str, str] | None:
    """``(code, message, help)`` when ``change`` of ``key`` does not go the way an
    operation declared ``direction`` ("relax"/"unrelax") must, else None."""
    v, why = verdict(change, entries, dom)
    want = "easier" if direction == "relax" else "harder"
    if v == "unmentioned":
        return ("RLX402", f"`{key}` changes, but no `harder when` entry says which "
                "direction of it is harder",
                f"add e.g. `higher {key}` to `harder when`, or mark the operation "
                "`unchecked`")
    if v == "unknown":
        return ("RLX403", f"cannot prove that this effect makes the state {want}: {why}",
                "restate the effect in a monotone form, narrow the parameter "
                "domain, or mark the operation `unchecked`")
    if v not in (want, "neutral"):
        kind = "relax" if want == "easier" else "unrelax"
        return ("RLX401", f"this effect makes the state {v} (by the `harder when` entries "
                f"on `{key}`), but an operation declared `{kind}` must make it {want}",
                "reverse the effect, or declare the operation as "
                f"`{'unrelax' if kind == 'relax' else 'relax'}`")
    return None


def judge_elements(delta: int, coll_key: str, harder: dict[str, list[Entry]],
                   direction: str) -> tuple[str, str, str] | None:
    """An entry on the elements' values (``higher cars[*].speed``) compares sets by
    matching elements: an added element has no partner, so the set gets harder under
    it whatever its values, and a removed one leaves a set that is easier."""
    v = "harder" if delta > 0 else "easier"
    want = "easier" if direction == "relax" else "harder"
    if v == want:
        return None
    for key in harder:
        if key.startswith(coll_key + "[*]"):
            what = "adding an element to" if delta > 0 else "removing an element from"
            return ("RLX401", f"{what} `{coll_key}` makes the state {v} by the "
                    f"`harder when` entry on `{key}` (a set with one more element has "
                    f"one more value to rank), but a {direction} must make it "
                    f"{want}", f"drop the entry on `{key}`, or declare the "
                    f"operation `{'unrelax' if want == 'easier' else 'relax'}`")
    return None


# ---- the stateful half -----------------------------------------------------------------
class ProofRules(Reporter):
    """Reports the proof's verdicts and RLX503 over the walk's shared state.

    Mixed into ``checker.OpChecker``; the attributes below are set up there."""

    op: ast.OpDecl
    harder: dict[str, list[Entry]]
    loops: list[tuple[str, int]]
    steps: dict[str, float]
    step_warned: set[str]

    def prove(self, change: Change, key: str, dom: Interval | None, pos: ast.Pos | None
              ) -> None:
        if self.op.unchecked:
            return
        bad = judge(change, self.harder.get(key, []), dom, self.op.direction, key)
        if bad is not None:
            self.err(bad[0], bad[1], pos, help=bad[2])

    def prove_elements(self, delta: int, coll_key: str, pos: ast.Pos | None) -> None:
        """See ``judge_elements``."""
        if self.op.unchecked:
            return
        bad = judge_elements(delta, coll_key, self.harder, self.op.direction)
        if bad is not None:
            self.err(bad[0], bad[1], pos, help=bad[2])

    def large_step(self, step: float, dom: Interval, e: Any, key: str) -> None:
        """RLX503 counts what one application does: an effect inside loops runs once per
        iteration of every loop that does not pick a new element for it each time, and
        several effects on one variable add up."""
        width = dom.width
        root = e.target.root
        times = 1
        for var, n in self.loops:
            if var != root:
                times *= n
        total = self.steps.get(key, 0.0) + step * times
        self.steps[key] = total
        if width > 0 and total > LARGE_STEP_FRACTION * width and key not in self.step_warned:
            self.step_warned.add(key)
            how = "" if total == step else (
                f" (this effect {'runs ' + str(times) + ' times' if times > 1 else 'adds'}"
                f"{' and adds' if times > 1 and total > step * times else ''} to the other "
                "effects on it)" if total > step * times else f" (this effect runs {times} "
                "times)")
            self.bag.warning(
                "RLX503", f"one application can move `{key}` by up to {total:g}{how}, "
                f"{100 * total / width:.0f}% of its domain {dom.text()}", e.pos,
                help=f"relax cautiously, in small steps: keep a step within "
                f"{int(100 * LARGE_STEP_FRACTION)}% of the domain",
            )
