"""HighwayEnvAdapter (highway-env's highway-fast-v0): snapshots, seeds, JSON, views, spec.

highway-fast steps at ~40 steps/s, so the tests use few, short runs: a handful of states
(initial ones and states after a short walk) and runs of at most ``HORIZON`` steps,
under a cheap deterministic policy of the observation.
"""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from envs.highway_env.adapter import HighwayEnvAdapter, HighwayEnvState, free
from envs.highway_env.schema import MAX_VEHICLES
from pifuzz_dsl.compiler.runtime import Applied, Rejected, compile_file
from pifuzz_dsl.engine.adapter import CandidateRejected, Outcome

ROOT = Path(__file__).resolve().parents[2]
SPEC = ROOT / "specs" / "highway_env.relax"
POLICY = ROOT / "policies" / "highway_env_dqn.zip"
HORIZON = 12


class LinearPolicy:
    """Deterministic batched policy: argmax of a fixed linear map of the observation."""

    def __init__(self, seed: int) -> None:
        self.w = np.random.default_rng(seed).normal(size=(25, 5))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        flat = np.asarray(obs, dtype=np.float64).reshape(len(obs), -1)
        return np.argmax(flat @ self.w, axis=1)


@pytest.fixture(scope="module")
def adapter() -> HighwayEnvAdapter:
    ad = HighwayEnvAdapter(lanes_count=2, vehicles_count=10)
    yield ad
    ad.close()


@pytest.fixture(scope="module")
def states(adapter: HighwayEnvAdapter) -> list[HighwayEnvState]:
    """Two initial states and one after a 3-step walk (time, speeds and lanes moved on)."""
    rng = np.random.default_rng(11)
    found = [adapter.random_init(rng), adapter.random_init(rng)]
    adapter.set_state(adapter.random_init(rng))
    adapter.set_seed(5)
    for a in (3, 1, 0):
        assert adapter.step(a).outcome is None
    found.append(adapter.get_state())
    return found


def trace(ad: HighwayEnvAdapter, state: HighwayEnvState, seed: int, policy=None,
          steps: int = HORIZON) -> list[tuple]:
    """Everything a run shows: observations (bytes), rewards, outcomes, every vehicle's
    position and speed by view id, and the actions."""
    policy = policy or LinearPolicy(0)
    ad.set_state(state)
    ad.set_seed(seed)
    out = []
    for _ in range(steps):
        obs = ad.observe()
        action = int(policy(obs[None])[0])
        res = ad.step(action)
        assert np.array_equal(res.observation, ad.observe())  # observe() == step's obs
        env = ad._env
        cars = {vid: (v.position.tobytes(), float(v.speed), v.heading)
                for v, vid in zip(env.road.vehicles, ad._ids, strict=True)}
        out.append((action, res.observation.tobytes(), res.reward, res.outcome, cars))
        if res.outcome is not None:
            break
    return out


def test_spaces_horizon_and_traffic(adapter: HighwayEnvAdapter) -> None:
    assert adapter.gamma == 0.8
    assert adapter.max_steps == 30  # duration 30 s at 1 policy step per second
    assert adapter.observation_space.shape == (5, 5)
    assert adapter.action_space.n == 5
    assert len(adapter.random_init(np.random.default_rng(3)).env.road.vehicles) == 11


def test_the_seed_changes_nothing(adapter, states) -> None:
    """Stepping draws nothing (module docstring), so every seed gives the same run. (That
    the same seed gives the same run is the contract suite's.)"""
    for s in states:
        assert trace(adapter, s, seed=12345) == trace(adapter, s, seed=7)


def test_a_run_draws_no_random_numbers(adapter, states) -> None:
    adapter.set_state(states[2])
    adapter.set_seed(42)
    before = copy.deepcopy(adapter._env.np_random.bit_generator.state)
    for _ in range(HORIZON):
        if adapter.step(1).outcome is not None:
            break
    assert adapter._env.road.np_random is adapter._env.np_random
    assert adapter._env.np_random.bit_generator.state == before


def test_stored_states_are_not_aliased(adapter, states) -> None:
    s = states[2]
    frozen = json.dumps(adapter.state_to_json(s))
    adapter.set_state(s)
    assert adapter.step(1).outcome is None
    got = adapter.get_state()
    got_json = json.dumps(adapter.state_to_json(got))
    for _ in range(3):
        if adapter.step(1).outcome is not None:
            break
    assert json.dumps(adapter.state_to_json(s)) == frozen
    assert json.dumps(adapter.state_to_json(got)) == got_json
    assert got.env is not adapter._env


