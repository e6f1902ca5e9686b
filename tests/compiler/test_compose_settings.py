"""The `compose` and `candidates` settings: checked like every setting, and left out of
the IR at their defaults, so a spec that does not set them compiles to the same IR (and
hash) as before they existed."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from pifuzz_dsl.compiler.compile import compile_text
from pifuzz_dsl.compiler.settings import Settings, SettingsError, settings_from_values

HEAD = """domain toy
state { cars: set[4] of { x: int in 0..9 } }
harder when { more cars }
unrelax add_car "add a car" { param x in 0..9  add cars { x: x } }
"""


def spec(lines: str) -> str:
    return HEAD + "fuzz { div_thresh 1.0 walk_length 3 " + lines + " }\n"


def ir(lines: str) -> dict:
    result = compile_text(spec(lines), "toy.relax")
    assert result.ir is not None, [d.message for d in result.bag.sorted()]
    return result.ir


def codes(lines: str) -> list[str]:
    return [d.code for d in compile_text(spec(lines), "toy.relax").bag.sorted()]


def test_defaults_leave_the_ir_as_it_was() -> None:
    plain = ir("")
    assert "compose" not in plain["settings"] and "candidates" not in plain["settings"]
    spelled = ir("compose 1 candidates sampled")
    assert spelled["settings"] == plain["settings"]


@settings(max_examples=30, deadline=None, derandomize=True)
@given(compose=st.integers(1, 8), mode=st.sampled_from(["sampled", "distinct"]))
def test_any_valid_value_compiles_and_loads_back(compose: int, mode: str) -> None:
    table = ir(f"compose {compose} candidates {mode}")["settings"]
    loaded = settings_from_values(table)
    assert (loaded.compose, loaded.candidates) == (compose, mode)
    assert loaded.distinct_candidates == (mode == "distinct" or compose > 1)
    assert ("compose" in table) == (compose != 1)
    assert ("candidates" in table) == (mode != "sampled")


@given(compose=st.one_of(st.integers(-5, 0), st.integers(9, 50)))
@settings(max_examples=10, deadline=None, derandomize=True)
def test_compose_out_of_range_is_rlx601(compose: int) -> None:
    assert "RLX601" in codes(f"compose {compose}")


def test_bad_words_are_rlx605() -> None:
    assert "RLX605" in codes("compose 2.5")
    assert "RLX605" in codes("candidates all")


def test_an_ir_table_is_checked_too() -> None:
    for bad in ({"compose": 0}, {"compose": True}, {"candidates": "many"}):
        try:
            settings_from_values(bad)
        except SettingsError as err:
            assert next(iter(bad)) in str(err)
        else:
            raise AssertionError(f"{bad} was accepted")
    assert settings_from_values({}) == Settings()
