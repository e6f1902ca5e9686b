"""The runtime API the engine calls: compile_file / load_ir / Operator.apply."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from pifuzz_dsl.compiler.runtime import (
    Applied,
    CompileError,
    IRError,
    Rejected,
    compile_file,
    load_ir,
)

REPO = Path(__file__).resolve().parents[2]
FIXTURES = REPO / "tests" / "fixtures"
SPECS = REPO / "specs"


@pytest.fixture(scope="module")
def highway():
    return compile_file(SPECS / "highway.relax")


def test_binding_and_settings(highway):
    assert highway.domain == "highway"
    assert highway.env_id == "pifuzz/Highway-v1"
    assert highway.adapter == "envs.highway.adapter:HighwayAdapter"
    assert highway.adapter_kwargs == {"traffic": "stochastic"}
    assert highway.policy == "policies/highway_dqn.zip"
    s = highway.settings
    assert (s.inc_prob, s.pol_prob, s.div_thresh, s.walk_length) == (0.8, 0.2, 3.6, 3)
    assert (s.oracle_budget, s.phi_seeds, s.truncation, s.max_steps) == (500, 30, "failure", None)
    assert [o.name for o in highway.relaxations] == ["remove_car_ahead"]
    assert [o.name for o in highway.unrelaxations] == [
        "add_car_ahead", "add_car_behind", "add_fast_car_ahead"]
    assert (s.compose, s.candidates) == (3, "distinct")
    assert highway.relaxations[0].source == "specs/highway.relax:17:7"
    assert len(highway.spec_sha256) == 64 and len(highway.ir_hash) == 64


def test_remove_car_ahead_removes_only_cars_ahead(highway, highway_view, highway_helpers):
    before = copy.deepcopy(highway_view)
    op = highway.relaxations[0]
    seen = set()
    for seed in range(20):
        out = op.apply(highway_view, np.random.default_rng(seed), highway_helpers)
        assert isinstance(out, Applied)
        i = out.picked["c"]
        assert before["cars"][i]["cell"] > before["ego"]["cell"]
        assert len(out.view["cars"]) == 2
        remaining = {c["_slot"] for c in out.view["cars"]}
        assert before["cars"][i]["_slot"] not in remaining
        assert 0 in remaining  # the car behind the agent is never picked
        seen.add(i)
    assert seen == {0, 2}
    assert highway_view == before  # apply never mutates its input


def test_remove_not_applicable_without_cars_ahead(highway, highway_view, highway_helpers):
    highway_view["cars"] = [c for c in highway_view["cars"] if c["cell"] < 20]
    out = highway.relaxations[0].apply(highway_view, np.random.default_rng(0), highway_helpers)
    assert isinstance(out, Rejected)
    assert out.kind == "not_applicable"
    assert out.guard_source == "specs/highway.relax:18:3"


def test_add_car_ahead_keeps_a_safe_gap(highway, highway_view, highway_helpers):
    op = highway.unrelaxations[0]
    kinds = {"applied": 0, "guard": 0}
    for seed in range(200):
        out = op.apply(highway_view, np.random.default_rng(seed), highway_helpers)
        if isinstance(out, Rejected):
            assert out.kind == "guard"
            assert out.guard_source.startswith("specs/highway.relax:")
            kinds["guard"] += 1
            continue
        kinds["applied"] += 1
        new = out.view["cars"][-1]
        assert set(new) == {"lane", "cell", "speed"}
        assert new["cell"] - highway_view["ego"]["cell"] == out.params["gap"]
        assert out.params["gap"] >= 2 * (highway_view["ego"]["speed"] + 1)
        assert new["speed"] == (5 if out.params["lane"] == 0 else 1)
        assert new["cell"] <= 99
        assert out.view["cars"][:3] == highway_view["cars"]
    assert kinds["applied"] > 50 and kinds["guard"] > 0


def test_same_rng_state_same_result(highway, highway_view, highway_helpers):
    op = highway.unrelaxations[0]
    a = [op.apply(highway_view, np.random.default_rng(7), highway_helpers) for _ in range(2)]
    assert a[0] == a[1]


def test_bounds_rejection_when_set_is_full(highway, highway_view, highway_helpers):
    car = {"lane": 0, "cell": 0, "speed": 5}
    highway_view["cars"] = [dict(car, cell=i) for i in range(16)]
    for seed in range(50):
        out = highway.unrelaxations[0].apply(
            highway_view, np.random.default_rng(seed), highway_helpers)
        assert isinstance(out, Rejected) and out.kind in ("guard", "bounds")
        if out.kind == "bounds":
            break
    else:
        pytest.fail("a full set never gave a bounds rejection")


def test_load_ir_round_trip_and_hash_check(highway, tmp_path):
    path = tmp_path / "hw.json"
    path.write_text(highway.to_json())
    again = load_ir(path)
    assert again.ir_hash == highway.ir_hash
    data = json.loads(path.read_text())
    data["settings"]["inc_prob"] = 0.5
    with pytest.raises(IRError, match="hash"):
        load_ir(data)
    data = json.loads(path.read_text())
    data["ir_version"] = 99
    with pytest.raises(IRError, match="version"):
        load_ir(data)


def test_compile_error_carries_diagnostics():
    with pytest.raises(CompileError) as info:
        compile_file(FIXTURES / "specs" / "broken" / "rlx401_wrong_direction.relax")
    assert any(d.code == "RLX401" for d in info.value.diagnostics)
