"""IR emission: one constructor per IR node, the only place that spells the IR's JSON.

The checker's walk calls these once it has checked a node; the runtime
(``runtime.load_ir``) reads exactly these shapes. Keeping every ``"k"`` and key name
here means a change of the IR format is a change of this module (and of ``IR_VERSION``),
never a stray dict in the middle of a type or proof rule. Constructors take IR children
already built and return plain JSON values; they check nothing.
"""

from __future__ import annotations

from typing import Any

from pifuzz_dsl.language import ast
from pifuzz_dsl.schema import FieldType, FloatType, IntType

IR = dict[str, Any]

EXPR_KINDS = frozenset({"const", "local", "state", "field", "index", "loopvar", "helper",
                        "builtin", "neg", "not", "and", "or", "bin", "cmp", "quant"})
"""Every ``"k"`` an expression node can have (``loopvar`` only as an effect's target)."""
STMT_KINDS = frozenset({"param", "pick", "require", "aug", "scale", "assign", "for",
                        "remove", "add"})
"""Every ``"k"`` a statement or effect node can have."""


def src(file: str, pos: ast.Pos | None) -> str:
    """The source location an IR node carries (``file:line:column``)."""
    if pos is None:
        return f"{file}:1:1"
    return f"{file}:{pos.line}:{pos.column}"


def leaf_check(t: FieldType) -> dict[str, Any]:
    """The run-time check of a scalar value against its declared type and bounds."""
    if isinstance(t, IntType):
        return {"type": "int", "lo": t.lo, "hi": t.hi}
    if isinstance(t, FloatType):
        return {"type": "float", "lo": t.lo, "hi": t.hi}
    return {"type": "bool"}


# ---- expressions -----------------------------------------------------------------------
def const(v: Any) -> IR:
    return {"k": "const", "v": v}


def local(name: str) -> IR:
    return {"k": "local", "name": name}


def state(name: str) -> IR:
    return {"k": "state", "name": name}


def loopvar(name: str) -> IR:
    return {"k": "loopvar", "name": name}


def field_of(of: Any, name: str) -> IR:
    return {"k": "field", "of": of, "name": name}


def index_of(of: Any, at: Any) -> IR:
    return {"k": "index", "of": of, "at": at}


def helper(name: str, args: list[Any], checks: list[dict[str, Any]],
           returns: dict[str, Any]) -> IR:
    return {"k": "helper", "name": name, "args": args, "checks": checks, "returns": returns}


def builtin(name: str, args: list[Any]) -> IR:
    return {"k": "builtin", "name": name, "args": args}


def neg(a: Any) -> IR:
    return {"k": "neg", "a": a}


def not_(a: Any) -> IR:
    return {"k": "not", "a": a}


def logic(op: str, a: Any, b: Any) -> IR:
    """``and`` / ``or``."""
    return {"k": op, "a": a, "b": b}


def arith(op: str, a: Any, b: Any) -> IR:
    return {"k": "bin", "op": op, "a": a, "b": b}


def compare(op: str, a: Any, b: Any) -> IR:
    return {"k": "cmp", "op": op, "a": a, "b": b}


def quant(q: str, var: str, index: str | None, coll: Any, where: Any, body: Any) -> IR:
    return {"k": "quant", "q": q, "var": var, "index": index, "coll": coll, "where": where,
            "body": body}


# ---- statements and effects ------------------------------------------------------------
def param(name: str, dist: dict[str, Any], source: str) -> IR:
    return {"k": "param", "name": name, "dist": dist, "src": source}


def pick(name: str, coll: Any, where: Any, source: str) -> IR:
    return {"k": "pick", "name": name, "coll": coll, "where": where, "src": source}


def require(cond: Any, source: str, text: str) -> IR:
    return {"k": "require", "cond": cond, "src": source, "text": text}


def aug(target: Any, sign: int, value: Any, check: dict[str, Any], source: str) -> IR:
    return {"k": "aug", "target": target, "sign": sign, "value": value, "check": check,
            "src": source}


def scale(target: Any, mode: str, base: Any, factor: Any, check: dict[str, Any],
          source: str) -> IR:
    return {"k": "scale", "target": target, "mode": mode, "base": base, "factor": factor,
            "check": check, "src": source}


def assign(target: Any, value: Any, check: dict[str, Any], source: str) -> IR:
    return {"k": "assign", "target": target, "value": value, "check": check, "src": source}


def for_loop(var: str, index: str | None, coll: Any, where: Any, body: list[Any],
             scalar: bool, source: str) -> IR:
    return {"k": "for", "var": var, "index": index, "coll": coll, "where": where,
            "body": body, "scalar": scalar, "src": source}


def remove(name: str, coll: Any, source: str) -> IR:
    return {"k": "remove", "name": name, "coll": coll, "src": source}


def add(coll: Any, fields: dict[str, Any], checks: dict[str, Any], max_size: int,
        bind: str | None, source: str) -> IR:
    return {"k": "add", "coll": coll, "fields": fields, "checks": checks,
            "max_size": max_size, "bind": bind, "src": source}


def operation(op: ast.OpDecl, source: str, body: list[Any]) -> IR:
    """One operation of the IR's ``operators`` list."""
    return {"name": op.name, "description": op.description, "direction": op.direction,
            "unchecked": op.unchecked, "source": source, "body": body}
