"""An adapter or policy the spec names that cannot be loaded is one located diagnostic.

The spec of the fixture project (tests/fixtures/specs/beside/toy_project) relies on its
adapter for everything: it has no `state` block and its operations use the schema's
variables. So when the adapter cannot be loaded every later check would fail too; the
compiler must report the root cause once, at the `adapter` line (RLX215, or RLX208 when
the name exists somewhere but is not allowed), with a hint, and nothing else. A policy
that cannot be found is one RLX216 warning at the `policy` line. Misspellings are
generated (hypothesis): a deleted, inserted, replaced or swapped character in any part
of the module path or the name.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from pifuzz_dsl.compiler.compile import compile_path
from pifuzz_dsl.language.diagnostics import Diagnostic

ROOT = Path(__file__).resolve().parents[2]
PROJECT = ROOT / "tests" / "fixtures" / "specs" / "beside" / "toy_project"
SPEC = "corridor.relax"
ADAPTER = "toyenv.adapter:ToyAdapter"
POLICY = "greedy.py:act"
ADAPTER_LINE, POLICY_LINE = 5, 6
NAME_CHARS = "abcdefghijklmnopqrstuvwxyzAT_"
FIXTURE = [HealthCheck.function_scoped_fixture]


@pytest.fixture(scope="module")
def project(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The fixture project, copied out of the repository (no package, no PYTHONPATH)."""
    root = tmp_path_factory.mktemp("beside") / "toy_project"
    shutil.copytree(PROJECT, root, ignore=shutil.ignore_patterns("__pycache__"))
    return root


def lines_of(path: Path) -> list[str]:
    return path.read_text(encoding="utf-8").splitlines()


def test_the_fixture_lines_are_where_the_tests_look(project: Path) -> None:
    lines = lines_of(project / SPEC)
    assert lines[ADAPTER_LINE - 1] == f'adapter "{ADAPTER}"'
    assert lines[POLICY_LINE - 1] == f'policy "{POLICY}"'
    assert not compile_path(project / SPEC).bag.items  # clean as it is


@st.composite
def misspelled(draw: st.DrawFn, word: str) -> str:
    """``word`` with one character deleted, inserted, replaced, or two swapped; still a
    Python name (so the binding keeps its shape and only the name is wrong)."""
    kind = draw(st.sampled_from(["delete", "insert", "replace", "swap"]))
    i = draw(st.integers(0, len(word) - 1))
    c = draw(st.sampled_from(NAME_CHARS))
    if kind == "delete":
        out = word[:i] + word[i + 1:]
    elif kind == "insert":
        out = word[:i] + c + word[i:]
    elif kind == "replace":
        out = word[:i] + c + word[i + 1:]
    else:
        j = min(i + 1, len(word) - 1)
        chars = list(word)
        chars[i], chars[j] = chars[j], chars[i]
        out = "".join(chars)
    assume(out != word and out.isidentifier())
    return out


@st.composite
def misspelled_adapter(draw: st.DrawFn) -> tuple[str, str]:
    """(binding, which part is wrong) for a misspelled module part or class name."""
    module, cls = ADAPTER.split(":")
    parts = module.split(".")
    part = draw(st.sampled_from(["class", *range(len(parts))]))
    if part == "class":
        return f"{module}:{draw(misspelled(cls))}", "class"
    parts[part] = draw(misspelled(parts[part]))
    return f"{'.'.join(parts)}:{cls}", "module"


def compile_with(project: Path, tmp: Path, old: str, new: str) -> list[Diagnostic]:
    """The diagnostics of the project's spec with ``old`` replaced by ``new``, written
    beside the original (so the adapter and policy files are where the spec looks)."""
    text = (project / SPEC).read_text(encoding="utf-8")
    assert old in text
    spec = project / f"mutant_{abs(hash((str(tmp), new))) % 10**8}.relax"
    spec.write_text(text.replace(old, new), encoding="utf-8")
    try:
        return compile_path(spec).bag.sorted()
    finally:
        spec.unlink()


@settings(max_examples=60, deadline=None, suppress_health_check=FIXTURE)
@given(case=misspelled_adapter())
def test_a_misspelled_adapter_is_one_error_at_its_line_and_nothing_else(
    project: Path, tmp_path: Path, case: tuple[str, str]
) -> None:
    binding, part = case
    diags = compile_with(project, tmp_path, f'"{ADAPTER}"', f'"{binding}"')
    assert len(diags) == 1, [f"{d.line}:{d.column} {d.code} {d.message}" for d in diags]
    (d,) = diags
    assert d.severity == "error" and d.code in ("RLX215", "RLX208"), d
    assert (d.line, d.column) == (ADAPTER_LINE, 1)
    assert d.help, d  # what was searched or what exists, and the follow-ons it hides
    assert "follow-on diagnostic" in d.help, d.help  # the spec leans on the schema
    if d.code == "RLX215" and part == "class":
        assert "ToyAdapter" in d.help, d.help  # the class it has, the closest first
    if d.code == "RLX215" and part == "module":
        assert "cannot find module" in d.message and "searched" in d.message, d.message


