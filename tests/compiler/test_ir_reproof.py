"""An IR is untrusted input: loading it re-proves it from the spec source it embeds.

An attacker can edit an IR and recompute its hash (the hash is a checksum, anyone can
compute it). Every such edit to what the proofs cover must be refused on load.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pifuzz_dsl.compiler.compile import compile_path, ir_hash
from pifuzz_dsl.compiler.runtime import Applied, IRError, load_ir

REPO = Path(__file__).resolve().parents[2]
SPECS = sorted((REPO / "specs").glob("*.relax"))


def _ir(path: Path) -> dict[str, Any]:
    result = compile_path(path, display=f"specs/{path.name}")
    assert result.ir is not None
    return result.ir


@pytest.fixture(scope="module")
def highway_ir() -> dict[str, Any]:
    return _ir(REPO / "specs" / "highway.relax")


def _rehash(ir: dict[str, Any]) -> dict[str, Any]:
    ir["ir_hash"] = ir_hash(ir)
    return ir


@pytest.mark.parametrize("spec", SPECS, ids=lambda p: p.name)
def test_every_shipped_ir_loads_and_re_proves(spec: Path) -> None:
    ir = _ir(spec)
    assert ir["spec_source"] == spec.read_text(encoding="utf-8")
    loaded = load_ir(json.loads(json.dumps(ir)))
    assert loaded.ir_hash == ir["ir_hash"]


def test_swapped_relax_and_unrelax_bodies_are_refused(highway_ir: dict[str, Any]) -> None:
    ir = copy.deepcopy(highway_ir)
    relax = next(o for o in ir["operators"] if o["direction"] == "relax")
    unrelax = next(o for o in ir["operators"] if o["direction"] == "unrelax")
    relax["body"], unrelax["body"] = unrelax["body"], relax["body"]
    with pytest.raises(IRError, match="operators"):
        load_ir(_rehash(ir))


def test_a_source_edited_to_match_must_still_compile(highway_ir: dict[str, Any]) -> None:
    ir = copy.deepcopy(highway_ir)
    ir["spec_source"] = ir["spec_source"].replace("relax remove_car_ahead",
                                                  "unrelax remove_car_ahead")
    with pytest.raises(IRError, match="spec_sha256"):
        load_ir(_rehash(ir))


def test_an_old_ir_without_source_needs_its_spec_file(highway_ir: dict[str, Any],
                                                      tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    ir = copy.deepcopy(highway_ir)
    ir["ir_version"] = 1
    del ir["spec_source"]
    _rehash(ir)
    monkeypatch.chdir(REPO)  # the recorded file name is relative to the repository
    assert load_ir(copy.deepcopy(ir)).ir_hash == ir["ir_hash"]
    monkeypatch.chdir(tmp_path)
    with pytest.raises(IRError, match="carries no spec source"):
        load_ir(ir)


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every leaf of the operators and declarations the proofs cover."""
    if isinstance(node, dict):
        return [p for k, v in node.items() for p in _paths(v, (*prefix, k))]
    if isinstance(node, list):
        return [p for i, v in enumerate(node) for p in _paths(v, (*prefix, i))]
    return [prefix]


def _edit(value: Any) -> Any:
    if isinstance(value, bool):
        return not value
    if isinstance(value, (int, float)):
        return value + 1
    if isinstance(value, str):
        return {"relax": "unrelax", "unrelax": "relax", "<=": ">=", ">=": "<="}.get(
            value, value + "x")
    return 0


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                    HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_any_edit_to_a_proven_part_is_refused(highway_ir: dict[str, Any],
                                              data: st.DataObject) -> None:
    covered = ["operators", "variables", "harder", "helpers", "domain", "adapter"]
    leaves = [p for key in covered for p in _paths(highway_ir[key], (key,))]
    path = data.draw(st.sampled_from(leaves))
    ir = copy.deepcopy(highway_ir)
    node: Any = ir
    for step in path[:-1]:
        node = node[step]
    old = node[path[-1]]
    node[path[-1]] = _edit(old)
    with pytest.raises(IRError):
        load_ir(_rehash(ir))


def _strip_helper_checks(node: Any) -> Any:
    """The operators as the version 1 compiler wrote them (no checks on helper calls)."""
    if isinstance(node, dict):
        return {k: _strip_helper_checks(v) for k, v in node.items()
                if not (node.get("k") == "helper" and k in ("checks", "returns"))}
    if isinstance(node, list):
        return [_strip_helper_checks(v) for v in node]
    return node


def test_an_old_campaigns_ir_runs_the_operators_compiled_again(
        highway_ir: dict[str, Any], monkeypatch: pytest.MonkeyPatch) -> None:
    """A version 1 IR (a campaign folder from before the format changed) loads: checked on
    everything but its operators, which are compiled again from its spec and never used
    as stored, even when they were edited."""
    monkeypatch.chdir(REPO)
    old = copy.deepcopy(highway_ir)
    old["ir_version"] = 1
    del old["spec_source"]
    old["operators"] = _strip_helper_checks(old["operators"])
    relax = next(o for o in old["operators"] if o["direction"] == "relax")
    unrelax = next(o for o in old["operators"] if o["direction"] == "unrelax")
    relax["body"], unrelax["body"] = unrelax["body"], relax["body"]  # tampered
    loaded = load_ir(_rehash(old))
    assert loaded.ir_hash == old["ir_hash"]  # the folder's identity is the stored IR's
    assert [o.name for o in loaded.relaxations] == ["remove_car_ahead"]
    view = json.loads((REPO / "tests" / "fixtures" / "views" / "highway_view.json").read_text())
    out = loaded.relaxations[0].apply(view, np.random.default_rng(0))
    assert isinstance(out, Applied)  # the compiled-again body: it removes a car
    assert len(out.view["cars"]) == len(view["cars"]) - 1
    again = copy.deepcopy(old)
    again["operators"] = again["operators"][:1]  # an operation dropped
    with pytest.raises(IRError, match="operations differ"):
        load_ir(_rehash(again))
    again = copy.deepcopy(old)
    again["harder"] = [{**h, "direction": "fewer"} for h in again["harder"]]
    with pytest.raises(IRError, match="harder"):
        load_ir(_rehash(again))


@pytest.mark.parametrize("version", [True, 2.0, "2", None, [2]])
def test_an_ir_version_must_be_an_int(highway_ir: dict[str, Any], version: Any) -> None:
    ir = copy.deepcopy(highway_ir)
    ir["ir_version"] = version
    with pytest.raises(IRError, match="version"):
        load_ir(_rehash(ir))


@pytest.mark.parametrize("source", [5, None, ["x"]])
def test_a_version_2_ir_must_embed_its_source(highway_ir: dict[str, Any], source: Any,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(REPO)  # where the spec file could be found: it must not be used
    ir = copy.deepcopy(highway_ir)
    ir["spec_source"] = source
    with pytest.raises(IRError, match="spec_source"):
        load_ir(_rehash(ir))
