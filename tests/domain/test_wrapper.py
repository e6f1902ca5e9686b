"""The wrapper: a narrow adapter is an `EnvAdapter` the engine cannot tell from a
hand-written one (same runs, same rejections), with exactly its own capabilities; the
loader wraps narrow classes and passes old `EnvAdapter` classes through unchanged."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pifuzz_dsl.domain import ViewError, as_env_adapter_class, validate_view, wrap
from pifuzz_dsl.domain.snapshot import keyed_rng
from pifuzz_dsl.domain.vector import default_state_vector, vector_length
from pifuzz_dsl.domain.wrapper import _shape_of
from pifuzz_dsl.engine.adapter import (
    BatchedRollouts,
    BoundedSearch,
    CandidateRejected,
    EnvAdapter,
    ExhaustiveSearch,
)
from pifuzz_dsl.engine.loading import LoadError, instantiate_adapter
from pifuzz_dsl.engine.rollout import single_rollout
from tests.domain.view_gen import mutations, schemas, views
from tests.fixtures.domains.toy_narrow import SCHEMA, NoSchema, ToyNarrow, ToyNarrowSearch
from tests.fixtures.toy_domain import ToyAdapter


def policy(obs: np.ndarray) -> np.ndarray:
    """Up when an obstacle is just ahead in the agent's lane, else keep (a function of the
    observation only)."""
    lane = np.rint(obs[:, 0] * 2).astype(int)
    ahead = obs[:, 2:5]
    blocked = ahead[np.arange(len(obs)), lane] > 0
    return np.where(blocked, np.where(lane < 2, 2, 0), 1)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 2**31 - 1))
def test_wrapped_runs_equal_the_hand_written_adapter(init_seed: int, seed: int) -> None:
    old, new = ToyAdapter(), wrap(ToyNarrow())
    state = old.random_init(np.random.default_rng(init_seed))
    assert new.random_init(np.random.default_rng(init_seed)) == state
    assert single_rollout(new, policy, state, seed) == single_rollout(old, policy, state, seed)
    view = new.to_view(state)
    assert view == old.to_view(state)
    view["obstacles"] = view["obstacles"][1:]
    assert new.from_view(state, view) == old.from_view(state, view)


def test_the_wrapper_rejects_what_the_schema_forbids_with_its_path() -> None:
    adapter = wrap(ToyNarrow())
    state = adapter.random_init(np.random.default_rng(1))
    view = adapter.to_view(state)
    view["agent"]["cell"] += 1
    with pytest.raises(ViewError, match=r"^agent\.cell: is read-only"):
        adapter.from_view(state, view)
    view = adapter.to_view(state)
    view["obstacles"][0]["lane"] = 3
    with pytest.raises(CandidateRejected, match=r"^obstacles\[0\]\.lane: 3 lies outside"):
        adapter.from_view(state, view)
    assert adapter.from_view(state, adapter.to_view(state)) is state  # nothing changed


def test_to_view_is_a_copy() -> None:
    adapter = wrap(ToyNarrow())
    state = adapter.random_init(np.random.default_rng(2))
    adapter.to_view(state)["obstacles"].clear()
    assert adapter.to_view(state)["obstacles"]


def test_capabilities_are_exactly_the_narrow_classes() -> None:
    plain, searching = wrap(ToyNarrow()), wrap(ToyNarrowSearch())
    assert isinstance(searching, ExhaustiveSearch) and not isinstance(plain, ExhaustiveSearch)
    for a in (plain, searching):
        assert isinstance(a, EnvAdapter)
        assert not isinstance(a, BatchedRollouts) and not isinstance(a, BoundedSearch)
    state = searching.random_init(np.random.default_rng(3))
    assert searching.solvable(state, 5) == ToyAdapter().solvable(state, 5)


def test_the_loader_wraps_narrow_classes_and_keeps_old_ones() -> None:
    assert as_env_adapter_class(ToyAdapter) is ToyAdapter
    wrapped = as_env_adapter_class(ToyNarrow)
    assert issubclass(wrapped, EnvAdapter) and wrapped.schema is SCHEMA
    assert as_env_adapter_class(ToyNarrow) is wrapped  # one class per narrow class
    prefixes = ("tests.fixtures.",)
    old = instantiate_adapter("tests.fixtures.toy_domain:ToyAdapter", None, prefixes)
    assert type(old) is ToyAdapter
    new = instantiate_adapter("tests.fixtures.domains.toy_narrow:ToyNarrow", None, prefixes)
    assert isinstance(new, EnvAdapter) and type(new.inner).__name__ == "ToyNarrow"
    with pytest.raises(LoadError, match="schema"):
        instantiate_adapter("tests.fixtures.domains.toy_narrow:NoSchema", None, prefixes)
    assert NoSchema.schema is None


def test_snapshot_states_round_trip_through_json() -> None:
    adapter = wrap(ToyNarrow())
    rng = np.random.default_rng(4)
    for _ in range(20):
        state = adapter.random_init(rng)
        data = json.loads(json.dumps(adapter.state_to_json(state)))
        assert adapter.state_from_json(data) == state
    with pytest.raises(ValueError, match="not a ToyNarrow state"):
        adapter.state_from_json({"lane": "x"})


def test_keyed_generators_depend_on_their_key_only() -> None:
    a = keyed_rng(7, 3, 1).random(4)
    assert np.array_equal(a, keyed_rng(7, 3, 1).random(4))
    assert not np.array_equal(a, keyed_rng(7, 3, 2).random(4))
    assert not np.array_equal(a, keyed_rng(8, 3, 1).random(4))


@settings(max_examples=100, deadline=None)
@given(st.data())
def test_the_default_vector_has_the_schemas_length_for_every_view(data: st.DataObject) -> None:
    schema = data.draw(schemas())
    vector = default_state_vector(schema, data.draw(views(schema)))
    assert vector.shape == (vector_length(schema),)
    assert np.all(np.isfinite(vector))


def test_the_default_vector_summarises_sets_in_schema_order() -> None:
    view = {"agent": {"lane": 1, "cell": 4},
            "obstacles": [{"lane": 0, "cell": 2}, {"lane": 2, "cell": 8}]}
    #                    agent   count  lane: mean min max  cell: mean min max
    expected = [1, 4, 2, 1, 0, 2, 5, 2, 8]
    assert default_state_vector(SCHEMA, view).tolist() == expected
    empty = default_state_vector(SCHEMA, {"agent": {"lane": 0, "cell": 0}, "obstacles": []})
    assert empty.tolist() == [0.0] * 9
    picture = wrap(ToyNarrow()).render(ToyAdapter().random_init(np.random.default_rng(0)))
    assert picture.dtype == np.uint8 and picture.ndim == 3 and picture.shape[2] == 3


class NumpyViews(ToyNarrow):
    """A slip users make: numpy scalars in the view."""

    def read_view(self, state):  # type: ignore[no-untyped-def]
        view = super().read_view(state)
        view["agent"]["cell"] = np.int64(view["agent"]["cell"])
        return view


def test_an_adapters_own_bad_view_is_its_error_with_a_hint() -> None:
    adapter = wrap(NumpyViews())
    state = adapter.random_init(np.random.default_rng(5))
    with pytest.raises(ValueError, match=r"NumpyViews\.read_view gives a view that breaks its "
                       r"own schema: agent\.cell: .* is not an int \(a numpy value") as caught:
        adapter.to_view(state)
    assert not isinstance(caught.value, CandidateRejected)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 2**31 - 1), st.integers(1, 6))
def test_a_horizon_set_on_the_wrapper_is_the_simulators(init_seed: int, seed: int,
                                                       horizon: int) -> None:
    """A spec's ``max_steps`` is assigned to the adapter (campaign, preflight, bench):
    on a wrapped adapter it must reach the simulator, so runs stop where the hand-written
    adapter's do."""
    old, new = ToyAdapter(), wrap(ToyNarrow())
    old.max_steps = new.max_steps = horizon
    assert new.max_steps == horizon
    state = old.random_init(np.random.default_rng(init_seed))
    run = single_rollout(new, policy, state, seed)
    assert run == single_rollout(old, policy, state, seed)
    assert run.steps <= horizon


