"""Transcription of an own-Highway state into a highway-env scene, and runs in both.

Why: the own Highway (``envs/highway``) is an exact discrete abstraction of a two-lane
highway. highway-env 1.12 simulates the same kind of road continuously (bicycle
kinematics, a cascaded lane-change controller, rectangle collisions). Running the same
action sequences from the same states in both simulators shows where the discrete
abstraction decides differently and why (``pifuzz crosscheck``, ``docs/crosscheck.md``).

Scaling (``Transcription``; the defaults are the measured best, ``docs/crosscheck.md``):

* **1 cell = 6 m.** A highway-env vehicle is 5 m long, so two cars in adjacent cells
  keep 1 m between them and do not touch (at 5 m per cell they would touch exactly and
  float rounding would decide), while a car that reaches or passes another's cell overlaps
  it: in the same lane the discrete "share a cell" rule and the continuous rectangle
  overlap then decide identically (gaps between integer positions change linearly).
  Cell ``c`` is the interval ``[6c, 6c + 6)`` m, a vehicle in it has its centre at
  ``6c + 3`` m; the own finish line (cell 100) lies at 600 m.
* **1 step = 1 s** = one highway-env policy step (its default ``policy_frequency`` 1 Hz),
  simulated at its default ``simulation_frequency`` of 15 Hz (15 frames per step). With
  1 s per step highway-env's lane change crosses the lane line 0.45–0.50 s after the
  action, next to the own rule "a lane change takes effect at τ = 1/2". (Its turned
  rectangle overlaps both lanes from τ ≈ 0.35 to 0.6, which the own agent never does: the
  one class of disagreement left, see docs/crosscheck.md.)
* **Speeds:** a speed-v vehicle moves v + 1 cells per step, i.e. ``6 (v + 1)`` m/s: the
  agent's speeds 2, 3, 4 become 18, 24, 30 m/s (next to highway-env's own MDPVehicle
  target speeds 20, 25, 30), the slow lane 12 m/s and the fast lane 36 m/s, below
  ``Vehicle.MAX_SPEED`` (40 m/s), so plain vehicles keep their speed.

Vehicles: other cars are highway-env's plain kinematic ``Vehicle`` with no action, so they
drive straight at constant speed and never change lane, as in the own Highway. They do
not collide with each other (``check_collisions = False`` on both; own cars never
interact either, and two cars re-entering in the same step share cell 0). The ego is an
``MDPVehicle`` (``TranscribedEgo``) whose ``target_speeds`` are the agent's three speeds,
on the lane centre,
heading 0, at its own speed. Its lateral controller (the lane change) is highway-env's.
Its speed controller is the part of highway-env's physics the transcription changes, in
``TranscribedEgo``, because the own agent's speed changes apply to the whole step and
"speed" means progress along the road: a FASTER/SLOWER sets the new speed at once
(``ego_tau_acc = 0``; highway-env's 0.6 s time constant leaves the ego 0.6 cells behind
per speed change), and the controller holds the speed along the road
(``ego_hold_forward_speed``; highway-env holds the speed along the heading, and a lane
change at 18 m/s then costs 0.06 cells, 0.6 cells over a weave of ten changes).

Lanes and actions: both number lanes from the left; highway-env's lane 0 lies at y = 0
and ``LANE_LEFT`` lowers the lane index, as the own ``CHANGE_LEFT`` does. So own lane
``i`` is highway-env lane ``i`` and KEEP/SPEED_UP/SLOW_DOWN/CHANGE_LEFT/CHANGE_RIGHT map to
IDLE/FASTER/SLOWER/LANE_LEFT/LANE_RIGHT. highway-env ignores a lane change off the road
(it clips the target lane); the own Highway counts it as a crash. With
``offroad_is_crash`` (default) the transcription scores a meta-action whose target lane
does not exist as a crash in highway-env too (``crash_cause = "off_road"``), the same rule
highway-env's ``offroad_terminal`` option applies to a vehicle off the road.

Outcomes: a crash is ``ego.crashed`` (set by highway-env's ``Road.step`` collision test)
in a frame that ends with the ego short of the finish line (the own Highway ignores
contacts beyond cell 100 too); success is the ego past the finish line at the end of a
step without a crash; truncation is the own horizon (50 steps). The finish line sits
``finish_margin`` = 0.5 cell before cell 100 because the own agent ends every step on a
whole cell: half a cell of slack absorbs float and controller residue without moving the
decision by a step.

Cars leaving and re-entering: highway-env's road has no such rule, so the scene keeps the
own one, run on highway-env's positions: a car whose position reaches cell 100 at the end
of a step is taken off the road and waits; a waiting car re-enters at cell 0 of its lane
at the end of step ``t`` when ``entry_uniform(seed, t, slot) < P_ENTER`` and the ego is at
least ``entry_guard(speed)`` cells in (its position rounded to a cell). These are the own
simulator's draws, keyed by (seed, step, slot), so the entries are the own run's entries
whenever the two egos are within half a cell of each other, and removing a car changes
nothing else in either simulator (the metamorphic consistency check relies on that).
With ``Transcription.traffic = "stochastic"`` (``pifuzz/Highway-v1``) the waiting car
enters at its drawn cell ``reentry_cell(seed, t, slot)`` instead, unless the own exclusion
zone around the ego (its position rounded to a cell, its target speed) forbids that cell.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.controller import MDPVehicle
from highway_env.vehicle.kinematics import Vehicle

from envs.highway.dynamics import (
    DEFAULT_MAX_STEPS,
    LANE_SPEEDS,
    MAX_SPEED,
    MIN_SPEED,
    ON,
    P_ENTER,
    TRAFFIC_ENTRY,
    TRAFFIC_STOCHASTIC,
    WAITING,
    Action,
    HighwayState,
    StepOutcome,
    check_traffic,
    entry_allowed,
    entry_uniform,
    normalize_seed,
    reentry_cell,
    step_scalar,
    stochastic_entry_allowed,
)
from envs.highway.schema import MAX_CARS, N_LANES, ROAD_LENGTH

CRASH = "crash"
SUCCESS = "success"
TRUNCATED = "truncated"
OUTCOMES: tuple[str, ...] = (CRASH, SUCCESS, TRUNCATED)

META_ACTIONS: dict[int, str] = {
    Action.KEEP: "IDLE",
    Action.SPEED_UP: "FASTER",
    Action.SLOW_DOWN: "SLOWER",
    Action.CHANGE_LEFT: "LANE_LEFT",
    Action.CHANGE_RIGHT: "LANE_RIGHT",
}
"""Own action → highway-env ``DiscreteMetaAction`` label (both number lanes from the left)."""

LANE_SHIFT: dict[int, int] = {Action.CHANGE_LEFT: -1, Action.CHANGE_RIGHT: +1}
"""Lane-index change a lane-change action asks for, in both simulators."""

ROAD_FROM, ROAD_TO = "0", "1"
ROAD_EXTRA_M = 400.0
"""The highway-env lanes run this far beyond the finish line, so nothing reaches their end
(``follow_road`` would look for a next lane that does not exist)."""


@dataclass(frozen=True)
class Transcription:
    """The choices that map the own Highway onto highway-env (see the module docstring)."""

    cell_m: float = 6.0
    """Metres per cell."""
    step_s: float = 1.0
    """Seconds per own step (one highway-env policy step)."""
    sim_hz: int = 15
    """highway-env simulation frequency (frames per second)."""
    finish_margin: float = 0.5
    """The finish line lies this many cells before cell 100."""
    ego_tau_acc: float | None = 0.0
    """Time constant of the ego's speed controller in s; None: highway-env's 0.6 s; 0: the
    ego takes its new target speed at the action, as the own agent does."""
    ego_tau_lateral: float | None = None
    """Time constant of the ego's lateral position controller; None: highway-env's 0.6 s."""
    ego_hold_forward_speed: bool = True
    """The ego's cruise control holds the speed along the road (the own notion of speed)
    instead of highway-env's speed along the heading, which loses ground in every lane
    change (the heading turns up to 0.25 rad)."""
    offroad_is_crash: bool = True
    """Score a lane change towards a lane that does not exist as a crash."""
    traffic: str = TRAFFIC_ENTRY
    """The own traffic law both simulators follow: ``entry`` (Highway-v0) or
    ``stochastic`` (Highway-v1, re-entry at a random cell of the lane)."""

    def __post_init__(self) -> None:
        check_traffic(self.traffic)
        if not self.cell_m > 0 or not self.step_s > 0 or self.sim_hz < 1:
            raise ValueError("cell_m, step_s and sim_hz must be positive")
        if round(self.step_s * self.sim_hz) < 1:
            raise ValueError("a step must last at least one simulation frame")
        fastest = self.speed_mps(max(LANE_SPEEDS))
        if fastest > Vehicle.MAX_SPEED:
            raise ValueError(
                f"the fast lane would drive {fastest:g} m/s, above highway-env's "
                f"Vehicle.MAX_SPEED {Vehicle.MAX_SPEED:g} (it would brake): lower cell_m/step_s"
            )

    @property
    def frames(self) -> int:
        """Simulation frames per own step."""
        return round(self.step_s * self.sim_hz)

    @property
    def dt(self) -> float:
        return self.step_s / self.frames

    def speed_mps(self, speed: int) -> float:
        """highway-env speed of an own speed: v + 1 cells per step."""
        return (speed + 1) * self.cell_m / self.step_s

    def x_of(self, cell: float) -> float:
        """Centre x (m) of a vehicle at own position ``cell``."""
        return (cell + 0.5) * self.cell_m

    def cell_of(self, x: float) -> float:
        """Own (continuous) position of a vehicle whose centre is at ``x``."""
        return x / self.cell_m - 0.5

    @property
    def finish_cell(self) -> float:
        return ROAD_LENGTH - self.finish_margin

    def to_json(self) -> dict[str, Any]:
        return {
            "cell_m": self.cell_m,
            "step_s": self.step_s,
            "sim_hz": self.sim_hz,
            "finish_margin": self.finish_margin,
            "ego_tau_acc": self.ego_tau_acc,
            "ego_tau_lateral": self.ego_tau_lateral,
            "ego_hold_forward_speed": self.ego_hold_forward_speed,
            "offroad_is_crash": self.offroad_is_crash,
            "traffic": self.traffic,
        }


DEFAULT = Transcription()
"""The transcription ``pifuzz crosscheck`` uses."""
HIGHWAY_ENV_CONTROL = replace(DEFAULT, ego_tau_acc=None, ego_hold_forward_speed=False)
"""The same scaling with highway-env's own MDPVehicle speed controller (0.6 s, along the
heading): the baseline of the measurements in docs/crosscheck.md."""


@dataclass
class SimRun:
    """One run of an action sequence in one simulator."""

    outcome: str
    steps: int
    """Steps taken, the last one included (as ``Run.steps``)."""
    crash_cause: str | None = None
    """``collision`` or ``off_road`` for a crash, else None."""
    entries: list[tuple[int, int]] = field(default_factory=list)
    """(step, slot) of every re-entry while the run went on, in order."""
    ego_track: list[tuple[float, float]] = field(default_factory=list)
    """(position in cells, lateral position in lanes) of the ego before every step and
    after the last (always recorded: the disagreement classes read it)."""
    trace: list[dict[str, Any]] = field(default_factory=list)
    """Snapshots before every step and after the last (only when recorded)."""
    ego_path: list[tuple[float, float, float]] = field(default_factory=list)
    """highway-env only, when recorded: (own time in steps, x in cells, lateral lane) per
    frame."""

    def to_json(self) -> dict[str, Any]:
        return {"outcome": self.outcome, "steps": self.steps, "crash_cause": self.crash_cause}


# -- the own Highway ----------------------------------------------------------------------


def own_snapshot(state: HighwayState) -> dict[str, Any]:
    """Positions of a state in cells, in the form ``SimRun.trace`` holds."""
    return {
        "t": state.t,
        "ego": {"lane": float(state.ego_lane), "cell": float(state.ego_cell),
                "speed": state.ego_speed, "heading": 0.0},
        "cars": [{"slot": j, "lane": float(ln), "cell": float(c)}
                 for j, ln, c, _ in state.cars_on_road()],
    }


def run_own(
    state: HighwayState,
    seed: int,
    actions: Sequence[int],
    max_steps: int = DEFAULT_MAX_STEPS,
    record: bool = False,
    traffic: str = TRAFFIC_ENTRY,
) -> SimRun:
    """The own Highway's run of ``actions`` (KEEP once they are used up)."""
    seed = normalize_seed(seed)
    run = SimRun(outcome=TRUNCATED, steps=0)
    s = state
    for k in range(max_steps):
        run.ego_track.append((float(s.ego_cell), float(s.ego_lane)))
        if record:
            run.trace.append(own_snapshot(s))
        a = int(actions[k]) if k < len(actions) else int(Action.KEEP)
        off_road = a in LANE_SHIFT and not 0 <= s.ego_lane + LANE_SHIFT[a] < N_LANES
        nxt, outcome = step_scalar(s, a, seed, traffic)
        if outcome == StepOutcome.RUNNING:  # entries after the run's end do not matter
            run.entries.extend((s.t, j) for j in range(MAX_CARS) if _entered(s, nxt, j))
        run.steps = k + 1
        s = nxt
        if outcome == StepOutcome.CRASH:
            run.outcome = CRASH
            run.crash_cause = "off_road" if off_road else "collision"
            break
        if outcome == StepOutcome.SUCCESS:
            run.outcome = SUCCESS
            break
    run.ego_track.append((float(s.ego_cell), float(s.ego_lane)))
    if record:
        run.trace.append(own_snapshot(s))
    return run


