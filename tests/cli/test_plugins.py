"""Commands a domain contributes through the ``pifuzz.commands`` entry point group: the
package ``pifuzz_dsl`` names no domain (no module of it imports ``envs``), the shipped
Highway cross-check arrives that way, and a plugin that cannot load leaves its command
out with a note instead of breaking every other command."""

from __future__ import annotations

import ast
from importlib.metadata import EntryPoint
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from pifuzz_dsl.cli import main

PACKAGE = Path(main.__file__).resolve().parents[1]


@pytest.mark.parametrize("path", sorted(PACKAGE.rglob("*.py")),
                         ids=lambda p: p.relative_to(PACKAGE).as_posix())
def test_no_module_of_the_package_imports_a_domain(path: Path) -> None:
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    for node in ast.walk(tree):
        names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                 [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level
                 else [])
        assert not [n for n in names if n == "envs" or n.startswith("envs.")], (
            f"{path.name}:{node.lineno} imports a domain package")


def test_the_crosscheck_arrives_through_the_entry_point() -> None:
    result = CliRunner().invoke(main.app, ["crosscheck", "--help"])
    assert result.exit_code == 0, result.output
    assert "highway-env" in result.output


def test_a_plugin_that_cannot_load_is_left_out_with_a_note(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    points = [EntryPoint("broken", "no_such_module_pifuzz:register", main.PLUGIN_GROUP),
              EntryPoint("hello", "tests.cli.test_plugins:register_hello", main.PLUGIN_GROUP)]
    monkeypatch.setattr(main, "entry_points", lambda group: [p for p in points
                                                             if p.group == group])
    app = typer.Typer()
    app.command("noop")(lambda: None)
    main.register_plugins(app)
    err = capsys.readouterr().err
    assert "command 'broken' (no_such_module_pifuzz:register) is not available" in err
    result = CliRunner().invoke(app, ["hello"])
    assert result.exit_code == 0 and "hello from a plugin" in result.output


def register_hello(app: typer.Typer) -> None:
    app.command("hello")(lambda: print("hello from a plugin"))
