"""Reading campaign folders for reports, finished or not.

A campaign killed before it wrote ``summary.json`` still has every pool state and bug it
found (the store appends and fsyncs each record). This module turns either kind of folder
into one ``CampaignRun`` with per-oracle counts, so the table and the figure never need to
know whether a summary existed. Without a summary the counts are derived from the
records: a bug counts only if its pool state is complete (its pool record exists; the
campaign writes that record after the state's bugs), and oracle timing is unknown.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pifuzz_dsl.engine.oracles import ORACLE_NAMES
from pifuzz_dsl.engine.records import load_folder
from pifuzz_dsl.engine.store import BUGS_FILE, CAMPAIGN_FILE, StoreError


class ReportError(Exception):
    """A folder cannot be reported on; the message names the folder and the reason."""


@dataclass
class OracleCounts:
    bugs: int
    unique_bugs: int
    flagged_states: int
    seconds_per_state: float | None


@dataclass
class CampaignRun:
    root: Path
    meta: dict[str, Any]
    pool: list[dict[str, Any]]
    bugs: list[dict[str, Any]]
    """The bugs that count: all of them, or (no summary) those on complete pool states."""
    summary: dict[str, Any] | None
    oracles: list[str]
    counts: dict[str, OracleCounts]
    pool_size: int
    bug_lines: list[int] = field(default_factory=list)
    """``bug_lines[k]`` is the line (``replay --index``) of ``bugs[k]`` in bugs.jsonl."""
    dropped_bugs: int = 0
    """Bugs on a state whose judgement a kill interrupted (only without a summary)."""
    notes: list[str] = field(default_factory=list)

    @property
    def finished(self) -> bool:
        return self.summary is not None

    @property
    def label(self) -> str:
        return str(self.root)


def oracle_order(names: set[str]) -> list[str]:
    """Canonical engine order first, unknown names (another engine version) after."""
    known = [n for n in ORACLE_NAMES if n in names]
    return known + sorted(names - set(known))


def _check_folder(path: Path) -> None:
    if not path.exists():
        raise ReportError(f"{path}: no such folder")
    if not path.is_dir():
        hint = f" (pass its folder, {path.parent})" if path.name == BUGS_FILE else ""
        raise ReportError(f"{path}: not a folder{hint}")
    if not (path / CAMPAIGN_FILE).exists():
        raise ReportError(f"{path}: not a campaign folder (no {CAMPAIGN_FILE})")


def read_run(path: str | Path) -> CampaignRun:
    """Load one campaign folder; raises ``ReportError`` with a one-line reason."""
    root = Path(path)
    _check_folder(root)
    try:
        folder = load_folder(root)
    except StoreError as err:
        raise ReportError(str(err)) from None
    except OSError as err:
        raise ReportError(f"{root}: unreadable campaign ({err})") from None
    meta = folder.meta.as_dict()
    pool, bugs = folder.pool, folder.bugs
    summary = folder.summary.as_dict() if folder.summary is not None else None
    for number, bug in enumerate(bugs, start=1):
        if not isinstance(bug.get("oracle"), str) or not _is_index(bug.get("pool_index")):
            raise ReportError(f"{root / BUGS_FILE}:{number}: not a bug record")
    if summary is not None:
        return _from_summary(root, meta, pool, bugs, summary)
    return _from_records(root, meta, pool, bugs)


def _is_index(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _from_summary(
    root: Path,
    meta: dict[str, Any],
    pool: list[dict[str, Any]],
    bugs: list[dict[str, Any]],
    summary: dict[str, Any],
) -> CampaignRun:
    table = summary["oracles"]
    oracles = oracle_order(set(table))
    counts = {
        name: OracleCounts(
            bugs=int(table[name].get("bugs", 0)),
            unique_bugs=int(table[name].get("unique_bugs", 0)),
            flagged_states=int(table[name].get("flagged_states", 0)),
            seconds_per_state=table[name].get("seconds_per_state"),
        )
        for name in oracles
    }
    pool_size = int(summary.get("pool_size", len(pool)))
    lines = list(range(len(bugs)))
    return CampaignRun(root, meta, pool, bugs, summary, oracles, counts, pool_size, lines)


def _from_records(
    root: Path, meta: dict[str, Any], pool: list[dict[str, Any]], bugs: list[dict[str, Any]]
) -> CampaignRun:
    complete = {int(p["index"]) for p in pool if "index" in p}
    lines = [n for n, b in enumerate(bugs) if int(b["pool_index"]) in complete]
    kept = [bugs[n] for n in lines]
    names: set[str] = set(meta.get("oracles") or [])
    for p in pool:
        names.update((p.get("verdicts") or {}).keys())
    names.update(b["oracle"] for b in kept)
    oracles = oracle_order(names)
    counts = {}
    for name in oracles:
        mine = [b for b in kept if b["oracle"] == name]
        counts[name] = OracleCounts(
            bugs=len(mine),
            unique_bugs=sum(bool(b.get("unique", True)) for b in mine),
            flagged_states=sum(bool((p.get("verdicts") or {}).get(name)) for p in pool),
            seconds_per_state=None,
        )
    run = CampaignRun(root, meta, pool, kept, None, oracles, counts, len(pool), lines)
    run.dropped_bugs = len(bugs) - len(kept)
    run.notes.append(
        f"{root}: no summary.json (the campaign did not finish); counts derived from "
        f"{len(pool)} pool records and {len(kept)} bug records"
    )
    if run.dropped_bugs:
        run.notes.append(
            f"{root}: {run.dropped_bugs} bug record(s) on a state whose judgement was "
            "interrupted are not counted"
        )
    return run


def cumulative_unique(bugs: list[dict[str, Any]], oracle: str, pool_size: int) -> np.ndarray:
    """``y[x]`` = unique bugs of ``oracle`` found by the time the pool held ``x`` states.

    A bug is counted at pool size ``pool_index + 1``: the state it concerns is then in
    the pool and judged. Length ``pool_size + 1`` (x = 0 … pool_size)."""
    at = [
        int(b["pool_index"]) + 1
        for b in bugs
        if b["oracle"] == oracle and b.get("unique", True) and int(b["pool_index"]) < pool_size
    ]
    hits = np.bincount(np.asarray(at, dtype=np.int64), minlength=pool_size + 1)
    return np.cumsum(hits[: pool_size + 1])
