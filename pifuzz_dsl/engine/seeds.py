"""Seeds derived from one master seed by name, never from execution order.

Every random choice in a campaign (a walk, the seed r of a pool state, the candidates an
oracle samples, the seeds that estimate P_φ) comes from a generator keyed by the master
seed and a path such as ``("oracle-candidates", 17)``. The same key gives the same
stream in any process, with any executor and any number of workers.
"""

from __future__ import annotations

import hashlib

import numpy as np

Key = int | str


def _words(key: tuple[Key, ...]) -> list[int]:
    words: list[int] = []
    for part in key:
        if isinstance(part, str):
            digest = hashlib.sha256(part.encode()).digest()
            words.append(int.from_bytes(digest[:4], "little"))
        else:
            if part < 0:
                raise ValueError(f"seed key parts must be non-negative, got {part}")
            words.append(int(part) & 0xFFFFFFFF)
            words.append(int(part) >> 32)
    return words


def seed_sequence(master: int, *key: Key) -> np.random.SeedSequence:
    return np.random.SeedSequence(entropy=master, spawn_key=tuple(_words(key)))


def generator(master: int, *key: Key) -> np.random.Generator:
    """A Philox generator for ``key`` under ``master``."""
    return np.random.Generator(np.random.Philox(seed_sequence(master, *key)))


def derive_seed(master: int, *key: Key) -> int:
    """A 31-bit integer seed for ``key`` under ``master`` (fits any simulator's seed)."""
    return int(seed_sequence(master, *key).generate_state(1, np.uint32)[0] >> 1)


def derive_seeds(master: int, n: int, *key: Key) -> list[int]:
    state = seed_sequence(master, *key).generate_state(n, np.uint32)
    return [int(s >> 1) for s in state]
