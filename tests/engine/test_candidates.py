"""The candidate streams the oracles draw from (engine/candidates.py).

The default stream is the paper's (one operation, sampled with repeats) draw for draw;
``candidates distinct`` and ``compose k`` change it: no candidate twice, a space smaller
than the budget enumerated once, chains of up to k operations of one direction, each
step's guards checked on its intermediate state. All of it is a function of the keyed
generator, so the same seed gives the same stream in any process.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from envs.highway.adapter import HighwayAdapter
from envs.highway.dynamics import make_state
from pifuzz_dsl.compiler.order import compare_views
from pifuzz_dsl.compiler.runtime import compile_file
from pifuzz_dsl.engine.candidates import (
    Candidate,
    CandidateStream,
    Rejection,
    _enumerate,
    reapply_chain,
)
from pifuzz_dsl.engine.seeds import generator

ROOT = Path(__file__).resolve().parents[2]
SPEC = compile_file(ROOT / "specs" / "highway.relax")
ADAPTER = HighwayAdapter(traffic="stochastic")
HELPERS = ADAPTER.helpers()
UNRELAX = list(SPEC.unrelaxations)
STATE = make_state((1, 30, 3), [(1, 36, 1), (1, 50, 1), (0, 20, 5), (1, 12, 1), (0, 70, 5)])
PROPS = settings(max_examples=25, deadline=None, derandomize=True,
                 suppress_health_check=[HealthCheck.too_slow])


def stream(compose: int = 1, distinct: bool = False, budget: int = 500, *, ops=None,
           state=STATE, seed: int = 1, index: int = 0) -> CandidateStream:
    return CandidateStream(ADAPTER, list(UNRELAX if ops is None else ops), HELPERS, state,
                           generator(seed, "unrelax", index), budget, compose=compose,
                           distinct=distinct)


def items(s: CandidateStream) -> list[Candidate | Rejection]:
    return [x for _, x in s.chunk(0, len(s))]


def key(c: Candidate) -> str:
    return json.dumps(ADAPTER.state_to_json(c.state), sort_keys=True)


def test_the_default_stream_is_the_one_operation_sampler_draw_for_draw() -> None:
    """compose 1, sampled: one operation chosen per draw, applied once, repeats kept."""
    s = stream(budget=200)
    rng = generator(1, "unrelax", 0)
    view = ADAPTER.to_view(STATE)
    for item in items(s):
        op = UNRELAX[int(rng.integers(len(UNRELAX)))]
        result = op.apply(view, rng, HELPERS)
        assert item.operation == op.name
        if getattr(result, "kind", None) is not None:
            assert isinstance(item, Rejection) and item.kind == result.kind
        else:
            assert isinstance(item, Candidate) and not item.chain
            assert (item.params, item.picked) == (result.params, result.picked)
    assert len(s) == 200


def test_distinct_enumerates_a_space_smaller_than_the_budget_once() -> None:
    """One operation, finite space: every (lane, gap) drawn exactly once, in a shuffled
    order, and the stream ends there instead of repeating."""
    ahead = [op for op in UNRELAX if op.name == "add_car_ahead"]
    s = stream(distinct=True, ops=ahead)
    got = items(s)
    assert len(s) == len(got) == 2 * len(range(4, 41))  # lane 0..1 × gap 4..40
    draws = [(x.params["lane"], x.params["gap"]) for x in got if isinstance(x, Candidate)]
    assert len(draws) == len(set(draws))
    want = set()
    view = ADAPTER.to_view(STATE)
    for lane in (0, 1):
        for gap in range(4, 41):
            result = ahead[0].apply(view, None, HELPERS, given=({"lane": lane, "gap": gap}, {}))
            if getattr(result, "kind", None) is None:
                want.add((lane, gap))
    assert set(draws) == want
    assert sum(s.rejections.values()) == len(got) - len(draws)
    assert draws != sorted(draws)  # shuffled by the stream's generator


@PROPS
@given(compose=st.integers(1, 4), seed=st.integers(0, 2**31 - 1),
       cell=st.integers(0, 95), speed=st.integers(2, 4), lane=st.integers(0, 1),
       budget=st.integers(1, 300))
def test_distinct_streams_never_repeat_a_candidate(compose: int, seed: int, cell: int,
                                                   speed: int, lane: int, budget: int) -> None:
    state = make_state((lane, cell, speed), [(1, min(99, cell + 9), 1), (0, max(0, cell - 30), 5)])
    s = stream(compose, True, budget, state=state, seed=seed)
    got = items(s)
    assert len(got) == len(s) <= budget
    cands = [x for x in got if isinstance(x, Candidate)]
    assert len({key(c) for c in cands}) == len(cands)
    for c in cands:
        assert 1 <= len(c.steps) <= compose
        assert (len(c.chain) > 1) == (len(c.steps) > 1)
        # a chain of unrelaxations is harder than the state it starts from
        assert compare_views(ADAPTER.to_view(state), ADAPTER.to_view(c.state),
                             SPEC.ir["harder"]) == "harder"


@PROPS
@given(compose=st.integers(1, 3), seed=st.integers(0, 2**31 - 1), chunk=st.integers(1, 70))
def test_a_stream_is_the_same_however_it_is_read(compose: int, seed: int, chunk: int) -> None:
    """Same key, same stream: read at once, in chunks, or one by one."""
    whole = [(x.operation, getattr(x, "params", None), getattr(x, "chain", ()))
             for x in items(stream(compose, True, 300, seed=seed))]
    s = stream(compose, True, 300, seed=seed)
    parts = []
    start = 0
    while start < len(s):
        parts += [(x.operation, getattr(x, "params", None), getattr(x, "chain", ()))
                  for _, x in s.chunk(start, chunk)]
        start += chunk
    assert parts == whole


def test_chains_take_the_short_ones_first_and_reapply_step_by_step() -> None:
    s = stream(3)
    got = [x for x in items(s) if isinstance(x, Candidate)]
    lengths = [len(c.steps) for c in got]
    singles = lengths.count(1)
    assert singles > 0 and lengths[:singles] == [1] * singles  # every single first
    assert max(lengths) > 1
    ops = {op.name: op for op in UNRELAX}
    for c in got:
        made = reapply_chain(ADAPTER, ops, HELPERS, STATE,
                             [(x.operation, x.params, x.picked) for x in c.steps])
        assert not isinstance(made, str), made
        assert key(Candidate(made, "", {}, {})) == key(c)


def test_a_recorded_chain_outside_the_guards_does_not_reapply() -> None:
    ops = {op.name: op for op in UNRELAX}
    told = reapply_chain(ADAPTER, ops, HELPERS, STATE,
                         [("add_car_ahead", {"lane": 1, "gap": 4}, {})])  # < 2 * (3 + 1)
    assert isinstance(told, str) and "guard" in told
    told = reapply_chain(ADAPTER, ops, HELPERS, STATE, [("no_such_op", {}, {})])
    assert isinstance(told, str) and "no operation" in told
    told = reapply_chain(ADAPTER, ops, HELPERS, STATE,
                         [("add_car_ahead", {"lane": 1, "gap": 99}, {})])  # not in 4..40
    assert isinstance(told, str) and "bounds" in told


class _FloatOp:
    """A stand-in operation with a float parameter: its space is not finite."""

    name = "float_op"
    direction = "unrelax"

    def apply(self, view, rng, helpers):
        rng.random()
        raise AssertionError("unreachable: the enumeration stops at the first float draw")


def test_a_float_parameter_is_sampled_not_enumerated() -> None:
    assert _enumerate([_FloatOp()], {}, {}, 1, 500) is None


def test_an_enumeration_larger_than_the_budget_is_given_up() -> None:
    view = ADAPTER.to_view(STATE)
    assert _enumerate(UNRELAX, view, HELPERS, 1, 10) is None
    assert len(_enumerate(UNRELAX, view, HELPERS, 1, 500)) == 2 * 37 + 2 * 20 + 2 * 20


@pytest.mark.parametrize("compose", [0, -1])
def test_compose_below_one_is_refused(compose: int) -> None:
    with pytest.raises(ValueError, match="compose"):
        stream(compose)


def test_distinct_mode_counts_each_rejection_once() -> None:
    s = stream(1, True)
    got = items(s)
    rejected = [x for x in got if isinstance(x, Rejection)]
    assert sum(s.rejections.values()) == len(rejected)
    assert s.by_operation.total() == len(rejected)


def test_another_master_seed_gives_another_order() -> None:
    a = [getattr(x, "params", None) for x in items(stream(2, seed=5))]
    b = [getattr(x, "params", None) for x in items(stream(2, seed=6))]
    assert a != b and sorted(map(str, a[:10])) != sorted(map(str, b[:10]))


def test_a_sampled_space_whose_every_view_was_taken_ends() -> None:
    """Twelve cars ahead, relaxations chained up to 3: more ordered chains (12·11·10)
    than the budget, so length 3 is sampled; its 220 views are reached in many orders.
    Once every view is taken the repeats end the stream (an order of removals seen
    before used to be drawn again for ever) with each set of removed cars exactly once."""
    from math import comb

    crowded = make_state((1, 5, 3), [(1, 10 + 6 * i, 1) for i in range(10)]
                         + [(0, 30, 5), (0, 60, 5)])
    s = stream(compose=3, ops=list(SPEC.relaxations), state=crowded, budget=500)
    got = [x for x in items(s) if isinstance(x, Candidate)]
    assert len(got) == len({key(c) for c in got}) == sum(comb(12, k) for k in (1, 2, 3))
    assert len(s) == len(got) < 500
