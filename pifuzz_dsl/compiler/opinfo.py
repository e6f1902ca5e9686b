"""What the checker's phases learn about one operation, in records they all share.

The walk (``checker``) passes these between the phases: a bound name (``Sym``), what is
known about an expression (``TI``: type from ``types_check``, interval and monotonicity
from ``infer``), the guard facts ``infer`` records and later reads to prove bounds, and
the per-operation summary (``OpInfo``) that ``lints`` reads after the walk. They live in
their own module so that no phase imports another phase to get at a record.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

from pifuzz_dsl.compiler.intervals import Interval
from pifuzz_dsl.language import ast
from pifuzz_dsl.language.diagnostics import DiagnosticBag
from pifuzz_dsl.schema import FieldType


def dump(node: Any) -> Any:
    """An AST node without positions: two spellings of one expression compare equal."""
    return ast.strip_positions(node) if node is not None else None


def expr_key(d: Any) -> str:
    """A hashable, exact text of an AST dump, to compare expressions structurally."""
    return json.dumps(d, sort_keys=True)


def affects(written: str, read: str) -> bool:
    """Does writing state key ``written`` change what reading ``read`` sees? (``*`` is read
    by a helper call, which may look at anything.)"""
    if read == "*":
        return not written.startswith("param:")
    if written == read:
        return True
    return any(read.startswith(written + c) or written.startswith(read + c) for c in ".[")


def tighter(value: float, bound: float, side: str) -> bool:
    """Is a guard's bound ``value`` at least as strict as the declared ``bound``?"""
    return value <= bound if side == "hi" else value >= bound


@dataclass
class Sym:
    """A name bound inside an operation."""

    name: str
    kind: str  # param | pick | loop | index | quant | bind
    type: FieldType
    pos: ast.Pos | None
    key: str | None = None  # state key of the element it stands for, e.g. "cars[*]"
    coll_ir: Any = None  # IR of the collection it was taken from
    scalar_loop: bool = False  # a loop variable over a list of scalars (assignable)
    partial: bool = False  # bound by a filtered or existential quantifier
    filter_dump: Any = None
    used: bool = False
    existential: bool = False  # bound by `any`: a guard on it holds for one element only


@dataclass
class TI:
    """What the checker knows about an expression."""

    type: FieldType
    interval: Interval | None = None
    key: str | None = None
    partial: bool = False
    filter_dump: Any = None
    mono: dict[str, tuple[int, bool, Any]] = field(default_factory=dict)
    """State keys the value is monotone in: key -> (sign, partial, filter)."""
    sym: Sym | None = None
    truth: bool | None = None
    """For a condition: its value when the compiler can tell it on every state."""


@dataclass(frozen=True)
class Fact:
    """``require`` bounds ``key`` on ``side`` ("lo"/"hi").

    What it proves is in the other fields: a fact is *direct* when one side of the
    comparison is exactly the variable (not ``x`` in ``x + 1 <= ...``), ``bound`` is the
    best the other side's interval gives (``x <= lander.y - 2`` bounds ``x`` by at most
    the largest ``lander.y - 2``), ``seq`` orders it among the operation's statements,
    and a fact under ``any`` holds for one element only (``existential``)."""

    key: str
    side: str
    partial: bool
    filter_dump: Any
    pos: ast.Pos | None
    direct: bool = False
    bound: float | None = None
    seq: int = 0
    existential: bool = False
    path: str | None = None
    """For a direct fact through an index (``terrain[5].height``): the path's exact text,
    and whether its index reads no state (a constant or a parameter)."""
    fixed_index: bool = False


@dataclass(frozen=True)
class ExprFact:
    """``require E <= R``: the value of ``E`` when the guard ran is at most ``bound``.
    It still holds wherever ``E`` is evaluated again with nothing it ``reads`` written in
    between."""

    dump: str
    side: str
    bound: float
    seq: int
    reads: frozenset[str]


@dataclass
class EffectInfo:
    """One effect of an operation: what it writes, where, and what its value reads."""

    key: str
    pos: ast.Pos | None
    filter_dump: Any = None
    in_loop: bool = False
    kind: str = ""
    seq: int = 0
    reads: frozenset[str] = frozenset()


@dataclass
class OpInfo:
    """What lint rules need to know about a checked operation."""

    decl: ast.OpDecl
    facts: list[Fact] = field(default_factory=list)
    expr_facts: list[ExprFact] = field(default_factory=list)
    effects: list[EffectInfo] = field(default_factory=list)
    requires: list[ast.RequireStmt] = field(default_factory=list)
    symbols: list[Sym] = field(default_factory=list)
    ir: dict[str, Any] | None = None
    guard_reads: list[tuple[ast.RequireStmt, frozenset[str], bool]] = field(
        default_factory=list)
    """Per ``require``: what it reads (state keys, ``param:NAME``) and whether it is
    always true; RLX501 asks for a guard that reads something the operation changes."""


class Reporter:
    """How every phase reports: an error also marks the operation as failed (``ok``), so
    that a compilation with any error emits no IR; source text for messages."""

    bag: DiagnosticBag
    lines: list[str]
    ok: bool

    def err(self, code: str, msg: str, pos: ast.Pos | None, help: str | None = None
            ) -> None:
        self.ok = False
        self.bag.error(code, msg, pos, help)

    def text_of(self, pos: ast.Pos | None) -> str:
        """The source text a position spans (lines joined by a space)."""
        if pos is None:
            return ""
        if pos.line == pos.end_line:
            return self.lines[pos.line - 1][pos.column - 1 : pos.end_column - 1]
        first = self.lines[pos.line - 1][pos.column - 1 :]
        mid = self.lines[pos.line : pos.end_line - 1]
        last = self.lines[pos.end_line - 1][: pos.end_column - 1]
        return " ".join(s.strip() for s in [first, *mid, last])
