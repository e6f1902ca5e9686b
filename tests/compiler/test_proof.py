"""Unit tests of the direction proof (``compiler.proof``), apart from the walk.

The pure rules are checked against concrete values: when ``clamp_change`` calls
``x = clamp(x + e, lo, hi)`` a shift up (down), no sampled input moves x down (up), and
it never moves x further than ``clamp_step``; when ``scale_change`` accepts a ``scale
toward`` it never moves a value away from its base (``away``: never toward); ``judge``
maps verdicts to the codes of the broken fixtures (RLX401/402/403), which the whole
compiler reports at the effect. These tests found a hole, since closed: a clamp of a zero
shift was called neutral although its bounds can move the value.
"""

from __future__ import annotations

from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st

from pifuzz_dsl.compiler.compile import compile_path
from pifuzz_dsl.compiler.intervals import Interval
from pifuzz_dsl.compiler.monotone import Count, Entry, Opaque, Scale, Shift
from pifuzz_dsl.compiler.proof import (
    clamp_change,
    clamp_step,
    judge,
    judge_elements,
    scale_change,
    scale_step,
)

BROKEN = Path(__file__).resolve().parents[1] / "fixtures" / "specs" / "broken"
finite = st.floats(-100, 100, allow_nan=False)


@st.composite
def intervals(draw: st.DrawFn) -> Interval:
    a, b = draw(finite), draw(finite)
    return Interval(min(a, b), max(a, b))


def _in(draw: st.DrawFn, iv: Interval) -> float:
    return draw(st.one_of(st.sampled_from([iv.lo, iv.hi]), st.floats(iv.lo, iv.hi)))


@settings(max_examples=400, deadline=None)
@given(intervals(), intervals(), intervals(), intervals(), st.data())
def test_a_clamp_called_a_shift_moves_the_value_that_way_only(
        dom: Interval, shift: Interval, lo_i: Interval, hi_i: Interval,
        data: st.DataObject) -> None:
    change = clamp_change(shift, lo_i, hi_i, dom)
    step = clamp_step(shift, lo_i, hi_i, dom)
    for _ in range(8):
        x, s = _in(data.draw, dom), _in(data.draw, shift)
        lo, hi = _in(data.draw, lo_i), _in(data.draw, hi_i)
        new = min(max(x + s, lo), hi)  # the runtime's clamp
        assert abs(new - x) <= step + 1e-9 * max(1.0, abs(x), abs(s))
        if isinstance(change, Shift):  # the change lies within the amount claimed
            a, eps = change.amount, 1e-9 * max(1.0, abs(x), abs(s), abs(lo), abs(hi))
            assert a.lo >= 0 or a.hi <= 0, "a shift of both signs proves nothing"
            assert a.lo - eps <= new - x <= a.hi + eps
        else:
            assert isinstance(change, Opaque)


@given(st.sampled_from(["toward", "away"]), finite, intervals())
def test_scale_accepts_exactly_the_factors_of_its_mode(mode: str, base: float,
                                                       fac: Interval) -> None:
    ok = (0 <= fac.lo and fac.hi <= 1) if mode == "toward" else fac.lo >= 1
    assert isinstance(scale_change(mode, Interval.point(base), fac), Scale) == ok


@st.composite
def factors(draw: st.DrawFn, mode: str) -> Interval:
    lo, hi = (0.0, 1.0) if mode == "toward" else (1.0, 10.0)
    a, b = draw(st.floats(lo, hi)), draw(st.floats(lo, hi))
    return Interval(min(a, b), max(a, b))


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(["toward", "away"]), finite, intervals(), st.data())
def test_an_accepted_scale_moves_toward_or_away_from_its_base(
        mode: str, base: float, dom: Interval, data: st.DataObject) -> None:
    b, fac = Interval.point(base), data.draw(factors(mode))
    assert isinstance(scale_change(mode, b, fac), Scale)
    step = scale_step(mode, b, fac, dom)
    assert step is not None
    for _ in range(8):
        x, f = _in(data.draw, dom), _in(data.draw, fac)
        new = base + f * (x - base)
        slack = 1e-9 * max(1.0, abs(x), abs(base)) * max(1.0, f)
        if mode == "toward":
            assert abs(new - base) <= abs(x - base) + slack
        else:
            assert abs(new - base) >= abs(x - base) - slack
        assert abs(new - x) <= step + slack
    assert scale_step(mode, Interval(base, base + 1), fac, dom) is None


