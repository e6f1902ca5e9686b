"""`pifuzz bench`: what the optimisations buy, measured side by side in one run.

Every comparison runs both ways in the same process, on the same inputs, one right after
the other, so that a loaded machine (this one shares two cores with training jobs) slows
both sides alike and the *ratios* stay meaningful even when the raw seconds do not:

- oracles: a fixed pool is grown with the fuzzer first, then every state is judged by
  each oracle alone (a fresh ``StateEvaluation``, so no oracle profits from another's
  runs), once on the batched path and once one rollout at a time (``--plain``); the
  verdicts of both paths are compared too;
- fuzzer: seconds per added pool state at the spec's DIV_THRESH and at 0, with the
  KD-tree index and with the published implementation's full-pool scan;
- executors: the same small campaign per domain (Highway, and LunarLander with small
  budgets) with ``serial``, ``process`` (2 workers) and ``ray`` (2 actors, if Ray is
  installed), with and without start-up;
- memory: peak resident set size (``getrusage``) and the peak Python heap of a short
  traced pass (``tracemalloc``, kept apart because tracing slows everything down).

Every ratio is a speed-up named ``<fast>_over_<slow>``: seconds of the slow path divided
by seconds of the fast one (> 1: the first is faster). Box2D domains run on a handful of
states with small ORACLE_BUDGET/phi_seeds overrides, which the JSON states: at full
budgets one plain Box2D state takes minutes.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import resource
import time
import tracemalloc
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pifuzz_dsl.engine.diversity import BruteForceIndex, NearestNeighbourIndex

BENCH_ORACLES = ("mmseedbugbasic", "mmseedbugext", "mmbug")
ROOT = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Domain:
    name: str
    spec: str
    policy: str
    box2d: bool


DOMAINS = (
    Domain("highway", "specs/highway.relax", "policies/highway_dqn.zip", False),
    Domain("lunar_lander", "specs/lunar_lander.relax", "policies/lunar_lander_ppo.zip", True),
    Domain("bipedal_walker", "specs/bipedal_walker.relax", "policies/bipedal_walker_ppo.zip", True),
)


@dataclass(frozen=True)
class BenchSizes:
    """How much to measure. The presets are calibrated on a loaded 2-core machine."""

    name: str
    pool: dict[str, int]
    """Pool states judged per domain."""
    overrides: dict[str, dict[str, int]]
    """Spec settings replaced per domain (ORACLE_BUDGET, phi_seeds)."""
    fuzzer_added: int
    """States the fuzzer adds at the spec's DIV_THRESH (Highway)."""
    fuzzer_added_div0: int
    """States the fuzzer adds at DIV_THRESH 0 (Highway)."""
    executor_pools: dict[str, int]
    """Pool size of the executor comparison's campaign, per domain (the domain's
    ``overrides`` apply there too)."""
    workers: int = 2
    domains: tuple[str, ...] = ("highway", "lunar_lander", "bipedal_walker")
    executors: tuple[str, ...] = ("serial", "process", "ray")


QUICK = BenchSizes(
    name="quick",
    pool={"highway": 12, "lunar_lander": 3, "bipedal_walker": 2},
    overrides={
        "highway": {"oracle_budget": 100},
        "lunar_lander": {"oracle_budget": 8, "phi_seeds": 5},
        "bipedal_walker": {"oracle_budget": 2, "phi_seeds": 2},
    },
    fuzzer_added=120,
    fuzzer_added_div0=1000,
    executor_pools={"highway": 30, "lunar_lander": 6},
)
FULL = BenchSizes(
    name="full",
    pool={"highway": 40, "lunar_lander": 6, "bipedal_walker": 3},
    overrides={
        "highway": {},
        "lunar_lander": {"oracle_budget": 16, "phi_seeds": 10},
        "bipedal_walker": {"oracle_budget": 4, "phi_seeds": 4},
    },
    fuzzer_added=250,
    fuzzer_added_div0=10000,
    executor_pools={"highway": 60, "lunar_lander": 32, "bipedal_walker": 10},
)
TINY = BenchSizes(
    name="tiny",
    pool={"highway": 3},
    overrides={"highway": {"oracle_budget": 10, "phi_seeds": 3}},
    fuzzer_added=10,
    fuzzer_added_div0=50,
    executor_pools={"highway": 3},
    domains=("highway",),
    executors=("serial", "process"),
)
PRESETS = {p.name: p for p in (QUICK, FULL, TINY)}


@dataclass
class BenchResult:
    raw: dict[str, Any] = field(default_factory=dict)
    ratios: dict[str, float] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)


Step = Callable[[str], None]


