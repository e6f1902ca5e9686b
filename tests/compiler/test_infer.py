"""Unit tests of the inference phase (``compiler.infer``), apart from the walk.

The central property: for a generated arithmetic expression over variables with declared
intervals, the interval ``infer`` computes contains every value the runtime computes
from inputs inside those intervals (the IR evaluated by ``runtime``, built with ``emit``),
and an exact (int) interval only ever holds ints. Then: a comparison ``decided`` to be
true or false is that on every sampled input, and the facts guards record, on a small
spec of the fixture corpus.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hypothesis import assume, given, settings
from hypothesis import strategies as st

from pifuzz_dsl.compiler import emit, runtime
from pifuzz_dsl.compiler.compile import compile_path
from pifuzz_dsl.compiler.infer import arith, builtin_interval, decided, flip, scalar_interval
from pifuzz_dsl.compiler.intervals import Interval
from pifuzz_dsl.language import ast
from pifuzz_dsl.schema import BoolType, FloatType, IntType

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "specs" / "phases"
NAMES = ("a", "b", "c")


@dataclass
class Node:
    """A generated expression: its IR, its inferred interval, and its AST (for compare)."""

    ir: dict[str, Any]
    iv: Interval
    node: Any


@st.composite
def variables(draw: st.DrawFn) -> dict[str, Interval]:
    out = {}
    for name in NAMES:
        if draw(st.booleans()):
            lo = draw(st.integers(-50, 50))
            out[name] = Interval(lo, lo + draw(st.integers(0, 40)), True)
        else:
            lo = draw(st.floats(-50, 50, allow_nan=False))
            out[name] = Interval(lo, lo + draw(st.floats(0, 40, allow_nan=False)), False)
    return out


def _expr(draw: st.DrawFn, env: dict[str, Interval], depth: int) -> Node:
    choice = draw(st.integers(0, 9 if depth > 0 else 1))
    if choice == 0:
        name = draw(st.sampled_from(NAMES))
        return Node(emit.local(name), env[name], ast.Path(root=name))
    if choice == 1:
        if draw(st.booleans()):
            v: float = draw(st.integers(-9, 9))
            return Node(emit.const(v), Interval.point(v, True), ast.Num(value=v))
        v = draw(st.floats(-9, 9, allow_nan=False))
        return Node(emit.const(v), Interval.point(v, False), ast.Num(value=v, is_float=True))
    a = _expr(draw, env, depth - 1)
    if choice == 2:
        return Node(emit.neg(a.ir), -a.iv, ast.Unary(op="-", operand=a.node))
    if choice == 3:
        return Node(emit.builtin("abs", [a.ir]), builtin_interval("abs", [a.iv]),
                    ast.Call(name="abs", args=[a.node]))
    b = _expr(draw, env, depth - 1)
    if choice in (4, 5):
        name = "min" if choice == 4 else "max"
        return Node(emit.builtin(name, [a.ir, b.ir]), builtin_interval(name, [a.iv, b.iv]),
                    ast.Call(name=name, args=[a.node, b.node]))
    if choice == 6:
        c = _expr(draw, env, depth - 1)
        return Node(emit.builtin("clamp", [a.ir, b.ir, c.ir]),
                    builtin_interval("clamp", [a.iv, b.iv, c.iv]),
                    ast.Call(name="clamp", args=[a.node, b.node, c.node]))
    op = draw(st.sampled_from(["+", "-", "*", "/"]))
    out = arith(op, a.iv, b.iv, {}, {})
    assume(out is not None)  # the checker reports a divisor that can be 0 (RLX305)
    assert out is not None
    return Node(emit.arith(op, a.ir, b.ir), out[0],
                ast.Binary(op=op, left=a.node, right=b.node))


@st.composite
def expressions(draw: st.DrawFn) -> tuple[dict[str, Interval], Node]:
    env = draw(variables())
    return env, _expr(draw, env, draw(st.integers(0, 4)))


def _sample(draw: st.DrawFn, iv: Interval) -> float:
    if iv.is_int:
        return draw(st.integers(int(iv.lo), int(iv.hi)))
    return draw(st.one_of(st.sampled_from([iv.lo, iv.hi]),
                          st.floats(iv.lo, iv.hi, allow_nan=False)))


@settings(max_examples=400, deadline=None)
@given(expressions(), st.data())
def test_inferred_interval_contains_every_runtime_value(
        case: tuple[dict[str, Interval], Node], data: st.DataObject) -> None:
    env, e = case
    assume(e.iv.finite)  # the checker rejects an expression that can overflow (RLX307)
    fn = runtime._expr(e.ir)
    for _ in range(8):
        loc = {n: _sample(data.draw, iv) for n, iv in env.items()}
        try:
            value = fn(None, loc)
        except runtime._Reject:
            continue  # a division by exactly 0 is rejected at run time, never a value
        except (OverflowError, ZeroDivisionError):
            continue
        if isinstance(value, float) and not math.isfinite(value):
            continue
        assert e.iv.lo <= value <= e.iv.hi, (e.iv, value, loc)
        if e.iv.is_int:
            assert isinstance(value, int), (e.iv, value)


@st.composite
def comparisons(draw: st.DrawFn) -> tuple[dict[str, Interval], Node, Node, str]:
    env = draw(variables())
    a, b = _expr(draw, env, draw(st.integers(0, 3))), _expr(draw, env, draw(st.integers(0, 3)))
    return env, a, b, draw(st.sampled_from(["<", "<=", ">", ">=", "==", "!="]))


@settings(max_examples=400, deadline=None)
@given(comparisons(), st.data())
def test_a_decided_comparison_has_that_value_on_every_input(
        case: tuple[dict[str, Interval], Node, Node, str], data: st.DataObject) -> None:
    env, a, b, op = case
    assume(a.iv.finite and b.iv.finite)
    truth = decided(ast.Compare(op=op, left=a.node, right=b.node), a.iv, b.iv)
    if truth is None:
        return
    a_fn, b_fn, cmp = runtime._expr(a.ir), runtime._expr(b.ir), runtime._CMP[op]
    for _ in range(8):
        loc = {n: _sample(data.draw, iv) for n, iv in env.items()}
        try:
            x, y = a_fn(None, loc), b_fn(None, loc)
        except (runtime._Reject, OverflowError, ZeroDivisionError):
            continue
        assert cmp(x, y) == truth, (op, x, y, loc)


@given(st.integers(-100, 100), st.integers(0, 100))
def test_an_int_type_gives_an_exact_interval(lo: int, width: int) -> None:
    iv = scalar_interval(IntType(lo=lo, hi=lo + width))
    assert iv == Interval(lo, lo + width, True)
    assert scalar_interval(FloatType(lo=lo, hi=lo + width)) == Interval(
        float(lo), float(lo + width), False)
    assert scalar_interval(BoolType()) is None


def test_monotonicity_follows_signs() -> None:
    up = {"x": (1, False, None)}
    assert arith("+", Interval(0, 1), Interval(0, 1), up, {})[1] == up  # type: ignore[index]
    assert arith("-", Interval(0, 1), Interval(0, 1), {}, up)[1] == flip(up)  # type: ignore[index]
    # times a positive constant keeps the direction; an interval factor loses it
    assert arith("*", Interval(0, 1), Interval.point(2), up, {})[1] == up  # type: ignore[index]
    assert arith("*", Interval(0, 1), Interval(-1, 2), up, {})[1] == {}  # type: ignore[index]
    assert arith("/", Interval(0, 1), Interval(-1, 2), up, {}) is None


def test_guards_record_the_facts_bounds_rely_on() -> None:
    """On ``infer_facts.relax``: a direct guard after the effect covers it (no RLX302),
    one before it does not, and a guard under `any` is existential."""
    result = compile_path(FIXTURES / "infer_facts.relax")
    codes = [(d.code, d.line) for d in result.bag.items if d.severity == "error"]
    assert codes == [("RLX302", _line_of("guard_before_effect", "+="))], codes
    by_name = {o.decl.name: o for o in result.ops}
    after = by_name["guard_after_effect"]
    direct = [f for f in after.facts if f.direct]
    assert [(f.key, f.side, f.bound) for f in direct] == [("ego.cell", "hi", 99)]
    any_facts = by_name["guard_under_any"].facts
    assert any_facts and all(f.existential for f in any_facts)


def _line_of(op: str, needle: str) -> int:
    lines = (FIXTURES / "infer_facts.relax").read_text().splitlines()
    start = next(i for i, s in enumerate(lines) if op in s)
    return next(i for i in range(start, len(lines)) if needle in lines[i]) + 1
