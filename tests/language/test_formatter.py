"""`pifuzz fmt` must be safe to run on any spec: idempotent, meaning-preserving, lossless
for comments.

Meaning is compared on the IR: formatting changes where things are (every ``src`` /
``source`` position), the file's bytes (``spec_sha256`` and so ``ir_hash``) and the
source text a ``require`` keeps for messages (``text``), and nothing else.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest

from pifuzz_dsl.compiler.compile import compile_text
from pifuzz_dsl.language.formatter import format_source

ROOT = Path(__file__).resolve().parents[2]
SPECS = sorted((ROOT / "tests" / "fixtures" / "specs" / "valid").glob("*.relax")) + sorted(
    (ROOT / "specs").glob("*.relax")
)
IDS = [p.stem for p in SPECS]

SOURCE_DEPENDENT = {"spec_sha256", "ir_hash", "src", "source", "text", "spec_source"}
"""IR keys whose value depends on the source text itself, not on what it means."""


def _strip(node: Any) -> Any:
    if isinstance(node, dict):
        return {k: _strip(v) for k, v in node.items() if k not in SOURCE_DEPENDENT}
    if isinstance(node, list):
        return [_strip(v) for v in node]
    return node


def _fmt(text: str, name: str) -> str:
    r = format_source(text, name)
    assert r.text is not None, r.diagnostics
    assert not r.diagnostics
    return r.text


def _ir(text: str, name: str) -> dict[str, Any]:
    r = compile_text(text, name)
    assert r.ir is not None, [(d.code, d.line, d.column) for d in r.bag.sorted()]
    return r.ir


@pytest.mark.parametrize("path", SPECS, ids=IDS)
def test_format_is_idempotent(path: Path) -> None:
    once = _fmt(path.read_text(encoding="utf-8"), path.name)
    assert _fmt(once, path.name) == once
    assert once.endswith("\n") and not once.endswith("\n\n")


@pytest.mark.parametrize("path", SPECS, ids=IDS)
def test_formatted_spec_compiles_to_the_same_ir(path: Path) -> None:
    original = path.read_text(encoding="utf-8")
    formatted = _fmt(original, path.name)
    before, after = _ir(original, path.name), _ir(formatted, path.name)
    assert _strip(after) == _strip(before)
    # positions are the only thing allowed to differ, and the file name is kept
    assert after["source"] == before["source"]


def test_strip_keeps_meaningful_fields() -> None:
    """The comparison above must not be vacuous: stripping keeps the operators' bodies."""
    ir = _ir((ROOT / "specs" / "highway.relax").read_text(encoding="utf-8"), "highway.relax")
    stripped = _strip(ir)
    assert stripped["operators"][1]["body"], "the unrelax body survives stripping"
    assert stripped["settings"] == ir["settings"]
    assert "spec_sha256" not in stripped and "ir_hash" not in stripped


def test_a_changed_meaning_is_detected() -> None:
    """Sanity of the IR comparison: a different constant gives a different stripped IR."""
    text = (ROOT / "specs" / "highway.relax").read_text(encoding="utf-8")
    changed = text.replace("param gap in 4..40", "param gap in 5..40")
    assert changed != text
    assert _strip(_ir(changed, "h")) != _strip(_ir(text, "h"))


def _comments(text: str) -> list[str]:
    """Comment texts in order (a '#' never occurs inside the corpus's strings)."""
    return [m.group(0).rstrip() for m in re.finditer(r"#[^\n]*", text)]


@pytest.mark.parametrize("path", SPECS, ids=IDS)
def test_comments_are_preserved(path: Path) -> None:
    original = path.read_text(encoding="utf-8")
    formatted = _fmt(original, path.name)
    assert _comments(formatted) == _comments(original)


def test_compact_spec_is_reformatted_and_keeps_trailing_comments() -> None:
    path = ROOT / "tests" / "fixtures" / "specs" / "valid" / "lunar_lander_compact.relax"
    original = path.read_text(encoding="utf-8")
    formatted = _fmt(original, path.name)
    assert formatted != original
    lines = formatted.splitlines()
    assert lines[0] == ("domain lunar_lander  # a compact, hand-written layout that "
                        "`pifuzz fmt` rewrites")
    assert "  for t in terrain: t.height += d  # every point" in lines
    assert "  require all t in terrain: t.height <= min(lander.y - 2.0, 13.3)" in lines
    assert 'relax lower "lower the \\"whole\\" surface" {' in lines
    # the own-line comment stays right before the declaration that followed it
    i = lines.index("# descriptions may hold escaped quotes")
    assert lines[i + 1].startswith("relax lower ")


def test_comment_inside_a_block_is_kept_in_place() -> None:
    src = (
        "domain highway\n"
        'adapter "envs.highway.adapter:HighwayAdapter"\n'
        "harder when { more cars }\n"
        'relax r "d" {\n'
        "  # why we pick this car\n"
        "  pick c from cars where c.cell > ego.cell   # ahead only\n"
        "  remove c\n"
        "}\n"
    )
    out = _fmt(src, "inline.relax")
    lines = out.splitlines()
    i = lines.index("  # why we pick this car")
    assert lines[i + 1] == "  pick c from cars where c.cell > ego.cell  # ahead only"
