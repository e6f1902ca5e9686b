"""How the pool grows over a long fuzzer-only run (issue 18 §3): pool size, trials, the
diversity threshold in force and resident memory, sampled every few seconds.

No oracles: the Fuzzer is driven directly, so the numbers are the fuzzer's alone. Run it
in the background; it writes one JSON line per sample and a summary line at the end:

    nohup .venv/bin/python bench/bench_pool_growth.py --minutes 30 \\
        --out /tmp/pool_growth.jsonl > /tmp/pool_growth.log 2>&1 &

The summary compares the first minute with the last: states per second (wall clock,
depends on the machine's load) and states per trial (load-independent). ``--rule fixed``
runs the spec's DIV_THRESH throughout, the behaviour before the adaptive rule.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def rss_mb() -> float:
    """Resident set size now (Linux ``/proc``; 0 elsewhere)."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
    except (OSError, IndexError, ValueError):
        return 0.0
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def window(samples: list[dict[str, Any]], start: float, end: float) -> dict[str, float]:
    """States added, trials run and their ratios between the samples nearest ``start``
    and ``end`` seconds."""
    def at(t: float) -> dict[str, Any]:
        return min(samples, key=lambda s: abs(s["elapsed_s"] - t))

    a, b = at(start), at(end)
    seconds = max(1e-9, b["elapsed_s"] - a["elapsed_s"])
    added, trials = b["pool"] - a["pool"], b["trials"] - a["trials"]
    return {
        "from_s": a["elapsed_s"], "to_s": b["elapsed_s"], "added": added, "trials": trials,
        "states_per_s": round(added / seconds, 3),
        "states_per_trial": round(added / max(1, trials), 5),
        "trials_per_s": round(trials / seconds, 2),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spec", default="highway", help="a spec of specs/ by name")
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--rule", choices=("adaptive", "fixed"), default="adaptive")
    parser.add_argument("--div", type=float, default=None, help="DIV_THRESH (default: spec's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--every", type=float, default=10.0, help="seconds between samples")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)

    import torch

    from pifuzz_dsl.engine import bench
    from pifuzz_dsl.engine.builder import load_spec_inputs
    from pifuzz_dsl.engine.fuzzer import Fuzzer, FuzzSettings

    torch.set_num_threads(1)
    inputs = load_spec_inputs(bench.domain(args.spec).spec)
    s = inputs.compiled.settings
    div = float(s.div_thresh if args.div is None else args.div)
    fuzzer = Fuzzer(inputs.adapter, inputs.policy,
                    FuzzSettings(s.inc_prob, s.pol_prob, div, s.walk_length, args.rule),
                    args.seed)
    samples: list[dict[str, Any]] = []
    limit = args.minutes * 60.0
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with args.out.open("w", encoding="utf-8") as out:
        def sample(elapsed: float) -> None:
            st = fuzzer.stats
            row = {"elapsed_s": round(elapsed, 2), "trials": st.trials, "pool": len(fuzzer.pool),
                   "threshold": round(fuzzer.threshold.value, 6),
                   "shrinks": fuzzer.threshold.shrinks, "too_close": st.too_close,
                   "walk_ended": st.walk_ended, "rss_mb": round(rss_mb(), 1),
                   "load": round(os.getloadavg()[0], 2)}
            samples.append(row)
            out.write(json.dumps(row) + "\n")
            out.flush()

        started = time.perf_counter()
        sample(0.0)
        next_sample = args.every
        while True:
            elapsed = time.perf_counter() - started
            if elapsed >= next_sample:
                sample(elapsed)
                next_sample += args.every
                if elapsed >= limit:
                    break
            fuzzer.trial()
        first = window(samples, 0.0, 60.0)
        last = window(samples, limit - 60.0, limit)
        summary = {
            "summary": True, "spec": args.spec, "rule": args.rule, "div_thresh": div,
            "minutes": args.minutes, "seed": args.seed, "first_minute": first,
            "last_minute": last,
            "last_over_first_per_s": round(
                last["states_per_s"] / max(1e-9, first["states_per_s"]), 3),
            "last_over_first_per_trial": round(
                last["states_per_trial"] / max(1e-9, first["states_per_trial"]), 3),
            "final": samples[-1],
        }
        out.write(json.dumps(summary) + "\n")
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