def _entered(before: HighwayState, after: HighwayState, slot: int) -> bool:
    """Did ``slot`` re-enter at the end of the step ``before`` → ``after``? A car can leave
    and re-enter in the same step (``advance`` makes it wait, the draw lets it in)."""
    if after.status[slot] != ON:
        return False
    if before.status[slot] == WAITING:
        return True
    left = before.cell[slot] + before.speed[slot] + 1 >= ROAD_LENGTH
    return before.status[slot] == ON and left


# -- highway-env --------------------------------------------------------------------------


class TranscribedEgo(MDPVehicle):
    """highway-env's ``MDPVehicle`` with the transcription's speed controller.

    ``hold_forward`` makes the controller track the speed along the road, ``speed ·
    cos(heading + β)`` in ``Vehicle.step``'s kinematics, and FASTER/SLOWER count from that
    speed, so a lane change costs no ground. ``instant_speed`` sets the new target speed
    at the meta-action instead of approaching it (the own agent's speed change holds for
    the whole step). With both off this is highway-env's MDPVehicle."""

    hold_forward: bool = False
    instant_speed: bool = False

    def forward_factor(self) -> float:
        """cos(heading + β) for the steering the lateral controller asks for now."""
        steering = self.steering_control(self.target_lane_index)
        beta = float(np.arctan(0.5 * np.tan(steering)))
        return max(float(np.cos(self.heading + beta)), 0.5)

    def speed_control(self, target_speed: float) -> float:
        if not self.hold_forward:
            return float(super().speed_control(target_speed))
        return float(self.KP_A * (target_speed / self.forward_factor() - self.speed))

    def act(self, action: dict[str, Any] | str | None = None) -> None:
        if action not in ("FASTER", "SLOWER"):
            super().act(action)
            return
        # MDPVehicle's own rule, counted from the speed along the road when holding it
        speed = self.speed * float(np.cos(self.heading)) if self.hold_forward else self.speed
        index = int(self.speed_to_index(speed)) + (1 if action == "FASTER" else -1)
        self.speed_index = int(np.clip(index, 0, self.target_speeds.size - 1))
        self.target_speed = self.index_to_speed(self.speed_index)
        if self.instant_speed:
            factor = self.forward_factor() if self.hold_forward else 1.0
            self.speed = float(self.target_speed) / factor
        MDPVehicle.act(self)  # no meta-action left: the low-level control of this frame