def test_a_crashed_state_survives_the_json_round_trip(adapter, states) -> None:
    """Crash flags and impacts too (the contract suite round-trips states in general)."""
    adapter.set_state(states[0])
    for _ in range(adapter.max_steps):
        if adapter.step(3).outcome is not None:
            break
    crashed = adapter.get_state()
    back = adapter.state_from_json(json.loads(json.dumps(adapter.state_to_json(crashed))))
    assert back.ego.crashed == crashed.ego.crashed
    assert json.dumps(adapter.state_to_json(back)) == json.dumps(adapter.state_to_json(crashed))


def test_json_is_validated(adapter, states) -> None:
    good = adapter.state_to_json(states[0])
    bad_class = copy.deepcopy(good)
    bad_class["vehicles"][1]["class"] = "os.system"
    bad_attr = copy.deepcopy(good)
    bad_attr["vehicles"][1]["attrs"]["__class__"] = "x"
    bad_config = copy.deepcopy(good)
    bad_config["config"]["other_vehicles_type"] = "evil.module.Vehicle"
    missing = copy.deepcopy(good)
    del missing["vehicles"][2]["attrs"]["speed"]
    for data in (bad_class, bad_attr, bad_config, missing, {"format": "x"}):
        with pytest.raises(ValueError):
            adapter.state_from_json(data)


def test_view_fields_and_ids(adapter, states) -> None:
    s = states[2]
    view = adapter.to_view(s)
    assert set(view) == {"ego", "vehicles"}
    assert set(view["ego"]) == {"lane", "x", "speed"}
    assert all(set(v) == {"lane", "x", "speed", "_id"} for v in view["vehicles"])
    adapter.from_view(s, view)
    assert view == adapter.to_view(s)  # from_view leaves both its inputs alone


def test_from_view_removes_and_adds(adapter, states) -> None:
    s = states[0]
    view = adapter.to_view(s)
    gone = view["vehicles"].pop(3)
    removed = adapter.from_view(s, view)
    assert len(removed.env.road.vehicles) == len(s.env.road.vehicles) - 1
    assert gone["_id"] not in removed.ids
    assert adapter.to_view(removed) == view

    ego = view["ego"]
    lane = 1 - ego["lane"]
    x = ego["x"] - 40.0  # behind the ego, nobody there in an initial state
    assert free(view, lane, x)
    view["vehicles"].append({"lane": lane, "x": x, "speed": 21.5})
    added = adapter.from_view(removed, view)
    new = added.env.road.vehicles[-1]
    assert added.ids[-1] == removed.next_id and added.next_id == removed.next_id + 1
    assert type(new).__name__ == "IDMVehicle"
    assert new.lane_index[2] == lane and new.target_lane_index[2] == lane
    assert float(new.position[0]) == x and float(new.position[1]) == 4.0 * lane
    assert new.heading == 0.0 and new.speed == 21.5 and new.target_speed == 21.5
    assert new.DELTA == 4.0 and "DELTA" not in vars(new)  # deterministic, no draw
    assert new.check_collisions is False  # as highway-fast makes its traffic
    assert adapter.to_view(added)["vehicles"][-1] == {
        "lane": lane, "x": x, "speed": 21.5, "_id": removed.next_id}
    # The added vehicle survives JSON and drives.
    back = adapter.state_from_json(json.loads(json.dumps(adapter.state_to_json(added))))
    assert trace(adapter, back, 0, steps=4) == trace(adapter, added, 0, steps=4)


def test_from_view_changes_existing_vehicles(adapter, states) -> None:
    s = states[0]
    view = adapter.to_view(s)
    far = max(view["vehicles"], key=lambda v: v["x"])
    far.update(lane=1 - far["lane"], x=far["x"] + 30.0, speed=18.0)
    moved = adapter.from_view(s, view)
    v = moved.env.road.vehicles[moved.ids.index(far["_id"])]
    assert (v.lane_index[2], v.target_lane_index[2]) == (far["lane"], far["lane"])
    assert float(v.position[0]) == far["x"] and v.speed == 18.0
    assert adapter.to_view(moved) == view