class FlownOff(ToyNarrow):
    """A live state beyond a declared bound (as a LunarLander fired upwards flies above
    the observation space's height): the agent's cell past the road's end."""

    def read_view(self, state):  # type: ignore[no-untyped-def]
        view = super().read_view(state)
        view["agent"]["cell"] = 10**6
        return view


def test_a_live_value_beyond_a_bound_is_a_view_not_an_error() -> None:
    """Bounds say which states a spec reasons about; a state outside them is still a test
    state (the operators refuse its candidates as outside the spec), so ``to_view`` gives
    its view, while every candidate of it is rejected (counted, like a guard), never
    realised."""
    adapter = wrap(FlownOff())
    state = adapter.random_init(np.random.default_rng(5))
    view = adapter.to_view(state)
    assert view["agent"]["cell"] == 10**6
    view["obstacles"] = view["obstacles"][1:]
    with pytest.raises(CandidateRejected, match=r"^agent\.cell: .*outside its bounds"):
        adapter.from_view(state, view)


@settings(max_examples=120, deadline=None)
@given(st.data())
def test_a_live_view_is_checked_for_its_shape_not_its_bounds(data: st.DataObject) -> None:
    """On generated schemas: a view broken only by a value beyond a bound fits the shape
    a live state must have; a view broken any other way (type, finiteness, a missing or
    unknown key, a length, a capacity) does not."""
    schema = data.draw(schemas())
    view = data.draw(views(schema))
    mutation = data.draw(mutations(schema, view))
    if mutation.rule in ("readonly", "identity"):  # a diff's rules, not a view's
        return
    shape = _shape_of(schema)
    if mutation.rule == "bound":
        validate_view(shape, mutation.view)
        with pytest.raises(ViewError):
            validate_view(schema, mutation.view)
    else:
        with pytest.raises(ViewError):
            validate_view(shape, mutation.view)
