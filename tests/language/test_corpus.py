"""The spec corpus: every broken file reports its code, every valid file compiles cleanly.

The broken corpus has one file per diagnostic code (the code is the file name's prefix),
so a regression that silences a check, or moves a diagnostic off its construct, shows up
here. ``.expected`` files pin the complete set of ``line:col CODE`` of a broken file,
positions verified by hand against the source. The valid corpus plus the shipped specs
must compile without errors, deterministically, and every diagnostics renderer must
produce well-formed output for them.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from pifuzz_dsl.compiler.compile import CompileResult, canonical_json, compile_path
from pifuzz_dsl.language.diagnostics import (
    CODES,
    DYNAMIC_CODES,
    FORMATS,
    GENERATED_CODES,
    Diagnostic,
    render,
)

ROOT = Path(__file__).resolve().parents[2]
BROKEN_DIR = ROOT / "tests" / "fixtures" / "specs" / "broken"
VALID_DIR = ROOT / "tests" / "fixtures" / "specs" / "valid"
SHIPPED = sorted((ROOT / "specs").glob("*.relax"))
BROKEN = sorted(BROKEN_DIR.glob("*.relax"))
VALID = sorted(VALID_DIR.glob("*.relax"))
EXPECTED = sorted(BROKEN_DIR.glob("*.expected"))
_CODE_PREFIX = re.compile(r"^(rlx\d{3})_", re.IGNORECASE)


def _ids(paths: list[Path]) -> list[str]:
    return [p.stem for p in paths]


def _compile(path: Path) -> CompileResult:
    """Compile with a display name relative to the repo, independent of the cwd."""
    return compile_path(path, display=path.relative_to(ROOT).as_posix())


def _code_of(path: Path) -> str:
    m = _CODE_PREFIX.match(path.name)
    assert m, f"{path.name}: a broken file's name must start with its code, e.g. rlx101_"
    return m.group(1).upper()


def _positions(diags: list[Diagnostic]) -> set[str]:
    return {f"{d.line}:{d.column} {d.code}" for d in diags}


def test_corpora_are_not_empty() -> None:
    """Guards the parametrised tests below against silently running over nothing."""
    assert len(BROKEN) >= 40
    assert 4 <= len(VALID) <= 6
    assert len(SHIPPED) >= 4
    assert len(EXPECTED) >= 11


def test_every_code_has_a_broken_file() -> None:
    """A code nobody can trigger from a file is either dead or untested. Codes only
    `lint --dynamic` reports have theirs under dynamic/ (tests/cli/test_dynamic_lint.py
    runs them): the static compiler must not report them. The limits whose trigger is too
    big to keep as a file (GENERATED_CODES) are tested in test_limits.py."""
    covered = {_code_of(p) for p in BROKEN}
    stored = set(CODES) - DYNAMIC_CODES - GENERATED_CODES
    assert covered == stored, sorted(stored ^ covered)
    dynamic = ROOT / "tests" / "fixtures" / "specs" / "dynamic"
    for code in DYNAMIC_CODES:
        for kind in ("broken", "fixed"):
            assert list((dynamic / kind).glob(f"{code.lower()}_*.relax")), (code, kind)


@pytest.mark.parametrize("path", BROKEN, ids=_ids(BROKEN))
def test_broken_file_reports_its_code(path: Path) -> None:
    code = _code_of(path)
    diags = _compile(path).bag.sorted()
    hits = [d for d in diags if d.code == code]
    assert hits, f"{path.name}: expected {code}, got {sorted(_positions(diags))}"
    n_lines = len(path.read_bytes().splitlines())
    for d in diags:
        assert re.fullmatch(r"RLX\d{3}", d.code)
        assert d.code in CODES
        assert d.severity in ("error", "warning", "note")
        assert d.line >= 1 and d.column >= 1
        assert d.line <= n_lines + 1
        assert d.file == path.relative_to(ROOT).as_posix()


@pytest.mark.parametrize("path", BROKEN, ids=_ids(BROKEN))
def test_broken_file_severity_matches_compile_outcome(path: Path) -> None:
    """An error must block the IR; a file with warnings only must still compile."""
    r = _compile(path)
    assert r.ok == (not r.bag.has_errors)
    if r.ok:
        assert r.bag.items, f"{path.name} compiled without any diagnostic"


@pytest.mark.parametrize("expected", EXPECTED, ids=_ids(EXPECTED))
def test_expected_positions_match_exactly(expected: Path) -> None:
    spec = expected.with_suffix(".relax")
    assert spec.exists(), f"{expected.name} has no .relax next to it"
    want = {line.strip() for line in expected.read_text().splitlines() if line.strip()}
    assert want, f"{expected.name} is empty"
    got = _positions(_compile(spec).bag.sorted())
    assert got == want


@pytest.mark.parametrize("path", VALID + SHIPPED, ids=_ids(VALID) + _ids(SHIPPED))
def test_valid_file_compiles_without_errors(path: Path) -> None:
    r = _compile(path)
    errors = [d for d in r.bag.sorted() if d.severity == "error"]
    assert not errors, render(errors, "concise")
    assert r.ir is not None
    assert r.ir["operators"], "a valid spec has at least one operation"


@pytest.mark.parametrize("path", VALID + SHIPPED, ids=_ids(VALID) + _ids(SHIPPED))
def test_valid_and_shipped_specs_are_strict_clean(path: Path) -> None:
    """`lint --strict` on these files must pass: no warnings either."""
    diags = _compile(path).bag.sorted()
    assert not diags, render(diags, "concise")


@pytest.mark.parametrize("path", VALID + SHIPPED, ids=_ids(VALID) + _ids(SHIPPED))
def test_compiling_twice_gives_identical_ir(path: Path) -> None:
    first, second = _compile(path), _compile(path)
    assert first.ir is not None and second.ir is not None
    a, b = canonical_json(first.ir), canonical_json(second.ir)
    assert a.encode("utf-8") == b.encode("utf-8")
    assert first.ir["ir_hash"] == second.ir["ir_hash"]
    assert json.loads(a) == first.ir  # the canonical form is lossless


def _render_all(diags: list[Diagnostic], sources: dict[str, str]) -> dict[str, str]:
    return {fmt: render(diags, fmt, sources) for fmt in FORMATS}


def _check_renderings(diags: list[Diagnostic], sources: dict[str, str]) -> None:
    out = _render_all(diags, sources)
    parsed = json.loads(out["json"])
    assert isinstance(parsed, list) and len(parsed) == len(diags)
    assert [(p["code"], p["line"], p["column"]) for p in parsed] == [
        (d.code, d.line, d.column) for d in diags
    ]
    sarif = json.loads(out["sarif"])
    assert sarif["version"] == "2.1.0"
    assert len(sarif["runs"]) == 1
    results = sarif["runs"][0]["results"]
    assert [r["ruleId"] for r in results] == [d.code for d in diags]
    rules = {r["id"] for r in sarif["runs"][0]["tool"]["driver"]["rules"]}
    assert rules == {d.code for d in diags}
    for d in diags:
        assert f"{d.file}:{d.line}:{d.column}: {d.code}" in out["concise"]
        assert f"{d.severity}[{d.code}]" in out["full"]
        assert f"line={d.line},col={d.column},title={d.code}" in out["github"]


@pytest.mark.parametrize("path", VALID + SHIPPED, ids=_ids(VALID) + _ids(SHIPPED))
def test_every_format_renders_for_valid_specs(path: Path) -> None:
    r = _compile(path)
    _check_renderings(r.bag.sorted(), {r.file: r.text or ""})


@pytest.mark.parametrize("path", BROKEN, ids=_ids(BROKEN))
def test_every_format_renders_for_broken_specs(path: Path) -> None:
    r = _compile(path)
    diags = r.bag.sorted()
    _check_renderings(diags, {r.file: r.text or ""})
    if r.text is not None:
        # the caret frame points at the reported column of the reported line
        full = render(diags[:1], "full", {r.file: r.text})
        d = diags[0]
        if d.line <= len(r.text.splitlines()):
            caret = next(ln for ln in full.splitlines() if ln.strip().startswith("|")
                         and "^" in ln)
            assert caret.index("^") - caret.index("|") - 2 == d.column - 1


# ---- fixed counterparts: every broken file has a minimal fix next to it ----------------------

FIXED_DIR = ROOT / "tests" / "fixtures" / "specs" / "fixed"
MAX_CHANGED_LINES = 6


def _changed_line_count(a: Path, b: Path) -> int:
    import difflib

    old = a.read_bytes().decode("utf-8", errors="backslashreplace").splitlines()
    new = b.read_bytes().decode("utf-8", errors="backslashreplace").splitlines()
    return sum(1 for ln in difflib.unified_diff(old, new, lineterm="", n=0)
               if ln[:1] in "+-" and not ln.startswith(("+++", "---")))


@pytest.mark.parametrize("path", BROKEN, ids=_ids(BROKEN))
def test_broken_file_has_a_minimal_fixed_counterpart(path: Path) -> None:
    """The pair teaches the fix: same name under fixed/, the code gone, no errors, small diff."""
    fixed = FIXED_DIR / path.name
    assert fixed.exists(), f"{path.name} has no fixed counterpart in {FIXED_DIR.name}/"
    code = _code_of(path)
    diags = _compile(fixed).bag.sorted()
    assert not [d for d in diags if d.code == code], render(diags, "concise")
    errors = [d for d in diags if d.severity == "error"]
    assert not errors, render(errors, "concise")
    n = _changed_line_count(path, fixed)
    assert 1 <= n <= MAX_CHANGED_LINES, f"{path.name}: {n} changed lines"


def test_every_fixed_file_has_a_broken_original() -> None:
    stray = sorted(p.name for p in FIXED_DIR.glob("*.relax")
                   if not (BROKEN_DIR / p.name).exists())
    assert not stray


def test_diagnostics_table_in_the_docs_is_up_to_date() -> None:
    """docs/language.md's table is generated from the pairs; regenerate and compare."""
    import importlib.util

    script = ROOT / "docs" / "gen_diagnostics_table.py"
    spec = importlib.util.spec_from_file_location("gen_diagnostics_table", script)
    assert spec is not None and spec.loader is not None
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    text = (ROOT / "docs" / "language.md").read_text(encoding="utf-8")
    assert gen.update(text) == text, "run: python docs/gen_diagnostics_table.py"
    for code in CODES:
        assert f"| {code} |" in text


