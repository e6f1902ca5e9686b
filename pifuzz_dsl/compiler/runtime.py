"""Compiled operators: what the engine calls on state views.

Usage::

    from pifuzz_dsl.compiler.runtime import compile_file, load_ir, Applied, Rejected

    compiled = compile_file("specs/highway.relax")   # or load_ir("build/highway.json")
    rng = numpy.random.default_rng(0)
    for op in compiled.relaxations:                   # compiled.unrelaxations likewise
        out = op.apply(view, rng, adapter.helpers())
        if isinstance(out, Applied):
            candidate = adapter.from_view(state, out.view)   # out.params, out.picked
        else:
            stats[out.kind] += 1                      # "guard" | "not_applicable" | "bounds"

``apply`` never mutates ``view``: it works on a deep copy. Statements run in the order
written: ``param`` samples from ``rng``, ``pick`` draws uniformly among the elements that
pass its filter (none → ``not_applicable``), ``require`` checks the working copy as it is
at that point (before the effects: the original state; after them: the candidate), and
every write is checked against the variable's declared bounds (a violation → ``bounds``).
The same rng state gives the same result. Expressions are interpreted by closures built
once at load time from the IR; nothing is ``eval``-ed.
"""

from __future__ import annotations

import hashlib
import json
import math
import operator
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from pifuzz_dsl.compiler.binding import DEFAULT_ALLOWED_PREFIXES
from pifuzz_dsl.compiler.compile import (
    IR_VERSION,
    READABLE_IR_VERSIONS,
    canonical_json,
    compile_bytes,
    compile_path,
    ir_hash,
)
from pifuzz_dsl.compiler.order import OrderError, compare_views, direction_holds, set_paths
from pifuzz_dsl.compiler.settings import Settings
from pifuzz_dsl.compiler.view_check import view_violation
from pifuzz_dsl.language.diagnostics import Diagnostic

MAX_SPEC_BYTES = 4 * 1024 * 1024
"""A version 1 IR's spec file is read for re-proof only up to this size."""

View = dict[str, Any]
Helpers = dict[str, Callable[..., Any]]
_Fn = Callable[[View, dict[str, Any]], Any]


class CompileError(Exception):
    """The spec did not compile; ``diagnostics`` says why (render with
    ``pifuzz_dsl.language.diagnostics.render``)."""

    def __init__(self, diagnostics: list[Diagnostic], sources: dict[str, str] | None = None):
        self.diagnostics = diagnostics
        self.sources = sources or {}
        first = next((d for d in diagnostics if d.severity == "error"), None)
        super().__init__(f"{first.location()}: {first.code} {first.message}" if first
                         else "compilation failed")


class IRError(Exception):
    """An IR file is not one this runtime can load (version, hash, shape)."""


@dataclass(frozen=True)
class Applied:
    view: View
    params: dict[str, int | float | bool]
    picked: dict[str, int]


RejectionKind = Literal["guard", "not_applicable", "bounds", "outside_spec", "direction",
                        "error"]
"""Why a candidate was not made: a ``require`` failed (guard); nothing to pick
(not_applicable); a value left its declared domain (bounds); the input state does not fit
the spec's declared state (outside_spec); the candidate does not go the operation's
direction in the concrete ``harder when`` order (direction); evaluating the operation
raised (error). The last three mean the static proof did not cover this state: the
runtime refuses the candidate rather than let it become a false bug."""


@dataclass(frozen=True)
class Rejected:
    kind: RejectionKind
    reason: str
    guard_source: str | None = None
    params: dict[str, int | float | bool] | None = None
    """The parameters drawn before the refusal (what tells two refused draws apart)."""
    picked: dict[str, int] | None = None


class _Reject(Exception):
    def __init__(self, kind: str, reason: str, source: str | None = None) -> None:
        super().__init__(reason)
        self.kind, self.reason, self.source = kind, reason, source


# ---- expressions --------------------------------------------------------------------------

_BIN = {"+": operator.add, "-": operator.sub, "*": operator.mul}
_CMP = {"<": operator.lt, "<=": operator.le, ">": operator.gt, ">=": operator.ge,
        "==": operator.eq, "!=": operator.ne}


def _div(a: float, b: float) -> float:
    if b == 0:
        raise _Reject("bounds", "division by zero")
    return a / b


