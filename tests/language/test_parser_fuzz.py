"""Property tests: no input makes the compiler raise; it always answers with diagnostics.

A spec is user input, and the CLI promises a diagnostic with a code and a position, never
a traceback. Inputs are random bytes and text, and mutations of the shipped specs (spans
deleted, duplicated or swapped, grammar tokens inserted), which reach far deeper into the
checker than random text does. Derandomised, so a failure reproduces on every run.
"""

from __future__ import annotations

import re
import tempfile
from functools import cache
from pathlib import Path

import typer
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from pifuzz_dsl.compiler.compile import CompileResult, compile_bytes, compile_text
from pifuzz_dsl.language.diagnostics import CODES

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = [p.read_text(encoding="utf-8") for p in sorted((ROOT / "specs").glob("*.relax"))]
_CODE = re.compile(r"RLX\d{3}")

FUZZ = settings(derandomize=True, max_examples=300, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow])
CLI = settings(derandomize=True, max_examples=30, deadline=None, database=None,
               suppress_health_check=[HealthCheck.too_slow])


def _grammar_tokens() -> list[str]:
    """Every quoted literal of the grammar (keywords and punctuation), plus a few values."""
    text = (ROOT / "grammars" / "relax.lark").read_text(encoding="utf-8")
    literals = sorted(set(re.findall(r'"((?:[^"\\]|\\.)+)"', text)))
    return [*literals, "0", "1", "99", "0.5", "-1", "1e9", '"s"', "x", "cars", "ego",
            "terrain", "\n", "#c\n", "[*]", "__", "ego.cell"]


TOKENS = _grammar_tokens()


def check_result(r: CompileResult, n_lines: int) -> None:
    """The contract every compile result keeps, whatever the input."""
    diags = r.bag.sorted()
    lines = r.text.split("\n") if r.text is not None else None
    assert r.ok == (not r.bag.has_errors)
    if not r.ok:
        assert diags, "a failed compilation must say why"
    for d in diags:
        assert _CODE.fullmatch(d.code), d.code
        assert d.code in CODES, d.code
        assert d.severity in ("error", "warning", "note")
        assert 1 <= d.line <= n_lines + 1, (d.code, d.line, n_lines)
        assert d.column >= 1, (d.code, d.column)
        if lines is not None and d.line <= len(lines):
            # a column may point just past the last character (end of file, end of line)
            assert d.column <= len(lines[d.line - 1]) + 1, (d.code, d.line, d.column)
        assert isinstance(d.message, str) and d.message


def _n_lines(text: str | bytes) -> int:
    nl = "\n" if isinstance(text, str) else b"\n"
    return text.count(nl) + 1  # type: ignore[arg-type]


@st.composite
def mutated_spec(draw: st.DrawFn) -> str:
    """A shipped spec with 1..4 random span edits or token insertions."""
    text = draw(st.sampled_from(SHIPPED))
    for _ in range(draw(st.integers(1, 4))):
        n = len(text)
        i = draw(st.integers(0, n))
        j = draw(st.integers(i, min(n, i + 80)))
        kind = draw(st.sampled_from(["delete", "duplicate", "swap", "insert", "insert"]))
        if kind == "delete":
            text = text[:i] + text[j:]
        elif kind == "duplicate":
            text = text[:j] + text[i:j] + text[j:]
        elif kind == "swap":
            k = draw(st.integers(j, n))
            m = draw(st.integers(k, min(n, k + 80)))
            text = text[:i] + text[k:m] + text[j:k] + text[i:j] + text[m:]
        else:
            tok = draw(st.sampled_from(TOKENS))
            sep = draw(st.sampled_from(["", " ", "\n"]))
            text = text[:i] + sep + tok + sep + text[i:]
    return text


@FUZZ
@given(st.binary(max_size=400))
def test_random_bytes_never_raise(data: bytes) -> None:
    check_result(compile_bytes(data, "fuzz.relax"), _n_lines(data))


@FUZZ
@given(st.text(max_size=200))
def test_random_unicode_text_never_raises(text: str) -> None:
    check_result(compile_text(text, "fuzz.relax"), _n_lines(text))


@FUZZ
@given(st.lists(st.sampled_from([*TOKENS, " ", "\t", "é", "\x00", "\r", "$"]) | st.characters(),
                max_size=60).map("".join))
def test_random_text_never_raises(text: str) -> None:
    check_result(compile_text(text, "fuzz.relax"), _n_lines(text))


@FUZZ
@given(st.lists(st.sampled_from(TOKENS), max_size=40).map(" ".join))
def test_random_token_streams_never_raise(text: str) -> None:
    check_result(compile_text(text, "fuzz.relax"), _n_lines(text))


@FUZZ
@given(mutated_spec())
def test_mutated_specs_never_raise(text: str) -> None:
    check_result(compile_text(text, "mutant.relax"), _n_lines(text))
    data = text.encode("utf-8")
    check_result(compile_bytes(data, "mutant.relax"), _n_lines(data))


def test_mutation_strategy_reaches_the_checker() -> None:
    """The mutation test is only worth its time if many mutants parse and get checked."""
    parsed = 0

    @settings(derandomize=True, max_examples=100, deadline=None, database=None)
    @given(mutated_spec())
    def count(text: str) -> None:
        nonlocal parsed
        parsed += compile_text(text, "m.relax").spec is not None

    count()
    assert parsed >= 20


@cache
def _app() -> typer.Typer:
    """The CLI app, imported lazily: it pulls in the engine, which the other tests skip."""
    from pifuzz_dsl.cli.main import app

    return app


@CLI
@given(mutated_spec())
def test_cli_on_mutated_specs_exits_cleanly(text: str) -> None:
    runner = CliRunner()
    with tempfile.TemporaryDirectory() as tmp:
        spec = Path(tmp) / "mutant.relax"
        spec.write_text(text, encoding="utf-8")
        out = Path(tmp) / "out" / "ir.json"
        lint = runner.invoke(_app(), ["lint", "--format", "concise", str(spec)])
        assert lint.exit_code in (0, 1), lint.output
        assert lint.exception is None or isinstance(lint.exception, SystemExit)
        assert "Traceback" not in lint.output
        comp = runner.invoke(_app(), ["compile", str(spec), "-o", str(out)])
        assert comp.exit_code in (0, 1), comp.output
        assert comp.exception is None or isinstance(comp.exception, SystemExit)
        assert "Traceback" not in comp.output
        assert out.exists() == (comp.exit_code == 0)
        if lint.exit_code == 1:
            assert comp.exit_code == 1  # lint found an error, so compile must refuse
