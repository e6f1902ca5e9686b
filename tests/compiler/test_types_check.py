"""Unit tests of the typing phase (``compiler.types_check``), apart from the walk.

``param_domain`` on generated parameter domains: a non-empty range, interval or set
gives a type whose bounds hold every value of the distribution it emits; an empty or
unusable one is the documented problem, never an exception. Then the scoped rules on
the fixture corpus: every parameter of the shipped and valid specs types to its own
domain, and each broken fixture of a typing code (RLX201-RLX214, RLX306) is reported by
the typing rules at the place its ``.expected`` file names.
"""

from __future__ import annotations

import math
from pathlib import Path

from hypothesis import given
from hypothesis import strategies as st

from pifuzz_dsl.compiler.compile import compile_path
from pifuzz_dsl.compiler.infer import scalar_interval
from pifuzz_dsl.compiler.types_check import (
    ParamDomain,
    Problem,
    nearest,
    param_domain,
    type_name,
)
from pifuzz_dsl.language import ast
from pifuzz_dsl.language.parser import parse_file
from pifuzz_dsl.schema import BoolType, FloatType, IntType

ROOT = Path(__file__).resolve().parents[2]
BROKEN = ROOT / "tests" / "fixtures" / "specs" / "broken"
TYPING_CODES = ("RLX201", "RLX202", "RLX203", "RLX204", "RLX205", "RLX211", "RLX212",
                "RLX213", "RLX214", "RLX306")


def _num(v: float | int) -> ast.Num:
    return ast.Num(value=v, is_float=isinstance(v, float))


@given(st.integers(-2**70, 2**70), st.integers(-2**70, 2**70))
def test_an_int_range_types_to_its_bounds_or_is_a_problem(lo: int, hi: int) -> None:
    d = param_domain(ast.RangeDomain(lo=_num(lo), hi=_num(hi)), "R")
    if lo > hi:
        assert d == Problem("RLX303", f"empty range {lo}..{hi}", None)
    elif not (-2**63 <= lo and hi < 2**63 - 1):
        assert isinstance(d, Problem) and d.code == "RLX303" and "64 bits" in d.message
    else:
        assert d == ParamDomain(IntType(lo=lo, hi=hi), {"kind": "int", "lo": lo, "hi": hi})


@given(st.floats(allow_nan=False), st.floats(allow_nan=False), st.booleans(),
       st.booleans())
def test_a_float_interval_types_to_its_closure(lo: float, hi: float, lo_open: bool,
                                              hi_open: bool) -> None:
    d = param_domain(ast.IntervalDomain(lo=_num(lo), hi=_num(hi), lo_open=lo_open,
                                        hi_open=hi_open), "I")
    first = math.nextafter(lo, math.inf) if lo_open else lo
    last = math.nextafter(hi, -math.inf) if hi_open else hi
    if not (math.isfinite(lo) and math.isfinite(hi)) or first > last:
        assert isinstance(d, Problem) and d.code == "RLX303"
        return
    assert isinstance(d, ParamDomain)
    assert d.type == FloatType(lo=lo, hi=hi)
    assert d.dist == {"kind": "float", "lo": lo, "hi": hi, "lo_open": lo_open,
                      "hi_open": hi_open}


values = st.one_of(st.integers(-50, 50), st.floats(-50, 50, allow_nan=False),
                   st.booleans())


@given(st.lists(values, min_size=1, max_size=6))
def test_a_set_types_to_its_values(vals: list[float | int | bool]) -> None:
    nodes = [ast.BoolLit(value=v) if isinstance(v, bool) else _num(v) for v in vals]
    d = param_domain(ast.SetDomain(values=nodes), "S")
    kinds = {isinstance(v, bool) for v in vals}
    if len(kinds) == 2:
        assert isinstance(d, Problem) and d.code == "RLX203"
        return
    if len({repr(n.value) for n in nodes}) != len(nodes):
        assert isinstance(d, Problem) and d.code == "RLX205"
        return
    assert isinstance(d, ParamDomain) and d.dist["kind"] == "choice"
    if kinds == {True}:
        assert d.type == BoolType() and d.dist["values"] == vals
        return
    iv = scalar_interval(d.type)
    assert iv is not None
    assert all(iv.lo <= x <= iv.hi for x in d.dist["values"])
    assert iv.lo in d.dist["values"] and iv.hi in d.dist["values"]  # tight
    assert isinstance(d.type, FloatType) == any(isinstance(v, float) for v in vals)


def test_a_string_in_a_set_is_a_problem() -> None:
    d = param_domain(ast.SetDomain(values=[ast.Str(value="a")]), "S")
    assert isinstance(d, Problem) and d.code == "RLX203"


def test_every_parameter_of_the_valid_corpus_types_to_its_domain() -> None:
    specs = [*sorted((ROOT / "specs").glob("*.relax")),
             *sorted((ROOT / "tests/fixtures/specs/valid").glob("*.relax"))]
    seen = 0
    for path in specs:
        spec, bag, _ = parse_file(path)
        assert spec is not None, bag.items
        for op in (i for i in spec.items if isinstance(i, ast.OpDecl)):
            for s in op.body:
                if not isinstance(s, ast.ParamStmt):
                    continue
                d = param_domain(s.domain, "")
                assert isinstance(d, ParamDomain), (path.name, s.name, d)
                seen += 1
    assert seen >= 10


def test_typing_errors_of_the_broken_corpus_are_where_expected() -> None:
    checked = 0
    for path in sorted(BROKEN.glob("rlx2*.relax")) + sorted(BROKEN.glob("rlx306*.relax")):
        code = path.name[:6].upper()
        if code not in TYPING_CODES:
            continue
        result = compile_path(path)
        hits = [d for d in result.bag.items if d.code == code]
        assert hits, (path.name, [d.code for d in result.bag.items])
        assert result.ir is None
        expected = path.with_suffix(".expected")
        if expected.exists():
            want = expected.read_text()
            assert any(f"{d.line}:{d.column} {code}" in want for d in hits), (path.name, want)
        checked += 1
    assert checked >= 10


def test_names_in_messages() -> None:
    assert type_name(IntType(lo=0, hi=1)) == "int"
    assert nearest("speeed", ["speed", "lane"]) == "speed"
    assert nearest("zzz", ["speed", "lane"]) is None
