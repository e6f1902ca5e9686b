"""`pifuzz lint --dynamic`: the simulator's check of Definition 2 (RLX801).

The unsound fixture declares `fewer cars` harder, so adding a car right in front of the
agent passes the static proofs as a relaxation; the dynamic check must flag it at the
operation, with reproducers, while the shipped Highway spec and the fixture's fixed
counterpart pass. Small --samples keep this fast; the findings are deterministic.
"""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner, Result

from pifuzz_dsl.cli.main import app
from pifuzz_dsl.engine.adapter import Outcome
from pifuzz_dsl.engine.dynamic_lint import replay
from pifuzz_dsl.engine.loading import instantiate_adapter

ROOT = Path(__file__).resolve().parents[2]
DYNAMIC = ROOT / "tests" / "fixtures" / "specs" / "dynamic"
UNSOUND = DYNAMIC / "broken" / "rlx801_add_car_as_relax.relax"
FIXED = UNSOUND.parents[1] / "fixed" / UNSOUND.name
HIGHWAY = ROOT / "specs" / "highway.relax"
runner = CliRunner()


def run(*args: str | Path) -> Result:
    result = runner.invoke(app, [str(a) for a in args])
    assert result.exception is None or isinstance(result.exception, SystemExit), result.output
    return result


def test_static_lint_passes_the_unsound_fixture() -> None:
    r = run("lint", "--strict", UNSOUND)
    assert r.exit_code == 0, r.output
    assert "RLX801" not in r.output


def test_dynamic_lint_flags_the_unsound_fixture(tmp_path: Path) -> None:
    out = tmp_path / "cex.json"
    r = run("lint", "--dynamic", "--samples", "8", "--format", "json", "--out", out, UNSOUND)
    assert r.exit_code == 0, r.output  # warnings only, no --strict
    start = r.output.index("[")
    diags = json.loads(r.output[start:])
    flagged = {d["message"].split("`")[1]: d for d in diags if d["code"] == "RLX801"}
    assert "add_car_in_front" in flagged
    d = flagged["add_car_in_front"]
    assert (d["line"], d["column"], d["severity"]) == (17, 7, "warning")  # the op's name
    data = json.loads(out.read_text())
    (report,) = data.values()
    ops = {o["operation"]: o for o in report["operations"]}
    assert ops["add_car_in_front"]["pairs"] > 0
    assert ops["add_car_in_front"]["counterexamples"] > 0
    cex = next(c for c in report["counterexamples"]
               if c["operation"] == "add_car_in_front" and c["kind"] == "actions")
    # the reproducer reproduces: the actions win from the harder state, fail from the easier
    adapter = instantiate_adapter("envs.highway.adapter:HighwayAdapter")
    harder = adapter.state_from_json(cex["harder_state"])
    easier = adapter.state_from_json(cex["easier_state"])
    assert replay(adapter, harder, cex["seed"], cex["actions"], "failure")[0] == "success"
    assert replay(adapter, easier, cex["seed"], cex["actions"], "failure")[0] == "failure"
    assert Outcome.FAILURE.value == cex["easier_outcome"]


def test_strict_turns_the_warning_into_exit_1() -> None:
    r = run("lint", "--dynamic", "--strict", "--samples", "4", UNSOUND)
    assert r.exit_code == 1
    assert "RLX801" in r.output and "rlx801_add_car_as_relax.relax:17:7" in r.output


def test_shipped_highway_spec_and_the_fixed_fixture_pass() -> None:
    r = run("lint", "--dynamic", "--strict", "--samples", "8", HIGHWAY, FIXED)
    assert r.exit_code == 0, r.output
    assert "RLX801" not in r.output
    assert "remove_car_ahead" in r.output and "add_car_ahead" in r.output  # the summary


def test_without_dynamic_lint_is_unchanged() -> None:
    r = run("lint", HIGHWAY)
    assert r.exit_code == 0
    assert r.output == "All checks passed (1 file).\n"


def test_bad_samples_is_a_usage_error() -> None:
    assert run("lint", "--dynamic", "--samples", "0", HIGHWAY).exit_code == 2
