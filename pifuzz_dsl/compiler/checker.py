"""The checker's walk over one operation, running the compiler phases at every node.

An operation is checked in one pass because its phases feed each other node by node:
a name's type (``types_check``) gives the interval ``infer`` starts from, a guard's facts
(``infer``) narrow the intervals later expressions get, and an effect's interval is what
the direction proof (``proof``) and RLX503 judge. This module only orders those calls:
for each statement and expression it asks the typing rules, the inference, the proof
and finally ``emit`` for the IR node, in that order, so that diagnostics come out in
source order. Errors leave holes (``None``) that make the whole compilation fail, never
a traceback. What lint rules read after the walk is the ``OpInfo`` it returns.

Names other modules import from here (``OpChecker``, ``OpInfo``, ``affects``, the
records and helpers of the phases) stay importable from here.
"""

from __future__ import annotations

from typing import Any

from pifuzz_dsl.compiler import emit
from pifuzz_dsl.compiler.emit import leaf_check, src
from pifuzz_dsl.compiler.infer import (
    InferRules,
    arith,
    builtin_interval,
    decided,
    flip,
    len_interval,
    num_type,
    scalar_interval,
)
from pifuzz_dsl.compiler.intervals import Interval
from pifuzz_dsl.compiler.monotone import Change, Count, Entry, Opaque, Shift
from pifuzz_dsl.compiler.opinfo import (
    TI,
    EffectInfo,
    ExprFact,
    Fact,
    OpInfo,
    Sym,
    affects,
    dump,
    expr_key,
)
from pifuzz_dsl.compiler.proof import (
    ASSIGNMENT,
    LARGE_STEP_FRACTION,
    ProofRules,
    clamp_change,
    clamp_step,
    scale_change,
    scale_step,
)
from pifuzz_dsl.compiler.types_check import (
    BUILTINS,
    ParamDomain,
    TypingRules,
    param_domain,
    type_name,
)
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

__all__ = [
    "BUILTINS", "LARGE_STEP_FRACTION", "TI", "EffectInfo", "ExprFact", "Fact", "OpChecker",
    "OpInfo", "Sym", "affects", "dump", "leaf_check", "scalar_interval", "src", "type_name",
]


