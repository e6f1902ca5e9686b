"""`# pifuzz: allow CODE` suppressions: scope, errors, unused ones, and the renderers.

A suppression is a deliberate decision the spec records next to the code it concerns, so
the rules are strict: it covers its own line, or the whole operation from the
operation's header line; it never hides an error; and one that covers nothing is itself
reported (RLX704), so suppressions cannot silently go stale.
"""

from __future__ import annotations

import json
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pifuzz_dsl.compiler.compile import CompileResult, compile_text
from pifuzz_dsl.language.diagnostics import Diagnostic, DiagnosticBag, render
from pifuzz_dsl.language.suppress import (
    UNSUPPRESSIBLE,
    apply_suppressions,
    find_suppressions,
)

ROOT = Path(__file__).resolve().parents[2]
BROKEN = ROOT / "tests" / "fixtures" / "specs" / "broken"
BASE = (ROOT / "tests" / "fixtures" / "specs" / "fixed" / "rlx701_unused_parameter.relax"
        ).read_text(encoding="utf-8")
SPARE = "  param spare in 0..1\n"  # an unused parameter: warning RLX701
WITH_SPARE = BASE.replace("  param lane in 0..1\n", "  param lane in 0..1\n" + SPARE)
SPARE_LINE = 15
HEADER = 'unrelax add_car "add a car ahead" {'


def compile_(text: str) -> CompileResult:
    return compile_text(text, "s.relax")


def codes(r: CompileResult) -> list[tuple[str, int]]:
    return [(d.code, d.line) for d in r.bag.sorted()]


def test_the_unsuppressed_spec_warns() -> None:
    r = compile_(WITH_SPARE)
    assert codes(r) == [("RLX701", SPARE_LINE)]
    assert r.ok


def test_allow_on_the_line_suppresses_it() -> None:
    r = compile_(WITH_SPARE.replace(SPARE, SPARE.rstrip("\n") + "  # pifuzz: allow RLX701\n"))
    assert codes(r) == []
    assert [(d.code, d.line, d.suppressed) for d in r.bag.suppressed] == [
        ("RLX701", SPARE_LINE, True)]
    assert r.ok


def test_allow_on_the_header_line_covers_the_operation() -> None:
    text = WITH_SPARE.replace(HEADER, HEADER + "  # pifuzz: allow RLX701 -- kept for later")
    r = compile_(text)
    assert codes(r) == []
    assert [d.code for d in r.bag.suppressed] == ["RLX701"]


def test_allow_on_another_line_does_not_and_is_reported_unused() -> None:
    text = WITH_SPARE.replace("  remove c\n", "  remove c  # pifuzz: allow RLX701\n")
    r = compile_(text)
    assert codes(r) == [("RLX704", 10), ("RLX701", SPARE_LINE)]
    note = r.bag.sorted()[0]
    assert note.severity == "note"
    assert note.column == len("  remove c  # pifuzz: allow ") + 1
    assert "no RLX701 on this line" in note.message


def test_allow_in_one_operation_does_not_cover_another() -> None:
    text = WITH_SPARE.replace('relax remove_car "remove a car ahead" {',
                              'relax remove_car "remove a car ahead" {  # pifuzz: allow RLX701')
    r = compile_(text)
    assert [c for c, _ in codes(r)] == ["RLX704", "RLX701"]
    assert "in operation `remove_car`" in r.bag.sorted()[0].message


def test_several_codes_comma_or_space_separated() -> None:
    for sep in (", ", ",", " "):
        text = WITH_SPARE.replace(SPARE, SPARE.rstrip("\n") +
                                  f"  # pifuzz: allow RLX701{sep}RLX503 why not\n")
        r = compile_(text)
        assert [d.code for d in r.bag.suppressed] == ["RLX701"]
        assert codes(r) == [("RLX704", SPARE_LINE)]  # RLX503 never fires there
        assert "RLX503" in r.bag.sorted()[0].message


def test_codes_are_case_insensitive_and_spacing_is_free() -> None:
    text = WITH_SPARE.replace(SPARE, SPARE.rstrip("\n") + "  #pifuzz:allow rlx701\n")
    assert codes(compile_(text)) == []


