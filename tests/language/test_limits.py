"""The front end's limits: deep nesting, long chains, long strings, many operations, big files.

Every phase after the parser walks trees recursively, so a spec must never reach them
with a tree deep enough to exhaust Python's stack: the parser rejects trees deeper than
``MAX_DEPTH`` with RLX106 at the construct, and regroups long flat chains of one
associative operator into balanced trees, so that a 20,000-term sum compiles. These tests
build the inputs (several are too large to keep as fixture files: RLX107 and RLX109 have
none in the corpus, see ``GENERATED_CODES``), and check that nothing raises, that each
diagnostic is where the construct starts, and that a tree exactly at the limit goes
through every phase: check, IR, JSON, formatter, runtime.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import pytest

from pifuzz_dsl.compiler import runtime
from pifuzz_dsl.compiler.compile import canonical_json, compile_bytes, compile_text
from pifuzz_dsl.language import ast, parser
from pifuzz_dsl.language.diagnostics import GENERATED_CODES
from pifuzz_dsl.language.formatter import format_source
from pifuzz_dsl.language.limits import (
    BALANCE_AFTER,
    MAX_DEPTH,
    MAX_OPERATIONS,
    MAX_SOURCE_BYTES,
    MAX_STRING_CHARS,
)
from pifuzz_dsl.language.parser import parse_source

ROOT = Path(__file__).resolve().parents[2]
BASE = (ROOT / "tests" / "fixtures" / "specs" / "fixed" / "rlx106_nesting_too_deep.relax"
        ).read_text(encoding="utf-8")
GUARD = "  require ego.cell + gap <= 99\n"
GUARD_LINE = 16  # the line of GUARD in BASE; an expression put after `require ` is at col 11
STATE_LINE = 5  # `  cars: ...`, the last line of the state block
assert BASE.splitlines()[GUARD_LINE - 1] == GUARD.rstrip("\n")


def with_guard(expr: str, extra: bool = False) -> str:
    """BASE with ``require EXPR`` replacing (or, ``extra``, added after) the guard."""
    new = f"  require {expr}\n"
    return BASE.replace(GUARD, GUARD + new if extra else new)


def with_state(decl: str) -> str:
    """BASE with one more state variable declared after ``cars`` (line STATE_LINE + 1)."""
    lines = BASE.splitlines(keepends=True)
    lines.insert(STATE_LINE, f"  {decl}\n")
    return "".join(lines)


def with_effect(effect: str) -> str:
    """BASE with one more effect in `remove_car`, on line 10 (column 3)."""
    return BASE.replace("  remove c\n", f"  {effect}\n  remove c\n")


def diags(text: str) -> list[tuple[str, int, int]]:
    return [(d.code, d.line, d.column) for d in compile_text(text, "deep.relax").bag.sorted()]


def json_depth(obj: Any) -> int:
    """Nesting depth of a JSON value, without recursion (the thing we are testing)."""
    best, todo = 0, [(obj, 1)]
    while todo:
        node, d = todo.pop()
        best = max(best, d)
        if isinstance(node, dict):
            todo += [(v, d + 1) for v in node.values()]
        elif isinstance(node, list):
            todo += [(v, d + 1) for v in node]
    return best


# ---- too deep: a located RLX106, never a RecursionError ---------------------------------

DEEP_GUARDS = {
    "5000 unary minus": "- " * 5000 + "ego.cell <= 99",
    "5000 not": "not " * 5000 + "(ego.cell + gap > 99)",
    "5000 nested calls": "abs(" * 5000 + "ego.cell" + ")" * 5000 + " + gap <= 99",
    "20000-term mixed +/- chain": "ego.cell" + " + gap - gap" * 10_000 + " <= 99",
    "5000 nested quantifiers": "all c in cars: " * 5000 + "true",
    "5000 parenthesised negations": "-(" * 5000 + "ego.cell" + ")" * 5000 + " <= 99",
}


@pytest.mark.parametrize("expr", list(DEEP_GUARDS.values()), ids=list(DEEP_GUARDS))
def test_deep_expression_is_rlx106_at_its_start(expr: str) -> None:
    assert diags(with_guard(expr)) == [("RLX106", GUARD_LINE, 11)]


@pytest.mark.parametrize("decl", [
    "deep: " + "{ a: " * 5000 + "bool" + " }" * 5000,
    "deep: " + "list[2] of " * 5000 + "bool",
    "deep: set[2] of { a: " + "list[2] of " * 5000 + "bool }",
], ids=["records in records", "list of list", "set of list of list"])
def test_deep_type_is_rlx106_at_the_type(decl: str) -> None:
    assert diags(with_state(decl)) == [("RLX106", STATE_LINE + 1, 9)]


def test_deep_for_loops_are_rlx106_at_the_outer_loop() -> None:
    effect = "for d in cars: " * 5000 + "d.speed += 0"
    assert diags(with_effect(effect)) == [("RLX106", 10, 3)]


def test_deep_parentheses_are_not_nesting() -> None:
    """Parentheses make no node, so 5000 of them around a guard change nothing."""
    text = with_guard("(" * 5000 + "ego.cell + gap" + ")" * 5000 + " <= 99")
    r = compile_text(text, "parens.relax")
    assert r.ok, r.bag.sorted()
    plain = compile_text(BASE, "parens.relax")
    assert plain.ir is not None and r.ir is not None
    assert _strip(r.ir) == _strip(plain.ir)


SOURCE_DEPENDENT = {"spec_sha256", "ir_hash", "src", "source", "text", "spec_source"}


def _strip(node: Any) -> Any:
    if isinstance(node, dict):
        return {k: _strip(v) for k, v in node.items() if k not in SOURCE_DEPENDENT}
    if isinstance(node, list):
        return [_strip(v) for v in node]
    return node


def test_one_deep_file_does_not_stop_the_next() -> None:
    """The limit is per tree: the next spec compiles as if nothing happened."""
    assert diags(with_guard(DEEP_GUARDS["5000 not"]))[0][0] == "RLX106"
    assert compile_text(BASE, "next.relax").ok


# ---- exactly at the limit: every phase copes --------------------------------------------

def _max_ok(make: Any) -> int:
    """The largest n for which ``make(n)`` parses without RLX106 (found by bisection)."""
    lo, hi = 1, MAX_DEPTH + 5
    while lo < hi:
        mid = (lo + hi + 1) // 2
        _, bag = parse_source(make(mid), "limit.relax")
        if any(d.code == "RLX106" for d in bag.items):
            hi = mid - 1
        else:
            lo = mid
    return lo


AT_LIMIT = {
    "not": lambda n: with_guard("not " * (n - (n % 2)) + "(ego.cell + gap <= 99)"),
    "minus": lambda n: with_guard("- " * (n - (n % 2)) + "ego.cell + gap <= 99"),
    "abs": lambda n: with_guard("abs(" * n + "ego.cell" + ")" * n + " + gap <= 99"),
    "mixed chain": lambda n: with_guard("ego.cell" + " + gap - gap" * n + " + gap <= 99"),
    "records": lambda n: without_schema(with_state("deep: " + "{ a: " * n + "bool" + " }" * n)),
    "lists": lambda n: without_schema(with_state("deep: " + "list[2] of " * n + "bool")),
    "for loops": lambda n: with_effect("for d in cars: " * n + "d.speed += 0"),
    "two-argument calls": lambda n: with_guard("ego.cell + " + "min(" * n + "gap" + ", 1)" * n
                                               + " <= 99"),
}


def without_schema(text: str) -> str:
    """The spec checked against its own state block (RLX209), so a type the adapter does
    not have still compiles to IR."""
    return text.replace("domain highway", "domain deep_types").replace(
        'adapter "envs.highway.adapter:HighwayAdapter"\n', "")


@pytest.mark.parametrize("name", list(AT_LIMIT))
def test_a_tree_at_the_limit_goes_through_every_phase(name: str) -> None:
    make = AT_LIMIT[name]
    n = _max_ok(make)
    assert n >= MAX_DEPTH // 4, n  # the limit is not hit far earlier than it should be
    text = make(n)
    r = compile_text(text, "limit.relax")
    assert not [d for d in r.bag.sorted() if d.code == "RLX106"]
    assert r.spec is not None
    with warnings.catch_warnings():  # pydantic degrades silently (a warning) when too deep
        warnings.simplefilter("error")
        ast.strip_positions(r.spec)
        ast.structure_key(r.spec)
        r.spec.model_dump_json()
    if r.ir is not None:
        json.loads(canonical_json(r.ir))
        runtime.load_ir(r.ir, reprove=False)
    formatted = format_source(text, "limit.relax")
    assert formatted.text is not None and formatted.error is None, formatted
    assert format_source(formatted.text, "limit.relax").text == formatted.text
    bigger = make(n + 2)
    assert any(d.code == "RLX106" for d in compile_text(bigger, "limit.relax").bag.items)


# ---- long flat chains compile ----------------------------------------------------------

def chain(op: str, n: int) -> str:
    """A guard that is one flat chain of ``n`` terms of ``op``."""
    if op in ("and", "or"):
        return f" {op} ".join(["ego.cell >= 0"] * n)
    return "ego.speed" + f" {op} ego.speed" * (n - 1) + " >= 0"


def ast_depth(node: Any) -> int:
    """Depth of an expression tree, without recursion."""
    best, todo = 0, [(node, 1)]
    while todo:
        n, d = todo.pop()
        best = max(best, d)
        for child in ("left", "right", "operand"):
            if hasattr(n, child):
                todo.append((getattr(n, child), d + 1))
    return best


@pytest.mark.parametrize("op", ["+", "*", "and", "or"])
def test_20000_term_chain_parses_as_a_shallow_tree(op: str) -> None:
    spec, bag = parse_source(with_guard(chain(op, 20_000), extra=True), "chain.relax")
    assert spec is not None, bag.items
    assert ast_depth(_require(spec)) <= 2 + (20_000 - 1).bit_length() + 2


@pytest.mark.parametrize(("op", "n"), [("+", 5000), ("*", 5000), ("or", 5000), ("and", 300)])
def test_long_flat_chain_compiles(op: str, n: int) -> None:
    """Through the checker, the IR, its JSON and the runtime. (The checker's guard
    analysis is quadratic in the conjuncts of one `and`, so that chain is kept short here;
    its 20,000-term form parses, above, but checking it takes minutes.)"""
    r = compile_text(with_guard(chain(op, n), extra=True), "chain.relax")
    errors = [d for d in r.bag.sorted() if d.severity == "error"]
    assert not errors, errors
    assert r.ir is not None
    assert json_depth(r.ir) < 80
    json.loads(canonical_json(r.ir))
    runtime.load_ir(r.ir, reprove=False)


def _terms(e: Any, op: str) -> list[Any]:
    out, todo = [], [e]
    while todo:
        node = todo.pop()
        if isinstance(node, ast.Binary) and node.op == op:
            todo += [node.right, node.left]
        else:
            out.append(node)
    return out


def _require(spec: ast.Spec, index: int = -1) -> Any:
    op = [i for i in spec.items if isinstance(i, ast.OpDecl)][-1]
    return [s for s in op.body if isinstance(s, ast.RequireStmt)][index].cond


@pytest.mark.parametrize("n", [2, BALANCE_AFTER, BALANCE_AFTER + 1, 1000])
def test_balanced_chain_keeps_its_terms_in_order(n: int) -> None:
    names = [f"ego.cell + {i}" for i in range(n)]
    spec, bag = parse_source(with_guard(" + ".join(names) + " >= 0"), "c.relax")
    assert spec is not None, bag.items
    cond = _require(spec)
    terms = _terms(cond.left, "+")
    values = [t.value for t in terms if isinstance(t, ast.Num)]
    assert values == list(range(n))
    assert len(terms) == 2 * n


def test_short_chains_keep_the_left_nesting() -> None:
    """Chains up to BALANCE_AFTER terms are the grammar's left-nested tree, as before the
    regrouping existed, so no existing spec's IR changes."""
    spec, _ = parse_source(with_guard(" + ".join(["ego.cell"] * BALANCE_AFTER) + " >= 0"),
                           "c.relax")
    assert spec is not None
    node, depth = _require(spec).left, 0
    while isinstance(node, ast.Binary):
        assert isinstance(node.right, ast.Path) and not node.balanced
        node, depth = node.left, depth + 1
    assert depth == BALANCE_AFTER - 1