def test_guards_run_in_statement_order() -> None:
    """A guard before an effect sees the old state, so it does not bound the effect's result
    (why the checker counts only later guards for RLX302): moved before the effect, the
    clearance guard passes on the old heights and lets a too-high surface through."""
    import copy

    import numpy as np

    from pifuzz_dsl.compiler.runtime import Applied, Rejected, load_ir

    ir = _compile(FIXED_DIR / "rlx302_guard_before_effect.relax").ir
    assert ir is not None
    moved = copy.deepcopy(ir)
    op = next(o for o in moved["operators"] if o["name"] == "raise_surface")
    assert [s["k"] for s in op["body"]] == ["param", "for", "require"]
    op["body"] = [op["body"][0], op["body"][2], op["body"][1]]
    y = 2.3  # clearance: every height must stay <= y - 2.0 = 0.3
    view = {"lander": {"x": 10.0, "y": y},
            "terrain": [{"x": 2.0 * i, "height": 0.1} for i in range(11)]}
    after = next(o for o in load_ir(ir).unrelaxations if o.name == "raise_surface")
    before = next(o for o in load_ir(moved, verify_hash=False, reprove=False).unrelaxations
                  if o.name == "raise_surface")
    rejected = 0
    for seed in range(20):
        a = after.apply(view, np.random.default_rng(seed))
        b = before.apply(view, np.random.default_rng(seed))
        if isinstance(a, Rejected):
            rejected += 1
            assert a.kind == "guard"  # the guard saw the raised heights
            assert isinstance(b, Applied)  # the earlier guard saw only the old ones
            assert max(t["height"] for t in b.view["terrain"]) > y - 2.0
        else:
            assert isinstance(b, Applied) and b.view == a.view
    assert rejected > 0


def _pinned_positions() -> dict[str, str]:
    text = (BROKEN_DIR / "POSITIONS").read_text(encoding="utf-8")
    rows = [line.split() for line in text.splitlines() if line and not line.startswith("#")]
    return {name: f"{pos} {code}" for name, pos, code in rows}


def test_every_broken_file_has_a_pinned_position() -> None:
    assert set(_pinned_positions()) == {p.name for p in BROKEN}


@pytest.mark.parametrize("path", BROKEN, ids=_ids(BROKEN))
def test_own_code_is_reported_at_its_pinned_position(path: Path) -> None:
    code = _code_of(path)
    first = next(d for d in _compile(path).bag.sorted() if d.code == code)
    assert f"{first.line}:{first.column} {first.code}" == _pinned_positions()[path.name]
