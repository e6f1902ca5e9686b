"""`pifuzz bench`'s pool section: does the fuzzer's cost per added state stay flat as
the pool grows, and how much memory does a pool state take (issue 18 §3, §6)?

One fuzzer (the preset's first spec) grows a pool at DIV_THRESH 0, where every trial
that reaches a new diversity vector adds a state, so the pool reaches 10⁵ states in
minutes. Seconds per added state are taken in windows of ``POOL_WINDOW`` states centred
on each checkpoint (1,000, 10,000, 100,000, as far as the preset goes), in the same run,
so a loaded machine slows the windows alike. The ratio ``fuzzer.per_state_<N>_over_1k``
is seconds per state at 1,000 over seconds per state at N (the convention of every bench
ratio, N treated as the "fast" side): ≥ 0.5 means the cost at N is within 2× of 1,000's.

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

POOL_WINDOW = 2000
"""States per timing window (half before the checkpoint, half after; at most half the
checkpoint). Windows of a few seconds: shorter ones measured the machine's load (a 500-state
window at 10,000 once took twice a trial's usual time)."""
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
    """Fill ``result.raw["pool"]`` and the ``fuzzer.per_state_*_over_1k`` ratios."""
    from pifuzz_dsl.engine.bench import _fuzzer, _load

    largest = int(sizes.pool_growth)
    compiled, adapter, policy = _load(domain, {})
    fuzzer = _fuzzer(compiled, adapter, policy, seed, 0.0)
    points = checkpoints(largest)
    windows: dict[str, Any] = {}
    rss: dict[str, float] = {}
    max_trials = 50 * largest  # a domain whose vectors run out stops here
    for point in points:
        half = min(POOL_WINDOW, point // 2) // 2
        step(f"pool: DIV_THRESH 0 up to {point:,} states")
        while len(fuzzer.pool) < point - half and fuzzer.stats.trials < max_trials:
            fuzzer.trial()
        added0, trials0 = len(fuzzer.pool), fuzzer.stats.trials
        started = time.perf_counter()
        while len(fuzzer.pool) < point + half and fuzzer.stats.trials < max_trials:
            fuzzer.trial()
        elapsed = time.perf_counter() - started
        added, trials = len(fuzzer.pool) - added0, fuzzer.stats.trials - trials0
        rss[_label(point)] = round(rss_mb(), 1)
        windows[_label(point)] = {
            "pool_from": added0, "added": added, "trials": trials,
            "seconds": round(elapsed, 4),
            "s_per_added": round(elapsed / max(1, added), 7),
            "s_per_trial": round(elapsed / max(1, trials), 7),
        }
    first = windows[_label(points[0])]
    for point in points[1:]:
        w = windows[_label(point)]
        result.ratios[f"fuzzer.per_state_{_label(point)}_over_1k"] = round(
            first["s_per_added"] / max(w["s_per_added"], 1e-9), 4)
        # The fuzzer's own cost (walk, vector, index) per trial: an added state's cost also
        # depends on how many trials find a new vector, which falls as a domain's finite
        # vector space fills (Highway at DIV_THRESH 0: 1 in 2 trials at 1,000, 1 in 4.6
        # at 100,000).
        result.ratios[f"fuzzer.per_trial_{_label(point)}_over_1k"] = round(
            first["s_per_trial"] / max(w["s_per_trial"], 1e-9), 4)
    pool_now = len(fuzzer.pool)
    index = fuzzer._index
    raw: dict[str, Any] = {
        "domain": domain.name,
        "div_thresh": 0.0,
        "window_states": {_label(p): min(POOL_WINDOW, p // 2) for p in points},
        "pool_size": pool_now,
        "trials": fuzzer.stats.trials,
        "windows": windows,
        "rss_mb": rss,
        "index_mb": round(index.nbytes() / 2**20, 2) if hasattr(index, "nbytes") else None,
    }
    if len(points) > 1:
        lo, hi = _label(points[0]), _label(points[-1])
        span = windows[hi]["pool_from"] + windows[hi]["added"] - windows[lo]["pool_from"] \
            - windows[lo]["added"]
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
