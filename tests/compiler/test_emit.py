"""Unit tests of IR emission (``compiler.emit``): the IR's shapes have one owner.

Every node of every IR the fixture corpus compiles to has a kind ``emit`` declares, and
every kind ``emit`` declares occurs in the corpus or, for the few no fixture file has
(a loop variable over a list of scalars exists only in the generator's synthetic
schema), in a spec the grammar generator makes (so the list cannot go stale); the
run-time check ``leaf_check`` emits accepts exactly the values of its type; ``src``
spells positions the way diagnostics do.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, find, given, settings
from hypothesis import strategies as st

from pifuzz_dsl.compiler import emit, runtime
from pifuzz_dsl.compiler.compile import compile_path, compile_text
from pifuzz_dsl.language import ast
from pifuzz_dsl.schema import BoolType, FloatType, IntType
from tests.fixtures.spec_gen import specs
from tests.fixtures.spec_oracle import ALLOWED_PREFIXES

ROOT = Path(__file__).resolve().parents[2]

STMT_CHILDREN = ("body",)
EXPR_FIELDS = ("a", "b", "of", "at", "coll", "where", "cond", "value", "base", "factor",
               "target")


def _walk_expr(node: Any, seen: set[str]) -> None:
    if not isinstance(node, dict):
        return
    k = node["k"]
    assert k in emit.EXPR_KINDS, k
    seen.add(k)
    for f in EXPR_FIELDS:
        _walk_expr(node.get(f), seen)
    for arg in node.get("args", []):
        _walk_expr(arg, seen)
    if k == "quant":
        _walk_expr(node["body"], seen)


def _walk_stmt(node: dict[str, Any], seen: set[str]) -> None:
    k = node["k"]
    assert k in emit.STMT_KINDS, k
    seen.add(k)
    assert isinstance(node["src"], str)
    for f in ("cond", "value", "base", "factor", "target", "coll", "where"):
        _walk_expr(node.get(f), seen)
    for v in node.get("fields", {}).values():
        _walk_expr(v, seen)
    for sub in node.get("body", []):
        _walk_stmt(sub, seen)


def _compiled_corpus() -> list[dict[str, Any]]:
    cwd = Path.cwd()
    os.chdir(ROOT)
    try:
        out = []
        for path in sorted([*Path("specs").rglob("*.relax"),
                            *Path("tests/fixtures").rglob("*.relax")]):
            r = compile_path(path)
            if r.ir is not None:
                out.append(r.ir)
        return out
    finally:
        os.chdir(cwd)


def _kinds(ir: dict[str, Any], seen: set[str]) -> None:
    for op in ir["operators"]:
        assert set(op) == {"name", "description", "direction", "unchecked", "source",
                           "body"}
        for s in op["body"]:
            _walk_stmt(s, seen)


def _generated_with(kind: str) -> dict[str, Any]:
    """The IR of a generated spec that emits ``kind`` (derandomised: the same each run)."""
    def emits(g: Any) -> bool:
        r = compile_text(g.text, "<gen>", ALLOWED_PREFIXES)
        if r.ir is None:
            return False
        seen: set[str] = set()
        _kinds(r.ir, seen)
        return kind in seen

    g = find(specs(), emits, settings=settings(
        max_examples=3000, derandomize=True, database=None, deadline=None,
        suppress_health_check=list(HealthCheck)))
    r = compile_text(g.text, "<gen>", ALLOWED_PREFIXES)
    assert r.ir is not None
    return r.ir


def test_every_emitted_node_has_a_declared_kind_and_every_kind_is_emitted() -> None:
    irs = _compiled_corpus()
    assert len(irs) >= 20
    seen: set[str] = set()
    for ir in irs:
        _kinds(ir, seen)
    for kind in sorted((emit.EXPR_KINDS | emit.STMT_KINDS) - seen):
        _kinds(_generated_with(kind), seen)
    assert seen == emit.EXPR_KINDS | emit.STMT_KINDS


bounds = st.integers(-1000, 1000)


@given(bounds, st.integers(0, 100), st.integers(-1200, 1200))
def test_an_int_check_accepts_exactly_its_range(lo: int, width: int, x: int) -> None:
    chk = runtime._checker(emit.leaf_check(IntType(lo=lo, hi=lo + width)), "v")
    if lo <= x <= lo + width:
        assert chk(x) == x
    else:
        try:
            chk(x)
        except runtime._Reject:
            return
        raise AssertionError(f"{x} accepted outside {lo}..{lo + width}")


@given(st.floats(-100, 100), st.floats(0, 100), st.floats(-300, 300))
def test_a_float_check_accepts_exactly_its_range(lo: float, width: float, x: float) -> None:
    hi = lo + width
    chk = runtime._checker(emit.leaf_check(FloatType(lo=lo, hi=hi)), "v")
    try:
        assert chk(x) == x
        accepted = True
    except runtime._Reject:
        accepted = False
    assert accepted == (lo <= x <= hi)


def test_a_bool_check_refuses_numbers() -> None:
    chk = runtime._checker(emit.leaf_check(BoolType()), "v")
    assert chk(True) is True
    try:
        chk(1)
    except runtime._Reject:
        return
    raise AssertionError("1 accepted as a bool")


@given(st.integers(1, 10**6), st.integers(1, 10**4))
def test_src_spells_a_position_as_diagnostics_do(line: int, column: int) -> None:
    pos = ast.Pos(line=line, column=column, end_line=line, end_column=column + 1)
    assert emit.src("f.relax", pos) == f"f.relax:{line}:{column}"
    assert emit.src("f.relax", None) == "f.relax:1:1"