def _locate(relative: str) -> Path | None:
    """Shipped specs and policies live in the source tree, not in the wheel: look in
    the working folder, then beside the package."""
    for base in (Path.cwd(), ROOT):
        if (base / relative).exists():
            return base / relative
    return None


def _load(domain: Domain, overrides: dict[str, int]) -> tuple[Any, Any, Any]:
    from pifuzz_dsl.compiler.compile import ir_hash
    from pifuzz_dsl.compiler.runtime import load_ir
    from pifuzz_dsl.engine.loading import instantiate_adapter, load_spec_or_ir
    from pifuzz_dsl.policies import load_policy

    spec, policy = _locate(domain.spec), _locate(domain.policy)
    assert spec is not None and policy is not None
    compiled = load_spec_or_ir(spec).compiled
    if overrides:
        # Through the IR, so that worker processes (which rebuild from the IR) judge
        # with the same overridden settings as this process.
        ir = {**compiled.ir, "settings": {**compiled.ir["settings"], **overrides}}
        ir["ir_hash"] = ir_hash(ir)
        compiled = load_ir(ir)
    adapter = instantiate_adapter(compiled.adapter, compiled.adapter_kwargs)
    loaded = load_policy(str(policy), adapter.observation_space, adapter.action_space)
    return compiled, adapter, loaded


def _fuzzer(compiled: Any, adapter: Any, policy: Any, seed: int, div: float | None = None) -> Any:
    from pifuzz_dsl.engine.fuzzer import Fuzzer, FuzzSettings

    s = compiled.settings
    thresh = s.div_thresh if div is None else div
    return Fuzzer(
        adapter, policy, FuzzSettings(s.inc_prob, s.pol_prob, thresh, s.walk_length), seed
    )


def _grow(fuzzer: Any, added: int, max_trials: int) -> float:
    started = time.perf_counter()
    while len(fuzzer.pool) < added and fuzzer.stats.trials < max_trials:
        fuzzer.trial()
    return time.perf_counter() - started


def _warm_up(context: Any, state: Any) -> None:
    """One batched call of short rollouts before timing: adapters that build their
    simulators lazily (Box2D's lock-step workers) pay that once, not inside a measurement."""
    adapter = context.adapter
    keep = adapter.max_steps
    adapter.max_steps = 1
    try:
        n = max(1, context.settings.chunk)
        context.rollouts.run_many([state] * n, list(range(n)))
    finally:
        adapter.max_steps = keep


def bench_oracles(
    domain: Domain, sizes: BenchSizes, seed: int, result: BenchResult, step: Step
) -> None:
    from pifuzz_dsl.engine.campaign import CampaignOptions, build_oracle_context
    from pifuzz_dsl.engine.executors import judge_state

    overrides = sizes.overrides.get(domain.name, {})
    compiled, adapter, policy = _load(domain, overrides)
    n = sizes.pool[domain.name]
    fuzzer = _fuzzer(compiled, adapter, policy, seed)
    grow_s = _grow(fuzzer, n, 200 * n)
    pool = fuzzer.pool
    contexts = {
        mode: build_oracle_context(
            compiled,
            adapter,
            policy,
            CampaignOptions(
                oracles=list(BENCH_ORACLES), master_seed=seed, batched=mode == "batched"
            ),
        )
        for mode in ("batched", "plain")
    }
    _warm_up(contexts["batched"], pool[0].state)
    raw: dict[str, Any] = {
        "pool_states": len(pool),
        "pool_seconds": round(grow_s, 4),
        "settings": compiled.settings.model_dump(),
        "overrides": overrides,
        "max_steps": adapter.max_steps,
        "oracles": {},
    }
    for oracle in BENCH_ORACLES:
        entry: dict[str, Any] = {}
        verdicts: dict[str, list[bool]] = {}
        for mode, context in contexts.items():
            step(f"{domain.name}: {oracle}, {mode}")
            before = context.rollouts.stats.rollouts
            started = time.perf_counter()
            judged = [judge_state(context, [oracle], e) for e in pool]
            elapsed = time.perf_counter() - started
            verdicts[mode] = [j.verdicts[oracle] for j in judged]
            entry[f"{mode}_s_per_state"] = round(elapsed / len(pool), 6)
            entry[f"{mode}_rollouts"] = context.rollouts.stats.rollouts - before
        entry["flagged"] = sum(verdicts["batched"])
        entry["verdicts_agree"] = verdicts["batched"] == verdicts["plain"]
        raw["oracles"][oracle] = entry
        result.ratios[f"{domain.name}.{oracle}.batched_over_plain"] = _ratio(
            entry["plain_s_per_state"], entry["batched_s_per_state"]
        )
    if domain.name == "highway":
        # The traced pass: the Python heap's peak while judging a few states batched.
        step(f"{domain.name}: tracemalloc pass")
        tracemalloc.start()
        for e in pool[:3]:
            judge_state(contexts["batched"], list(BENCH_ORACLES), e)
        raw["tracemalloc_peak_mb"] = round(tracemalloc.get_traced_memory()[1] / 2**20, 2)
        tracemalloc.stop()
    adapter.close()
    result.raw.setdefault("oracles", {})[domain.name] = raw