def test_parenthesised_chain_inside_a_long_chain_keeps_its_grouping() -> None:
    inner = "(" + " + ".join(["ego.cell"] * (BALANCE_AFTER + 3)) + ")"
    text = with_guard(" + ".join([inner, *["ego.speed"] * (BALANCE_AFTER + 5)]) + " >= 0")
    spec, _ = parse_source(text, "c.relax")
    assert spec is not None
    formatted = format_source(text, "c.relax")
    assert formatted.text is not None, formatted
    again, _ = parse_source(formatted.text, "c.relax")
    assert again is not None
    assert ast.strip_positions(again) == ast.strip_positions(spec)
    assert "(ego.cell + ego.cell" in formatted.text


def test_and_chain_means_the_same_balanced() -> None:
    """The runtime accepts and rejects with a regrouped `and` exactly as with the same
    conditions as separate guards (which is what a left-nested `and` means)."""
    import numpy as np

    conds = [f"ego.cell + gap != {k}" for k in range(8, 8 + 3 * BALANCE_AFTER, 3)]
    chained = compile_text(with_guard(" and ".join(conds), extra=True), "b.relax")
    separate = compile_text(BASE.replace(GUARD, GUARD + "".join(f"  require {c}\n"
                                                                for c in conds)), "s.relax")
    assert chained.ir is not None and separate.ir is not None
    a = next(o for o in runtime.load_ir(chained.ir, reprove=False).unrelaxations)
    b = next(o for o in runtime.load_ir(separate.ir, reprove=False).unrelaxations)
    view = json.loads((ROOT / "tests" / "fixtures" / "views" / "highway_view.json"
                       ).read_text(encoding="utf-8"))
    outcomes = set()
    for seed in range(60):
        ra = a.apply(view, np.random.default_rng(seed))
        rb = b.apply(view, np.random.default_rng(seed))
        assert type(ra) is type(rb), seed
        assert getattr(ra, "view", None) == getattr(rb, "view", None)
        outcomes.add(type(ra).__name__)
    assert len(outcomes) == 2, outcomes  # both accepted and rejected states were seen


