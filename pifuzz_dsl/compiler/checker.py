"""Semantic checks of a parsed spec, and emission of the operator IR in the same pass.

One walk over each operation resolves names (state variables, parameters, picked and
loop variables, helpers), infers types and value intervals, proves the monotonicity of
every effect against ``harder when`` (see ``monotone``), checks that effects cannot
leave declared domains unless a ``require`` guard or a clamp prevents it, and records the
guard facts that lint rules read. What it emits per operation is plain JSON (the IR's
``body``); errors leave holes that make the whole compilation fail, never a traceback.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

from pifuzz_dsl.compiler.intervals import Interval, iclamp, imax, imin
from pifuzz_dsl.compiler.monotone import Change, Count, Entry, Opaque, Scale, Shift, verdict
from pifuzz_dsl.language import ast
from pifuzz_dsl.language.diagnostics import DiagnosticBag
from pifuzz_dsl.schema import (
    BoolType,
    FieldType,
    FloatType,
    HelperSignature,
    IntType,
    ListType,
    RecordType,
    SetType,
)

BUILTINS = {"abs": 1, "min": 2, "max": 2, "clamp": 3, "len": 1}
LARGE_STEP_FRACTION = 0.25
"""RLX503: a single effect may move a variable by at most this share of its domain."""


def src(file: str, pos: ast.Pos | None) -> str:
    if pos is None:
        return f"{file}:1:1"
    return f"{file}:{pos.line}:{pos.column}"


def dump(node: Any) -> Any:
    return ast.strip_positions(node) if node is not None else None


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


def leaf_check(t: FieldType) -> dict[str, Any]:
    if isinstance(t, IntType):
        return {"type": "int", "lo": t.lo, "hi": t.hi}
    if isinstance(t, FloatType):
        return {"type": "float", "lo": t.lo, "hi": t.hi}
    return {"type": "bool"}


def scalar_interval(t: FieldType) -> Interval | None:
    if isinstance(t, IntType):
        return Interval(t.lo, t.hi, True)  # ints stay exact, as at run time
    if isinstance(t, FloatType):
        return Interval(float(t.lo), float(t.hi), False)
    return None


def type_name(t: FieldType) -> str:
    return {"int": "int", "float": "float", "bool": "bool", "record": "record",
            "list": "list", "set": "set"}[t.kind]


def _num_type(iv: Interval) -> FieldType:
    if iv.is_int:
        return IntType(lo=int(iv.lo), hi=int(iv.hi))
    return FloatType(lo=float(iv.lo), hi=float(iv.hi))


def affects(written: str, read: str) -> bool:
    """Does writing state key ``written`` change what reading ``read`` sees? (``*`` is read
    by a helper call, which may look at anything.)"""
    if read == "*":
        return not written.startswith("param:")
    if written == read:
        return True
    return any(read.startswith(written + c) or written.startswith(read + c) for c in ".[")


class OpChecker:
    """Checks one operation and emits its IR body."""

    def __init__(
        self,
        op: ast.OpDecl,
        variables: dict[str, FieldType],
        helpers: dict[str, HelperSignature],
        harder: dict[str, list[Entry]],
        bag: DiagnosticBag,
        source_lines: list[str],
    ) -> None:
        self.op = op
        self.vars = variables
        self.helpers = helpers
        self.harder = harder
        self.bag = bag
        self.lines = source_lines
        self.file = bag.file
        self.info = OpInfo(decl=op)
        self.scope: dict[str, Sym] = {}
        self.guard_mode = 0  # > 0 while checking a require: record facts
        self.guard_stack: list[tuple[bool, Any]] = []
        self.guard_pos: ast.Pos | None = None
        self.ok = True
        self._bounds: list[tuple[Interval, Interval, str, ast.Pos | None, int, Any, str]] = []
        self._add_bounds: list[tuple[Interval, Interval, str, ast.FieldInit, int,
                                     frozenset[str]]] = []
        self.seq = 0  # statements and effects in the order they run
        self.guard_seq = 0
        self.reads: list[set[str]] = []  # open collectors of what expressions read
        self.writes: list[tuple[int, str]] = []  # (seq, key) of every effect so far
        self.loops: list[tuple[str, int]] = []  # enclosing `for`: (variable, iterations)
        self.filter_reads: dict[str, frozenset[str]] = {}
        self.steps: dict[str, float] = {}  # RLX503: movement per key in one application
        self.step_warned: set[str] = set()
        self.removed: set[str] = set()
        # guard facts by the expression they bound, to narrow it where it comes again
        # (the tightest per statement and side: a long `and` of guards on one expression
        # costs one entry, not one per guard)
        self.facts_by_expr: dict[str, dict[tuple[str, int], ExprFact]] = {}
        # facts of the left side of an enclosing `and`, usable in its right side: per
        # (expression, side) a stack whose top is the tightest so far
        self.conjuncts: dict[tuple[str, str], list[ExprFact]] = {}
        self.conjunct_log: list[tuple[str, str]] = []
        self.cur_filter: Any = None  # the loop filter and target of the effect in hand
        self.cur_target = ""

    # ---- diagnostics helpers -------------------------------------------------------------
    def err(self, code: str, msg: str, pos: ast.Pos | None, help: str | None = None) -> None:
        self.ok = False
        self.bag.error(code, msg, pos, help)

    def text_of(self, pos: ast.Pos | None) -> str:
        if pos is None:
            return ""
        if pos.line == pos.end_line:
            return self.lines[pos.line - 1][pos.column - 1 : pos.end_column - 1]
        first = self.lines[pos.line - 1][pos.column - 1 :]
        mid = self.lines[pos.line : pos.end_line - 1]
        last = self.lines[pos.end_line - 1][: pos.end_column - 1]
        return " ".join(s.strip() for s in [first, *mid, last])

    # ---- binding -------------------------------------------------------------------------
    def bind(self, sym: Sym) -> bool:
        if sym.name in self.scope or sym.name in self.vars:
            what = "a state variable" if sym.name in self.vars else "already bound here"
            self.err("RLX205", f"`{sym.name}` is {what}; choose another name", sym.pos)
            return False
        if sym.name in self.helpers or sym.name in BUILTINS:
            self.err("RLX205", f"`{sym.name}` is the name of a function; choose another name",
                     sym.pos)
            return False
        self.scope[sym.name] = sym
        self.info.symbols.append(sym)
        return True

    def unbind(self, name: str) -> None:
        self.scope.pop(name, None)

    # ---- the operation -------------------------------------------------------------------
    def run(self) -> OpInfo:
        body = []
        for stmt in self.op.body:
            ir = self.stmt(stmt, loop_filter=None, in_loop=False)
            if ir is not None:
                body.append(ir)
        try:
            self.check_bounds_and_guards()
        except OverflowError:
            self.err("RLX307", "a number in this operation is too large to compute with",
                     self.op.name_pos or self.op.pos)
        self.info.ir = {
            "name": self.op.name,
            "description": self.op.description,
            "direction": self.op.direction,
            "unchecked": self.op.unchecked,
            "source": src(self.file, self.op.name_pos or self.op.pos),
            "body": body,
        }
        return self.info

    def stmt(self, s: Any, loop_filter: Any, in_loop: bool) -> dict[str, Any] | None:
        self.seq += 1
        try:
            return self.statement(s, loop_filter, in_loop)
        except OverflowError:
            # an exact int too large for a float, met where a bound or a step is compared
            self.err("RLX307", "a number in this statement is too large to compute with",
                     s.pos, help="keep numbers within the range of a double (about 1e308)")
            return None

    def statement(self, s: Any, loop_filter: Any, in_loop: bool) -> dict[str, Any] | None:
        if isinstance(s, ast.ParamStmt):
            return self.param(s)
        if isinstance(s, ast.PickStmt):
            return self.pick(s)
        if isinstance(s, ast.RequireStmt):
            return self.require(s)
        return self.effect(s, loop_filter, in_loop)

    def param(self, s: ast.ParamStmt) -> dict[str, Any] | None:
        d = s.domain
        dist: dict[str, Any]
        t: FieldType
        if isinstance(d, ast.RangeDomain):
            if d.lo.value > d.hi.value:
                self.err("RLX303", f"empty range {d.lo.value}..{d.hi.value}", d.pos)
                return None
            if d.lo.is_float or d.hi.is_float:
                if not (math.isfinite(float(d.lo.value)) and math.isfinite(float(d.hi.value))):
                    self.err("RLX303", f"range {self.text_of(d.pos)} has an infinite bound",
                             d.pos)
                    return None
                dist = {"kind": "float", "lo": float(d.lo.value), "hi": float(d.hi.value),
                        "lo_open": False, "hi_open": False}
                t = FloatType(lo=float(d.lo.value), hi=float(d.hi.value))
            elif not -2**63 <= int(d.lo.value) <= int(d.hi.value) < 2**63 - 1:
                self.err("RLX303", f"int range {self.text_of(d.pos)} does not fit in 64 bits, "
                         "which sampling needs", d.pos)
                return None
            else:
                dist = {"kind": "int", "lo": int(d.lo.value), "hi": int(d.hi.value)}
                t = IntType(lo=int(d.lo.value), hi=int(d.hi.value))
        elif isinstance(d, ast.IntervalDomain):
            lo, hi = float(d.lo.value), float(d.hi.value)
            # the smallest and largest doubles inside: an open interval between two
            # adjacent doubles holds none, and sampling from it could never end
            first = math.nextafter(lo, math.inf) if d.lo_open else lo
            last = math.nextafter(hi, -math.inf) if d.hi_open else hi
            if not (math.isfinite(lo) and math.isfinite(hi)):
                self.err("RLX303", f"interval {self.text_of(d.pos)} has an infinite bound",
                         d.pos)
                return None
            if first > last:
                self.err("RLX303", f"empty interval {self.text_of(d.pos)}: it holds no "
                         "floating-point number", d.pos)
                return None
            dist = {"kind": "float", "lo": lo, "hi": hi, "lo_open": d.lo_open,
                    "hi_open": d.hi_open}
            t = FloatType(lo=lo, hi=hi)
        else:
            vals = d.values
            if any(isinstance(v, ast.Str) for v in vals):
                self.err("RLX203", "a parameter set holds numbers or booleans, not strings",
                         d.pos)
                return None
            bools = [isinstance(v, ast.BoolLit) for v in vals]
            if any(bools) and not all(bools):
                self.err("RLX203", "a parameter set mixes booleans and numbers", d.pos)
                return None
            if len({repr(v.value) for v in vals}) != len(vals):
                self.err("RLX205", "a parameter set lists a value twice", d.pos)
                return None
            if all(bools):
                t = BoolType()
                dist = {"kind": "choice", "values": [v.value for v in vals]}
            else:
                nums = [v.value for v in vals]
                if any(v.is_float for v in vals):
                    nums = [float(x) for x in nums]
                    t = FloatType(lo=min(nums), hi=max(nums))
                else:
                    t = IntType(lo=min(nums), hi=max(nums))
                dist = {"kind": "choice", "values": nums}
        self.bind(Sym(s.name, "param", t, s.pos))
        return {"k": "param", "name": s.name, "dist": dist, "src": src(self.file, s.pos)}

    def collection(self, node: Any, keyword: str) -> tuple[Any, Any, Any] | None:
        """``(type info, IR, element type)`` of the collection a `pick` or `for` ranges
        over, or None after reporting why it is not a set or list."""
        r = self.expr(node)
        if r is None:
            return None
        ti, coll_ir = r
        if not isinstance(ti.type, (SetType, ListType)):
            self.err("RLX203", f"`{keyword}` needs a set or list, `{self.text_of(node.pos)}` "
                     f"is {type_name(ti.type)}", node.pos)
            return None
        return ti, coll_ir, ti.type.element

    def pick(self, s: ast.PickStmt) -> dict[str, Any] | None:
        coll = self.collection(s.coll, "pick")
        if coll is None:
            return None
        ti, coll_ir, elem = coll
        sym = Sym(s.name, "pick", elem, s.pos, key=f"{ti.key}[*]" if ti.key else None,
                  coll_ir=coll_ir)
        if not self.bind(sym):
            return None
        where_ir = self.cond(s.where) if s.where is not None else None
        if s.where is not None and where_ir is None:
            return None
        return {"k": "pick", "name": s.name, "coll": coll_ir, "where": where_ir,
                "src": src(self.file, s.pos)}

    def require(self, s: ast.RequireStmt) -> dict[str, Any] | None:
        self.info.requires.append(s)
        self.guard_mode += 1
        self.guard_pos = s.pos
        self.guard_seq = self.seq
        self.reads.append(set())
        try:
            r = self.expr(s.cond)
        finally:
            self.guard_mode -= 1
            reads = frozenset(self.reads.pop())
        if r is None:
            return None
        ti, cond = r
        if not isinstance(ti.type, BoolType):
            self.err("RLX203", f"expected a condition (bool), found {type_name(ti.type)}",
                     s.cond.pos)
            return None
        self.info.guard_reads.append((s, reads, ti.truth is True))
        # A guard on a value the operation writes restates its declared domain when it
        # cannot fail (the runtime checks every write against it): that is the guard
        # RLX302 asks for, not a mistake. Elsewhere a guard that cannot fail is one.
        restates = ti.truth is True and any(affects(w, r) for _, w in self.writes
                                            for r in reads)
        if ti.truth is not None and not restates:
            self.bag.warning(
                "RLX505", f"this guard is {'always' if ti.truth else 'never'} true, on every "
                "state", s.cond.pos,
                help="a guard that cannot fail keeps nothing out" if ti.truth else
                "the operation can never apply")
        return {"k": "require", "cond": cond, "src": src(self.file, s.pos),
                "text": self.text_of(s.cond.pos)}

    def cond(self, e: Any) -> Any:
        r = self.condition(e)
        return r[0] if r is not None else None

    def condition(self, e: Any) -> tuple[Any, bool | None] | None:
        """A condition's IR and, where the compiler can tell, its constant truth value."""
        r = self.expr(e)
        if r is None:
            return None
        ti, ir = r
        if not isinstance(ti.type, BoolType):
            self.err("RLX203", f"expected a condition (bool), found {type_name(ti.type)}",
                     e.pos)
            return None
        return ir, ti.truth

    # ---- effects ------------------------------------------------------------------------
    def effect(self, e: Any, loop_filter: Any, in_loop: bool) -> dict[str, Any] | None:
        if isinstance(e, ast.ForEffect):
            return self.for_effect(e, loop_filter, in_loop)
        if isinstance(e, ast.RemoveEffect):
            return self.remove(e)
        if isinstance(e, ast.AddEffect):
            return self.add(e)
        self.cur_filter = loop_filter
        self.cur_target = _key(dump(e.target))
        n_effects = len(self.info.effects)
        self.reads.append(set())
        try:
            ir = self.scalar_effect(e, loop_filter, in_loop)
        finally:
            reads = frozenset(self.reads.pop())
        if len(self.info.effects) > n_effects:
            info = self.info.effects[-1]
            info.reads = reads
            self.writes.append((self.seq, info.key))
        return ir

    def scalar_effect(self, e: Any, loop_filter: Any, in_loop: bool
                      ) -> dict[str, Any] | None:
        tgt = self.target(e.target)
        if tgt is None:
            # still check the right-hand side, so its errors are reported too
            for sub in _effect_exprs(e):
                self.expr(sub)
            return None
        ti, tir = tgt
        dom = scalar_interval(ti.type)
        if dom is None:
            self.err("RLX203", f"`{self.text_of(e.target.pos)}` is {type_name(ti.type)}; "
                     "effects change numbers", e.target.pos)
            return None
        key = ti.key or "?"
        self.info.effects.append(EffectInfo(key, e.pos, loop_filter, in_loop, e.kind,
                                            seq=self.seq))
        check = leaf_check(ti.type)
        if isinstance(e, ast.AugEffect):
            r = self.expr(e.value)
            if r is None:
                return None
            vti, vir = r
            if not self.numeric(vti, e.value, want_int=isinstance(ti.type, IntType)):
                return None
            amount = vti.interval if e.op == "+=" else -vti.interval
            result = dom + amount
            self.prove(Shift(amount), key, dom, e.pos)
            self.large_step(amount.abs().hi, dom, e, key)
            self.pending_bounds(result, dom, key, e.pos, clamp=None)
            return {"k": "aug", "target": tir, "sign": 1 if e.op == "+=" else -1,
                    "value": vir, "check": check, "src": src(self.file, e.pos)}
        if isinstance(e, ast.ScaleEffect):
            if isinstance(ti.type, IntType):
                self.err("RLX203", "`scale` works on float variables; this one is int",
                         e.target.pos)
                return None
            rb, rf = self.expr(e.base), self.expr(e.factor)
            if rb is None or rf is None:
                return None
            if not (self.numeric(rb[0], e.base) and self.numeric(rf[0], e.factor)):
                return None
            base, fac = rb[0].interval, rf[0].interval
            change: Change = Scale(e.mode, base, fac)
            if e.mode == "toward" and not (fac.lo >= 0 and fac.hi <= 1):
                change = Opaque(f"`scale toward` needs a factor in [0, 1], this one ranges "
                                f"over {fac.text()}")
            if e.mode == "away" and fac.lo < 1:
                change = Opaque(f"`scale away` needs a factor >= 1, this one ranges over "
                                f"{fac.text()}")
            result = base + fac * (dom - base)
            result = result.join(base + fac * (base - base))
            self.prove(change, key, dom, e.pos)
            if base.is_point:
                dev = max(abs(dom.lo - base.lo), abs(dom.hi - base.lo))
                step = (1 - fac.lo) * dev if e.mode == "toward" else (fac.hi - 1) * dev
                self.large_step(step, dom, e, key)
            self.pending_bounds(result, dom, key, e.pos, clamp=None)
            return {"k": "scale", "target": tir, "mode": e.mode, "base": rb[1],
                    "factor": rf[1], "check": check, "src": src(self.file, e.pos)}
        # plain assignment
        r = self.expr(e.value)
        if r is None:
            return None
        vti, vir = r
        if not self.numeric(vti, e.value, want_int=isinstance(ti.type, IntType)):
            return None
        change = Opaque("an assignment's direction cannot be proven; write `x += e`, "
                        "`x -= e`, `x = clamp(x ± e, lo, hi)` or `scale`")
        clamp_ok = False
        if isinstance(e.value, ast.Call) and e.value.name == "clamp" and len(e.value.args) == 3:
            inner, lo_e, hi_e = e.value.args
            lo_i, hi_i = self.quiet_interval(lo_e), self.quiet_interval(hi_e)
            shift = self.shift_of(inner, e.target)
            if shift is not None and lo_i is not None and hi_i is not None:
                if shift.lo >= 0 and hi_i.lo >= dom.hi:
                    change = Shift(shift)
                elif shift.hi <= 0 and lo_i.hi <= dom.lo:
                    change = Shift(shift)
                else:
                    change = Opaque("the clamp bounds lie inside the variable's domain, so "
                                    "clamping can move the value against the shift")
                # the clamp can move the value further than the shift: to `hi` from above
                # it, or to `lo` from below it
                self.large_step(max(shift.abs().hi, dom.hi - hi_i.lo, lo_i.hi - dom.lo, 0),
                                dom, e, key)
            clamp_ok = True
        self.prove(change, key, dom, e.pos)
        self.pending_bounds(vti.interval, dom, key, e.pos, clamp=clamp_ok)
        return {"k": "assign", "target": tir, "value": vir, "check": check,
                "src": src(self.file, e.pos)}

    def shift_of(self, inner: Any, target: ast.Path) -> Interval | None:
        """``x + e`` / ``x - e`` / ``e + x`` with x the target: the interval of ±e."""
        if not isinstance(inner, ast.Binary) or inner.op not in "+-":
            return None
        t = dump(target)
        if dump(inner.left) == t:
            other = self.quiet_interval(inner.right)
            if other is None:
                return None
            return other if inner.op == "+" else -other
        if inner.op == "+" and dump(inner.right) == t:
            return self.quiet_interval(inner.left)
        return None

    def quiet_interval(self, e: Any) -> Interval | None:
        r = self.expr(e)
        return r[0].interval if r is not None else None

    def numeric(self, ti: TI, e: Any, want_int: bool = False) -> bool:
        if ti.interval is None:
            self.err("RLX203", f"expected a number, found {type_name(ti.type)}", e.pos)
            return False
        if want_int and not ti.interval.is_int:
            self.err("RLX203", "an int variable can only change by an int amount; this "
                     "expression is float", e.pos)
            return False
        return True

    def prove(self, change: Change, key: str, dom: Interval | None, pos: ast.Pos | None
              ) -> None:
        if self.op.unchecked:
            return
        v, why = verdict(change, self.harder.get(key, []), dom)
        want = "easier" if self.op.direction == "relax" else "harder"
        if v == "unmentioned":
            self.err("RLX402", f"`{key}` changes, but no `harder when` entry says which "
                     "direction of it is harder", pos,
                     help=f"add e.g. `higher {key}` to `harder when`, or mark the operation "
                     "`unchecked`")
        elif v == "unknown":
            self.err("RLX403", f"cannot prove that this effect makes the state {want}: {why}",
                     pos, help="restate the effect in a monotone form, narrow the parameter "
                     "domain, or mark the operation `unchecked`")
        elif v not in (want, "neutral"):
            kind = "relax" if want == "easier" else "unrelax"
            self.err("RLX401", f"this effect makes the state {v} (by the `harder when` entries "
                     f"on `{key}`), but an operation declared `{kind}` must make it {want}", pos,
                     help="reverse the effect, or declare the operation as "
                     f"`{'unrelax' if kind == 'relax' else 'relax'}`")

    def prove_elements(self, delta: int, coll_key: str, pos: ast.Pos | None) -> None:
        """An entry on the elements' values (``higher cars[*].speed``) compares sets by
        matching elements: an added element has no partner, so the set gets harder under
        it whatever its values, and a removed one leaves a set that is easier."""
        if self.op.unchecked:
            return
        v = "harder" if delta > 0 else "easier"
        want = "easier" if self.op.direction == "relax" else "harder"
        if v == want:
            return
        for key in self.harder:
            if key.startswith(coll_key + "[*]"):
                what = "adding an element to" if delta > 0 else "removing an element from"
                self.err("RLX401", f"{what} `{coll_key}` makes the state {v} by the "
                         f"`harder when` entry on `{key}` (a set with one more element has "
                         f"one more value to rank), but a {self.op.direction} must make it "
                         f"{want}", pos, help=f"drop the entry on `{key}`, or declare the "
                         f"operation `{'unrelax' if want == 'easier' else 'relax'}`")
                return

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

    def pending_bounds(self, result: Interval | None, dom: Interval, key: str,
                       pos: ast.Pos | None, clamp: bool | None) -> None:
        if result is None:
            return
        self._bounds.append((result, dom, key, pos, self.seq, self.cur_filter,
                             self.cur_target))

    def for_effect(self, e: ast.ForEffect, loop_filter: Any, in_loop: bool
                   ) -> dict[str, Any] | None:
        coll = self.collection(e.coll, "for")
        if coll is None:
            return None
        ti, coll_ir, elem = coll
        scalar = not isinstance(elem, (RecordType, ListType, SetType))
        sym = Sym(e.var, "loop", elem, e.pos, key=f"{ti.key}[*]" if ti.key else None,
                  coll_ir=coll_ir, scalar_loop=scalar)
        bound = [self.bind(sym)]
        if e.index_var:
            n = ti.type.length if isinstance(ti.type, ListType) else ti.type.max_size
            bound.append(self.bind(Sym(e.index_var, "index", IntType(lo=0, hi=max(0, n - 1)),
                                       e.pos)))
        if not all(bound):
            return None
        self.reads.append(set())
        try:
            where_ir = self.cond(e.where) if e.where is not None else None
        finally:
            where_reads = frozenset(self.reads.pop())
        filt = dump(e.where)
        if filt is not None:
            self.filter_reads[_key(filt)] = where_reads
        n = ti.type.length if isinstance(ti.type, ListType) else ti.type.max_size
        self.loops.append((e.var, n))
        body = []
        try:
            for sub in e.body:
                self.seq += 1
                ir = self.effect(sub, filt if filt is not None else loop_filter, True)
                if ir is not None:
                    body.append(ir)
        finally:
            self.loops.pop()
        self.unbind(e.var)
        if e.index_var:
            self.unbind(e.index_var)
        return {"k": "for", "var": e.var, "index": e.index_var, "coll": coll_ir,
                "where": where_ir, "body": body, "scalar": scalar,
                "src": src(self.file, e.pos)}

    def remove(self, e: ast.RemoveEffect) -> dict[str, Any] | None:
        sym = self.scope.get(e.name)
        if sym is None or sym.kind != "pick":
            self.err("RLX201", f"`remove` needs a picked variable; `{e.name}` is "
                     + ("not bound" if sym is None else f"a {sym.kind} variable"), e.pos,
                     help=f"write `pick {e.name} from COLLECTION where ...` first")
            return None
        sym.used = True
        coll_key = sym.key[:-3] if sym.key and sym.key.endswith("[*]") else sym.key
        coll_t = self.key_type(coll_key)
        if not isinstance(coll_t, SetType):
            self.err("RLX212", f"cannot remove from `{coll_key}`: only sets change size "
                     "(a list has a fixed length)", e.pos)
            return None
        if self.loops:
            self.err("RLX213", f"`remove {e.name}` inside a loop runs once per iteration, "
                     f"but `{e.name}` can be removed only once", e.pos,
                     help="move the `remove` out of the loop")
            return None
        if e.name in self.removed:
            self.err("RLX213", f"`{e.name}` is removed twice; the second `remove` always "
                     "fails", e.pos, help="remove each picked element once")
            return None
        self.removed.add(e.name)
        self.writes.append((self.seq, coll_key or "?"))
        self.info.effects.append(EffectInfo(coll_key or "?", e.pos, None, False, "remove",
                                            seq=self.seq))
        self.prove(Count(-1), coll_key or "?", None, e.pos)
        self.prove_elements(-1, coll_key or "?", e.pos)
        return {"k": "remove", "name": e.name, "coll": sym.coll_ir, "src": src(self.file, e.pos)}

    def add(self, e: ast.AddEffect) -> dict[str, Any] | None:
        r = self.expr(e.coll)
        if r is None:
            for f in e.fields:
                self.expr(f.value)
            return None
        ti, coll_ir = r
        if not isinstance(ti.type, SetType):
            self.err("RLX212", f"cannot add to `{self.text_of(e.coll.pos)}`: only sets change "
                     "size", e.coll.pos)
            return None
        elem = ti.type.element
        fields_ir: dict[str, Any] = {}
        checks: dict[str, Any] = {}
        seen: set[str] = set()
        all_reads: set[str] = set()
        for f in e.fields:
            if f.name in seen:
                self.err("RLX211", f"field `{f.name}` is given twice", f.pos)
                continue
            seen.add(f.name)
            ftype = elem.fields.get(f.name)
            self.reads.append(set())
            try:
                rv = self.expr(f.value)
            finally:
                field_reads = frozenset(self.reads.pop())
            all_reads |= field_reads
            if ftype is None:
                self.err("RLX211", f"`{ti.key}` elements have no field `{f.name}`", f.pos,
                         help=f"fields are: {', '.join(elem.fields)}")
                continue
            if rv is None:
                continue
            vti, vir = rv
            if isinstance(ftype, BoolType):
                if not isinstance(vti.type, BoolType):
                    self.err("RLX203", f"field `{f.name}` is bool", f.value.pos)
                    continue
            elif isinstance(ftype, (IntType, FloatType)):
                if not self.numeric(vti, f.value, want_int=isinstance(ftype, IntType)):
                    continue
                dom = scalar_interval(ftype)
                if not vti.interval.within(dom):
                    self._add_bounds.append((vti.interval, dom, f"{ti.key}[*].{f.name}",
                                             f, self.seq, field_reads))
            else:
                self.err("RLX203", f"field `{f.name}` is {type_name(ftype)}; only scalar "
                         "fields can be set", f.pos)
                continue
            fields_ir[f.name] = vir
            checks[f.name] = leaf_check(ftype)
        missing = [n for n in elem.fields if n not in seen]
        if missing:
            self.err("RLX211", f"the new element lacks field(s) {', '.join(missing)}", e.pos,
                     help="give every field a value")
        if e.bind:
            self.bind(Sym(e.bind, "bind", elem, e.pos, key=f"{ti.key}[*]"))
        self.info.effects.append(EffectInfo(ti.key or "?", e.pos, None, False, "add",
                                            seq=self.seq, reads=frozenset(all_reads)))
        self.writes.append((self.seq, ti.key or "?"))
        self.prove(Count(+1), ti.key or "?", None, e.pos)
        self.prove_elements(+1, ti.key or "?", e.pos)
        return {"k": "add", "coll": coll_ir, "fields": fields_ir, "checks": checks,
                "max_size": ti.type.max_size, "bind": e.bind, "src": src(self.file, e.pos)}

    def key_type(self, key: str | None) -> FieldType | None:
        if key is None:
            return None
        parts = key.replace("[*]", ".[*]").split(".")
        t: Any = self.vars.get(parts[0])
        for p in parts[1:]:
            if t is None:
                return None
            if p == "[*]":
                t = getattr(t, "element", None)
            else:
                t = t.fields.get(p) if isinstance(t, RecordType) else None
        return t

    # ---- bounds & guards --------------------------------------------------------------------
    def check_bounds_and_guards(self) -> None:
        """RLX302/RLX304: an effect whose result can leave its declared domain needs a
        guard that *implies* the bound on the value it produced (see ``_covers``)."""
        facts = self.info.facts
        for result, dom, key, pos, seq, filt, target in self._bounds:
            for side, out in (("lo", result.lo < dom.lo), ("hi", result.hi > dom.hi)):
                if not out:
                    continue
                bound = dom.lo if side == "lo" else dom.hi
                if any(self._covers(f, key, side, bound, seq, filt, target) for f in facts):
                    continue
                self.err("RLX302", f"`{key}` can reach {result.text()}, beyond its declared "
                         f"{'lower' if side == 'lo' else 'upper'} bound {bound:g}", pos,
                         help=f"add a guard after the effect such as `require ... "
                         f"{key.split('.')[-1]} {'>=' if side == 'lo' else '<='} {bound:g}`, "
                         "or clamp the value")
        for iv, dom, key, f, seq, reads in self._add_bounds:
            want = _key(dump(f.value))
            for side, out in (("lo", iv.lo < dom.lo), ("hi", iv.hi > dom.hi)):
                if not out:
                    continue
                bound = dom.lo if side == "lo" else dom.hi
                covered = any(self._covers(x, key, side, bound, seq, None) for x in facts)
                covered = covered or any(
                    ef.dump == want and ef.side == side and _tighter(ef.bound, bound, side)
                    and self._unchanged(reads, seq, ef.seq) for ef in self.info.expr_facts)
                if covered:
                    continue
                self.err("RLX304", f"field `{f.name}` can be {iv.text()}, beyond its declared "
                         f"{'lower' if side == 'lo' else 'upper'} bound {bound:g}", f.value.pos,
                         help=f"guard it: `require {self.text_of(f.value.pos)} "
                         f"{'>=' if side == 'lo' else '<='} {bound:g}`")

    def _covers(self, f: Fact, key: str, side: str, bound: float, seq: int, filt: Any,
                target: str | None = None) -> bool:
        """Does guard fact ``f`` prove that the value an effect (at ``seq``, in a loop with
        filter ``filt``) wrote to ``key`` stays within ``bound``? Only if the guard names
        the variable itself and compares it with something no looser than the bound; runs
        after the effect with nothing writing the key in between; and holds for every
        element the effect changed: not under `any`, and filtered only by the effect's own
        filter, which must read nothing the operation writes (else the guard's filter,
        evaluated after the effect, selects other elements than the loop's did)."""
        if f.key != key or f.side != side or not f.direct or f.existential:
            return False
        if f.bound is None or not _tighter(f.bound, bound, side):
            return False
        if f.seq <= seq or any(seq < s < f.seq and affects(k, key) for s, k in self.writes):
            return False
        if f.partial:
            if f.path is not None:  # `terrain[5].height` guards only `terrain[5].height`
                return f.fixed_index and f.path == target
            return (filt is not None and f.filter_dump == filt
                    and self._invariant(filt))
        return True

    def _invariant(self, filt: Any) -> bool:
        reads = self.filter_reads.get(_key(filt))
        if reads is None:
            return False
        return not any(affects(w, r) for _, w in self.writes for r in reads)

    def _unchanged(self, reads: frozenset[str], a: int, b: int) -> bool:
        """Nothing between statements ``a`` and ``b`` (the later one excluded, the earlier
        one included when it is ``a`` and it comes first) writes what ``reads`` names."""
        lo, hi = (a, b) if a < b else (b, a)
        first_included = a < b  # an effect at ``a`` runs before a later guard sees it
        return not any((lo < s < hi or (first_included and s == lo)) and affects(w, r)
                       for s, w in self.writes for r in reads)

    def narrow(self, e: Any, iv: Interval) -> Interval:
        """An expression evaluated again after a top-level guard bounded it, with nothing
        it reads written in between, keeps the guard's bound (``require ego.cell + gap
        <= 99`` then ``free(lane, ego.cell + gap)``)."""
        want = _key(dump(e))
        lo, hi = iv.lo, iv.hi
        earlier = [ef for (_, seq), ef in self.facts_by_expr.get(want, {}).items()
                   if seq < self.seq]
        inner = [stack[-1] for side in ("lo", "hi")
                 if (stack := self.conjuncts.get((want, side)))]
        for ef in [*earlier, *inner]:
            if any(ef.seq < s < self.seq and affects(w, r) for s, w in self.writes
                   for r in ef.reads):
                continue
            b = ef.bound
            if iv.is_int:
                b = math.floor(b) if ef.side == "hi" else math.ceil(b)
            if ef.side == "hi":
                hi = min(hi, b)
            else:
                lo = max(lo, b)
        if lo > hi:
            return iv
        return Interval(lo, hi, iv.is_int)

    # ---- targets ------------------------------------------------------------------------
    def target(self, p: ast.Path) -> tuple[TI, Any] | None:
        root = self.scope.get(p.root)
        if root is not None and root.kind in ("param", "index"):
            what = "parameter" if root.kind == "param" else "loop index"
            self.err("RLX212", f"`{p.root}` is a {what}; effects change state variables",
                     p.root_pos)
            return None
        if root is not None and root.kind == "quant":
            self.err("RLX212", f"`{p.root}` is a quantifier variable", p.root_pos)
            return None
        r = self.expr(p)
        if r is None:
            return None
        ti, ir = r
        if not p.steps:
            if root is not None and root.scalar_loop:
                return ti, {"k": "loopvar", "name": p.root}
            if root is not None:
                self.err("RLX212", f"`{p.root}` is a whole element; assign one of its fields",
                         p.root_pos)
                return None
            return ti, {"k": "state", "name": p.root}
        return ti, ir

    # ---- expressions ------------------------------------------------------------------------
    def expr(self, e: Any) -> tuple[TI, Any] | None:
        m = getattr(self, "x_" + e.kind)
        try:
            r = m(e)
        except OverflowError:
            self.err("RLX307", "a number here is too large to compute with", e.pos)
            return None
        if r is None:
            return None
        ti = r[0]
        if ti.interval is not None:
            if not ti.interval.finite:
                self.err("RLX307", f"this expression can overflow: its value can reach "
                         f"{ti.interval.text()}", e.pos,
                         help="keep numbers within the range of a double")
                return None
            if ((self.facts_by_expr or self.conjunct_log) and not self.loops
                    and e.kind in ("binary", "path", "call", "unary")):
                ti.interval = self.narrow(e, ti.interval)
        return r

    def x_num(self, e: ast.Num) -> tuple[TI, Any]:
        iv = Interval.point(float(e.value) if e.is_float else int(e.value), not e.is_float)
        t: FieldType = (FloatType(lo=float(e.value), hi=float(e.value)) if e.is_float
                        else IntType(lo=int(e.value), hi=int(e.value)))
        return TI(t, iv), {"k": "const", "v": e.value}

    def x_bool(self, e: ast.BoolLit) -> tuple[TI, Any]:
        return TI(BoolType(), truth=e.value), {"k": "const", "v": e.value}

    def x_path(self, p: ast.Path) -> tuple[TI, Any] | None:
        sym = self.scope.get(p.root)
        if sym is not None:
            sym.used = True
            t = sym.type
            ir: Any = {"k": "local", "name": p.root}
            key = sym.key
            partial, filt = sym.partial, sym.filter_dump
        elif p.root in self.vars:
            t = self.vars[p.root]
            ir = {"k": "state", "name": p.root}
            key = p.root
            partial, filt = False, None
        else:
            known = sorted([*self.scope, *self.vars])
            near = _nearest(p.root, known)
            self.err("RLX201", f"unknown name `{p.root}`", p.root_pos,
                     help=f"did you mean `{near}`?" if near else
                     f"known here: {', '.join(known) or 'nothing'}")
            return None
        for step in p.steps:
            if isinstance(step, ast.FieldStep):
                if not isinstance(t, RecordType):
                    self.err("RLX202", f"`{step.name}`: `{self.text_of(_span(p, step))}` is "
                             f"{type_name(t)}, not a record", step.pos)
                    return None
                if step.name not in t.fields:
                    near = _nearest(step.name, list(t.fields))
                    self.err("RLX202", f"no field `{step.name}` here", step.pos,
                             help=f"did you mean `{near}`?" if near else
                             f"fields are: {', '.join(t.fields)}")
                    return None
                t = t.fields[step.name]
                ir = {"k": "field", "of": ir, "name": step.name}
                key = f"{key}.{step.name}" if key else None
            else:
                if not isinstance(t, (ListType, SetType)):
                    self.err("RLX203", f"cannot index {type_name(t)}", step.pos)
                    return None
                r = self.expr(step.index)
                if r is None:
                    return None
                iti, iir = r
                if iti.interval is None or not iti.interval.is_int:
                    self.err("RLX203", "an index must be an int", step.index.pos)
                    return None
                n = t.length if isinstance(t, ListType) else t.max_size
                if iti.interval.is_point and not (0 <= iti.interval.lo < n):
                    self.err("RLX306", f"index {iti.interval.lo:g} is outside 0..{n - 1}",
                             step.index.pos)
                    return None
                t = t.element
                ir = {"k": "index", "of": ir, "at": iir}
                key = f"{key}[*]" if key else None
                partial = True
        if self.reads:
            read = key if key is not None else (
                f"param:{p.root}" if sym is not None and sym.kind == "param" else None)
            if read is not None:
                for collector in self.reads:
                    collector.add(read)
        ti = TI(t, scalar_interval(t), key=key, partial=partial, filter_dump=filt, sym=sym)
        if key is not None and ti.interval is not None:
            ti.mono = {key: (1, partial, filt)}
        return ti, ir

    def x_call(self, c: ast.Call) -> tuple[TI, Any] | None:
        args = [self.expr(a) for a in c.args]
        if any(a is None for a in args):
            return None
        if c.name in BUILTINS:
            return self.builtin(c, args)  # type: ignore[arg-type]
        sig = self.helpers.get(c.name)
        if sig is None:
            near = _nearest(c.name, [*self.helpers, *BUILTINS])
            self.err("RLX204", f"unknown function `{c.name}`", c.pos,
                     help=f"did you mean `{near}`?" if near else
                     "helpers come from the adapter's schema: "
                     + (", ".join(self.helpers) or "none declared"))
            return None
        if len(args) != len(sig.params):
            self.err("RLX204", f"`{c.name}` takes {len(sig.params)} argument(s), got {len(args)}",
                     c.pos)
            return None
        for (ti, _), a, p in zip(args, c.args, sig.params, strict=True):  # type: ignore[misc]
            want = p.type
            if isinstance(want, BoolType) != isinstance(ti.type, BoolType) or (
                isinstance(want, IntType) and (ti.interval is None or not ti.interval.is_int)
            ):
                self.err("RLX204", f"argument `{p.name}` of `{c.name}` must be "
                         f"{type_name(want)}, found {type_name(ti.type)}", a.pos)
                return None
            dom = scalar_interval(want)
            if dom is not None and ti.interval is not None and not ti.interval.within(dom):
                self.err("RLX214", f"argument `{p.name}` of `{c.name}` can be "
                         f"{ti.interval.text()}, outside the helper's domain {dom.text()}",
                         a.pos, help=f"guard it before the call, e.g. `require "
                         f"{self.text_of(a.pos)} <= {want.hi:g}`"  # type: ignore[union-attr]
                         if ti.interval.hi > dom.hi else "guard it before the call")
                return None
        for collector in self.reads:
            collector.add("*")  # a helper sees the whole view
        ret = sig.returns
        return TI(ret, scalar_interval(ret)), {
            "k": "helper", "name": c.name, "args": [ir for _, ir in args],  # type: ignore[misc]
            "checks": [leaf_check(p.type) for p in sig.params], "returns": leaf_check(ret)}

    def builtin(self, c: ast.Call, args: list[tuple[TI, Any]]) -> tuple[TI, Any] | None:
        n = BUILTINS[c.name]
        if len(args) != n:
            self.err("RLX204", f"`{c.name}` takes {n} argument(s), got {len(args)}", c.pos)
            return None
        irs = [ir for _, ir in args]
        out = {"k": "builtin", "name": c.name, "args": irs}
        if c.name == "len":
            t = args[0][0].type
            if isinstance(t, ListType):
                iv = Interval.point(t.length, True)
            elif isinstance(t, SetType):
                iv = Interval(0, t.max_size, True)
            else:
                self.err("RLX203", "`len` needs a set or list", c.args[0].pos)
                return None
            return TI(_num_type(iv), iv), out
        for (ti, _), a in zip(args, c.args, strict=True):
            if ti.interval is None:
                self.err("RLX203", f"`{c.name}` needs numbers, found {type_name(ti.type)}",
                         a.pos)
                return None
        ivs = [ti.interval for ti, _ in args]
        if c.name == "abs":
            iv = ivs[0].abs()
        elif c.name == "min":
            iv = imin(ivs[0], ivs[1])
        elif c.name == "max":
            iv = imax(ivs[0], ivs[1])
        else:
            iv = iclamp(ivs[0], ivs[1], ivs[2])
        return TI(_num_type(iv), iv), out

    def x_unary(self, u: ast.Unary) -> tuple[TI, Any] | None:
        if u.op == "not":
            saved = self.guard_mode
            self.guard_mode = 0  # a negated comparison bounds nothing we can use
            try:
                r = self.condition(u.operand)
            finally:
                self.guard_mode = saved
            if r is None:
                return None
            ir, inner = r
            return TI(BoolType(), truth=None if inner is None else not inner), {"k": "not",
                                                                               "a": ir}
        r = self.expr(u.operand)
        if r is None:
            return None
        ti, ir = r
        if not self.numeric(ti, u.operand):
            return None
        iv = -ti.interval
        mono = {k: (-s, p, f) for k, (s, p, f) in ti.mono.items()}
        return TI(_num_type(iv), iv, mono=mono), {"k": "neg", "a": ir}

    def x_binary(self, b: ast.Binary) -> tuple[TI, Any] | None:
        if b.op in ("and", "or"):
            saved = self.guard_mode
            if b.op == "or":
                self.guard_mode = 0
            n_facts, n_conj = len(self.info.expr_facts), len(self.conjunct_log)
            try:
                ra = self.condition(b.left)
                if b.op == "and" and self.guard_mode > 0 and not self.guard_stack:
                    # `a and b` evaluates b only where a holds: a's bounds apply inside b
                    for ef in self.info.expr_facts[n_facts:]:
                        stack = self.conjuncts.setdefault((ef.dump, ef.side), [])
                        top = stack[-1] if stack else None
                        tighter = top is not None and _tighter(top.bound, ef.bound, ef.side)
                        stack.append(top if tighter else ef)  # type: ignore[arg-type]
                        self.conjunct_log.append((ef.dump, ef.side))
                rb = self.condition(b.right)
            finally:
                self.guard_mode = saved
                while len(self.conjunct_log) > n_conj:
                    self.conjuncts[self.conjunct_log.pop()].pop()
            if ra is None or rb is None:
                return None
            (la, ta), (lb, tb) = ra, rb
            if b.op == "and":
                truth = False if False in (ta, tb) else True if ta is tb is True else None
            else:
                truth = True if True in (ta, tb) else False if ta is tb is False else None
            return TI(BoolType(), truth=truth), {"k": b.op, "a": la, "b": lb}
        ra, rb = self.expr(b.left), self.expr(b.right)
        if ra is None or rb is None:
            return None
        (ta, ia), (tb, ib) = ra, rb
        if not (self.numeric(ta, b.left) and self.numeric(tb, b.right)):
            return None
        a, c = ta.interval, tb.interval
        mono: dict[str, tuple[int, bool, Any]] = {}
        if b.op == "+":
            iv = a + c
            mono = {**ta.mono, **tb.mono}
        elif b.op == "-":
            iv = a - c
            mono = {**ta.mono, **{k: (-s, p, f) for k, (s, p, f) in tb.mono.items()}}
        elif b.op == "*":
            iv = a * c
            if c.is_point and c.lo > 0:
                mono = dict(ta.mono)
            elif a.is_point and a.lo > 0:
                mono = dict(tb.mono)
        else:
            if c.contains_zero():
                self.err("RLX305", f"the divisor ranges over {c.text()}, which contains 0",
                         b.right.pos)
                return None
            iv = a.div(c)
            if c.is_point and c.lo > 0:
                mono = dict(ta.mono)
        return TI(_num_type(iv), iv, mono=mono), {"k": "bin", "op": b.op, "a": ia, "b": ib}

    def x_compare(self, c: ast.Compare) -> tuple[TI, Any] | None:
        # the operands themselves are never facts (`(x <= 5) == false` bounds nothing)
        saved = self.guard_mode
        self.guard_mode = 0
        reads_a: set[str] = set()
        reads_b: set[str] = set()
        try:
            self.reads.append(reads_a)
            ra = self.expr(c.left)
            self.reads.pop()
            self.reads.append(reads_b)
            rb = self.expr(c.right)
            self.reads.pop()
        finally:
            self.guard_mode = saved
        if ra is None or rb is None:
            return None
        (ta, ia), (tb, ib) = ra, rb
        for collector in self.reads:
            collector |= reads_a | reads_b
        truth: bool | None = None
        if isinstance(ta.type, BoolType) and isinstance(tb.type, BoolType):
            if c.op not in ("==", "!="):
                self.err("RLX203", f"`{c.op}` compares numbers, not booleans", c.pos)
                return None
            if ta.truth is not None and tb.truth is not None:
                truth = (ta.truth == tb.truth) == (c.op == "==")
        elif ta.interval is None or tb.interval is None:
            bad = c.left if ta.interval is None else c.right
            self.err("RLX203", "comparison of a number with a "
                     f"{type_name((ta if ta.interval is None else tb).type)}", bad.pos)
            return None
        else:
            truth = _decided(c, ta.interval, tb.interval)
            if self.guard_mode > 0:
                self.record_facts(c, ta, tb, frozenset(reads_a), frozenset(reads_b))
        return TI(BoolType(), truth=truth), {"k": "cmp", "op": c.op, "a": ia, "b": ib}

    def record_facts(self, c: ast.Compare, ta: TI, tb: TI, reads_a: frozenset[str],
                     reads_b: frozenset[str]) -> None:
        sides = {"<": ("hi", "lo"), "<=": ("hi", "lo"), ">": ("lo", "hi"), ">=": ("lo", "hi"),
                 "==": ("both", "both"), "!=": (None, None)}[c.op]
        q_partial = any(p for p, _ in self.guard_stack)
        q_filter = next((f for _, f in reversed(self.guard_stack) if f is not None), None)
        top = not self.guard_stack
        for ti, side, expr, other, reads in ((ta, sides[0], c.left, tb, reads_a),
                                             (tb, sides[1], c.right, ta, reads_b)):
            if side is None or ti.interval is None or other.interval is None:
                continue
            for s in ("lo", "hi") if side == "both" else (side,):
                bound = other.interval.hi if s == "hi" else other.interval.lo
                if top:
                    fact = ExprFact(_key(dump(expr)), s, bound, self.guard_seq, reads)
                    self.info.expr_facts.append(fact)
                    same = self.facts_by_expr.setdefault(fact.dump, {})
                    old = same.get((s, fact.seq))
                    if old is None or not _tighter(old.bound, bound, s):
                        same[(s, fact.seq)] = fact
                for key, (sign, partial, filt) in ti.mono.items():
                    eff_side = s if sign > 0 else ("lo" if s == "hi" else "hi")
                    direct = (sign > 0 and ti.key == key and len(ti.mono) == 1
                              and expr.kind == "path")
                    # under any quantifier but the variable's own, the comparison may
                    # never be evaluated (an outer `all` over an empty or filtered set)
                    own = 1 if ti.sym is not None and ti.sym.kind == "quant" else 0
                    existential = (q_partial or len(self.guard_stack) > own
                                   or (ti.sym is not None and ti.sym.existential))
                    # a guard on one element (by index, or a picked one) covers effects
                    # on that same element only
                    one = ti.sym is not None and ti.sym.kind in ("pick", "bind")
                    indexed = direct and (one or any(isinstance(st, ast.IndexStep)
                                                     for st in expr.steps))
                    partial = partial or indexed
                    self.info.facts.append(Fact(
                        key, eff_side, partial or q_partial,
                        filt if filt is not None else q_filter, self.guard_pos,
                        direct=direct, bound=bound if direct else None, seq=self.guard_seq,
                        existential=existential,
                        path=_key(dump(expr)) if indexed else None,
                        fixed_index=indexed and all(r == key or r.startswith("param:")
                                                    for r in reads)))

    def x_quant(self, q: ast.Quant) -> tuple[TI, Any] | None:
        r = self.expr(q.coll)
        if r is None:
            return None
        ti, coll_ir = r
        if not isinstance(ti.type, (ListType, SetType)):
            self.err("RLX203", f"`{q.quantifier}` needs a set or list", q.coll.pos)
            return None
        partial = q.quantifier == "any" or q.where is not None
        filt = dump(q.where)
        sym = Sym(q.var, "quant", ti.type.element, q.pos,
                  key=f"{ti.key}[*]" if ti.key else None, partial=partial, filter_dump=filt,
                  existential=q.quantifier == "any")
        ok = self.bind(sym)
        if q.index_var:
            n = ti.type.length if isinstance(ti.type, ListType) else ti.type.max_size
            ok = self.bind(Sym(q.index_var, "index", IntType(lo=0, hi=max(0, n - 1)),
                               q.pos)) and ok
        if not ok:
            return None
        saved = self.guard_mode
        self.guard_mode = 0
        self.reads.append(set())
        try:
            where_ir = self.cond(q.where) if q.where is not None else None
        finally:
            self.guard_mode = saved
            where_reads = frozenset(self.reads.pop())
        for collector in self.reads:
            collector |= where_reads
        if filt is not None:
            self.filter_reads.setdefault(_key(filt), where_reads)
        self.guard_stack.append((q.quantifier == "any", None))
        try:
            body = self.condition(q.body)
        finally:
            self.guard_stack.pop()
        body_ir, body_truth = body if body is not None else (None, None)
        # `all` of something always true is true, `any` of something never true is false
        truth = (True if q.quantifier == "all" and body_truth is True else
                 False if q.quantifier == "any" and body_truth is False else None)
        self.unbind(q.var)
        if q.index_var:
            self.unbind(q.index_var)
        if body_ir is None or (q.where is not None and where_ir is None):
            return None
        return TI(BoolType(), truth=truth), {"k": "quant", "q": q.quantifier, "var": q.var,
                                "index": q.index_var, "coll": coll_ir, "where": where_ir,
                                "body": body_ir}


