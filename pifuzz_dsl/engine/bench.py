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
- executors: the same small campaign per spec that has an executor pool in the preset,
  with ``serial``, ``process`` (2 workers) and ``ray`` (2 actors, if Ray is installed),
  with and without start-up;
- memory: peak resident set size (``getrusage``) and the peak Python heap of a short
  traced pass (``tracemalloc``, kept apart because tracing slows everything down).

Every ratio is a speed-up named ``<fast>_over_<slow>``: seconds of the slow path divided
by seconds of the fast one (> 1: the first is faster). Slow domains (Box2D) run on a
handful of states with small ORACLE_BUDGET/phi_seeds overrides, which the JSON states:
at full budgets one plain Box2D state takes minutes.

Which specs are measured, and how much, is data: the presets in ``specs/bench.json``
name specs of that folder by file name; spec and policy are loaded by the campaign
builder (``engine.builder``), the policy being the one the spec names. Nothing here
knows a domain.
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

from pifuzz_dsl.engine.bench_box2d import bench_box2d, count_box2d_steps
from pifuzz_dsl.engine.bench_pool import bench_pool, pool_steps
from pifuzz_dsl.engine.bench_store import bench_store, store_steps
from pifuzz_dsl.engine.diversity import BruteForceIndex, NearestNeighbourIndex

BENCH_ORACLES = ("mmseedbugbasic", "mmseedbugext", "mmbug")
ROOT = Path(__file__).resolve().parents[2]
PRESETS_FILE = "specs/bench.json"


@dataclass(frozen=True)
class Domain:
    """A spec to measure: its name in the presets (the file name without ``.relax``)."""

    name: str
    spec: Path


@dataclass(frozen=True)
class BenchSizes:
    """How much to measure. The presets are calibrated on a loaded 2-core machine."""

    name: str
    pool: dict[str, int]
    """Pool states judged per spec."""
    overrides: dict[str, dict[str, int]]
    """Spec settings replaced per spec (ORACLE_BUDGET, phi_seeds)."""
    fuzzer_added: int
    """States the fuzzer adds at the spec's DIV_THRESH (the first spec)."""
    fuzzer_added_div0: int
    """States the fuzzer adds at DIV_THRESH 0 (the first spec)."""
    executor_pools: dict[str, int]
    """Pool size of the executor comparison's campaign, per spec (the spec's
    ``overrides`` apply there too)."""
    workers: int = 2
    domains: tuple[str, ...] = ()
    """The specs measured, in order; the first is also the fuzzer section's."""
    executors: tuple[str, ...] = ("serial", "process", "ray")
    box2d: dict[str, dict[str, Any]] = field(default_factory=dict)
    """The Box2D section's specs: pool, overrides, oracles, paths (``bench_box2d``)."""
    pool_growth: int = 0
    """Pool size the pool section grows to at DIV_THRESH 0 (0: no pool section)."""
    pool_rss_breakdown: bool = False
    """The pool section also measures RSS by import step in a fresh interpreter."""
    store_pool: int = 0
    """Pool size of the store section's campaign (``bench_store``; 0: no store section)."""
    store_rounds: int = 2
    """Rounds of the store section (each runs both ways)."""
    store_gaps: tuple[float, ...] = (0.0, 0.01)
    """Seconds between states when the store section feeds the store records alone."""


class BenchError(Exception):
    """The presets file is missing or malformed."""