def test_from_view_rejects_what_cannot_be_realised(adapter, states) -> None:
    s = states[0]
    base = adapter.to_view(s)
    ego = base["ego"]
    other = base["vehicles"][0]

    def with_vehicle(**record) -> dict:
        view = copy.deepcopy(base)
        view["vehicles"].append(record)
        return view

    cases = {
        "ego": with_vehicle(lane=ego["lane"], x=ego["x"] + 3.0, speed=25.0),
        "vehicle": with_vehicle(lane=other["lane"], x=other["x"] - 2.0, speed=25.0),
        "road": with_vehicle(lane=0, x=10_500.0, speed=25.0),
        "lane": with_vehicle(lane=2, x=ego["x"] + 60.0, speed=25.0),
        "speed": with_vehicle(lane=0, x=ego["x"] - 60.0, speed=55.0),
    }
    crowded = copy.deepcopy(base)
    crowded["vehicles"] += [
        {"lane": 0, "x": 2000.0 + 20 * i, "speed": 25.0} for i in range(MAX_VEHICLES)
    ]
    cases["count"] = crowded
    for name, view in cases.items():
        with pytest.raises(CandidateRejected) as err:
            adapter.from_view(s, view)
        assert err.value.reason, name
    unknown = copy.deepcopy(base)
    unknown["vehicles"][0]["_id"] = 999
    twice = copy.deepcopy(base)
    twice["vehicles"][1]["_id"] = twice["vehicles"][0]["_id"]
    for view in (unknown, twice, {"ego": ego}):
        with pytest.raises(ValueError):
            adapter.from_view(s, view)


def test_free_helper() -> None:
    view = {"ego": {"lane": 0, "x": 100.0, "speed": 25.0},
            "vehicles": [{"lane": 1, "x": 150.0, "speed": 20.0}]}
    assert not free(view, 0, 105.0) and not free(view, 0, 110.0)
    assert free(view, 0, 110.5) and free(view, 1, 100.0)
    assert not free(view, 1, 141.0) and free(view, 1, 139.0)


def test_compiled_operations_on_real_states(adapter, states) -> None:
    spec = compile_file(SPEC)
    assert spec.adapter == "envs.highway_env.adapter:HighwayEnvAdapter"
    assert spec.adapter_kwargs == {"lanes_count": 2, "vehicles_count": 10}
    (remove,), (add,) = spec.relaxations, spec.unrelaxations
    helpers = adapter.helpers()
    applied = {"remove": 0, "add": 0, "add_rejected": 0}
    for s in states:
        view = adapter.to_view(s)
        for seed in range(4):
            out = remove.apply(view, np.random.default_rng(seed), helpers)
            assert isinstance(out, Applied)
            t = adapter.from_view(s, out.view)
            picked = view["vehicles"][out.picked["v"]]
            assert picked["x"] > view["ego"]["x"] and picked["_id"] not in t.ids
            assert len(t.ids) == len(s.ids) - 1
            applied["remove"] += 1
        for seed in range(12):
            out = add.apply(view, np.random.default_rng(seed), helpers)
            if isinstance(out, Rejected):
                assert out.kind == "guard"
                continue
            try:
                t = adapter.from_view(s, out.view)
            except CandidateRejected:
                applied["add_rejected"] += 1
                continue
            new = adapter.to_view(t)["vehicles"][-1]
            p = out.params
            assert new["x"] == view["ego"]["x"] + p["gap"] and new["lane"] == p["lane"]
            assert p["gap"] >= 1.5 * view["ego"]["speed"] + 10.0
            assert new["speed"] == p["speed"] >= view["ego"]["speed"] - 5.0
            applied["add"] += 1
    assert applied["remove"] == 12 and applied["add"] > 3
    # A candidate runs like any state.
    assert trace(adapter, t, 0, steps=3)


def test_a_vehicle_out_of_reach_changes_nobody(adapter, states) -> None:
    """Adding (or removing) a slow vehicle far behind everybody leaves every other vehicle
    and the ego bit-identical under the same seed: nothing draws random numbers, traffic
    does not collide with traffic, IDM reacts to the vehicle ahead only, and MOBIL looks
    at followers only through its safety check (politeness is 0). A vehicle close to the
    removed one does change (an IDM follower reacts to its leader at any distance), which
    is the interaction the spec's relaxation is about."""
    s = states[0]
    view = adapter.to_view(s)
    rear = min([view["ego"]["x"], *(v["x"] for v in view["vehicles"])])
    view["vehicles"].append({"lane": view["ego"]["lane"], "x": rear - 120.0, "speed": 10.0})
    with_slow = adapter.from_view(s, view)
    def policy(obs: np.ndarray) -> np.ndarray:  # slow down (20 m/s), change lane if close
        ahead = (obs[:, 1:, 0] > 0) & (np.abs(obs[:, 1:, 2]) < 0.1) & (obs[:, 1:, 1] < 0.15)
        return np.where(ahead.any(axis=1), 2 - 2 * (obs[:, 0, 2] > 0.25), 4)

    a = trace(adapter, s, 9, policy, steps=adapter.max_steps)
    b = trace(adapter, with_slow, 9, policy, steps=adapter.max_steps)
    assert len(a) == len(b) > 10
    new_id = with_slow.ids[-1]
    for step_a, step_b in zip(a, b, strict=True):
        cars_b = dict(step_b[4])
        cars_b.pop(new_id)
        assert step_a[:4] == step_b[:4] and step_a[4] == cars_b
    # Removing it again gives back exactly the run of s.
    view["vehicles"].pop()
    assert trace(adapter, adapter.from_view(with_slow, view), 9, policy,
                 steps=adapter.max_steps) == a


