"""The start states a retraining run draws from: a campaign's bug states and witnesses.

A bug record holds the state the policy failed on and the seed it failed under; a
witness-based record also holds the witness (the easier state the policy won under the
same seed). Retraining on the bug state under its seed teaches the avoidable case;
keeping the witness under the same seed in the mix keeps the policy winning where it
already did. States are kept as their JSON form and rebuilt by the adapter at each reset
(``state_from_json``), so a start is never shared mutable state between episodes.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pifuzz_dsl.engine.records import RecordError, StoreError, load_folder, parse_bug_record

StartKind = Literal["bug", "witness"]


class StartsError(Exception):
    """A campaign folder gives no usable start state (a user-facing message)."""


@dataclass(frozen=True)
class StartState:
    """One start: a state (JSON form), the seed to run it under, and where it came from."""

    state: Any
    seed: int | None
    """``None``: the record has no seed; the episode draws its own."""
    kind: StartKind
    oracle: str
    bug_id: str


def load_starts(
    root: Path,
    *,
    oracles: Sequence[str] | None = None,
    witnesses: bool = True,
) -> list[StartState]:
    """The unique bug records' states (of ``oracles``, default all), then their witnesses.

    Duplicate records (``unique: false`` or ``duplicate_of``) are left out, and so is a
    (state, seed) pair met before, so a bug found by two oracles is not trained on twice
    as often. Order is the file's: the result is a pure function of the folder."""
    root = Path(root)
    try:
        folder = load_folder(root, errors=False)
    except (RecordError, StoreError) as err:
        raise StartsError(str(err)) from None
    wanted = set(oracles) if oracles is not None else None
    bugs: list[StartState] = []
    extra: list[StartState] = []
    seen: set[tuple[str, int | None]] = set()
    path = root / "bugs.jsonl"
    for line, raw in enumerate(folder.bugs, start=1):
        try:
            rec = parse_bug_record(raw, path, line)
        except RecordError as err:
            raise StartsError(str(err)) from None
        if not rec.unique or rec.duplicate_of is not None:
            continue
        if wanted is not None and rec.oracle not in wanted:
            continue
        for kind, state, out in (("bug", rec.state, bugs),
                                 ("witness", rec.witness.state if rec.witness else None, extra)):
            if state is None or (kind == "witness" and not witnesses):
                continue
            key = (json.dumps(state, sort_keys=True), rec.seed)
            if key in seen:
                continue
            seen.add(key)
            out.append(StartState(state=state, seed=rec.seed, kind=kind,  # type: ignore[arg-type]
                                  oracle=rec.oracle, bug_id=rec.id))
    if not bugs:
        which = f" of {', '.join(sorted(wanted))}" if wanted else ""
        raise StartsError(f"{path}: holds no unique bug record{which}; nothing to retrain on")
    return bugs + extra
