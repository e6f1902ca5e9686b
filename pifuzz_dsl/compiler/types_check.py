"""Typing: names, scopes, and the type rules of paths, calls, parameters and targets.

The pure half types what needs no scope: a parameter's domain (``param_domain``: its type
and the distribution sampling draws from, or why it is empty or unusable), and the names
of types in messages. ``TypingRules`` (mixed into the checker's walk) owns the scope of
an operation (binding a name twice, or over a state variable or a function, is RLX205),
resolves a path's root and its steps (RLX201/202/203/306), checks a helper call against
the adapter's signature (RLX204/214) and what an effect may target (RLX212).
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from typing import Any

from pifuzz_dsl.compiler import emit
from pifuzz_dsl.compiler.infer import scalar_interval
from pifuzz_dsl.compiler.opinfo import TI, OpInfo, Reporter, Sym
from pifuzz_dsl.language import ast
from pifuzz_dsl.schema import (
    BoolType,
    FieldType,
    FloatType,
    HelperSignature,
    IntType,
    ListType,
    RecordType,
    SetType,
    is_readonly,
)

BUILTINS = {"abs": 1, "min": 2, "max": 2, "clamp": 3, "len": 1}
"""The built-in functions and their arity."""


def type_name(t: FieldType) -> str:
    return {"int": "int", "float": "float", "bool": "bool", "record": "record",
            "list": "list", "set": "set"}[t.kind]


def nearest(name: str, options: list[str]) -> str | None:
    """The closest known name, for a did-you-mean."""
    m = difflib.get_close_matches(name, options, n=1, cutoff=0.6)
    return m[0] if m else None


def span(p: ast.Path, step: Any) -> ast.Pos | None:
    """The source span of a path from its root up to (not including) ``step``."""
    if p.root_pos is None or step.pos is None:
        return None
    return ast.Pos(line=p.root_pos.line, column=p.root_pos.column,
                   end_line=step.pos.line, end_column=max(p.root_pos.column, step.pos.column - 1))


@dataclass(frozen=True)
class ParamDomain:
    """A parameter's type and the distribution the runtime samples it from."""

    type: FieldType
    dist: dict[str, Any]


@dataclass(frozen=True)
class Problem:
    """A diagnostic a pure typing rule found (the walk reports it)."""

    code: str
    message: str
    pos: ast.Pos | None


def param_domain(d: Any, text: str) -> ParamDomain | Problem:
    """The domain of ``param NAME in D`` (``text`` is D's source text, for messages):
    a range, an interval with open or closed ends, or a set of numbers or booleans."""
    if isinstance(d, ast.RangeDomain):
        if d.lo.value > d.hi.value:
            return Problem("RLX303", f"empty range {d.lo.value}..{d.hi.value}", d.pos)
        if d.lo.is_float or d.hi.is_float:
            if not (math.isfinite(float(d.lo.value)) and math.isfinite(float(d.hi.value))):
                return Problem("RLX303", f"range {text} has an infinite bound", d.pos)
            return ParamDomain(FloatType(lo=float(d.lo.value), hi=float(d.hi.value)),
                               {"kind": "float", "lo": float(d.lo.value),
                                "hi": float(d.hi.value), "lo_open": False, "hi_open": False})
        if not -2**63 <= int(d.lo.value) <= int(d.hi.value) < 2**63 - 1:
            return Problem("RLX303", f"int range {text} does not fit in 64 bits, which "
                           "sampling needs", d.pos)
        return ParamDomain(IntType(lo=int(d.lo.value), hi=int(d.hi.value)),
                           {"kind": "int", "lo": int(d.lo.value), "hi": int(d.hi.value)})
    if isinstance(d, ast.IntervalDomain):
        lo, hi = float(d.lo.value), float(d.hi.value)
        # the smallest and largest doubles inside: an open interval between two
        # adjacent doubles holds none, and sampling from it could never end
        first = math.nextafter(lo, math.inf) if d.lo_open else lo
        last = math.nextafter(hi, -math.inf) if d.hi_open else hi
        if not (math.isfinite(lo) and math.isfinite(hi)):
            return Problem("RLX303", f"interval {text} has an infinite bound", d.pos)
        if first > last:
            return Problem("RLX303", f"empty interval {text}: it holds no floating-point "
                           "number", d.pos)
        return ParamDomain(FloatType(lo=lo, hi=hi),
                           {"kind": "float", "lo": lo, "hi": hi, "lo_open": d.lo_open,
                            "hi_open": d.hi_open})
    vals = d.values
    if any(isinstance(v, ast.Str) for v in vals):
        return Problem("RLX203", "a parameter set holds numbers or booleans, not strings",
                       d.pos)
    bools = [isinstance(v, ast.BoolLit) for v in vals]
    if any(bools) and not all(bools):
        return Problem("RLX203", "a parameter set mixes booleans and numbers", d.pos)
    if len({repr(v.value) for v in vals}) != len(vals):
        return Problem("RLX205", "a parameter set lists a value twice", d.pos)
    if all(bools):
        return ParamDomain(BoolType(), {"kind": "choice", "values": [v.value for v in vals]})
    nums = [v.value for v in vals]
    t: FieldType
    if any(v.is_float for v in vals):
        nums = [float(x) for x in nums]
        t = FloatType(lo=min(nums), hi=max(nums))
    else:
        t = IntType(lo=min(nums), hi=max(nums))
    return ParamDomain(t, {"kind": "choice", "values": nums})


