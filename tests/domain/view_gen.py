"""Hypothesis generators of state schemas, views, breaking mutations and valid edits.

A schema here is any mix the schema language allows, except sets inside set elements:
int/float/bool leaves (some read-only), records, fixed-length lists, and sets of records
with no identity, a ``_slot`` bookkeeping identity or an int field as identity. For a
schema, `views` draws views it admits; `mutations` draws one change that breaks exactly
one rule and says at which path the rejection must point; `edits` draws a valid edit
(only writable things change).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any

from hypothesis import strategies as st

from pifuzz_dsl.domain.validation import format_path
from pifuzz_dsl.schema import (
    BoolType,
    FieldType,
    FloatType,
    IntType,
    ListType,
    RecordType,
    SetType,
    StateSchema,
)

NAMES = ("a", "b", "c", "d", "e")
READONLY = st.sampled_from([False, False, False, True])


@st.composite
def scalar_types(draw: st.DrawFn) -> FieldType:
    kind = draw(st.sampled_from(["int", "float", "bool"]))
    ro = draw(READONLY)
    if kind == "bool":
        return BoolType(readonly=ro)
    if kind == "int":
        lo = draw(st.integers(-5, 5))
        return IntType(lo=lo, hi=lo + draw(st.integers(0, 6)), readonly=ro)
    lo = draw(st.floats(-10.0, 10.0, allow_nan=False))
    return FloatType(lo=lo, hi=lo + draw(st.floats(0.0, 20.0)), readonly=ro)


@st.composite
def record_types(draw: st.DrawFn, depth: int, in_set: bool) -> RecordType:
    names = draw(st.lists(st.sampled_from(NAMES), min_size=1, max_size=3, unique=True))
    fields = {n: draw(field_types(depth - 1, in_set)) for n in names}
    return RecordType(fields=fields, readonly=draw(READONLY))


@st.composite
def set_types(draw: st.DrawFn, depth: int) -> SetType:
    element = draw(record_types(max(depth, 1), True))
    ints = [n for n, f in element.fields.items() if isinstance(f, IntType)]
    identity = draw(st.sampled_from([None, "_slot", *ints]))
    return SetType(element=element, max_size=draw(st.integers(1, 4)), identity=identity,
                   readonly=draw(st.sampled_from([False, False, False, True])))


def field_types(depth: int, in_set: bool = False) -> st.SearchStrategy[FieldType]:
    if depth <= 0:
        return scalar_types()
    options = [scalar_types(), record_types(depth, in_set),
               st.builds(lambda e, n, ro: ListType(element=e, length=n, readonly=ro),
                         field_types(depth - 1, in_set), st.integers(1, 3), READONLY)]
    if not in_set:
        options.append(set_types(depth))
    return st.one_of(*options)


@st.composite
def schemas(draw: st.DrawFn) -> StateSchema:
    names = draw(st.lists(st.sampled_from(NAMES), min_size=1, max_size=4, unique=True))
    return StateSchema(domain="gen", variables={n: draw(field_types(2)) for n in names})


def values(t: FieldType) -> st.SearchStrategy[Any]:
    """Values ``t`` admits (no identities: `views` adds them)."""
    if isinstance(t, BoolType):
        return st.booleans()
    if isinstance(t, IntType):
        return st.integers(t.lo, t.hi)
    if isinstance(t, FloatType):
        return st.floats(t.lo, t.hi, allow_nan=False)
    if isinstance(t, RecordType):
        return st.fixed_dictionaries({k: values(f) for k, f in t.fields.items()})
    if isinstance(t, ListType):
        return st.lists(values(t.element), min_size=t.length, max_size=t.length)
    assert isinstance(t, SetType)
    return _set_values(t)


@st.composite
def _set_values(draw: st.DrawFn, t: SetType) -> list[Any]:
    key = t.identity
    size = t.max_size
    if key is not None and not key.startswith("_"):
        ident = t.element.fields[key]
        assert isinstance(ident, IntType)
        size = min(size, ident.hi - ident.lo + 1)
        ids = draw(st.lists(st.integers(ident.lo, ident.hi), max_size=size, unique=True))
        elements = [draw(values(t.element)) for _ in ids]
        for e, i in zip(elements, ids, strict=True):
            e[key] = i
        return elements
    elements = draw(st.lists(values(t.element), max_size=size))
    if key is not None:
        for i, e in enumerate(elements):
            e[key] = i
    return elements


def views(schema: StateSchema) -> st.SearchStrategy[dict[str, Any]]:
    return st.fixed_dictionaries({k: values(t) for k, t in schema.variables.items()})


# -- sites: every place of a view with its type, path and read-only status -------------
@dataclass(frozen=True)
class Site:
    steps: tuple[str | int, ...]
    type: FieldType
    readonly: bool
    set_steps: tuple[str | int, ...] | None
    """The innermost set this site lies in (None: outside sets)."""
    set_type: SetType | None


def sites(view: Any, schema: StateSchema) -> list[Site]:
    out: list[Site] = []

    def walk(x: Any, t: FieldType, steps: tuple[str | int, ...], ro: bool,
             in_set: tuple[tuple[str | int, ...], SetType] | None) -> None:
        ro = ro or t.readonly
        s_steps, s_type = in_set if in_set else (None, None)
        out.append(Site(steps, t, ro, s_steps, s_type))
        if isinstance(t, RecordType):
            for k, f in t.fields.items():
                walk(x[k], f, (*steps, k), ro, in_set)
        elif isinstance(t, ListType):
            for i, e in enumerate(x):
                walk(e, t.element, (*steps, i), ro, in_set)
        elif isinstance(t, SetType):
            for i, e in enumerate(x):
                walk(e, t.element, (*steps, i), ro, (steps, t))

    for name, t in schema.variables.items():
        walk(view[name], t, (name,), False, None)
    return out


def get(view: Any, steps: tuple[str | int, ...]) -> Any:
    for s in steps:
        view = view[s]
    return view


def put(view: Any, steps: tuple[str | int, ...], value: Any) -> None:
    get(view, steps[:-1])[steps[-1]] = value


@dataclass(frozen=True)
class Mutation:
    view: dict[str, Any]
    path: str
    """Where the rejection must point."""
    rule: str


def _other(t: FieldType, x: Any) -> st.SearchStrategy[Any] | None:
    """Another valid value than ``x`` for a scalar ``t`` (None: there is none)."""
    if isinstance(t, BoolType):
        return st.just(not x)
    if isinstance(t, IntType):
        return None if t.lo == t.hi else st.integers(t.lo, t.hi).filter(lambda v: v != x)
    if isinstance(t, FloatType):
        if not t.hi > t.lo:
            return None
        return st.floats(t.lo, t.hi, allow_nan=False).filter(lambda v: v != x)
    return None


def _breakers(t: FieldType) -> list[tuple[str, Any]]:
    """(rule, bad value) for a scalar leaf."""
    if isinstance(t, BoolType):
        return [("type", 1), ("type", 0.0), ("type", "yes"), ("type", None)]
    if isinstance(t, IntType):
        return [("bound", t.hi + 1), ("bound", t.lo - 1), ("type", True), ("type", 1.5),
                ("type", float(t.lo)), ("type", "3")]
    assert isinstance(t, FloatType)
    out = [("finite", math.nan), ("finite", math.inf), ("type", False), ("type", "1.0")]
    if math.isfinite(t.hi + 1.0):
        out.append(("bound", t.hi + max(1.0, abs(t.hi))))
    return out


@st.composite
def mutations(draw: st.DrawFn, schema: StateSchema, view: dict[str, Any]) -> Mutation:
    """One change of ``view`` that breaks exactly one rule, and where it must be caught."""
    options: list[tuple[str, Site]] = []
    for site in sites(view, schema):
        t = site.type
        if isinstance(t, (BoolType, IntType, FloatType)):
            options.append(("leaf", site))
            if site.readonly and _other(t, get(view, site.steps)) is not None:
                identity = site.set_type.identity if site.set_type else None
                is_identity = identity is not None and site.steps[-1] == identity
                enforced = site.set_type is None or identity is not None or (
                    site.set_type is not None and _set_readonly(schema, site.set_steps))
                if enforced and not is_identity:
                    options.append(("readonly", site))
        elif isinstance(t, RecordType):
            options += [("missing", site), ("unknown", site)]
        elif isinstance(t, ListType):
            options.append(("length", site))
        elif isinstance(t, SetType):
            options.append(("capacity", site))
            elements = get(view, site.steps)
            if t.identity is not None and len(elements) >= 2:
                options.append(("duplicate", site))
            if t.identity == "_slot" and elements:
                options.append(("forged", site))
    kind, site = draw(st.sampled_from(options))
    out = copy.deepcopy(view)
    path = format_path(site.steps)
    t = site.type
    if kind == "leaf":
        rule, bad = draw(st.sampled_from(_breakers(t)))
        put(out, site.steps, bad)
        return Mutation(out, path, rule)
    if kind == "readonly":
        put(out, site.steps, draw(_other(t, get(view, site.steps))))  # type: ignore[arg-type]
        if site.set_type is not None and site.set_type.identity is None:
            path = format_path(site.set_steps or ())
        return Mutation(out, path, "readonly")
    if kind == "missing":
        assert isinstance(t, RecordType)
        name = draw(st.sampled_from(sorted(t.fields)))
        del get(out, site.steps)[name]
        return Mutation(out, format_path((*site.steps, name)), "missing")
    if kind == "unknown":
        get(out, site.steps)["zz"] = 0
        return Mutation(out, format_path((*site.steps, "zz")), "unknown")
    if kind == "length":
        assert isinstance(t, ListType)
        items = get(out, site.steps)
        if draw(st.booleans()) or len(items) == 1:
            items.append(copy.deepcopy(items[0]))
        else:
            items.pop()
        return Mutation(out, path, "length")
    if kind == "capacity":
        assert isinstance(t, SetType)
        items = get(out, site.steps)
        filler = draw(values(t.element))
        while len(items) <= t.max_size:
            items.append(copy.deepcopy(filler))
        return Mutation(out, path, "capacity")
    items = get(out, site.steps)
    assert isinstance(t, SetType) and t.identity is not None
    if kind == "duplicate":
        i, j = sorted(draw(st.lists(st.integers(0, len(items) - 1), min_size=2, max_size=2,
                                    unique=True)))
        items[j][t.identity] = items[i][t.identity]
        return Mutation(out, format_path((*site.steps, j, t.identity)), "identity")
    i = draw(st.integers(0, len(items) - 1))
    items[i]["_slot"] = 1000 + i
    return Mutation(out, format_path((*site.steps, i, "_slot")), "identity")


def _set_readonly(schema: StateSchema, steps: tuple[str | int, ...] | None) -> bool:
    """Is the set at ``steps`` under a read-only mark (its own or an ancestor's)?"""
    assert steps is not None
    t: Any = schema.variables[str(steps[0])]
    ro = t.readonly
    for s in steps[1:]:
        t = t.fields[s] if isinstance(t, RecordType) else t.element
        ro = ro or t.readonly
    return bool(ro)


@st.composite
def edits(draw: st.DrawFn, schema: StateSchema, view: dict[str, Any]) -> dict[str, Any]:
    """A view that differs from ``view`` only where a diff may change it: writable leaves,
    and writable sets' elements (removed, added, edited in place)."""
    out = copy.deepcopy(view)

    def edit(x: Any, t: FieldType, steps: tuple[str | int, ...], ro: bool) -> None:
        ro = ro or t.readonly
        if ro:
            return
        if isinstance(t, RecordType):
            for k, f in t.fields.items():
                edit(x[k], f, (*steps, k), ro)
        elif isinstance(t, ListType):
            for i, e in enumerate(x):
                edit(e, t.element, (*steps, i), ro)
        elif isinstance(t, SetType):
            edit_set(x, t, steps)
        else:
            other = _other(t, x)
            if other is not None and draw(st.booleans()):
                put(out, steps, draw(other))

    def edit_set(items: list[Any], t: SetType, steps: tuple[str | int, ...]) -> None:
        key = t.identity
        items = list(items)
        kept = [e for e in items if draw(st.booleans()) or len(items) < 2]
        put(out, steps, kept)
        # an element kept by identity keeps its read-only fields; without an identity an
        # edited element is a removed one and an added one, which may differ anywhere
        element_ro = key is not None and t.element.readonly
        for i, e in enumerate(kept):
            for k, f in t.element.fields.items():
                if k != key:
                    edit(e[k], f, (*steps, i, k), element_ro)
        while len(kept) < t.max_size and draw(st.booleans()):
            new = draw(values(t.element))
            if key is not None and not key.startswith("_"):
                ident = t.element.fields[key]
                assert isinstance(ident, IntType)
                # a removed element's id still names it: a new element takes a fresh one
                used = {e[key] for e in items} | {e[key] for e in kept}
                free = [v for v in range(ident.lo, ident.hi + 1) if v not in used]
                if not free:
                    break
                new[key] = draw(st.sampled_from(free))
            kept.append(new)

    for name, t in schema.variables.items():
        edit(out[name], t, (name,), False)
    return out


def normalised(view: Any, schema: StateSchema) -> Any:
    """``view`` with every set's elements in a fixed order (sets have none)."""
    import json

    def norm(x: Any, t: FieldType) -> Any:
        if isinstance(t, RecordType):
            return {k: (norm(v, t.fields[k]) if k in t.fields else v) for k, v in x.items()}
        if isinstance(t, ListType):
            return [norm(e, t.element) for e in x]
        if isinstance(t, SetType):
            return sorted((norm(e, t.element) for e in x),
                          key=lambda e: json.dumps(e, sort_keys=True))
        return x

    return {k: norm(v, schema.variables[k]) for k, v in view.items()}
