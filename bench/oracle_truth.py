"""Measure MMBug and MMBugSound against ground truth on a finished Highway campaign.

    .venv/bin/python bench/oracle_truth.py /tmp/sound1 [/tmp/sound1w ...] [--seeds 1000]

Two truths, over the same pool states:

* ``perfectbug`` — the campaign's own PerfectBug records: the policy fails on more of the
  30 ``phi_seeds`` than the per-seed optimum. MMBug and MMBugSound pick their witness on
  those same seeds, so against this truth they are right by construction (see
  docs/oracles.md); the measurement checks it.
* ``independent`` — for every pool state, P_φ(π, s) estimated on ``--seeds`` fresh seeds
  (keyed ``("truth", index)``, disjoint from the campaign's) against the exact optimum
  P*_φ(s) of ``HighwayAdapter.min_failure_probability``: a bug when the estimate exceeds
  P*_φ(s) and a one-sided binomial test at 0.01 agrees (the gray zone is counted apart).

Prints, per campaign and summed: flagged states, false-discovery share (flagged but not
in the truth) and recall (share of the truth flagged) for each oracle.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from scipy.stats import binomtest  # noqa: E402

from pifuzz_dsl.engine.loading import open_campaign  # noqa: E402
from pifuzz_dsl.engine.rollout import Rollouts, run_failed  # noqa: E402
from pifuzz_dsl.engine.seeds import derive_seeds  # noqa: E402
from pifuzz_dsl.engine.store import read_jsonl  # noqa: E402

ORACLES = ("mmbug", "mmbugsound")


def independent_truth(
    root: Path, n_seeds: int, only: set[int] | None = None
) -> tuple[set[int], set[int]]:
    """(clear bugs, gray-zone states) over the campaign's pool (or its states ``only``)."""
    opened = open_campaign(root)
    adapter, compiled = opened.adapter, opened.compiled
    if compiled.settings.max_steps:
        adapter.max_steps = int(compiled.settings.max_steps)
    rollouts = Rollouts(adapter, opened.policy.act)
    truncation = compiled.settings.truncation
    clear: set[int] = set()
    gray: set[int] = set()
    for rec in read_jsonl(root / "pool.jsonl"):
        index = int(rec["index"])
        if only is not None and index not in only:
            continue
        state = adapter.state_from_json(rec["state"])
        seeds = derive_seeds(7919, n_seeds, "truth", index)
        probe = seeds[:100]  # a policy that never fails on 100 seeds is not tested further
        fails = sum(run_failed(r, truncation) for r in rollouts.run_many([state] * 100, probe))
        if fails == 0:
            continue
        rest = seeds[100:]
        fails += sum(run_failed(r, truncation)
                     for r in rollouts.run_many([state] * len(rest), rest))
        p_star = adapter.min_failure_probability(state)
        if fails / n_seeds <= p_star + 1e-12:
            continue
        p = binomtest(fails, n_seeds, min(max(p_star, 0.0), 1.0), alternative="greater").pvalue
        (clear if p <= 0.01 else gray).add(index)
    return clear, gray


def flagged(bugs: list[dict[str, Any]], oracle: str) -> set[int]:
    return {int(b["pool_index"]) for b in bugs if b["oracle"] == oracle}


def rates(mine: set[int], truth: set[int]) -> dict[str, Any]:
    return {
        "flagged": len(mine),
        "false": len(mine - truth),
        "fd_share": round(len(mine - truth) / len(mine), 3) if mine else None,
        "truth": len(truth),
        "recall": round(len(mine & truth) / len(truth), 3) if truth else None,
    }


def main(argv: list[str]) -> int:
    n_seeds = 1000
    if "--seeds" in argv:
        i = argv.index("--seeds")
        n_seeds = int(argv[i + 1])
        argv = argv[:i] + argv[i + 2 :]
    out: dict[str, Any] = {}
    for arg in argv:
        root = Path(arg)
        bugs = read_jsonl(root / "bugs.jsonl")
        perfect = flagged(bugs, "perfectbug")
        clear, gray = independent_truth(root, n_seeds)
        row: dict[str, Any] = {"pool": len(read_jsonl(root / "pool.jsonl")),
                               "independent_gray": len(gray)}
        for oracle in ORACLES:
            mine = flagged(bugs, oracle)
            row[oracle] = {"vs_perfectbug": rates(mine, perfect),
                           "vs_independent": rates(mine, clear),
                           "in_gray": len(mine & gray)}
        row["perfectbug_vs_independent"] = rates(perfect, clear)
        out[str(root)] = row
        print(json.dumps({str(root): row}, indent=1), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
