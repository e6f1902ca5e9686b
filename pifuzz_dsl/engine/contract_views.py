"""Views made from a state schema, for the adapter contract (`pifuzz_dsl.engine.contract`).

An adapter's ``from_view`` sees views a spec's operators produced; the contract asks that
every view the schema admits is either realised or refused with ``CandidateRejected``,
and that a view outside the schema is refused. Hand-written examples miss the corners
(an empty set, a full one, a value at its bound), so views are *generated* here from the
schema: edits of a real state's view (one value anywhere in the view, a value at its
bound, a set resized to any size from 0 to its capacity) and views drawn from the schema
as a whole; and edits that leave it (a number past its bound, a non-finite float, a set
over capacity, a change to a field the schema marks read-only).

Edits keep the ``_`` bookkeeping keys of the elements they keep (an element's identity)
and never invent them, as compiled operators do. Everything is drawn from the generator
passed in, so the same seed gives the same views.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from pifuzz_dsl.schema import (
    BoolType,
    FloatType,
    IntType,
    ListType,
    RecordType,
    SetType,
    StateSchema,
)

Path = tuple[str | int, ...]
"""Where a value sits in a view: record keys and list positions."""


@dataclass(frozen=True)
class Edit:
    """One generated view and what was done to make it (for a check's one-line reason)."""

    view: dict[str, Any]
    what: str


def show(path: Path) -> str:
    """``terrain[3].height`` for ``("terrain", 3, "height")``."""
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else part)
    return out


def _leaves(value: Any, t: Any, path: Path) -> Iterator[tuple[Path, Any]]:
    """Every scalar of ``value`` (shaped by type ``t``) with its path and type."""
    if isinstance(t, (IntType, FloatType, BoolType)):
        yield path, t
    elif isinstance(t, RecordType):
        if isinstance(value, dict):
            for name, sub in t.fields.items():
                if name in value:
                    yield from _leaves(value[name], sub, (*path, name))
    elif isinstance(t, (ListType, SetType)) and isinstance(value, list):
        for i, element in enumerate(value):
            yield from _leaves(element, t.element, (*path, i))


def leaves(view: dict[str, Any], schema: StateSchema) -> list[tuple[Path, Any]]:
    """The scalar leaves of ``view`` in schema order (``_`` keys are not leaves)."""
    out: list[tuple[Path, Any]] = []
    for name, t in schema.variables.items():
        if name in view:
            out.extend(_leaves(view[name], t, (name,)))
    return out


def sets(view: dict[str, Any], schema: StateSchema) -> list[tuple[Path, SetType]]:
    """The set-typed values of ``view`` (at any depth), with their paths."""
    found: list[tuple[Path, SetType]] = []

    def walk(value: Any, t: Any, path: Path) -> None:
        if isinstance(t, SetType) and isinstance(value, list):
            found.append((path, t))
            for i, element in enumerate(value):
                walk(element, t.element, (*path, i))
        elif isinstance(t, ListType) and isinstance(value, list):
            for i, element in enumerate(value):
                walk(element, t.element, (*path, i))
        elif isinstance(t, RecordType) and isinstance(value, dict):
            for name, sub in t.fields.items():
                if name in value:
                    walk(value[name], sub, (*path, name))

    for name, t in schema.variables.items():
        if name in view:
            walk(view[name], t, (name,))
    return found


def get(view: Any, path: Path) -> Any:
    for part in path:
        view = view[part]
    return view


def put(view: Any, path: Path, value: Any) -> None:
    for part in path[:-1]:
        view = view[part]
    view[path[-1]] = value


def is_readonly(t: Any) -> bool:
    """The schema's read-only mark (absent from schemas older than the mark)."""
    return bool(getattr(t, "readonly", False))


def readonly_paths(view: dict[str, Any], schema: StateSchema) -> list[Path]:
    """Leaves that are read-only themselves or lie inside a read-only record or list."""
    out: list[Path] = []

    def walk(value: Any, t: Any, path: Path, inherited: bool) -> None:
        marked = inherited or is_readonly(t)
        if isinstance(t, (IntType, FloatType, BoolType)):
            if marked:
                out.append(path)
        elif isinstance(t, RecordType) and isinstance(value, dict):
            for name, sub in t.fields.items():
                if name in value:
                    walk(value[name], sub, (*path, name), marked)
        elif isinstance(t, (ListType, SetType)) and isinstance(value, list):
            for i, element in enumerate(value):
                walk(element, t.element, (*path, i), marked)

    for name, t in schema.variables.items():
        if name in view:
            walk(view[name], t, (name,), False)
    return out