def _clamp(x: float, lo: float, hi: float) -> float:
    """``min(max(x, lo), hi)``, the rule the compiler's intervals use, also when
    ``lo > hi`` (then the result is ``hi``)."""
    return min(max(x, lo), hi)


def _expr(ir: dict[str, Any]) -> _Fn:
    k = ir["k"]
    if k == "const":
        c = ir["v"]
        return lambda v, loc: c
    if k == "state":
        name = ir["name"]
        return lambda v, loc: v[name]
    if k == "local":
        name = ir["name"]
        return lambda v, loc: loc[name]
    if k == "field":
        of, name = _expr(ir["of"]), ir["name"]
        return lambda v, loc: of(v, loc)[name]
    if k == "index":
        of, at = _expr(ir["of"]), _expr(ir["at"])

        def index(v: View, loc: dict[str, Any]) -> Any:
            seq, i = of(v, loc), int(at(v, loc))
            if not 0 <= i < len(seq):
                raise _Reject("bounds", f"index {i} outside 0..{len(seq) - 1}")
            return seq[i]

        return index
    if k == "bin":
        a, b = _expr(ir["a"]), _expr(ir["b"])
        fn = _div if ir["op"] == "/" else _BIN[ir["op"]]
        return lambda v, loc: fn(a(v, loc), b(v, loc))
    if k == "neg":
        a = _expr(ir["a"])
        return lambda v, loc: -a(v, loc)
    if k == "not":
        a = _expr(ir["a"])
        return lambda v, loc: not a(v, loc)
    if k == "and":
        a, b = _expr(ir["a"]), _expr(ir["b"])
        return lambda v, loc: bool(a(v, loc)) and bool(b(v, loc))
    if k == "or":
        a, b = _expr(ir["a"]), _expr(ir["b"])
        return lambda v, loc: bool(a(v, loc)) or bool(b(v, loc))
    if k == "cmp":
        a, b, fn = _expr(ir["a"]), _expr(ir["b"]), _CMP[ir["op"]]
        return lambda v, loc: fn(a(v, loc), b(v, loc))
    if k == "helper":
        name, args = ir["name"], [_expr(x) for x in ir["args"]]
        # the compiler proved the arguments inside the declared domains; the adapter's
        # answer is checked against its declared return type (a proof relies on it)
        arg_checks = [_checker(c, f"argument {i + 1} of {name}")
                      for i, c in enumerate(ir.get("checks", []))]
        ret_check = _checker(ir["returns"], f"{name}'s result") if "returns" in ir else None

        def helper(v: View, loc: dict[str, Any]) -> Any:
            try:
                fn = loc["@helpers"][name]
            except KeyError:
                raise IRError(f"the adapter provides no helper {name!r}") from None
            values = [f(v, loc) for f in args]
            for i, chk in enumerate(arg_checks):
                values[i] = chk(values[i])
            out = fn(v, *values)
            return ret_check(out) if ret_check is not None else out

        return helper
    if k == "builtin":
        name, args = ir["name"], [_expr(x) for x in ir["args"]]
        if name == "len":
            a = args[0]
            return lambda v, loc: len(a(v, loc))
        if name == "abs":
            a = args[0]
            return lambda v, loc: abs(a(v, loc))
        if name in ("min", "max"):
            a, b = args
            fn = min if name == "min" else max
            return lambda v, loc: fn(a(v, loc), b(v, loc))
        a, lo, hi = args
        return lambda v, loc: _clamp(a(v, loc), lo(v, loc), hi(v, loc))
    if k == "quant":
        coll, var, idx = _expr(ir["coll"]), ir["var"], ir["index"]
        where = _expr(ir["where"]) if ir["where"] is not None else None
        body = _expr(ir["body"])
        want_all = ir["q"] == "all"

        def quant(v: View, loc: dict[str, Any]) -> bool:
            for i, e in enumerate(coll(v, loc)):
                loc[var] = e
                if idx is not None:
                    loc[idx] = i
                if where is not None and not where(v, loc):
                    continue
                if bool(body(v, loc)) != want_all:
                    return not want_all
            return want_all

        return quant
    raise IRError(f"unknown expression kind {k!r}")


# ---- writes -------------------------------------------------------------------------------


