"""Does a concrete view fit the state declared in the spec?

The compiler's proofs take the spec's declared types as facts: a bound, a list's length, a
set's capacity. A spec may narrow what the adapter declares (``cell: int in 0..50`` where
the adapter says ``0..99``), and an adapter may hand out a view that breaks its own schema.
Either way the facts would be false for that state, so the runtime checks every input view
against the declared variables before an operation runs, and every output view before a
candidate leaves it. Fields whose names start with ``_`` are the adapter's identity marks
(``_slot``, ``_id``) and are not part of the declared state.
"""

from __future__ import annotations

import math
from typing import Any


def _check(x: Any, t: dict[str, Any], path: str) -> str | None:
    kind = t["kind"]
    if kind == "bool":
        return None if isinstance(x, bool) else f"`{path}` = {x!r} is not a bool"
    if kind in ("int", "float"):
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            return f"`{path}` = {x!r} is not a number"
        if kind == "int" and not isinstance(x, int) and not float(x).is_integer():
            return f"`{path}` = {x!r} is not an integer"
        if isinstance(x, float) and not math.isfinite(x):
            return f"`{path}` = {x!r} is not finite"
        if not t["lo"] <= x <= t["hi"]:
            return f"`{path}` = {x!r} lies outside its declared range [{t['lo']}, {t['hi']}]"
        return None
    if kind == "record":
        if not isinstance(x, dict):
            return f"`{path}` is not a record"
        for name, sub in t["fields"].items():
            if name not in x:
                return f"`{path}` has no field `{name}`"
            why = _check(x[name], sub, f"{path}.{name}")
            if why:
                return why
        return None
    if not isinstance(x, list):
        return f"`{path}` is not a collection"
    if kind == "list" and len(x) != t["length"]:
        return f"`{path}` has {len(x)} elements, declared {t['length']}"
    if kind == "set" and len(x) > t["max_size"]:
        return f"`{path}` holds {len(x)} elements, declared at most {t['max_size']}"
    element = t["element"]
    for i, e in enumerate(x):
        why = _check(e, element, f"{path}[{i}]")
        if why:
            return why
    return None


def view_violation(view: dict[str, Any], variables: dict[str, dict[str, Any]]) -> str | None:
    """Why ``view`` breaks the declared ``variables`` (the IR's), or None if it fits."""
    if not isinstance(view, dict):
        return "the view is not a record"
    for name, t in variables.items():
        if name not in view:
            return f"the view has no variable `{name}`"
        why = _check(view[name], t, name)
        if why:
            return why
    return None


__all__ = ["view_violation"]
