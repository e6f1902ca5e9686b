"""The canonical layout of a .relax spec (``pifuzz fmt``).

One declaration or statement per line, two-space indentation, a blank line between
top-level blocks, minimal parentheses (by operator precedence), numbers printed so that
they parse back to the same value. Comments are kept: a comment on its own line stays
before the declaration or statement that follows it, a trailing comment stays at the end
of the line it was on (when two statements shared that line, it follows the first).
The property tests pin ``parse(format(parse(x))) == parse(x)`` (positions ignored).

``format_source`` also checks that on every run: it parses its own output and refuses
(``FormatResult.error``, the file left as it is) unless the program and its comments
come back unchanged, so that a formatter bug can never cost a user code. Every line
break is written as ``\n``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from pifuzz_dsl.language import ast
from pifuzz_dsl.language.diagnostics import Diagnostic, DiagnosticBag
from pifuzz_dsl.language.lines import normalize_newlines
from pifuzz_dsl.language.parser import decode_source, parse_source

INDENT = "  "
_PREC = {"or": 1, "and": 2, "not": 3, "compare": 4, "+": 5, "-": 5, "*": 6, "/": 6,
         "neg": 7}


@dataclass
class FormatResult:
    """``source``: the text as read (line breaks as they were, so that a file with
    ``\r\n`` counts as changed); ``text``: the formatted text, or ``None`` when the
    source does not parse (``diagnostics``) or the formatter could not reproduce its
    program (``error``)."""

    source: str | None
    text: str | None
    diagnostics: list[Diagnostic]
    error: str | None = None


def format_source(data: bytes | str, file: str = "<spec>") -> FormatResult:
    bag = DiagnosticBag(file=file)
    source = data if isinstance(data, str) else decode_source(data, bag)
    if source is None:
        return FormatResult(None, None, bag.sorted())
    text = normalize_newlines(source)
    spec, bag = parse_source(text, file, bag)
    if spec is None:
        return FormatResult(source, None, bag.sorted())
    out = format_spec(spec)
    # an unchanged text is trivially the same program (the common `fmt --check` in CI)
    problem = None if out == text else _verify(spec, out, file)
    if problem is not None:
        return FormatResult(source, None, [], error=problem)
    return FormatResult(source, out, [])


def _verify(spec: ast.Spec, out: str, file: str) -> str | None:
    """Why ``out`` is not a faithful layout of ``spec``, or ``None`` when it is."""
    again, _ = parse_source(out, file, positions=False)
    if again is None:
        return "the formatted text does not parse"
    if ast.structure_key(again) != ast.structure_key(spec):
        return "the formatted text means a different program"
    if [c.text for c in again.comments] != [c.text for c in spec.comments]:
        return "the formatted text does not keep every comment"
    return None


def number(n: ast.Num) -> str:
    if n.is_float:
        return repr(float(n.value))
    return str(int(n.value))


def string(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


def expr(e: Any, min_prec: int = 0) -> str:
    """``e`` as text, parenthesised when its precedence is below ``min_prec``."""
    if isinstance(e, ast.Num):
        return number(e)
    if isinstance(e, ast.BoolLit):
        return "true" if e.value else "false"
    if isinstance(e, ast.Path):
        return path(e)
    if isinstance(e, ast.Call):
        return f"{e.name}({', '.join(expr(a) for a in e.args)})"
    if isinstance(e, ast.Unary):
        if e.op == "not":
            out, prec = f"not {expr(e.operand, _PREC['not'])}", _PREC["not"]
        else:
            inner = expr(e.operand, _PREC["neg"])
            out, prec = f"-{inner}", _PREC["neg"]
    elif isinstance(e, ast.Binary) and _is_balanced_chain(e):
        prec = _PREC[e.op]
        terms = _chain_terms(e)
        first = terms[0]
        same = isinstance(first, ast.Binary) and first.op == e.op
        out = f" {e.op} ".join([expr(first, prec + 1 if same else prec),
                                *(expr(t, prec + 1) for t in terms[1:])])
    elif isinstance(e, ast.Binary):
        prec = _PREC[e.op]
        # `(a + ... + z) + y` with a balanced chain on the left: without the parentheses
        # its terms would join this chain when parsed back, and regroup differently
        left = e.left
        keep = isinstance(left, ast.Binary) and left.op == e.op and _is_balanced_chain(left)
        out = f"{expr(left, prec + 1 if keep else prec)} {e.op} {expr(e.right, prec + 1)}"
    elif isinstance(e, ast.Compare):
        prec = _PREC["compare"]
        out = f"{expr(e.left, prec + 1)} {e.op} {expr(e.right, prec + 1)}"
    elif isinstance(e, ast.Quant):
        prec = 0
        out = (f"{e.quantifier} {loop_vars(e.var, e.index_var)} in {path(e.coll)}"
               f"{where(e.where)}: {expr(e.body)}")
    else:  # pragma: no cover - the union is closed
        raise TypeError(type(e).__name__)
    return f"({out})" if prec < min_prec else out


def _is_balanced_chain(e: ast.Binary) -> bool:
    """Whether ``e`` is the top of a chain the parser grouped as a balanced tree."""
    return any(isinstance(c, ast.Binary) and c.balanced and c.op == e.op
               for c in (e.left, e.right))


def _chain_terms(top: ast.Binary) -> list[Any]:
    """The terms of a balanced chain in source order: the nodes below ``top`` reached
    through its ``balanced`` inner nodes (a term that is itself a chain is not one)."""
    terms: list[Any] = []
    todo: list[Any] = [top.right, top.left]
    while todo:
        node = todo.pop()
        if isinstance(node, ast.Binary) and node.balanced and node.op == top.op:
            todo += [node.right, node.left]
        else:
            terms.append(node)
    return terms


def path(p: ast.Path) -> str:
    out = p.root
    for s in p.steps:
        out += f".{s.name}" if isinstance(s, ast.FieldStep) else f"[{expr(s.index)}]"
    return out


def where(w: Any) -> str:
    return f" where {expr(w, 1)}" if w is not None else ""


def loop_vars(var: str, index_var: str | None) -> str:
    return f"{index_var}, {var}" if index_var else var


def type_text(t: Any) -> str:
    if isinstance(t, ast.IntTypeNode):
        return f"int in {number(t.lo)}..{number(t.hi)}"
    if isinstance(t, ast.FloatTypeNode):
        return f"float in {number(t.lo)}..{number(t.hi)}"
    if isinstance(t, ast.BoolTypeNode):
        return "bool"
    if isinstance(t, ast.RecordTypeNode):
        return "{ " + ", ".join(f"{f.name}: {type_text(f.type)}" for f in t.fields) + " }"
    if isinstance(t, ast.ListTypeNode):
        return f"list[{t.length}] of {type_text(t.element)}"
    if isinstance(t, ast.SetTypeNode):
        return f"set[{t.max_size}] of {type_text(t.element)}"
    raise TypeError(type(t).__name__)  # pragma: no cover


def literal(v: Any) -> str:
    if isinstance(v, ast.Num):
        return number(v)
    if isinstance(v, ast.Str):
        return string(v.value)
    if isinstance(v, ast.BoolLit):
        return "true" if v.value else "false"
    if isinstance(v, ast.Ident):
        return v.name
    raise TypeError(type(v).__name__)  # pragma: no cover


def domain_text(d: Any) -> str:
    if isinstance(d, ast.RangeDomain):
        return f"{number(d.lo)}..{number(d.hi)}"
    if isinstance(d, ast.IntervalDomain):
        return (f"{'(' if d.lo_open else '['}{number(d.lo)}, {number(d.hi)}"
                f"{')' if d.hi_open else ']'}")
    return "{" + ", ".join(literal(v) for v in d.values) + "}"


class _Writer:
    def __init__(self, comments: list[ast.Comment]) -> None:
        self.comments = sorted(comments, key=lambda c: (c.line, c.column))
        self.i = 0
        self.out: list[str] = []

    def lead(self, line: int, depth: int) -> None:
        while self.i < len(self.comments) and self.comments[self.i].line < line:
            self.out.append(INDENT * depth + self.comments[self.i].text)
            self.i += 1

    def emit(self, text: str, depth: int, line: int | None) -> None:
        if line is not None:
            self.lead(line, depth)
        suffix = ""
        if (line is not None and self.i < len(self.comments)
                and self.comments[self.i].line == line):
            suffix = "  " + self.comments[self.i].text
            self.i += 1
        self.out.append(INDENT * depth + text + suffix)

    def blank(self) -> None:
        if self.out and self.out[-1] != "":
            self.out.append("")

    def rest(self) -> None:
        while self.i < len(self.comments):
            self.out.append(self.comments[self.i].text)
            self.i += 1


def _line(node: Any) -> int | None:
    pos = getattr(node, "pos", None)
    return pos.line if pos is not None else None


def _end(node: Any) -> int | None:
    pos = getattr(node, "pos", None)
    return pos.end_line if pos is not None else None


def format_spec(spec: ast.Spec) -> str:
    w = _Writer(spec.comments)
    header = (ast.DomainDecl, ast.EnvDecl, ast.AdapterDecl, ast.PolicyDecl)
    prev: Any = None
    for item in spec.items:
        if prev is not None and not (isinstance(item, header) and isinstance(prev, header)):
            w.blank()
        _item(w, item)
        prev = item
    w.rest()
    return "\n".join(w.out).rstrip("\n") + "\n"


def _close(w: _Writer, node: Any, depth: int) -> None:
    end = _end(node)
    if end is not None:
        w.lead(end, depth + 1)
    w.emit("}", depth, end if end is not None and end != _line(node) else None)


def _item(w: _Writer, it: Any) -> None:
    line = _line(it)
    if isinstance(it, ast.DomainDecl):
        w.emit(f"domain {it.name}", 0, line)
    elif isinstance(it, ast.EnvDecl):
        w.emit(f"env {string(it.env_id)}", 0, line)
    elif isinstance(it, ast.PolicyDecl):
        w.emit(f"policy {string(it.path)}", 0, line)
    elif isinstance(it, ast.AdapterDecl):
        text = f"adapter {string(it.target)}"
        if it.has_braces:
            kw = ", ".join(f"{k.name}: {literal(k.value)}" for k in it.kwargs)
            text += " { " + kw + " }" if kw else " {}"
        w.emit(text, 0, line)
    elif isinstance(it, ast.StateBlock):
        w.emit("state {", 0, line)
        for v in it.variables:
            w.emit(f"{v.name}: {type_text(v.type)}", 1, _line(v))
        _close(w, it, 0)
    elif isinstance(it, ast.HarderBlock):
        w.emit("harder when {", 0, line)
        for h in it.items:
            text = f"{h.direction} {h.ref.text()}"
            if h.baseline is not None:
                text += f" from {number(h.baseline)}"
            w.emit(text, 1, _line(h))
        _close(w, it, 0)
    elif isinstance(it, ast.OpDecl):
        head = f"{it.direction} {it.name} {string(it.description)}"
        if it.unchecked:
            head += " unchecked"
        w.emit(head + " {", 0, line)
        for s in it.body:
            _stmt(w, s, 1)
        _close(w, it, 0)
    elif isinstance(it, ast.FuzzBlock):
        w.emit("fuzz {", 0, line)
        for s in it.settings:
            w.emit(f"{s.name} {literal(s.value)}", 1, _line(s))
        _close(w, it, 0)


def _stmt(w: _Writer, s: Any, depth: int) -> None:
    line = _line(s)
    if isinstance(s, ast.ForEffect):
        head = f"for {loop_vars(s.var, s.index_var)} in {path(s.coll)}{where(s.where)}"
        if not s.block and len(s.body) == 1:
            w.emit(f"{head}: {_effect_inline(s.body[0])}", depth, line)
            return
        w.emit(head + " {", depth, line)
        for sub in s.body:
            _stmt(w, sub, depth + 1)
        _close(w, s, depth)
        return
    w.emit(_effect_inline(s), depth, line)


def _effect_inline(s: Any) -> str:
    if isinstance(s, ast.ParamStmt):
        return f"param {s.name} in {domain_text(s.domain)}"
    if isinstance(s, ast.PickStmt):
        return f"pick {s.name} from {path(s.coll)}{where(s.where)}"
    if isinstance(s, ast.RequireStmt):
        return f"require {expr(s.cond)}"
    if isinstance(s, ast.AugEffect):
        return f"{path(s.target)} {s.op} {expr(s.value)}"
    if isinstance(s, ast.AssignEffect):
        return f"{path(s.target)} = {expr(s.value)}"
    if isinstance(s, ast.ScaleEffect):
        how = "toward" if s.mode == "toward" else "away from"
        return f"scale {path(s.target)} {how} {expr(s.base)} by {expr(s.factor)}"
    if isinstance(s, ast.RemoveEffect):
        return f"remove {s.name}"
    if isinstance(s, ast.AddEffect):
        fields = ", ".join(f"{f.name}: {expr(f.value)}" for f in s.fields)
        text = f"add {path(s.coll)} {{ {fields} }}" if fields else f"add {path(s.coll)} {{}}"
        return text + (f" as {s.bind}" if s.bind else "")
    if isinstance(s, ast.ForEffect):
        head = f"for {loop_vars(s.var, s.index_var)} in {path(s.coll)}{where(s.where)}"
        if s.block:
            return head + " { " + " ".join(_effect_inline(b) for b in s.body) + " }"
        return f"{head}: {_effect_inline(s.body[0])}"
    raise TypeError(type(s).__name__)  # pragma: no cover
