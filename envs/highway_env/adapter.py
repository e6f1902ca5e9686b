"""``HighwayEnvAdapter``: highway-env's ``highway-fast-v0`` as a narrow adapter.

The adapter drives highway-env itself (no re-implementation): a state is an exact snapshot
of the unwrapped environment (``copy.deepcopy(env.unwrapped)``, 0.7–3.7 ms, see
DESIGN.md §6) plus stable vehicle ids for views. The environment is configured with
``lanes_count`` and ``vehicles_count`` on top of ``highway-fast-v0``'s defaults
(``env_config``); the shipped policy (``policies/train_highway_env.py``) is trained on
exactly that configuration.

Randomness (read from highway-env 1.12's sources). Stepping ``highway-fast-v0`` draws no
random numbers at all:

- traffic is ``IDMVehicle``: IDM (longitudinal) and MOBIL (lateral) are deterministic
  functions of the vehicles; the lane-change timer starts at ``(x + y)·π mod 1 s``;
- ``randomize_behavior`` (the IDM exponent ``DELTA ~ U(3.5, 4.5)``), the lanes, speeds
  and spacing of the traffic are drawn in ``reset`` only; nothing spawns or leaves during
  an episode;
- ``follow_road`` passes ``road.np_random`` to ``next_lane``, which never draws (and the
  straight road has a single segment); the Kinematics observation only shuffles with
  ``order="shuffled"``, and highway-fast uses ``"sorted"``.

So a run is a function of the state alone and every seed gives the same run. ``set_seed``
still installs a generator seeded by ``r`` as ``env.np_random``/``road.np_random``, so
any draw a future highway-env version might add would be a function of ``(s, r)`` only
(the tests check that a whole run leaves that generator untouched). Two states that differ
by one removed or added vehicle therefore see the same behaviour of every vehicle that
does not interact with it: its IDM follower, MOBIL's neighbours in a lane it is next to,
and the ego (traffic vehicles do not collide with each other in highway-fast: only the
controlled vehicle checks collisions).

Horizon: a run lasts at most ``max_steps`` = the configured ``duration`` in policy steps
(30) from ``set_state``; its end is ``Outcome.TRUNCATED``, a crash of the ego is
``Outcome.FAILURE``. The environment's own time is kept in the state (it only decides
highway-env's truncation, which the adapter's horizon replaces, so that a state reached by
a walk is judged over the same horizon as an initial one). Rewards are the environment's.

``HighwayEnvSimulator`` writes the simulator and how a validated `ViewDiff` changes a
snapshot; the schema checks bounds, the number of vehicles and each ``_id`` (the set's
identity) before that. ``HighwayEnvAdapter`` is the same class as an ``EnvAdapter``, the
name specs and campaign folders use.

Views (``envs/highway_env/schema.py``)::

    {"ego": {"lane": 1, "x": 257.6, "speed": 29.99},
     "vehicles": [{"lane": 0, "x": 248.4, "speed": 12.47, "_id": 1}, ...]}

``x`` is the position along the road (the road is straight from x = 0), ``lane`` the lane
the vehicle is closest to (0 is the leftmost). A vehicle missing from a view is removed; a
vehicle without ``_id`` is added as highway-env's own traffic (``other_vehicles_type``,
``IDMVehicle``) at the lane's centre, heading along the lane, aiming at its initial speed,
with the mean IDM exponent (``DELTA = 4``: deterministic, no draw) and without collision
checks, as ``HighwayEnvFast`` makes its traffic. A changed lane moves a vehicle to that
lane's centre and makes it its target lane; a changed ``x`` moves it along its lane; a
changed speed sets its speed (its target speed stays).
"""

from __future__ import annotations

import copy
import json
import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # headless: pygame needs a video driver
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")  # keep the CLI's output clean

from collections import deque  # (after the environment variables: pygame reads them)
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import highway_env  # noqa: F401  (registers highway-fast-v0)
import numpy as np
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import MDPVehicle
from highway_env.vehicle.kinematics import Vehicle

from envs.highway_env.schema import (
    ENV_ID,
    MAX_VEHICLES,
    N_LANES,
    SCHEMA,
    VEHICLE_LENGTH,
)
from pifuzz_dsl.domain import SnapshotAdapter, ViewDiff
from pifuzz_dsl.domain.wrapper import wrapper_class
from pifuzz_dsl.engine.adapter import (
    CandidateRejected,
    Outcome,
    View,
)

GAMMA = 0.8
"""The discount highway-env's documentation trains DQN with on highway-fast."""

