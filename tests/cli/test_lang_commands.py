"""`pifuzz lint`, `pifuzz compile`, `pifuzz fmt` as a user (or CI) sees them.

CI scripts rely on the exit status (0 clean, 1 findings, 2 usage error), so each is pinned
here, together with the promise that a user's mistake gives a one-line message and not a
traceback.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
from collections.abc import Iterator
from pathlib import Path

import pytest
from typer.testing import CliRunner, Result

from pifuzz_dsl.cli.main import app
from pifuzz_dsl.language.limits import MAX_SOURCE_BYTES

ROOT = Path(__file__).resolve().parents[2]
HIGHWAY = ROOT / "specs" / "highway.relax"
BROKEN = ROOT / "tests" / "fixtures" / "specs" / "broken"
VALID = ROOT / "tests" / "fixtures" / "specs" / "valid"
runner = CliRunner()


def run(*args: str) -> Result:
    return runner.invoke(app, list(args))


def _no_traceback(r: Result) -> None:
    assert "Traceback" not in r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exception


def test_lint_clean_spec_exits_0() -> None:
    r = run("lint", "--strict", str(HIGHWAY))
    assert r.exit_code == 0, r.output
    assert "All checks passed (1 file)." in r.output


def test_lint_several_clean_specs() -> None:
    specs = sorted(str(p) for p in (ROOT / "specs").glob("*.relax"))
    r = run("lint", "--strict", *specs)
    assert r.exit_code == 0, r.output
    assert f"All checks passed ({len(specs)} files)." in r.output


def test_lint_error_exits_1_with_code_and_position() -> None:
    spec = BROKEN / "rlx201_unknown_name.relax"
    r = run("lint", "--format", "concise", str(spec))
    assert r.exit_code == 1
    assert "rlx201_unknown_name.relax:9:35: RLX201 unknown name `agent`" in r.output
    assert "Found 1 error and 0 warnings in 1 file." in r.output
    _no_traceback(r)


def test_lint_full_format_shows_caret_and_help() -> None:
    r = run("lint", str(BROKEN / "rlx201_unknown_name.relax"))
    assert r.exit_code == 1
    assert "error[RLX201]: unknown name `agent`" in r.output
    caret = next(line for line in r.output.splitlines() if "^" in line)
    assert caret.endswith("^" * len("agent"))
    assert "= help: known here: c, cars, ego" in r.output


def test_lint_warning_exits_0_unless_strict() -> None:
    spec = str(BROKEN / "rlx501_unrelax_without_guard.relax")
    lenient = run("lint", spec)
    assert lenient.exit_code == 0, lenient.output
    assert "RLX501" in lenient.output
    strict = run("lint", "--strict", spec)
    assert strict.exit_code == 1


@pytest.mark.parametrize("fmt", ["json", "sarif"])
def test_lint_machine_formats_parse(fmt: str) -> None:
    r = run("lint", "--format", fmt, str(BROKEN / "rlx605_setting_wrong_type.relax"))
    assert r.exit_code == 1
    data = json.loads(r.output)
    if fmt == "json":
        assert [d["code"] for d in data] == ["RLX605", "RLX605"]
    else:
        assert [x["ruleId"] for x in data["runs"][0]["results"]] == ["RLX605", "RLX605"]


def test_lint_json_of_clean_spec_is_an_empty_list() -> None:
    r = run("lint", "--format", "json", str(HIGHWAY))
    assert r.exit_code == 0
    assert json.loads(r.output) == []


def test_lint_github_format() -> None:
    r = run("lint", "--format", "github", str(BROKEN / "rlx201_unknown_name.relax"))
    assert r.exit_code == 1
    assert "::error file=" in r.output and "line=9,col=35,title=RLX201::" in r.output


def test_lint_missing_file_exits_2_with_message(tmp_path: Path) -> None:
    missing = tmp_path / "nope.relax"
    r = run("lint", str(missing))
    assert r.exit_code == 2
    assert "no such file" in r.output
    _no_traceback(r)


def test_lint_directory_exits_2(tmp_path: Path) -> None:
    r = run("lint", str(tmp_path))
    assert r.exit_code == 2
    assert "is a directory, not a regular file" in r.output
    _no_traceback(r)


@pytest.mark.parametrize("command", ["lint", "compile", "fmt"])
def test_unknown_format_exits_2(command: str) -> None:
    r = run(command, "--format", "yaml", str(HIGHWAY))
    assert r.exit_code == 2
    assert "unknown format 'yaml'" in r.output
    _no_traceback(r)


def test_unknown_option_exits_2() -> None:
    r = run("lint", "--no-such-option", str(HIGHWAY))
    assert r.exit_code == 2
    _no_traceback(r)


def test_compile_writes_ir_and_prints_summary(tmp_path: Path) -> None:
    out = tmp_path / "deep" / "highway.json"
    r = run("compile", str(HIGHWAY), "-o", str(out))
    assert r.exit_code == 0, r.output
    ir = json.loads(out.read_text(encoding="utf-8"))
    assert ir["domain"] == "highway"
    names = ["remove_car_ahead", "add_car_ahead", "add_car_behind", "add_fast_car_ahead"]
    assert [o["name"] for o in ir["operators"]] == names
    summary = " ".join(r.output.split())  # the line may wrap in a narrow terminal
    assert summary.startswith("compiled ")
    assert f"domain highway, 1 relax, 3 unrelaxes ({', '.join(names)})" in summary
    assert f"schema {ir['schema_version']}" in summary
    assert f"ir {ir['ir_hash'][:12]}" in summary


def test_compile_is_byte_identical_across_runs(tmp_path: Path) -> None:
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert run("compile", str(HIGHWAY), "-o", str(a)).exit_code == 0
    assert run("compile", str(HIGHWAY), "-o", str(b)).exit_code == 0
    assert a.read_bytes() == b.read_bytes()


def test_compile_error_exits_1_and_writes_nothing(tmp_path: Path) -> None:
    out = tmp_path / "ir.json"
    r = run("compile", str(BROKEN / "rlx401_wrong_direction.relax"), "-o", str(out))
    assert r.exit_code == 1
    assert "RLX401" in r.output
    assert "not compiled (2 errors, 1 warning)" in r.output
    assert not out.exists()
    _no_traceback(r)


def test_compile_with_warnings_still_writes(tmp_path: Path) -> None:
    out = tmp_path / "ir.json"
    r = run("compile", str(BROKEN / "rlx501_unrelax_without_guard.relax"), "-o", str(out))
    assert r.exit_code == 0, r.output
    assert "RLX501" in r.output
    assert out.exists()


def test_compile_missing_file_exits_2(tmp_path: Path) -> None:
    r = run("compile", str(tmp_path / "missing.relax"), "-o", str(tmp_path / "x.json"))
    assert r.exit_code == 2
    assert "no such file" in r.output
    _no_traceback(r)


def test_compile_unwritable_output_exits_2(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = run("compile", str(HIGHWAY), "-o", str(blocker / "ir.json"))
    assert r.exit_code == 2
    assert "cannot write" in r.output
    _no_traceback(r)


def test_fmt_check_then_fmt(tmp_path: Path) -> None:
    spec = tmp_path / "compact.relax"
    shutil.copy(VALID / "lunar_lander_compact.relax", spec)
    before = spec.read_text(encoding="utf-8")
    check = run("fmt", "--check", str(spec))
    assert check.exit_code == 1
    assert "would reformat" in check.output
    assert spec.read_text(encoding="utf-8") == before, "--check must not write"
    fix = run("fmt", str(spec))
    assert fix.exit_code == 0, fix.output
    assert "reformatted" in fix.output
    assert spec.read_text(encoding="utf-8") != before
    again = run("fmt", "--check", str(spec))
    assert again.exit_code == 0, again.output
    assert "1 file already formatted" in again.output
    assert run("lint", "--strict", str(spec)).exit_code == 0


def test_fmt_on_syntax_error_exits_1_and_keeps_file(tmp_path: Path) -> None:
    spec = tmp_path / "bad.relax"
    shutil.copy(BROKEN / "rlx101_unexpected_token.relax", spec)
    before = spec.read_bytes()
    r = run("fmt", str(spec))
    assert r.exit_code == 1
    assert "RLX101" in r.output
    assert spec.read_bytes() == before
    _no_traceback(r)


def test_fmt_missing_file_exits_2(tmp_path: Path) -> None:
    r = run("fmt", "--check", str(tmp_path / "missing.relax"))
    assert r.exit_code == 2
    assert "no such file" in r.output


# ---- inputs that are not spec files: refused at once, exit 2, other files still done -------

@pytest.fixture
def alarm() -> Iterator[None]:
    """Fail, instead of hanging the suite, if a command blocks on its input."""
    def expired(signum: int, frame: object) -> None:
        raise AssertionError("the command blocked on its input")

    old = signal.signal(signal.SIGALRM, expired)
    signal.alarm(20)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def _bad_inputs(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    fifo = tmp_path / "pipe.relax"
    os.mkfifo(fifo)
    big = tmp_path / "big.relax"
    with big.open("wb") as f:
        f.truncate(MAX_SOURCE_BYTES + 1)  # sparse: no need to write 4 MiB
    out = {
        "fifo": (fifo, "is a FIFO (named pipe), not a regular file"),
        "directory": (tmp_path, "is a directory, not a regular file"),
        "too large": (big, "larger than the 4 MiB a spec may have"),
        "missing": (tmp_path / "missing.relax", "no such file"),
    }
    if Path("/dev/zero").exists():
        out["/dev/zero"] = (Path("/dev/zero"), "is a character device, not a regular file")
    return out


BAD_KINDS = ["fifo", "directory", "too large", "missing", "/dev/zero"]


@pytest.mark.parametrize("kind", BAD_KINDS)
@pytest.mark.parametrize("command", ["lint", "fmt", "compile"])
def test_bad_input_exits_2_at_once(command: str, kind: str, tmp_path: Path,
                                   alarm: None) -> None:
    inputs = _bad_inputs(tmp_path)
    if kind not in inputs:
        pytest.skip(f"no {kind} here")
    path, phrase = inputs[kind]
    args = [command, str(path)] + (["-o", str(tmp_path / "o.json")] if command == "compile"
                                   else [])
    r = run(*args)
    assert r.exit_code == 2, r.output
    assert f"error: {path}: " in r.output and phrase in r.output, r.output
    _no_traceback(r)


@pytest.mark.parametrize("kind", BAD_KINDS)
def test_lint_goes_on_after_a_bad_input(kind: str, tmp_path: Path, alarm: None) -> None:
    inputs = _bad_inputs(tmp_path)
    if kind not in inputs:
        pytest.skip(f"no {kind} here")
    path, phrase = inputs[kind]
    spec = BROKEN / "rlx201_unknown_name.relax"
    r = run("lint", "--format", "concise", str(path), str(spec))
    assert r.exit_code == 2, r.output
    assert phrase in r.output
    assert "rlx201_unknown_name.relax:9:35: RLX201" in r.output  # the next file was linted
    assert "1 file could not be read." in r.output
    _no_traceback(r)


def test_fmt_goes_on_after_a_bad_input(tmp_path: Path, alarm: None) -> None:
    fifo = tmp_path / "pipe.relax"
    os.mkfifo(fifo)
    spec = tmp_path / "compact.relax"
    shutil.copy(VALID / "lunar_lander_compact.relax", spec)
    r = run("fmt", str(fifo), str(spec))
    assert r.exit_code == 2, r.output
    assert "reformatted" in r.output
    assert run("fmt", "--check", str(spec)).exit_code == 0


def test_lint_reports_every_file_after_a_too_deep_one(tmp_path: Path) -> None:
    """One bad file never stops the others: a nesting error in the first, then the second's
    own diagnostics."""
    deep = tmp_path / "deep.relax"
    deep.write_text(HIGHWAY.read_text(encoding="utf-8").replace(
        "require ego.cell + gap <= 99", "require " + "not " * 5000 + "true"), encoding="utf-8")
    other = BROKEN / "rlx201_unknown_name.relax"
    r = run("lint", "--format", "concise", str(deep), str(other), str(HIGHWAY))
    assert r.exit_code == 1, r.output
    assert "RLX106 this expression is nested too deeply" in r.output
    assert "rlx201_unknown_name.relax:9:35: RLX201" in r.output
    assert "in 3 files." in r.output
    _no_traceback(r)


@pytest.mark.parametrize("command", ["lint", "compile", "fmt"])
def test_deep_nesting_is_a_diagnostic_not_a_traceback(command: str, tmp_path: Path) -> None:
    deep = tmp_path / "deep.relax"
    deep.write_text(HIGHWAY.read_text(encoding="utf-8").replace(
        "require ego.cell + gap <= 99", "require " + "- " * 5000 + "ego.cell <= 99"),
        encoding="utf-8")
    args = [command, str(deep)] + (["-o", str(tmp_path / "o.json")] if command == "compile"
                                   else [])
    r = run(*args)
    assert r.exit_code == 1, r.output
    assert "RLX106" in r.output
    _no_traceback(r)


# ---- line endings --------------------------------------------------------------------------

@pytest.mark.parametrize("brk", ["\r", "\r\n", "\u2028"])
def test_fmt_rewrites_other_line_endings_without_losing_code(brk: str, tmp_path: Path) -> None:
    """CR-only files used to come out of `fmt` as their first line, with exit 0."""
    original = HIGHWAY.read_text(encoding="utf-8")
    spec = tmp_path / "h.relax"
    spec.write_bytes(original.replace("\n", brk).encode("utf-8"))
    assert run("fmt", "--check", str(spec)).exit_code == 1  # the line endings change
    r = run("fmt", str(spec))
    assert r.exit_code == 0, r.output
    lf = tmp_path / "lf.relax"
    lf.write_text(original, encoding="utf-8")
    run("fmt", str(lf))
    assert spec.read_bytes() == lf.read_bytes()
    assert run("lint", "--strict", str(spec)).exit_code == 0


def test_lint_positions_with_cr_line_endings(tmp_path: Path) -> None:
    spec = tmp_path / "cr.relax"
    spec.write_bytes((BROKEN / "rlx201_unknown_name.relax").read_bytes().replace(b"\n", b"\r"))
    r = run("lint", str(spec))
    assert r.exit_code == 1
    assert "cr.relax:9:35" in r.output
    caret = next(line for line in r.output.splitlines() if "^" in line)
    assert caret.endswith("^" * len("agent"))


# ---- suppressions ----------------------------------------------------------------------------

def _with_unused_param(tmp_path: Path, comment: str = "") -> Path:
    text = (ROOT / "tests" / "fixtures" / "specs" / "fixed" / "rlx701_unused_parameter.relax"
            ).read_text(encoding="utf-8")
    spec = tmp_path / "s.relax"
    spec.write_text(text.replace("  param lane in 0..1\n",
                                 f"  param lane in 0..1\n  param spare in 0..1{comment}\n"),
                    encoding="utf-8")
    return spec


def test_strict_fails_on_an_unsuppressed_warning(tmp_path: Path) -> None:
    r = run("lint", "--strict", str(_with_unused_param(tmp_path)))
    assert r.exit_code == 1
    assert "Found 0 errors and 1 warning in 1 file." in r.output


def test_strict_passes_when_the_only_warning_is_suppressed(tmp_path: Path) -> None:
    spec = _with_unused_param(tmp_path, "  # pifuzz: allow RLX701 -- kept for a variant")
    r = run("lint", "--strict", str(spec))
    assert r.exit_code == 0, r.output
    assert "All checks passed (1 file); 1 suppressed (RLX701)." in r.output
    assert "RLX701" not in r.output.replace("(RLX701)", "")


def test_summary_counts_suppressed_codes(tmp_path: Path) -> None:
    spec = _with_unused_param(tmp_path, "  # pifuzz: allow RLX701")
    other = tmp_path / "t.relax"
    other.write_text(spec.read_text(encoding="utf-8"), encoding="utf-8")
    r = run("lint", "--format", "concise", str(spec), str(other),
            str(BROKEN / "rlx201_unknown_name.relax"))
    assert r.exit_code == 1
    assert "Found 1 error and 0 warnings in 3 files; 2 suppressed (RLX701 x2)." in r.output


def test_unused_suppression_is_a_note_that_does_not_fail_strict(tmp_path: Path) -> None:
    r = run("lint", "--strict", str(BROKEN / "rlx704_unused_suppression.relax"))
    assert r.exit_code == 0, r.output
    assert "note[RLX704]" in r.output
    assert "Found 0 errors, 0 warnings and 1 note in 1 file." in r.output


@pytest.mark.parametrize("fmt", ["json", "sarif"])
def test_machine_formats_mark_suppressed_results(fmt: str, tmp_path: Path) -> None:
    spec = _with_unused_param(tmp_path, "  # pifuzz: allow RLX701")
    r = run("lint", "--strict", "--format", fmt, str(spec))
    assert r.exit_code == 0, r.output
    data = json.loads(r.output)
    if fmt == "json":
        assert [(d["code"], d["suppressed"]) for d in data] == [("RLX701", True)]
    else:
        (result,) = data["runs"][0]["results"]
        assert result["ruleId"] == "RLX701"
        assert result["suppressions"][0]["kind"] == "inSource"


def test_compile_with_only_suppressed_warnings_is_quiet(tmp_path: Path) -> None:
    spec = _with_unused_param(tmp_path, "  # pifuzz: allow RLX701")
    r = run("compile", str(spec), "-o", str(tmp_path / "o.json"))
    assert r.exit_code == 0, r.output
    assert "RLX701" not in r.output
