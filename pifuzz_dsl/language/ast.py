"""Typed AST of a .relax spec (pydantic models), every node with its source position.

The parser builds these; the checker, formatter and IR emitter read them. Positions are
1-based (line, column) of the node's first character and one past its last, as lark
reports them. ``strip_positions`` gives a position-free dump so that two parses of the
same program in different layouts compare equal (the formatter's round-trip property).
"""

from __future__ import annotations

import re
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field


class Pos(BaseModel):
    model_config = ConfigDict(frozen=True)
    line: int
    column: int
    end_line: int
    end_column: int


class Node(BaseModel):
    model_config = ConfigDict(extra="forbid")
    pos: Pos | None = None


# ---- expressions ---------------------------------------------------------------------


class Num(Node):
    kind: Literal["num"] = "num"
    value: float | int
    is_float: bool = False


class BoolLit(Node):
    kind: Literal["bool"] = "bool"
    value: bool


class Str(Node):
    kind: Literal["str"] = "str"
    value: str


class Ident(Node):
    """A bare word used as a value (only in settings, e.g. ``truncation failure``)."""

    kind: Literal["ident"] = "ident"
    name: str


class FieldStep(Node):
    kind: Literal["field"] = "field"
    name: str


class IndexStep(Node):
    kind: Literal["index"] = "index"
    index: Expr


Step = Annotated[FieldStep | IndexStep, Field(discriminator="kind")]


class Path(Node):
    """``root.field[index]...``: a state variable, parameter, picked or loop variable."""

    kind: Literal["path"] = "path"
    root: str
    root_pos: Pos | None = None
    steps: list[Step] = Field(default_factory=list)


class Call(Node):
    kind: Literal["call"] = "call"
    name: str
    args: list[Expr] = Field(default_factory=list)


class Unary(Node):
    kind: Literal["unary"] = "unary"
    op: Literal["-", "not"]
    operand: Expr


class Binary(Node):
    """``left op right``. ``balanced`` marks the inner nodes (below the chain's own,
    unmarked, top node) of a long flat chain (``a + b + ... + z`` past
    ``limits.BALANCE_AFTER`` terms) that the parser grouped as a balanced tree, so that
    nothing downstream recurses once per term; the formatter prints such a chain flat."""

    kind: Literal["binary"] = "binary"
    op: Literal["+", "-", "*", "/", "and", "or"]
    left: Expr
    right: Expr
    balanced: bool = False


class Compare(Node):
    kind: Literal["compare"] = "compare"
    op: Literal["<", "<=", ">", ">=", "==", "!="]
    left: Expr
    right: Expr


class Quant(Node):
    """``all t in terrain where t.x > 0: t.y >= 0`` (``any`` likewise)."""

    kind: Literal["quant"] = "quant"
    quantifier: Literal["all", "any"]
    var: str
    index_var: str | None = None
    coll: Path
    where: Expr | None = None
    body: Expr


Expr = Annotated[
    Num | BoolLit | Path | Call | Unary | Binary | Compare | Quant,
    Field(discriminator="kind"),
]

# ---- types -------------------------------------------------------------------------------


class IntTypeNode(Node):
    kind: Literal["int"] = "int"
    lo: Num
    hi: Num


class FloatTypeNode(Node):
    kind: Literal["float"] = "float"
    lo: Num
    hi: Num


class BoolTypeNode(Node):
    kind: Literal["bool"] = "bool"


class FieldDecl(Node):
    name: str
    type: TypeNode


class RecordTypeNode(Node):
    kind: Literal["record"] = "record"
    fields: list[FieldDecl]


class ListTypeNode(Node):
    kind: Literal["list"] = "list"
    length: int
    element: TypeNode


class SetTypeNode(Node):
    kind: Literal["set"] = "set"
    max_size: int
    element: RecordTypeNode


TypeNode = Annotated[
    IntTypeNode | FloatTypeNode | BoolTypeNode | RecordTypeNode | ListTypeNode | SetTypeNode,
    Field(discriminator="kind"),
]

# ---- statements --------------------------------------------------------------------------


class RangeDomain(Node):
    kind: Literal["range"] = "range"
    lo: Num
    hi: Num


class IntervalDomain(Node):
    kind: Literal["interval"] = "interval"
    lo: Num
    hi: Num
    lo_open: bool
    hi_open: bool


class SetDomain(Node):
    kind: Literal["set"] = "set"
    values: list[Annotated[Num | BoolLit | Str, Field(discriminator="kind")]]


ParamDomain = Annotated[
    RangeDomain | IntervalDomain | SetDomain, Field(discriminator="kind")
]


class ParamStmt(Node):
    kind: Literal["param"] = "param"
    name: str
    domain: ParamDomain


class PickStmt(Node):
    kind: Literal["pick"] = "pick"
    name: str
    coll: Path
    where: Expr | None = None


class RequireStmt(Node):
    kind: Literal["require"] = "require"
    cond: Expr


class AugEffect(Node):
    kind: Literal["aug"] = "aug"
    target: Path
    op: Literal["+=", "-="]
    value: Expr


