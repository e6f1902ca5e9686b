"""What a candidate view changes, validated: the object an adapter applies, not a raw view.

A compiled operator hands back a whole modified view. Before, each adapter compared it
with its own view by hand to find what moved, and re-checked bounds and read-only fields
on the way. `diff_views` does it once, from the schema: it validates the new view
(`pifuzz_dsl.domain.validation`), refuses a change to anything marked ``readonly`` or to
an adapter's ``_`` bookkeeping keys (`ViewError`, a `CandidateRejected`), and returns a
`ViewDiff` that lists

* ``changes``: scalar leaves outside sets whose value changed (``terrain[3].height``:
  old → new), in schema order;
* ``sets``: per set that changed, the elements ``added`` and ``removed`` and, when the
  set declares an ``identity``, the elements ``changed`` in place (matched by that key).

Without an identity a set is a multiset of values: an edited element is one removed and
one added. With one, an element keeps its identity across views: a new view may not
invent a ``_`` identity (operators never create bookkeeping keys, so such an element is
a forgery), and an element without the key is a new one. Read-only marks apply to the
elements a view keeps; an added element is new, so its read-only fields are whatever the
operator gave (the adapter decides whether it can realise them).
"""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from pifuzz_dsl.domain.validation import (
    Step,
    ViewError,
    format_path,
    is_bookkeeping,
    validate_view,
)
from pifuzz_dsl.schema import (
    FieldType,
    ListType,
    RecordType,
    SetType,
    StateSchema,
)

View = dict[str, Any]

READ_ONLY = "is read-only (a result of the simulation, not a scenario parameter)"


@dataclass(frozen=True)
class Change:
    """One scalar leaf whose value changed."""

    path: str
    steps: tuple[Step, ...]
    old: Any
    new: Any


@dataclass(frozen=True)
class ElementChange:
    """A set element kept across views (same identity) with different field values."""

    key: Any
    """Its identity value."""
    old: View
    new: View
    fields: tuple[Change, ...]
    """The element's changed leaves; ``steps`` relative to the element (``("speed",)``)."""


@dataclass(frozen=True)
class SetChange:
    """How one set differs between two views."""

    path: str
    steps: tuple[Step, ...]
    identity: str | None
    added: tuple[View, ...]
    removed: tuple[View, ...]
    changed: tuple[ElementChange, ...]


@dataclass(frozen=True)
class ViewDiff:
    """A validated difference between the view of a state (``old``) and a candidate's
    (``new``). Nothing is copied (a diff is made for every candidate, and copies were
    half its cost): ``old``, ``new`` and the elements listed are the views' own objects.
    Read them; never mutate them (``old`` may be the adapter's cached view)."""

    old: View
    new: View
    changes: tuple[Change, ...]
    sets: tuple[SetChange, ...]

    @property
    def empty(self) -> bool:
        """Nothing changed: the candidate is the state itself."""
        return not self.changes and not self.sets

    def paths(self) -> list[str]:
        """Every changed path, for messages (a set counts as its own path)."""
        return [c.path for c in self.changes] + [s.path for s in self.sets]

    def change(self, path: str) -> Change | None:
        """The change at ``path`` (``terrain[3].height``), if that leaf changed."""
        return next((c for c in self.changes if c.path == path), None)

    def set_change(self, path: str) -> SetChange | None:
        """How the set at ``path`` changed, if it did."""
        return next((s for s in self.sets if s.path == path), None)

    def touches(self, prefix: str) -> bool:
        """Does anything at or below ``prefix`` (``terrain``, ``ego.speed``) change?"""
        return any(p == prefix or p.startswith((prefix + ".", prefix + "[")) for p in self.paths())

    def apply(self, view: View) -> View:
        """``view`` (a view equal to ``old``) with this diff applied: ``new`` again, up to the
        order of set elements (removals keep the survivors' order, additions go last)."""
        out = copy.deepcopy(view)
        for c in self.changes:
            _put(out, c.steps, copy.deepcopy(c.new))
        for s in self.sets:
            elements = _get(out, s.steps)
            if s.identity is not None:
                gone = {e[s.identity] for e in s.removed}
                edited = {c.key: c.new for c in s.changed}
                kept = [
                    copy.deepcopy(edited.get(e.get(s.identity), e))
                    for e in elements
                    if e.get(s.identity) not in gone
                ]
            else:
                pending = [_canonical(e) for e in s.removed]
                kept = []
                for e in elements:
                    key = _canonical(e)
                    if key in pending:
                        pending.remove(key)
                    else:
                        kept.append(e)
            _put(out, s.steps, kept + copy.deepcopy(list(s.added)))
        return out


