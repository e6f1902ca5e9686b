"""A replayed prefix stepped on the physics alone (``quiet_replay``) is the full replay.

The Box2D adapters step every replayed prefix step but the last with ``replay_physics``
(no observation, reward or lidar). These tests pin, on generated recipes, that the body
trace after every step, the observation and view at the end, and the run that follows
are bit for bit those of a replay with gymnasium's own ``step``.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from envs.bipedal_walker.adapter import BipedalWalkerSimulator, WalkerState
from envs.lunar_lander.adapter import LanderState, LunarLanderSimulator
from pifuzz_dsl.engine.adapter import Outcome, Run
from pifuzz_dsl.engine.rollout import single_rollout, to_jsonable_action

LANDER = LunarLanderSimulator()
WALKER = BipedalWalkerSimulator()


def replay_both(sim, state):
    """(trace, observation, view) of ``state`` replayed quietly and with full steps."""
    out = []
    for quiet in (True, False):
        sim.quiet_replay = quiet
        try:
            env = sim.make_env(None, None)
            trace: list = []
            obs = sim._replay(env, state, trace=trace)
            out.append((trace, obs.tobytes(), sim.snapshot(env), env))
        finally:
            del sim.quiet_replay  # back to the class's (True)
    return out


def pilot(obs: np.ndarray) -> np.ndarray:
    """A deterministic pilot that reads each row alone (batching cannot change it)."""
    return np.asarray([int(abs(o[0] * 97 + o[1] * 13)) % 4 for o in obs], dtype=np.int64)


def walker_pilot(obs: np.ndarray) -> np.ndarray:
    return np.clip(np.tanh(obs[:, :4] * 3.0 + 0.4), -1, 1).astype(np.float32)


@settings(max_examples=12, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 2),
    actions=st.lists(st.integers(0, 3), min_size=0, max_size=60),
    reseed_at=st.integers(0, 59),
)
def test_a_quiet_lander_replay_is_the_full_replay(seed, actions, reseed_at) -> None:
    reseeds = ((reseed_at, seed // 7 + 1),) if reseed_at < len(actions) else ()
    state = LanderState(reset_seed=seed, actions=tuple(actions), reseeds=reseeds)
    (t1, o1, v1, e1), (t2, o2, v2, e2) = replay_both(LANDER, state)
    assert t1 == t2
    assert o1 == o2
    assert v1 == v2
    assert e1.prev_shaping == e2.prev_shaping  # the next reward starts from the same value
    for env in (e1, e2):
        env.np_random = np.random.default_rng(5)
    for k in range(40):  # what follows: the same observations and rewards
        r1, r2 = e1.step(k % 4), e2.step(k % 4)
        assert r1[0].tobytes() == r2[0].tobytes() and r1[1:4] == r2[1:4]


def test_a_quiet_lander_replay_gives_the_same_runs() -> None:
    state = LanderState(reset_seed=11, actions=tuple([2, 0, 1, 3, 2, 2, 0] * 6))
    runs = []
    for quiet in (True, False):
        LANDER.quiet_replay = quiet
        try:
            LANDER._cached(state)
            runs.append([single_rollout_narrow(LANDER, pilot, state, r) for r in (1, 2)])
        finally:
            del LANDER.quiet_replay
    assert runs[0] == runs[1]


def single_rollout_narrow(sim, act, state, seed) -> Run:
    sim.set_state(state)
    sim.set_seed(seed)
    run = Run(outcome=Outcome.TRUNCATED, steps=0)
    for step in range(sim.max_steps):
        action = act(sim.observe()[None])[0]
        result = sim.step(action)
        run.actions.append(to_jsonable_action(action))
        run.steps = step + 1
        if result.outcome is not None:
            run.outcome = result.outcome
            break
    return run


@settings(max_examples=5, deadline=None)
@given(seed=st.integers(0, 2**31 - 2), steps=st.integers(0, 80))
def test_a_quiet_walker_replay_is_the_full_replay(seed, steps) -> None:
    rng = np.random.default_rng(seed)
    actions = tuple(tuple(float(x) for x in rng.uniform(-1, 1, 4).astype(np.float32))
                    for _ in range(steps))
    state = WalkerState(reset_seed=seed, actions=actions)
    (t1, o1, v1, e1), (t2, o2, v2, e2) = replay_both(WALKER, state)
    assert t1 == t2
    assert o1 == o2
    assert v1 == v2
    assert e1.prev_shaping == e2.prev_shaping
    for k in range(30):
        a = np.full(4, 0.5 if k % 2 else -0.7, dtype=np.float32)
        r1, r2 = e1.step(a), e2.step(a)
        assert r1[0].tobytes() == r2[0].tobytes() and r1[1:4] == r2[1:4]


def test_rollout_until_gives_rollout_batch_runs_and_leaves_out_unwanted_ones() -> None:
    """``rollout_batch_until`` with a stop that wants everything gives ``rollout_batch``'s
    runs; a stop that drops some gives ``None`` for exactly those and the same others."""
    states = [LanderState(reset_seed=s, actions=(0, 2, 2)) for s in (3, 4, 5)]
    pairs = [(st_, r) for st_ in states for r in (7, 8)]
    batch = LANDER.rollout_batch([p[0] for p in pairs], [p[1] for p in pairs], pilot)

    class Everything:
        def __init__(self) -> None:
            self.ended: list[int] = []

        def wanted(self, i: int) -> bool:
            return True

        def finished(self, i: int, run: Run) -> None:
            self.ended.append(i)

    every = Everything()
    until = LANDER.rollout_batch_until([p[0] for p in pairs], [p[1] for p in pairs], pilot,
                                       every)
    assert until == batch
    assert sorted(every.ended) == list(range(len(pairs)))

    class OddOnesOut(Everything):
        def wanted(self, i: int) -> bool:
            return i % 2 == 0

    some = LANDER.rollout_batch_until([p[0] for p in pairs], [p[1] for p in pairs], pilot,
                                      OddOnesOut())
    assert [r is None for r in some] == [i % 2 == 1 for i in range(len(pairs))]
    assert [r for r in some if r is not None] == batch[::2]
    assert batch[0] == single_rollout(_Engine(LANDER), pilot, pairs[0][0], pairs[0][1])


class _Engine:
    """The narrow simulator as ``single_rollout`` drives it (the engine's reference path)."""

    def __init__(self, sim) -> None:
        self.sim = sim
        self.max_steps = sim.max_steps
        self.gamma = sim.gamma

    def __getattr__(self, name):
        return getattr(self.sim, name)


@settings(max_examples=4, deadline=None)
@given(seed=st.integers(0, 2**31 - 2), edited=st.booleans())
def test_a_walker_reset_from_kept_terrain_draws_is_a_fresh_one(seed, edited) -> None:
    """``ReplayWalker`` keeps gymnasium's terrain draws per reset seed; a reset that uses
    them leaves the env as one that draws again: terrain, clouds, the walker's start and
    the generator's next draws."""
    from envs.bipedal_walker import adapter as walker_module

    override = [5.0 + 0.01 * i for i in range(200)] if edited else None
    states = []
    for kept in (False, True):
        if not kept:
            walker_module._TERRAIN_DRAWS.pop(seed, None)
        env = walker_module.ReplayWalker()
        env.terrain_override = override
        obs, _ = env.reset(seed=seed)
        assert (seed in walker_module._TERRAIN_DRAWS)
        states.append((obs.tobytes(), env.terrain_y, env.cloud_poly, env.body_trace(),
                       env.np_random.uniform(size=3).tolist()))
        env.close()
    assert states[0] == states[1]
