"""The duplicate filter at the end of the π-fuzz pipeline (paper Fig. 1).

Bug identity is (oracle, seed, state up to a tolerance): two reports of the same oracle
about states whose JSON forms agree after rounding every number to the tolerance grid,
under the same seed (or both seedless, for P_φ-bugs), are one bug. MMSeedBugExt, which
reports relaxed states, produces most duplicates (removing the same car twice).
"""

from __future__ import annotations

import hashlib
import json
import math
from typing import Any

DEFAULT_TOLERANCE = 1e-6


def _quantise(value: Any, tol: float) -> Any:
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            return repr(value)
        return round(value / tol)
    if isinstance(value, dict):
        return {k: _quantise(v, tol) for k, v in sorted(value.items())}
    if isinstance(value, (list, tuple)):
        return [_quantise(v, tol) for v in value]
    raise TypeError(f"state JSON holds a {type(value).__name__}")


def bug_identity(
    oracle: str, seed: int | None, state_json: Any, tol: float = DEFAULT_TOLERANCE
) -> str:
    canonical = json.dumps(
        [oracle, seed, _quantise(state_json, tol)], sort_keys=True, separators=(",", ":")
    )
    return hashlib.sha256(canonical.encode()).hexdigest()[:20]


class DuplicateFilter:
    def __init__(self, tol: float = DEFAULT_TOLERANCE) -> None:
        self.tol = tol
        self._first: dict[str, str] = {}

    def check(
        self, bug_id: str, oracle: str, seed: int | None, state_json: Any
    ) -> tuple[str, str | None]:
        """Returns (identity, id of the earlier bug it duplicates or None)."""
        identity = bug_identity(oracle, seed, state_json, self.tol)
        earlier = self._first.get(identity)
        if earlier is None:
            self._first[identity] = bug_id
        return identity, earlier