def _get(view: Any, steps: tuple[Step, ...]) -> Any:
    for step in steps:
        view = view[step]
    return view


def _put(view: Any, steps: tuple[Step, ...], value: Any) -> None:
    _get(view, steps[:-1])[steps[-1]] = value


def _canonical(value: Any) -> str:
    """A value as a hashable key (set elements compared as values)."""
    return json.dumps(value, sort_keys=True, default=repr)


def _same(a: Any, b: Any) -> bool:
    """Equality of leaves, with ``nan == nan`` (an unchanged NaN is not a change) and
    ``1 != True`` (a type change is a change)."""
    if a == b and type(a) is type(b):
        return True
    if type(a) is not type(b) and (isinstance(a, bool) or isinstance(b, bool)):
        return False
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return bool(a == b)


class _Differ:
    def __init__(self) -> None:
        self.changes: list[Change] = []
        self.sets: list[SetChange] = []

    def walk(
        self, old: Any, new: Any, t: FieldType, steps: tuple[Step, ...], ro: bool,
        out: list[Change] | None = None,
    ) -> None:
        """Compare ``old`` and ``new`` (both valid for ``t``), collecting leaf changes in
        ``out`` (default: the view's) and set changes; ``ro``: inside a read-only mark."""
        ro = ro or t.readonly
        kind = t.kind
        if kind == "int" or kind == "float" or kind == "bool":  # the common case first
            if not _same(old, new):
                if ro:
                    raise ViewError(format_path(steps), READ_ONLY)
                (self.changes if out is None else out).append(
                    Change(format_path(steps), steps, old, new))
            return
        sink = self.changes if out is None else out
        if isinstance(t, RecordType):
            for name, sub in t.fields.items():
                self.walk(old[name], new[name], sub, (*steps, name), ro, out)
            if len(old) > len(t.fields):
                _bookkeeping_kept(old, new, steps)
        elif isinstance(t, ListType):
            for i, (a, b) in enumerate(zip(old, new, strict=True)):
                self.walk(a, b, t.element, (*steps, i), ro, out)
        elif isinstance(t, SetType):
            if out is not None:
                # a set inside a set element: compared as a whole value
                if _canonical(sorted(map(_canonical, old))) != _canonical(
                    sorted(map(_canonical, new))
                ):
                    if ro:
                        raise ViewError(format_path(steps), READ_ONLY)
                    sink.append(Change(format_path(steps), steps, old, new))
                return
            change = self.set_change(old, new, t, steps, ro)
            if change is not None:
                self.sets.append(change)

    def set_change(
        self, old: list[View], new: list[View], t: SetType, steps: tuple[Step, ...], ro: bool
    ) -> SetChange | None:
        key = t.identity
        if key is None:
            added, removed = _multiset_difference(old, new)
            changed: list[ElementChange] = []
        else:
            added, removed, changed = self.match(old, new, t, steps, ro)
        if not (added or removed or changed):
            return None
        if ro:
            raise ViewError(format_path(steps), READ_ONLY)
        return SetChange(
            format_path(steps), steps, key, tuple(added), tuple(removed), tuple(changed)
        )

    def match(
        self, old: list[View], new: list[View], t: SetType, steps: tuple[Step, ...], ro: bool
    ) -> tuple[list[View], list[View], list[ElementChange]]:
        key = t.identity
        assert key is not None
        by_key: dict[Any, View] = {}
        for i, e in enumerate(old):
            if key not in e:
                raise ValueError(
                    f"the adapter's view of {format_path((*steps, i))} lacks its identity "
                    f"{key!r} (the schema declares it): an adapter bug, not a candidate's"
                )
            by_key[e[key]] = e
        added: list[View] = []
        changed: list[ElementChange] = []
        kept: set[Any] = set()
        ro = ro or t.element.readonly
        for i, e in enumerate(new):
            if key not in e:
                added.append(e)
                continue
            before = by_key.get(e[key])
            if before is None:
                if is_bookkeeping(key):
                    raise ViewError(
                        format_path((*steps, i, key)),
                        f"{e[key]!r} is no element's identity in the state (a bookkeeping "
                        "key is the adapter's; an operation never creates one)",
                    )
                added.append(e)
                continue
            kept.add(e[key])
            fields: list[Change] = []
            for name, sub in t.element.fields.items():
                if name == key:
                    continue
                try:
                    self.walk(before[name], e[name], sub, (name,), ro, fields)
                except ViewError as err:  # re-located: the element's place in the view
                    raise ViewError(
                        format_path((*steps, i)) + _relative(err.path), err.problem
                    ) from None
            if len(before) > len(t.element.fields) + (key not in t.element.fields):
                _bookkeeping_kept(before, e, (*steps, i), skip=key)
            if fields:
                changed.append(ElementChange(e[key], before, e, tuple(fields)))
        removed = [e for k, e in by_key.items() if k not in kept]
        return added, removed, changed


