"""`pifuzz bench`'s pool section: does the fuzzer's cost per added state stay flat as
the pool grows, and how much memory does a pool state take (issue 18 §3, §6)?

One fuzzer (the preset's first spec) grows a pool at DIV_THRESH 0, where every trial
that reaches a new diversity vector adds a state, so the pool reaches 10⁵ states in
minutes. Seconds per added state are taken at each checkpoint (1,000, 10,000, 100,000, as
far as the preset goes) by a copy of the fuzzer restored there, the copies running short
timed bursts in turn, so a loaded machine slows every pool size alike. The ratio
``fuzzer.per_state_<N>_over_1k`` is seconds per added state at 1,000 over seconds per
added state at N (the convention of every bench ratio, N treated as the "fast" side):
≥ 0.5 means the cost at N is within 2× of 1,000's. ``fuzzer.per_trial_<N>_over_1k`` is
the same per trial: the fuzzer's own cost, apart from how many walks find a new vector.

Memory: the process's resident set size at each checkpoint, bytes of RSS per added state
between the first and last checkpoint, the Python heap per state of a traced stretch
(``tracemalloc``: pool entries, states, vectors, index), and where the process's RSS
goes before the first state (imports of numpy/scipy, torch, gymnasium and Ray, the spec,
adapter and policy), measured in a fresh interpreter so earlier sections do not count.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path
from typing import Any

ROUNDS = 40
BURST = 50
"""Each pool size runs ``ROUNDS`` bursts of ``BURST`` trials, in turn with the others
(2,000 trials each; a quarter of that in a preset below 10,000 states, the tiny one).
Timing one pool size after the other measured the machine's load instead: on this shared
machine a trial at 100,000 took 1.21 ms in one run and 3.74 ms in the next, while 1,000's
took 1.27 and 1.83."""
TRACED_STATES = 2000
"""States added under ``tracemalloc`` for the heap-per-state figure."""


def rss_mb() -> float:
    """The process's resident set size now (Linux ``/proc``; 0.0 elsewhere)."""
    try:
        import os

        pages = int(Path("/proc/self/statm").read_text().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, IndexError, ValueError, AttributeError):
        return 0.0


def _label(n: int) -> str:
    return f"{n // 1000}k" if n % 1000 == 0 and n >= 1000 else str(n)


def checkpoints(largest: int) -> list[int]:
    """1,000 and every power of ten up to ``largest``, and ``largest`` itself."""
    points = [1000]
    while points[-1] * 10 <= largest:
        points.append(points[-1] * 10)
    if largest > points[-1]:
        points.append(largest)
    return points


def pool_steps(largest: int, breakdown: bool) -> int:
    """Progress steps of the section (for ``bench.count_steps``)."""
    return len(checkpoints(largest)) + 1 + int(breakdown)


_BREAKDOWN = r"""
import json, os, sys
from pathlib import Path
def rss():
    return int(Path("/proc/self/statm").read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
steps = [("python", rss())]
import numpy, scipy.spatial
steps.append(("numpy, scipy", rss()))
import torch
torch.set_num_threads(1)
steps.append(("torch", rss()))
import gymnasium
steps.append(("gymnasium", rss()))
from pifuzz_dsl.engine.builder import load_spec_inputs
steps.append(("pifuzz engine and compiler", rss()))
inputs = load_spec_inputs(Path(sys.argv[1]))
steps.append(("spec, adapter and policy", rss()))
try:
    import ray
    steps.append(("ray (import only)", rss()))
except ImportError:
    pass
print(json.dumps(steps))
"""


def rss_breakdown(spec: Path) -> dict[str, float] | None:
    """RSS added by each import step of a fresh interpreter (MB), or None off Linux."""
    if not Path("/proc/self/statm").exists():
        return None
    done = subprocess.run([sys.executable, "-c", _BREAKDOWN, str(spec)], capture_output=True,
                          text=True, timeout=600, check=False)
    if done.returncode != 0:
        return None
    steps = json.loads(done.stdout.strip().splitlines()[-1])
    out: dict[str, float] = {}
    previous = 0.0
    for name, value in steps:
        out[name] = round(value - previous, 1)
        previous = value
    out["total"] = round(previous, 1)
    return out


