"""Read-only marks at compile time: RLX217 for an effect on a variable the adapter's schema
marks read-only (wherever the mark sits: on the leaf, or on an enclosing record, list or
set), the same notion of "read-only" the runtime diff enforces, and IRs that do not copy
the marks (so an adapter that gains marks leaves older IRs re-provable)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from envs.lunar_lander.schema import SCHEMA as LUNAR
from pifuzz_dsl.compiler.compile import compile_path, compile_text
from pifuzz_dsl.schema import is_readonly, readonly_keys, without_marks
from tests.domain.view_gen import schemas, sites, views

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "specs"
SCHEMA_ONLY = FIXTURES / "valid" / "lunar_lander_schema_only.relax"


def _key(steps: tuple[str | int, ...]) -> str:
    """A view path in the compiler's key notation (``terrain[*].x``)."""
    out = str(steps[0])
    for s in steps[1:]:
        out += "[*]" if isinstance(s, int) else f".{s}"
    return out


@settings(max_examples=150, deadline=None)
@given(st.data())
def test_the_compilers_read_only_keys_are_the_schemas_marks(data: st.DataObject) -> None:
    """Every place of every generated view is read-only for the compiler exactly when a
    mark on it or on something enclosing it says so (the generator's own account, which
    tests/domain checks against the runtime diff)."""
    schema = data.draw(schemas())
    view = data.draw(views(schema))
    marks = readonly_keys(schema.variables)
    for site in sites(view, schema):
        assert (is_readonly(_key(site.steps), marks) is not None) == site.readonly, site


def _marks(x: Any) -> list[str]:
    if isinstance(x, dict):
        return [k for k in x if k in ("readonly", "identity")] + [
            m for v in x.values() for m in _marks(v)]
    if isinstance(x, list):
        return [m for v in x for m in _marks(v)]
    return []


@settings(max_examples=100, deadline=None)
@given(schemas())
def test_without_marks_keeps_the_shape_and_drops_every_mark(schema: Any) -> None:
    for name, t in schema.variables.items():
        bare = without_marks(t)
        assert not _marks(bare.model_dump()), name
        assert readonly_keys({name: bare}) == frozenset()
        assert without_marks(bare) == bare


def test_a_schema_only_spec_does_not_copy_the_adapters_marks_into_its_ir() -> None:
    assert readonly_keys(LUNAR.variables)  # the adapter does mark things read-only
    result = compile_path(SCHEMA_ONLY)
    assert result.ir is not None, result.bag.sorted()
    assert not _marks(result.ir["variables"])
    assert result.ir["variables"] == {
        k: without_marks(t).model_dump() for k, t in LUNAR.variables.items()}


@pytest.mark.parametrize("key", sorted(readonly_keys(LUNAR.variables)))
def test_every_read_only_lunar_variable_is_rlx217_when_written(key: str) -> None:
    """One effect per read-only place of the shipped LunarLander schema (a leaf under each
    mark), in the schema-only spec: RLX217 at the effect, nothing else new."""
    base = SCHEMA_ONLY.read_text(encoding="utf-8")
    t: Any = LUNAR.variables[key.split(".")[0].split("[")[0]]
    for part in key.replace("[*]", ".[*]").split(".")[1:]:  # the type the mark is on
        t = t.element if part == "[*]" else t.fields[part]
    leaf = key
    while not hasattr(t, "lo"):  # then down to a numeric leaf under the mark
        if hasattr(t, "fields"):
            name, t = next((n, f) for n, f in t.fields.items() if f.kind != "bool")
            leaf += f".{name}"
        else:
            t, leaf = t.element, leaf + "[*]"
    if "[*]" in leaf:
        coll, rest = leaf.split("[*]", 1)
        effect = f"  for q in {coll}: q{rest} += delta"
    else:
        effect = f"  {leaf} += delta"
    text = base.replace("  for t in terrain: t.height -= delta", effect, 1)
    assert text != base
    result = compile_text(text, "rlx217_generated.relax")
    hits = [d for d in result.bag.sorted() if d.code == "RLX217"]
    assert len(hits) == 1, [d.code for d in result.bag.sorted()]
    assert hits[0].line == base.splitlines().index("  for t in terrain: t.height -= delta") + 1