def _checker(check: dict[str, Any], what: str) -> Callable[[Any], Any]:
    """A function that validates (and normalises) a value written to a declared variable."""
    if check["type"] == "bool":
        def boolean(x: Any) -> bool:
            if not isinstance(x, (bool, np.bool_)):
                raise _Reject("bounds", f"{what} = {x!r} is not a bool")
            return bool(x)

        return boolean
    lo, hi = check["lo"], check["hi"]
    is_int = check["type"] == "int"

    def ok(x: Any) -> Any:
        if is_int:
            if isinstance(x, float):
                if not x.is_integer():
                    raise _Reject("bounds", f"{what} = {x} is not an integer")
                x = int(x)
            elif not isinstance(x, int) or isinstance(x, bool):
                x = int(x)
        else:
            x = float(x)
            if not math.isfinite(x):
                raise _Reject("bounds", f"{what} = {x} is not finite")
        if x < lo or x > hi:
            raise _Reject("bounds", f"{what} = {x:g} leaves its domain [{lo:g}, {hi:g}]")
        return x

    return ok


def _target(ir: dict[str, Any]) -> tuple[_Fn, Callable[[View, dict[str, Any], Any], None]]:
    k = ir["k"]
    if k == "state":
        name = ir["name"]

        def set_state(v: View, loc: dict[str, Any], x: Any) -> None:
            v[name] = x

        return (lambda v, loc: v[name]), set_state
    if k == "loopvar":
        name = ir["name"]
        ref = "@ref:" + name

        def set_loop(v: View, loc: dict[str, Any], x: Any) -> None:
            seq, i = loc[ref]
            seq[i] = x
            loc[name] = x

        return (lambda v, loc: loc[name]), set_loop
    if k == "field":
        of, name = _expr(ir["of"]), ir["name"]

        def set_field(v: View, loc: dict[str, Any], x: Any) -> None:
            of(v, loc)[name] = x

        return (lambda v, loc: of(v, loc)[name]), set_field
    if k == "index":
        of, at = _expr(ir["of"]), _expr(ir["at"])
        get = _expr(ir)

        def set_index(v: View, loc: dict[str, Any], x: Any) -> None:
            seq, i = of(v, loc), int(at(v, loc))
            if not 0 <= i < len(seq):
                raise _Reject("bounds", f"index {i} outside 0..{len(seq) - 1}")
            seq[i] = x

        return get, set_index
    raise IRError(f"unknown target kind {k!r}")


# ---- statements ---------------------------------------------------------------------------


@dataclass
class _Run:
    rng: np.random.Generator
    params: dict[str, Any] = field(default_factory=dict)
    picked: dict[str, int] = field(default_factory=dict)
    given: tuple[dict[str, Any], dict[str, Any]] | None = None
    """Recorded parameters and picks to apply instead of drawing (``Operator.apply``)."""


def _in_domain(dist: dict[str, Any], x: Any) -> bool:
    """Is a recorded parameter value one the parameter's domain can draw?"""
    kind = dist["kind"]
    if kind == "choice":
        return any(type(x) is type(v) and x == v for v in dist["values"])
    if isinstance(x, bool) or not isinstance(x, int | float):
        return False
    if kind == "int":
        return isinstance(x, int) and int(dist["lo"]) <= x <= int(dist["hi"])
    lo, hi = float(dist["lo"]), float(dist["hi"])
    if not math.isfinite(float(x)):
        return False
    above = x > lo if dist["lo_open"] else x >= lo
    below = x < hi if dist["hi_open"] else x <= hi
    return above and below


_Stmt = Callable[[View, dict[str, Any], _Run], None]


