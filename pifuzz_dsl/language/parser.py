"""Parse .relax source text into the typed AST, or into diagnostics.

lark's LALR parser with the contextual lexer and ``propagate_positions`` gives the parse
tree; ``_ToAst`` turns it into pydantic nodes, one method per grammar rule, walking the
tree without recursion and enforcing the limits of ``limits`` (nesting depth, string
length, number of operations) as located diagnostics. Nothing here raises on user input:
``parse_source`` returns ``(spec | None, diagnostics)``. Syntax errors are mapped to
friendly messages with ``UnexpectedInput.match_examples``. Every line break is normalised
to ``\n`` before lark sees the text (``lines``), so lark's positions, the caret frames and
the formatter agree on what a line is.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path as FsPath
from typing import Any

from lark import Lark, Token, Tree
from lark.exceptions import (
    UnexpectedCharacters,
    UnexpectedEOF,
    UnexpectedInput,
    UnexpectedToken,
)

from pifuzz_dsl.inputs import read_input_file
from pifuzz_dsl.language import ast
from pifuzz_dsl.language.diagnostics import DiagnosticBag
from pifuzz_dsl.language.limits import (
    BALANCE_AFTER,
    MAX_DEPTH,
    MAX_OPERATIONS,
    MAX_SOURCE_BYTES,
    MAX_STRING_CHARS,
)
from pifuzz_dsl.language.lines import line_col, normalize_newlines


def grammar_text() -> str:
    """The grammar shipped in the wheel, or the repository copy in an editable install."""
    try:
        res = resources.files("pifuzz_dsl").joinpath("grammars/relax.lark")
        if res.is_file():
            return res.read_text(encoding="utf-8")
    except (FileNotFoundError, ModuleNotFoundError):
        pass
    repo = FsPath(__file__).resolve().parents[2] / "grammars" / "relax.lark"
    return repo.read_text(encoding="utf-8")


@functools.lru_cache(maxsize=2)
def _lark(positions: bool = True) -> Lark:
    """The parser; without ``positions`` it skips lark's position propagation (about half
    of the parse time), for callers that compare structure only."""
    return Lark(
        grammar_text(),
        parser="lalr",
        lexer="contextual",
        propagate_positions=positions,
        maybe_placeholders=True,
    )


class SpecSyntaxError(Exception):
    """Raised while building the AST for a construct the grammar admits but the AST cannot
    represent (e.g. an integer literal too large) or a limit forbids; carries the
    offending token or the position of the offending node, and optionally a help line."""

    def __init__(self, message: str, token: Any, code: str = "RLX101",
                 help: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.token = token
        self.code = code
        self.help = help

    def pos(self) -> ast.Pos | None:
        if isinstance(self.token, Token):
            return _tpos(self.token)
        if isinstance(self.token, ast.Pos):
            return self.token
        return None


def _pos(meta: Any) -> ast.Pos | None:
    if getattr(meta, "empty", True):
        return None
    return ast.Pos(
        line=meta.line, column=meta.column, end_line=meta.end_line, end_column=meta.end_column
    )


def _tpos(tok: Token) -> ast.Pos:
    return ast.Pos(
        line=tok.line or 1,
        column=tok.column or 1,
        end_line=tok.end_line or tok.line or 1,
        end_column=tok.end_column or tok.column or 1,
    )


def _unquote(tok: Token) -> str:
    body = str(tok)[1:-1]
    if len(body) > MAX_STRING_CHARS:
        raise SpecSyntaxError(
            f"string literal of {len(body)} characters; at most {MAX_STRING_CHARS} are "
            "allowed", tok, code="RLX108",
            help="a description is one line; keep ids and paths short")
    out, i = [], 0
    escapes = {"n": "\n", "t": "\t", '"': '"', "\\": "\\"}
    while i < len(body):
        ch = body[i]
        if ch == "\\" and i + 1 < len(body):
            out.append(escapes.get(body[i + 1], body[i + 1]))
            i += 2
        else:
            out.append(ch)
            i += 1
    return "".join(out)


def _number(tok: Token, negative: bool = False, pos: ast.Pos | None = None) -> ast.Num:
    text = str(tok)
    if tok.type == "INT":
        if len(text) > 18:
            raise SpecSyntaxError(f"integer literal {text} is too large", tok)
        value: float | int = int(text)
        is_float = False
    else:
        value = float(text)
        is_float = True
        if value != value or value in (float("inf"), float("-inf")):
            raise SpecSyntaxError(f"float literal {text} is out of range", tok)
    if negative:
        value = -value
    return ast.Num(value=value, is_float=is_float, pos=pos or _tpos(tok))


_CHAIN_RULES = {"and_op": "and", "or_op": "or", "add_op": "+", "mul_op": "*"}
"""Rules whose flat chains are regrouped as balanced trees past ``BALANCE_AFTER`` terms:
the associative operators (``and``/``or`` evaluate left to right, short-circuiting, in
either grouping; ``-`` and ``/`` are not associative and keep their left nesting)."""

_PASS_THROUGH = frozenset({"paren", "where"})
"""Rules whose callback returns its child unchanged: no level of nesting of their own."""


@dataclass
class _Chain:
    """A flat chain ``t1 op t2 op ... tn`` while it is being parsed (left-nested so far)."""

    op: str
    terms: list[Any]
    max_term_depth: int
    head: Any = None


def _span(first: Any, last: Any) -> ast.Pos | None:
    a, b = first.pos, last.pos
    if a is None or b is None:
        return a or b
    return ast.Pos(line=a.line, column=a.column, end_line=b.end_line, end_column=b.end_column)


_TYPE_NODES = (ast.IntTypeNode, ast.FloatTypeNode, ast.BoolTypeNode, ast.RecordTypeNode,
               ast.ListTypeNode, ast.SetTypeNode, ast.FieldDecl)
_STATEMENT_NODES = (ast.ForEffect, ast.AugEffect, ast.AssignEffect, ast.ScaleEffect,
                    ast.AddEffect, ast.RemoveEffect)
_EXPRESSION_NODES = (ast.Num, ast.BoolLit, ast.Path, ast.Call, ast.Unary, ast.Binary,
                     ast.Compare, ast.Quant, ast.FieldStep, ast.IndexStep)


_LIST_NODES = (ast.Call, ast.Path, ast.RecordTypeNode, ast.SetDomain, ast.AddEffect,
               ast.ForEffect, ast.OpDecl, ast.StateBlock, ast.HarderBlock, ast.FuzzBlock,
               ast.AdapterDecl, ast.Spec)
"""Nodes that hold their children in a list: pydantic's serializer (whose depth limit,
about 255, ``model_dump_json`` raises at and ``model_dump`` silently degrades past)
counts the list as a level of its own, so the depth counts it too."""


def _category(node: Any) -> str:
    if isinstance(node, _EXPRESSION_NODES):
        return "expression"
    if isinstance(node, _TYPE_NODES):
        return "type"
    if isinstance(node, _STATEMENT_NODES):
        return "statement"
    return "declaration"


def _nesting_error(node: Any) -> SpecSyntaxError:
    what = _category(node)
    hint = {
        "type": "declare fewer levels of records and lists",
        "statement": "nest fewer `for` loops",
        "expression": "`- -x` is `x` and `not not p` is `p`; or split the expression over "
                      "several `require`s",
    }.get(what, "nest fewer constructs")
    return SpecSyntaxError(
        f"this {what} is nested too deeply (more than {MAX_DEPTH} levels; a call, a path "
        "and a record count two)", node.pos, code="RLX106",
        help=f"nothing downstream handles trees this deep; {hint}")


def _balance(chain: _Chain) -> None:
    """Regroup a long chain's terms as a balanced tree under its head node, in place (the
    head is the node its parent holds). The inner nodes (not the head, nor the terms) are
    marked ``balanced``: the formatter prints a node with such children as one flat chain
    again, which parses back to this same tree, and a term that is itself a balanced
    chain (parenthesised in the source) keeps its parentheses."""
    terms, op = chain.terms, chain.op

    def group(lo: int, hi: int) -> Any:  # terms[lo:hi]; recursion is only log2(n) deep
        if hi - lo == 1:
            return terms[lo]
        mid = (lo + hi + 1) // 2
        return ast.Binary(op=op, left=group(lo, mid), right=group(mid, hi),
                          pos=_span(terms[lo], terms[hi - 1]), balanced=True)

    n = len(terms)
    mid = (n + 1) // 2
    head = chain.head
    head.left, head.right = group(0, mid), group(mid, n)


class _ToAst:
    """Builds the AST from lark's parse tree: one method per grammar rule.

    ``build`` walks the tree without recursion (a 20,000-term sum is a 20,000-deep parse
    tree) and tracks the depth of every node it builds, so that a tree deeper than
    ``MAX_DEPTH`` is rejected here, with its position, before any recursive phase (the
    checker, the formatter, the IR's JSON encoder, the runtime) sees it. Flat chains of an
    associative operator are regrouped into balanced trees (``_CHAIN_RULES``), which is
    why such a chain never counts as deep.
    """

    def __init__(self) -> None:
        self._chains: list[_Chain] = []
        self._open: dict[int, _Chain] = {}  # id(head node) -> chain it may still extend
        self._n_ops = 0

    def build(self, tree: Tree) -> ast.Spec:
        # Post-order without recursion: a reversed pre-order (children pushed left to
        # right, popped right to left) visits every child before its parent, left to right.
        order: list[Any] = []
        todo: list[Any] = [tree]
        while todo:
            node = todo.pop()
            order.append(node)
            if isinstance(node, Tree):
                todo.extend(node.children)
        methods: dict[str, Callable[[Any, list[Any]], Any]] = {}
        values: list[Any] = []
        depths: list[int] = []
        too_deep: Any = None
        for node in reversed(order):
            if not isinstance(node, Tree):
                values.append(node)
                depths.append(0)
                continue
            n = len(node.children)
            if n:
                args = values[-n:]
                del values[-n:]
                child_depths = depths[-n:]
                del depths[-n:]
                deepest = max(child_depths)
            else:
                args, child_depths, deepest = [], [], 0
            name = node.data
            method = methods.get(name)
            if method is None:
                method = methods[name] = getattr(self, name)
            value = method(node.meta, args)
            if name in _CHAIN_RULES:
                depth = self._chain(value, args, child_depths)
            elif name in _PASS_THROUGH:
                depth = deepest
                if name == "paren":  # `(a + b) + c`: the parenthesised chain is closed
                    self._open.pop(id(value), None)
            elif isinstance(value, (ast.Num, ast.BoolLit)):
                depth = 1  # a leaf, also when `- - 3` folded into the literal 3
            elif isinstance(value, ast.Node):
                depth = deepest + (2 if isinstance(value, _LIST_NODES) else 1)
            else:
                depth = deepest
            if too_deep is not None and isinstance(value, ast.Node) and (
                    _category(value) != _category(too_deep)):
                raise _nesting_error(too_deep)
            if (depth > MAX_DEPTH and isinstance(value, ast.Node)
                    and _category(value) != "declaration"):
                # report the outermost node of the too-deep expression (or type, or
                # statement): it is the last one built before a node of another kind
                too_deep = value
            values.append(value)
            depths.append(depth)
        if too_deep is not None:
            raise _nesting_error(too_deep)
        for chain in self._chains:
            if len(chain.terms) > BALANCE_AFTER:
                _balance(chain)
        (spec,) = values
        return spec

    def _chain(self, node: ast.Binary, args: list[Any], child_depths: list[int]) -> int:
        """Record ``node`` (``left op right``) in its chain; returns the depth the chain
        will have once built (balanced, if it grows past ``BALANCE_AFTER`` terms)."""
        left, right = args
        d_left, d_right = child_depths
        chain = self._open.pop(id(left), None)
        if chain is None or chain.op != node.op:
            chain = _Chain(node.op, [left], d_left)
            self._chains.append(chain)
        chain.terms.append(right)
        chain.max_term_depth = max(chain.max_term_depth, d_right)
        chain.head = node
        self._open[id(node)] = chain
        n = len(chain.terms)
        if n <= BALANCE_AFTER:
            return max(d_left, d_right) + 1
        return chain.max_term_depth + (n - 1).bit_length()

    def paren(self, meta, c):
        return c[0]

    # ---- top level -------------------------------------------------------------------
    def start(self, meta, items):
        return ast.Spec(items=list(items), pos=_pos(meta))

    def domain_decl(self, meta, c):
        return ast.DomainDecl(name=str(c[0]), pos=_pos(meta))

    def env_decl(self, meta, c):
        return ast.EnvDecl(env_id=_unquote(c[0]), pos=_pos(meta))

    def policy_decl(self, meta, c):
        return ast.PolicyDecl(path=_unquote(c[0]), pos=_pos(meta))

    def adapter_decl(self, meta, c):
        kwargs = c[1]
        return ast.AdapterDecl(
            target=_unquote(c[0]),
            kwargs=kwargs or [],
            has_braces=kwargs is not None,
            pos=_pos(meta),
        )

    def kwargs(self, meta, c):
        return [k for k in c if k is not None]

    def kwarg(self, meta, c):
        return ast.KwArg(name=str(c[0]), value=self._literal(c[1]), pos=_pos(meta))

    def _literal(self, v):
        if isinstance(v, Token) and v.type == "STRING":
            return ast.Str(value=_unquote(v), pos=_tpos(v))
        return v

    # ---- state -------------------------------------------------------------------------
    def state_block(self, meta, c):
        return ast.StateBlock(variables=list(c), pos=_pos(meta))

    def var_decl(self, meta, c):
        return ast.VarDecl(name=str(c[0]), type=c[1], pos=_pos(meta))

    def int_type(self, meta, c):
        return ast.IntTypeNode(lo=c[0], hi=c[1], pos=_pos(meta))

    def float_type(self, meta, c):
        return ast.FloatTypeNode(lo=c[0], hi=c[1], pos=_pos(meta))

    def bool_type(self, meta, c):
        return ast.BoolTypeNode(pos=_pos(meta))

    def list_type(self, meta, c):
        return ast.ListTypeNode(length=self._size(c[0]), element=c[1], pos=_pos(meta))

    def set_type(self, meta, c):
        return ast.SetTypeNode(max_size=self._size(c[0]), element=c[1], pos=_pos(meta))

    def _size(self, tok):
        if len(str(tok)) > 9:
            raise SpecSyntaxError(f"size {tok} is too large", tok)
        return int(str(tok))

    def record_type(self, meta, c):
        return ast.RecordTypeNode(fields=list(c), pos=_pos(meta))

    def field_decl(self, meta, c):
        return ast.FieldDecl(name=str(c[0]), type=c[1], pos=_pos(meta))

    # ---- harder when -------------------------------------------------------------------
    def harder_block(self, meta, c):
        return ast.HarderBlock(items=list(c), pos=_pos(meta))

    def _harder(self, direction, meta, c):
        return ast.HarderItem(
            direction=direction,
            ref=c[0],
            baseline=c[1] if len(c) > 1 else None,
            pos=_pos(meta),
        )

    def harder_more(self, meta, c):
        return self._harder("more", meta, c)

    def harder_fewer(self, meta, c):
        return self._harder("fewer", meta, c)

    def harder_higher(self, meta, c):
        return self._harder("higher", meta, c)

    def harder_lower(self, meta, c):
        return self._harder("lower", meta, c)

    def harder_farther(self, meta, c):
        return self._harder("farther", meta, c)

    def ref(self, meta, c):
        return ast.Ref(root=str(c[0]), steps=list(c[1:]), pos=_pos(meta))

    def ref_field(self, meta, c):
        return str(c[0])

    def ref_all(self, meta, c):
        return "*"

    # ---- operations --------------------------------------------------------------------
    def op_decl(self, meta, c):
        kind, name, desc, unchecked, *body = c
        self._n_ops += 1
        if self._n_ops > MAX_OPERATIONS:
            raise SpecSyntaxError(
                f"more than {MAX_OPERATIONS} operations in one spec", name, code="RLX109",
                help="split the domain's operations over several specs")
        return ast.OpDecl(
            direction=kind,
            name=str(name),
            name_pos=_tpos(name),
            description=_unquote(desc),
            unchecked=unchecked is not None,
            body=list(body),
            pos=_pos(meta),
        )

    def opkind(self, meta, c):
        return str(c[0])

    def unchecked(self, meta, c):
        return True

    def param_stmt(self, meta, c):
        return ast.ParamStmt(name=str(c[0]), domain=c[1], pos=_pos(meta))

    def range_domain(self, meta, c):
        return ast.RangeDomain(lo=c[0], hi=c[1], pos=_pos(meta))

    def interval_domain(self, meta, c):
        lb, lo, hi, rb = c
        return ast.IntervalDomain(
            lo=lo, hi=hi, lo_open=lb == "(", hi_open=rb == ")", pos=_pos(meta)
        )

    def lbr(self, meta, c):
        return str(c[0])

    def rbr(self, meta, c):
        return str(c[0])

    def set_domain(self, meta, c):
        return ast.SetDomain(values=[self._literal(v) for v in c if v is not None],
                             pos=_pos(meta))

    def pick_stmt(self, meta, c):
        return ast.PickStmt(name=str(c[0]), coll=c[1], where=c[2], pos=_pos(meta))

    def require_stmt(self, meta, c):
        return ast.RequireStmt(cond=c[0], pos=_pos(meta))

    def where(self, meta, c):
        return c[0]

    def aug_effect(self, meta, c):
        return ast.AugEffect(target=c[0], op=str(c[1]), value=c[2], pos=_pos(meta))

    def assign_effect(self, meta, c):
        return ast.AssignEffect(target=c[0], value=c[1], pos=_pos(meta))

    def scale_toward(self, meta, c):
        return ast.ScaleEffect(target=c[0], mode="toward", base=c[1], factor=c[2],
                               pos=_pos(meta))

    def scale_away(self, meta, c):
        return ast.ScaleEffect(target=c[0], mode="away", base=c[1], factor=c[2],
                               pos=_pos(meta))

    def remove_effect(self, meta, c):
        return ast.RemoveEffect(name=str(c[0]), pos=_pos(meta))

    def add_effect(self, meta, c):
        coll, *rest = c
        bind = rest.pop()
        fields = [f for f in rest if f is not None]
        return ast.AddEffect(coll=coll, fields=fields, bind=bind, pos=_pos(meta))

    def bind(self, meta, c):
        return str(c[0])

    def field_init(self, meta, c):
        return ast.FieldInit(name=str(c[0]), value=c[1], pos=_pos(meta))

    def for_effect(self, meta, c):
        (var, index_var), coll, where, (block, body) = c
        return ast.ForEffect(var=var, index_var=index_var, coll=coll, where=where, body=body,
                             block=block, pos=_pos(meta))

    def loop_vars(self, meta, c):
        # `for i, t in C`: the first name is the index, the second the element.
        names = [str(x) for x in c if x is not None]
        if len(names) == 2:
            return names[1], names[0]
        return names[0], None

    def colon_body(self, meta, c):
        return False, list(c)

    def block_body(self, meta, c):
        return True, list(c)

    # ---- expressions -------------------------------------------------------------------
    def quant(self, meta, c):
        q, (var, index_var), coll, where, body = c
        return ast.Quant(quantifier=str(q), var=var, index_var=index_var, coll=coll,
                         where=where, body=body, pos=_pos(meta))

    def _bin(self, op, meta, c):
        return ast.Binary(op=op, left=c[0], right=c[1], pos=_pos(meta))

    def or_op(self, meta, c):
        return self._bin("or", meta, c)

    def and_op(self, meta, c):
        return self._bin("and", meta, c)

    def add_op(self, meta, c):
        return self._bin("+", meta, c)

    def sub_op(self, meta, c):
        return self._bin("-", meta, c)

    def mul_op(self, meta, c):
        return self._bin("*", meta, c)

    def div_op(self, meta, c):
        return self._bin("/", meta, c)

    def not_op(self, meta, c):
        return ast.Unary(op="not", operand=c[0], pos=_pos(meta))

    def neg_op(self, meta, c):
        operand = c[0]
        if isinstance(operand, ast.Num) and not isinstance(operand.value, bool):
            # Fold `-3` into a literal so the AST of `-3` matches a signed literal.
            return ast.Num(value=-operand.value, is_float=operand.is_float, pos=_pos(meta))
        return ast.Unary(op="-", operand=operand, pos=_pos(meta))

    def compare(self, meta, c):
        return ast.Compare(op=str(c[1]), left=c[0], right=c[2], pos=_pos(meta))

    def call(self, meta, c):
        name, *args = c
        return ast.Call(name=str(name), args=[a for a in args if a is not None],
                        pos=_pos(meta))

    def path(self, meta, c):
        root, *steps = c
        return ast.Path(root=str(root), root_pos=_tpos(root), steps=list(steps),
                        pos=_pos(meta))

    def path_field(self, meta, c):
        return ast.FieldStep(name=str(c[0]), pos=_tpos(c[0]))

    def path_index(self, meta, c):
        return ast.IndexStep(index=c[0], pos=_pos(meta))

    def number(self, meta, c):
        return _number(c[0])

    def bool_lit(self, meta, c):
        return ast.BoolLit(value=str(c[0]) == "true", pos=_pos(meta))

    def snum(self, meta, c):
        negative = len(c) == 2
        return _number(c[-1], negative=negative, pos=_pos(meta))

    # ---- settings ----------------------------------------------------------------------
    def fuzz_block(self, meta, c):
        return ast.FuzzBlock(settings=list(c), pos=_pos(meta))

    def setting(self, meta, c):
        name, value = c
        if isinstance(value, Token):
            if value.type == "STRING":
                value = ast.Str(value=_unquote(value), pos=_tpos(value))
            else:
                value = ast.Ident(name=str(value), pos=_tpos(value))
        return ast.Setting(name=str(name), value=value, pos=_pos(meta))


# Common mistakes → friendly messages (lark's match_examples picks the closest one).
_EXAMPLES: dict[str, list[str]] = {
    "an operation needs a quoted one-line description before its body: "
    'relax NAME "what it does" { ... }': [
        "relax a { }",
        "unrelax a { }",
        "relax a pick",
    ],
    "expected `{` to open the operation body": [
        'relax a "d" pick c from cars',
        'unrelax a "d" param x in 0..1',
    ],
    "a parameter needs a domain: `param x in 0..10`, `param d in (0.0, 1.0]` or "
    "`param k in {1, 2}`": [
        'relax a "d" { param x }',
        'relax a "d" { param x in }',
        'relax a "d" { param x 0..1 }',
    ],
    "`=` assigns; compare with `==`": [
        'relax a "d" { require x = 1 }',
        'relax a "d" { pick c from cars where c.x = 1 }',
    ],
    "a state variable needs a type: `x: int in 0..10`, `float in lo..hi`, `bool`, a record "
    "`{ ... }`, `list[N] of T` or `set[N] of { ... }`": [
        "state { x: }",
        "state { x }",
        "state { x: int }",
        "state { x: float }",
        "state { x: set of { a: bool } }",
        "state { x: list of bool }",
    ],
    "a range is written `lo..hi` (two dots)": [
        "state { x: int in 0...3 }",
        "state { x: int in 0 3 }",
        'relax a "d" { param x in 0...3 }',
    ],
    "`harder when` entries start with more, fewer, higher, lower or farther": [
        "harder when { cars }",
        "harder when { bigger cars }",
    ],
    "an effect is `x += e`, `x -= e`, `x = e`, `scale ...`, `for ...`, `remove c` or "
    "`add C { ... }`": [
        'relax a "d" { x *= 2 }',
        'relax a "d" { x + 1 }',
    ],
    "a setting is `NAME VALUE`, e.g. `inc_prob 0.8`": [
        "fuzz { inc_prob = 0.8 }",
        "fuzz { inc_prob: 0.8 }",
    ],
}


_TERMINAL_WORDS = {"NAME": "a name", "INT": "an integer", "FLOAT": "a number",
                   "STRING": "a quoted string", "AUGOP": "`+=`/`-=`", "COMPOP": "a comparison",
                   "QUANT": "`all`/`any`", "TRUE": "`true`", "FALSE": "`false`"}


def _expected_words(names: object) -> list[str]:
    """Terminal names → what a user would type (`}` rather than RBRACE)."""
    words = set()
    for name in names or []:
        if name in _TERMINAL_WORDS:
            words.add(_TERMINAL_WORDS[name])
            continue
        try:
            pattern = _lark().get_terminal(name).pattern
        except KeyError:
            words.add(name.lower())
            continue
        if pattern.type == "str":
            words.add(f"`{pattern.value}`")
        else:
            words.add(name.lower())
    return sorted(words)


def _describe(tok: Token | None) -> str:
    if tok is None:
        return "end of file"
    if tok.type == "$END":
        return "end of file"
    return repr(str(tok))


def _syntax_diag(err: UnexpectedInput, text: str, bag: DiagnosticBag) -> None:
    label = None
    try:
        label = err.match_examples(_lark().parse, _EXAMPLES, use_accepts=True)
    except Exception:
        label = None
    if isinstance(err, UnexpectedEOF) or (
        isinstance(err, UnexpectedToken) and err.token.type == "$END"
    ):
        lines = text.splitlines() or [""]
        pos = ast.Pos(line=len(lines), column=len(lines[-1]) + 1,
                      end_line=len(lines), end_column=len(lines[-1]) + 1)
        expected = _expected_words(getattr(err, "expected", None))
        msg = "unexpected end of file"
        if expected:
            msg += f"; expected one of {', '.join(expected[:10])}"
        bag.error("RLX102", msg, pos, help=label or "a block or statement is unfinished; "
                  "check for a missing `}`")
        return
    line = getattr(err, "line", 1) or 1
    col = getattr(err, "column", 1) or 1
    if isinstance(err, UnexpectedCharacters):
        ch = text[err.pos_in_stream] if 0 <= err.pos_in_stream < len(text) else "?"
        pos = ast.Pos(line=line, column=col, end_line=line, end_column=col + 1)
        bag.error("RLX103", f"unexpected character {ch!r}", pos,
                  help=label or "remove the character, or quote it inside a string")
        return
    tok = getattr(err, "token", None)
    end = col + max(1, len(str(tok))) if tok is not None else col + 1
    pos = ast.Pos(line=line, column=col, end_line=line, end_column=end)
    expected = _expected_words(getattr(err, "expected", None))
    msg = f"unexpected {_describe(tok)}"
    if expected and len(expected) <= 10:
        msg += f"; expected one of {', '.join(expected)}"
    bag.error("RLX101", msg, pos, help=label)


def parse_source(text: str, file: str = "<spec>", bag: DiagnosticBag | None = None,
                 positions: bool = True) -> tuple[ast.Spec | None, DiagnosticBag]:
    """Parse ``text``. Returns the AST (``None`` on a syntax error or a broken limit) and
    the diagnostics. Line breaks are normalised first (``lines.normalize_newlines``), so
    positions are those of ``normalize_newlines(text)``, which has the same lines and
    columns as ``text`` split by ``str.splitlines``. ``positions=False`` leaves the nodes'
    ``pos`` unset (tokens keep theirs), which parses faster: for comparing structure."""
    bag = bag or DiagnosticBag(file=file)
    if len(text) > MAX_SOURCE_BYTES:
        bag.error("RLX107", f"the spec has {len(text):,} characters; a spec may have at "
                  f"most {MAX_SOURCE_BYTES:,}", _START, help="split it into several specs")
        return None, bag
    text = normalize_newlines(text)
    try:
        tree = _lark(positions).parse(text)
    except UnexpectedInput as err:
        _syntax_diag(err, text, bag)
        return None, bag
    try:
        spec = _ToAst().build(tree)
    except SpecSyntaxError as err:
        bag.error(err.code, err.message, err.pos(), help=err.help)
        return None, bag
    except RecursionError:  # pragma: no cover - the builder does not recurse; last resort
        bag.error("RLX106", "the spec nests too deeply to be parsed", _START)
        return None, bag
    spec.comments = _scan_comments(text)
    return spec, bag


_START = ast.Pos(line=1, column=1, end_line=1, end_column=2)


def _scan_comments(text: str) -> list[ast.Comment]:
    """Comments with their positions (strings may contain '#', so skip those)."""
    out: list[ast.Comment] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        in_str = False
        i = 0
        while i < len(line):
            ch = line[i]
            if in_str:
                if ch == "\\":
                    i += 1
                elif ch == '"':
                    in_str = False
            elif ch == '"':
                in_str = True
            elif ch == "#":
                out.append(ast.Comment(line=lineno, column=i + 1, text=line[i:].rstrip()))
                break
            i += 1
    return out


def decode_source(data: bytes, bag: DiagnosticBag) -> str | None:
    """UTF-8 decode, or an RLX104 diagnostic at the first bad byte."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        before = data[: err.start].decode("utf-8", errors="replace")
        line, col = line_col(before, len(before))
        bag.error("RLX104", f"invalid UTF-8 byte 0x{data[err.start]:02x}",
                  ast.Pos(line=line, column=col, end_line=line, end_column=col + 1),
                  help="save the file as UTF-8")
        return None
    if text.startswith("\ufeff"):
        text = text[1:]
    if "\x00" in text:
        idx = text.index("\x00")
        line, col = line_col(text, idx)
        bag.error("RLX104", "NUL character in source",
                  ast.Pos(line=line, column=col, end_line=line, end_column=col + 1))
        return None
    return text


def parse_file(path: str | FsPath, display: str | None = None
               ) -> tuple[ast.Spec | None, DiagnosticBag, str | None]:
    """Read and parse a file; returns (spec, diagnostics, text). Raises
    ``inputs.InputFileError`` when ``path`` is not a readable regular file of at most
    ``MAX_SOURCE_BYTES``."""
    name = display or str(path)
    bag = DiagnosticBag(file=name)
    data = read_input_file(path, what="spec", max_bytes=MAX_SOURCE_BYTES)
    text = decode_source(data, bag)
    if text is None:
        return None, bag, None
    spec, bag = parse_source(text, name, bag)
    return spec, bag, text
