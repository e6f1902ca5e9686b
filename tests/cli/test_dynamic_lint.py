"""`pifuzz lint --dynamic`: the simulator's check of each operation (RLX801-RLX805).

Every broken fixture in tests/fixtures/specs/dynamic/broken/ passes static lint (RLX802's
with the RLX404 warning its `unchecked` asks for) and has a real error the check must
report at the operation's name; the shipped specs and the fixed fixtures must pass
`--dynamic --strict`. Small --samples keep each test within seconds; the findings are
deterministic (seeded sampling, node-budgeted searches).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner, Result

from pifuzz_dsl.cli.main import app
from pifuzz_dsl.engine import dynamic_lint
from pifuzz_dsl.engine.dynamic_lint import CONFIRMATIONS, replay
from pifuzz_dsl.engine.loading import instantiate_adapter

ROOT = Path(__file__).resolve().parents[2]
SPECS = ROOT / "specs"
DYNAMIC = ROOT / "tests" / "fixtures" / "specs" / "dynamic"
BROKEN = DYNAMIC / "broken"
FIXED = DYNAMIC / "fixed"
ADD_CAR = BROKEN / "rlx801_add_car_as_relax.relax"
UNCHECKED = BROKEN / "rlx802_unchecked_raise_as_relax.relax"
RAISING = BROKEN / "rlx803_raising_helper.relax"
HANGING = BROKEN / "rlx803_hanging_helper.relax"
ROADBLOCK = BROKEN / "rlx804_add_car_too_close.relax"
BLIND = BROKEN / "rlx805_no_search_to_prove.relax"
LUNAR_SWAPPED = DYNAMIC / "undecided" / "lunar_raise_as_relax.relax"
TOY = ("--allow-adapter-module", "tests.fixtures")
GREEDY = ("--policy", "tests.fixtures.hostile_adapters:greedy_act")
runner = CliRunner()


def run(*args: str | Path) -> Result:
    result = runner.invoke(app, [str(a) for a in args])
    assert result.exception is None or isinstance(result.exception, SystemExit), result.output
    return result


def dynamic(tmp_path: Path, spec: Path, *extra: str | Path, samples: int = 6
            ) -> tuple[Result, list[dict[str, Any]], dict[str, Any]]:
    """``lint --dynamic --format json``: (result, diagnostics, the spec's report)."""
    out = tmp_path / "dyn.json"
    r = run("lint", "--dynamic", "--samples", str(samples), "--format", "json", "--out", out,
            *extra, spec)
    start = r.output.index("[")
    diags = json.loads(r.output[start:r.output.rindex("]") + 1])
    (report,) = json.loads(out.read_text()).values()
    return r, diags, report


def ops(report: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {o["operation"]: o for o in report["operations"]}


def codes_at(diags: list[dict[str, Any]]) -> set[tuple[str, str, int, int]]:
    return {(d["code"], d["severity"], d["line"], d["column"]) for d in diags
            if d["code"].startswith("RLX8")}


def assert_pairs_add_up(report: dict[str, Any]) -> None:
    """Every pair is accounted for exactly once."""
    for o in report["operations"]:
        parts = o["harder_lost"] + o["errors"] + sum(o[c] for c in CONFIRMATIONS)
        assert parts == o["pairs"], o


# ---- the broken fixtures pass static lint --------------------------------------------------


@pytest.mark.parametrize("spec", [ADD_CAR, ROADBLOCK, RAISING, HANGING, BLIND, LUNAR_SWAPPED],
                         ids=lambda p: p.stem)
def test_static_lint_passes_the_broken_fixtures(spec: Path) -> None:
    r = run("lint", "--strict", *TOY, spec)
    assert r.exit_code == 0, r.output


def test_static_lint_only_warns_about_unchecked() -> None:
    r = run("lint", "--format", "json", UNCHECKED)
    assert r.exit_code == 0, r.output
    assert {d["code"] for d in json.loads(r.output)} == {"RLX404"}


# ---- what the check reports ----------------------------------------------------------------


def test_definition_2_counterexample_is_an_error_with_a_reproducer(tmp_path: Path) -> None:
    """`fewer cars` declared harder: adding a car right in front is "proven" a relaxation.
    The exact search proves relaxed states unsolvable under seeds the original is won."""
    r, diags, report = dynamic(tmp_path, ADD_CAR, samples=6)
    assert r.exit_code == 1, r.output
    assert codes_at(diags) == {("RLX801", "error", 17, 7)}  # the relax's name
    op = ops(report)["add_car_in_front"]
    assert op["counterexample"] > 0 and op["wrong_direction"] == 0
    assert_pairs_add_up(report)
    cex = next(f for f in report["findings"] if f["kind"] == "counterexample")
    adapter = instantiate_adapter("envs.highway.adapter:HighwayAdapter")
    harder = adapter.state_from_json(cex["harder_state"])
    easier = adapter.state_from_json(cex["easier_state"])
    assert replay(adapter, harder, cex["seed"], cex["actions"], "failure")[0] == "success"
    assert not adapter.solvable(easier, cex["seed"])


def test_wrong_direction_in_the_declared_order_needs_no_rollout(tmp_path: Path) -> None:
    r, diags, report = dynamic(tmp_path, UNCHECKED, samples=3)
    assert r.exit_code == 1, r.output
    assert codes_at(diags) == {("RLX802", "error", 20, 7)}
    op = ops(report)["move_surface"]
    assert op["wrong_direction"] == op["applications"] == 3
    assert op["order"] == {"harder": 3} and op["pairs"] == 0  # no pair, no rollout
    (d,) = [d for d in diags if d["code"] == "RLX802"]
    assert "harder than its state" in d["message"]


def test_unrelax_that_makes_states_unsolvable_is_a_warning(tmp_path: Path) -> None:
    r, diags, report = dynamic(tmp_path, ROADBLOCK, samples=4)
    assert r.exit_code == 0, r.output  # a warning
    assert codes_at(diags) == {("RLX804", "warning", 26, 9)}
    assert ops(report)["add_car_ahead"]["made_unsolvable"] > 0
    assert run("lint", "--dynamic", "--strict", "--samples", "4", ROADBLOCK).exit_code == 1


def test_an_operation_that_raises_is_reported_and_the_check_goes_on(tmp_path: Path) -> None:
    r, diags, report = dynamic(tmp_path, RAISING, *TOY, samples=12)
    assert r.exit_code == 1, r.output
    assert codes_at(diags) == {("RLX803", "error", 24, 9)}
    op = ops(report)["add_obstacle_behind"]
    assert op["raised"] > 0 and op["pairs"] > 0  # the other applications were still tried
    assert "HelperFault" in next(f["detail"] for f in report["findings"])


def test_an_operation_that_hangs_is_stopped_and_reported(tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(dynamic_lint, "DEFAULT_LIMITS", dynamic_lint.Limits(apply_seconds=0.2))
    r, diags, report = dynamic(tmp_path, HANGING, *TOY, samples=12)
    assert r.exit_code == 1, r.output
    assert codes_at(diags) == {("RLX803", "error", 24, 9)}
    op = ops(report)["add_obstacle_behind"]
    assert op["timeouts"] == 1  # not applied again after its first hang
    assert report["seconds"] < 10


def test_pairs_nothing_can_settle_are_notes(tmp_path: Path) -> None:
    """No search: a wrong order shows only as pairs no witness was found for."""
    r, diags, report = dynamic(tmp_path, BLIND, *TOY, *GREEDY, "--strict", samples=10)
    assert r.exit_code == 0, r.output  # notes fail nothing, not even --strict
    assert codes_at(diags) == {("RLX805", "note", 20, 7), ("RLX805", "note", 28, 9)}
    op = ops(report)["add_obstacle_ahead"]
    assert op["not_confirmed"] > 0 and op["counterexample"] == 0
    (u, *_) = [u for u in report["not_confirmed"] if u["operation"] == "add_obstacle_ahead"]
    assert u["harder_actions"] and u["search"] == "no search"
    assert_pairs_add_up(report)


def test_stand_in_operations_that_raise_or_loop(monkeypatch: pytest.MonkeyPatch) -> None:
    """Any exception type, and a loop in the operation itself, not just in a helper."""
    from tests.fixtures.toy_domain import ToyAdapter, toy_compiled

    class Boom:
        name, direction, source = "boom", "relax", "x.relax:3:7"

        def apply(self, view: Any, rng: Any, helpers: Any) -> Any:
            raise SystemError("boom")

    class Loop:
        name, direction, source = "loop", "unrelax", "x.relax:9:9"

        def apply(self, view: Any, rng: Any, helpers: Any) -> Any:
            while True:
                pass

    compiled = toy_compiled()
    compiled.relaxations, compiled.unrelaxations = [Boom()], [Loop()]
    report = dynamic_lint.check_operations(
        compiled, ToyAdapter(), None, samples=3, seed=0,
        limits=dynamic_lint.Limits(apply_seconds=0.1))
    assert report.tallies["boom"].raised == 3 and report.tallies["loop"].timeouts == 1
    found = {(d.code, d.line, d.column) for d in dynamic_lint.diagnostics(report, "x.relax")}
    assert found == {("RLX803", 3, 7), ("RLX803", 9, 9)}


# ---- what must stay clean --------------------------------------------------------------------


def test_shipped_highway_and_lunar_lander_specs_pass_strict(tmp_path: Path) -> None:
    for spec, samples in ((SPECS / "highway.relax", 8), (SPECS / "lunar_lander.relax", 4)):
        r, diags, report = dynamic(tmp_path, spec, "--strict", samples=samples)
        assert r.exit_code == 0, r.output
        assert not codes_at(diags)
        assert_pairs_add_up(report)
        assert all(o["pairs"] > 0 for o in report["operations"])
        assert not report["findings"]


def test_fixed_fixtures_pass_strict() -> None:
    fixed = [FIXED / p.name for p in (ADD_CAR, ROADBLOCK, UNCHECKED)]
    r = run("lint", "--dynamic", "--strict", "--samples", "4", *fixed)
    assert r.exit_code == 0, r.output
    assert "RLX8" not in r.output
    r = run("lint", "--dynamic", "--strict", "--samples", "10", *TOY, *GREEDY,
            FIXED / RAISING.name, FIXED / HANGING.name, FIXED / BLIND.name)
    assert r.exit_code == 0, r.output
    assert "RLX8" not in r.output


def test_swapped_lunar_lander_order_is_not_claimed_without_proof(tmp_path: Path) -> None:
    """Raising the surface declared a relaxation: wrong, but on LunarLander the bounded
    search finds landings or runs out of budget; it can prove a state unsolvable only when
    every action sequence crashes within a few steps. So the check must not claim an
    error: whatever it does not confirm is a note."""
    r, diags, report = dynamic(tmp_path, LUNAR_SWAPPED, samples=4)
    assert r.exit_code == 0, r.output
    assert not codes_at(diags)
    assert_pairs_add_up(report)
    assert ops(report)["raise_surface"]["pairs"] > 0


# ---- the output ------------------------------------------------------------------------------


def test_the_terminal_table_names_each_confirmation() -> None:
    r = run("lint", "--dynamic", "--samples", "3", SPECS / "highway.relax")
    assert r.exit_code == 0, r.output
    for column in ("pairs", "harder lost", "same actions", "policy", "search",
                   "not confirmed", "counterex.", "wrong dir", "timeout"):
        assert column in r.output
    assert "remove_car_ahead" in r.output and "add_car_ahead" in r.output


def test_the_check_is_reproducible(tmp_path: Path) -> None:
    def strip(report: dict[str, Any]) -> dict[str, Any]:
        report = dict(report, seconds=0)
        report["operations"] = [dict(o, seconds=0) for o in report["operations"]]
        return report

    a = dynamic(tmp_path, ROADBLOCK, samples=3)[2]
    b = dynamic(tmp_path, ROADBLOCK, samples=3)[2]
    assert strip(a) == strip(b)


def test_without_dynamic_lint_is_unchanged() -> None:
    r = run("lint", SPECS / "highway.relax")
    assert r.exit_code == 0
    assert r.output == "All checks passed (1 file).\n"


def test_bad_samples_is_a_usage_error() -> None:
    assert run("lint", "--dynamic", "--samples", "0", SPECS / "highway.relax").exit_code == 2


def test_chains_of_a_composed_spec_are_checked_as_a_whole(tmp_path: Path) -> None:
    """`compose 2`: the oracles draw chains of two operations, so the check tries them
    too, one tally per direction; a chain of the unsound relaxation is a counterexample
    like the operation itself, and the shipped spec's chains pass."""
    text = ADD_CAR.read_text().replace("truncation failure", "truncation failure\n  compose 2")
    spec = tmp_path / "composed.relax"
    spec.write_text(text)
    policy = ROOT / "policies" / "highway_dqn_v0.zip"
    r, diags, report = dynamic(tmp_path, spec, "--policy", policy, samples=6)
    assert r.exit_code == 1, r.output
    # chains report at their first operation: the relax chains at the relax (17:7), and
    # the unrelax chains (removals, which `fewer cars` also gets wrong) at the unrelax
    assert codes_at(diags) == {("RLX801", "error", 17, 7), ("RLX801", "error", 24, 9)}
    chain = ops(report)["relax chains (2..2)"]
    assert chain["pairs"] > 0 and chain["counterexample"] > 0
    assert any(f["operation"] == "relax chains (2..2)" and f["kind"] == "counterexample"
               for f in report["findings"])
    assert_pairs_add_up(report)
    r, _, report = dynamic(tmp_path, SPECS / "highway.relax", "--strict", samples=8)
    assert r.exit_code == 0, r.output
    shipped = ops(report)
    assert shipped["unrelax chains (2..3)"]["pairs"] > 0
    assert shipped["relax chains (2..3)"]["pairs"] > 0