class AssignEffect(Node):
    kind: Literal["assign"] = "assign"
    target: Path
    value: Expr


class ScaleEffect(Node):
    """``scale x toward B by f`` (x := B + f·(x − B)) or ``scale x away from B by f``."""

    kind: Literal["scale"] = "scale"
    target: Path
    mode: Literal["toward", "away"]
    base: Expr
    factor: Expr


class RemoveEffect(Node):
    kind: Literal["remove"] = "remove"
    name: str


class FieldInit(Node):
    name: str
    value: Expr


class AddEffect(Node):
    kind: Literal["add"] = "add"
    coll: Path
    fields: list[FieldInit]
    bind: str | None = None


class ForEffect(Node):
    kind: Literal["for"] = "for"
    var: str
    index_var: str | None = None
    coll: Path
    where: Expr | None = None
    body: list[Effect]
    block: bool = False


Effect = Annotated[
    AugEffect | AssignEffect | ScaleEffect | RemoveEffect | AddEffect | ForEffect,
    Field(discriminator="kind"),
]

Stmt = Annotated[
    ParamStmt
    | PickStmt
    | RequireStmt
    | AugEffect
    | AssignEffect
    | ScaleEffect
    | RemoveEffect
    | AddEffect
    | ForEffect,
    Field(discriminator="kind"),
]

# ---- top-level items ---------------------------------------------------------------------


class DomainDecl(Node):
    kind: Literal["domain"] = "domain"
    name: str


class EnvDecl(Node):
    kind: Literal["env"] = "env"
    env_id: str


class PolicyDecl(Node):
    kind: Literal["policy"] = "policy"
    path: str


class KwArg(Node):
    name: str
    value: Annotated[Num | Str | BoolLit, Field(discriminator="kind")]


class AdapterDecl(Node):
    kind: Literal["adapter"] = "adapter"
    target: str
    kwargs: list[KwArg] = Field(default_factory=list)
    has_braces: bool = False


class VarDecl(Node):
    name: str
    type: TypeNode


class StateBlock(Node):
    kind: Literal["state"] = "state"
    variables: list[VarDecl]


class Ref(Node):
    """A state path in ``harder when``: ``cars``, ``ego.speed``, ``terrain[*].y``."""

    root: str
    steps: list[str] = Field(default_factory=list)  # field names, or "*" for every element

    def text(self) -> str:
        out = self.root
        for s in self.steps:
            out += "[*]" if s == "*" else f".{s}"
        return out


class HarderItem(Node):
    direction: Literal["more", "fewer", "higher", "lower", "farther"]
    ref: Ref
    baseline: Num | None = None


class HarderBlock(Node):
    kind: Literal["harder"] = "harder"
    items: list[HarderItem]


class OpDecl(Node):
    kind: Literal["op"] = "op"
    direction: Literal["relax", "unrelax"]
    name: str
    name_pos: Pos | None = None
    description: str
    unchecked: bool = False
    body: list[Stmt]


class Setting(Node):
    name: str
    value: Annotated[Num | Str | Ident, Field(discriminator="kind")]


class FuzzBlock(Node):
    kind: Literal["fuzz"] = "fuzz"
    settings: list[Setting]


Item = Annotated[
    DomainDecl | EnvDecl | PolicyDecl | AdapterDecl | StateBlock | HarderBlock | OpDecl | FuzzBlock,
    Field(discriminator="kind"),
]


class Comment(BaseModel):
    line: int
    column: int
    text: str


class Spec(Node):
    kind: Literal["spec"] = "spec"
    items: list[Item]
    comments: list[Comment] = Field(default_factory=list)


for _m in list(globals().values()):
    if isinstance(_m, type) and issubclass(_m, BaseModel) and _m is not BaseModel:
        _m.model_rebuild()


_POSITION_JSON = re.compile(r'"(?:pos|root_pos|name_pos)":(?:null|\{[^{}]*\}),?')


def structure_key(node: BaseModel) -> str:
    """A string equal for two nodes exactly when ``strip_positions`` of them is equal,
    computed about ten times faster (pydantic's JSON with the position objects cut out),
    for comparing whole specs, as ``pifuzz fmt`` does on every run. Positions are the only
    objects in the dump (no ``{`` inside), and a key inside a string literal is escaped
    (``\\"pos\\":``), so the cut touches nothing else."""
    text = node.model_dump_json(exclude={"comments"} if isinstance(node, Spec) else None)
    return _POSITION_JSON.sub("", text).replace(",}", "}")


def strip_positions(node: BaseModel) -> Any:
    """A plain dump of ``node`` without positions or comments, for structural equality."""

    def clean(obj: Any) -> Any:
        if isinstance(obj, dict):
            return {
                k: clean(v)
                for k, v in obj.items()
                if k not in ("pos", "root_pos", "name_pos", "comments")
            }
        if isinstance(obj, list):
            return [clean(v) for v in obj]
        return obj

    return clean(node.model_dump())
