"""The per-oracle table: bugs, unique bugs, flagged pool states, oracle seconds per state.

With one campaign the cells are that campaign's numbers, exactly as ``summary.json``
has them. With several (repeated runs of one configuration, as in the paper's §9.2) a
cell is the mean over runs ± the sample standard deviation, so the table and Figure 3
describe the same aggregate. Guard rejections and fuzzer statistics get their own small
tables, one column per campaign, because they explain a run rather than rank oracles.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from pifuzz_dsl.reports.runs import CampaignRun, oracle_order

COLUMNS = ("oracle", "bugs", "unique bugs", "flagged pool states", "seconds per state")


@dataclass
class Stat:
    """A column's value over runs; ``values`` empty means unknown (no summary)."""

    values: list[float]

    def text(self, digits: int = 1) -> str:
        if not self.values:
            return "—"
        if len(self.values) == 1:
            v = self.values[0]
            return str(int(v)) if float(v).is_integer() and digits <= 1 else _fmt(v, digits)
        arr = np.asarray(self.values, dtype=float)
        return f"{_fmt(arr.mean(), digits)} ± {_fmt(arr.std(ddof=1), digits)}"

    @property
    def mean(self) -> float | None:
        return float(np.mean(self.values)) if self.values else None


def _fmt(value: float, digits: int) -> str:
    if digits > 1:
        return f"{value:.{digits}g}"
    return f"{value:.1f}"


@dataclass
class OracleRow:
    oracle: str
    bugs: Stat
    unique_bugs: Stat
    flagged_states: Stat
    seconds_per_state: Stat

    def cells(self) -> list[str]:
        return [
            self.oracle,
            self.bugs.text(),
            self.unique_bugs.text(),
            self.flagged_states.text(),
            self.seconds_per_state.text(digits=3),
        ]


def oracle_rows(runs: list[CampaignRun]) -> list[OracleRow]:
    """One row per oracle that any run used; a run without that oracle is left out of
    that row's statistics rather than counted as zero."""
    names = oracle_order({n for run in runs for n in run.oracles})
    rows = []
    for name in names:
        counts = [run.counts[name] for run in runs if name in run.counts]
        rows.append(
            OracleRow(
                oracle=name,
                bugs=Stat([c.bugs for c in counts]),
                unique_bugs=Stat([c.unique_bugs for c in counts]),
                flagged_states=Stat([c.flagged_states for c in counts]),
                seconds_per_state=Stat(
                    [c.seconds_per_state for c in counts if c.seconds_per_state is not None]
                ),
            )
        )
    return rows


def rejection_table(runs: list[CampaignRun]) -> tuple[list[str], list[list[str]]]:
    """Rows: rejection kind (guard, bounds, not_applicable, adapter …); one column per run.

    Unknown for a run without summary (the counts live only in the summary)."""
    kinds = sorted({k for run in runs if run.summary for k in run.summary.get("rejections", {})})
    header = ["rejection", *[run.label for run in runs]]
    rows = []
    for kind in kinds:
        cells = [kind]
        for run in runs:
            if run.summary is None:
                cells.append("—")
            else:
                cells.append(str(run.summary.get("rejections", {}).get(kind, 0)))
        rows.append(cells)
    return header, rows


def _get(data: dict[str, Any] | None, *path: str) -> Any:
    for key in path:
        if not isinstance(data, dict):
            return None
        data = data.get(key)
    return data


FUZZER_STATS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("pool size", ("pool_size",)),
    ("elapsed (s)", ("elapsed_s",)),
    ("stopped by", ("stopped_by",)),
    ("trials", ("trials",)),
    ("added to pool", ("fuzzer", "added")),
    ("too close (DIV_THRESH)", ("fuzzer", "too_close")),
    ("walks ended early", ("fuzzer", "walk_ended")),
    ("rollouts", ("rollouts",)),
    ("rollout steps", ("rollout_steps",)),
    ("rollouts per s", ("rollouts_per_s",)),
)


def fuzzer_table(runs: list[CampaignRun]) -> tuple[list[str], list[list[str]]]:
    """Fuzzer statistics per run. An unfinished run shows what its records give: the
    pool size, and the time at which its last pool state was judged."""
    header = ["statistic", *[run.label for run in runs]]
    rows = []
    for title, path in FUZZER_STATS:
        cells = [title]
        for run in runs:
            value = _get(run.summary, *path)
            if run.summary is None:
                if path == ("pool_size",):
                    value = run.pool_size
                elif path == ("elapsed_s",) and run.pool:
                    value = run.pool[-1].get("elapsed_s")
                elif path == ("stopped_by",):
                    value = "unfinished (no summary.json)"
            cells.append("—" if value is None else str(value))
        rows.append(cells)
    return header, rows


# Each oracle that flags pool states, and the perfect oracle that is its ground truth:
# a seed-bug claims "avoidable under this seed", a state bug "avoidable in probability".
GROUND_TRUTH = {
    "failureseedbug": "perfectseedbug",
    "ruleseedbug": "perfectseedbug",
    "mmseedbugbasic": "perfectseedbug",
    "mmseedbug2bug": "perfectseedbug",
    "mmbug": "perfectbug",
    "mmbugsound": "perfectbug",
}


def _flagged(run: CampaignRun, oracle: str) -> set[int]:
    return {int(b["pool_index"]) for b in run.bugs if b["oracle"] == oracle}


def ground_truth_table(runs: list[CampaignRun]) -> tuple[list[str], list[list[str]]]:
    """Precision and recall of each oracle against the perfect oracle of its kind, over
    the same pool states. Only runs that ran both oracles count; MMSeedBugExt is left out
    because its bugs are relaxed states the perfect oracles never judged.

    Columns: flagged states, confirmed ones (flagged by the perfect oracle too),
    precision (confirmed / flagged; for FailureSeedBug the share of failures that were
    avoidable), the perfect oracle's states ("truth") and recall (confirmed / truth).
    Counts are summed over runs."""
    header = ["oracle", "truth from", "flagged", "conf.", "prec.", "truth", "recall"]
    rows = []
    for oracle, truth in GROUND_TRUTH.items():
        both = [run for run in runs if oracle in run.oracles and truth in run.oracles]
        if not both:
            continue
        flagged = confirmed = true_states = 0
        for run in both:
            mine, real = _flagged(run, oracle), _flagged(run, truth)
            flagged += len(mine)
            confirmed += len(mine & real)
            true_states += len(real)
        rows.append([
            oracle,
            truth,
            str(flagged),
            str(confirmed),
            f"{confirmed / flagged:.2f}" if flagged else "—",
            str(true_states),
            f"{confirmed / true_states:.2f}" if true_states else "—",
        ])
    return header, rows