FREE_DISTANCE = 2 * VEHICLE_LENGTH
"""``free(view, lane, x)``: no vehicle within this many metres of x in the lane."""

JSON_FORMAT = "pifuzz.highway_env.state/1"

VEHICLE_CLASSES: dict[str, type[Vehicle]] = {"MDPVehicle": MDPVehicle, "IDMVehicle": IDMVehicle}
"""The vehicle classes a JSON state may name (an allow-list: nothing else is created)."""

TRAFFIC_CLASSES: dict[str, type[Vehicle]] = {"highway_env.vehicle.behavior.IDMVehicle": IDMVehicle}
"""``other_vehicles_type`` values the adapter can add vehicles of."""

_OPTIONAL_ATTRS: dict[str, frozenset[str]] = {
    "IDMVehicle": frozenset({"DELTA"}),  # randomize_behavior() overrides the class constant
    "MDPVehicle": frozenset(),
}
_SKIPPED_ATTRS = frozenset({"road", "lane"})
"""Vehicle attributes rebuilt on load: the road it drives on, the lane of ``lane_index``."""


def env_config(lanes_count: int = 2, vehicles_count: int = 10) -> dict[str, Any]:
    """The config given to ``gym.make(ENV_ID, config=...)`` (training and adapter)."""
    return {"lanes_count": int(lanes_count), "vehicles_count": int(vehicles_count)}


def free(view: View, lane: int, x: float) -> bool:
    """True when no vehicle (nor the ego) in ``lane`` is within 10 m of position ``x``."""
    return not any(
        int(v["lane"]) == int(lane) and abs(float(v["x"]) - float(x)) <= FREE_DISTANCE
        for v in (view["ego"], *view["vehicles"])
    )


@dataclass(frozen=True, eq=False)
class HighwayEnvState:
    """An exact snapshot: the unwrapped environment (never stepped once stored) and the
    view id of each entry of ``env.road.vehicles`` (the ego's entry included)."""

    env: AbstractEnv
    ids: tuple[int, ...]
    next_id: int
    """The id the next added vehicle gets (ids are never reused)."""

    @property
    def ego(self) -> Vehicle:
        return self.env.vehicle


# -- plain-JSON encoding of attribute values -------------------------------------------
_DTYPES = {"float64": np.float64, "float32": np.float32, "int64": np.int64, "bool": np.bool_}