def _sampler(dist: dict[str, Any]) -> Callable[[np.random.Generator], Any]:
    kind = dist["kind"]
    if kind == "int":
        lo, hi = int(dist["lo"]), int(dist["hi"])
        return lambda rng: int(rng.integers(lo, hi + 1))
    if kind == "choice":
        values = list(dist["values"])
        return lambda rng: values[int(rng.integers(len(values)))]
    lo, hi = float(dist["lo"]), float(dist["hi"])
    lo_open, hi_open = bool(dist["lo_open"]), bool(dist["hi_open"])
    if lo == hi:
        return lambda rng: lo

    first = math.nextafter(lo, math.inf) if lo_open else lo
    last = math.nextafter(hi, -math.inf) if hi_open else hi
    if first > last:
        def empty(rng: np.random.Generator) -> float:
            raise _Reject("bounds", f"the parameter domain holds no number ({lo}, {hi})")

        return empty
    width = hi - lo
    if not math.isfinite(width):
        def wide(rng: np.random.Generator) -> float:
            u = float(rng.random())
            return min(max(lo * (1.0 - u) + hi * u, first), last)

        return wide

    def sample(rng: np.random.Generator) -> float:
        # a rejected draw lands on an open end, which needs u within one rounding step of
        # 0 or 1; after a few, the nearest number inside is taken, so sampling always ends
        for _ in range(64):
            u = float(rng.random())  # [0, 1)
            x = hi - width * u if lo_open and not hi_open else lo + width * u
            if (lo_open and x <= lo) or (hi_open and x >= hi):
                continue
            return x
        return min(max(x, first), last)

    return sample


def _stmt(ir: dict[str, Any]) -> _Stmt:
    k, where_src = ir["k"], ir.get("src")
    if k == "param":
        name, sample = ir["name"], _sampler(ir["dist"])

        dist = ir["dist"]

        def param(v: View, loc: dict[str, Any], run: _Run) -> None:
            if run.given is not None:
                if name not in run.given[0] or not _in_domain(dist, run.given[0][name]):
                    raise _Reject("bounds", f"no recorded value of `{name}` in its domain",
                                  where_src)
                x = run.given[0][name]
            else:
                x = sample(run.rng)
            loc[name] = x
            run.params[name] = x

        return param
    if k == "pick":
        name, coll = ir["name"], _expr(ir["coll"])
        where = _expr(ir["where"]) if ir["where"] is not None else None

        def pick(v: View, loc: dict[str, Any], run: _Run) -> None:
            seq = coll(v, loc)
            if where is None:
                cands = list(range(len(seq)))
            else:
                cands = []
                for i, e in enumerate(seq):
                    loc[name] = e
                    if where(v, loc):
                        cands.append(i)
            if not cands:
                raise _Reject("not_applicable", f"no element to pick for `{name}`", where_src)
            if run.given is not None:
                i = run.given[1].get(name, -1)
                if i not in cands:
                    raise _Reject("not_applicable", f"the recorded pick of `{name}` is not "
                                  "one the `where` allows", where_src)
            else:
                i = cands[int(run.rng.integers(len(cands)))]
            loc[name] = seq[i]
            run.picked[name] = i

        return pick
    if k == "require":
        cond, text = _expr(ir["cond"]), ir["text"]

        def require(v: View, loc: dict[str, Any], run: _Run) -> None:
            if not cond(v, loc):
                raise _Reject("guard", f"guard failed: {text}", where_src)

        return require
    if k in ("aug", "assign", "scale"):
        get, put = _target(ir["target"])
        check = _checker(ir["check"], where_src or "value")
        if k == "aug":
            value, sign = _expr(ir["value"]), ir["sign"]

            def new(v: View, loc: dict[str, Any]) -> Any:
                d = value(v, loc)
                return get(v, loc) + d if sign > 0 else get(v, loc) - d
        elif k == "assign":
            new = _expr(ir["value"])
        else:
            # toward and away share the formula; the factor's domain makes the difference
            base, factor = _expr(ir["base"]), _expr(ir["factor"])

            toward = ir["mode"] == "toward"

            def new(v: View, loc: dict[str, Any]) -> Any:
                b, f, x = base(v, loc), factor(v, loc), get(v, loc)
                y = b + f * (x - b)
                # Rounding can put y one step beyond x (toward) or short of it (away); the
                # proof says "no farther from b" / "no closer", so keep what it proved.
                if toward:
                    return min(max(y, min(b, x)), max(b, x))
                return max(y, x) if x >= b else min(y, x)

        def write(v: View, loc: dict[str, Any], run: _Run) -> None:
            put(v, loc, check(new(v, loc)))

        return write
    if k == "for":
        coll, var, idx = _expr(ir["coll"]), ir["var"], ir["index"]
        where = _expr(ir["where"]) if ir["where"] is not None else None
        body = [_stmt(s) for s in ir["body"]]
        ref = "@ref:" + var

        def loop(v: View, loc: dict[str, Any], run: _Run) -> None:
            seq = coll(v, loc)
            for i in range(len(seq)):
                loc[var] = seq[i]
                loc[ref] = (seq, i)
                if idx is not None:
                    loc[idx] = i
                if where is not None and not where(v, loc):
                    continue
                for s in body:
                    s(v, loc, run)

        return loop
    if k == "remove":
        name, coll = ir["name"], _expr(ir["coll"])

        def remove(v: View, loc: dict[str, Any], run: _Run) -> None:
            seq, rec = coll(v, loc), loc[name]
            for i, e in enumerate(seq):
                if e is rec:
                    del seq[i]
                    return
            raise _Reject("not_applicable", f"`{name}` is no longer in its collection", where_src)

        return remove
    if k == "add":
        coll, bind, max_size = _expr(ir["coll"]), ir["bind"], int(ir["max_size"])
        fields = [(n, _expr(e), _checker(ir["checks"][n], f"{where_src}: field {n}"))
                  for n, e in sorted(ir["fields"].items())]

        def add(v: View, loc: dict[str, Any], run: _Run) -> None:
            seq = coll(v, loc)
            if len(seq) >= max_size:
                raise _Reject("bounds", f"the collection already holds {max_size} elements",
                              where_src)
            rec = {n: chk(fn(v, loc)) for n, fn, chk in fields}
            seq.append(rec)
            if bind:
                loc[bind] = rec

        return add
    raise IRError(f"unknown statement kind {k!r}")


