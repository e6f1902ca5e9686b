"""Scaling curve: pool states judged per second against the number of workers (issue 18 §5).

    .venv/bin/python bench/bench_scaling.py [--pool 24] [--seed 0] [--max-workers 2] \
        [--json build/scaling.json] [--figure docs/figures/scaling.png]

Measured: the same small Highway campaign (the ``quick`` bench preset's overrides, every
oracle) with ``serial``, and with ``process`` and ``ray`` (a local Ray) for 1 ..
``--max-workers`` workers, each timed after its workers (the campaign's own process for
``serial``) have started and judged a warm-up state of another seed (``seconds_warm``
of ``pifuzz bench``'s executor section).

Simulated beyond the cores this machine has, by a model built from those runs:

* the campaign's own process (the *driver*) fuzzes one pool state after the other and
  records each judged one: ``f`` seconds per pool state, measured on the serial run as
  (campaign seconds - seconds spent judging) / states. It never runs in parallel;
* judging pool state *i* costs ``c_i`` seconds on one worker: the serial run's per-state
  judging times (the sum of its ``oracle_seconds``), resampled with replacement;
* a worker adds ``o`` seconds per state (pickling the state and the judgement, the
  executor's round trip), fitted per executor so that the model reproduces the measured
  one-worker time;
* the executors' discipline: at most ``2 x workers`` states in flight, a free worker
  takes the oldest waiting state, and judgements are collected in pool order (the driver
  waits for the oldest when the window is full).

The model assumes one free core per worker; a measured point at 2 workers on a machine
whose 2 cores are shared with other jobs falls below it, which the figure shows. The
curve flattens at ``1 / f`` states per second, where the driver is the bottleneck.
"""

from __future__ import annotations

import argparse
import heapq
import json
import os
import shutil
import sys
import tempfile
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

SIMULATED_WORKERS = (1, 2, 4, 8, 16, 32, 64)
WIDER = 8
"""The what-if window: ``WIDER x workers`` states in flight instead of 2 x."""


def simulate(f: float, costs: np.ndarray, overhead: float, workers: int,
             window: int = 2) -> float:
    """States per second of the model above over the states ``costs`` (seconds each),
    with at most ``window x workers`` states in flight (the executors': 2)."""
    free = [0.0] * workers
    heapq.heapify(free)
    in_flight: deque[float] = deque()  # finish times, in pool order
    clock = 0.0  # the driver's
    for cost in costs:
        clock += f
        if len(in_flight) >= window * workers:
            clock = max(clock, in_flight.popleft())
        while in_flight and in_flight[0] <= clock:
            in_flight.popleft()
        start = max(clock, heapq.heappop(free))
        end = start + float(cost) + overhead
        heapq.heappush(free, end)
        in_flight.append(end)
    makespan = max([clock, *in_flight])
    return len(costs) / makespan


def fit_overhead(f: float, costs: np.ndarray, measured_rate: float) -> float:
    """The per-state overhead ``o`` >= 0 for which the one-worker model gives
    ``measured_rate`` (bisection; 0 if even no overhead is slower than measured)."""
    lo, hi = 0.0, max(1.0, 10 * float(np.mean(costs)))
    if simulate(f, costs, lo, 1) <= measured_rate:
        return 0.0
    for _ in range(60):
        mid = (lo + hi) / 2
        if simulate(f, costs, mid, 1) > measured_rate:
            lo = mid
        else:
            hi = mid
    return (lo + hi) / 2