# -- values ------------------------------------------------------------------------------


def random_value(t: Any, rng: np.random.Generator) -> Any:
    """A value of scalar type ``t`` drawn uniformly within its bounds."""
    if isinstance(t, BoolType):
        return bool(rng.integers(2))
    if isinstance(t, IntType):
        return int(rng.integers(t.lo, t.hi + 1))
    return float(rng.uniform(t.lo, t.hi))


def boundary_value(t: Any, current: Any, rng: np.random.Generator) -> Any:
    """One of ``t``'s bounds (for a bool: the other value)."""
    if isinstance(t, BoolType):
        return not bool(current)
    lo, hi = t.lo, t.hi
    value = lo if rng.random() < 0.5 else hi
    return int(value) if isinstance(t, IntType) else float(value)


def outside_values(t: Any) -> list[tuple[Any, str]]:
    """Values that leave ``t``'s domain, each with a few words saying how."""
    if isinstance(t, BoolType):
        return []
    if isinstance(t, IntType):
        return [(t.lo - 1, f"below {t.lo}"), (t.hi + 1, f"above {t.hi}")]
    span = float(t.hi) - float(t.lo)
    step = max(abs(span) * 0.25, 1e-3)
    below, above = float(t.lo) - step, float(t.hi) + step
    if not below < t.lo:
        below = math.nextafter(float(t.lo), -math.inf)
    if not above > t.hi:
        above = math.nextafter(float(t.hi), math.inf)
    return [
        (below, f"below {t.lo:g}"),
        (above, f"above {t.hi:g}"),
        (math.nan, "not a number"),
        (math.inf, "infinite"),
    ]


def random_of(t: Any, rng: np.random.Generator) -> Any:
    """A whole value of any type ``t`` drawn from the schema (sets of random size)."""
    if isinstance(t, (IntType, FloatType, BoolType)):
        return random_value(t, rng)
    if isinstance(t, RecordType):
        return {name: random_of(sub, rng) for name, sub in t.fields.items()}
    if isinstance(t, ListType):
        return [random_of(t.element, rng) for _ in range(t.length)]
    size = int(rng.integers(0, t.max_size + 1))
    return [random_of(t.element, rng) for _ in range(size)]


def _fmt(value: Any) -> str:
    return f"{value:.6g}" if isinstance(value, float) else repr(value)


# -- edits the schema admits -------------------------------------------------------------


def _writable(view: dict[str, Any], schema: StateSchema) -> list[tuple[Path, Any]]:
    ro = set(readonly_paths(view, schema))
    return [(p, t) for p, t in leaves(view, schema) if p not in ro]


def resized(view: dict[str, Any], path: Path, t: SetType, size: int,
            rng: np.random.Generator) -> Edit:
    """``view`` with the set at ``path`` holding ``size`` elements: kept ones chosen at
    random (in their order, with their ``_`` keys), new ones drawn from the schema."""
    out = copy.deepcopy(view)
    elements = get(out, path)
    if size <= len(elements):
        keep = sorted(rng.choice(len(elements), size=size, replace=False).tolist())
        new = [elements[i] for i in keep]
    else:
        new = elements + [random_of(t.element, rng) for _ in range(size - len(elements))]
    put(out, path, new)
    return Edit(out, f"{show(path)} resized from {len(elements)} to {size} elements")


