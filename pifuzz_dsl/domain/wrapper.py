"""One wrapper that makes any `NarrowAdapter` an `EnvAdapter`, so the engine is unchanged.

The engine, the oracles, replay and every report talk to `EnvAdapter`. Rather than teach
them a second protocol, the class a spec names is turned into an `EnvAdapter` class where
it is instantiated (`as_env_adapter_class`, called by ``engine.loading.load_adapter``):
an old `EnvAdapter` subclass passes through untouched, a narrow one is wrapped. The
wrapper supplies what the schema determines:

* ``to_view``: a deep copy of ``read_view`` (the caller may mutate it), checked against
  the schema's shape (a view the adapter itself gets wrong, such as a numpy int for an
  ``int``, is a ``ValueError`` that says so, not a rejection of every candidate; a live
  value beyond a declared bound is a state the spec's operators refuse, not an error);
* ``from_view``: validate the candidate view, diff it against the state's
  (`diff_views`: bounds, types, lengths, read-only marks, identities, bookkeeping keys;
  each failure a `ViewError`, i.e. a `CandidateRejected` naming the path), return the
  state itself when nothing changed, else ``apply_diff``;
* ``state_vector`` and ``render`` from the narrow adapter (whose defaults come from the
  schema), everything else delegated.

Optional capabilities (batched rollouts, exhaustive and bounded search) are protocols
the engine tests with ``isinstance``, which looks at the class; so the wrapper class of
each narrow class carries exactly the capabilities that class defines, and no others.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from pifuzz_dsl.domain.diff import diff_views
from pifuzz_dsl.domain.protocol import NarrowAdapter
from pifuzz_dsl.domain.validation import ViewError, validate_view
from pifuzz_dsl.engine.adapter import EnvAdapter, State, StepResult, View
from pifuzz_dsl.schema import (
    FieldType,
    FloatType,
    IntType,
    ListType,
    RecordType,
    SetType,
    StateSchema,
)

CAPABILITIES = ("rollout_batch", "rollout_batch_until", "solvable", "min_failure_probability",
                "search_winning_actions")
"""Optional methods of ``pifuzz_dsl.engine.adapter``'s protocols a narrow adapter may define."""

_WRAPPERS: dict[type[NarrowAdapter], type[NarrowEnvAdapter]] = {}


_SHAPES: dict[int, tuple[StateSchema, dict[str, FieldType]]] = {}


def _unbounded(t: FieldType) -> FieldType:
    if isinstance(t, IntType):
        return t.model_copy(update={"lo": -(2**63), "hi": 2**63 - 1})
    if isinstance(t, FloatType):
        return t.model_copy(update={"lo": -math.inf, "hi": math.inf})
    if isinstance(t, RecordType):
        return t.model_copy(update={"fields": {k: _unbounded(f) for k, f in t.fields.items()}})
    if isinstance(t, ListType | SetType):
        return t.model_copy(update={"element": _unbounded(t.element)})
    return t


def _shape_of(schema: StateSchema) -> dict[str, FieldType]:
    """``schema``'s variables with every numeric bound opened: what a *live* state's view
    must fit. Bounds describe the states a spec reasons about, not every state the
    simulation reaches (a LunarLander fired upwards flies above the observation space's
    height); such a state is still a test state, and the compiled operators reject its
    candidates as outside the spec. Types, lengths, capacities and finiteness stay: a
    view that breaks those is the adapter's mistake."""
    hit = _SHAPES.get(id(schema))
    if hit is None or hit[0] is not schema:
        hit = (schema, {k: _unbounded(t) for k, t in schema.variables.items()})
        _SHAPES[id(schema)] = hit
    return hit[1]


