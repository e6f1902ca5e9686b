"""The fuzzer's diversity check (paper §7, line 10): a nearest-neighbour index over the
pool's diversity vectors, and the rule that sets the distance a new state must keep.

Index. The published implementation scanned the whole pool for every candidate, which
made a non-zero DIV_THRESH cost orders of magnitude (paper §9.4). Here the pool lives in a
few scipy KD-trees of growing size (a logarithmic method: adding n points costs
O(n log² n) in total) plus a small brute-force buffer of the newest points, so a query
costs about log(pool size) tree lookups. The fuzzer only asks "is any point within r?",
which a tree answers with a bounded search that stops at the first tree holding one.

Threshold. A fixed DIV_THRESH saturates the pool: on Highway at 3.6 the 7-number vector
has room for about 2,500 points that far apart, after which over 99 % of trials are
rejected and a campaign stops producing test states. ``AdaptiveThreshold`` shrinks the
threshold as the pool fills: trials are cut into blocks of ``WINDOW`` consecutive trial
numbers, and when a block added fewer than ``FLOOR_RATE`` of its trials, the threshold is
multiplied by ``SHRINK`` — never below ``MIN_FRACTION`` of the spec's value. It depends on
the trial sequence only (never on wall time), so the same spec, policy and master seed give
the same pool, and a resumed campaign rebuilds the rule's state from its pool records'
trial numbers alone (``AdaptiveThreshold.replay``).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

_BUFFER = 256
"""Newest points scanned by brute force before they go into a tree (a numpy scan of a few
hundred 7-vectors costs about one tree query)."""
_MERGE = 2
"""A new tree absorbs older trees up to ``_MERGE`` times its size: fewer trees than a
binary counter (at 100,000 points about 3.4 instead of 4.2 per lookup, each a Python-level
call) for about a third more rebuilding (6.3 instead of 4.8 builds per point)."""

WINDOW = 1000
"""Trials per block of the adaptive rule."""
FLOOR_RATE = 0.05
"""A block that added fewer than this share of its trials shrinks the threshold."""
SHRINK = 0.8
"""The factor applied to the threshold after such a block."""
MIN_FRACTION = 1 / 16
"""The threshold never falls below this fraction of the spec's DIV_THRESH."""

DIVERSITY_RULES = ("adaptive", "fixed")
"""``adaptive``: ``AdaptiveThreshold`` (the default of new campaigns); ``fixed``: the spec's
DIV_THRESH throughout (campaigns recorded before the rule existed, and on request)."""


class NearestNeighbourIndex:
    """Points of one dimension; ``within`` and ``min_distance`` are exact (no approximation)."""

    def __init__(self, dim: int) -> None:
        self.dim = dim
        self._trees: list[cKDTree] = []
        self._buffer = np.empty((_BUFFER, dim), dtype=np.float64)
        self._buffered = 0
        self._size = 0

    def __len__(self) -> int:
        return self._size

    def _vec(self, vector: np.ndarray) -> np.ndarray:
        return np.asarray(vector, dtype=np.float64).reshape(self.dim)

    def add(self, vector: np.ndarray) -> None:
        self._buffer[self._buffered] = self._vec(vector)
        self._buffered += 1
        self._size += 1
        if self._buffered == _BUFFER:
            self._flush()

    def _flush(self) -> None:
        parts = [self._buffer[: self._buffered].copy()]
        self._buffered = 0
        size = len(parts[0])
        # Merge the newest trees while they are small next to what is being built, so
        # that tree sizes grow geometrically and a query visits O(log n) trees.
        while self._trees and self._trees[-1].n <= _MERGE * size:
            older = self._trees.pop()
            parts.insert(0, older.data)
            size += older.n
        points = parts[0] if len(parts) == 1 else np.concatenate(parts)
        # copy_data=False: the tree keeps ``points`` as its data (no second copy).
        self._trees.append(cKDTree(points, copy_data=False, balanced_tree=False))

    def within(self, vector: np.ndarray, radius: float) -> bool:
        """True when some indexed point lies at distance ≤ ``radius`` (what the fuzzer's
        rejection needs: it stops at the first tree holding such a point)."""
        vec = self._vec(vector)
        r = float(radius)
        if r < 0:
            return False
        if self._buffered:
            diffs = self._buffer[: self._buffered] - vec
            if float(np.min(np.einsum("ij,ij->i", diffs, diffs))) <= r * r:
                return True
        # A bounded search returns inf unless a point is strictly closer than the bound;
        # a slightly larger bound then the exact comparison keeps "≤ radius".
        bound = r * (1 + 1e-9) + 1e-12
        for tree in reversed(self._trees):  # small, recent trees first
            dist, _ = tree.query(vec, k=1, distance_upper_bound=bound)
            if float(dist) <= r:
                return True
        return False

    def min_distance(self, vector: np.ndarray) -> float:
        """Euclidean distance to the nearest indexed point (inf when empty)."""
        vec = self._vec(vector)
        best = np.inf
        for tree in self._trees:
            dist, _ = tree.query(vec, k=1)
            best = min(best, float(dist))
        if self._buffered:
            diffs = self._buffer[: self._buffered] - vec
            best = min(best, float(np.sqrt(np.min(np.einsum("ij,ij->i", diffs, diffs)))))
        return best

    def nbytes(self) -> int:
        """Bytes of point data held (trees and buffer; scipy's node arrays come on top)."""
        return int(self._buffer.nbytes + sum(t.data.nbytes + t.indices.nbytes
                                             for t in self._trees))


