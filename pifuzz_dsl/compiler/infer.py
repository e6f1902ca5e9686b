"""Interval and fact inference: what values an expression can take, and what guards prove.

Two halves. The pure half computes, from its operands' intervals, the interval of an
arithmetic expression, a built-in call or a negation, the state keys it is monotone in,
and whether a comparison is decided on every state (by intervals, or because both sides
are the same linear form up to a constant). The stateful half (``InferRules``, mixed
into the checker's walk) records the facts a ``require`` establishes, narrows an
expression evaluated again after a guard bounded it, and at the end of an operation
proves that every effect stays in its declared domain (RLX302) and every added field in
its own (RLX304), or reports why not.
"""

from __future__ import annotations

import math
from typing import Any

from pifuzz_dsl.compiler.intervals import Interval, iclamp, imax, imin
from pifuzz_dsl.compiler.opinfo import (
    TI,
    ExprFact,
    Fact,
    OpInfo,
    Reporter,
    affects,
    dump,
    expr_key,
    tighter,
)
from pifuzz_dsl.language import ast
from pifuzz_dsl.schema import FieldType, FloatType, IntType, ListType, SetType

Mono = dict[str, tuple[int, bool, Any]]


# ---- the pure half ---------------------------------------------------------------------
def scalar_interval(t: FieldType) -> Interval | None:
    """The values a declared scalar type admits (None for bool and collections)."""
    if isinstance(t, IntType):
        return Interval(t.lo, t.hi, True)  # ints stay exact, as at run time
    if isinstance(t, FloatType):
        return Interval(float(t.lo), float(t.hi), False)
    return None


def num_type(iv: Interval) -> FieldType:
    """The numeric type of a computed value: int when the interval is exact."""
    if iv.is_int:
        return IntType(lo=int(iv.lo), hi=int(iv.hi))
    return FloatType(lo=float(iv.lo), hi=float(iv.hi))


def flip(mono: Mono) -> Mono:
    """Monotonicity of ``-e`` given that of ``e``."""
    return {k: (-s, p, f) for k, (s, p, f) in mono.items()}


def arith(op: str, a: Interval, c: Interval, mono_a: Mono, mono_c: Mono
          ) -> tuple[Interval, Mono] | None:
    """``a op c`` for ``+ - * /`` and what it stays monotone in; None when ``/`` has a
    divisor that can be 0 (RLX305, which the caller reports)."""
    mono: Mono = {}
    if op == "+":
        iv = a + c
        mono = {**mono_a, **mono_c}
    elif op == "-":
        iv = a - c
        mono = {**mono_a, **flip(mono_c)}
    elif op == "*":
        iv = a * c
        if c.is_point and c.lo > 0:
            mono = dict(mono_a)
        elif a.is_point and a.lo > 0:
            mono = dict(mono_c)
    else:
        if c.contains_zero():
            return None
        iv = a.div(c)
        if c.is_point and c.lo > 0:
            mono = dict(mono_a)
    return iv, mono


def len_interval(t: FieldType) -> Interval | None:
    """``len`` of a list (its fixed length) or a set (0 up to its maximum size)."""
    if isinstance(t, ListType):
        return Interval.point(t.length, True)
    if isinstance(t, SetType):
        return Interval(0, t.max_size, True)
    return None


def builtin_interval(name: str, ivs: list[Interval]) -> Interval:
    """``abs``, ``min``, ``max`` or ``clamp`` of numeric arguments."""
    if name == "abs":
        return ivs[0].abs()
    if name == "min":
        return imin(ivs[0], ivs[1])
    if name == "max":
        return imax(ivs[0], ivs[1])
    return iclamp(ivs[0], ivs[1], ivs[2])


def decided(c: ast.Compare, a: Interval, b: Interval) -> bool | None:
    """The comparison's value when the intervals, or its linear form, fix it."""
    diff = linear_difference(c.left, c.right)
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


def linear(e: Any) -> tuple[dict[str, float], float] | None:
    """``e`` as a sum of coefficient * term plus a constant, where it is one."""
    if isinstance(e, ast.Num):
        return {}, float(e.value)
    if isinstance(e, ast.Path):
        return {expr_key(dump(e)): 1.0}, 0.0
    if isinstance(e, ast.Unary) and e.op == "-":
        inner = linear(e.operand)
        if inner is None:
            return None
        return {k: -v for k, v in inner[0].items()}, -inner[1]
    if isinstance(e, ast.Binary) and e.op in ("+", "-", "*"):
        left, right = linear(e.left), linear(e.right)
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


