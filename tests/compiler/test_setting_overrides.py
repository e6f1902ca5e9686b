"""`pifuzz fuzz --set NAME=VALUE`: an override passes exactly when the same value written
in a spec's `fuzz` block would, and every refusal names the pair."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from pifuzz_dsl.compiler.settings import RULES, Settings, parse_setting_overrides


@given(st.sampled_from(sorted(n for n, r in RULES.items() if r.kind in ("prob", "float"))),
       st.floats(allow_nan=True, allow_infinity=True, width=32))
def test_a_number_passes_exactly_when_its_rule_admits_it(name: str, value: float) -> None:
    rule = RULES[name]
    admitted = value == value and rule.lo <= value <= rule.hi
    text = repr(float(value))
    if admitted:
        assert parse_setting_overrides([f"{name}={text}"]) == {name: float(text)}
        Settings(**parse_setting_overrides([f"{name}={text}"]))
    else:
        with pytest.raises(ValueError, match=f"--set {name}="):
            parse_setting_overrides([f"{name}={text}"])


@given(st.integers(min_value=-10, max_value=20_000))
def test_integer_settings_take_integers_only(value: int) -> None:
    rule = RULES["walk_length"]
    if rule.lo <= value <= rule.hi:
        assert parse_setting_overrides([f"walk_length={value}"]) == {"walk_length": value}
    else:
        with pytest.raises(ValueError, match="out of range"):
            parse_setting_overrides([f"walk_length={value}"])
    with pytest.raises(ValueError, match="integer"):
        parse_setting_overrides([f"walk_length={value}.5"])


def test_a_zero_probability_is_a_float_and_a_choice_is_a_word() -> None:
    assert parse_setting_overrides(["pol_prob=0", "truncation=failure"]) == {
        "pol_prob": 0.0, "truncation": "failure"}
    with pytest.raises(ValueError, match="must be one of"):
        parse_setting_overrides(["truncation=sometimes"])


@pytest.mark.parametrize("pair, message", [
    ("pol_prob", "NAME=VALUE"),
    ("=3", "NAME=VALUE"),
    ("pol_prob=", "NAME=VALUE"),
    ("polprob=0.1", "did you mean `pol_prob`"),
])
def test_malformed_pairs_are_refused_by_name(pair: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_setting_overrides([pair])


def test_a_setting_given_twice_is_refused() -> None:
    with pytest.raises(ValueError, match="given twice"):
        parse_setting_overrides(["pol_prob=0", "pol_prob=0.1"])