def _key(d: Any) -> str:
    """A hashable, exact text of an AST dump, to compare expressions structurally."""
    return json.dumps(d, sort_keys=True)


def _tighter(value: float, bound: float, side: str) -> bool:
    """Is a guard's bound ``value`` at least as strict as the declared ``bound``?"""
    return value <= bound if side == "hi" else value >= bound


def _decided(c: ast.Compare, a: Interval, b: Interval) -> bool | None:
    """The comparison's value when the intervals, or its linear form, fix it."""
    diff = _linear_difference(c.left, c.right)
    if diff is not None:  # the same terms on both sides: `x <= x + 1` compares constants
        a = b = Interval.point(0.0)
        b = Interval.point(diff)
    op = c.op
    if op in ("<", "<="):
        a, b, op = b, a, ">" if op == "<" else ">="
    if op == ">":
        return True if a.lo > b.hi else False if a.hi <= b.lo else None
    if op == ">=":
        return True if a.lo >= b.hi else False if a.hi < b.lo else None
    if a.is_point and b.is_point and a.lo == b.lo:
        return op == "=="
    if a.hi < b.lo or b.hi < a.lo:
        return op == "!="
    return None


def _linear(e: Any) -> tuple[dict[str, float], float] | None:
    """``e`` as a sum of coefficient * term plus a constant, where it is one."""
    if isinstance(e, ast.Num):
        return {}, float(e.value)
    if isinstance(e, ast.Path):
        return {_key(dump(e)): 1.0}, 0.0
    if isinstance(e, ast.Unary) and e.op == "-":
        inner = _linear(e.operand)
        if inner is None:
            return None
        return {k: -v for k, v in inner[0].items()}, -inner[1]
    if isinstance(e, ast.Binary) and e.op in ("+", "-", "*"):
        left, right = _linear(e.left), _linear(e.right)
        if left is None or right is None:
            return None
        if e.op == "*":
            if not left[0]:
                left, right = right, left
            if right[0]:
                return None  # a product of two terms is not linear
            k = right[1]
            return {t: v * k for t, v in left[0].items()}, left[1] * k
        sign = 1.0 if e.op == "+" else -1.0
        terms = dict(left[0])
        for t, v in right[0].items():
            terms[t] = terms.get(t, 0.0) + sign * v
        return terms, left[1] + sign * right[1]
    return None


