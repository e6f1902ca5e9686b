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


@dataclass(frozen=True)
class Node:
    """One place of a view: its path and type, whether a read-only mark covers it (its
    own or a container's), and whether that mark binds: a read-only field of an element
    of a set without identity does not, since editing such an element makes it another
    element (removed, and a new one added), and a new element's fields are the view's."""

    path: Path
    type: Any
    readonly: bool
    binding: bool
    in_set: bool
    """It lies inside an element of a set."""


def nodes(view: dict[str, Any], schema: StateSchema) -> list[Node]:
    """Every place of ``view`` the schema declares, parents before children."""
    out: list[Node] = []

    def walk(value: Any, t: Any, path: Path, marked: bool, free: bool, inside: bool) -> None:
        marked = marked or is_readonly(t)
        out.append(Node(path, t, marked, marked and not free, inside))
        if isinstance(t, RecordType) and isinstance(value, dict):
            for name, sub in t.fields.items():
                if name in value:
                    walk(value[name], sub, (*path, name), marked, free, inside)
        elif isinstance(t, (ListType, SetType)) and isinstance(value, list):
            in_set = isinstance(t, SetType)
            inner_free = free or (in_set and identity_key(t, value) is None)
            for i, element in enumerate(value):
                walk(element, t.element, (*path, i), marked, inner_free, inside or in_set)

    for name, t in schema.variables.items():
        if name in view:
            walk(view[name], t, (name,), False, False, False)
    return out


def leaves(view: dict[str, Any], schema: StateSchema) -> list[tuple[Path, Any]]:
    """The scalar leaves of ``view`` in schema order (``_`` keys are not leaves)."""
    return [(n.path, n.type) for n in nodes(view, schema)
            if isinstance(n.type, (IntType, FloatType, BoolType))]


def sets(view: dict[str, Any], schema: StateSchema) -> list[tuple[Path, SetType]]:
    """The set-typed values of ``view`` (at any depth), with their paths."""
    return [(n.path, n.type) for n in nodes(view, schema) if isinstance(n.type, SetType)]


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
    """Scalar leaves whose read-only mark binds (see `Node`): changing one must be refused."""
    return [n.path for n in nodes(view, schema) if n.binding
            and isinstance(n.type, (IntType, FloatType, BoolType))]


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


def _declared_identity(t: SetType) -> str | None:
    """The set's identity when it is a declared (int) field of its elements."""
    key = getattr(t, "identity", None)
    return key if isinstance(key, str) and key in t.element.fields else None


def new_elements(t: SetType, existing: list[Any], count: int,
                 rng: np.random.Generator) -> list[Any]:
    """Up to ``count`` elements drawn from ``t``'s element type, as an operation adds
    them: no ``_`` keys, and a declared identity that no element of ``existing`` (nor
    another new one) has; fewer when the identity's range runs out."""
    out = [random_of(t.element, rng) for _ in range(count)]
    key = _declared_identity(t)
    if key is None:
        return out
    ident = t.element.fields[key]
    used = {e.get(key) for e in existing if isinstance(e, dict)}
    free = [i for i in range(int(ident.lo), int(ident.hi) + 1) if i not in used]
    picks = rng.permutation(len(free)).tolist()[:count]
    for element, i in zip(out, picks, strict=False):
        element[key] = free[i]
    return out[: len(picks)]


def random_of(t: Any, rng: np.random.Generator, like: Any = None) -> Any:
    """A whole value of any type ``t`` drawn from the schema (sets of random size, their
    elements new to ``like``, the value it replaces)."""
    if isinstance(t, (IntType, FloatType, BoolType)):
        return random_value(t, rng)
    if isinstance(t, RecordType):
        return {name: random_of(sub, rng, like.get(name) if isinstance(like, dict) else None)
                for name, sub in t.fields.items()}
    if isinstance(t, ListType):
        return [random_of(t.element, rng, like[i] if isinstance(like, list)
                          and i < len(like) else None) for i in range(t.length)]
    size = int(rng.integers(0, t.max_size + 1))
    return new_elements(t, like if isinstance(like, list) else [], size, rng)


def _fmt(value: Any) -> str:
    return f"{value:.6g}" if isinstance(value, float) else repr(value)


# -- edits the schema admits -------------------------------------------------------------


def _identity_leaves(view: dict[str, Any], schema: StateSchema) -> set[Path]:
    out: set[Path] = set()
    for path, t in sets(view, schema):
        key = _declared_identity(t)
        if key is not None:
            out.update((*path, i, key) for i in range(len(get(view, path))))
    return out


def resized(view: dict[str, Any], path: Path, t: SetType, size: int,
            rng: np.random.Generator) -> Edit:
    """``view`` with the set at ``path`` holding ``size`` elements: kept ones chosen at
    random (in their order, with their ``_`` keys), new ones drawn as `new_elements`."""
    out = copy.deepcopy(view)
    elements = get(out, path)
    if size <= len(elements):
        keep = sorted(rng.choice(len(elements), size=size, replace=False).tolist())
        new = [elements[i] for i in keep]
    else:
        new = elements + new_elements(t, elements, size - len(elements), rng)
    put(out, path, new)
    return Edit(out, f"{show(path)} resized from {len(elements)} to {len(new)} elements")


