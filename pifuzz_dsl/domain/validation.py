"""Is a view a state the schema admits? One walk, one exception type, one path format.

An adapter used to re-check by hand what its schema already declares (bounds, list
lengths, read-only fields); here the schema is the check. ``validate_view`` walks a view
beside its ``StateSchema`` and raises `ViewError` at the first place it breaks, with the
path of that place (``terrain[3].height``, ``cars[2].speed``) and the reason. `ViewError`
is a `CandidateRejected`, so a candidate whose view fails is counted by the engine as a
rejection, like a guard, and never becomes a state.

What is checked: every declared variable and field is present; no key is unknown except
``_`` bookkeeping keys; a ``bool`` is a ``bool`` (``True`` is not an int here, nor ``1`` a
bool); an ``int`` is an ``int``; a ``float`` is an int or a finite float; every number lies
in its declared bounds; a list has exactly its length, a set at most its ``max_size``
elements; a set's ``identity`` values are hashable scalars and unique. What is *not*
checked here, because it needs the view a candidate came from, is read-only marks: that
is `pifuzz_dsl.domain.diff`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

from pifuzz_dsl.engine.adapter import CandidateRejected
from pifuzz_dsl.schema import (
    FieldType,
    FloatType,
    IntType,
    ListType,
    RecordType,
    SetType,
    StateSchema,
)

Step = str | int
"""One step of a path: a record field's name or a list/set position."""


def format_path(steps: Iterable[Step]) -> str:
    """``("terrain", 3, "height")`` → ``terrain[3].height``: the form every message uses."""
    out = ""
    for step in steps:
        if isinstance(step, int):
            out += f"[{step}]"
        else:
            out += f".{step}" if out else step
    return out or "the view"


class ViewError(CandidateRejected, ValueError):
    """A view breaks its schema (or a diff breaks a read-only mark) at ``path``.

    ``path`` is where (``cars[2].speed``), ``problem`` what is wrong there; ``reason`` (what
    the engine counts and shows) joins the two. It is also a ``ValueError``: adapters
    that checked views by hand raised that for a malformed view (a missing variable, a
    forged or repeated ``_id``), and callers and tests written against them still catch
    it; the engine catches ``CandidateRejected`` and counts a rejection."""

    def __init__(self, path: str, problem: str) -> None:
        super().__init__(f"{path}: {problem}")
        self.path = path
        self.problem = problem


def is_bookkeeping(key: object) -> bool:
    """An adapter's own key in a record (``_slot``): allowed anywhere, never validated."""
    return isinstance(key, str) and key.startswith("_")


def _numpy_hint(x: Any) -> str:
    """A numpy scalar is the usual slip in an adapter's view: say how to fix it."""
    return " (a numpy value: convert it with int(), float() or bool())" \
        if type(x).__module__ == "numpy" else ""


def _number(x: Any, t: IntType | FloatType, steps: tuple[Step, ...]) -> None:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        kind = "an int" if isinstance(t, IntType) else "a number"
        raise ViewError(format_path(steps), f"{x!r} is not {kind}{_numpy_hint(x)}")
    if isinstance(t, IntType) and not isinstance(x, int):
        raise ViewError(format_path(steps), f"{x!r} is not an int{_numpy_hint(x)}")
    if isinstance(x, float) and not math.isfinite(x):
        raise ViewError(format_path(steps), f"{x!r} is not finite")
    if not t.lo <= x <= t.hi:
        raise ViewError(format_path(steps), f"{x!r} lies outside its bounds {t.lo}..{t.hi}")


def _record(x: Any, t: RecordType, steps: tuple[Step, ...]) -> None:
    if not isinstance(x, dict):
        raise ViewError(format_path(steps), f"expected a record, found {type(x).__name__}")
    fields = t.fields
    for name, sub in fields.items():
        if name not in x:
            raise ViewError(format_path((*steps, name)), "is missing")
        check_value(x[name], sub, (*steps, name))
    if len(x) == len(fields):  # every declared field is there: nothing else is
        return
    for key in x:
        if key not in fields and not is_bookkeeping(key):
            raise ViewError(
                format_path((*steps, str(key))),
                f"is not a field of this record (it has: {', '.join(fields) or 'none'})",
            )


def _set(x: list[Any], t: SetType, steps: tuple[Step, ...]) -> None:
    if len(x) > t.max_size:
        raise ViewError(format_path(steps), f"holds {len(x)} elements, at most {t.max_size}")
    seen: dict[Any, int] = {}
    for i, element in enumerate(x):
        check_value(element, t.element, (*steps, i))
        key = t.identity
        if key is None or key not in element:
            continue
        value = element[key]
        if isinstance(value, float) or not isinstance(value, (int, str, bool)):
            raise ViewError(
                format_path((*steps, i, key)), f"identity {value!r} is not an int or a string"
            )
        if value in seen:
            raise ViewError(
                format_path((*steps, i, key)),
                f"identity {value!r} is also the identity of element {seen[value]}",
            )
        seen[value] = i


def check_value(x: Any, t: FieldType, steps: tuple[Step, ...]) -> None:
    """Raise `ViewError` where ``x`` breaks the field type ``t`` (found at ``steps``)."""
    kind = t.kind
    if kind == "int" or kind == "float":
        # the common case in one test per value (a view is checked for every candidate);
        # anything else takes the full path, which says what is wrong
        if (type(x) is int or (kind == "float" and type(x) is float and math.isfinite(x))) \
                and t.lo <= x <= t.hi:  # type: ignore[union-attr]
            return
        _number(x, t, steps)  # type: ignore[arg-type]
    elif kind == "bool":
        if x is not True and x is not False:
            raise ViewError(format_path(steps), f"{x!r} is not a bool{_numpy_hint(x)}")
    elif isinstance(t, RecordType):
        _record(x, t, steps)
    elif isinstance(t, (ListType, SetType)):
        if not isinstance(x, list):
            raise ViewError(format_path(steps), f"expected a list, found {type(x).__name__}")
        if isinstance(t, ListType):
            if len(x) != t.length:
                raise ViewError(format_path(steps), f"has {len(x)} elements, expected {t.length}")
            for i, element in enumerate(x):
                check_value(element, t.element, (*steps, i))
        else:
            _set(x, t, steps)
    else:  # pragma: no cover - the schema's union is closed
        raise TypeError(f"unknown field type {t!r}")


def validate_view(schema: StateSchema | dict[str, FieldType], view: Any) -> None:
    """Raise `ViewError` at the first place ``view`` breaks ``schema`` (its variables)."""
    variables = schema.variables if isinstance(schema, StateSchema) else schema
    if not isinstance(view, dict):
        raise ViewError("the view", f"expected a record of variables, found {type(view).__name__}")
    for name, t in variables.items():
        if name not in view:
            raise ViewError(name, "is missing")
        check_value(view[name], t, (name,))
    for key in view:
        if key not in variables and not is_bookkeeping(key):
            raise ViewError(
                str(key), f"is not a state variable (the schema has: {', '.join(variables)})"
            )


__all__ = ["Step", "ViewError", "check_value", "format_path", "is_bookkeeping", "validate_view"]
