"""Incremental nearest-neighbour index for the fuzzer's diversity check (paper §7, line 10).

The published implementation scanned the whole pool for every candidate, which made a
non-zero DIV_THRESH cost orders of magnitude (paper §9.4). Here the pool lives in a few
scipy KD-trees of doubling size (a logarithmic method: adding n points costs O(n log² n)
in total) plus a small brute-force buffer of the newest points, so a query costs about
log(pool size) tree lookups.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

_BUFFER = 64


class NearestNeighbourIndex:
    def __init__(self, dim: int) -> None:
        self.dim = dim
        self._trees: list[tuple[cKDTree, np.ndarray]] = []
        self._buffer: list[np.ndarray] = []
        self._size = 0

    def __len__(self) -> int:
        return self._size

    def add(self, vector: np.ndarray) -> None:
        vec = np.asarray(vector, dtype=np.float64).reshape(self.dim)
        self._buffer.append(vec)
        self._size += 1
        if len(self._buffer) >= _BUFFER:
            self._flush()

    def _flush(self) -> None:
        points = np.stack(self._buffer)
        self._buffer = []
        # Merge trees of equal or smaller size so their sizes stay distinct powers.
        while self._trees and len(self._trees[-1][1]) <= len(points):
            _, older = self._trees.pop()
            points = np.concatenate([older, points])
        self._trees.append((cKDTree(points), points))

    def min_distance(self, vector: np.ndarray) -> float:
        """Euclidean distance to the nearest indexed point (inf when empty)."""
        vec = np.asarray(vector, dtype=np.float64).reshape(self.dim)
        best = np.inf
        for tree, _ in self._trees:
            dist, _ = tree.query(vec, k=1)
            best = min(best, float(dist))
        if self._buffer:
            diffs = np.stack(self._buffer) - vec
            best = min(best, float(np.sqrt(np.min(np.einsum("ij,ij->i", diffs, diffs)))))
        return best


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