def _relative(path: str) -> str:
    return path if path.startswith("[") else "." + path


def _bookkeeping_kept(old: View, new: View, steps: tuple[Step, ...], skip: str | None = None
                      ) -> None:
    """An operation keeps an adapter's ``_`` keys on the records it does not create."""
    for k, v in old.items():
        if is_bookkeeping(k) and k != skip and (k not in new or not _same(new[k], v)):
            raise ViewError(
                format_path((*steps, k)),
                "an adapter's bookkeeping key changed (operations keep them as they are)",
            )


def _multiset_difference(old: list[View], new: list[View]) -> tuple[list[View], list[View]]:
    """(added, removed) of two lists compared as multisets of values."""
    pending: dict[str, list[View]] = {}
    for e in old:
        pending.setdefault(_canonical(e), []).append(e)
    added: list[View] = []
    for e in new:
        same = pending.get(_canonical(e))
        if same:
            same.pop()
        else:
            added.append(e)
    removed = [e for group in pending.values() for e in group]
    return added, removed


def diff_views(schema: StateSchema | dict[str, FieldType], old: View, new: View) -> ViewDiff:
    """The validated difference from ``old`` (a state's view, trusted) to ``new`` (a
    candidate's). Raises `ViewError` when ``new`` breaks the schema or changes a
    read-only variable or a bookkeeping key."""
    variables = schema.variables if isinstance(schema, StateSchema) else schema
    validate_view(variables, new)
    differ = _Differ()
    for name, t in variables.items():
        differ.walk(old[name], new[name], t, (name,), False)
    _bookkeeping_kept(old, new, ())
    return ViewDiff(old, new, tuple(differ.changes), tuple(differ.sets))


def iter_leaves(view: View, variables: dict[str, FieldType]) -> Iterator[tuple[str, Any]]:
    """(path, value) of every scalar leaf outside sets, in schema order."""

    def walk(x: Any, t: FieldType, steps: tuple[Step, ...]) -> Iterator[tuple[str, Any]]:
        if isinstance(t, RecordType):
            for name, sub in t.fields.items():
                yield from walk(x[name], sub, (*steps, name))
        elif isinstance(t, ListType):
            for i, e in enumerate(x):
                yield from walk(e, t.element, (*steps, i))
        elif not isinstance(t, SetType):
            yield format_path(steps), x

    for name, t in variables.items():
        yield from walk(view[name], t, (name,))


__all__ = [
    "Change",
    "ElementChange",
    "SetChange",
    "ViewDiff",
    "diff_views",
    "iter_leaves",
]