def measure(pool: int, seed: int, max_workers: int, executors: list[str],
            overrides: dict[str, Any], repeat: int = 1) -> dict[str, Any]:
    import torch

    from pifuzz_dsl.engine.bench import _fuzzer, _grow, domain
    from pifuzz_dsl.engine.builder import load_spec_inputs, make_executor
    from pifuzz_dsl.engine.campaign import (
        Campaign,
        CampaignOptions,
        available_oracles,
        build_oracle_context,
    )
    from pifuzz_dsl.engine.executors import judge_state
    from pifuzz_dsl.engine.store import POOL_FILE, CampaignStore, read_jsonl

    torch.set_num_threads(1)
    spec = domain("highway").spec
    inputs = load_spec_inputs(spec, settings_overrides=overrides)
    oracles = available_oracles(inputs.adapter)
    options = CampaignOptions(oracles=oracles, master_seed=seed, pool_size=pool)
    out: dict[str, Any] = {"pool": pool, "seed": seed, "oracles": oracles,
                           "overrides": overrides, "runs": []}
    scratch = Path(tempfile.mkdtemp(prefix="pifuzz-scaling-"))
    try:
        # serial, into a folder: its pool records hold each state's judging seconds
        meta = {"master_seed": seed, "oracles": oracles, "policy": {"source": "bench"},
                "spec": {"domain": "highway"}}
        # warm-up states (another seed's), judged by every executor's workers before
        # timing: first calls (torch, lazily built simulators) are not scaling
        warm = _fuzzer(inputs.compiled, inputs.adapter, inputs.policy, seed + 1)
        _grow(warm, max_workers, 200 * max_workers)
        serial_times: list[float] = []
        for number in range(repeat):
            # a fresh adapter each time: no run profits from another's caches
            fresh = load_spec_inputs(spec, settings_overrides=overrides)
            context = build_oracle_context(fresh.compiled, fresh.adapter, fresh.policy, options)
            judge_state(context, oracles, warm.pool[0])
            folder = scratch / f"serial{number}"
            store = CampaignStore.create(folder, meta, fresh.loaded.ir)
            started = time.perf_counter()
            try:
                Campaign(fresh.compiled, fresh.adapter, fresh.policy, options, store).run()
            finally:
                store.close()
                fresh.adapter.close()
            serial_times.append(time.perf_counter() - started)
            if serial_times[-1] == min(serial_times):
                records = read_jsonl(folder / POOL_FILE)
        seconds = min(serial_times)
        costs = [sum(r["oracle_seconds"].values()) for r in records]
        out["serial_costs"] = [round(c, 5) for c in costs]
        out["driver_s_per_state"] = max(0.0, (seconds - sum(costs)) / len(costs))
        out["runs"].append({"executor": "serial", "workers": 1, "seconds": round(seconds, 4),
                            "all_seconds": [round(t, 4) for t in serial_times],
                            "states_per_s": round(len(costs) / seconds, 4)})
        print(f"serial: {len(costs) / seconds:.3f} states/s", flush=True)
        for name in executors:
            if name == "serial":
                continue
            if name == "ray":
                try:
                    import ray  # noqa: F401
                except ImportError:
                    print("ray not installed: skipped", flush=True)
                    continue
            for workers in range(1, max_workers + 1):
                times = []
                for _ in range(repeat):  # the fastest of ``repeat`` campaigns
                    # new workers each time: none profits from another campaign's caches
                    executor = make_executor(inputs, options, name, workers)
                    try:
                        executor.warm_up(list(warm.pool[:workers]))
                        started = time.perf_counter()
                        summary = Campaign(inputs.compiled, inputs.adapter, inputs.policy,
                                           options, None, executor=executor).run()
                        times.append(time.perf_counter() - started)
                    finally:
                        executor.close()
                seconds = min(times)
                rate = summary["pool_size"] / seconds
                out["runs"].append({"executor": name, "workers": workers,
                                    "seconds": round(seconds, 4),
                                    "all_seconds": [round(t, 4) for t in times],
                                    "states_per_s": round(rate, 4)})
                print(f"{name} x{workers}: {rate:.3f} states/s", flush=True)
    finally:
        inputs.adapter.close()
        shutil.rmtree(scratch, ignore_errors=True)
    return out