def load_presets(path: Path | None = None) -> dict[str, BenchSizes]:
    """The presets of ``specs/bench.json`` (or ``path``), by name."""
    path = path or _locate(PRESETS_FILE)
    if path is None:
        raise BenchError(f"{PRESETS_FILE} not found (in the working folder or the checkout)")
    import json

    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        out = {}
        for name, p in data["presets"].items():
            specs = p["specs"]
            out[name] = BenchSizes(
                name=name,
                pool={k: int(v["pool"]) for k, v in specs.items()},
                overrides={k: dict(v.get("overrides", {})) for k, v in specs.items()},
                fuzzer_added=int(p["fuzzer_added"]),
                fuzzer_added_div0=int(p["fuzzer_added_div0"]),
                executor_pools={k: int(v["executor_pool"]) for k, v in specs.items()
                                if "executor_pool" in v},
                workers=int(p.get("workers", 2)),
                domains=tuple(specs),
                executors=tuple(p.get("executors", ("serial", "process", "ray"))),
                box2d={k: dict(v) for k, v in p.get("box2d", {}).items()},
                pool_growth=int(p.get("pool_growth", 0)),
                pool_rss_breakdown=bool(p.get("pool_rss_breakdown", False)),
                store_pool=int(p.get("store_pool", 0)),
                store_rounds=int(p.get("store_rounds", 2)),
                store_gaps=tuple(float(g) for g in p.get("store_gaps", (0.0, 0.01))),
            )
        return out
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as err:
        raise BenchError(f"{path}: not a presets file ({type(err).__name__}: {err})") from None


def preset(name: str) -> BenchSizes:
    presets = load_presets()
    if name not in presets:
        raise BenchError(f"no preset {name!r} in {PRESETS_FILE}; have {', '.join(presets)}")
    return presets[name]


def for_specs(sizes: BenchSizes, specs: list[Path]) -> tuple[BenchSizes, list[Domain]]:
    """``sizes`` for other specs than the preset's: each named spec is measured with the
    numbers of the preset's first spec (its overrides left out: they were calibrated for
    that spec)."""
    first = sizes.domains[0]
    names = [p.stem for p in specs]
    sized = dataclasses.replace(
        sizes,
        pool={n: sizes.pool[first] for n in names},
        overrides={n: {} for n in names},
        executor_pools={n: sizes.executor_pools[first] for n in names
                        if first in sizes.executor_pools},
        domains=tuple(names),
    )
    return sized, [Domain(n, p) for n, p in zip(names, specs, strict=True)]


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


def _inputs(domain: Domain, overrides: dict[str, int]) -> Any:
    """The spec, its adapter and the policy it names, through the campaign builder."""
    from pifuzz_dsl.engine.builder import load_spec_inputs

    return load_spec_inputs(domain.spec, settings_overrides=overrides)


def _load(domain: Domain, overrides: dict[str, int]) -> tuple[Any, Any, Any]:
    inputs = _inputs(domain, overrides)
    return inputs.compiled, inputs.adapter, inputs.policy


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
    n = max(1, context.settings.chunk)
    try:
        adapter.max_steps = 1
    except AttributeError:
        # an adapter whose horizon is read-only (a wrapped narrow adapter): full rollouts
        context.rollouts.run_many([state] * n, list(range(n)))
        return
    try:
        context.rollouts.run_many([state] * n, list(range(n)))
    finally:
        adapter.max_steps = keep