class TypingRules(Reporter):
    """Scopes and the type rules that need them, over the walk's shared state.

    Mixed into ``checker.OpChecker``; the attributes below are set up there."""

    vars: dict[str, FieldType]
    readonly: frozenset[str]
    """State keys the adapter's schema marks read-only (``schema.readonly_keys``)."""
    helpers: dict[str, HelperSignature]
    scope: dict[str, Sym]
    info: OpInfo
    reads: list[set[str]]

    def expr(self, e: Any) -> tuple[TI, Any] | None:  # the walk's, in ``checker``
        raise NotImplementedError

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

    def numeric(self, ti: TI, e: Any, want_int: bool = False) -> bool:
        if ti.interval is None:
            self.err("RLX203", f"expected a number, found {type_name(ti.type)}", e.pos)
            return False
        if want_int and not ti.interval.is_int:
            self.err("RLX203", "an int variable can only change by an int amount; this "
                     "expression is float", e.pos)
            return False
        return True

    def boolean(self, ti: TI, e: Any) -> bool:
        if not isinstance(ti.type, BoolType):
            self.err("RLX203", f"expected a condition (bool), found {type_name(ti.type)}",
                     e.pos)
            return False
        return True

    def target(self, p: ast.Path) -> tuple[TI, Any] | None:
        """What an effect assigns: a state variable, a field of an element, or a loop
        variable over a list of scalars; never a parameter, index or quantifier
        variable, or a whole element."""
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
        if not self.writable(ti.key, p.pos):
            return None
        if not p.steps:
            if root is not None and root.scalar_loop:
                return ti, emit.loopvar(p.root)
            if root is not None:
                self.err("RLX212", f"`{p.root}` is a whole element; assign one of its fields",
                         p.root_pos)
                return None
            return ti, emit.state(p.root)
        return ti, ir

    def writable(self, key: str | None, pos: ast.Pos | None) -> bool:
        """RLX217: an operation may not change what the adapter's schema marks read-only
        (a result of the simulation, such as a body's position): every candidate that
        did would be rejected at run time, so the operation could never apply."""
        cover = is_readonly(key, self.readonly) if key is not None else None
        if cover is None:
            return True
        what = f"`{key}`" if cover == key else f"`{key}` (inside `{cover}`)"
        self.err("RLX217", f"{what} is read-only in the adapter's schema: it is a result "
                 "of the simulation, and an operation may not change it", pos,
                 help="change the scenario parameters that produce it instead, or drop "
                 "this effect")
        return False

    def key_type(self, key: str | None) -> FieldType | None:
        """The declared type of a state key such as ``cars[*].speed``."""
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

    def path(self, p: ast.Path) -> tuple[TI, Any] | None:
        """A name and its steps: a bound name or a state variable, then fields of records
        and indexes of lists and sets. Records what it reads for the open collectors."""
        sym = self.scope.get(p.root)
        if sym is not None:
            sym.used = True
            t = sym.type
            ir: Any = emit.local(p.root)
            key = sym.key
            partial, filt = sym.partial, sym.filter_dump
        elif p.root in self.vars:
            t = self.vars[p.root]
            ir = emit.state(p.root)
            key = p.root
            partial, filt = False, None
        else:
            known = sorted([*self.scope, *self.vars])
            near = nearest(p.root, known)
            self.err("RLX201", f"unknown name `{p.root}`", p.root_pos,
                     help=f"did you mean `{near}`?" if near else
                     f"known here: {', '.join(known) or 'nothing'}")
            return None
        for step in p.steps:
            if isinstance(step, ast.FieldStep):
                if not isinstance(t, RecordType):
                    self.err("RLX202", f"`{step.name}`: `{self.text_of(span(p, step))}` is "
                             f"{type_name(t)}, not a record", step.pos)
                    return None
                if step.name not in t.fields:
                    near = nearest(step.name, list(t.fields))
                    self.err("RLX202", f"no field `{step.name}` here", step.pos,
                             help=f"did you mean `{near}`?" if near else
                             f"fields are: {', '.join(t.fields)}")
                    return None
                t = t.fields[step.name]
                ir = emit.field_of(ir, step.name)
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
                ir = emit.index_of(ir, iir)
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

    def helper_signature(self, c: ast.Call, args: list[tuple[TI, Any]]
                         ) -> HelperSignature | None:
        """The adapter's signature of helper ``c`` when the arguments fit it: the right
        count, types, and intervals within each parameter's declared domain."""
        sig = self.helpers.get(c.name)
        if sig is None:
            near = nearest(c.name, [*self.helpers, *BUILTINS])
            self.err("RLX204", f"unknown function `{c.name}`", c.pos,
                     help=f"did you mean `{near}`?" if near else
                     "helpers come from the adapter's schema: "
                     + (", ".join(self.helpers) or "none declared"))
            return None
        if len(args) != len(sig.params):
            self.err("RLX204", f"`{c.name}` takes {len(sig.params)} argument(s), got {len(args)}",
                     c.pos)
            return None
        for (ti, _), a, p in zip(args, c.args, sig.params, strict=True):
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
        return sig

    def builtin_args(self, c: ast.Call, args: list[tuple[TI, Any]]) -> bool:
        """A built-in's arity, and numbers for all but ``len`` (typed by the caller)."""
        n = BUILTINS[c.name]
        if len(args) != n:
            self.err("RLX204", f"`{c.name}` takes {n} argument(s), got {len(args)}", c.pos)
            return False
        if c.name == "len":
            return True
        for (ti, _), a in zip(args, c.args, strict=True):
            if ti.interval is None:
                self.err("RLX203", f"`{c.name}` needs numbers, found {type_name(ti.type)}",
                         a.pos)
                return False
        return True
