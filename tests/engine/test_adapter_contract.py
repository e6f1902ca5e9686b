"""The adapter contract suite: every adapter pifuzz ships (and every example's) keeps the
contract of `pifuzz_dsl.engine.contract`; adapters broken on purpose fail exactly the
check their mistake breaks; whatever an adapter raises or however it hangs, the checker
reports a failed check and never crashes.

This is the one place the protocol's rules are tested on real adapters (restore
exactness, JSON round trips, fresh instances, view round trips and rejections, keyed
randomness, batched == one at a time, search witnesses); the per-domain test files keep
only what is particular to a domain. The quick budget keeps it within CI's time.
"""

from __future__ import annotations

import functools
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pifuzz_dsl.cli.adapter_commands import load_target
from pifuzz_dsl.compiler.view_check import view_violation
from pifuzz_dsl.domain.diff import diff_views
from pifuzz_dsl.domain.validation import validate_view
from pifuzz_dsl.engine import contract_views as views
from pifuzz_dsl.engine.adapter import CandidateRejected
from pifuzz_dsl.engine.contract import CHECKS, QUICK, ContractReport, check_adapter
from pifuzz_dsl.schema import StateSchema
from tests.domain import view_gen
from tests.fixtures import broken_adapters as broken
from tests.fixtures.faulty_env import FaultyToyAdapter
from tests.fixtures.hostile_adapters import (
    BlindToyAdapter,
    HangingHelperToyAdapter,
    HelperToyAdapter,
    RaisingHelperToyAdapter,
)
from tests.fixtures.toy_domain import GreedyToyPolicy, ToyAdapter

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = sorted((ROOT / "specs").glob("*.relax")) + sorted((ROOT / "examples").glob("*/*.relax"))

ALWAYS = ("random-init", "restore", "json-round-trip", "fresh-adapter", "fresh-process",
          "view-schema",
          "view-round-trip", "view-acceptance", "view-rejection", "state-vector",
          "observation-space", "action-space")
"""Checks every adapter takes part in: none of them may be skipped."""


IN_PROCESS = ("fresh-process",)
"""Skipped for the fixture adapters but where it is the point (a spawned process costs a
second): the shipped adapters and the process tests below run it."""


def failures(report: Any) -> str:
    return "; ".join(f"{r.name}: {r.reason}" for r in report.results if r.status == "fail")


# -- shipped adapters --------------------------------------------------------------------


@functools.cache
def shipped_report(spec: Path) -> ContractReport:
    """The contract on a spec's adapter alone (a stand-in policy; the CLI test runs one
    with its policy), once per test session."""
    target = load_target(spec, no_policy=True)
    try:
        return check_adapter(target.adapter, factory=target.factory, budget=QUICK)
    finally:
        target.adapter.close()


@pytest.mark.parametrize("spec", SHIPPED, ids=lambda p: str(p.relative_to(ROOT)))
def test_shipped_adapter_keeps_the_contract(spec: Path) -> None:
    report = shipped_report(spec)
    assert report.ok, failures(report)
    skipped = [r.name for r in report.results if r.status == "skip" and r.name in ALWAYS]
    assert not skipped, f"{spec.name}: checks that apply to every adapter were skipped: {skipped}"


def test_every_shipped_capability_is_checked() -> None:
    """Highway offers helpers, batching and both searches, and has a set of cars: none of
    its checks may be skipped (the suite would not notice a check quietly skipping)."""
    report = shipped_report(ROOT / "specs" / "highway.relax")
    assert [r.name for r in report.results if r.status != "pass"] == []
    assert "witnesses replayed" in report.result("search-witness").reason
    assert not report.result("search-witness").reason.endswith(" 0 witnesses replayed to success")
    assert "removals" in report.result("keyed-randomness").reason


# -- fixture adapters: good ones pass, broken ones fail their own check -------------------

GOOD = [
    (ToyAdapter, GreedyToyPolicy),
    (HelperToyAdapter, GreedyToyPolicy),
    (BlindToyAdapter, GreedyToyPolicy),
    (broken.WindyToyAdapter, GreedyToyPolicy),
    (broken.KeyedDriftAdapter, broken.DriftPolicy),
]


@pytest.mark.parametrize(("cls", "policy"), GOOD, ids=lambda c: getattr(c, "__name__", ""))
@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1))
def test_good_fixture_adapters_pass_under_any_seed(cls: type, policy: type, seed: int) -> None:
    """No false alarms: a correct adapter passes whatever the checks' seed."""
    report = check_adapter(cls(), factory=cls, policy=policy(), budget=QUICK, seed=seed,
                           skip=IN_PROCESS)
    assert report.ok, failures(report)


BROKEN = [
    (broken.StreamReuseToyAdapter, {"restore", "json-round-trip", "view-acceptance"}, "restore",
     "run again right away"),
    (broken.KeyErrorViewToyAdapter, {"view-acceptance"}, "view-acceptance", "KeyError"),
    (broken.UncheckedViewToyAdapter, {"view-rejection"}, "view-rejection",
     "accepted a view outside the schema"),
    (broken.GlobalRandomToyAdapter, {"random-init"}, "random-init", "its generator only"),
    (broken.SharedSeedBatchToyAdapter, {"batched"}, "batched", "batched run differs"),
    (broken.WrongWitnessToyAdapter, {"search-witness"}, "search-witness",
     "does not succeed when replayed"),
    (broken.WrongHelperToyAdapter, {"helpers"}, "helpers", "not a value of its declared type"),
    (RaisingHelperToyAdapter, {"helpers"}, "helpers", "raised HelperFault"),
    (broken.UnkeyedDriftAdapter, {"keyed-randomness"}, "keyed-randomness",
     "draws depend on the other elements"),
]