@settings(max_examples=40, deadline=None, suppress_health_check=FIXTURE)
@given(name=st.one_of(misspelled("greedy").map(lambda m: f"{m}.py:act"),
                      misspelled("act").map(lambda a: f"greedy.py:{a}"),
                      misspelled("greedy").map(lambda m: f"{m}:act")))
def test_a_misspelled_policy_is_one_warning_at_its_line(
    project: Path, tmp_path: Path, name: str
) -> None:
    diags = compile_with(project, tmp_path, f'"{POLICY}"', f'"{name}"')
    assert len(diags) == 1, [f"{d.line}:{d.column} {d.code} {d.message}" for d in diags]
    (d,) = diags
    assert (d.code, d.severity, d.line) == ("RLX216", "warning", POLICY_LINE), d
    assert d.help


def test_a_class_that_is_no_adapter_names_the_adapter_classes(project: Path,
                                                              tmp_path: Path) -> None:
    (d,) = compile_with(project, tmp_path, f'"{ADAPTER}"', '"toyenv.adapter:OUTCOMES"')
    assert d.code == "RLX215" and "not an adapter class" in d.message, d
    assert d.help and "ToyAdapter" in d.help and "EnvAdapter" not in d.help, d.help


def test_a_module_that_raises_names_its_file_and_line(project: Path, tmp_path: Path) -> None:
    """The module exists but its own import fails: the error says where."""
    broken = project / "toyenv" / "broken.py"
    broken.write_text((project / "toyenv" / "adapter.py").read_text(encoding="utf-8")
                      .replace("from .dynamics import", "from .dynamic import"), encoding="utf-8")
    try:
        (d,) = compile_with(project, tmp_path, f'"{ADAPTER}"', '"toyenv.broken:ToyAdapter"')
    finally:
        broken.unlink()
    assert d.code == "RLX215" and "ModuleNotFoundError" in d.message, d
    assert f"{broken.resolve()}:" in d.message, d.message  # file:line of the failing import


def test_a_spec_of_its_own_state_keeps_its_parse_and_settings_errors(
    project: Path, tmp_path: Path
) -> None:
    """What the adapter cannot have caused (a setting out of range) is still reported."""
    text = (project / SPEC).read_text(encoding="utf-8")
    mutant = text.replace(ADAPTER, "toyenv.adaptr:ToyAdapter").replace(
        "walk_length 3", "walk_length -3")
    spec = project / "settings_mutant.relax"
    spec.write_text(mutant, encoding="utf-8")
    try:
        diags = compile_path(spec).bag.sorted()
    finally:
        spec.unlink()
    assert [d.code for d in diags] == ["RLX215", "RLX601"], diags


def test_lint_compile_and_fuzz_report_the_same_root_cause(project: Path, tmp_path: Path) -> None:
    """Not first at `fuzz`: lint, compile and fuzz each stop at the same RLX215, once."""
    from typer.testing import CliRunner

    from pifuzz_dsl.cli.main import app

    text = (project / SPEC).read_text(encoding="utf-8")
    spec = project / "cli_mutant.relax"
    spec.write_text(text.replace(ADAPTER, "toyenv.adapter:ToyAdaptor"), encoding="utf-8")
    try:
        outputs = {}
        for name, args, code in (
                ("lint", ["lint", "--strict", str(spec)], 1),
                ("compile", ["compile", str(spec), "-o", str(tmp_path / "x.json")], 1),
                ("fuzz", ["fuzz", str(spec), "--out", str(tmp_path / "run"), "--pool-size",
                          "1", "--quiet"], 2)):
            result = CliRunner().invoke(app, args, env={"COLUMNS": "300"})
            assert result.exit_code == code, (name, result.output)
            assert "Traceback" not in result.output
            outputs[name] = " ".join(result.output.split())
    finally:
        spec.unlink()
    for name, output in outputs.items():
        assert output.count("RLX215") == 1, (name, output)
        assert "defines no `ToyAdaptor`" in output and "did you mean `ToyAdapter`?" in output, (
            name, output)
        assert "RLX201" not in output and "RLX105" not in output, (name, output)
    assert not (tmp_path / "run").exists() and not (tmp_path / "x.json").exists()
