"""Semantic checks of a parsed spec, and emission of the operator IR in the same pass.

One walk over each operation resolves names (state variables, parameters, picked and
loop variables, helpers), infers types and value intervals, proves the monotonicity of
every effect against ``harder when`` (see ``monotone``), checks that effects cannot
leave declared domains unless a ``require`` guard or a clamp prevents it, and records the
guard facts that lint rules read. What it emits per operation is plain JSON (the IR's
``body``); errors leave holes that make the whole compilation fail, never a traceback.
"""

from __future__ import annotations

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


@dataclass(frozen=True)
class Fact:
    """``require`` bounds ``key`` on ``side`` ("lo"/"hi")."""

    key: str
    side: str
    partial: bool
    filter_dump: Any
    pos: ast.Pos | None


@dataclass
class EffectInfo:
    key: str
    pos: ast.Pos | None
    filter_dump: Any = None
    in_loop: bool = False
    kind: str = ""


@dataclass
class OpInfo:
    """What lint rules need to know about a checked operation."""

    decl: ast.OpDecl
    facts: list[Fact] = field(default_factory=list)
    expr_facts: list[tuple[Any, str]] = field(default_factory=list)
    effects: list[EffectInfo] = field(default_factory=list)
    requires: list[ast.RequireStmt] = field(default_factory=list)
    symbols: list[Sym] = field(default_factory=list)
    ir: dict[str, Any] | None = None


def leaf_check(t: FieldType) -> dict[str, Any]:
    if isinstance(t, IntType):
        return {"type": "int", "lo": t.lo, "hi": t.hi}
    if isinstance(t, FloatType):
        return {"type": "float", "lo": t.lo, "hi": t.hi}
    return {"type": "bool"}


def scalar_interval(t: FieldType) -> Interval | None:
    if isinstance(t, IntType):
        return Interval(float(t.lo), float(t.hi), True)
    if isinstance(t, FloatType):
        return Interval(float(t.lo), float(t.hi), False)
    return None


def type_name(t: FieldType) -> str:
    return {"int": "int", "float": "float", "bool": "bool", "record": "record",
            "list": "list", "set": "set"}[t.kind]


def _num_type(iv: Interval) -> FieldType:
    if iv.is_int:
        return IntType(lo=int(iv.lo), hi=int(iv.hi)) if _finite(iv) else FloatType(lo=iv.lo,
                                                                                   hi=iv.hi)
    return FloatType(lo=iv.lo, hi=iv.hi)