def bench_oracles(
    domain: Domain, sizes: BenchSizes, seed: int, result: BenchResult, step: Step,
    traced: bool = False,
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
    if traced:
        # The traced pass: the Python heap's peak while judging a few states batched.
        step(f"{domain.name}: tracemalloc pass")
        tracemalloc.start()
        for e in pool[:3]:
            judge_state(contexts["batched"], list(BENCH_ORACLES), e)
        raw["tracemalloc_peak_mb"] = round(tracemalloc.get_traced_memory()[1] / 2**20, 2)
        tracemalloc.stop()
    adapter.close()
    result.raw.setdefault("oracles", {})[domain.name] = raw


def bench_fuzzer(domain: Domain, sizes: BenchSizes, seed: int, result: BenchResult,
                 step: Step) -> None:
    """The first spec only (a preset puts first one whose walks are cheap, so that the
    diversity check's cost shows)."""
    compiled, adapter, policy = _load(domain, {})
    spec_div = float(compiled.settings.div_thresh)
    raw: dict[str, Any] = {"domain": domain.name, "spec_div_thresh": spec_div, "runs": {}}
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
    from pifuzz_dsl.engine.builder import make_executor
    from pifuzz_dsl.engine.campaign import Campaign, CampaignOptions, available_oracles

    overrides = sizes.overrides.get(domain.name, {})
    inputs = _inputs(domain, overrides)
    compiled, adapter, policy = inputs.compiled, inputs.adapter, inputs.policy
    pool_size = sizes.executor_pools[domain.name]
    oracles = available_oracles(adapter)
    options = CampaignOptions(oracles=oracles, master_seed=seed, pool_size=pool_size)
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
        started = time.perf_counter()
        executor = make_executor(inputs, options, name, sizes.workers)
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


def domain(name: str) -> Domain:
    """The shipped spec ``specs/NAME.relax``, found in the working folder or the checkout
    (the one-off scripts under ``bench/`` measure one spec by its name)."""
    spec = _locate(f"specs/{name}.relax")
    return Domain(name, spec if spec is not None else Path("specs") / f"{name}.relax")


domain_of_name = domain
"""``domain`` under a name ``run_bench``'s loop variable does not hide."""


def domains_of(sizes: BenchSizes) -> list[Domain]:
    """The preset's specs, found in ``specs/`` of the working folder or the checkout."""
    return [domain(name) for name in sizes.domains]


def plan(sizes: BenchSizes) -> list[str]:
    """The sections to run, in order (specs that are missing, or whose policy is, are
    left out and reported under ``skipped``)."""
    return [*sizes.domains, "fuzzer", *(["pool"] if sizes.pool_growth else []), "executors",
            *(["box2d"] if sizes.box2d else []), *(["store"] if sizes.store_pool else [])]


def count_steps(sizes: BenchSizes) -> int:
    """Progress steps, for a progress bar's total."""
    executor_domains = [d for d in sizes.domains if d in sizes.executor_pools]
    return (
        len(sizes.domains) * 2 * len(BENCH_ORACLES) + 1 + 4
        + len(executor_domains) * len(sizes.executors) + count_box2d_steps(sizes)
        + (pool_steps(sizes.pool_growth, sizes.pool_rss_breakdown) if sizes.pool_growth else 0)
        + store_steps(sizes)
    )


def run_bench(sizes: BenchSizes, seed: int = 0, step: Step | None = None,
              domains: list[Domain] | None = None) -> dict[str, Any]:
    """Run every section of ``sizes`` (on ``domains``, default the preset's specs); the
    JSON-ready result."""
    import torch

    from pifuzz_dsl.engine.builder import BuildError
    from pifuzz_dsl.engine.loading import LoadError
    from pifuzz_dsl.policies import PolicyLoadError

    torch.set_num_threads(1)
    step = step or (lambda _label: None)
    result = BenchResult()
    info = machine_info()
    started = time.perf_counter()
    domains = domains if domains is not None else domains_of(sizes)
    measured: list[Domain] = []
    for domain in domains:
        if not domain.spec.is_file():
            result.skipped[domain.name] = f"{domain.spec} not found"
            continue
        try:
            bench_oracles(domain, sizes, seed, result, step, traced=not measured)
        except (BuildError, LoadError, PolicyLoadError, OSError) as err:
            result.skipped[domain.name] = str(err)
            continue
        measured.append(domain)
    if measured:
        bench_fuzzer(measured[0], sizes, seed, result, step)
        if sizes.pool_growth:
            bench_pool(measured[0], sizes, seed, result, step)
    for domain in measured:
        if domain.name in sizes.executor_pools:
            bench_executors(domain, sizes, seed, result, step)
    box2d = [d for d in map(domain_of_name, sizes.box2d) if d.spec.is_file()]
    if box2d:
        bench_box2d(box2d, sizes, seed, result, step)
    if measured and sizes.store_pool:
        bench_store(measured, sizes, seed, result, step)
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
            .get(measured[0].name if measured else "", {})
            .get("tracemalloc_peak_mb"),
        },
        "machine": info,
        "settings": dataclasses.asdict(sizes),
        "skipped": result.skipped,
    }