@given(intervals(), st.sampled_from(["relax", "unrelax"]),
       st.sampled_from(["higher", "lower"]))
def test_judge_reports_the_wrong_direction_and_the_unprovable(
        amount: Interval, direction: str, entry: str) -> None:
    dom = Interval(-1000.0, 1000.0)
    got = judge(Shift(amount), [Entry(entry)], dom, direction, "x")
    up = amount.lo >= 0 and amount.hi > 0
    down = amount.hi <= 0 and amount.lo < 0
    harder = (up and entry == "higher") or (down and entry == "lower")
    easier = (up and entry == "lower") or (down and entry == "higher")
    if amount.lo == amount.hi == 0:
        assert got is None  # neutral
    elif not (up or down):
        assert got is not None and got[0] == "RLX403"
    elif (direction == "relax" and harder) or (direction == "unrelax" and easier):
        assert got is not None and got[0] == "RLX401"
    else:
        assert got is None


def test_judge_without_an_entry_and_on_counts() -> None:
    assert judge(Shift(Interval(1, 2)), [], Interval(0, 9), "relax", "x")[0] == "RLX402"  # type: ignore[index]
    assert judge(Count(-1), [Entry("more")], None, "relax", "cars") is None
    assert judge(Count(+1), [Entry("more")], None, "relax", "cars")[0] == "RLX401"  # type: ignore[index]
    assert judge(Opaque("why"), [Entry("higher")], Interval(0, 9), "relax",
                 "x") == ("RLX403", "cannot prove that this effect makes the state easier: "
                          "why", "restate the effect in a monotone form, narrow the "
                          "parameter domain, or mark the operation `unchecked`")
    ranked = {"cars[*].speed": [Entry("higher")]}
    assert judge_elements(+1, "cars", ranked, "relax")[0] == "RLX401"  # type: ignore[index]
    assert judge_elements(-1, "cars", ranked, "relax") is None
    assert judge_elements(-1, "cars", ranked, "unrelax")[0] == "RLX401"  # type: ignore[index]
    assert judge_elements(+1, "cars", {"ego.speed": [Entry("higher")]}, "relax") is None


def test_the_compiler_reports_the_proof_at_the_effect() -> None:
    for name, code in (("rlx401_wrong_direction", "RLX401"),
                       ("rlx402_unmentioned_variable", "RLX402"),
                       ("rlx403_unprovable_direction", "RLX403")):
        path = BROKEN / f"{name}.relax"
        result = compile_path(path)
        hits = [d for d in result.bag.items if d.code == code]
        assert hits, (name, [d.code for d in result.bag.items])
        lines = path.read_text().splitlines()
        for d in hits:  # at an effect, never at the operation's header
            text = lines[d.line - 1]
            assert not text.lstrip().startswith(("relax ", "unrelax ")), (name, text)


def test_a_zero_shift_clamp_that_can_move_the_value_is_not_neutral() -> None:
    dom, zero = Interval(0.0, 10.0), Interval(0.0, 0.0)
    change = clamp_change(zero, Interval(0.0, 0.0), Interval(0.0, 10.0), dom)
    x, hi = 8.0, 2.0  # inside dom and hi_i
    assert min(max(x + 0.0, 0.0), hi) < x  # the value moves down...
    # ...so a sound proof must not call the change neutral (a zero shift)
    assert judge(change, [Entry("higher")], dom, "unrelax", "x") is not None