class HighwayEnvScene:
    """An own state rebuilt in highway-env and stepped at its simulation frequency.

    The loop is ``AbstractEnv._simulate`` without an env around it: at the first frame of
    a step the meta-action goes to the ego, then every frame ``Road.act`` and
    ``Road.step`` (highway-env's own integration and collision test)."""

    def __init__(self, state: HighwayState, seed: int, tr: Transcription = DEFAULT) -> None:
        self.tr = tr
        self.seed = normalize_seed(seed)
        self.t = state.t
        length = tr.x_of(ROAD_LENGTH) + ROAD_EXTRA_M
        self.network = RoadNetwork.straight_road_network(N_LANES, length=length)
        self.road = Road(network=self.network, np_random=np.random.RandomState(0))
        lane = self.network.get_lane((ROAD_FROM, ROAD_TO, state.ego_lane))
        speeds = [tr.speed_mps(v) for v in range(MIN_SPEED, MAX_SPEED + 1)]
        self.ego = TranscribedEgo(
            self.road,
            lane.position(tr.x_of(state.ego_cell), 0.0),
            heading=lane.heading_at(0.0),
            speed=tr.speed_mps(state.ego_speed),
            target_lane_index=(ROAD_FROM, ROAD_TO, state.ego_lane),
            target_speed=tr.speed_mps(state.ego_speed),
            target_speeds=speeds,
        )
        if tr.ego_tau_acc is not None:
            self.ego.KP_A = 1.0 / max(tr.ego_tau_acc, tr.dt)
            self.ego.instant_speed = tr.ego_tau_acc == 0
        if tr.ego_tau_lateral is not None:
            self.ego.KP_LATERAL = 1.0 / tr.ego_tau_lateral
        self.ego.hold_forward = tr.ego_hold_forward_speed
        self.road.vehicles.append(self.ego)
        self.status = list(state.status)
        self.lane = list(state.lane)
        self.speed = list(state.speed)
        self.cars: dict[int, Vehicle] = {}
        for j, ln, c, _ in state.cars_on_road():
            self._spawn(j, ln, float(c))

    def _spawn(self, slot: int, lane_id: int, cell: float) -> None:
        lane = self.network.get_lane((ROAD_FROM, ROAD_TO, lane_id))
        car = Vehicle(
            self.road,
            lane.position(self.tr.x_of(cell), 0.0),
            heading=lane.heading_at(0.0),
            speed=self.tr.speed_mps(self.speed[slot]),
        )
        car.check_collisions = False  # traffic never interacts; the ego still checks
        self.cars[slot] = car
        self.road.vehicles.append(car)
        self.status[slot] = ON

    @property
    def ego_cell(self) -> float:
        """The ego's own-Highway position (continuous, in cells)."""
        return self.tr.cell_of(float(self.ego.position[0]))

    def lateral(self, vehicle: Vehicle) -> float:
        """Lateral position in lanes (0 = centre of lane 0)."""
        return float(vehicle.position[1]) / float(self.network.get_lane(
            (ROAD_FROM, ROAD_TO, 0)).width)

    def snapshot(self) -> dict[str, Any]:
        return {
            "t": self.t,
            "ego": {"lane": self.lateral(self.ego), "cell": self.ego_cell,
                    "speed": float(self.ego.speed), "heading": float(self.ego.heading)},
            "cars": [{"slot": j, "lane": self.lateral(v),
                      "cell": self.tr.cell_of(float(v.position[0]))}
                     for j, v in sorted(self.cars.items())],
        }

    def step(
        self, action: int, path: list[tuple[float, float, float]] | None = None
    ) -> tuple[StepOutcome, str | None, list[int]]:
        """One own step: (outcome, crash cause, slots that re-entered at its end)."""
        a = int(action)
        if a not in META_ACTIONS:
            raise ValueError(f"action must be an own action 0..4, got {action}")
        _, _, lane_id = self.ego.target_lane_index
        off_road = a in LANE_SHIFT and not 0 <= int(lane_id) + LANE_SHIFT[a] < N_LANES
        cause: str | None = None
        if off_road and self.tr.offroad_is_crash:
            cause = "off_road"
        finish = self.tr.finish_cell
        for frame in range(self.tr.frames):
            if frame == 0:
                self.ego.act(META_ACTIONS[a])
            self.road.act()
            self.road.step(self.tr.dt)
            if path is not None:
                path.append((self.t + (frame + 1) / self.tr.frames, self.ego_cell,
                             self.lateral(self.ego)))
            if cause is None and self.ego.crashed and self.ego_cell < finish:
                cause = "collision"
            if cause is not None:  # the run ends here; the scene stays at this frame
                return StepOutcome.CRASH, cause, []
        entered = self._traffic_rules()
        if self.ego_cell >= finish:
            return StepOutcome.SUCCESS, None, entered
        return StepOutcome.RUNNING, None, entered

    def _traffic_rules(self) -> list[int]:
        """End of a step: departures at cell 100, then the seeded re-entries (at cell 0, or
        at the drawn cell under stochastic traffic)."""
        for j, car in list(self.cars.items()):
            if round(self.tr.cell_of(float(car.position[0]))) >= ROAD_LENGTH:
                self.road.vehicles.remove(car)
                del self.cars[j]
                self.status[j] = WAITING
        ego_cell = round(self.ego_cell)
        entered = []
        if self.tr.traffic == TRAFFIC_STOCHASTIC:
            ego_speed = MIN_SPEED + int(self.ego.speed_index)
            for j in range(MAX_CARS):
                if self.status[j] != WAITING:
                    continue
                c = reentry_cell(self.seed, self.t, j)
                if stochastic_entry_allowed(ego_cell, ego_speed, self.speed[j], c):
                    self._spawn(j, self.lane[j], float(c))
                    entered.append(j)
            self.t += 1
            return entered
        for j in range(MAX_CARS):
            if (
                self.status[j] == WAITING
                and entry_allowed(ego_cell, self.speed[j])
                and entry_uniform(self.seed, self.t, j) < P_ENTER
            ):
                self._spawn(j, self.lane[j], 0.0)
                entered.append(j)
        self.t += 1
        return entered