def test_errors_cannot_be_suppressed() -> None:
    text = (BROKEN / "rlx201_unknown_name.relax").read_text(encoding="utf-8")
    line = text.splitlines()[8]  # the line of RLX201 (9:35)
    assert "agent" in line and "#" not in line
    r = compile_(text.replace(line, line + "  # pifuzz: allow RLX201"))
    assert ("RLX201", 9) in codes(r)
    assert not r.bag.suppressed
    assert not r.ok
    note = next(d for d in r.bag.sorted() if d.code == "RLX704")
    assert "errors cannot be suppressed" in note.message


def test_unknown_code_and_missing_code_are_reported() -> None:
    r = compile_(WITH_SPARE.replace(SPARE, SPARE.rstrip("\n") + "  # pifuzz: allow RLX999\n"))
    assert codes(r) == [("RLX701", SPARE_LINE), ("RLX704", SPARE_LINE)]
    assert "there is no code RLX999" in r.bag.sorted()[1].message
    r = compile_(WITH_SPARE.replace(SPARE, SPARE.rstrip("\n") + "  # pifuzz: allow\n"))
    assert codes(r) == [("RLX701", SPARE_LINE), ("RLX704", SPARE_LINE)]
    assert "names no code" in r.bag.sorted()[1].message


def test_an_ordinary_comment_mentioning_pifuzz_is_not_a_suppression() -> None:
    text = WITH_SPARE.replace(SPARE, SPARE.rstrip("\n") + "  # see pifuzz: allow RLX701\n")
    assert codes(compile_(text)) == [("RLX701", SPARE_LINE)]


def test_a_string_holding_the_directive_is_not_a_suppression() -> None:
    text = WITH_SPARE.replace('"add a car ahead"', '"# pifuzz: allow RLX701"')
    assert codes(compile_(text)) == [("RLX701", SPARE_LINE)]


def test_dynamic_codes_are_judged_only_by_the_dynamic_check() -> None:
    text = BASE.replace(HEADER, HEADER + "  # pifuzz: allow RLX801")
    r = compile_(text)
    assert codes(r) == []  # compile alone cannot tell whether RLX801 would fire
    assert len(r.suppressions) == 1
    header_line = BASE.splitlines().index(HEADER) + 1
    dynamic = [Diagnostic(code="RLX801", severity="warning", message="counterexample",
                          line=header_line, column=9, file="s.relax")]
    kept = apply_suppressions(r.bag, r.suppressions, extra=dynamic)
    assert kept == []
    assert [d.code for d in r.bag.suppressed] == ["RLX801"]
    assert codes(r) == []


def test_an_unused_dynamic_allow_is_reported_once_the_check_ran() -> None:
    text = BASE.replace(HEADER, HEADER + "  # pifuzz: allow RLX801")
    r = compile_(text)
    kept = apply_suppressions(r.bag, r.suppressions, extra=[])
    assert kept == []
    assert [c for c, _ in codes(r)] == ["RLX704"]
    apply_suppressions(r.bag, r.suppressions, extra=[])  # judged once, not twice
    assert [c for c, _ in codes(r)] == ["RLX704"]


def test_find_suppressions_scopes() -> None:
    from pifuzz_dsl.language.parser import parse_source

    text = WITH_SPARE.replace(HEADER, HEADER + "  # pifuzz: allow RLX701, RLX503").replace(
        "  remove c\n", "  remove c  # pifuzz: allow RLX702\n")
    spec, _ = parse_source(text, "s.relax")
    assert spec is not None
    sups, bad = find_suppressions(spec)
    assert not bad
    end = text.splitlines().index("}", 12) + 1  # the line closing add_car
    assert [(s.code, s.first_line, s.last_line, s.operation) for s in sups] == [
        ("RLX702", 10, 10, None), ("RLX701", 12, end, "add_car"),
        ("RLX503", 12, end, "add_car")]


# ---- renderers ---------------------------------------------------------------------------

