"""Parse .relax source text into the typed AST, or into diagnostics.

lark's LALR parser with the contextual lexer and ``propagate_positions``; one Transformer
method per grammar rule builds the pydantic node. Nothing here raises on user input:
``parse_source`` returns ``(spec | None, diagnostics)``. Syntax errors are mapped to
friendly messages with ``UnexpectedInput.match_examples``; an exception raised inside a
Transformer method arrives wrapped in ``VisitError`` and is unwrapped so the user sees
the original message at its position.
"""

from __future__ import annotations

import functools
from importlib import resources
from pathlib import Path as FsPath
from typing import Any

from lark import Lark, Token, Transformer, v_args
from lark.exceptions import (
    UnexpectedCharacters,
    UnexpectedEOF,
    UnexpectedInput,
    UnexpectedToken,
    VisitError,
)

from pifuzz_dsl.language import ast
from pifuzz_dsl.language.diagnostics import DiagnosticBag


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


@functools.lru_cache(maxsize=1)
def _lark() -> Lark:
    return Lark(
        grammar_text(),
        parser="lalr",
        lexer="contextual",
        propagate_positions=True,
        maybe_placeholders=True,
    )


class SpecSyntaxError(Exception):
    """Raised inside the transformer for a construct the grammar admits but the AST cannot
    represent (e.g. an integer literal too large); carries the offending token."""

    def __init__(self, message: str, token: Any, code: str = "RLX101") -> None:
        super().__init__(message)
        self.message = message
        self.token = token
        self.code = code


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


@v_args(meta=True)
class _ToAst(Transformer):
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


def parse_source(text: str, file: str = "<spec>",
                 bag: DiagnosticBag | None = None) -> tuple[ast.Spec | None, DiagnosticBag]:
    """Parse ``text``. Returns the AST (``None`` on a syntax error) and the diagnostics."""
    bag = bag or DiagnosticBag(file=file)
    try:
        tree = _lark().parse(text)
    except UnexpectedInput as err:
        _syntax_diag(err, text, bag)
        return None, bag
    comments = _scan_comments(text)
    transformer = _ToAst()
    try:
        spec = transformer.transform(tree)
    except VisitError as err:
        orig = err.orig_exc
        if isinstance(orig, SpecSyntaxError):
            tok = orig.token
            bag.error(orig.code, orig.message, _tpos(tok) if isinstance(tok, Token) else None)
            return None, bag
        raise orig from None
    spec.comments = comments
    return spec, bag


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
        before = data[: err.start]
        line = before.count(b"\n") + 1
        col = err.start - (before.rfind(b"\n") + 1) + 1
        bag.error("RLX104", f"invalid UTF-8 byte 0x{data[err.start]:02x}",
                  ast.Pos(line=line, column=col, end_line=line, end_column=col + 1),
                  help="save the file as UTF-8")
        return None
    if text.startswith("\ufeff"):
        text = text[1:]
    if "\x00" in text:
        idx = text.index("\x00")
        line = text.count("\n", 0, idx) + 1
        col = idx - (text.rfind("\n", 0, idx) + 1) + 1
        bag.error("RLX104", "NUL character in source",
                  ast.Pos(line=line, column=col, end_line=line, end_column=col + 1))
        return None
    return text


def parse_file(path: str | FsPath, display: str | None = None
               ) -> tuple[ast.Spec | None, DiagnosticBag, str | None]:
    """Read and parse a file; returns (spec, diagnostics, text)."""
    name = display or str(path)
    bag = DiagnosticBag(file=name)
    data = FsPath(path).read_bytes()
    text = decode_source(data, bag)
    if text is None:
        return None, bag, None
    spec, bag = parse_source(text, name, bag)
    return spec, bag, text
