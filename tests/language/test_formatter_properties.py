"""`pifuzz fmt` on generated layouts: idempotent, meaning-preserving, never loses code.

Seeds are the shipped specs and the valid corpus; hypothesis varies what a layout may vary
without changing the program — line endings (any mix of the breaks ``str.splitlines``
knows), indentation with spaces and tabs, trailing whitespace, blank lines, trailing and
own-line comments — and checks, for every variant x:

- ``fmt(x)`` is accepted and ``fmt(fmt(x)) == fmt(x)``;
- ``parse(fmt(x))`` equals ``parse(x)`` with positions ignored, comments included;
- ``compile(fmt(x))`` gives the same IR as ``compile(x)`` once the fields that record the
  source text itself are removed: ``spec_sha256`` and ``ir_hash`` (hashes of the bytes),
  ``spec_source`` (the bytes), ``src``/``source`` (positions) and a guard's ``text`` (its
  source text, kept for messages). Everything else in the IR — every operator, every
  bound, every setting — must be identical.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pifuzz_dsl.compiler.compile import compile_text
from pifuzz_dsl.language import ast, formatter
from pifuzz_dsl.language.formatter import format_source
from pifuzz_dsl.language.limits import BALANCE_AFTER
from pifuzz_dsl.language.parser import parse_source

ROOT = Path(__file__).resolve().parents[2]
SEEDS = sorted((ROOT / "specs").glob("*.relax")) + sorted(
    (ROOT / "tests" / "fixtures" / "specs" / "valid").glob("*.relax"))
IDS = [p.stem for p in SEEDS]
BREAKS = ["\n", "\r\n", "\r", "\u2028", "\u2029", "\x85", "\x0b", "\x0c"]
SOURCE_DEPENDENT = {"spec_sha256", "ir_hash", "spec_source", "src", "source", "text"}
PROPS = settings(derandomize=True, max_examples=60, deadline=None, database=None,
                 suppress_health_check=[HealthCheck.too_slow])
pytestmark = pytest.mark.filterwarnings("ignore:Generating overly large repr")


def strip_ir(node: Any) -> Any:
    if isinstance(node, dict):
        return {k: strip_ir(v) for k, v in node.items() if k not in SOURCE_DEPENDENT}
    if isinstance(node, list):
        return [strip_ir(v) for v in node]
    return node


def fmt(text: str) -> str:
    r = format_source(text, "x.relax")
    assert r.error is None, r.error
    assert r.text is not None, [(d.code, d.line, d.column, d.message) for d in r.diagnostics]
    return r.text


@st.composite
def layout(draw: st.DrawFn) -> str:
    """A seed spec with its layout varied line by line."""
    text = draw(st.sampled_from(SEEDS)).read_text(encoding="utf-8")
    out: list[str] = []
    for line in text.split("\n"):
        body = line.lstrip(" ")
        if body and draw(st.booleans()):
            body = draw(st.sampled_from(["", " ", "    ", "\t", " \t "])) + body
        elif body:
            body = line
        if draw(st.integers(0, 5)) == 0:
            body += draw(st.sampled_from([" ", "\t", "  "]))
        if draw(st.integers(0, 6)) == 0 and "#" not in body:
            body += "  # note " + draw(st.sampled_from(["a", "why", "x = 1"]))
        out.append(body)
        if draw(st.integers(0, 8)) == 0:
            out.append(draw(st.sampled_from(["", "   ", "# an own-line comment"])))
    breaks = [draw(st.sampled_from(BREAKS)) for _ in out]
    return "".join(line + brk for line, brk in zip(out, breaks, strict=True))


@PROPS
@given(layout())
def test_fmt_is_idempotent(text: str) -> None:
    once = fmt(text)
    assert fmt(once) == once
    assert once.endswith("\n") and not once.endswith("\n\n")
    assert "\r" not in once and "\u2028" not in once


@PROPS
@given(layout())
def test_fmt_keeps_the_program_and_its_comments(text: str) -> None:
    before, _ = parse_source(text, "x.relax")
    after, _ = parse_source(fmt(text), "x.relax")
    assert before is not None and after is not None
    assert ast.strip_positions(after) == ast.strip_positions(before)
    assert [c.text for c in after.comments] == [c.text for c in before.comments]


@PROPS
@given(layout())
def test_fmt_keeps_the_ir(text: str) -> None:
    a = compile_text(text, "x.relax")
    b = compile_text(fmt(text), "x.relax")
    assert a.ir is not None and b.ir is not None
    assert strip_ir(b.ir) == strip_ir(a.ir)
    assert [(d.code, d.message) for d in b.bag.sorted()] == [
        (d.code, d.message) for d in a.bag.sorted()]


def test_ir_comparison_is_not_vacuous() -> None:
    """Stripping keeps the operators' bodies, so a changed bound is seen."""
    text = (ROOT / "specs" / "highway.relax").read_text(encoding="utf-8")
    ir = compile_text(text, "h.relax").ir
    assert ir is not None and strip_ir(ir)["operators"][1]["body"]
    changed = compile_text(text.replace("4..40", "5..40"), "h.relax").ir
    assert changed is not None and strip_ir(changed) != strip_ir(ir)


