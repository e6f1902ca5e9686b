"""Reproduce the paper's Figure 3 and Table 1 (`make paper`).

    .venv/bin/python bench/reproduce_paper.py --preset full --out build/paper
    .venv/bin/python bench/reproduce_paper.py --preset quick --out build/paper_quick
    .venv/bin/python bench/reproduce_paper.py --executor ray --address HOST:PORT ...

The paper averages repeated runs, so every number here is a mean (± sample standard
deviation) over campaigns that differ only in their master seed. Per domain of the preset
(bench/paper.json):

* **Figure 3**: one campaign per seed with the listed oracles, on the spec's own fuzzer
  configuration, stopped at the preset's pool size or time limit; the panel shows
  cumulative unique bugs per oracle against pool size (mean line, ±1 std band), and the
  table the counts at the end of testing beside the paper's numbers where its text gives
  them. MMSeedBug2Bug over MMSeedBugBasic is the share of seed-bugs that are bugs.
* **Table 1**: unique MMSeedBugBasic bugs and the L2 distances among bug states (min, max,
  mean over pairs of the runs' bug states, in the adapter's diversity vector) for
  POL_PROB ∈ {0.2, 0} × DIV_THRESH ∈ {the spec's, 0}. The spec's own configuration is read
  off the Figure 3 campaigns; the other three are campaigns of their own
  (`pifuzz fuzz --set ...`, MMSeedBugBasic alone).
* **Unavoidable failures** (where the preset asks): `pifuzz search` over FailureSeedBug's
  records of the Figure 3 campaigns: avoidable, proven unavoidable, undecided.

Campaigns are ordinary `pifuzz fuzz` folders under ``--out``; a finished one is reused
when the script runs again with the same preset, and one that was stopped is resumed
(``--resume``), so a killed reproduction loses nothing it had found. It writes
``reproduction.json``, ``reproduction.md`` and the figures into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from scipy.spatial.distance import pdist

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pifuzz_dsl.reports.figure import _colour, curves, plot_bugs_vs_pool  # noqa: E402
from pifuzz_dsl.reports.runs import CampaignRun, ReportError, read_run  # noqa: E402

PRESETS = ROOT / "bench" / "paper.json"
CONFIGS = {
    "div_pol0.2": {},
    "div_pol0": {"pol_prob": 0.0},
    "div0_pol0.2": {"div_thresh": 0.0},
    "div0_pol0": {"pol_prob": 0.0, "div_thresh": 0.0},
}
CONFIG_TITLES = {
    "div_pol0.2": "DIV_THRESH>0, POL_PROB=0.2",
    "div_pol0": "DIV_THRESH>0, POL_PROB=0",
    "div0_pol0.2": "DIV_THRESH=0, POL_PROB=0.2",
    "div0_pol0": "DIV_THRESH=0, POL_PROB=0",
}


@dataclass
class Job:
    """One campaign: what it is for, how it runs, where it lives."""

    domain: str
    kind: str  # "figure3" or a Table 1 configuration name
    seed: int
    spec: str
    oracles: list[str]
    pool_size: int
    time_limit_s: float
    overrides: dict[str, float] = field(default_factory=dict)

    @property
    def folder_name(self) -> str:
        return f"{self.kind}_seed{self.seed}"

    def describe(self) -> dict[str, Any]:
        return {"spec": self.spec, "oracles": self.oracles, "pool_size": self.pool_size,
                "time_limit_s": self.time_limit_s, "overrides": self.overrides,
                "seed": self.seed}


def load_preset(name: str, path: Path = PRESETS) -> tuple[dict[str, Any], dict[str, Any]]:
    data = json.loads(path.read_text(encoding="utf-8"))
    if name not in data["presets"]:
        raise SystemExit(f"no preset {name!r} in {path}; have {', '.join(data['presets'])}")
    return data["presets"][name], data["paper"]


def plan_jobs(preset: dict[str, Any], domains: list[str] | None) -> list[Job]:
    jobs = []
    for domain, cfg in preset["domains"].items():
        if domains and domain not in domains:
            continue
        for seed in preset["seeds"]:
            jobs.append(Job(domain, "figure3", seed, cfg["spec"], list(cfg["oracles"]),
                            int(cfg["pool_size"]), float(cfg["time_limit_s"])))
        t1 = cfg.get("table1")
        if t1 is None:
            continue
        for kind, overrides in CONFIGS.items():
            if not overrides:
                continue  # the spec's own configuration: the Figure 3 campaigns
            for seed in preset["seeds"]:
                jobs.append(Job(domain, kind, seed, cfg["spec"], ["mmseedbugbasic"],
                                int(t1["pool_size"]), float(t1["time_limit_s"]),
                                dict(overrides)))
    return jobs


def _pifuzz(*args: str) -> list[str]:
    return [sys.executable, "-m", "pifuzz_dsl.cli.main", *args]


def executor_args(args: argparse.Namespace, workers: int) -> list[str]:
    if args.executor == "serial" or (args.executor is None and workers == 0):
        return []
    out = ["--executor", args.executor or "process", "--workers", str(max(1, workers))]
    if args.address:
        out += ["--address", args.address]
    return out


def beside(folder: Path, ending: str) -> Path:
    """A file next to a campaign folder (not ``with_suffix``: ``div0_pol0.2_seed1`` has a
    dot in its name)."""
    return folder.parent / (folder.name + ending)


def run_job(job: Job, out: Path, extra: list[str], log: Any) -> Path:
    """Run (or reuse, or resume) one campaign; returns its folder."""
    folder = out / job.domain / job.folder_name
    sidecar = beside(folder, ".job.json")
    wanted = job.describe()
    if folder.exists():
        recorded = json.loads(sidecar.read_text()) if sidecar.exists() else None
        if recorded != wanted:
            raise SystemExit(f"{folder} holds a campaign of another preset or version of "
                             f"this script; remove it or choose another --out")
        if (folder / "summary.json").exists():
            print(f"  reuse {folder} (finished)", flush=True)
            return folder
        cmd = _pifuzz("fuzz", "--resume", str(folder), "-q")
        print(f"  resume {folder}", flush=True)
    else:
        folder.parent.mkdir(parents=True, exist_ok=True)
        sidecar.write_text(json.dumps(wanted, indent=1, sort_keys=True))
        cmd = _pifuzz("fuzz", job.spec, "--out", str(folder), "--seed", str(job.seed),
                      "--pool-size", str(job.pool_size), "--time-limit", str(job.time_limit_s),
                      "--oracle", ",".join(job.oracles), "-q", *extra)
        for name, value in job.overrides.items():
            cmd += ["--set", f"{name}={value:g}"]
    started = time.perf_counter()
    result = subprocess.run(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    print(f"    {time.perf_counter() - started:.0f} s, exit {result.returncode}", flush=True)
    if result.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed with exit {result.returncode}; "
                         f"see {log.name}")
    return folder


def run_search(folder: Path, cfg: dict[str, Any], log: Any) -> dict[str, Any] | None:
    target = beside(folder, ".search.json")
    if not target.exists():
        cmd = _pifuzz("search", str(folder), "--oracle", cfg["oracle"],
                      "--budget-s", str(cfg["budget_s"]), "--out", str(target))
        if cfg.get("limit"):
            cmd += ["--limit", str(cfg["limit"])]
        result = subprocess.run(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
        if result.returncode not in (0, 1) or not target.exists():
            print(f"    search of {folder} failed (exit {result.returncode})", flush=True)
            return None
    return json.loads(target.read_text())


def _elapsed(folder: Path) -> float:
    """A finished campaign's wall time, from its summary (0 when it has none)."""
    try:
        return float(json.loads((folder / "summary.json").read_text())["elapsed_s"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0.0


def _mean_std(values: list[float]) -> tuple[float, float]:
    arr = np.asarray(values, dtype=float)
    if not len(arr):
        return float("nan"), float("nan")
    return float(arr.mean()), float(arr.std(ddof=1)) if len(arr) > 1 else 0.0


def _fmt(mean: float, std: float, digits: int = 1) -> str:
    if mean != mean:
        return "n/a"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def figure3_counts(runs: list[CampaignRun]) -> dict[str, dict[str, Any]]:
    """Unique bugs per oracle at the end of each run: mean, std, per run."""
    out: dict[str, dict[str, Any]] = {}
    for oracle in sorted({o for r in runs for o in r.oracles}):
        per_run = [r.counts[oracle].unique_bugs for r in runs if oracle in r.counts]
        mean, std = _mean_std(per_run)
        out[oracle] = {"mean": mean, "std": std, "per_run": per_run}
    return out


def bug_distances(run: CampaignRun, oracle: str = "mmseedbugbasic") -> dict[str, Any]:
    """Unique bugs of ``oracle`` and the L2 distances among their pool states' vectors."""
    vectors = {int(p["index"]): p.get("vector") for p in run.pool if "index" in p}
    states = sorted({int(b["pool_index"]) for b in run.bugs
                     if b["oracle"] == oracle and b.get("unique", True)})
    points = [vectors[i] for i in states if vectors.get(i) is not None]
    unique = run.counts[oracle].unique_bugs if oracle in run.counts else 0
    if len(points) < 2:
        return {"bugs": unique, "bug_states": len(points), "min": None, "max": None,
                "avg": None}
    d = pdist(np.asarray(points, dtype=float))
    return {"bugs": unique, "bug_states": len(points), "min": float(d.min()),
            "max": float(d.max()), "avg": float(d.mean())}


def table1_row(runs: list[CampaignRun]) -> dict[str, Any]:
    rows = [bug_distances(r) for r in runs]
    out: dict[str, Any] = {"runs": rows, "pool_sizes": [r.pool_size for r in runs]}
    for key in ("bugs", "min", "max", "avg"):
        vals = [row[key] for row in rows if row[key] is not None]
        out[key] = _mean_std(vals) if vals else (float("nan"), float("nan"))
    return out


def search_shares(results: list[dict[str, Any]]) -> dict[str, Any]:
    """Avoidable / unavoidable / undecided shares over every searched record."""
    tally = {"avoidable": 0, "unavoidable": 0, "undecided": 0}
    seconds: list[float] = []
    for result in results:
        for record in result.get("records", []):
            verdict = str(record.get("verdict", "undecided"))
            key = verdict if verdict in tally else "undecided"
            tally[key] += 1
            if isinstance(record.get("elapsed_s"), int | float):
                seconds.append(float(record["elapsed_s"]))
    total = sum(tally.values())
    return {"records": total, **tally,
            **{f"{k}_share": (v / total if total else None) for k, v in tally.items()},
            "mean_seconds": float(np.mean(seconds)) if seconds else None}


def plot_panels(groups: dict[str, list[CampaignRun]], path: Path) -> Path:
    """Figure 3's three panels side by side (mean line, ±1 std band)."""
    fig = Figure(figsize=(6.0 * len(groups), 4.6), dpi=100)
    FigureCanvasAgg(fig)
    for k, (domain, runs) in enumerate(groups.items(), start=1):
        ax = fig.add_subplot(1, len(groups), k)
        for curve in curves(runs):
            colour = _colour(curve.oracle)
            ax.plot(curve.x, curve.mean, color=colour, linewidth=1.6, label=curve.oracle)
            if curve.runs > 1:
                ax.fill_between(curve.x, curve.mean - curve.std, curve.mean + curve.std,
                                color=colour, alpha=0.18, linewidth=0)
        ax.set_title(f"({chr(96 + k)}) {domain}, {len(runs)} runs")
        ax.set_xlabel("pool size (states)")
        ax.set_ylabel("unique bugs, mean ± std")
        ax.set_yscale("symlog", linthresh=10)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper left", fontsize=7, frameon=False)
    fig.tight_layout()
    fig.savefig(path, format="png", metadata={"Software": None})
    return path


def write_markdown(result: dict[str, Any], paper: dict[str, Any], path: Path) -> None:
    lines = [f"# Reproduction: preset `{result['preset']}`", "",
             f"Seeds {result['seeds']}; {result['campaigns']} campaigns, "
             f"{result['campaign_seconds']:.0f} s of campaign time (this invocation: "
             f"{result['seconds']:.0f} s, reusing what earlier ones finished); machine load "
             f"{result['load_start']} → {result['load_end']}.", ""]
    for domain, data in result["domains"].items():
        lines += [f"## {domain}", "", f"![Figure 3 {domain}]({data['figure']})", ""]
        fig3 = data["figure3"]
        paper_fig = paper["figure3_final"].get(domain, {})
        lines += ["| oracle | unique bugs at the end, mean ± std | per run | paper |",
                  "|---|---:|---|---:|"]
        for oracle, c in fig3["counts"].items():
            ref = paper_fig.get(oracle)
            lines.append(f"| {oracle} | {_fmt(c['mean'], c['std'])} | {c['per_run']} | "
                         f"{ref if ref is not None else '—'} |")
        lines += ["", f"Pool sizes at the end: {fig3['pool_sizes']}."]
        if fig3.get("seed2bug_over_basic") is not None:
            lines.append(f"MMSeedBug2Bug / MMSeedBugBasic: {fig3['seed2bug_over_basic']:.2f}"
                         + (" (the paper: 0.99)." if domain == "lunar_lander" else "."))
        lines.append("")
        if data.get("table1"):
            ref1 = paper["table1"].get(domain, {})
            lines += ["| configuration | # bugs | min L2 | max L2 | avg L2 | paper (# bugs, min, "
                      "max, avg) |", "|---|---:|---:|---:|---:|---|"]
            for kind, row in data["table1"].items():
                cells = [_fmt(*row[k], digits=1 if k == "bugs" else 2)
                         for k in ("bugs", "min", "max", "avg")]
                ref = ref1.get(kind)
                ref_text = (f"{ref[0]:g}; {ref[1]:g} / {ref[2]:g} / {ref[3]:g}" if ref
                            else "—")
                lines.append(f"| {CONFIG_TITLES[kind]} | {' | '.join(cells)} | {ref_text} |")
            lines.append("")
        if data.get("search"):
            s = data["search"]
            lines += [f"Bounded search of {s['records']} FailureSeedBug records: "
                      f"{s['avoidable']} avoidable, {s['unavoidable']} unavoidable, "
                      f"{s['undecided']} undecided"
                      + (f", {s['mean_seconds']:.1f} s each on average." if s["mean_seconds"]
                         else "."), ""]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", default="full")
    parser.add_argument("--out", type=Path, default=ROOT / "build" / "paper")
    parser.add_argument("--domains", nargs="*", help="only these domains of the preset")
    parser.add_argument("--executor", choices=("serial", "process", "ray"), default=None)
    parser.add_argument("--workers", type=int, default=None,
                        help="workers per campaign (default: the preset's)")
    parser.add_argument("--address", default=None, help="a Ray cluster (with --executor ray)")
    parser.add_argument("--presets-file", type=Path, default=PRESETS)
    args = parser.parse_args(argv)
    import os

    preset, paper = load_preset(args.preset, args.presets_file)
    workers = args.workers if args.workers is not None else int(preset.get("workers", 0))
    extra = executor_args(args, workers)
    jobs = plan_jobs(preset, args.domains)
    args.out.mkdir(parents=True, exist_ok=True)
    load_start = [round(x, 2) for x in os.getloadavg()]
    started = time.perf_counter()
    folders: dict[tuple[str, str], list[Path]] = {}
    with open(args.out / "campaigns.log", "a", encoding="utf-8") as log:
        for n, job in enumerate(jobs, start=1):
            print(f"[{n}/{len(jobs)}] {job.domain} {job.kind} seed {job.seed} "
                  f"(pool {job.pool_size} or {job.time_limit_s:g} s)", flush=True)
            folders.setdefault((job.domain, job.kind), []).append(run_job(job, args.out, extra,
                                                                          log))
        result: dict[str, Any] = {"preset": args.preset, "seeds": preset["seeds"],
                                  "domains": {}}
        groups: dict[str, list[CampaignRun]] = {}
        for domain, cfg in preset["domains"].items():
            if (domain, "figure3") not in folders:
                continue
            try:
                runs = [read_run(f) for f in folders[(domain, "figure3")]]
            except ReportError as err:
                raise SystemExit(str(err)) from None
            groups[domain] = runs
            figure = plot_bugs_vs_pool(runs, args.out / f"figure3_{domain}.png",
                                       title=f"{domain}: unique bugs against pool size")
            counts = figure3_counts(runs)
            basic = counts.get("mmseedbugbasic", {}).get("mean")
            s2b = counts.get("mmseedbug2bug", {}).get("mean")
            data: dict[str, Any] = {
                "figure": figure.name,
                "figure3": {"counts": counts, "pool_sizes": [r.pool_size for r in runs],
                            "folders": [str(f) for f in folders[(domain, "figure3")]],
                            "seed2bug_over_basic": (s2b / basic) if s2b is not None and basic
                            else None},
            }
            if cfg.get("table1") is not None:
                table: dict[str, Any] = {"div_pol0.2": table1_row(runs)}
                for kind in CONFIGS:
                    if (domain, kind) in folders:
                        table[kind] = table1_row([read_run(f) for f in folders[(domain, kind)]])
                data["table1"] = table
            if cfg.get("search") is not None:
                print(f"search {domain}: FailureSeedBug records", flush=True)
                found = [run_search(f, cfg["search"], log) for f in folders[(domain, "figure3")]]
                data["search"] = search_shares([f for f in found if f is not None])
            result["domains"][domain] = data
    if groups:
        plot_panels(groups, args.out / "figure3.png")
    result["seconds"] = time.perf_counter() - started
    every = [f for group in folders.values() for f in group]
    result["campaigns"] = len(every)
    result["campaign_seconds"] = sum(_elapsed(f) for f in every)
    result["load_start"] = load_start
    result["load_end"] = [round(x, 2) for x in os.getloadavg()]
    (args.out / "reproduction.json").write_text(json.dumps(result, indent=1, default=list))
    write_markdown(result, paper, args.out / "reproduction.md")
    print(f"wrote {args.out / 'reproduction.md'}, {args.out / 'reproduction.json'} and "
          f"{args.out / 'figure3.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