def run_highway_env(
    state: HighwayState,
    seed: int,
    actions: Sequence[int],
    tr: Transcription = DEFAULT,
    max_steps: int = DEFAULT_MAX_STEPS,
    record: bool = False,
) -> SimRun:
    """highway-env's run of ``actions`` from the transcribed ``state`` (KEEP once used up)."""
    scene = HighwayEnvScene(state, seed, tr)
    run = SimRun(outcome=TRUNCATED, steps=0)
    path = run.ego_path if record else None
    for k in range(max_steps):
        run.ego_track.append((scene.ego_cell, scene.lateral(scene.ego)))
        if record:
            run.trace.append(scene.snapshot())
        a = int(actions[k]) if k < len(actions) else int(Action.KEEP)
        t = scene.t
        outcome, cause, entered = scene.step(a, path)
        if outcome == StepOutcome.RUNNING:
            run.entries.extend((t, j) for j in entered)
        run.steps = k + 1
        if outcome == StepOutcome.CRASH:
            run.outcome, run.crash_cause = CRASH, cause
            break
        if outcome == StepOutcome.SUCCESS:
            run.outcome = SUCCESS
            break
    run.ego_track.append((scene.ego_cell, scene.lateral(scene.ego)))
    if record:
        run.trace.append(scene.snapshot())
    return run