def bench_pool(domain: Any, sizes: Any, seed: int, result: Any, step: Any) -> None:
    """Fill ``result.raw["pool"]`` and the ``fuzzer.per_state_*_over_1k`` ratios.

    One fuzzer grows the pool to the largest checkpoint; at each checkpoint a second
    fuzzer is restored from the pool so far (``Fuzzer.restore``: the same state, sharing
    the entries). Then every restored fuzzer runs ``BURST`` trials in turn, ``ROUNDS``
    times, each burst timed: the machine's load, which changes from second to second on
    a shared machine, falls on every pool size alike."""
    from pifuzz_dsl.engine.bench import _fuzzer, _load

    largest = int(sizes.pool_growth)
    compiled, adapter, policy = _load(domain, {})
    fuzzer = _fuzzer(compiled, adapter, policy, seed, 0.0)
    points = checkpoints(largest)
    rss: dict[str, float] = {}
    at: dict[str, Any] = {}
    max_trials = 50 * largest  # a domain whose vectors run out stops here
    for point in points:
        step(f"pool: DIV_THRESH 0 up to {point:,} states")
        while len(fuzzer.pool) < point and fuzzer.stats.trials < max_trials:
            fuzzer.trial()
        rss[_label(point)] = round(rss_mb(), 1)
        twin = _fuzzer(compiled, adapter, policy, seed, 0.0)
        twin.restore(list(fuzzer.pool), fuzzer.stats.trials)
        at[_label(point)] = twin
    step("pool: timed bursts at every pool size, in turn")
    rounds = ROUNDS if largest >= 10_000 else ROUNDS // 4
    spent = dict.fromkeys(at, 0.0)
    start = {k: (len(f.pool), f.stats.trials) for k, f in at.items()}
    for _ in range(rounds):
        for label, twin in at.items():
            began = time.perf_counter()
            for _ in range(BURST):
                twin.trial()
            spent[label] += time.perf_counter() - began
    windows: dict[str, Any] = {}
    for label, twin in at.items():
        added = len(twin.pool) - start[label][0]
        trials = twin.stats.trials - start[label][1]
        windows[label] = {
            "pool_from": start[label][0], "added": added, "trials": trials,
            "seconds": round(spent[label], 4),
            "s_per_added": round(spent[label] / max(1, added), 7),
            "s_per_trial": round(spent[label] / max(1, trials), 7),
        }
    at.clear()
    first = windows[_label(points[0])]
    for point in points[1:]:
        w = windows[_label(point)]
        result.ratios[f"fuzzer.per_state_{_label(point)}_over_1k"] = round(
            first["s_per_added"] / max(w["s_per_added"], 1e-9), 4)
        # The fuzzer's own cost (walk, vector, index) per trial: an added state's cost also
        # depends on how many trials find a new vector, which falls as a domain's finite
        # vector space fills (Highway at DIV_THRESH 0: 1 in 2 trials at 1,000, about 1 in
        # 4.6 at 100,000).
        result.ratios[f"fuzzer.per_trial_{_label(point)}_over_1k"] = round(
            first["s_per_trial"] / max(w["s_per_trial"], 1e-9), 4)
    pool_now = len(fuzzer.pool)
    index = fuzzer._index
    raw: dict[str, Any] = {
        "domain": domain.name,
        "div_thresh": 0.0,
        "rounds": rounds, "burst_trials": BURST,
        "pool_size": pool_now,
        "trials": fuzzer.stats.trials,
        "windows": windows,
        "rss_mb": rss,
        "index_mb": round(index.nbytes() / 2**20, 2) if hasattr(index, "nbytes") else None,
    }
    if len(points) > 1:
        lo, hi = _label(points[0]), _label(points[-1])
        span = points[-1] - points[0]
        raw["rss_bytes_per_state"] = round((rss[hi] - rss[lo]) * 2**20 / max(1, span))
    if largest >= 100_000:
        raw["rss_mb_pool_100k"] = rss["100k"]
    step("pool: heap per state (tracemalloc)")
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    target = len(fuzzer.pool) + TRACED_STATES
    while len(fuzzer.pool) < target and fuzzer.stats.trials < max_trials + 50 * TRACED_STATES:
        fuzzer.trial()
    grown = len(fuzzer.pool) - pool_now
    raw["heap_bytes_per_state"] = round(
        (tracemalloc.get_traced_memory()[0] - before) / max(1, grown))
    tracemalloc.stop()
    if getattr(sizes, "pool_rss_breakdown", False):
        step("pool: RSS by import (fresh interpreter)")
        raw["rss_breakdown_mb"] = rss_breakdown(domain.spec)
    adapter.close()
    result.raw["pool"] = raw