def linear_difference(left: Any, right: Any) -> float | None:
    """``right - left`` when every term cancels and only a constant is left."""
    if not isinstance(left, (ast.Path, ast.Binary, ast.Unary)) and not isinstance(
            right, (ast.Path, ast.Binary, ast.Unary)):
        return None
    a, b = linear(left), linear(right)
    if a is None or b is None or not (a[0] or b[0]):
        return None
    terms = dict(b[0])
    for t, v in a[0].items():
        terms[t] = terms.get(t, 0.0) - v
    if any(v != 0 for v in terms.values()):
        return None
    diff = b[1] - a[1]
    return diff if math.isfinite(diff) else None


# ---- the stateful half -----------------------------------------------------------------
class InferRules(Reporter):
    """Facts of guards and the bounds they prove, over the walk's shared state.

    Mixed into ``checker.OpChecker``; the attributes below are set up there."""

    info: OpInfo
    seq: int
    guard_seq: int
    guard_pos: ast.Pos | None
    guard_stack: list[tuple[bool, Any]]
    writes: list[tuple[int, str]]
    filter_reads: dict[str, frozenset[str]]
    facts_by_expr: dict[str, dict[tuple[str, int], ExprFact]]
    conjuncts: dict[tuple[str, str], list[ExprFact]]
    conjunct_log: list[tuple[str, str]]
    cur_filter: Any
    cur_target: str
    _bounds: list[tuple[Interval, Interval, str, ast.Pos | None, int, Any, str]]
    _add_bounds: list[tuple[Interval, Interval, str, ast.FieldInit, int, frozenset[str]]]

    def pending_bounds(self, result: Interval | None, dom: Interval, key: str,
                       pos: ast.Pos | None) -> None:
        """An effect's result, to be checked against its domain once every guard of the
        operation is known (a guard after the effect may bound it)."""
        if result is None:
            return
        self._bounds.append((result, dom, key, pos, self.seq, self.cur_filter,
                             self.cur_target))

    def pending_field_bound(self, iv: Interval, dom: Interval, key: str,
                            f: ast.FieldInit, reads: frozenset[str]) -> None:
        """An added element's field value that may leave the field's domain (RLX304)."""
        self._add_bounds.append((iv, dom, key, f, self.seq, reads))

    def push_conjuncts(self, n_facts: int) -> None:
        """`a and b` evaluates b only where a holds: a's bounds (the expression facts
        from ``n_facts`` on) apply inside b, the tightest per expression and side."""
        for ef in self.info.expr_facts[n_facts:]:
            stack = self.conjuncts.setdefault((ef.dump, ef.side), [])
            top = stack[-1] if stack else None
            is_tighter = top is not None and tighter(top.bound, ef.bound, ef.side)
            stack.append(top if is_tighter else ef)  # type: ignore[arg-type]
            self.conjunct_log.append((ef.dump, ef.side))

    def pop_conjuncts(self, n_conj: int) -> None:
        """Leave an `and`: its left side's bounds no longer apply."""
        while len(self.conjunct_log) > n_conj:
            self.conjuncts[self.conjunct_log.pop()].pop()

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
            want = expr_key(dump(f.value))
            for side, out in (("lo", iv.lo < dom.lo), ("hi", iv.hi > dom.hi)):
                if not out:
                    continue
                bound = dom.lo if side == "lo" else dom.hi
                covered = any(self._covers(x, key, side, bound, seq, None) for x in facts)
                covered = covered or any(
                    ef.dump == want and ef.side == side and tighter(ef.bound, bound, side)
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
        if f.bound is None or not tighter(f.bound, bound, side):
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
        reads = self.filter_reads.get(expr_key(filt))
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
        want = expr_key(dump(e))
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

    def record_facts(self, c: ast.Compare, ta: TI, tb: TI, reads_a: frozenset[str],
                     reads_b: frozenset[str]) -> None:
        """The facts a comparison inside a ``require`` establishes: per side, a bound on
        the expression (``ExprFact``, at the top level only) and on every state key the
        side is monotone in (``Fact``), with what limits where it holds."""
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
                    fact = ExprFact(expr_key(dump(expr)), s, bound, self.guard_seq, reads)
                    self.info.expr_facts.append(fact)
                    same = self.facts_by_expr.setdefault(fact.dump, {})
                    old = same.get((s, fact.seq))
                    if old is None or not tighter(old.bound, bound, s):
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
                        path=expr_key(dump(expr)) if indexed else None,
                        fixed_index=indexed and all(r == key or r.startswith("param:")
                                                    for r in reads)))
