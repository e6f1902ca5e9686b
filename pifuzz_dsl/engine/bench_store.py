"""`pifuzz bench`'s store section: what group commit buys (issue 18 §7).

The same campaign of the preset's first spec (serial, in this process, every oracle the
adapter has, the preset's overrides) runs into a real campaign folder twice per round:
once fsyncing every record (``commit_window_s=0``, what the store did before) and once
with group commit (the default 50 ms window, bugs fsynced before they are reported).
Rounds alternate the order, so a loaded machine slows both alike; each way's fastest
round is compared. Besides the ratio the section records, for both ways, the fsync calls,
the seconds spent in them and their share of the campaign's time, and whether both
folders hold the same records.

A 50 ms window only merges records that arrive within 50 ms of each other. A Highway
state takes longer than that to judge in one process, so there the window merges little
more than the several bug records of one state; records arrive faster when many workers
judge at once. So the store is also fed the campaign's own records alone, state by state
(its bug records, then its pool record) with a pause of ``gap`` seconds between states —
the pace of a campaign whose executor hands back a judged state every ``gap`` seconds —
and the seconds spent inside the store's calls are compared both ways
(``store.records_gap<ms>.group_commit_over_fsync_each``).
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

MODES = {"fsync_each": 0.0, "group_commit": None}
"""Commit window per way (None: the store's default)."""


def _records(root: Path) -> dict[str, list[dict[str, Any]]]:
    from pifuzz_dsl.engine.store import load_campaign

    folder = load_campaign(root)
    timing = {"elapsed_s", "oracle_seconds"}
    return {key: [{k: v for k, v in r.items() if k not in timing} for r in folder[key]]
            for key in ("pool", "bugs", "errors")}


def store_steps(sizes: Any) -> int:
    """Progress steps of the section: a campaign per way and round, one per gap."""
    if not sizes.store_pool:
        return 0
    return 2 * max(1, sizes.store_rounds) + len(sizes.store_gaps)


def _replay(records: dict[str, list[dict[str, Any]]], root: Path, window: float,
            gap: float) -> dict[str, Any]:
    """Feed ``records`` (a folder's pool, bugs, errors) to a new store at ``root``, one
    state every ``gap`` seconds; the seconds spent inside the store's calls."""
    from pifuzz_dsl.engine.store import CampaignStore

    meta = {"master_seed": 0, "oracles": ["mmbug"], "policy": {"source": "bench"},
            "spec": {"domain": "bench"}}
    by_state: dict[int, tuple[list[dict[str, Any]], list[dict[str, Any]]]] = {}
    for bug in records["bugs"]:
        by_state.setdefault(bug["pool_index"], ([], []))[0].append(bug)
    for error in records["errors"]:
        if error.get("pool_index") is not None:
            by_state.setdefault(error["pool_index"], ([], []))[1].append(error)
    store = CampaignStore.create(root, meta, {}, commit_window_s=window)
    inside = 0.0
    for record in records["pool"]:
        bugs, errors = by_state.get(record["index"], ([], []))
        if gap:
            time.sleep(gap)
        started = time.perf_counter()
        for bug in bugs:
            store.add_bug(bug)
        for error in errors:
            store.add_error(error)
        store.add_pool_state(record)
        inside += time.perf_counter() - started
    started = time.perf_counter()
    store.close()
    inside += time.perf_counter() - started
    return {"store_seconds": round(inside, 5), "fsyncs": store.fsyncs,
            "fsync_seconds": round(store.fsync_seconds, 5)}


def bench_store(domains: list[Any], sizes: Any, seed: int, result: Any, step: Any) -> None:
    """Fill ``result.raw["store"]`` and the ratio ``store.group_commit_over_fsync_each``
    (campaign seconds with an fsync per record / with group commit) on ``domains[0]``."""
    from pifuzz_dsl.engine.bench import _inputs, _ratio
    from pifuzz_dsl.engine.campaign import Campaign, CampaignOptions, available_oracles
    from pifuzz_dsl.engine.store import DEFAULT_COMMIT_WINDOW_S, CampaignStore

    if not domains:
        return
    domain = domains[0]
    pool_size, rounds = sizes.store_pool, max(1, sizes.store_rounds)
    if pool_size <= 0:
        return
    overrides = sizes.overrides.get(domain.name, {})
    inputs = _inputs(domain, overrides)
    oracles = available_oracles(inputs.adapter)
    inputs.adapter.close()
    options = CampaignOptions(oracles=oracles, master_seed=seed, pool_size=pool_size)
    meta = {"master_seed": seed, "oracles": list(oracles), "policy": {"source": "bench"},
            "spec": {"domain": domain.name}}
    scratch = Path(tempfile.mkdtemp(prefix="pifuzz-bench-store-"))
    runs: dict[str, list[dict[str, Any]]] = {mode: [] for mode in MODES}
    folders: dict[str, Path] = {}
    try:
        for number in range(rounds):
            order = list(MODES) if number % 2 == 0 else list(reversed(MODES))
            for mode in order:
                step(f"store: {domain.name}, {mode}, round {number + 1}")
                root = scratch / f"{mode}-{number}"
                window = MODES[mode]
                # a fresh adapter each time: no run profits from another's caches
                inputs = _inputs(domain, overrides)
                store = CampaignStore.create(
                    root, meta, inputs.loaded.ir,
                    commit_window_s=DEFAULT_COMMIT_WINDOW_S if window is None else window)
                started = time.perf_counter()
                try:
                    summary = Campaign(inputs.compiled, inputs.adapter, inputs.policy,
                                       options, store).run()
                finally:
                    store.close()
                    inputs.adapter.close()
                seconds = time.perf_counter() - started
                runs[mode].append({
                    "seconds": round(seconds, 4),
                    "fsyncs": store.fsyncs,
                    "fsync_seconds": round(store.fsync_seconds, 4),
                    "fsync_share": round(store.fsync_seconds / max(seconds, 1e-9), 4),
                    "pool_states": summary["pool_size"],
                })
                folders[mode] = root
        same = _records(folders["fsync_each"]) == _records(folders["group_commit"])
        recorded = _records(folders["group_commit"])
        replays: dict[str, Any] = {}
        for gap in sizes.store_gaps:
            key = f"gap{gap * 1000:g}ms"
            step(f"store: records alone, one state every {gap * 1000:g} ms")
            replays[key] = {}
            for number in range(rounds):
                for mode in (list(MODES) if number % 2 == 0 else list(reversed(MODES))):
                    window = MODES[mode]
                    got = _replay(recorded, scratch / f"replay-{key}-{mode}-{number}",
                                  DEFAULT_COMMIT_WINDOW_S if window is None else window, gap)
                    best_so_far = replays[key].get(mode)
                    if best_so_far is None or got["store_seconds"] < best_so_far["store_seconds"]:
                        replays[key][mode] = got
            result.ratios[f"store.records_{key}.group_commit_over_fsync_each"] = _ratio(
                replays[key]["fsync_each"]["store_seconds"],
                replays[key]["group_commit"]["store_seconds"])
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    best = {mode: min(r["seconds"] for r in rs) for mode, rs in runs.items()}
    raw: dict[str, Any] = {
        "domain": domain.name,
        "pool_size": pool_size,
        "rounds": rounds,
        "oracles": oracles,
        "overrides": overrides,
        "commit_window_s": DEFAULT_COMMIT_WINDOW_S,
        "same_records": same,
        "runs": runs,
        "best_seconds": best,
        "records_alone": replays,
        "records_alone_counts": {k: len(v) for k, v in recorded.items()},
    }
    for mode, rs in runs.items():
        fastest = min(rs, key=lambda r: r["seconds"])
        raw[f"{mode}_fsync_share"] = fastest["fsync_share"]
        raw[f"{mode}_fsyncs"] = fastest["fsyncs"]
    result.raw["store"] = raw
    result.ratios["store.group_commit_over_fsync_each"] = _ratio(
        best["fsync_each"], best["group_commit"])