_SCALARS = frozenset({int, float, bool, str, type(None)})


def _copy(x: Any) -> Any:
    """Deep copy of a view (dicts, lists, scalars; numpy arrays copied). Every candidate
    copies its state's view, so scalars are kept inline instead of costing a call each."""
    if isinstance(x, dict):
        return {k: v if type(v) in _SCALARS else _copy(v) for k, v in x.items()}
    if isinstance(x, list):
        return [v if type(v) in _SCALARS else _copy(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.copy()
    return x


@dataclass(frozen=True)
class SpecFacts:
    """What the spec declares that every application is checked against at run time:
    the state's variables (types, bounds, capacities) and the ``harder when`` entries."""

    variables: dict[str, Any]
    harder: list[dict[str, Any]]
    sets: frozenset[str] = frozenset()

    @staticmethod
    def of(ir: dict[str, Any]) -> SpecFacts:
        variables = dict(ir["variables"])
        return SpecFacts(variables, list(ir["harder"]), set_paths(variables))


class Operator:
    """One `relax` or `unrelax` operation, ready to apply.

    With ``facts`` (as every operator of a loaded spec has), ``apply`` checks concretely
    what the compiler proved: the input view fits the declared state, the candidate fits
    it too, and the candidate lies on the operation's side of the ``harder when`` order.
    The proof makes these checks redundant; they make a hole in it cost a rejected
    candidate (counted by kind) instead of a false bug report.
    """

    def __init__(self, ir: dict[str, Any], facts: SpecFacts | None = None) -> None:
        self.name: str = ir["name"]
        self.description: str = ir["description"]
        self.direction: Literal["relax", "unrelax"] = ir["direction"]
        self.source: str = ir["source"]
        self.unchecked: bool = bool(ir.get("unchecked", False))
        self.facts = facts
        self._body = [_stmt(s) for s in ir["body"]]
        self._fits: View | None = None  # the last input view found to fit the declared state

    def apply(self, view: View, rng: np.random.Generator | None,
              helpers: Helpers | None = None, *, check: bool = True,
              given: tuple[dict[str, Any], dict[str, Any]] | None = None
              ) -> Applied | Rejected:
        """``check=False`` skips the concrete checks: the differential tests use it to
        test the static proof alone. ``given`` = (params, picked) applies recorded values
        instead of drawing them (replaying a witness's chain; ``rng`` is then unused): a
        value outside its parameter's domain, or a pick the ``where`` does not allow, is a
        rejection like a failed guard."""
        facts = self.facts if check else None
        if facts is not None and view is not self._fits:
            why = view_violation(view, facts.variables)
            if why is not None:
                return Rejected("outside_spec", f"the state does not fit the spec: {why}",
                                self.source)
            self._fits = view  # a state's view is reused by every candidate drawn from it
        work = _copy(view)
        run = _Run(rng, given=given)  # type: ignore[arg-type]
        loc: dict[str, Any] = {"@helpers": helpers or {}}
        try:
            for s in self._body:
                s(work, loc, run)
        except _Reject as r:
            return Rejected(r.kind, r.reason, r.source, dict(run.params),  # type: ignore[arg-type]
                            dict(run.picked))
        except IRError:
            raise
        except (ArithmeticError, LookupError, TypeError, ValueError, RecursionError) as exc:
            return Rejected("error", f"{self.source}: {type(exc).__name__}: {exc}",
                            self.source, dict(run.params), dict(run.picked))
        if facts is not None:
            why = view_violation(work, facts.variables)
            if why is not None:
                return Rejected("bounds", f"the candidate does not fit the spec: {why}",
                                self.source, dict(run.params), dict(run.picked))
            try:
                relation = compare_views(view, work, facts.harder, sets=facts.sets)
            except OrderError as exc:
                return Rejected("error", f"{self.source}: {exc}", self.source,
                                dict(run.params), dict(run.picked))
            if not direction_holds(self.direction, relation):
                return Rejected("direction", f"the candidate is {relation} than its state "
                                f"in the `harder when` order, not what a {self.direction} "
                                "may make", self.source, dict(run.params),
                                dict(run.picked))
        return Applied(work, run.params, run.picked)

    def __repr__(self) -> str:
        return f"Operator({self.direction} {self.name} @ {self.source})"


@dataclass
class CompiledSpec:
    """A loaded IR: binding, settings and operators."""

    ir: dict[str, Any]
    domain: str
    env_id: str | None
    adapter: str | None
    adapter_kwargs: dict[str, Any]
    policy: str | None
    ir_hash: str
    spec_sha256: str
    schema_version: str
    settings: Settings
    relaxations: list[Operator]
    unrelaxations: list[Operator]

    @property
    def operators(self) -> list[Operator]:
        return [*self.relaxations, *self.unrelaxations]

    def to_json(self) -> str:
        return canonical_json(self.ir)


def load_ir(source: str | Path | dict[str, Any], verify_hash: bool = True, *,
            reprove: bool = True,
            allowed_prefixes: tuple[str, ...] = DEFAULT_ALLOWED_PREFIXES) -> CompiledSpec:
    """Load IR from a path or a dict.

    An IR is untrusted input: its hash is a checksum anyone can recompute, not a
    signature. So unless ``reprove`` is off (the compiler's own output, just made), the
    spec source it embeds is compiled again and the result must equal the IR: operators
    whose bodies were swapped, a setting edited, a bound widened, all fail the comparison,
    whatever the hash says. ``IRError`` says why."""
    if isinstance(source, dict):
        ir = source
    else:
        try:
            ir = json.loads(Path(source).read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
            raise IRError(f"{source}: cannot read IR: {exc}") from None
    if not isinstance(ir, dict):
        raise IRError("IR must be a JSON object")
    version = ir.get("ir_version")
    if type(version) is not int or version not in READABLE_IR_VERSIONS:  # not True, not 2.0
        raise IRError(f"IR version {ir.get('ir_version')!r} is not supported (this runtime "
                      f"reads versions {', '.join(map(str, READABLE_IR_VERSIONS))}); "
                      "recompile the spec")
    if verify_hash and ir.get("ir_hash") != ir_hash(ir):
        raise IRError("IR hash mismatch: the file was edited after compilation; recompile")
    missing = [k for k in _REQUIRED_IR_KEYS if k not in ir]
    if missing:
        raise IRError(f"malformed IR: no `{'`, `'.join(missing)}`")
    proven = _reprove(ir, allowed_prefixes) if reprove else ir
    try:
        facts = SpecFacts.of(proven)
        ops = [Operator(o, facts) for o in proven["operators"]]
        adapter = ir["adapter"]
        return CompiledSpec(
            ir=ir,
            domain=ir["domain"],
            env_id=ir["env_id"],
            adapter=adapter["target"],
            adapter_kwargs=dict(adapter["kwargs"]),
            policy=ir["policy"],
            ir_hash=ir["ir_hash"],
            spec_sha256=ir["spec_sha256"],
            schema_version=ir["schema_version"],
            settings=Settings(**ir["settings"]),
            relaxations=[o for o in ops if o.direction == "relax"],
            unrelaxations=[o for o in ops if o.direction == "unrelax"],
        )
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise IRError(f"malformed IR: {type(exc).__name__}: {exc}") from None


_REQUIRED_IR_KEYS = ("domain", "env_id", "adapter", "policy", "variables", "harder",
                     "settings", "operators", "spec_sha256", "schema_version", "source")

_NOT_COMPARED = ("ir_version", "ir_hash", "spec_source", "settings")
"""Settings are not part of any proof (a budget or a probability cannot make a report
false), and overriding them in the IR is how ``bench`` hands workers its sizes; they are
validated by the ``Settings`` model instead."""


def _spec_bytes(ir: dict[str, Any]) -> bytes:
    """The spec the IR claims to come from: embedded (version 2), or for a version 1 IR the
    recorded source file, if it still has the recorded sha256."""
    sha = ir.get("spec_sha256")
    embedded = ir.get("spec_source")
    if ir.get("ir_version") != 1 and not isinstance(embedded, str):
        raise IRError("malformed IR: `spec_source` must be the spec's text (IR version "
                      f"{ir.get('ir_version')} embeds it); recompile the spec")
    if isinstance(embedded, str):
        data = embedded.encode("utf-8")
        if hashlib.sha256(data).hexdigest() != sha:
            raise IRError("the IR's embedded spec source does not match its spec_sha256: "
                          "the IR was edited after compilation; recompile the spec")
        return data
    file = (ir.get("source") or {}).get("file") if isinstance(ir.get("source"), dict) else None
    if isinstance(file, str):
        try:
            path = Path(file)
            if path.is_file() and path.stat().st_size <= MAX_SPEC_BYTES:
                data = path.read_bytes()
                if hashlib.sha256(data).hexdigest() == sha:
                    return data
        except OSError:
            pass
    raise IRError(f"this IR (version {ir.get('ir_version')}) carries no spec source, and its "
                  f"spec {file!r} is not found with the recorded sha256, so its proofs cannot "
                  "be checked; recompile the spec (pifuzz compile SPEC -o IR)")


def _reprove(ir: dict[str, Any], allowed_prefixes: tuple[str, ...]) -> dict[str, Any]:
    """The IR the operators run from: ``ir`` itself, once its spec compiles to it again.

    An IR of an older version (a campaign folder written before the IR format changed)
    cannot equal what today's compiler writes for its operators, so it is checked on
    everything else, and its operators are the ones compiled again from its spec: they
    are proven by the compiler that runs them, and the stored ones are never used."""
    data = _spec_bytes(ir)
    file = ir["source"]["file"] if isinstance(ir.get("source"), dict) else "<ir>"
    result = compile_bytes(data, str(file), allowed_prefixes)
    if result.ir is None:
        first = next((d for d in result.bag.sorted() if d.severity == "error"), None)
        why = f"{first.location()}: {first.code} {first.message}" if first else "errors"
        raise IRError(f"the IR's spec does not compile ({why}); its operators are not "
                      "proven")
    fresh = result.ir
    older = ir.get("ir_version") != IR_VERSION
    skip = (*_NOT_COMPARED, "operators") if older else _NOT_COMPARED
    for key in sorted(set(fresh) | set(ir)):
        if key in skip:
            continue
        if canonical_json(fresh.get(key)) != canonical_json(ir.get(key)):
            raise IRError(f"the IR's `{key}` differs from what its spec source compiles to: "
                          "the IR was edited after compilation (or the adapter's schema "
                          "changed since); recompile the spec")
    if older:
        names = [(o.get("name"), o.get("direction")) for o in ir.get("operators", [])]
        if names != [(o["name"], o["direction"]) for o in fresh["operators"]]:
            raise IRError("the IR's operations differ from what its spec source compiles to: "
                          "the IR was edited after compilation; recompile the spec")
        return {**ir, "operators": fresh["operators"], "harder": fresh["harder"],
                "variables": fresh["variables"]}
    return ir


def compile_file(path: str | Path,
                 allowed_prefixes: tuple[str, ...] = DEFAULT_ALLOWED_PREFIXES) -> CompiledSpec:
    """Compile a .relax file; raises ``CompileError`` with the diagnostics on errors."""
    result = compile_path(path, allowed_prefixes=allowed_prefixes)
    if result.ir is None:
        raise CompileError(result.bag.sorted(), {result.file: result.text or ""})
    return load_ir(result.ir, reprove=False)


def spec_sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()
