"""What the runtime's concrete checks cost: MMSeedBugBasic with and without them.

Every application of a compiled operation checks that its input state fits the spec's
declared state, that the candidate does too, and that the candidate lies on the
operation's side of the concrete ``harder when`` order (``compiler/runtime.py``,
``Operator.apply(check=True)``). This judges the same pool states both ways, alternating
(on, off, off, on) in one process so drift in the machine's load falls on both alike, and
checks that the verdicts and rollout counts are identical (on the shipped, sound specs the
checks never reject, so they change nothing but time).

Run: ``.venv/bin/python bench/bench_runtime_checks.py [--domains highway,lunar_lander]
[--states N] [--out F.json]``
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


def judge_all(compiled: Any, adapter: Any, policy: Any, pool: list[Any], checks: bool) -> dict:
    facts = {id(op): op.facts for op in compiled.operators}
    saved = dict(facts)
    for op in compiled.operators:
        op.facts = saved[id(op)] if checks else None
    context = build_oracle_context(
        compiled, adapter, policy, CampaignOptions(oracles=[ORACLE], master_seed=0)
    )
    started = time.perf_counter()
    verdicts = [judge_state(context, [ORACLE], entry).verdicts[ORACLE] for entry in pool]
    seconds = time.perf_counter() - started
    for op in compiled.operators:
        op.facts = saved[id(op)]
    return {"seconds": seconds, "verdicts": verdicts,
            "rollouts": context.rollouts.stats.rollouts}


def measure(name: str, states: int, seed: int) -> dict[str, Any]:
    domain = bench.domain(name)
    compiled, adapter, policy = bench._load(domain, {})
    fuzzer = bench._fuzzer(compiled, adapter, policy, seed)
    bench._grow(fuzzer, states, 200 * states)
    pool = fuzzer.pool
    passes = [(on, judge_all(compiled, adapter, policy, pool, on))
              for on in (True, False, False, True)]
    adapter.close()
    with_checks = sum(p["seconds"] for on, p in passes if on) / 2 / len(pool)
    without = sum(p["seconds"] for on, p in passes if not on) / 2 / len(pool)
    return {
        "domain": name,
        "oracle": ORACLE,
        "pool_states": len(pool),
        "checked_s_per_state": round(with_checks, 5),
        "unchecked_s_per_state": round(without, 5),
        "ratios": {"checked_over_unchecked": round(with_checks / without, 3)},
        "verdicts_agree": all(p["verdicts"] == passes[0][1]["verdicts"] for _, p in passes),
        "same_rollouts": all(p["rollouts"] == passes[0][1]["rollouts"] for _, p in passes),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--domains", default="highway,lunar_lander",
                        help="comma-separated bench domains")
    parser.add_argument("--states", type=int, default=20, help="pool states per domain")
    parser.add_argument("--seed", type=int, default=0, help="the fuzzer's seed")
    parser.add_argument("--out", type=Path, help="write the measurements as JSON")
    args = parser.parse_args(argv)
    import torch

    torch.set_num_threads(1)  # as `pifuzz fuzz` and `pifuzz bench` run the policy
    results = [measure(name, args.states, args.seed) for name in args.domains.split(",")]
    ok = True
    for r in results:
        ok = ok and r["verdicts_agree"] and r["same_rollouts"]
        print(f"{r['domain']} {ORACLE}, {r['pool_states']} states: checked "
              f"{r['checked_s_per_state']:.4f} s/state, unchecked "
              f"{r['unchecked_s_per_state']:.4f} s/state, checked_over_unchecked "
              f"{r['ratios']['checked_over_unchecked']:.3f}; verdicts agree: "
              f"{r['verdicts_agree']}; same rollouts: {r['same_rollouts']}")
    if args.out:
        args.out.write_text(json.dumps({"results": results, "machine": bench.machine_info()},
                                       indent=2) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
