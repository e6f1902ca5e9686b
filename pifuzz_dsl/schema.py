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
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class IntType(_Frozen):
    kind: Literal["int"] = "int"
    lo: int
    hi: int


class FloatType(_Frozen):
    kind: Literal["float"] = "float"
    lo: float
    hi: float


class BoolType(_Frozen):
    kind: Literal["bool"] = "bool"


ScalarType = Annotated[IntType | FloatType | BoolType, Field(discriminator="kind")]


class RecordType(_Frozen):
    kind: Literal["record"] = "record"
    fields: dict[str, FieldType]


class ListType(_Frozen):
    """A fixed-length sequence, e.g. LunarLander's 11 surface heights."""

    kind: Literal["list"] = "list"
    element: FieldType
    length: int


class SetType(_Frozen):
    """An unordered collection of records with a maximum size, e.g. the cars on a road."""

    kind: Literal["set"] = "set"
    element: RecordType
    max_size: int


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
