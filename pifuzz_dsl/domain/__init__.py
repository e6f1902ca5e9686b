"""Domains as the schema describes them: view validation and diffs, a narrow adapter
protocol, the wrapper that makes it an ``EnvAdapter``, and reusable adapter bases.

* `validation` -- is a view a state the schema admits (`ViewError` names the path);
* `diff` -- what a candidate view changes (`ViewDiff`), read-only marks enforced;
* `vector` -- the default diversity vector and a fallback picture of a view;
* `protocol` -- `NarrowAdapter`, the simulator-only adapter a domain writes;
* `wrapper` -- `as_env_adapter_class` / `wrap`: a narrow adapter as an ``EnvAdapter``;
* `replay` -- `ReplayAdapter`, a base for gymnasium envs restored by replaying a recipe;
* `snapshot` -- `SnapshotAdapter`, a base for simulators whose state can be copied;
* `gym_adapter` -- `GymAdapter`, the short generic adapter for a gymnasium env.
"""

from pifuzz_dsl.domain.diff import Change, ElementChange, SetChange, ViewDiff, diff_views
from pifuzz_dsl.domain.gym_adapter import GymAdapter
from pifuzz_dsl.domain.protocol import NarrowAdapter
from pifuzz_dsl.domain.replay import Recipe, ReplayAdapter
from pifuzz_dsl.domain.snapshot import SnapshotAdapter, keyed_rng
from pifuzz_dsl.domain.validation import ViewError, format_path, validate_view
from pifuzz_dsl.domain.vector import default_state_vector, fallback_render
from pifuzz_dsl.domain.wrapper import as_env_adapter_class, wrap

__all__ = [
    "Change",
    "ElementChange",
    "GymAdapter",
    "NarrowAdapter",
    "Recipe",
    "ReplayAdapter",
    "SetChange",
    "SnapshotAdapter",
    "ViewDiff",
    "ViewError",
    "as_env_adapter_class",
    "default_state_vector",
    "diff_views",
    "fallback_render",
    "format_path",
    "keyed_rng",
    "validate_view",
    "wrap",
]