def bench_fuzzer(sizes: BenchSizes, seed: int, result: BenchResult, step: Step) -> None:
    """Highway only: its walks are cheap, so the diversity check's cost shows."""
    compiled, adapter, policy = _load(DOMAINS[0], {})
    spec_div = float(compiled.settings.div_thresh)
    raw: dict[str, Any] = {"domain": "highway", "spec_div_thresh": spec_div, "runs": {}}
    for div, added in ((spec_div, sizes.fuzzer_added), (0.0, sizes.fuzzer_added_div0)):
        for index_name, index_class in (
            ("kdtree", NearestNeighbourIndex),
            ("scan", BruteForceIndex),
        ):
            step(f"fuzzer: DIV_THRESH {div:g}, {index_name}")
            fuzzer = _fuzzer(compiled, adapter, policy, seed, div)
            dim = np.asarray(adapter.state_vector(adapter.random_init(np.random.default_rng(0))))
            fuzzer._index = index_class(dim.size)
            elapsed = _grow(fuzzer, added, 200 * added)
            key = f"div{div:g}.{index_name}"
            raw["runs"][key] = {
                "div_thresh": div,
                "added": len(fuzzer.pool),
                "trials": fuzzer.stats.trials,
                "too_close": fuzzer.stats.too_close,
                "seconds": round(elapsed, 4),
                "s_per_added": round(elapsed / max(1, len(fuzzer.pool)), 6),
                "pool_sha": hash(tuple(e.trial for e in fuzzer.pool)),
            }
    runs = raw["runs"]
    for div in (spec_div, 0.0):
        kd, scan = runs[f"div{div:g}.kdtree"], runs[f"div{div:g}.scan"]
        kd["same_pool_as_scan"] = kd.pop("pool_sha") == scan.pop("pool_sha")
        name = "fuzzer.kdtree_over_scan" if div == spec_div else "fuzzer.div0.kdtree_over_scan"
        result.ratios[name] = _ratio(scan["s_per_added"], kd["s_per_added"])
    result.ratios["fuzzer.div0_over_spec_thresh"] = _ratio(
        runs[f"div{spec_div:g}.kdtree"]["s_per_added"], runs["div0.kdtree"]["s_per_added"]
    )
    adapter.close()
    result.raw["fuzzer"] = raw


def bench_executors(
    domain: Domain, sizes: BenchSizes, seed: int, result: BenchResult, step: Step
) -> None:
    """One small campaign of ``domain`` per executor; the records must agree. Two times
    each: ``seconds`` from creating the executor to the last record (what a user waits
    for) and ``seconds_warm``, the campaign alone after every worker has started and
    judged a warm-up state (what a long campaign converges to). The warm-up submits one
    state per worker at once: a process pool starts its workers on demand, so a single
    warm-up state would leave the second worker's start-up inside the timed campaign."""
    from pifuzz_dsl.compiler.binding import DEFAULT_ALLOWED_PREFIXES
    from pifuzz_dsl.engine.campaign import Campaign, CampaignOptions, available_oracles
    from pifuzz_dsl.engine.executors import ProcessExecutor, RayExecutor
    from pifuzz_dsl.engine.loading import SpecContextFactory

    overrides = sizes.overrides.get(domain.name, {})
    compiled, adapter, policy = _load(domain, overrides)
    pool_size = sizes.executor_pools[domain.name]
    oracles = available_oracles(adapter)
    options = CampaignOptions(oracles=oracles, master_seed=seed, pool_size=pool_size)
    policy_path = str(_locate(domain.policy))
    raw: dict[str, Any] = {
        "pool_size": pool_size,
        "oracles": oracles,
        "overrides": overrides,
        "runs": {},
    }
    outcomes: dict[str, Any] = {}
    warm_up = _fuzzer(compiled, adapter, policy, seed + 1)
    _grow(warm_up, sizes.workers, 200 * sizes.workers)
    for name in sizes.executors:
        if name == "ray":
            try:
                import ray  # noqa: F401
            except ImportError:
                result.skipped["executor.ray"] = (
                    "ray is not installed (pip install 'pifuzz_dsl[ray]')"
                )
                continue
        step(f"executors: {domain.name}, {name}")
        factory = SpecContextFactory(
            compiled.ir, DEFAULT_ALLOWED_PREFIXES, policy_path, False, options
        )
        started = time.perf_counter()
        executor: Any = None
        if name == "process":
            executor = ProcessExecutor(factory, oracles, sizes.workers)
        elif name == "ray":
            executor = RayExecutor(factory, oracles, sizes.workers)
        try:
            if executor is not None:
                executor.warm_up(list(warm_up.pool[: sizes.workers]))
            startup = time.perf_counter() - started
            campaign = Campaign(compiled, adapter, policy, options, None, executor=executor)
            summary = campaign.run()
            elapsed = time.perf_counter() - started
        finally:
            if executor is not None:
                executor.close()
        outcomes[name] = {
            k: (v["bugs"], v["flagged_states"]) for k, v in summary["oracles"].items()
        }
        raw["runs"][name] = {
            "workers": 0 if name == "serial" else sizes.workers,
            "seconds": round(elapsed, 4),
            "startup_seconds": round(startup, 4),
            "seconds_warm": round(elapsed - startup, 4),
            "rollouts": summary["rollouts"],
        }
    runs = raw["runs"]
    for name in runs:
        runs[name]["same_bugs_as_serial"] = outcomes[name] == outcomes["serial"]
        if name != "serial":
            key = f"executor.{domain.name}.{name}{sizes.workers}_over_serial"
            result.ratios[key] = _ratio(runs["serial"]["seconds"], runs[name]["seconds"])
            result.ratios[f"{key}_warm"] = _ratio(
                runs["serial"]["seconds_warm"], runs[name]["seconds_warm"]
            )
    adapter.close()
    result.raw.setdefault("executors", {})[domain.name] = raw