def _encode(value: Any) -> Any:
    """A JSON value that ``_decode`` turns back into an equal value of the same type.

    Python floats survive ``json`` exactly (shortest round-trip repr); numpy scalars,
    arrays, tuples, dicts and deques are tagged so that types are restored too (an
    ``np.int64`` lane id and a Python int compare equal but print and hash alike only
    by luck)."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, int) and not isinstance(value, np.integer):
        return value
    if isinstance(value, float) and not isinstance(value, np.floating):
        return value
    if isinstance(value, np.bool_):
        return {"np.bool": bool(value)}
    if isinstance(value, np.float64):
        return {"np.float64": float(value)}
    if isinstance(value, np.int64):
        return {"np.int64": int(value)}
    if isinstance(value, np.ndarray):
        if value.dtype.name not in _DTYPES:
            raise TypeError(f"cannot encode an array of dtype {value.dtype}")
        return {"ndarray": value.dtype.name, "shape": list(value.shape),
                "data": value.ravel().tolist()}
    if isinstance(value, tuple):
        return {"tuple": [_encode(v) for v in value]}
    if isinstance(value, list):
        return [_encode(v) for v in value]
    if isinstance(value, deque):
        return {"deque": [_encode(v) for v in value], "maxlen": value.maxlen}
    if isinstance(value, dict):
        if not all(isinstance(k, str) for k in value):
            raise TypeError(f"cannot encode a dict with non-string keys: {list(value)}")
        return {"dict": {k: _encode(v) for k, v in value.items()}}
    raise TypeError(f"cannot encode a {type(value).__name__} value")


def _decode(data: Any) -> Any:
    if data is None or isinstance(data, (bool, int, float, str)):
        return data
    if isinstance(data, list):
        return [_decode(v) for v in data]
    if not isinstance(data, dict):
        raise ValueError(f"unexpected JSON value {data!r}")
    if len(data) == 1:
        (tag, payload), = data.items()
        if tag == "np.bool":
            return np.bool_(bool(payload))
        if tag == "np.float64":
            return np.float64(float(payload))
        if tag == "np.int64":
            return np.int64(int(payload))
        if tag == "tuple":
            return tuple(_decode(v) for v in payload)
        if tag == "dict":
            if not isinstance(payload, dict):
                raise ValueError("a tagged dict needs an object")
            return {str(k): _decode(v) for k, v in payload.items()}
    if set(data) == {"ndarray", "shape", "data"}:
        dtype = _DTYPES.get(data["ndarray"])
        if dtype is None:
            raise ValueError(f"unsupported array dtype {data['ndarray']!r}")
        return np.array(data["data"], dtype=dtype).reshape([int(n) for n in data["shape"]])
    if set(data) == {"deque", "maxlen"}:
        maxlen = data["maxlen"]
        if maxlen is not None and (isinstance(maxlen, bool) or not isinstance(maxlen, int)):
            raise ValueError(f"a deque's maxlen must be an int or null, got {maxlen!r}")
        return deque((_decode(v) for v in data["deque"]), maxlen=maxlen)
    raise ValueError(f"unexpected JSON object with keys {sorted(data)}")


class HighwayEnvSimulator(SnapshotAdapter):
    """highway-env ``highway-fast-v0`` with ``lanes_count`` lanes and ``vehicles_count``
    traffic vehicles. Kinematics observations (5 × 5, normalised), DiscreteMetaAction.
    The engine uses it as ``HighwayEnvAdapter``."""

    schema: ClassVar = SCHEMA
    gamma: float = GAMMA
    ends_at_horizon = True

    def __init__(self, lanes_count: int = 2, vehicles_count: int = 10) -> None:
        super().__init__()
        if not 1 <= int(lanes_count) <= N_LANES:
            raise ValueError(f"lanes_count must be 1..{N_LANES} (the schema's lanes)")
        if not 0 <= int(vehicles_count) <= MAX_VEHICLES:
            raise ValueError(f"vehicles_count must be 0..{MAX_VEHICLES}")
        self.lanes_count = int(lanes_count)
        self.vehicles_count = int(vehicles_count)
        self._template = self._make_env()
        cfg = self._template.config
        self._config_json = _plain_config(cfg)
        traffic = TRAFFIC_CLASSES.get(str(cfg["other_vehicles_type"]))
        if traffic is None:
            raise ValueError(f"unsupported other_vehicles_type {cfg['other_vehicles_type']!r}")
        self._traffic_class = traffic
        self.max_steps = int(cfg["duration"] * cfg["policy_frequency"])
        self.observation_space = self._template.observation_space
        self.action_space = self._template.action_space
        self._attrs = {name: self._attribute_names(cls) for name, cls in VEHICLE_CLASSES.items()}
        self._stepped: tuple[HighwayEnvState, np.ndarray] | None = None
        self._viewer: Any = None
        self._view_of: HighwayEnvState | None = None
        self._view: View = {}

    def _make_env(self) -> AbstractEnv:
        env = gym.make(
            ENV_ID,
            config=env_config(self.lanes_count, self.vehicles_count),
            render_mode="rgb_array",
        )
        return env.unwrapped  # type: ignore[return-value]

    def _attribute_names(self, cls: type[Vehicle]) -> frozenset[str]:
        """The instance attributes a vehicle of ``cls`` has (those JSON must give)."""
        probe = cls(self._template.road, np.zeros(2))
        return frozenset(vars(probe)) - _SKIPPED_ATTRS

    # -- the paper's simulator interface -------------------------------------------
    def random_init(self, rng: np.random.Generator) -> HighwayEnvState:
        """``reset(seed)`` with a seed drawn from ``rng`` (highway-env's own initial
        distribution: lanes, speeds, spacing and IDM exponents of the traffic)."""
        seed = int(rng.integers(0, 2**31 - 1))
        self._template.reset(seed=seed)
        env = copy.deepcopy(self._template)
        n = len(env.road.vehicles)
        return HighwayEnvState(env=env, ids=tuple(range(n)), next_id=n)

    def restore(self, state: HighwayEnvState) -> HighwayEnvState:
        """A private copy to step (the stored snapshot is never stepped), seeded."""
        if not isinstance(state, HighwayEnvState):
            raise TypeError(f"expected a HighwayEnvState, got {type(state).__name__}")
        live = HighwayEnvState(env=copy.deepcopy(state.env), ids=state.ids, next_id=state.next_id)
        _install_rng(live.env, self.seed)
        return live

    def capture(self, live: HighwayEnvState) -> HighwayEnvState:
        return HighwayEnvState(env=copy.deepcopy(live.env), ids=live.ids, next_id=live.next_id)

    def set_seed(self, seed: int) -> None:
        """Seed the environment's generator (stepping draws nothing: module docstring)."""
        super().set_seed(seed)
        if self._live is not None:
            _install_rng(self._live.env, self.seed)

    def advance(
        self, state: HighwayEnvState, action: Any
    ) -> tuple[HighwayEnvState, float, Outcome | None]:
        """``env.step`` on the live copy, in place; a crash of the ego is a failure."""
        a = int(np.asarray(action).reshape(()))
        if not 0 <= a < int(self.action_space.n):  # type: ignore[attr-defined]
            raise ValueError(f"action {a} is outside 0..{self.action_space.n - 1}")  # type: ignore[attr-defined]
        obs, reward, terminated, _truncated, _info = state.env.step(a)
        self._stepped = (state, np.asarray(obs))
        return state, float(reward), Outcome.FAILURE if terminated else None

    def observation(self, state: HighwayEnvState) -> np.ndarray:
        """The Kinematics observation; right after a step, the one ``env.step`` made."""
        stepped, self._stepped = self._stepped, None
        if stepped is not None and stepped[0] is state:
            return stepped[1]
        return state.env.observation_type.observe()

    @property
    def _env(self) -> AbstractEnv | None:
        """The live environment (``None`` before ``set_state``), for inspection."""
        return None if self._live is None else self._live.env

    @property
    def _ids(self) -> tuple[int, ...]:
        """The view ids of the live environment's vehicles."""
        return () if self._live is None else self._live.ids

    # -- what the engine needs around it -------------------------------------------
    def state_vector(self, state: HighwayEnvState) -> np.ndarray:
        """The policy's observation, flattened (25 numbers: the ego and the 4 nearest
        vehicles within 200 m that are ahead of it or less than 10 m behind; presence,
        x, y, vx, vy normalised to -1..1, the others' relative to the ego).

        What the policy sees is what should differ between test states; absolute road
        positions do not. One unit is 200 m of relative x, 8 m of y (two lanes: 0.5) and
        80 m/s of speed, so the spec's ``div_thresh`` of 0.05 means "one vehicle about
        10 m elsewhere, or a few metres and m/s across several" (measured with the
        shipped DQN: 48 % of 1,500 fuzzer trials kept at 0.05, 28 % at 0.1; a quarter
        of all trials are zero-length walks, always too close)."""
        return np.asarray(state.env.observation_type.observe(), dtype=np.float64).ravel()

    def read_view(self, state: HighwayEnvState) -> View:
        """The view of ``state``; the last one is kept (an oracle diffs hundreds of
        candidates against one state's view)."""
        if self._view_of is not state:
            env = state.env
            ego = env.vehicle
            self._view = {
                "ego": _vehicle_view(ego),
                "vehicles": [
                    {**_vehicle_view(v), "_id": vid}
                    for v, vid in zip(env.road.vehicles, state.ids, strict=True)
                    if v is not ego
                ],
            }
            self._view_of = state
        return self._view

    def apply_diff(self, state: HighwayEnvState, diff: ViewDiff) -> HighwayEnvState:
        """A copy of the snapshot changed as ``diff`` says. The schema has checked bounds
        (lane, road, speed), the number of vehicles and every ``_id``; rejected here is
        what only the road knows: a lane beyond the configured ``lanes_count`` and two
        bodies that overlap after the change."""
        new = diff.new
        records = [("ego", new["ego"])] + [
            (f"vehicles[{i}]", r) for i, r in enumerate(new["vehicles"])
        ]
        for where, record in records:
            if record["lane"] >= self.lanes_count:
                raise CandidateRejected(
                    f"{where}.lane = {record['lane']} is not a lane (0..{self.lanes_count - 1})"
                )
        change = diff.set_change("vehicles")
        edited = {c.key for c in change.changed} if change is not None else set()
        gone = {e["_id"] for e in change.removed} if change is not None else set()
        env = copy.deepcopy(state.env)
        road = env.road
        ego = env.vehicle
        by_id = {vid: v for v, vid in zip(road.vehicles, state.ids, strict=True) if v is not ego}
        touched: list[Vehicle] = []
        added: list[Vehicle] = []
        if diff.touches("ego"):
            self._place(road, ego, *_record(new["ego"]))
            touched.append(ego)
        for record in new["vehicles"]:
            if "_id" not in record:
                v = self._new_vehicle(road, ego.lane_index[:2], *_record(record))
                added.append(v)
                touched.append(v)
            elif record["_id"] in edited:
                v = by_id[record["_id"]]
                self._place(road, v, *_record(record))
                touched.append(v)
        vehicles: list[Vehicle] = []
        ids: list[int] = []
        for v, vid in zip(road.vehicles, state.ids, strict=True):
            if vid not in gone:
                vehicles.append(v)
                ids.append(vid)
        next_id = state.next_id
        for v in added:
            vehicles.append(v)
            ids.append(next_id)
            next_id += 1
        for v in touched:
            for other in vehicles:
                if other is not v and _overlap(v, other):
                    who = "the ego" if other is ego else "another vehicle"
                    raise CandidateRejected(
                        f"a vehicle at x = {v.position[0]:.2f} m, lane {v.lane_index[2]} "
                        f"overlaps {who} at x = {other.position[0]:.2f} m"
                    )
        road.vehicles = vehicles
        return HighwayEnvState(env=env, ids=tuple(ids), next_id=next_id)

    @staticmethod
    def _place(road: Any, v: Vehicle, lane: int, x: float, speed: float) -> None:
        """Apply a changed view record to an existing vehicle."""
        old_lane, old_x, _ = _vehicle_view(v).values()
        if lane != old_lane:
            index = (v.lane_index[0], v.lane_index[1], lane)
            target = road.network.get_lane(index)
            v.position = target.position(x, 0.0)
            v.heading = target.heading_at(x)
            if hasattr(v, "target_lane_index"):
                v.target_lane_index = index
        elif x != old_x:
            v.position = np.array([x, v.position[1]], dtype=np.float64)
        v.speed = speed
        v.lane_index = road.network.get_closest_lane_index(v.position, v.heading)
        v.lane = road.network.get_lane(v.lane_index)

    def _new_vehicle(
        self, road: Any, segment: tuple[str, str], lane: int, x: float, speed: float
    ) -> Vehicle:
        """A traffic vehicle as ``HighwayEnvFast`` makes them, on ``lane`` of the road
        ``segment``, with deterministic behaviour parameters (the class's mean IDM exponent
        instead of ``randomize_behavior``'s draw)."""
        target = road.network.get_lane((*segment, lane))
        v = self._traffic_class(road, target.position(x, 0.0), target.heading_at(x), speed)
        v.check_collisions = False
        return v

    def helpers(self) -> dict[str, Callable[..., Any]]:
        return {"free": free}

    def state_to_json(self, state: HighwayEnvState) -> Any:
        env = state.env
        road = env.road
        if road.objects:
            raise ValueError("road objects are not supported")
        vehicles = []
        for v, vid in zip(road.vehicles, state.ids, strict=True):
            cls_name = type(v).__name__
            if VEHICLE_CLASSES.get(cls_name) is not type(v):
                raise ValueError(f"vehicle class {type(v).__qualname__} is not allow-listed")
            attrs = {k: val for k, val in vars(v).items() if k not in _SKIPPED_ATTRS}
            if len(v.history):
                raise ValueError("vehicle histories (show_trajectories) are not supported")
            vehicles.append({"id": vid, "class": cls_name, "attrs": _encode(attrs)["dict"]})
        return {
            "format": JSON_FORMAT,
            "config": _plain_config(env.config),
            "time": _encode(env.time),
            "steps": _encode(env.steps),
            "done": bool(env.done),
            "record_history": bool(road.record_history),
            "neighbour_vehicles_connected_lanes": bool(road.neighbour_vehicles_connected_lanes),
            "ego": road.vehicles.index(env.vehicle),
            "vehicles": vehicles,
            "next_id": state.next_id,
        }

    def state_from_json(self, data: Any) -> HighwayEnvState:
        """The state ``state_to_json`` wrote; a malformed record raises ``ValueError``.

        Nothing named in the JSON is imported: vehicle classes come from
        ``VEHICLE_CLASSES``, the config must equal the adapter's own, and each vehicle
        must carry exactly the attributes its class has (plus ``DELTA`` for IDM)."""
        try:
            return self._state_from_json(data)
        except (KeyError, IndexError, TypeError, AttributeError) as err:
            raise ValueError(f"malformed {JSON_FORMAT} state: {err!r}") from None

    def _state_from_json(self, data: Any) -> HighwayEnvState:
        if not isinstance(data, dict) or data.get("format") != JSON_FORMAT:
            raise ValueError(f"not a {JSON_FORMAT} state")
        if data.get("config") != self._config_json:
            raise ValueError("the state was recorded with another environment config")
        env = copy.deepcopy(self._template)
        env._create_road()  # the road is a function of the config (straight, 30 m/s)
        road = env.road
        road.record_history = bool(data["record_history"])
        road.neighbour_vehicles_connected_lanes = bool(data["neighbour_vehicles_connected_lanes"])
        vehicles: list[Vehicle] = []
        ids: list[int] = []
        for i, record in enumerate(data["vehicles"]):
            cls = VEHICLE_CLASSES.get(record.get("class"))
            if cls is None:
                raise ValueError(f"vehicles[{i}]: class {record.get('class')!r} is not allowed")
            attrs = _decode({"dict": record["attrs"]})
            required = self._attrs[record["class"]]
            names = set(attrs)
            if not required <= names or names - required - _OPTIONAL_ATTRS[record["class"]]:
                raise ValueError(
                    f"vehicles[{i}]: attributes {sorted(names ^ required)} do not fit "
                    f"{record['class']}"
                )
            position = attrs["position"]
            if not (isinstance(position, np.ndarray) and position.shape == (2,)):
                raise ValueError(f"vehicles[{i}]: position must be an array of 2 floats")
            v = cls.__new__(cls)
            vars(v).update(attrs)
            v.road = road
            v.lane = road.network.get_lane(v.lane_index)
            vehicles.append(v)
            ids.append(int(record["id"]))
        ego_index = int(data["ego"])
        if not 0 <= ego_index < len(vehicles) or not isinstance(vehicles[ego_index], MDPVehicle):
            raise ValueError("the ego must be an MDPVehicle of the state")
        road.vehicles = vehicles
        env.controlled_vehicles = [vehicles[ego_index]]
        env.time = _decode(data["time"])
        env.steps = _decode(data["steps"])
        env.done = bool(data["done"])
        if len(set(ids)) != len(ids):
            raise ValueError("vehicle ids must be distinct")
        next_id = int(data["next_id"])
        if ids and next_id <= max(ids):
            raise ValueError("next_id must exceed every vehicle id")
        return HighwayEnvState(env=env, ids=tuple(ids), next_id=next_id)

    def render(self, state: HighwayEnvState) -> np.ndarray:
        """highway-env's own rgb_array rendering, drawn offscreen on a shared viewer."""
        from highway_env.envs.common.graphics import EnvViewer

        env = copy.deepcopy(state.env)
        if self._viewer is None:
            self._viewer = EnvViewer(env)
        self._viewer.env = env
        # highway-env skips drawing under SDL's dummy driver; the surface is offscreen.
        self._viewer.enabled = True
        self._viewer.display()
        return np.ascontiguousarray(self._viewer.get_image(), dtype=np.uint8)

    def close(self) -> None:
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
        self._template.close()


