"""`ast.structure_key`, the fast stand-in for comparing `strip_positions` dumps.

`pifuzz fmt` compares the AST of its output with the input's on every run, so the
comparison must be fast and exactly as strict as `strip_positions`: equal keys exactly
when the position-free dumps are equal.
"""

from __future__ import annotations

import itertools
from pathlib import Path

from pifuzz_dsl.language import ast
from pifuzz_dsl.language.parser import parse_source

ROOT = Path(__file__).resolve().parents[2]
FILES = sorted((ROOT / "specs").glob("*.relax")) + sorted(
    (ROOT / "tests" / "fixtures" / "specs").glob("*/*.relax"))


def _specs() -> list[ast.Spec]:
    out = []
    for p in FILES:
        try:
            text = p.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue
        spec, _ = parse_source(text, p.name)
        if spec is not None:
            out.append(spec)
    return out


SPECS = _specs()


def test_key_agrees_with_strip_positions_on_every_pair() -> None:
    assert len(SPECS) > 50
    pairs = [(ast.strip_positions(s), ast.structure_key(s)) for s in SPECS]
    for (strip_a, key_a), (strip_b, key_b) in itertools.combinations(pairs, 2):
        assert (key_a == key_b) == (strip_a == strip_b)


def test_key_ignores_positions_and_comments() -> None:
    text = (ROOT / "specs" / "highway.relax").read_text(encoding="utf-8")
    a, _ = parse_source(text, "h.relax")
    b, _ = parse_source("# new comment\n\n" + text.replace("\n", "\n\n"), "h.relax")
    c, _ = parse_source(text, "h.relax", positions=False)
    assert a is not None and b is not None and c is not None
    assert ast.structure_key(a) == ast.structure_key(b) == ast.structure_key(c)


def test_position_like_text_in_a_string_is_kept() -> None:
    """A description that reads like a position object must not be cut out of the key."""
    text = (ROOT / "specs" / "highway.relax").read_text(encoding="utf-8")
    old = '"remove one car ahead of the agent"'
    assert old in text
    a, _ = parse_source(text.replace(old, '"\\"pos\\":null,x"'), "h.relax")
    b, _ = parse_source(text.replace(old, '"x"'), "h.relax")
    assert a is not None and b is not None
    assert ast.structure_key(a) != ast.structure_key(b)
