"""`pifuzz bench`'s Box2D section: what one pool state costs each oracle alone, and what
the Box2D optimisations buy, measured side by side on the same states.

For each spec the preset names under ``box2d`` (LunarLander, BipedalWalker: the replay
adapters), a pool is grown with the fuzzer, then every state is judged by each named
oracle alone (a fresh ``StateEvaluation`` per state and path, so no path profits from
another's runs) on up to four paths, one right after the other per state, the order
alternating from state to state so that a loaded machine slows each path alike:

- ``new``: everything on (the campaign's path);
- ``all_runs``: ``OracleSettings.early_stop`` off, every run of every candidate examined;
- ``full_replay``: replayed prefixes stepped with gymnasium's full ``step`` (observation,
  reward, lidar) instead of the physics alone (``quiet_replay`` off);
- ``plain``: one rollout at a time (``--plain``), everything else on.

Raw seconds per state go to ``raw["box2d"]``, with rollouts and whether each path gave the
same verdicts and findings as ``new``; the ratios are ``box2d.<spec>.<oracle>.
new_over_<path>`` (seconds of the other path over the new one's) and
``box2d.<spec>.<oracle>.batched_over_plain``. The sizes (pool, overrides, paths) are the
preset's ``box2d`` entry; the full preset keeps the spec's own budgets.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import time
from collections.abc import Iterator
from typing import Any

PATHS = ("new", "all_runs", "full_replay", "plain")


@contextlib.contextmanager
def _quiet_replay(adapter: Any, on: bool) -> Iterator[None]:
    """Switch the replay base's physics-only prefix steps for the adapter's class (its
    batch workers are built from the class, so an instance attribute would not reach
    them); restored afterwards."""
    cls = type(getattr(adapter, "inner", adapter))
    had = "quiet_replay" in cls.__dict__
    old = cls.__dict__.get("quiet_replay")
    cls.quiet_replay = on
    try:
        yield
    finally:
        if had:
            cls.quiet_replay = old
        else:
            del cls.quiet_replay


def _findings_key(adapter: Any, judged: Any) -> str:
    return json.dumps(
        [[f.oracle, f.seed, f.evidence, adapter.state_to_json(f.bug_state)]
         for f in judged.findings],
        sort_keys=True, default=str,
    )


def bench_box2d(domains: list[Any], sizes: Any, seed: int, result: Any, step: Any) -> None:
    """Fill ``result.raw["box2d"]`` and the ``box2d.*`` ratios (see the module doc)."""
    from pifuzz_dsl.engine import bench
    from pifuzz_dsl.engine.campaign import CampaignOptions, build_oracle_context
    from pifuzz_dsl.engine.executors import judge_state

    plan = getattr(sizes, "box2d", {}) or {}
    out: dict[str, Any] = {}
    for domain in domains:
        spec_plan = plan.get(domain.name)
        if not spec_plan:
            continue
        overrides = dict(spec_plan.get("overrides", {}))
        oracles = list(spec_plan.get("oracles", ("mmseedbugbasic",)))
        paths = [p for p in spec_plan.get("paths", PATHS) if p in PATHS]
        if "new" not in paths:
            paths.insert(0, "new")
        compiled, adapter, policy = bench._load(domain, overrides)
        fuzzer = bench._fuzzer(compiled, adapter, policy, seed)
        n = int(spec_plan.get("pool", 2))
        bench._grow(fuzzer, n, 200 * n)
        pool = fuzzer.pool[:n]
        raw: dict[str, Any] = {"pool_states": len(pool), "overrides": overrides,
                               "settings": compiled.settings.model_dump(), "oracles": {}}
        for oracle in oracles:
            contexts = {}
            for path in paths:
                ctx = build_oracle_context(
                    compiled, adapter, policy,
                    CampaignOptions(oracles=[oracle], master_seed=seed, batched=path != "plain"),
                )
                if path == "all_runs":
                    ctx.settings = dataclasses.replace(ctx.settings, early_stop=False)
                contexts[path] = ctx
            bench._warm_up(contexts["new"], pool[0].state)
            seconds = dict.fromkeys(paths, 0.0)
            rollouts = dict.fromkeys(paths, 0)
            same = dict.fromkeys(paths, True)
            flagged = 0
            for i, entry in enumerate(pool):
                order = paths if i % 2 == 0 else list(reversed(paths))
                keys: dict[str, tuple[bool, str]] = {}
                for path in order:
                    step(f"box2d: {domain.name} {oracle}, state {i + 1}/{len(pool)}, {path}")
                    ctx = contexts[path]
                    before = ctx.rollouts.stats.rollouts
                    with _quiet_replay(adapter, path != "full_replay"):
                        started = time.perf_counter()
                        judged = judge_state(ctx, [oracle], entry)
                        seconds[path] += time.perf_counter() - started
                    rollouts[path] += ctx.rollouts.stats.rollouts - before
                    keys[path] = (judged.verdicts[oracle], _findings_key(adapter, judged))
                flagged += keys["new"][0]
                for path in paths:
                    same[path] &= keys[path] == keys["new"]
            entry_raw: dict[str, Any] = {"flagged": flagged}
            for path in paths:
                entry_raw[path] = {
                    "s_per_state": round(seconds[path] / max(1, len(pool)), 4),
                    "rollouts": rollouts[path],
                    "same_findings_as_new": same[path],
                }
                if path != "new":
                    name = ("batched_over_plain" if path == "plain" else f"new_over_{path}")
                    result.ratios[f"box2d.{domain.name}.{oracle}.{name}"] = bench._ratio(
                        seconds[path], seconds["new"]
                    )
            raw["oracles"][oracle] = entry_raw
        adapter.close()
        out[domain.name] = raw
    if out:
        result.raw["box2d"] = out


def count_box2d_steps(sizes: Any) -> int:
    """Progress steps of the section (one per state, oracle and path)."""
    plan = getattr(sizes, "box2d", {}) or {}
    return sum(
        int(p.get("pool", 2)) * len(p.get("oracles", ("mmseedbugbasic",)))
        * len({*p.get("paths", PATHS), "new"} & set(PATHS))
        for p in plan.values()
    )


__all__ = ["PATHS", "bench_box2d", "count_box2d_steps"]
