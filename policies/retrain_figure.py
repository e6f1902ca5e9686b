"""Draw docs/figures/retraining*.png: bugs per 1,000 pool states before and after retraining.

Usage (from the repository root), with the JSON of `pifuzz regress` on one fresh campaign
re-judged with the original policy and with the retrained one:

    .venv/bin/python policies/retrain_figure.py --before regress_original.json \
        --after regress_retrained.json --title "Highway v1, fresh campaign (seed 7707)" \
        --out docs/figures/retraining_highway.png

Before = the campaign's unique bug records per oracle (what fuzzing the original found);
after = those still failing plus the pool states the original won and the retrained
policy loses (new failures), which count for every oracle that reports a failing run
under the pool seed (here FailureSeedBug, and PerfectSeedBug when the search shows the
new failure avoidable). Only measured counts are drawn.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

AVOIDABLE_ORACLES = ("perfectseedbug",)
"""Oracles whose bugs are the avoidable failures: a new failure counts for them only when
exhaustive search shows it avoidable."""


def per_thousand(before: dict, after: dict) -> dict[str, tuple[float, float]]:
    """Per oracle: (bugs before, bugs after) per 1,000 pool states."""
    pool = before["pool_states"]
    new = [s for s in after["states"] if s["status"] == "new_failure"]
    avoidable = sum(1 for s in new if s.get("avoidable"))
    out = {}
    for oracle, row in before["oracles"].items():
        added = avoidable if oracle in AVOIDABLE_ORACLES else len(new)
        still = after["oracles"][oracle]["still_failing"]
        out[oracle] = (1000 * row["bugs"] / pool, 1000 * (still + added) / pool)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", type=Path, required=True)
    parser.add_argument("--after", type=Path, required=True)
    parser.add_argument("--title", default="")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    before = json.loads(args.before.read_text())
    after = json.loads(args.after.read_text())
    rows = per_thousand(before, after)
    names = list(rows)
    fig, ax = plt.subplots(figsize=(6, 3.4), dpi=120)
    xs = range(len(names))
    b = [rows[n][0] for n in names]
    a = [rows[n][1] for n in names]
    ax.bar([x - 0.2 for x in xs], b, 0.4, label="original policy", color="#c0504d")
    ax.bar([x + 0.2 for x in xs], a, 0.4, label="retrained policy", color="#4f81bd")
    for x, (vb, va) in zip(xs, zip(b, a, strict=True), strict=True):
        ax.text(x - 0.2, vb, f"{vb:.1f}", ha="center", va="bottom", fontsize=8)
        ax.text(x + 0.2, va, f"{va:.1f}", ha="center", va="bottom", fontsize=8)
    ax.set_xticks(list(xs), names)
    ax.set_ylabel("bugs per 1,000 pool states")
    ax.set_title(args.title or f"{before['pool_states']} pool states", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out)
    print(json.dumps({n: [round(v, 1) for v in rows[n]] for n in names}))


if __name__ == "__main__":
    main()
