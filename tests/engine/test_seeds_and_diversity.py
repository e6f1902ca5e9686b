import numpy as np

from pifuzz_dsl.engine.diversity import NearestNeighbourIndex
from pifuzz_dsl.engine.seeds import derive_seed, derive_seeds, generator


def test_derived_seeds_depend_on_key_not_on_call_order():
    a = derive_seed(7, "pool-seed", 3)
    derive_seed(7, "pool-seed", 4)
    assert derive_seed(7, "pool-seed", 3) == a
    assert derive_seed(7, "pool-seed", 4) != a
    assert derive_seed(8, "pool-seed", 3) != a
    assert derive_seed(7, "walk-env", 3) != a
    assert 0 <= a < 2**31


def test_generators_repeat_exactly():
    x = generator(1, "unrelax", 5).random(10)
    y = generator(1, "unrelax", 5).random(10)
    assert np.array_equal(x, y)
    assert not np.array_equal(x, generator(1, "relax", 5).random(10))


def test_derive_seeds_are_distinct():
    seeds = derive_seeds(0, 30, "phi", 0)
    assert len(set(seeds)) == 30


def test_index_matches_brute_force():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(700, 8))
    index = NearestNeighbourIndex(8)
    for i, p in enumerate(points):
        if i:
            query = rng.normal(size=8)
            expected = np.min(np.linalg.norm(points[:i] - query, axis=1))
            assert np.isclose(index.min_distance(query), expected)
        index.add(p)
    assert len(index) == 700


def test_empty_index_is_infinitely_far():
    assert NearestNeighbourIndex(3).min_distance(np.zeros(3)) == np.inf
