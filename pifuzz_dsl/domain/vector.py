"""A default diversity vector and a fallback picture of a view, both from the schema.

The fuzzer keeps a new state only if it lies farther than ``div_thresh`` (Euclidean) from
the pool (paper §7), so every adapter had to write ``state_vector``. The schema already
says what a state is made of, so `default_state_vector` flattens a view in schema order:

* ``int``, ``float`` and ``bool`` leaves (``True`` → 1.0), records field by field, lists
  element by element; ``_`` bookkeeping keys are left out;
* a ``set`` has no order and a varying size, so it becomes a fixed-size summary:
  ``[count, then for each numeric/bool leaf of its element (in schema order): mean, min,
  max over the elements]`` (zeros for an empty set; a set inside a set element counts
  as its size). Its length depends on the schema only, never on the view.

Values are in the schema's own units; a spec's ``div_thresh`` is read in the same units.
An adapter that knows a better distance (normalised features, the observation) overrides
``state_vector``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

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


def _element_leaves(t: FieldType) -> int:
    """How many numbers one value of ``t`` flattens to inside a set element."""
    if isinstance(t, RecordType):
        return sum(_element_leaves(f) for f in t.fields.values())
    if isinstance(t, ListType):
        return t.length * _element_leaves(t.element)
    return 1  # a scalar, or a nested set's size


def _flat_element(x: Any, t: FieldType, out: list[float]) -> None:
    if isinstance(t, RecordType):
        for name, sub in t.fields.items():
            _flat_element(x[name], sub, out)
    elif isinstance(t, ListType):
        for e in x:
            _flat_element(e, t.element, out)
    elif isinstance(t, SetType):
        out.append(float(len(x)))
    else:
        out.append(float(x))


def _flatten(x: Any, t: FieldType, out: list[float]) -> None:
    if isinstance(t, (BoolType, IntType, FloatType)):
        out.append(float(x))
    elif isinstance(t, RecordType):
        for name, sub in t.fields.items():
            _flatten(x[name], sub, out)
    elif isinstance(t, ListType):
        for e in x:
            _flatten(e, t.element, out)
    else:
        width = _element_leaves(t.element)
        out.append(float(len(x)))
        if not x:
            out.extend([0.0] * (3 * width))
            return
        rows = []
        for e in x:
            row: list[float] = []
            _flat_element(e, t.element, row)
            rows.append(row)
        table = np.asarray(rows, dtype=np.float64)
        for j in range(width):
            col = table[:, j]
            out.extend([float(col.mean()), float(col.min()), float(col.max())])


def vector_length(schema: StateSchema) -> int:
    """The length of every `default_state_vector` of ``schema``."""

    def size(t: FieldType) -> int:
        if isinstance(t, RecordType):
            return sum(size(f) for f in t.fields.values())
        if isinstance(t, ListType):
            return t.length * size(t.element)
        if isinstance(t, SetType):
            return 1 + 3 * _element_leaves(t.element)
        return 1

    return sum(size(t) for t in schema.variables.values())


def default_state_vector(schema: StateSchema, view: dict[str, Any]) -> np.ndarray:
    """The flat float vector of ``view`` described in the module doc."""
    out: list[float] = []
    for name, t in schema.variables.items():
        _flatten(view[name], t, out)
    return np.asarray(out, dtype=np.float64)


def _unit_bars(schema: StateSchema, view: dict[str, Any]) -> list[float]:
    """Every scalar leaf outside sets scaled to 0..1 by its bounds, and each set's fill."""
    bars: list[float] = []

    def walk(x: Any, t: FieldType) -> None:
        if isinstance(t, BoolType):
            bars.append(1.0 if x else 0.0)
        elif isinstance(t, (IntType, FloatType)):
            span = float(t.hi) - float(t.lo)
            bars.append(0.5 if span <= 0 else (float(x) - float(t.lo)) / span)
        elif isinstance(t, RecordType):
            for name, sub in t.fields.items():
                walk(x[name], sub)
        elif isinstance(t, ListType):
            for e in x:
                walk(e, t.element)
        else:
            bars.append(len(x) / t.max_size if t.max_size else 0.0)

    for name, t in schema.variables.items():
        walk(view[name], t)
    return bars


def fallback_render(schema: StateSchema, view: dict[str, Any]) -> np.ndarray:
    """A plain RGB picture of ``view`` for adapters that draw nothing of their own: one
    vertical bar per scalar (its place between its bounds) and per set (how full it is),
    in schema order. It tells two states apart at a glance; it is not a scene."""
    bars = _unit_bars(schema, view) or [0.0]
    height, width = 96, 6
    img = np.full((height, width * len(bars) + 2, 3), 235, dtype=np.uint8)
    for i, b in enumerate(bars):
        top = round((1.0 - min(max(b, 0.0), 1.0)) * (height - 2))
        img[top + 1 : height - 1, 1 + i * width : i * width + width, :] = (40, 90, 160)
    return img


__all__ = ["default_state_vector", "fallback_render", "vector_length"]
