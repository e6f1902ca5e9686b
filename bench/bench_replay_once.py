"""LunarLander MMSeedBugBasic with and without rolling a checked candidate out from the
simulator its trajectory check left (``ReplayAdapter.keep_checked_simulators``).

Box2D worlds cannot be copied, so a candidate (a pool state with an edited surface) is
restored by replaying its reset and action prefix. Its trajectory check replays that
prefix once; without keeping that simulator, the rollout replays it a second time. This
times both ways on the same pool states, one after the other in one process, at the
spec's full budget, and checks that the verdicts and run counts are identical.

Run: ``.venv/bin/python bench/bench_replay_once.py [--states N] [--seed S] [--out F.json]``
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from anywhere
    sys.path.insert(0, str(ROOT))

from pifuzz_dsl.engine import bench  # noqa: E402
from pifuzz_dsl.engine.campaign import CampaignOptions, build_oracle_context  # noqa: E402
from pifuzz_dsl.engine.executors import judge_state  # noqa: E402

ORACLE = "mmseedbugbasic"


def judge_all(compiled: Any, adapter: Any, policy: Any, pool: list[Any], keep: bool) -> dict:
    """Seconds, verdicts and rollouts of one pass over ``pool`` with a fresh memo."""
    adapter.keep_checked_simulators = keep
    context = build_oracle_context(
        compiled, adapter, policy, CampaignOptions(oracles=[ORACLE], master_seed=0)
    )
    started = time.perf_counter()
    verdicts = [judge_state(context, [ORACLE], entry).verdicts[ORACLE] for entry in pool]
    return {
        "seconds": time.perf_counter() - started,
        "verdicts": verdicts,
        "rollouts": context.rollouts.stats.rollouts,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=10, help="pool states to judge")
    parser.add_argument("--seed", type=int, default=0, help="the fuzzer's seed")
    parser.add_argument("--out", type=Path, help="write the measurements as JSON")
    args = parser.parse_args(argv)
    import torch

    torch.set_num_threads(1)  # as `pifuzz fuzz` and `pifuzz bench` run the policy

    domain = bench.domain("lunar_lander")
    compiled, adapter, policy = bench._load(domain, {})
    fuzzer = bench._fuzzer(compiled, adapter, policy, args.seed)
    bench._grow(fuzzer, args.states, 200 * args.states)
    pool = fuzzer.pool
    # Alternate the two ways (on, off, off, on) so that drift in the machine's load
    # falls on both alike.
    passes = [(keep, judge_all(compiled, adapter, policy, pool, keep))
              for keep in (True, False, False, True)]
    kept = [p for keep, p in passes if keep]
    replayed = [p for keep, p in passes if not keep]
    agree = all(p["verdicts"] == passes[0][1]["verdicts"] for _, p in passes)
    same_runs = all(p["rollouts"] == passes[0][1]["rollouts"] for _, p in passes)
    kept_s = sum(p["seconds"] for p in kept) / len(kept) / len(pool)
    replayed_s = sum(p["seconds"] for p in replayed) / len(replayed) / len(pool)
    result = {
        "domain": domain.name,
        "oracle": ORACLE,
        "pool_states": len(pool),
        "settings": {"oracle_budget": compiled.settings.oracle_budget,
                     "phi_seeds": compiled.settings.phi_seeds},
        "flagged": sum(passes[0][1]["verdicts"]),
        "rollouts_per_pass": passes[0][1]["rollouts"],
        "kept_s_per_state": round(kept_s, 4),
        "replayed_s_per_state": round(replayed_s, 4),
        "ratios": {"kept_over_replayed": round(replayed_s / kept_s, 3)},
        "verdicts_agree": agree,
        "same_rollouts": same_runs,
        "machine": bench.machine_info(),
    }
    adapter.close()
    print(
        f"LunarLander {ORACLE}, {len(pool)} pool states, budget "
        f"{compiled.settings.oracle_budget}: kept simulator {kept_s:.3f} s/state, "
        f"replayed prefix {replayed_s:.3f} s/state, ratio {replayed_s / kept_s:.2f}x; "
        f"verdicts agree: {agree}; same rollouts: {same_runs}"
    )
    if args.out:
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    return 0 if agree and same_runs else 1


if __name__ == "__main__":
    raise SystemExit(main())
