"""`pifuzz init`: the files it writes lint and pass the adapter contract as written, and a
user's mistake is one `error:` line with exit status 2 (no traceback, nothing written)."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from pifuzz_dsl.cli import init_commands
from pifuzz_dsl.cli.main import app
from pifuzz_dsl.compiler.compile import compile_path

runner = CliRunner()

ENVS = {
    # env id -> how init reads its state: toy-text `s`, classic-control `state`
    # (observation bounds), `state` of another length than the observation (wide
    # bounds), nothing readable (a TODO)
    "FrozenLake-v1": "s",
    "CartPole-v1": "state",
    "Acrobot-v1": "state",
    "LunarLander-v3": "none",
}


def _init(tmp_path: Path, name: str, env: str, *extra: str) -> tuple[int, str, Path]:
    out = tmp_path / name
    result = runner.invoke(app, ["init", name, "--env", env, "--out", str(out), *extra])
    return result.exit_code, result.output, out


@pytest.mark.parametrize("env", sorted(ENVS))
def test_init_writes_a_domain_that_lints_strict(tmp_path: Path, env: str) -> None:
    code, output, out = _init(tmp_path, "my_domain", env)
    assert code == 0, output
    assert sorted(p.name for p in out.iterdir()) == ["adapter.py", "my_domain.relax", "policy.py"]
    ast.parse((out / "adapter.py").read_text())  # valid Python
    spec = out / "my_domain.relax"
    text = spec.read_text()
    assert f'env "{env}"' in text and "TODO" in text
    lint = runner.invoke(app, ["lint", "--strict", str(spec)])
    assert lint.exit_code == 0, lint.output
    assert compile_path(spec).ir is not None
    # the env's own state is declared where init could read it, read-only in the adapter
    spec_code = [line.strip() for line in text.splitlines() if not line.strip().startswith("#")]
    adapter_code = [line.strip() for line in (out / "adapter.py").read_text().splitlines()
                    if not line.strip().startswith("#")]
    readable = ENVS[env] != "none"
    assert any(line.startswith("agent:") for line in spec_code) == readable
    assert any(line.startswith('"agent": RecordType(readonly=True') for line in adapter_code) \
        == readable


@pytest.mark.parametrize("env", ["FrozenLake-v1", "CartPole-v1"])
def test_init_result_passes_check_adapter(tmp_path: Path, env: str) -> None:
    code, output, out = _init(tmp_path, "d", env)
    assert code == 0, output
    check = runner.invoke(app, ["check-adapter", str(out / "d.relax")])
    assert check.exit_code == 0, check.output
    assert "0 failed" in check.output


def test_init_reads_the_state_and_its_bounds(tmp_path: Path) -> None:
    """CartPole's `state` has the observation's shape: its bounds come from the space,
    rounded outward; infinite ones become the wide default."""
    facts = init_commands.inspect_env("CartPole-v1")
    text = "\n".join(facts.state_lines)
    assert "x0: float in -4.8001..4.8001" in text
    assert "x1: float in -1000000.0..1000000.0" in text
    assert facts.terminated == "failure" and facts.max_steps == 500


@pytest.mark.parametrize(
    ("env", "needle"),
    [
        ("NoSuchEnv-v0", "doesn't exist"),
        ("FrozenLak-v1", "Did you mean"),
        ("FrozenLake-v9", "version"),
        ("not an id", "--env not an id"),
    ],
)
def test_bad_env_id_is_exit_2_and_writes_nothing(tmp_path: Path, env: str, needle: str) -> None:
    code, output, out = _init(tmp_path, "d", env)
    assert code == 2
    assert output.startswith("error: --env ") and needle in output
    assert "Traceback" not in output
    assert not out.exists()


@settings(max_examples=30, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(name=st.text(min_size=1, max_size=12).filter(
    lambda s: not init_commands.NAME_RE.fullmatch(s) and not s.startswith("-")
    and "\x00" not in s))
def test_a_name_that_is_no_identifier_is_exit_2(tmp_path: Path, name: str) -> None:
    result = runner.invoke(app, ["init", name, "--env", "FrozenLake-v1",
                                 "--out", str(tmp_path / "out")])
    assert result.exit_code == 2, result.output
    assert "error: NAME" in result.output and "Traceback" not in result.output
    assert not (tmp_path / "out").exists()


@settings(max_examples=8, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(name=st.from_regex(init_commands.NAME_RE, fullmatch=True).filter(lambda s: len(s) < 30))
def test_any_identifier_gives_a_spec_that_compiles(tmp_path: Path, name: str) -> None:
    out = tmp_path / "d"
    init_commands.write_domain(name, "FrozenLake-v1", out, force=True)
    result = compile_path(out / f"{name}.relax")
    assert result.ir is not None, [d.message for d in result.bag.items]
    assert result.ir["domain"] == name if "domain" in result.ir else True
    assert not result.bag.items, [d.message for d in result.bag.items]


@given(name=st.from_regex(init_commands.NAME_RE, fullmatch=True))
def test_the_adapter_class_name_is_an_identifier(name: str) -> None:
    """Found by the generator above: ``_0`` gave the class name ``0Adapter``."""
    assert init_commands._class_name(name).isidentifier()


def test_existing_files_are_kept_unless_forced(tmp_path: Path) -> None:
    code, output, out = _init(tmp_path, "d", "FrozenLake-v1")
    assert code == 0, output
    (out / "adapter.py").write_text("# mine\n")
    code, output, _ = _init(tmp_path, "d", "FrozenLake-v1")
    assert code == 2 and "--force" in output
    assert (out / "adapter.py").read_text() == "# mine\n"
    code, output, _ = _init(tmp_path, "d", "FrozenLake-v1", "--force")
    assert code == 0 and "GymAdapter" in (out / "adapter.py").read_text()


def test_out_naming_a_file_is_exit_2(tmp_path: Path) -> None:
    target = tmp_path / "file"
    target.write_text("x")
    result = runner.invoke(app, ["init", "d", "--env", "FrozenLake-v1", "--out", str(target)])
    assert result.exit_code == 2 and "is a file" in result.output


@given(x=st.floats(allow_nan=False), up=st.booleans())
def test_bounds_are_rounded_outward_and_finite(x: float, up: bool) -> None:
    text = init_commands._bound(x, up)
    value = float(text)
    assert math.isfinite(value) and abs(value) <= init_commands.WIDE
    if abs(x) <= init_commands.WIDE:
        assert value >= x if up else value <= x