@pytest.mark.parametrize("path", SEEDS, ids=IDS)
@pytest.mark.parametrize("brk", ["\r", "\r\n", "\u2028"])
def test_other_line_endings_format_like_lf(path: Path, brk: str) -> None:
    """A CR-only file used to lose every line after its first comment, with exit 0."""
    text = path.read_text(encoding="utf-8")
    assert fmt(text.replace("\n", brk)) == fmt(text)


def test_fmt_refuses_output_that_loses_code(monkeypatch: pytest.MonkeyPatch) -> None:
    """The safety net: were the formatter to drop a statement, nothing is written."""
    real = formatter.format_spec

    def lossy(spec: ast.Spec) -> str:
        lines = real(spec).splitlines()
        return "\n".join(line for line in lines if line.strip() != "remove c") + "\n"

    monkeypatch.setattr(formatter, "format_spec", lossy)
    text = (ROOT / "specs" / "highway.relax").read_text(encoding="utf-8")
    r = format_source(text, "h.relax")
    assert r.text is None
    assert r.error is not None and "different program" in r.error


def test_fmt_refuses_output_that_loses_a_comment(monkeypatch: pytest.MonkeyPatch) -> None:
    real = formatter.format_spec
    monkeypatch.setattr(formatter, "format_spec",
                        lambda spec: real(spec.model_copy(update={"comments": []})))
    text = "# keep me\n" + (ROOT / "specs" / "highway.relax").read_text(encoding="utf-8")
    r = format_source(text, "h.relax")
    assert r.text is None and r.error is not None and "comment" in r.error


ATOMS = ["ego.cell", "gap", "1", "2.5", "0", "true", "abs(gap)", "min(gap, ego.cell)",
         "cars[0].cell", "c.x"]


def _compose(children: st.SearchStrategy[str]) -> st.SearchStrategy[str]:
    """Bigger expressions from smaller ones; every operand is parenthesised, so the text is
    always valid syntax, and the formatter has to work out which parentheses to keep."""
    ops = st.sampled_from(["+", "-", "*", "/", "and", "or", "<", "==", ">="])
    chaining = st.sampled_from(["+", "-", "*", "/", "and", "or"])  # `a < b < c` is no syntax
    return st.one_of(
        st.tuples(st.sampled_from(["-", "not "]), children).map(lambda t: f"{t[0]}({t[1]})"),
        st.tuples(children, ops, children).map(lambda t: f"({t[0]}) {t[1]} ({t[2]})"),
        st.tuples(children, chaining, children).map(lambda t: f"{t[0]} {t[1]} ({t[2]})"),
        st.tuples(st.sampled_from(["+", "*", "and", "or", "-"]),
                  st.lists(children.map(lambda c: f"({c})") | st.sampled_from(ATOMS),
                           min_size=2, max_size=150))
        .map(lambda t: f" {t[0]} ".join(t[1])),
        st.tuples(st.sampled_from(["all", "any"]), children)
        .map(lambda t: f"{t[0]} c in cars: ({t[1]})"),
    )


def _long_chain(terms: st.SearchStrategy[str]) -> st.SearchStrategy[str]:
    """A flat chain longer than BALANCE_AFTER, which the parser regroups as balanced."""
    return st.tuples(st.sampled_from(["+", "*", "and", "or"]),
                     st.lists(terms, min_size=BALANCE_AFTER + 1, max_size=3 * BALANCE_AFTER)
                     ).map(lambda t: f" {t[0]} ".join(t[1]))


SMALL = st.recursive(st.sampled_from(ATOMS), _compose, max_leaves=40)
LONG = _long_chain(st.one_of(
    st.sampled_from(ATOMS),
    SMALL.map(lambda e: f"({e})"),
    _long_chain(st.sampled_from(ATOMS)).map(lambda e: f"({e})"),  # a chain as one term
))
EXPRESSIONS = st.one_of(SMALL, LONG, st.recursive(LONG, _compose, max_leaves=4))
HIGHWAY = (ROOT / "specs" / "highway.relax").read_text(encoding="utf-8")


@PROPS
@given(EXPRESSIONS)
def test_fmt_round_trips_any_expression(expr: str) -> None:
    """Precedence, parentheses, folded negative literals, and long chains the parser
    balances: the formatted guard parses back to the same tree, and formats the same."""
    text = HIGHWAY.replace("require ego.cell + gap <= 99", f"require {expr}")
    before, bag = parse_source(text, "e.relax")
    if before is None:  # only a too-deep tree may be refused
        assert [d.code for d in bag.items] == ["RLX106"], bag.items
        return
    once = fmt(text)
    after, _ = parse_source(once, "e.relax")
    assert after is not None
    assert ast.strip_positions(after) == ast.strip_positions(before)
    assert fmt(once) == once