def _install_rng(env: AbstractEnv, seed: int) -> None:
    """The run's generator, a function of the seed only (shared by env and road, as
    highway-env shares them)."""
    rng = np.random.default_rng(int(seed) & (2**64 - 1))
    env._np_random = rng
    env._np_random_seed = int(seed)
    env.road.np_random = rng


def _vehicle_view(v: Vehicle) -> dict[str, Any]:
    return {"lane": int(v.lane_index[2]), "x": float(v.position[0]), "speed": float(v.speed)}


def _record(record: View) -> tuple[int, float, float]:
    """``(lane, x, speed)`` of a validated view record (an int given for a float is one)."""
    return int(record["lane"]), float(record["x"]), float(record["speed"])


def _overlap(a: Vehicle, b: Vehicle) -> bool:
    """Do the two vehicles' bodies (5 m × 2 m, along the road) intersect?"""
    dx = abs(float(a.position[0]) - float(b.position[0]))
    dy = abs(float(a.position[1]) - float(b.position[1]))
    return dx < (a.LENGTH + b.LENGTH) / 2 and dy < (a.WIDTH + b.WIDTH) / 2


def _plain_config(config: dict[str, Any]) -> Any:
    """The config as plain JSON values (what a JSON state stores and is checked against)."""
    return json.loads(json.dumps(config))


class HighwayEnvAdapter(wrapper_class(HighwayEnvSimulator)):  # type: ignore[misc]
    """``HighwayEnvSimulator`` as an ``EnvAdapter``: what specs name, the engine builds and
    the tests hold (``from_view`` validates against the schema, then ``apply_diff``)."""


__all__ = [
    "ENV_ID",
    "GAMMA",
    "HighwayEnvAdapter",
    "HighwayEnvSimulator",
    "HighwayEnvState",
    "env_config",
    "free",
]
