"""State schemas: the contract between an environment adapter and a `.relax` spec.

An adapter declares what its state looks like (variables, their types and bounds) and
which helper functions a spec may call. The compiler checks a spec against this
declaration, so a spec that names a variable the environment does not have is rejected
before any rollout runs. The same schema describes the *state view* that compiled
operators read and write:

* an ``int``/``float``/``bool`` scalar is a Python ``int``/``float``/``bool``;
* a record is a ``dict`` from field name to value;
* a fixed-length ``list`` is a Python ``list`` of exactly ``length`` elements;
* a ``set`` of records is a Python ``list`` of ``dict`` records, at most ``max_size``.

Records in a view may carry extra keys that start with ``_`` (an adapter's bookkeeping,
e.g. the random-stream slot a car occupies). Operators keep those keys on records they
do not create, and never create them.

Two marks make a schema executable (``pifuzz_dsl.domain`` validates and diffs views
against them, so adapters need not re-check by hand):

* ``readonly`` on any field type: the variable is a *result* of the simulation (a body's
  position after the replayed prefix), not a parameter of the scenario; a view that
  changes it is rejected. A mark on a record, list or set covers everything inside it.
* ``identity`` on a ``set``: the element field (or ``_`` bookkeeping key) that names an
  element across views, so that a diff can say *which* car changed, not only that the
  multiset of cars did.

Both are left out of a serialised schema while they keep their defaults, so schemas and
compiled IRs written before the marks existed load and hash exactly as they did.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SerializationInfo,
    SerializerFunctionWrapHandler,
    model_serializer,
    model_validator,
)


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


_MARK_DEFAULTS: dict[str, object] = {"readonly": False, "identity": None}
"""Marks and the values at which a serialised type omits them (see the module doc)."""


class _Marked(_Frozen):
    """A field type: it may be marked read-only."""

    readonly: bool = False
    """A result of the simulation, not a scenario parameter: a view may not change it."""

    @model_serializer(mode="wrap")
    def _omit_default_marks(
        self, handler: SerializerFunctionWrapHandler, info: SerializationInfo
    ) -> dict[str, object]:
        data = handler(self)
        marks = {k: data.pop(k) for k in _MARK_DEFAULTS if k in data}
        data.update({k: v for k, v in marks.items() if v != _MARK_DEFAULTS[k]})
        return data


class IntType(_Marked):
    kind: Literal["int"] = "int"
    lo: int
    hi: int


class FloatType(_Marked):
    kind: Literal["float"] = "float"
    lo: float
    hi: float


class BoolType(_Marked):
    kind: Literal["bool"] = "bool"


ScalarType = Annotated[IntType | FloatType | BoolType, Field(discriminator="kind")]


class RecordType(_Marked):
    kind: Literal["record"] = "record"
    fields: dict[str, FieldType]


class ListType(_Marked):
    """A fixed-length sequence, e.g. LunarLander's 11 surface heights."""

    kind: Literal["list"] = "list"
    element: FieldType
    length: int


class SetType(_Marked):
    """An unordered collection of records with a maximum size, e.g. the cars on a road."""

    kind: Literal["set"] = "set"
    element: RecordType
    max_size: int
    identity: str | None = None
    """The element field that names an element across views (a slot or id key); a
    ``_``-prefixed bookkeeping key the adapter adds is allowed. ``None``: elements are
    told apart by their values only."""

    @model_validator(mode="after")
    def _identity_is_a_field(self) -> SetType:
        key = self.identity
        if key is None or key.startswith("_"):
            return self
        field = self.element.fields.get(key)
        if field is None:
            raise ValueError(
                f"identity {key!r} is not a field of the set's elements (they have: "
                f"{', '.join(self.element.fields) or 'none'}); a bookkeeping key starts with '_'"
            )
        if field.kind not in ("int", "bool"):
            raise ValueError(f"identity {key!r} must be an int field, not {field.kind}")
        return self


FieldType = Annotated[
    IntType | FloatType | BoolType | RecordType | ListType | SetType,
    Field(discriminator="kind"),
]

RecordType.model_rebuild()
ListType.model_rebuild()
SetType.model_rebuild()


class HelperParam(_Frozen):
    name: str
    type: ScalarType


class HelperSignature(_Frozen):
    """A function the adapter exports to specs by name.

    The implementation is a Python callable ``fn(view, *args)`` found in the adapter's
    ``helpers()``; the signature is what the compiler checks calls against. ``returns``
    carries bounds, so interval arithmetic can go through a helper call.
    """

    name: str
    params: tuple[HelperParam, ...] = ()
    returns: ScalarType
    doc: str = ""


class StateSchema(_Frozen):
    """Everything the compiler needs to know about an environment, and nothing else."""

    domain: str
    variables: dict[str, FieldType]
    helpers: dict[str, HelperSignature] = Field(default_factory=dict)
    doc: str = ""


def without_marks(t: FieldType) -> FieldType:
    """``t`` with every read-only mark and set identity at its default.

    Marks are the adapter's to enforce (the wrapper checks them on every candidate view);
    the IR records the state's shape and bounds only, so that an adapter that gains marks
    leaves the IRs compiled before (from specs without a ``state`` block) re-provable."""
    update: dict[str, object] = {"readonly": False}
    if isinstance(t, RecordType):
        update["fields"] = {name: without_marks(f) for name, f in t.fields.items()}
    elif isinstance(t, ListType):
        update["element"] = without_marks(t.element)
    elif isinstance(t, SetType):
        update["element"] = without_marks(t.element)
        update["identity"] = None
    return t.model_copy(update=update)


def readonly_keys(variables: dict[str, FieldType]) -> frozenset[str]:
    """The state keys (``lander``, ``terrain[*].x``, the compiler's key notation) marked
    read-only; a mark covers everything under it, see ``is_readonly``."""
    out: set[str] = set()

    def walk(key: str, t: FieldType) -> None:
        if t.readonly:
            out.add(key)
            return
        if isinstance(t, RecordType):
            for name, f in t.fields.items():
                walk(f"{key}.{name}", f)
        elif isinstance(t, ListType | SetType):
            walk(f"{key}[*]", t.element)

    for name, t in variables.items():
        walk(name, t)
    return frozenset(out)


def is_readonly(key: str, readonly: frozenset[str]) -> str | None:
    """The read-only key that covers ``key`` (itself or an enclosing record, list or
    set), or ``None`` when ``key`` may be written."""
    for r in readonly:
        if key == r or key.startswith((r + ".", r + "[*]")):
            return r
    return None
