"""The diversity check: the KD-tree index answers as a full scan does, the adaptive
threshold depends on the trial sequence alone, and a resumed fuzzer continues exactly."""

from __future__ import annotations

import json
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pifuzz_dsl.engine import records
from pifuzz_dsl.engine.campaign import CampaignOptions
from pifuzz_dsl.engine.diversity import (
    AdaptiveThreshold,
    BruteForceIndex,
    NearestNeighbourIndex,
)
from pifuzz_dsl.engine.fuzzer import Fuzzer, FuzzSettings
from pifuzz_dsl.engine.loading import LoadError
from pifuzz_dsl.engine.resume import _check_diversity, diversity_rule, remember_limits
from pifuzz_dsl.engine.store import CAMPAIGN_FILE
from tests.fixtures.toy_domain import GreedyToyPolicy, ToyAdapter

# -- index ---------------------------------------------------------------------------------
lattice_points = st.lists(
    st.lists(st.integers(-3, 3), min_size=3, max_size=3), min_size=1, max_size=900)


@settings(max_examples=25, deadline=None)
@given(points=lattice_points, radius=st.sampled_from([0.0, 0.5, 1.0, 1.5, 2.0, 3.6]),
       seed=st.integers(0, 2**16))
def test_index_agrees_with_a_full_scan_on_a_lattice(points: list[list[int]], radius: float,
                                                   seed: int) -> None:
    """Integer points (many duplicates, distances exactly at the radius) through several
    tree merges: ``within`` and ``min_distance`` give the scan's answers."""
    index, scan = NearestNeighbourIndex(3), BruteForceIndex(3)
    rng = np.random.default_rng(seed)
    for i, p in enumerate(points):
        if i % 7 == 0:
            query = rng.integers(-4, 5, size=3).astype(float)
            assert index.within(query, radius) == scan.within(query, radius)
            assert index.min_distance(query) == pytest.approx(scan.min_distance(query))
        index.add(np.asarray(p, dtype=float))
        scan.add(np.asarray(p, dtype=float))
    assert len(index) == len(scan) == len(points)
    for p in points[:: max(1, len(points) // 10)]:
        assert index.within(np.asarray(p, dtype=float), 0.0)  # its own point, distance 0


def test_within_with_a_negative_radius_finds_nothing() -> None:
    index = NearestNeighbourIndex(2)
    index.add(np.zeros(2))
    assert not index.within(np.zeros(2), -1e-9)
    assert index.within(np.zeros(2), 0.0)


def test_index_keeps_few_trees_and_counts_its_bytes() -> None:
    index = NearestNeighbourIndex(7)
    for p in np.random.default_rng(1).normal(size=(20_000, 7)):
        index.add(p)
    assert len(index._trees) <= 8  # logarithmic in the pool size
    assert index.nbytes() >= 20_000 * 7 * 8


# -- the adaptive rule -----------------------------------------------------------------------
flags = st.lists(st.booleans(), min_size=0, max_size=400)


def run_rule(rule: AdaptiveThreshold, added: list[bool]) -> list[float]:
    """Feed the rule one trial per flag, as the fuzzer does; the threshold of each."""
    used = []
    for t, was_added in enumerate(added):
        used.append(rule.advance_to(t))
        if was_added:
            rule.record_added(t)
    return used


@settings(max_examples=60, deadline=None)
@given(added=flags, start=st.floats(0.0, 10.0), window=st.integers(1, 30),
       floor_rate=st.floats(0.0, 1.0), cut=st.integers(0, 400))
def test_rule_is_a_function_of_the_trial_sequence(added: list[bool], start: float, window: int,
                                                  floor_rate: float, cut: int) -> None:
    params = {"window": window, "floor_rate": floor_rate, "shrink": 0.8, "min_fraction": 0.25}
    live = AdaptiveThreshold(start, "adaptive", **params)
    used = run_rule(live, added)
    assert used == run_rule(AdaptiveThreshold(start, "adaptive", **params), added)
    # never below the floor, never above the start, never growing
    assert all(start * 0.25 - 1e-12 <= u <= start for u in used)
    assert all(b <= a for a, b in pairwise(used))
    # replay from the added trial numbers alone gives the live state at any cut
    cut = min(cut, len(added))
    again = AdaptiveThreshold.replay(start, "adaptive", [t for t in range(cut) if added[t]],
                                     cut, **params)
    prefix = AdaptiveThreshold(start, "adaptive", **params)
    run_rule(prefix, added[:cut])
    prefix.advance_to(cut)
    again.advance_to(cut)
    assert (again.value, again.block, again.added_in_block, again.shrinks) == (
        prefix.value, prefix.block, prefix.added_in_block, prefix.shrinks)
    # thresholds_of (what resume checks a pool against) matches the live run
    kept = [t for t, a in enumerate(added) if a]
    assert live.thresholds_of(kept) == [used[t] for t in kept]


def test_rule_shrinks_only_after_a_poor_block_and_stops_at_the_floor() -> None:
    rule = AdaptiveThreshold(4.0, "adaptive", window=10, floor_rate=0.2, shrink=0.5,
                             min_fraction=0.25)
    # block 0 adds 2 of 10 (not below 20 %): unchanged; blocks 1-3 add nothing
    used = run_rule(rule, [True, True] + [False] * 38)
    assert used[:10] == [4.0] * 10 and used[10:20] == [4.0] * 10
    assert used[20:30] == [2.0] * 10 and used[30:40] == [1.0] * 10
    assert rule.advance_to(40) == 1.0 and rule.advance_to(1000) == 1.0  # floor 4 · 0.25
    assert rule.floor == 1.0


def test_fixed_rule_and_zero_threshold_never_change() -> None:
    assert set(run_rule(AdaptiveThreshold(3.6, "fixed", window=5), [False] * 50)) == {3.6}
    assert set(run_rule(AdaptiveThreshold(0.0, "adaptive", window=5), [False] * 50)) == {0.0}


def test_rule_refuses_bad_parameters_and_backward_trials() -> None:
    with pytest.raises(ValueError, match="diversity rule"):
        AdaptiveThreshold(1.0, "sometimes")
    with pytest.raises(ValueError):
        AdaptiveThreshold(1.0, window=0)
    rule = AdaptiveThreshold(1.0, window=10)
    rule.advance_to(25)
    with pytest.raises(ValueError):
        rule.advance_to(3)
    with pytest.raises(ValueError):
        AdaptiveThreshold.replay(1.0, "adaptive", [7], 5)


# -- the fuzzer ------------------------------------------------------------------------------
def toy_fuzzer(rule: str = "adaptive", div: float = 2.0) -> Fuzzer:
    fuzzer = Fuzzer(ToyAdapter(), GreedyToyPolicy(), FuzzSettings(0.8, 0.2, div, 3, rule), 11)
    # a short window, so that a test of a few hundred trials sees several shrinks
    fuzzer.threshold = AdaptiveThreshold(div, rule, window=25, floor_rate=0.3)
    return fuzzer


def signature(fuzzer: Fuzzer) -> list[tuple[int, int, tuple[float, ...]]]:
    return [(e.trial, e.seed, tuple(e.vector)) for e in fuzzer.pool]


def test_adaptive_fuzzer_keeps_growing_where_a_fixed_one_saturates() -> None:
    fixed, adaptive = toy_fuzzer("fixed", 3.0), toy_fuzzer("adaptive", 3.0)
    for _ in range(600):
        fixed.trial()
        adaptive.trial()
    assert adaptive.threshold.shrinks > 0 and adaptive.threshold.value < 3.0
    assert len(adaptive.pool) > len(fixed.pool)
    assert fixed.threshold.value == 3.0
    # every kept state was beyond the threshold in force at its trial
    thresholds = adaptive.threshold.thresholds_of([e.trial for e in adaptive.pool])
    for i, entry in enumerate(adaptive.pool[1:], start=1):
        others = np.stack([e.vector for e in adaptive.pool[:i]])
        assert np.min(np.linalg.norm(others - entry.vector, axis=1)) > thresholds[i]


def test_same_seed_same_pool_and_resume_continues_exactly() -> None:
    whole = toy_fuzzer()
    for _ in range(500):
        whole.trial()
    first = toy_fuzzer()
    for _ in range(500):
        first.trial()
    assert signature(first) == signature(whole)
    # resume from the first 60 % of the pool (as a campaign does: after the last kept trial)
    kept = whole.pool[: int(len(whole.pool) * 0.6)]
    resumed = toy_fuzzer()
    resumed.restore(kept, kept[-1].trial + 1)
    while resumed.stats.trials < 500:
        resumed.trial()
    assert signature(resumed) == signature(whole)
    assert resumed.threshold.value == whole.threshold.value
    assert resumed.threshold.shrinks == whole.threshold.shrinks


# -- campaigns: the recorded rule, and resume's check of a pool against it ------------------
V1 = Path(__file__).resolve().parents[1] / "fixtures" / "campaigns" / "v1"


@pytest.mark.parametrize("folder", sorted(p for p in V1.iterdir() if p.is_dir()),
                         ids=lambda p: p.name)
def test_a_folder_from_before_the_rule_resumes_at_a_fixed_threshold(folder: Path,
                                                                    tmp_path: Path) -> None:
    meta = json.loads((folder / CAMPAIGN_FILE).read_text())
    assert "diversity" not in meta["options"]
    assert records.parse_campaign_meta(meta, folder / CAMPAIGN_FILE).options.diversity == "fixed"
    assert diversity_rule(meta) == "fixed"
    assert diversity_rule({**meta, "options": {**meta["options"], "diversity": "adaptive"}}) \
        == "adaptive"
    options = CampaignOptions(oracles=list(meta["oracles"]))
    assert options.diversity == "adaptive"  # what a new campaign gets
    # remember_limits may rewrite campaign.json: on a copy, never on the fixture
    (tmp_path / CAMPAIGN_FILE).write_text(json.dumps(meta))
    remember_limits(tmp_path, meta, options, {"pool": [], "rejudge": []}, None, 1.0)
    assert options.diversity == "fixed"


def test_resume_checks_each_state_against_its_trials_threshold(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from pifuzz_dsl.engine import resume

    fuzzer = toy_fuzzer("adaptive", 3.0)
    for _ in range(600):
        fuzzer.trial()
    vectors = [e.vector for e in fuzzer.pool]
    trials = [e.trial for e in fuzzer.pool]
    like = fuzzer.threshold
    assert like.shrinks > 0
    # the check must replay the toy fuzzer's short window
    monkeypatch.setattr(resume, "AdaptiveThreshold", lambda start, rule: AdaptiveThreshold(
        start, rule, like.window, like.floor_rate, like.shrink, like.min_fraction))
    _check_diversity(tmp_path, vectors, trials, 3.0, "adaptive")  # its own pool passes
    with pytest.raises(LoadError, match=r"settings\.div_thresh"):
        # states admitted after a shrink lie closer than 3.0
        _check_diversity(tmp_path, vectors, trials, 3.0, "fixed")
    with pytest.raises(LoadError, match="not increasing"):
        _check_diversity(tmp_path, vectors, trials[::-1], 3.0, "adaptive")