def admitted_edits(view: dict[str, Any], schema: StateSchema, n: int,
                   rng: np.random.Generator) -> list[Edit]:
    """``n`` views the schema admits, made from ``view`` in turn by: one value set at
    random, one value set to a bound, a set resized (sizes 0, its capacity, then random),
    and a whole view drawn from the schema. Nothing read-only changes (a whole view keeps
    ``view``'s read-only values; its set elements are new ones) and no element's declared
    identity is edited."""
    edits: list[Edit] = []
    everything = nodes(view, schema)
    identities = _identity_leaves(view, schema)
    writable = [(x.path, x.type) for x in everything if not x.readonly
                and x.path not in identities and isinstance(x.type, (IntType, FloatType,
                                                                    BoolType))]
    collections = [(x.path, x.type) for x in everything
                   if isinstance(x.type, SetType) and not x.readonly]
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
            edits.append(_drawn(view, schema, everything, rng))
    return edits


def _drawn(view: dict[str, Any], schema: StateSchema, everything: list[Node],
           rng: np.random.Generator) -> Edit:
    drawn = {name: random_of(t, rng, view.get(name)) for name, t in schema.variables.items()}
    copied: list[Path] = []
    for x in everything:  # parents first: copy the outermost read-only value outside sets
        if not x.binding or x.in_set:
            continue
        if any(x.path[: len(c)] == c for c in copied):
            continue
        put(drawn, x.path, copy.deepcopy(get(view, x.path)))
        copied.append(x.path)
    for name, value in view.items():
        if name not in drawn:
            drawn[name] = copy.deepcopy(value)  # variables the schema does not declare
    return Edit(drawn, "a whole view drawn from the schema")


# -- edits that leave the schema ---------------------------------------------------------


def outside_edits(view: dict[str, Any], schema: StateSchema, n: int,
                  rng: np.random.Generator) -> list[Edit]:
    """Up to ``n`` views outside the schema: a number past a bound or not finite, a set
    one over its capacity, a read-only value changed (within its bounds), a read-only
    set resized."""
    candidates: list[Edit] = []
    everything = nodes(view, schema)
    for x in everything:
        if isinstance(x.type, SetType) and len(get(view, x.path)) <= x.type.max_size:
            candidates.append(_over_capacity(view, x.path, x.type, rng))
    all_leaves = leaves(view, schema)
    order = rng.permutation(len(all_leaves)).tolist() if all_leaves else []
    for i in order[: max(1, n)]:
        path, t = all_leaves[i]
        for value, how in outside_values(t):
            out = copy.deepcopy(view)
            put(out, path, value)
            candidates.append(Edit(out, f"{show(path)} = {_fmt(value)} ({how})"))
    identities = _identity_leaves(view, schema)  # a new identity is another element
    for x in everything:
        if not x.binding or x.path in identities:
            continue
        if isinstance(x.type, SetType):
            size = len(get(view, x.path))
            target = size - 1 if size else 1
            if target <= x.type.max_size:
                edit = resized(view, x.path, x.type, target, rng)
                if len(get(edit.view, x.path)) != size:
                    candidates.append(Edit(edit.view, f"{edit.what} (read-only)"))
            continue
        if not isinstance(x.type, (IntType, FloatType, BoolType)):
            continue
        current = get(view, x.path)
        value = _another(x.type, current)
        if value is None:
            continue
        out = copy.deepcopy(view)
        put(out, x.path, value)
        candidates.append(Edit(out, f"{show(x.path)} = {_fmt(value)} (read-only, changed)"))
    if len(candidates) <= n:
        return candidates
    # Keep every kind represented: capacity and read-only edits first, then numbers.
    head = [e for e in candidates if "capacity" in e.what or "read-only" in e.what]
    rest = [e for e in candidates if e not in head]
    picked = rng.choice(len(rest), size=max(0, n - len(head)), replace=False).tolist()
    return head[:n] + [rest[i] for i in sorted(picked)]


def _another(t: Any, current: Any) -> Any:
    """A value of ``t`` other than ``current``, within its bounds (None: there is none)."""
    if isinstance(t, BoolType):
        return not bool(current)
    for value in (t.hi, t.lo, (t.lo + t.hi) / 2):
        value = int(value) if isinstance(t, IntType) else float(value)
        if value != current:
            return value
    return None


def _over_capacity(view: dict[str, Any], path: Path, t: SetType,
                   rng: np.random.Generator) -> Edit:
    out = copy.deepcopy(view)
    elements = get(out, path)
    count = t.max_size + 1 - len(elements)
    extra = new_elements(t, elements, count, rng)
    extra += [random_of(t.element, rng) for _ in range(count - len(extra))]  # ids ran out
    put(out, path, elements + extra)
    return Edit(out, f"{show(path)} holds {t.max_size + 1} elements (over its capacity "
                     f"{t.max_size})")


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
