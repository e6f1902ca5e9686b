"""One line model everywhere: a diagnostic's line:col is right whatever the line endings.

The rule (``pifuzz_dsl.language.lines``): every break ``str.splitlines`` knows ends a line.
The property: rewriting a spec's line breaks — any mix of ``\\n``, ``\\r\\n``, ``\\r``,
U+2028, U+0085, ``\\v``, ``\\f``, ... — changes no diagnostic's code or position, each
position points at the same text in the rewritten file (split the way an editor, and
``str.splitlines``, split it), and the caret frame shows that text.
"""

from __future__ import annotations

import re
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pifuzz_dsl.compiler.compile import compile_bytes, compile_text
from pifuzz_dsl.language import ast
from pifuzz_dsl.language.diagnostics import Diagnostic, render
from pifuzz_dsl.language.lines import LINE_BREAKS, line_col, normalize_newlines
from pifuzz_dsl.language.parser import decode_source, parse_source

ROOT = Path(__file__).resolve().parents[2]
FIXTURES = ROOT / "tests" / "fixtures" / "specs"
BROKEN = sorted((FIXTURES / "broken").glob("*.relax"))
SEEDS = BROKEN + sorted((FIXTURES / "valid").glob("*.relax")) + sorted(
    (ROOT / "specs").glob("*.relax"))
BREAKS = ["\n", "\r\n", "\r", "\u2028", "\u2029", "\x85", "\x0b", "\x0c", "\x1c", "\x1d",
          "\x1e"]
PROPS = settings(derandomize=True, max_examples=120, deadline=None, database=None,
                 suppress_health_check=[HealthCheck.too_slow])


def test_the_break_set_is_the_one_splitlines_uses() -> None:
    for cp in range(0x10000):
        ch = chr(cp)
        splits = len(f"a{ch}b".splitlines()) == 2
        assert splits == (ch in LINE_BREAKS), hex(cp)
    assert set(BREAKS) - {"\r\n"} == set(LINE_BREAKS)


@st.composite
def relined(draw: st.DrawFn) -> tuple[Path, bytes, bytes]:
    """A seed file, and the same file with each line break replaced by a random one."""
    path = draw(st.sampled_from(SEEDS))
    data = path.read_bytes()
    lines = data.split(b"\n")
    out = [lines[0]]
    for line in lines[1:]:
        out.append(draw(st.sampled_from(BREAKS)).encode("utf-8"))
        out.append(line)
    return path, data, b"".join(out)


def _where(d: Diagnostic, text: str) -> str:
    """The text a diagnostic points at (to the end of its line, or just past it)."""
    lines = text.splitlines()
    if d.line > len(lines):
        return "<after the last line>"
    return lines[d.line - 1][d.column - 1:]


@PROPS
@given(relined())
def test_positions_do_not_depend_on_line_endings(case: tuple[Path, bytes, bytes]) -> None:
    path, original, variant = case
    a = compile_bytes(original, path.name)
    b = compile_bytes(variant, path.name)
    key = [(d.code, d.line, d.column, d.end_line, d.end_column) for d in a.bag.sorted()]
    assert [(d.code, d.line, d.column, d.end_line, d.end_column)
            for d in b.bag.sorted()] == key
    if a.text is None:  # not UTF-8: the bad byte's position must still agree
        return
    assert b.text is not None
    variant_text = variant.decode("utf-8")
    for da, db in zip(a.bag.sorted(), b.bag.sorted(), strict=True):
        assert _where(db, variant_text) == _where(da, a.text), da
    # the caret frame (rendered from the text as read) shows the same line and caret
    frames_a = render(a.bag.sorted(), "full", {path.name: a.text})
    frames_b = render(b.bag.sorted(), "full", {path.name: variant_text})
    assert frames_b == frames_a


@PROPS
@given(relined())
def test_the_ast_is_the_same_positions_included(case: tuple[Path, bytes, bytes]) -> None:
    path, original, variant = case
    if path.parent.name == "broken":
        return
    a, _ = parse_source(original.decode("utf-8"), path.name)
    b, _ = parse_source(variant.decode("utf-8"), path.name)
    assert a is not None and b is not None
    assert b.model_dump() == a.model_dump()


@PROPS
@given(relined(), st.data())
def test_a_misplaced_token_is_found_on_its_line(case: tuple[Path, bytes, bytes],
                                                data: st.DataObject) -> None:
    """Put a character the lexer rejects at a random line start: RLX103 names that line
    and column 1, whatever the line breaks before it."""
    path, _, variant = case
    text = variant.decode("utf-8", errors="replace")
    if path.parent.name == "broken" or "\ufffd" in text:
        return
    lines = text.splitlines(keepends=True)
    i = data.draw(st.integers(0, len(lines) - 1))
    lines[i] = "$" + lines[i]
    r = compile_text("".join(lines), path.name)
    first = r.bag.sorted()[0]
    assert (first.code, first.line, first.column) == ("RLX103", i + 1, 1)


@PROPS
@given(st.lists(st.sampled_from(["a", "b", " ", "\t", "é", *BREAKS]), max_size=60).map("".join),
       st.data())
def test_line_col_agrees_with_splitlines(text: str, data: st.DataObject) -> None:
    if not text:
        return
    index = data.draw(st.integers(0, len(text) - 1))
    if text[index] in LINE_BREAKS:
        return
    line, col = line_col(text, index)
    assert text.splitlines()[line - 1][col - 1] == text[index]
    assert normalize_newlines(text).split("\n")[line - 1][col - 1] == text[index]
    assert normalize_newlines(normalize_newlines(text)) == normalize_newlines(text)


def test_decode_positions_follow_the_line_model() -> None:
    """RLX104's position (found before parsing) uses the same rule as the parser."""
    from pifuzz_dsl.language.diagnostics import DiagnosticBag

    for brk in BREAKS:
        bag = DiagnosticBag()
        assert decode_source(f"domain x{brk}env \"é".encode() + b"\xff", bag) is None
        assert [(d.line, d.column) for d in bag.items] == [(2, 7)], repr(brk)
        bag = DiagnosticBag()
        assert decode_source(f"a{brk}{brk}bc\x00".encode(), bag) is None
        assert [(d.line, d.column) for d in bag.items] == [(3, 3)], repr(brk)


def test_a_string_cannot_hold_a_line_break_of_any_kind() -> None:
    for brk in BREAKS:
        r = compile_text(f'domain x\nenv "a{brk}b"\n', "s.relax")
        assert r.bag.has_errors, repr(brk)
        assert r.bag.sorted()[0].line == 2


def test_comment_ends_at_any_line_break() -> None:
    """The bug behind fmt losing CR-only files: a comment ran to the end of the file."""
    text = "domain highway\r# a comment\rpolicy \"p.zip\"\r"
    spec, bag = parse_source(text, "c.relax")
    assert spec is not None, bag.items
    assert [type(i).__name__ for i in spec.items] == ["DomainDecl", "PolicyDecl"]
    assert [(c.line, c.text) for c in spec.comments] == [(2, "# a comment")]
    assert isinstance(spec.items[1], ast.PolicyDecl) and spec.items[1].pos is not None
    assert spec.items[1].pos.line == 3


def test_no_break_is_left_for_lark() -> None:
    """After normalisation only "\\n" remains, the one break the grammar knows."""
    text = "".join(BREAKS) * 3
    assert set(normalize_newlines(text)) == {"\n"}
    assert re.fullmatch("\n+", normalize_newlines(text))
    assert normalize_newlines(text).count("\n") == len(text.splitlines())