class OpChecker(TypingRules, InferRules, ProofRules):
    """Checks one operation and emits its IR body."""

    def __init__(
        self,
        op: ast.OpDecl,
        variables: dict[str, FieldType],
        helpers: dict[str, HelperSignature],
        harder: dict[str, list[Entry]],
        bag: DiagnosticBag,
        source_lines: list[str],
        readonly: frozenset[str] = frozenset(),
    ) -> None:
        self.op = op
        self.vars = variables
        self.readonly = readonly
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
        self.info.ir = emit.operation(self.op, src(self.file, self.op.name_pos or self.op.pos),
                                      body)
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
        d = param_domain(s.domain, self.text_of(s.domain.pos))
        if not isinstance(d, ParamDomain):
            self.err(d.code, d.message, d.pos)
            return None
        self.bind(Sym(s.name, "param", d.type, s.pos))
        return emit.param(s.name, d.dist, src(self.file, s.pos))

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
        return emit.pick(s.name, coll_ir, where_ir, src(self.file, s.pos))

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
        if not self.boolean(ti, s.cond):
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
        return emit.require(cond, src(self.file, s.pos), self.text_of(s.cond.pos))

    def cond(self, e: Any) -> Any:
        r = self.condition(e)
        return r[0] if r is not None else None

    def condition(self, e: Any) -> tuple[Any, bool | None] | None:
        """A condition's IR and, where the compiler can tell, its constant truth value."""
        r = self.expr(e)
        if r is None:
            return None
        ti, ir = r
        if not self.boolean(ti, e):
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
        self.cur_target = expr_key(dump(e.target))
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
            self.pending_bounds(result, dom, key, e.pos)
            return emit.aug(tir, 1 if e.op == "+=" else -1, vir, check, src(self.file, e.pos))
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
            result = base + fac * (dom - base)
            result = result.join(base + fac * (base - base))
            self.prove(scale_change(e.mode, base, fac), key, dom, e.pos)
            step = scale_step(e.mode, base, fac, dom)
            if step is not None:
                self.large_step(step, dom, e, key)
            self.pending_bounds(result, dom, key, e.pos)
            return emit.scale(tir, e.mode, rb[1], rf[1], check, src(self.file, e.pos))
        # plain assignment
        r = self.expr(e.value)
        if r is None:
            return None
        vti, vir = r
        if not self.numeric(vti, e.value, want_int=isinstance(ti.type, IntType)):
            return None
        change: Change = Opaque(ASSIGNMENT)
        if isinstance(e.value, ast.Call) and e.value.name == "clamp" and len(e.value.args) == 3:
            inner, lo_e, hi_e = e.value.args
            lo_i, hi_i = self.quiet_interval(lo_e), self.quiet_interval(hi_e)
            shift = self.shift_of(inner, e.target)
            if shift is not None and lo_i is not None and hi_i is not None:
                change = clamp_change(shift, lo_i, hi_i, dom)
                self.large_step(clamp_step(shift, lo_i, hi_i, dom), dom, e, key)
        self.prove(change, key, dom, e.pos)
        self.pending_bounds(vti.interval, dom, key, e.pos)
        return emit.assign(tir, vir, check, src(self.file, e.pos))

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
            self.filter_reads[expr_key(filt)] = where_reads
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
        return emit.for_loop(e.var, e.index_var, coll_ir, where_ir, body, scalar,
                             src(self.file, e.pos))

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
        if not self.writable(coll_key, e.pos):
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
        return emit.remove(e.name, sym.coll_ir, src(self.file, e.pos))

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
        if not self.writable(ti.key, e.coll.pos):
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
                    self.pending_field_bound(vti.interval, dom, f"{ti.key}[*].{f.name}", f,
                                             field_reads)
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
        return emit.add(coll_ir, fields_ir, checks, ti.type.max_size, e.bind,
                        src(self.file, e.pos))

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
        return TI(num_type(iv), iv), emit.const(e.value)

    def x_bool(self, e: ast.BoolLit) -> tuple[TI, Any]:
        return TI(BoolType(), truth=e.value), emit.const(e.value)

    def x_path(self, p: ast.Path) -> tuple[TI, Any] | None:
        return self.path(p)

    def x_call(self, c: ast.Call) -> tuple[TI, Any] | None:
        args = [self.expr(a) for a in c.args]
        if any(a is None for a in args):
            return None
        checked: list[tuple[TI, Any]] = args  # type: ignore[assignment]
        if c.name in BUILTINS:
            return self.builtin(c, checked)
        sig = self.helper_signature(c, checked)
        if sig is None:
            return None
        for collector in self.reads:
            collector.add("*")  # a helper sees the whole view
        ret = sig.returns
        return TI(ret, scalar_interval(ret)), emit.helper(
            c.name, [ir for _, ir in checked], [leaf_check(p.type) for p in sig.params],
            leaf_check(ret))

    def builtin(self, c: ast.Call, args: list[tuple[TI, Any]]) -> tuple[TI, Any] | None:
        if not self.builtin_args(c, args):
            return None
        out = emit.builtin(c.name, [ir for _, ir in args])
        if c.name == "len":
            iv = len_interval(args[0][0].type)
            if iv is None:
                self.err("RLX203", "`len` needs a set or list", c.args[0].pos)
                return None
            return TI(num_type(iv), iv), out
        iv = builtin_interval(c.name, [ti.interval for ti, _ in args])  # type: ignore[misc]
        return TI(num_type(iv), iv), out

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
            return TI(BoolType(), truth=None if inner is None else not inner), emit.not_(ir)
        r = self.expr(u.operand)
        if r is None:
            return None
        ti, ir = r
        if not self.numeric(ti, u.operand):
            return None
        iv = -ti.interval
        return TI(num_type(iv), iv, mono=flip(ti.mono)), emit.neg(ir)

    def x_binary(self, b: ast.Binary) -> tuple[TI, Any] | None:
        if b.op in ("and", "or"):
            saved = self.guard_mode
            if b.op == "or":
                self.guard_mode = 0
            n_facts, n_conj = len(self.info.expr_facts), len(self.conjunct_log)
            try:
                ra = self.condition(b.left)
                if b.op == "and" and self.guard_mode > 0 and not self.guard_stack:
                    self.push_conjuncts(n_facts)
                rb = self.condition(b.right)
            finally:
                self.guard_mode = saved
                self.pop_conjuncts(n_conj)
            if ra is None or rb is None:
                return None
            (la, ta), (lb, tb) = ra, rb
            if b.op == "and":
                truth = False if False in (ta, tb) else True if ta is tb is True else None
            else:
                truth = True if True in (ta, tb) else False if ta is tb is False else None
            return TI(BoolType(), truth=truth), emit.logic(b.op, la, lb)
        ra, rb = self.expr(b.left), self.expr(b.right)
        if ra is None or rb is None:
            return None
        (ta, ia), (tb, ib) = ra, rb
        if not (self.numeric(ta, b.left) and self.numeric(tb, b.right)):
            return None
        out = arith(b.op, ta.interval, tb.interval, ta.mono, tb.mono)  # type: ignore[arg-type]
        if out is None:
            self.err("RLX305", f"the divisor ranges over {tb.interval.text()}, "  # type: ignore[union-attr]
                     "which contains 0", b.right.pos)
            return None
        iv, mono = out
        return TI(num_type(iv), iv, mono=mono), emit.arith(b.op, ia, ib)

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
            truth = decided(c, ta.interval, tb.interval)
            if self.guard_mode > 0:
                self.record_facts(c, ta, tb, frozenset(reads_a), frozenset(reads_b))
        return TI(BoolType(), truth=truth), emit.compare(c.op, ia, ib)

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
            self.filter_reads.setdefault(expr_key(filt), where_reads)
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
        return TI(BoolType(), truth=truth), emit.quant(q.quantifier, q.var, q.index_var,
                                                       coll_ir, where_ir, body_ir)


def _effect_exprs(e: Any) -> list[Any]:
    if isinstance(e, ast.AugEffect | ast.AssignEffect):
        return [e.value]
    if isinstance(e, ast.ScaleEffect):
        return [e.base, e.factor]
    return []
