"""The fuzzer (paper Algorithm 2): random walks from pool or initial states, kept when
they are far enough from every state already in the pool.

One ``trial()`` is one iteration of the paper's while-loop (lines 5–11). All randomness
comes from generators keyed by the master seed and the trial number, so the pool is a
function of (spec, policy, master seed, number of trials) alone. The oracle loop (lines
12–13) is the campaign's job: it runs on every state as soon as the state joins the pool.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from pifuzz_dsl.engine.adapter import EnvAdapter, State
from pifuzz_dsl.engine.diversity import AdaptiveThreshold, NearestNeighbourIndex
from pifuzz_dsl.engine.rollout import sample_action
from pifuzz_dsl.engine.seeds import derive_seed, generator


class SamplingPolicy(Protocol):
    def sample(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray: ...


@dataclass(frozen=True)
class FuzzSettings:
    inc_prob: float
    pol_prob: float
    div_thresh: float
    """The starting threshold of the diversity rule (the spec's DIV_THRESH)."""
    walk_length: int
    diversity: str = "adaptive"
    """``adaptive`` (the threshold shrinks as the pool fills, ``diversity.AdaptiveThreshold``)
    or ``fixed`` (DIV_THRESH throughout, as campaigns recorded before the rule existed)."""


@dataclass(slots=True)
class PoolEntry:
    """One pool state. Slots: a long campaign holds 10⁵ of these, and an instance
    ``__dict__`` would cost more than the state itself."""

    index: int
    state: State
    vector: np.ndarray
    seed: int
    """The seed r under which seed-bug oracles test this state (paper Alg. 2, line 13)."""
    origin: str
    """``init`` (a random initial state) or ``pool:<i>`` (a walk from pool state i)."""
    walk: str
    """``none``, ``random`` or ``policy``: how the walk chose its actions."""
    walk_actions: list[Any] = field(default_factory=list)
    trial: int = 0
    counts_before: dict[str, int] = field(default_factory=dict)
    """The fuzzer's ``too_close``/``walk_ended`` counts before this entry's trial: stored
    in the pool record so that a resumed campaign restores its statistics exactly."""


@dataclass
class FuzzStats:
    trials: int = 0
    added: int = 0
    too_close: int = 0
    walk_ended: int = 0
    """Walks that ended the episode (crash or goal) before their last step: not testable."""


class Fuzzer:
    def __init__(
        self,
        adapter: EnvAdapter,
        policy: SamplingPolicy,
        settings: FuzzSettings,
        master_seed: int,
    ) -> None:
        self.adapter = adapter
        self.policy = policy
        self.settings = settings
        self.master_seed = master_seed
        self.pool: list[PoolEntry] = []
        self.stats = FuzzStats()
        self._index: NearestNeighbourIndex | None = None
        self.threshold = AdaptiveThreshold(float(settings.div_thresh), settings.diversity)
        """The diversity rule's state: the threshold in force and its block's count."""

    # -- Algorithm 2 -----------------------------------------------------------------
    def trial(self) -> PoolEntry | None:
        """One loop iteration; returns the new pool entry, or None if nothing was added."""
        number = self.stats.trials
        self.stats.trials += 1
        self.threshold.advance_to(number)
        rng = generator(self.master_seed, "fuzz-trial", number)
        if not self.pool:
            # Line 3: the pool starts with a random initial state.
            return self._consider(self._initial(rng), "init", "none", [], number)
        if rng.random() < self.settings.inc_prob:
            parent = int(rng.integers(len(self.pool)))
            start, origin = self.pool[parent].state, f"pool:{parent}"
        else:
            start, origin = self._initial(rng), "init"
        walked = self._random_walk(start, rng, number)
        if walked is None:
            self.stats.walk_ended += 1
            return None
        state, mode, actions = walked
        return self._consider(state, origin, mode, actions, number)

    def _initial(self, rng: np.random.Generator) -> State:
        return self.adapter.random_init(rng)

    def _random_walk(
        self, state: State, rng: np.random.Generator, number: int
    ) -> tuple[State, str, list[Any]] | None:
        """Lines 14–25. The environment's own randomness during the walk is seeded per trial."""
        adapter = self.adapter
        adapter.set_state(state)
        adapter.set_seed(derive_seed(self.master_seed, "walk-env", number))
        k = int(rng.integers(0, self.settings.walk_length + 1))
        use_policy = rng.random() < self.settings.pol_prob
        mode = "policy" if use_policy else "random"
        actions: list[Any] = []
        for _ in range(k):
            if use_policy:
                action = self.policy.sample(adapter.observe()[None], rng)[0]
            else:
                action = sample_action(adapter.action_space, rng)
            result = adapter.step(action)
            actions.append(np.asarray(action).tolist())
            if result.outcome is not None:
                return None
        return adapter.get_state(), (mode if k else "none"), actions

    def _consider(
        self, state: State, origin: str, walk: str, actions: list[Any], number: int
    ) -> PoolEntry | None:
        vector = np.asarray(self.adapter.state_vector(state), dtype=np.float64)
        if vector.ndim != 1 or vector.base is not None:
            # One array object that owns its numbers: a view (ravel, a slice) would keep a
            # second object, and maybe a larger base array, alive per pool state.
            vector = vector.reshape(-1).copy()
        if self._index is None:
            self._index = NearestNeighbourIndex(vector.size)
        if self._index.within(vector, self.threshold.value):
            self.stats.too_close += 1
            return None
        index = len(self.pool)
        entry = PoolEntry(
            index=index,
            state=state,
            vector=vector,
            seed=derive_seed(self.master_seed, "pool-seed", index),
            origin=origin,
            walk=walk,
            walk_actions=actions,
            trial=number,
            counts_before={"too_close": self.stats.too_close, "walk_ended": self.stats.walk_ended},
        )
        self._index.add(vector)
        self.pool.append(entry)
        self.threshold.record_added(number)
        self.stats.added += 1
        return entry

    def restore(self, entries: list[PoolEntry], trials: int) -> None:
        """Continue a campaign: rebuild the pool, the index and the diversity rule's state
        (from the entries' trial numbers), skip finished trials."""
        self.pool = list(entries)
        self._index = None
        for entry in entries:
            if self._index is None:
                self._index = NearestNeighbourIndex(entry.vector.size)
            self._index.add(entry.vector)
        self.stats.trials = trials
        rule = self.threshold  # replayed with the same parameters
        self.threshold = AdaptiveThreshold.replay(
            rule.start, rule.rule, [e.trial for e in entries], trials, window=rule.window,
            floor_rate=rule.floor_rate, shrink=rule.shrink, min_fraction=rule.min_fraction)
        self.stats.added = len(entries)
        last = entries[-1].counts_before if entries else {}
        self.stats.too_close = int(last.get("too_close", 0))
        self.stats.walk_ended = int(last.get("walk_ended", 0))