def _suppressed_result() -> tuple[list[Diagnostic], dict[str, str]]:
    text = WITH_SPARE.replace(SPARE, SPARE.rstrip("\n") + "  # pifuzz: allow RLX701\n")
    r = compile_(text)
    return sorted(r.bag.items + r.bag.suppressed, key=lambda d: (d.line, d.column)), {
        r.file: r.text or ""}


def test_human_formats_do_not_print_suppressed_diagnostics() -> None:
    diags, sources = _suppressed_result()
    assert [d.suppressed for d in diags] == [True]
    for fmt in ("concise", "full", "github"):
        assert render(diags, fmt, sources) == "", fmt


def test_json_marks_suppressed_diagnostics() -> None:
    diags, sources = _suppressed_result()
    data = json.loads(render(diags, "json", sources))
    assert [(d["code"], d["suppressed"]) for d in data] == [("RLX701", True)]


def test_sarif_gives_suppressed_results_a_suppressions_entry() -> None:
    diags, sources = _suppressed_result()
    unsuppressed = compile_(WITH_SPARE).bag.sorted()
    run = json.loads(render(diags + unsuppressed, "sarif", sources))["runs"][0]
    results = run["results"]
    assert [r["ruleId"] for r in results] == ["RLX701", "RLX701"]
    assert results[0]["suppressions"] == [{"kind": "inSource",
                                           "justification": "# pifuzz: allow RLX701"}]
    assert "suppressions" not in results[1]
    assert [r["id"] for r in run["tool"]["driver"]["rules"]] == ["RLX701"]


def test_notes_render_as_notes() -> None:
    bag = DiagnosticBag(file="n.relax")
    bag.note("RLX704", "unused", None)
    assert render(bag.items, "full").startswith("note[RLX704]: unused")
    assert render(bag.items, "github").startswith("::notice ")
    sarif = json.loads(render(bag.items, "sarif"))
    assert sarif["runs"][0]["results"][0]["level"] == "note"


# ---- property: allowing every warning where it is leaves exactly the errors --------------

BROKEN_FILES = sorted(BROKEN.glob("*.relax"))


@settings(derandomize=True, max_examples=80, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(BROKEN_FILES))
def test_allowing_each_warning_on_its_line_silences_exactly_it(path: Path) -> None:
    """Over the broken corpus: for every line with warnings (and no comment yet), allow its
    codes there. Exactly those diagnostics become suppressed; errors and the rest stay."""
    data = path.read_bytes()
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        return
    before = compile_text(text, path.name)
    lines = text.splitlines()
    by_line: dict[int, set[str]] = {}
    for d in before.bag.sorted():
        if (d.severity != "error" and d.code not in UNSUPPRESSIBLE and d.line <= len(lines)
                and "#" not in lines[d.line - 1]):
            by_line.setdefault(d.line, set()).add(d.code)
    for line, found in by_line.items():
        lines[line - 1] += "  # pifuzz: allow " + ", ".join(sorted(found))
    after = compile_text("\n".join(lines) + "\n", path.name)

    def key(ds: list[Diagnostic]) -> list[tuple[str, int, int]]:
        return sorted((d.code, d.line, d.column) for d in ds)

    moved = [d for d in before.bag.sorted()
             if d.severity != "error" and d.code not in UNSUPPRESSIBLE and d.line in by_line]
    assert key(after.bag.suppressed) == key(moved)
    assert key(after.bag.items) == key([d for d in before.bag.sorted() if d not in moved])
    assert after.ok == before.ok


def test_an_unchecked_operation_cannot_be_accepted_by_a_comment() -> None:
    """`lint --strict` passing means every operation is proven: a spec's own comment
    cannot hide that one opted out (red-team finding: `unchecked` + allow RLX404)."""
    text = (BROKEN / "rlx404_unchecked_operation.relax").read_text(encoding="utf-8")
    header = next(line for line in text.splitlines() if "unchecked" in line)
    r = compile_(text.replace(header, header + "  # pifuzz: allow RLX404"))
    assert "RLX404" in [code for code, _ in codes(r)]
    assert not r.bag.suppressed
    note = next(d for d in r.bag.sorted() if d.code == "RLX704")
    assert "cannot be suppressed" in note.message