def test_outcomes_and_horizon(adapter, states) -> None:
    adapter.set_state(states[0])
    for _ in range(adapter.max_steps):
        res = adapter.step(3)
        if res.outcome is not None:
            break
    assert res.outcome is Outcome.FAILURE and adapter._env.vehicle.crashed
    with pytest.raises(RuntimeError):
        adapter.step(1)
    # A walked state keeps its env time but still gets the full horizon.
    adapter.set_state(states[2])
    assert states[2].env.time == 3
    n = 0
    while True:
        n += 1
        res = adapter.step(1)
        if res.outcome is not None:
            break
    assert res.outcome is Outcome.FAILURE or n == adapter.max_steps


def test_state_vector_and_render(adapter, states) -> None:
    vec = adapter.state_vector(states[0])
    assert vec.shape == (25,) and vec.dtype == np.float64
    assert np.array_equal(vec, adapter.state_vector(
        adapter.from_view(states[0], adapter.to_view(states[0]))))
    adapter.set_state(states[0])
    assert np.array_equal(vec, adapter.observe().ravel())  # the policy's observation
    img = adapter.render(states[0])
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 3  # road, lines and vehicles drawn


# -- the whole pipeline through the CLI, on the shipped policy ------------------------------
CAMPAIGN_ORACLES = "failureseedbug,mmseedbugbasic"


def pifuzz(*args: str | Path) -> subprocess.CompletedProcess[str]:
    """The CLI in a fresh interpreter, as a user runs it."""
    return subprocess.run([sys.executable, "-m", "pifuzz_dsl.cli.main", *map(str, args)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 3-state campaign (seed 2: ~15 s with start-up and preflight checks; the DQN
    crashes from two of the three states, one crash is shown avoidable)."""
    assert POLICY.exists(), "the shipped policy policies/highway_env_dqn.zip is missing"
    tmp = tmp_path_factory.mktemp("highway_env")
    ir = tmp / "highway_env.ir.json"
    done = pifuzz("compile", SPEC, "-o", ir)
    assert done.returncode == 0, done.stderr[-2000:]
    out = tmp / "campaign"
    done = pifuzz("fuzz", ir, "--out", out, "--pool-size", "3", "--seed", "2",
                  "--oracle", CAMPAIGN_ORACLES, "--quiet")
    assert done.returncode == 0, done.stderr[-2000:]
    assert "Traceback" not in done.stderr
    return out


def test_cli_campaign_records_avoidable_crashes_that_replay(adapter, campaign) -> None:
    summary = json.loads((campaign / "summary.json").read_text())
    assert summary["pool_size"] == 3 and summary["stopped_by"] == "pool-size"
    bugs = [json.loads(line) for line in (campaign / "bugs.jsonl").read_text().splitlines()]
    crashed = {b["pool_index"] for b in bugs if b["oracle"] == "failureseedbug"}
    basic = [b for b in bugs if b["oracle"] == "mmseedbugbasic"]
    assert basic, "the campaign should find at least one avoidable crash"
    assert {b["pool_index"] for b in basic} <= crashed  # MMSeedBugBasic ⊆ FailureSeedBug
    for b in basic:
        # The record alone, through the adapter: the stored state crashes with the stored
        # actions, and the witness (a vehicle added ahead) survives the whole horizon.
        assert b["witness"]["operation"] == "add_vehicle_ahead"
        assert b["outcomes"] == {"bug": "failure", "witness": "truncated"}
        for key, actions, outcome in (
            ("state", b["evidence"]["actions"], Outcome.FAILURE),
            ("witness", b["evidence"]["witness_actions"], Outcome.TRUNCATED),
        ):
            data = b["state"] if key == "state" else b["witness"]["state"]
            adapter.set_state(adapter.state_from_json(data))
            adapter.set_seed(b["seed"])
            results = [adapter.step(a) for a in actions]
            assert [r.outcome for r in results[:-1]] == [None] * (len(actions) - 1)
            assert results[-1].outcome is outcome
        witness = adapter.state_from_json(b["witness"]["state"])
        assert len(witness.ids) == len(adapter.state_from_json(b["state"]).ids) + 1
    replay = pifuzz("replay", campaign, "--all")
    assert replay.returncode == 0, replay.stdout[-2000:] + replay.stderr[-2000:]
    assert f"{len(bugs)} of {len(bugs)} bug records reproduced" in replay.stdout