def _finite(iv: Interval) -> bool:
    return abs(iv.lo) < 1e18 and abs(iv.hi) < 1e18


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
        self._bounds: list[tuple[Interval, Interval, str, ast.Pos | None]] = []
        self._add_bounds: list[tuple[Interval, Interval, str, ast.FieldInit, Any]] = []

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
        self.check_bounds_and_guards()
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
                dist = {"kind": "float", "lo": float(d.lo.value), "hi": float(d.hi.value),
                        "lo_open": False, "hi_open": False}
                t = FloatType(lo=float(d.lo.value), hi=float(d.hi.value))
            else:
                dist = {"kind": "int", "lo": int(d.lo.value), "hi": int(d.hi.value)}
                t = IntType(lo=int(d.lo.value), hi=int(d.hi.value))
        elif isinstance(d, ast.IntervalDomain):
            lo, hi = float(d.lo.value), float(d.hi.value)
            if lo > hi or (lo == hi and (d.lo_open or d.hi_open)):
                self.err("RLX303", f"empty interval {self.text_of(d.pos)}", d.pos)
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
        try:
            cond = self.cond(s.cond)
        finally:
            self.guard_mode -= 1
        if cond is None:
            return None
        return {"k": "require", "cond": cond, "src": src(self.file, s.pos),
                "text": self.text_of(s.cond.pos)}

    def cond(self, e: Any) -> Any:
        r = self.expr(e)
        if r is None:
            return None
        ti, ir = r
        if not isinstance(ti.type, BoolType):
            self.err("RLX203", f"expected a condition (bool), found {type_name(ti.type)}",
                     e.pos)
            return None
        return ir

    # ---- effects ------------------------------------------------------------------------
    def effect(self, e: Any, loop_filter: Any, in_loop: bool) -> dict[str, Any] | None:
        if isinstance(e, ast.ForEffect):
            return self.for_effect(e, loop_filter, in_loop)
        if isinstance(e, ast.RemoveEffect):
            return self.remove(e)
        if isinstance(e, ast.AddEffect):
            return self.add(e)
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
        self.info.effects.append(EffectInfo(key, e.pos, loop_filter, in_loop, e.kind))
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
                self.large_step(shift.abs().hi, dom, e, key)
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

    def large_step(self, step: float, dom: Interval, e: Any, key: str) -> None:
        width = dom.width
        if width > 0 and step > LARGE_STEP_FRACTION * width:
            self.bag.warning(
                "RLX503", f"one application can move `{key}` by up to {step:g}, "
                f"{100 * step / width:.0f}% of its domain {dom.text()}", e.pos,
                help=f"relax cautiously, in small steps: keep a step within "
                f"{int(100 * LARGE_STEP_FRACTION)}% of the domain",
            )

    def pending_bounds(self, result: Interval | None, dom: Interval, key: str,
                       pos: ast.Pos | None, clamp: bool | None) -> None:
        if result is None:
            return
        self._bounds.append((result, dom, key, pos))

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
        where_ir = self.cond(e.where) if e.where is not None else None
        filt = dump(e.where)
        body = []
        for sub in e.body:
            ir = self.effect(sub, filt if filt is not None else loop_filter, True)
            if ir is not None:
                body.append(ir)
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
        self.info.effects.append(EffectInfo(coll_key or "?", e.pos, None, False, "remove"))
        self.prove(Count(-1), coll_key or "?", None, e.pos)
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
        for f in e.fields:
            if f.name in seen:
                self.err("RLX211", f"field `{f.name}` is given twice", f.pos)
                continue
            seen.add(f.name)
            ftype = elem.fields.get(f.name)
            rv = self.expr(f.value)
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
                                             f, e))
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
        self.info.effects.append(EffectInfo(ti.key or "?", e.pos, None, False, "add"))
        self.prove(Count(+1), ti.key or "?", None, e.pos)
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
        facts = self.info.facts
        for result, dom, key, pos in self._bounds:
            for side, out in (("lo", result.lo < dom.lo), ("hi", result.hi > dom.hi)):
                if not out:
                    continue
                # statements run in order, so only a guard after the effect sees its result
                if any(f.key == key and f.side == side and _after(f.pos, pos) for f in facts):
                    continue
                bound = dom.lo if side == "lo" else dom.hi
                self.err("RLX302", f"`{key}` can reach {result.text()}, beyond its declared "
                         f"{'lower' if side == 'lo' else 'upper'} bound {bound:g}", pos,
                         help=f"add a guard such as `require ... {key.split('.')[-1]} "
                         f"{'>=' if side == 'lo' else '<='} {bound:g}`, or clamp the value")
        for iv, dom, key, f, _e in self._add_bounds:
            want = dump(f.value)
            for side, out in (("lo", iv.lo < dom.lo), ("hi", iv.hi > dom.hi)):
                if not out:
                    continue
                covered = any(k == key and s == side for k, s in
                              ((x.key, x.side) for x in facts))
                covered = covered or (want, side) in self.info.expr_facts
                if covered:
                    continue
                bound = dom.lo if side == "lo" else dom.hi
                self.err("RLX304", f"field `{f.name}` can be {iv.text()}, beyond its declared "
                         f"{'lower' if side == 'lo' else 'upper'} bound {bound:g}", f.value.pos,
                         help=f"guard it: `require {self.text_of(f.value.pos)} "
                         f"{'>=' if side == 'lo' else '<='} {bound:g}`")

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
        return m(e)

    def x_num(self, e: ast.Num) -> tuple[TI, Any]:
        iv = Interval.point(float(e.value), not e.is_float)
        t: FieldType = (FloatType(lo=float(e.value), hi=float(e.value)) if e.is_float
                        else IntType(lo=int(e.value), hi=int(e.value)))
        return TI(t, iv), {"k": "const", "v": e.value}

    def x_bool(self, e: ast.BoolLit) -> tuple[TI, Any]:
        return TI(BoolType()), {"k": "const", "v": e.value}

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
        ret = sig.returns
        return TI(ret, scalar_interval(ret)), {
            "k": "helper", "name": c.name, "args": [ir for _, ir in args]}  # type: ignore[misc]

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
                ir = self.cond(u.operand)
            finally:
                self.guard_mode = saved
            if ir is None:
                return None
            return TI(BoolType()), {"k": "not", "a": ir}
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
            try:
                la, lb = self.cond(b.left), self.cond(b.right)
            finally:
                self.guard_mode = saved
            if la is None or lb is None:
                return None
            return TI(BoolType()), {"k": b.op, "a": la, "b": lb}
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
        ra, rb = self.expr(c.left), self.expr(c.right)
        if ra is None or rb is None:
            return None
        (ta, ia), (tb, ib) = ra, rb
        if isinstance(ta.type, BoolType) and isinstance(tb.type, BoolType):
            if c.op not in ("==", "!="):
                self.err("RLX203", f"`{c.op}` compares numbers, not booleans", c.pos)
                return None
        elif ta.interval is None or tb.interval is None:
            bad = c.left if ta.interval is None else c.right
            self.err("RLX203", "comparison of a number with a "
                     f"{type_name((ta if ta.interval is None else tb).type)}", bad.pos)
            return None
        if self.guard_mode > 0:
            self.record_facts(c, ta, tb)
        return TI(BoolType()), {"k": "cmp", "op": c.op, "a": ia, "b": ib}

    def record_facts(self, c: ast.Compare, ta: TI, tb: TI) -> None:
        sides = {"<": ("hi", "lo"), "<=": ("hi", "lo"), ">": ("lo", "hi"), ">=": ("lo", "hi"),
                 "==": ("both", "both"), "!=": (None, None)}[c.op]
        q_partial = any(p for p, _ in self.guard_stack)
        q_filter = next((f for _, f in reversed(self.guard_stack) if f is not None), None)
        for ti, side, expr in ((ta, sides[0], c.left), (tb, sides[1], c.right)):
            if side is None:
                continue
            for s in ("lo", "hi") if side == "both" else (side,):
                self.info.expr_facts.append((dump(expr), s))
                for key, (sign, partial, filt) in ti.mono.items():
                    eff_side = s if sign > 0 else ("lo" if s == "hi" else "hi")
                    self.info.facts.append(Fact(key, eff_side, partial or q_partial,
                                                filt if filt is not None else q_filter,
                                                self.guard_pos))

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
                  key=f"{ti.key}[*]" if ti.key else None, partial=partial, filter_dump=filt)
        ok = self.bind(sym)
        if q.index_var:
            n = ti.type.length if isinstance(ti.type, ListType) else ti.type.max_size
            ok = self.bind(Sym(q.index_var, "index", IntType(lo=0, hi=max(0, n - 1)),
                               q.pos)) and ok
        if not ok:
            return None
        saved = self.guard_mode
        self.guard_mode = 0
        try:
            where_ir = self.cond(q.where) if q.where is not None else None
        finally:
            self.guard_mode = saved
        self.guard_stack.append((q.quantifier == "any", None))
        try:
            body_ir = self.cond(q.body)
        finally:
            self.guard_stack.pop()
        self.unbind(q.var)
        if q.index_var:
            self.unbind(q.index_var)
        if body_ir is None or (q.where is not None and where_ir is None):
            return None
        return TI(BoolType()), {"k": "quant", "q": q.quantifier, "var": q.var,
                                "index": q.index_var, "coll": coll_ir, "where": where_ir,
                                "body": body_ir}


def _after(guard: ast.Pos | None, effect: ast.Pos | None) -> bool:
    """Whether a guard at ``guard`` runs after the effect at ``effect`` (unknown: yes)."""
    if guard is None or effect is None:
        return True
    return (guard.line, guard.column) > (effect.line, effect.column)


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