def admitted_edits(view: dict[str, Any], schema: StateSchema, n: int,
                   rng: np.random.Generator) -> list[Edit]:
    """``n`` views the schema admits, made from ``view`` in turn by: one value set at
    random, one value set to a bound, a set resized (sizes 0, its capacity, then random),
    and a whole view drawn from the schema (the last keeps ``view``'s read-only values)."""
    edits: list[Edit] = []
    writable = _writable(view, schema)
    collections = [(p, t) for p, t in sets(view, schema) if not is_readonly(t)]
    sizes: dict[Path, list[int]] = {p: [0, t.max_size] for p, t in collections}
    for k in range(n):
        kind = k % 4
        if kind in (0, 1) and writable:
            path, t = writable[int(rng.integers(len(writable)))]
            out = copy.deepcopy(view)
            if kind == 0:
                value = random_value(t, rng)
                what = f"{show(path)} = {_fmt(value)} (random within its bounds)"
            else:
                value = boundary_value(t, get(view, path), rng)
                what = f"{show(path)} = {_fmt(value)} (a bound)"
            put(out, path, value)
            edits.append(Edit(out, what))
        elif kind == 2 and collections:
            path, t = collections[(k // 4) % len(collections)]
            queue = sizes[path]
            size = queue.pop(0) if queue else int(rng.integers(0, t.max_size + 1))
            edits.append(resized(view, path, t, size, rng))
        else:
            drawn = {name: random_of(t, rng) for name, t in schema.variables.items()}
            for path in readonly_paths(view, schema):
                try:
                    put(drawn, path, get(view, path))
                except (KeyError, IndexError, TypeError):
                    continue  # the drawn set is smaller: the read-only value has no place
            for name, value in view.items():
                if name not in drawn:
                    drawn[name] = copy.deepcopy(value)  # variables the schema does not declare
            edits.append(Edit(drawn, "a whole view drawn from the schema"))
    return edits


# -- edits that leave the schema ---------------------------------------------------------


def outside_edits(view: dict[str, Any], schema: StateSchema, n: int,
                  rng: np.random.Generator) -> list[Edit]:
    """Up to ``n`` views outside the schema: a number past a bound or not finite, a set
    one over its capacity, a read-only value changed (within its bounds)."""
    candidates: list[Edit] = []
    for path, t in sets(view, schema):
        if len(get(view, path)) <= t.max_size:
            candidates.append(_over_capacity(view, path, t, rng))
    all_leaves = leaves(view, schema)
    order = rng.permutation(len(all_leaves)).tolist() if all_leaves else []
    for i in order[: max(1, n)]:
        path, t = all_leaves[i]
        for value, how in outside_values(t):
            out = copy.deepcopy(view)
            put(out, path, value)
            candidates.append(Edit(out, f"{show(path)} = {_fmt(value)} ({how})"))
    for path in readonly_paths(view, schema)[:n]:
        t = _type_at(schema, path)
        current = get(view, path)
        value = boundary_value(t, current, rng) if t is not None else current
        if value == current and t is not None and not isinstance(t, BoolType):
            value = t.hi if current != t.hi else t.lo
        if value == current:
            continue
        out = copy.deepcopy(view)
        put(out, path, value)
        candidates.append(Edit(out, f"{show(path)} = {_fmt(value)} (read-only, changed)"))
    if len(candidates) <= n:
        return candidates
    # Keep every kind represented: capacity and read-only edits first, then numbers.
    head = [e for e in candidates if "capacity" in e.what or "read-only" in e.what]
    rest = [e for e in candidates if e not in head]
    picked = rng.choice(len(rest), size=max(0, n - len(head)), replace=False).tolist()
    return head[:n] + [rest[i] for i in sorted(picked)]


def _over_capacity(view: dict[str, Any], path: Path, t: SetType,
                   rng: np.random.Generator) -> Edit:
    out = copy.deepcopy(view)
    elements = get(out, path)
    extra = [random_of(t.element, rng) for _ in range(t.max_size + 1 - len(elements))]
    put(out, path, elements + extra)
    return Edit(out, f"{show(path)} holds {t.max_size + 1} elements (over its capacity "
                     f"{t.max_size})")


def _type_at(schema: StateSchema, path: Path) -> Any:
    t: Any = schema.variables.get(str(path[0]))
    for part in path[1:]:
        if isinstance(t, RecordType) and isinstance(part, str):
            t = t.fields.get(part)
        elif isinstance(t, (ListType, SetType)) and isinstance(part, int):
            t = t.element
        else:
            return None
    return t


# -- following a set's elements across steps ---------------------------------------------


def identity_key(t: SetType, elements: list[Any]) -> str | None:
    """The key that names a set's elements across views: the schema's ``identity`` mark,
    else a ``_`` bookkeeping key every element carries (``_slot``, ``_id``); None if the
    elements carry no identity."""
    marked = getattr(t, "identity", None)
    if isinstance(marked, str):
        return marked
    dicts = [e for e in elements if isinstance(e, dict)]
    if not dicts:
        return None
    common = set.intersection(*(set(e) for e in dicts))
    private = sorted(k for k in common if isinstance(k, str) and k.startswith("_"))
    return private[0] if private else None


def declared(element: Any, t: SetType) -> Any:
    """An element without its bookkeeping keys: what the schema declares of it."""
    if isinstance(element, dict):
        return {k: element[k] for k in t.element.fields if k in element}
    return element


__all__ = [
    "Edit",
    "admitted_edits",
    "declared",
    "get",
    "identity_key",
    "leaves",
    "outside_edits",
    "put",
    "readonly_paths",
    "resized",
    "sets",
    "show",
]