def _linear_difference(left: Any, right: Any) -> float | None:
    """``right - left`` when every term cancels and only a constant is left."""
    if not isinstance(left, (ast.Path, ast.Binary, ast.Unary)) and not isinstance(
            right, (ast.Path, ast.Binary, ast.Unary)):
        return None
    a, b = _linear(left), _linear(right)
    if a is None or b is None or not (a[0] or b[0]):
        return None
    terms = dict(b[0])
    for t, v in a[0].items():
        terms[t] = terms.get(t, 0.0) - v
    if any(v != 0 for v in terms.values()):
        return None
    diff = b[1] - a[1]
    return diff if math.isfinite(diff) else None


def _effect_exprs(e: Any) -> list[Any]:
    if isinstance(e, ast.AugEffect | ast.AssignEffect):
        return [e.value]
    if isinstance(e, ast.ScaleEffect):
        return [e.base, e.factor]
    return []


def _span(p: ast.Path, step: Any) -> ast.Pos | None:
    if p.root_pos is None or step.pos is None:
        return None
    return ast.Pos(line=p.root_pos.line, column=p.root_pos.column,
                   end_line=step.pos.line, end_column=max(p.root_pos.column, step.pos.column - 1))


def _nearest(name: str, options: list[str]) -> str | None:
    import difflib

    m = difflib.get_close_matches(name, options, n=1, cutoff=0.6)
    return m[0] if m else None