def model(measured: dict[str, Any], states: int = 2000, seed: int = 0) -> dict[str, Any]:
    """The fitted overheads and the simulated curve per executor."""
    rng = np.random.default_rng(seed)
    costs = rng.choice(np.asarray(measured["serial_costs"]), size=states, replace=True)
    f = float(measured["driver_s_per_state"])
    out: dict[str, Any] = {"driver_s_per_state": f,
                           "judge_s_per_state_mean": float(np.mean(measured["serial_costs"])),
                           "driver_bound_states_per_s": (1 / f) if f > 0 else None,
                           "executors": {}}
    for name in sorted({r["executor"] for r in measured["runs"]} - {"serial"}):
        one = [r for r in measured["runs"] if r["executor"] == name and r["workers"] == 1]
        if not one:
            continue
        overhead = fit_overhead(f, np.asarray(measured["serial_costs"]), one[0]["states_per_s"])
        curve = {w: round(simulate(f, costs, overhead, w), 4) for w in SIMULATED_WORKERS}
        # what if more states were in flight: the heavy tail of judging times makes the
        # driver wait for the oldest state while other workers idle
        wider = {w: round(simulate(f, costs, overhead, w, WIDER), 4) for w in SIMULATED_WORKERS}
        out["executors"][name] = {"overhead_s_per_state": round(overhead, 5), "curve": curve,
                                  f"curve_window{WIDER}": wider}
    return out


def plot(measured: dict[str, Any], fitted: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    serial = next(r for r in measured["runs"] if r["executor"] == "serial")["states_per_s"]
    ws = np.asarray(SIMULATED_WORKERS)
    ax.plot(ws, serial * ws, ":", color="grey", label="linear (serial x workers)")
    colours = {"process": "tab:blue", "ray": "tab:orange"}
    for name, entry in fitted["executors"].items():
        curve = entry["curve"]
        ax.plot(list(curve), list(curve.values()), "-", color=colours.get(name),
                label=f"{name}, simulated (o = {entry['overhead_s_per_state'] * 1e3:.0f} ms)")
        if name == "process":
            wider = entry[f"curve_window{WIDER}"]
            ax.plot(list(wider), list(wider.values()), "-.", color=colours.get(name), lw=0.9,
                    label=f"{name}, simulated, {WIDER} x workers in flight (what if)")
        points = [r for r in measured["runs"] if r["executor"] == name]
        ax.plot([r["workers"] for r in points], [r["states_per_s"] for r in points], "o",
                color=colours.get(name), label=f"{name}, measured")
    ax.plot([1], [serial], "ks", label="serial, measured")
    if fitted.get("driver_bound_states_per_s"):
        ax.axhline(fitted["driver_bound_states_per_s"], color="black", lw=0.8, ls="--",
                   label="driver bound 1/f")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("workers")
    ax.set_ylabel("pool states judged per second")
    ax.set_title(f"Highway-v1, {measured['pool']}-state campaign, all oracles")
    ax.legend(fontsize=7)
    ax.grid(True, which="both", lw=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pool", type=int, default=24)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--executors", default="serial,process,ray")
    parser.add_argument("--oracle-budget", type=int, default=100)
    parser.add_argument("--repeat", type=int, default=1,
                        help="campaigns per executor and worker count; the fastest counts")
    parser.add_argument("--json", type=Path, default=Path("build/scaling.json"))
    parser.add_argument("--figure", type=Path, default=Path("docs/figures/scaling.png"))
    parser.add_argument("--from-json", type=Path, default=None,
                        help="re-draw from a previous run's JSON instead of measuring")
    args = parser.parse_args(argv)
    if args.from_json is not None:
        measured = json.loads(args.from_json.read_text())["measured"]
    else:
        measured = measure(args.pool, args.seed, args.max_workers,
                           args.executors.split(","), {"oracle_budget": args.oracle_budget},
                           args.repeat)
        measured["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
        measured["cpu_count"] = os.cpu_count()
    fitted = model(measured)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"measured": measured, "model": fitted}, indent=1) + "\n")
    plot(measured, fitted, args.figure)
    print(json.dumps({"runs": measured["runs"], "model": fitted}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