@pytest.mark.parametrize(("cls", "expected", "check", "phrase"), BROKEN,
                         ids=[b[0].__name__ for b in BROKEN])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_broken_adapter_fails_exactly_its_check(cls: type, expected: set[str], check: str,
                                                  phrase: str, seed: int) -> None:
    policy = broken.DriftPolicy() if "Drift" in cls.__name__ else GreedyToyPolicy()
    report = check_adapter(cls(), factory=cls, policy=policy, budget=QUICK, seed=seed,
                           skip=IN_PROCESS)
    assert set(report.failed) == expected, failures(report)
    assert phrase in report.result(check).reason


@pytest.mark.parametrize(("cls", "expected"), [(ToyAdapter, []),
                                               (broken.HashSeedToyAdapter, ["fresh-process"])])
def test_runs_must_not_depend_on_the_process(cls: type, expected: list[str],
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("PYTHONHASHSEED", raising=False)  # every process salts hash() anew
    report = check_adapter(cls(), factory=cls, policy=GreedyToyPolicy(), budget=QUICK)
    assert report.failed == expected, failures(report)
    if expected:
        assert "new process runs differently" in report.result("fresh-process").reason


def test_what_an_adapter_raises_fails_checks_and_never_escapes() -> None:
    report = check_adapter(FaultyToyAdapter(raise_rate=0.3, fault_seed=4),
                           policy=GreedyToyPolicy(), budget=QUICK, skip=IN_PROCESS)
    assert len(report.results) == len(CHECKS)
    assert report.failed
    assert all("InjectedFault" in report.result(name).reason for name in report.failed)


def test_a_hanging_adapter_fails_by_the_time_limit() -> None:
    budget = replace(QUICK, check_seconds=0.5)
    keep = {"random-init", "helpers"}
    report = check_adapter(HangingHelperToyAdapter(), budget=budget,
                           skip=[name for name in CHECKS if name not in keep])
    assert report.failed == ["helpers"]
    assert report.result("helpers").reason == "did not finish within 0.5 s"
    assert report.seconds < 10


def test_results_do_not_depend_on_the_run() -> None:
    """Same adapter, same seed: the same results, reasons and counts included."""
    def results(cls: type) -> list[tuple[str, str, str]]:
        report = check_adapter(cls(), factory=cls, policy=broken.DriftPolicy(), seed=7,
                               skip=IN_PROCESS)
        return [(r.name, r.status, r.reason) for r in report.results]

    assert results(broken.UnkeyedDriftAdapter) == results(broken.UnkeyedDriftAdapter)
    assert results(broken.KeyedDriftAdapter) == results(broken.KeyedDriftAdapter)


def test_the_adapter_is_left_as_it_was() -> None:
    adapter = ToyAdapter()
    adapter.max_steps = 17
    check_adapter(adapter, budget=replace(QUICK, horizon=5), skip=IN_PROCESS)
    assert adapter.max_steps == 17
    fresh = ToyAdapter()
    check_adapter(fresh, budget=replace(QUICK, horizon=5), skip=IN_PROCESS)
    assert "max_steps" not in vars(fresh) and fresh.max_steps == ToyAdapter.max_steps


def test_unknown_skip_is_an_error() -> None:
    with pytest.raises(ValueError, match="unknown check 'restor'"):
        check_adapter(ToyAdapter(), skip=["restor"])


# -- the view generators: what they call admitted is admitted, outside is outside ---------


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data(), seed=st.integers(0, 2**32 - 1))
def test_generated_views_are_where_they_claim(data: st.DataObject, seed: int) -> None:
    """Over generated schemas (read-only marks, identities, nested records and lists):
    every edit the contract calls admitted passes the schema's own validation and diff,
    and every edit it calls outside is refused by them."""
    schema = data.draw(view_gen.schemas())
    base = data.draw(view_gen.views(schema))
    rng = np.random.default_rng(seed)
    validate_view(schema, base)
    for edit in views.admitted_edits(base, schema, 12, rng):
        assert view_violation(edit.view, _ir(schema)) is None, edit.what
        diff_views(schema, base, edit.view)  # a ViewError here fails the test
    outside = views.outside_edits(base, schema, 12, rng)
    for edit in outside:
        with pytest.raises(CandidateRejected):
            diff_views(schema, base, edit.view)
            raise AssertionError(f"admitted: {edit.what}")


def _ir(schema: StateSchema) -> dict[str, Any]:
    return {name: t.model_dump() for name, t in schema.variables.items()}


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data(), seed=st.integers(0, 2**32 - 1))
def test_set_edits_reach_every_size_and_keep_identities(data: st.DataObject, seed: int) -> None:
    schema = data.draw(view_gen.schemas())
    base = data.draw(view_gen.views(schema))
    rng = np.random.default_rng(seed)
    for path, t in views.sets(base, schema):
        before = views.get(base, path)
        for i, element in enumerate(before):
            element["_mark"] = i
        for size in range(t.max_size + 1):
            edited = views.get(views.resized(base, path, t, size, rng).view, path)
            kept = [e["_mark"] for e in edited if "_mark" in e]
            assert kept == sorted(set(kept))  # kept elements keep their marks and order
            assert len(kept) == min(size, len(before))
            assert len(edited) <= size and (len(edited) == size or t.identity)
