"""How stochastic is a Highway campaign's pool? The share of pool states with mixed outcomes.

    .venv/bin/pifuzz fuzz specs/highway.relax --oracle failureseedbug --pool-size 600 \
        --seed 1 --out /tmp/mixed_v1
    .venv/bin/python bench/bench_mixed_outcomes.py /tmp/mixed_v1 [/tmp/mixed_v0 ...] \
        [--seeds 30] [--json out.json]

For every pool state of each campaign folder, the state is run under the ``--seeds`` seeds
MMBug and PerfectBug use (``derive_seeds(master, n, "phi", index)``), with two policies:
the campaign's own (the shipped DQN) and ``planted``, a hand-written policy with one
planted bug (below). A state has *mixed outcomes* when it fails under some seeds and not
under others — only then can P_φ(π, s) lie strictly between 0 and 1, and only then can
MMBug and PerfectBug say more than their per-seed counterparts (issue 15 §1: on
``pifuzz/Highway-v0`` 0 of 600 pool states with a planted-bug policy and 2 of 600 with the
shipped DQN were mixed).

Why the same pool for both policies: the pool is a set of states; judging a second policy
on them asks how random the traffic from those states is, which is the question here.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from envs.highway.observation import LANE_OFFSET, SPEED_OFFSET, WINDOW  # noqa: E402
from pifuzz_dsl.engine.loading import open_campaign  # noqa: E402
from pifuzz_dsl.engine.rollout import Rollouts, run_failed  # noqa: E402
from pifuzz_dsl.engine.seeds import derive_seeds  # noqa: E402
from pifuzz_dsl.engine.store import read_jsonl  # noqa: E402

KEEP, SPEED_UP, CHANGE_RIGHT, CHANGE_LEFT, SLOW_DOWN = range(5)
EGO = 10
"""Index of the agent's own cell in a lane's observation window."""


def planted(obs: np.ndarray) -> np.ndarray:
    """A sensible rule-based driver with one planted bug.

    It keeps out of the way of a car ahead in its lane (changes lane when the other lane
    is clear around it, else slows down), leaves the fast lane when a car comes from
    behind, and otherwise speeds up. The planted bug: at top speed (4) it stops looking
    ahead, so a slow car that appears in front of a fast agent is driven into."""
    actions = np.empty(obs.shape[0], dtype=np.int64)
    for i, row in enumerate(obs):
        lane = int(np.argmax(row[LANE_OFFSET:LANE_OFFSET + 2]))
        speed = 2 + int(np.argmax(row[SPEED_OFFSET:SPEED_OFFSET + 3]))
        own = row[lane * WINDOW:(lane + 1) * WINDOW]
        other = row[(1 - lane) * WINDOW:(2 - lane) * WINDOW]
        reach = 2 * (speed + 1) + 1
        blocked = bool(own[EGO + 1:EGO + 1 + reach].any())
        other_clear = not other[EGO - 6:EGO + 4].any()
        chased = lane == 0 and bool(own[EGO - 7:EGO].any())
        if chased:
            actions[i] = CHANGE_RIGHT if other_clear else SPEED_UP
        elif blocked and speed < 4:  # the planted bug: blind ahead at top speed
            actions[i] = (CHANGE_LEFT if lane == 1 else CHANGE_RIGHT) if other_clear \
                else SLOW_DOWN
        else:
            actions[i] = SPEED_UP
    return actions


def mixed_share(root: Path, n_seeds: int, policies: dict[str, Callable[[np.ndarray], Any]]
                ) -> dict[str, Any]:
    """Per policy: pool size, states failing on every seed / some / none, mixed share."""
    opened = open_campaign(root)
    adapter, compiled = opened.adapter, opened.compiled
    if compiled.settings.max_steps:
        adapter.max_steps = int(compiled.settings.max_steps)
    master = int(json.loads((root / "campaign.json").read_text())["master_seed"])
    pool = read_jsonl(root / "pool.jsonl")
    acts = {"campaign policy": opened.policy.act, **policies}
    out: dict[str, Any] = {"campaign": str(root), "env_id": compiled.env_id,
                           "adapter_kwargs": compiled.adapter_kwargs, "pool": len(pool),
                           "seeds": n_seeds}
    for name, act in acts.items():
        rollouts = Rollouts(adapter, act)
        counts = {"all_fail": 0, "mixed": 0, "none_fail": 0}
        for rec in pool:
            state = adapter.state_from_json(rec["state"])
            seeds = derive_seeds(master, n_seeds, "phi", int(rec["index"]))
            runs = rollouts.run_many([state] * n_seeds, seeds)
            fails = sum(run_failed(r, compiled.settings.truncation) for r in runs)
            key = "none_fail" if fails == 0 else "all_fail" if fails == n_seeds else "mixed"
            counts[key] += 1
        out[name] = {**counts, "mixed_share": round(counts["mixed"] / max(1, len(pool)), 4)}
    return out


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("campaigns", nargs="+", type=Path)
    parser.add_argument("--seeds", type=int, default=30)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    results = []
    for root in args.campaigns:
        if not (root / "pool.jsonl").is_file():
            print(f"{root}: not a campaign folder (no pool.jsonl)", file=sys.stderr)
            return 2
        results.append(mixed_share(root, args.seeds, {"planted": planted}))
        print(json.dumps(results[-1]), flush=True)
    if args.json:
        args.json.write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
