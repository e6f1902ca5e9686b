"""Swapping `relax`/`unrelax` in a shipped spec must turn every effect into an RLX401.

This is the check the paper leaves to the author: an operation declared as relaxing that
actually makes the state harder would make the oracle report false bugs. The test works
on the shipped files themselves (a text transformation, not a fixture), so it follows
the specs as they evolve.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from pifuzz_dsl.compiler.compile import compile_text

ROOT = Path(__file__).resolve().parents[2]
SPECS = ["highway.relax", "lunar_lander.relax"]
_OP_HEAD = re.compile(r"^(relax|unrelax)(\s+)([A-Za-z_]\w*)", re.MULTILINE)


def swap_directions(text: str) -> tuple[str, dict[str, str]]:
    """Swap the keyword of every operation head; return the text and name -> new kind."""
    swapped: dict[str, str] = {}

    def flip(m: re.Match[str]) -> str:
        new = "unrelax" if m.group(1) == "relax" else "relax"
        swapped[m.group(3)] = new
        return f"{new}{m.group(2)}{m.group(3)}"

    return _OP_HEAD.sub(flip, text), swapped


def _op_lines(text: str) -> dict[str, tuple[int, int]]:
    """Operation name -> (first line, last line) of its declaration."""
    lines = text.splitlines()
    spans: dict[str, tuple[int, int]] = {}
    for i, line in enumerate(lines, start=1):
        m = _OP_HEAD.match(line)
        if m:
            end = next(j for j in range(i, len(lines) + 1) if lines[j - 1].startswith("}"))
            spans[m.group(3)] = (i, end)
    return spans


@pytest.mark.parametrize("name", SPECS)
def test_original_spec_has_no_direction_errors(name: str) -> None:
    text = (ROOT / "specs" / name).read_text(encoding="utf-8")
    r = compile_text(text, name)
    assert r.ok
    assert not [d for d in r.bag.items if d.code.startswith("RLX4")]


@pytest.mark.parametrize("name", SPECS)
def test_swapped_operations_report_rlx401(name: str) -> None:
    text = (ROOT / "specs" / name).read_text(encoding="utf-8")
    swapped_text, swapped = swap_directions(text)
    assert len(swapped) >= 2 and set(swapped.values()) == {"relax", "unrelax"}
    r = compile_text(swapped_text, name)
    assert not r.ok, "a spec with swapped directions must not compile"
    rlx401 = [d for d in r.bag.sorted() if d.code == "RLX401"]
    spans = _op_lines(swapped_text)
    for op, kind in swapped.items():
        lo, hi = spans[op]
        inside = [d for d in rlx401 if lo <= d.line <= hi]
        assert inside, f"no RLX401 inside swapped operation `{op}` (lines {lo}..{hi})"
        for d in inside:
            assert d.severity == "error"
            assert f"declared `{kind}`" in d.message
    # the only errors are the direction errors: nothing else broke by the swap
    assert {d.code for d in r.bag.items if d.severity == "error"} == {"RLX401"}


@pytest.mark.parametrize("name", SPECS)
def test_unchecked_silences_rlx401_but_warns(name: str) -> None:
    """`unchecked` is the documented opt-out: no proof, hence no RLX401, but RLX404."""
    text = (ROOT / "specs" / name).read_text(encoding="utf-8")
    swapped_text, swapped = swap_directions(text)
    opted = re.sub(r'^((?:relax|unrelax)\s+\w+\s+"[^"]*")', r"\1 unchecked", swapped_text,
                   flags=re.MULTILINE)
    r = compile_text(opted, name)
    codes = [d.code for d in r.bag.items]
    assert "RLX401" not in codes
    assert codes.count("RLX404") == len(swapped)
