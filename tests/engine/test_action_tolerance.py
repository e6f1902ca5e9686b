"""RuleSeedBug's "different first action" with the spec's ``action_tolerance``: exact
comparison at the default 0 (old specs judge as before), a component-wise tolerance
otherwise, the setting checked by the compiler (a negative one is RLX601 at its
position), kept out of IRs that leave it at 0, and recorded in the evidence."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from pifuzz_dsl.compiler.compile import compile_text
from pifuzz_dsl.compiler.settings import Settings, settings_json
from pifuzz_dsl.engine.oracles import actions_differ
from pifuzz_dsl.engine.records import RuleEvidence

ROOT = Path(__file__).resolve().parents[2]
BIPEDAL = (ROOT / "specs" / "bipedal_walker.relax").read_text()

floats = st.floats(-1.0, 1.0, allow_nan=False, width=32)
actions = st.integers(1, 4).flatmap(lambda n: st.tuples(
    st.lists(floats, min_size=n, max_size=n), st.lists(floats, min_size=n, max_size=n)))


@given(actions)
def test_at_tolerance_zero_any_difference_counts(pair: tuple[list[float], list[float]]) -> None:
    a, b = pair
    assert actions_differ(a, b) == (a != b)
    assert actions_differ(a, a) is False


@given(st.integers(0, 3), st.integers(0, 3))
def test_discrete_actions_compare_exactly(a: int, b: int) -> None:
    assert actions_differ(a, b) == (a != b)


@given(actions, st.floats(0.0, 2.0), st.floats(0.0, 2.0))
def test_a_tolerance_is_the_largest_component_difference_still_counted_as_the_same(
    pair: tuple[list[float], list[float]], tol: float, more: float
) -> None:
    a, b = pair
    gap = float(np.max(np.abs(np.asarray(a, float) - np.asarray(b, float))))
    if tol > 0:
        assert actions_differ(a, b, tol) == (gap > tol)
    assert actions_differ(a, b, tol) == actions_differ(b, a, tol)
    # a wider tolerance never makes more actions differ
    assert actions_differ(a, b, tol + more) <= actions_differ(a, b, tol)


def _bipedal_with(line: str) -> str:
    return BIPEDAL.replace("  action_tolerance 0.05\n", line)


def test_the_setting_is_checked_and_a_negative_one_is_an_error_at_its_place() -> None:
    text = _bipedal_with("  action_tolerance -0.05\n")
    result = compile_text(text, "bw.relax")
    errors = [d for d in result.bag.items if d.code == "RLX601"]
    assert len(errors) == 1 and "action_tolerance" in errors[0].message
    line = next(i for i, s in enumerate(text.splitlines(), 1) if "action_tolerance -" in s)
    assert (errors[0].line, errors[0].column) == (line, 20)


def test_the_shipped_bipedal_spec_states_its_tolerance_and_an_absent_one_is_exact() -> None:
    shipped = compile_text(BIPEDAL, "bw.relax")
    assert shipped.ok and shipped.ir["settings"]["action_tolerance"] == 0.05
    absent = compile_text(_bipedal_with(""), "bw.relax")
    assert absent.ok and "action_tolerance" not in absent.ir["settings"]
    assert Settings().action_tolerance == 0.0
    assert "action_tolerance" not in settings_json(Settings())


def test_evidence_written_before_the_setting_loads_as_exact() -> None:
    base = {"outcome": "failure", "actions": [[0.0]], "witness_outcome": "success",
            "witness_actions": [[0.1]], "first_action": [0.0], "witness_first_action": [0.1]}
    old = RuleEvidence.model_validate(base)
    assert old.action_tolerance == 0.0
    assert RuleEvidence.model_validate({**base, "action_tolerance": 0.05}).action_tolerance == 0.05