def _ratio(slow: float, fast: float) -> float:
    """A speed-up; a path too fast to time (0 s) is clamped to a microsecond."""
    return round(float(slow) / max(float(fast), 1e-6), 4)


def machine_info() -> dict[str, Any]:
    import torch

    info: dict[str, Any] = {
        "cpu_count": os.cpu_count(),
        "cpus_usable": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "numpy": np.__version__,
        "load_average_start": [round(x, 2) for x in os.getloadavg()],
    }
    try:
        import ray

        info["ray"] = ray.__version__
    except ImportError:
        info["ray"] = None
    return info


def plan(sizes: BenchSizes) -> list[str]:
    """The sections to run, in order (domains whose spec or policy is missing are left
    out and reported under ``skipped``)."""
    return [d.name for d in DOMAINS if d.name in sizes.domains] + ["fuzzer", "executors"]


def count_steps(sizes: BenchSizes) -> int:
    """Progress steps, for a progress bar's total."""
    domains = [d for d in DOMAINS if d.name in sizes.domains]
    executor_domains = [d for d in domains if d.name in sizes.executor_pools]
    return (
        len(domains) * 2 * len(BENCH_ORACLES) + 1 + 4
        + len(executor_domains) * len(sizes.executors)
    )


def run_bench(sizes: BenchSizes, seed: int = 0, step: Step | None = None) -> dict[str, Any]:
    """Run every section of ``sizes``; the JSON-ready result."""
    import torch

    torch.set_num_threads(1)
    step = step or (lambda _label: None)
    result = BenchResult()
    info = machine_info()
    started = time.perf_counter()
    for domain in DOMAINS:
        if domain.name not in sizes.domains:
            continue
        if _locate(domain.spec) is None or _locate(domain.policy) is None:
            result.skipped[domain.name] = f"{domain.spec} or {domain.policy} not found"
            continue
        bench_oracles(domain, sizes, seed, result, step)
    bench_fuzzer(sizes, seed, result, step)
    for domain in DOMAINS:
        if domain.name in sizes.executor_pools and domain.name not in result.skipped:
            bench_executors(domain, sizes, seed, result, step)
    info["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    usage = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return {
        "pifuzz_bench": 1,
        "preset": sizes.name,
        "seed": seed,
        "total_seconds": round(time.perf_counter() - started, 2),
        "ratios_meaning": "speed-ups: <fast>_over_<slow> = seconds(slow) / seconds(fast); "
        "> 1 means the first path is faster",
        "ratios": dict(sorted(result.ratios.items())),
        "raw": result.raw,
        "memory": {
            "peak_rss_mb": round(usage.ru_maxrss / 1024, 1),
            "peak_rss_children_mb": round(children.ru_maxrss / 1024, 1),
            "tracemalloc_peak_mb": result.raw.get("oracles", {})
            .get("highway", {})
            .get("tracemalloc_peak_mb"),
        },
        "machine": info,
        "settings": dataclasses.asdict(sizes),
        "skipped": result.skipped,
    }