class NarrowEnvAdapter(EnvAdapter):
    """An `EnvAdapter` around a `NarrowAdapter` (``inner``). Build one through
    `as_env_adapter_class` (from a class) or `wrap` (from an instance)."""

    narrow_class: ClassVar[type[NarrowAdapter]]

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.inner: NarrowAdapter = self.narrow_class(*args, **kwargs)

    @classmethod
    def around(cls, inner: NarrowAdapter) -> NarrowEnvAdapter:
        """A wrapper of an adapter that already exists (no second construction)."""
        self = cls.__new__(cls)
        self.inner = inner
        return self

    def __getattr__(self, name: str) -> Any:
        """Anything else is the narrow adapter's (a domain's own helpers such as a witness
        search or a one-run reference): code that holds the wrapper, as tests and tools
        that build a shipped adapter by its class do, still reaches them. Only called
        when normal lookup fails, so nothing the wrapper defines is shadowed."""
        if name == "inner" or name.startswith("__"):  # not built yet (``__new__``, copy)
            raise AttributeError(name)
        return getattr(self.inner, name)

    # -- attributes the engine reads ---------------------------------------------------
    @property  # type: ignore[override]
    def observation_space(self) -> gym.Space:
        return self.inner.observation_space

    @property  # type: ignore[override]
    def action_space(self) -> gym.Space:
        return self.inner.action_space

    @property  # type: ignore[override]
    def max_steps(self) -> int:
        return self.inner.max_steps

    @max_steps.setter
    def max_steps(self, steps: int) -> None:
        """A spec's ``max_steps`` setting (and preflight, bench, the contract) shortens
        the horizon by assignment, as on any ``EnvAdapter``: it is the simulator's."""
        self.inner.max_steps = steps

    @property  # type: ignore[override]
    def gamma(self) -> float:
        return self.inner.gamma

    @gamma.setter
    def gamma(self, value: float) -> None:
        self.inner.gamma = value

    # -- the simulator -------------------------------------------------------------------
    def random_init(self, rng: np.random.Generator) -> State:
        return self.inner.random_init(rng)

    def set_state(self, state: State) -> None:
        self.inner.set_state(state)

    def set_seed(self, seed: int) -> None:
        self.inner.set_seed(seed)

    def step(self, action: Any) -> StepResult:
        return self.inner.step(action)

    def get_state(self) -> State:
        return self.inner.get_state()

    def observe(self) -> np.ndarray:
        return self.inner.observe()

    # -- what the schema derives -------------------------------------------------------
    def to_view(self, state: State) -> View:
        view = self.inner.read_view(state)
        try:  # once per state: a candidate's view is checked against what this one says
            validate_view(_shape_of(self.inner.schema), view)
        except ViewError as err:  # the adapter's own mistake, not a candidate's
            raise ValueError(
                f"{type(self.inner).__qualname__}.read_view gives a view that breaks its own "
                f"schema: {err.reason}"
            ) from None
        return copy.deepcopy(view)

    def from_view(self, state: State, view: View) -> State:
        diff = diff_views(self.inner.schema, self.inner.read_view(state), view)
        if diff.empty:
            return state
        return self.inner.apply_diff(state, diff)

    def state_vector(self, state: State) -> np.ndarray:
        return self.inner.state_vector(state)

    def helpers(self) -> dict[str, Callable[..., Any]]:
        return self.inner.helpers()

    def state_to_json(self, state: State) -> Any:
        return self.inner.state_to_json(state)

    def state_from_json(self, data: Any) -> State:
        return self.inner.state_from_json(data)

    def render(self, state: State) -> np.ndarray:
        return self.inner.render(state)

    def close(self) -> None:
        self.inner.close()


def _delegate(name: str) -> Callable[..., Any]:
    def method(self: NarrowEnvAdapter, *args: Any, **kwargs: Any) -> Any:
        return getattr(self.inner, name)(*args, **kwargs)

    method.__name__ = name
    method.__doc__ = f"The narrow adapter's ``{name}``."
    return method


def wrapper_class(narrow: type[NarrowAdapter]) -> type[NarrowEnvAdapter]:
    """The `EnvAdapter` class around ``narrow`` (one per class, with its capabilities)."""
    cached = _WRAPPERS.get(narrow)
    if cached is not None:
        return cached
    namespace: dict[str, Any] = {
        "narrow_class": narrow,
        "schema": narrow.schema,
        "__module__": narrow.__module__,
        "__doc__": f"``{narrow.__qualname__}`` as an ``EnvAdapter``.",
    }
    for name in CAPABILITIES:
        if callable(getattr(narrow, name, None)):
            namespace[name] = _delegate(name)
    cls = type(narrow.__name__, (NarrowEnvAdapter,), namespace)
    cls.__qualname__ = f"{narrow.__qualname__}[EnvAdapter]"
    _WRAPPERS[narrow] = cls
    return cls


def as_env_adapter_class(cls: Any) -> Any:
    """What the engine instantiates for the class ``cls`` a spec names: an `EnvAdapter`
    subclass as it is, a `NarrowAdapter` subclass wrapped; anything else unchanged (the
    caller reports it). A narrow class must declare its ``schema``."""
    if isinstance(cls, type) and issubclass(cls, NarrowAdapter) and not issubclass(
        cls, EnvAdapter
    ):
        if getattr(cls, "schema", None) is None:
            raise TypeError(f"{cls.__qualname__} declares no `schema` (a StateSchema)")
        return wrapper_class(cls)
    return cls


def wrap(adapter: NarrowAdapter | EnvAdapter) -> EnvAdapter:
    """An `EnvAdapter` for an adapter instance of either protocol."""
    if isinstance(adapter, EnvAdapter):
        return adapter
    return wrapper_class(type(adapter)).around(adapter)


__all__ = ["CAPABILITIES", "NarrowEnvAdapter", "as_env_adapter_class", "wrap", "wrapper_class"]