# ---- strings, operations, file size -----------------------------------------------------

def test_string_at_the_limit_is_accepted_and_one_more_is_rlx108() -> None:
    ok = BASE.replace('"remove a car ahead"', '"' + "d" * MAX_STRING_CHARS + '"')
    assert compile_text(ok, "s.relax").ok
    bad = BASE.replace('"remove a car ahead"', '"' + "d" * (MAX_STRING_CHARS + 1) + '"')
    assert diags(bad) == [("RLX108", 8, 18)]


def test_escapes_count_as_written() -> None:
    """The limit is on the literal as written, so `\\"` counts two characters."""
    bad = BASE.replace('"remove a car ahead"', '"' + '\\"' * (MAX_STRING_CHARS // 2 + 1) + '"')
    assert diags(bad) == [("RLX108", 8, 18)]


def _ops(n: int) -> str:
    header = BASE[: BASE.index("relax remove_car")]
    body = "".join(f'relax r{i} "d{i}" {{ pick c from cars remove c }}\n' for i in range(n))
    return header + body


def test_too_many_operations_is_rlx109_at_the_first_one_too_many() -> None:
    text = _ops(MAX_OPERATIONS + 1)
    first = len(BASE[: BASE.index("relax remove_car")].splitlines()) + 1
    assert diags(text) == [("RLX109", first + MAX_OPERATIONS, 7)]


def test_operation_limit_counts_operations(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(parser, "MAX_OPERATIONS", 3)
    assert not [c for c, *_ in diags(_ops(3)) if c == "RLX109"]
    assert [c for c, *_ in diags(_ops(4)) if c == "RLX109"] == ["RLX109"]


def test_too_large_file_is_rlx107_at_the_start() -> None:
    data = b"#" * (MAX_SOURCE_BYTES + 1)
    r = compile_bytes(data, "big.relax")
    assert [(d.code, d.line, d.column) for d in r.bag.sorted()] == [("RLX107", 1, 1)]
    assert "4 MiB" in r.bag.items[0].message
    t = compile_text("#" * (MAX_SOURCE_BYTES + 1), "big.relax")
    assert [d.code for d in t.bag.sorted()] == ["RLX107"]


def test_a_file_at_the_size_limit_is_read() -> None:
    text = BASE + "#" * (MAX_SOURCE_BYTES - len(BASE.encode("utf-8")) - 1) + "\n"
    assert len(text.encode("utf-8")) == MAX_SOURCE_BYTES
    assert compile_bytes(text.encode("utf-8"), "full.relax").ok


def test_generated_codes_are_the_ones_tested_here() -> None:
    assert {"RLX107", "RLX109"} == GENERATED_CODES


# ---- the last resort: a RecursionError anywhere in checking is a diagnostic ---------------

def test_recursion_in_the_checker_is_rlx106_at_the_operation(
        monkeypatch: pytest.MonkeyPatch) -> None:
    from pifuzz_dsl.compiler import compile as compile_module

    class Exhausted:
        def __init__(self, *args: object, **kwargs: object) -> None:
            pass

        def run(self) -> None:
            raise RecursionError("maximum recursion depth exceeded")

    monkeypatch.setattr(compile_module, "OpChecker", Exhausted)
    r = compile_text(BASE, "r.relax")
    assert not r.ok
    assert [(d.code, d.line, d.column) for d in r.bag.sorted() if d.code == "RLX106"] == [
        ("RLX106", 8, 7), ("RLX106", 12, 9)]  # the two operations' names


def test_recursion_anywhere_else_is_rlx106_too(monkeypatch: pytest.MonkeyPatch) -> None:
    from pifuzz_dsl.compiler import compile as compile_module

    def exhausted(self: object) -> None:
        raise RecursionError("maximum recursion depth exceeded")

    monkeypatch.setattr(compile_module._Compiler, "run", exhausted)
    r = compile_text(BASE, "r.relax")
    assert not r.ok and r.ir is None
    assert [d.code for d in r.bag.sorted()] == ["RLX106"]