class BruteForceIndex:
    """The published implementation's check: scan every pool point on every query
    (O(pool size) per query). Same interface and same answers as
    ``NearestNeighbourIndex``; kept only so ``pifuzz bench`` can measure what the KD-tree
    saves (``fuzzer.kdtree_over_scan``)."""

    def __init__(self, dim: int) -> None:
        self.dim = dim
        self._points = np.empty((0, dim), dtype=np.float64)
        self._size = 0

    def __len__(self) -> int:
        return self._size

    def add(self, vector: np.ndarray) -> None:
        vec = np.asarray(vector, dtype=np.float64).reshape(self.dim)
        if self._size == len(self._points):  # grow by doubling: amortised O(1) appends
            grown = np.empty((max(16, 2 * self._size), self.dim), dtype=np.float64)
            grown[: self._size] = self._points[: self._size]
            self._points = grown
        self._points[self._size] = vec
        self._size += 1

    def min_distance(self, vector: np.ndarray) -> float:
        if not self._size:
            return np.inf
        vec = np.asarray(vector, dtype=np.float64).reshape(self.dim)
        diffs = self._points[: self._size] - vec
        return float(np.sqrt(np.min(np.einsum("ij,ij->i", diffs, diffs))))

    def within(self, vector: np.ndarray, radius: float) -> bool:
        return self.min_distance(vector) <= float(radius)


@dataclass
class AdaptiveThreshold:
    """The distance a new pool state must keep, as a function of the trial sequence.

    Block ``b`` holds trial numbers ``b·window … (b+1)·window − 1``. Trials of a block
    are judged at the threshold in force when the block began; when a block ends having
    added fewer than ``floor_rate·window`` states, the threshold becomes
    ``max(threshold·shrink, start·min_fraction)``. A trial that added nothing for any
    reason (too close, a walk that ended the episode, an environment error) counts as
    not added, so the state after trial ``t`` is fixed by which trials ≤ t added a state.
    ``fixed`` keeps ``start`` throughout. With ``start`` 0 both rules are the same: 0.
    """

    start: float
    rule: str = "adaptive"
    window: int = WINDOW
    floor_rate: float = FLOOR_RATE
    shrink: float = SHRINK
    min_fraction: float = MIN_FRACTION
    value: float = -1.0
    """The threshold in force (``start`` until the first shrink)."""
    block: int = 0
    """The block the next trial falls in, once ``advance_to`` has seen it."""
    added_in_block: int = 0
    shrinks: int = 0

    def __post_init__(self) -> None:
        if self.rule not in DIVERSITY_RULES:
            raise ValueError(f"diversity rule must be one of {', '.join(DIVERSITY_RULES)}, "
                             f"got {self.rule!r}")
        if self.window < 1 or not 0 < self.shrink < 1 or not 0 < self.min_fraction <= 1:
            raise ValueError("window ≥ 1, 0 < shrink < 1 and 0 < min_fraction ≤ 1 are needed")
        if self.value < 0:
            self.value = float(self.start)

    @property
    def floor(self) -> float:
        """The smallest threshold the rule can reach."""
        return float(self.start) * (self.min_fraction if self.rule == "adaptive" else 1.0)

    def advance_to(self, trial: int) -> float:
        """Close every block before ``trial``'s and return the threshold ``trial`` is
        judged at. Trial numbers must not go backwards."""
        target = int(trial) // self.window
        if target < self.block:
            raise ValueError(f"trial {trial} lies before block {self.block}")
        while self.block < target:
            self._close(self.added_in_block)
            self.added_in_block = 0
        return self.value

    def record_added(self, trial: int) -> None:
        """``trial`` (already passed to ``advance_to``) added a pool state."""
        if int(trial) // self.window != self.block:
            raise ValueError(f"trial {trial} is not in the current block {self.block}")
        self.added_in_block += 1

    def _close(self, added: int) -> None:
        if self.rule == "adaptive" and added < self.floor_rate * self.window:
            shrunk = max(self.value * self.shrink, self.floor)
            if shrunk < self.value:
                self.value = shrunk
                self.shrinks += 1
        self.block += 1

    @classmethod
    def replay(cls, start: float, rule: str, added_trials: Iterable[int], next_trial: int,
               **params: float) -> AdaptiveThreshold:
        """The rule's state just before ``next_trial``, given the trial numbers that added
        a pool state: what a resumed campaign restores (its pool records keep ``trial``)."""
        rule_state = cls(start, rule, **params)  # type: ignore[arg-type]
        trials = np.asarray(sorted(int(t) for t in added_trials), dtype=np.int64)
        if trials.size and (trials[0] < 0 or trials[-1] >= next_trial):
            raise ValueError("added trials must lie in 0 … next_trial − 1")
        blocks = next_trial // rule_state.window
        counts = np.bincount(trials // rule_state.window, minlength=blocks + 1)
        for b in range(blocks):
            rule_state._close(int(counts[b]))
        rule_state.added_in_block = int(counts[blocks]) if blocks < len(counts) else 0
        return rule_state

    def thresholds_of(self, added_trials: list[int]) -> list[float]:
        """The threshold each of these trials (ascending) was judged at, by a fresh rule
        with this one's parameters: what ``resume`` checks the recorded pool against."""
        fresh = AdaptiveThreshold(self.start, self.rule, self.window, self.floor_rate,
                                  self.shrink, self.min_fraction)
        out = []
        for t in added_trials:
            out.append(fresh.advance_to(t))
            fresh.record_added(t)
        return out
