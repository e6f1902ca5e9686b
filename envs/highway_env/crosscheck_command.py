"""`pifuzz crosscheck`: run the same action sequences in the own Highway and highway-env.

A domain's own command: ``pyproject.toml`` registers ``register`` in the
``pifuzz.commands`` entry point group, and ``pifuzz_dsl.cli.main`` adds whatever that
group holds, so the CLI itself names no domain.

N states (half random initial states, half states of a fuzzing pool or of random walks)
are transcribed into highway-env scenes (``envs.highway_env.transcribe``); scripted
sequences and the shipped policy's own action sequence run in both simulators and their
outcomes are compared; pairs (s, s minus a car ahead) check that each simulator is
metamorphically consistent. ``DIR/crosscheck.json`` holds the numbers and every
disagreement (enough to reproduce it), ``DIR/crosscheck.md`` a short report with a figure.

Heavy imports (highway-env, the policy loader's torch, matplotlib) happen inside the
command; a user's mistake is one ``error:`` line on stderr and exit status 2.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import replace
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from pifuzz_dsl.cli.report_commands import _fail, _rich_table

REPO = Path(__file__).resolve().parents[2]
DEFAULT_POLICY = REPO / "policies" / "highway_dqn.zip"
SPEC = REPO / "specs" / "highway.relax"
RELAXATION = "remove_car_ahead"
JSON_FILE = "crosscheck.json"
REPORT_FILE = "crosscheck.md"


def _read_pool(campaign: Path) -> list[dict[str, Any]]:
    """The pool records of a Highway campaign folder; a user-facing error otherwise."""
    from pifuzz_dsl.engine.records import read_campaign_meta
    from pifuzz_dsl.engine.store import CAMPAIGN_FILE, POOL_FILE, StoreError, read_jsonl

    if not campaign.is_dir():
        raise _fail(f"--pool {campaign}: no such campaign folder")
    meta_path = campaign / CAMPAIGN_FILE
    if not meta_path.is_file() or not (campaign / POOL_FILE).is_file():
        raise _fail(f"--pool {campaign}: not a campaign folder (no {CAMPAIGN_FILE} and "
                    f"{POOL_FILE}; run pifuzz fuzz --out DIR first)")
    try:
        meta = read_campaign_meta(campaign)
        records = read_jsonl(campaign / POOL_FILE)
    except StoreError as err:
        raise _fail(f"--pool {campaign}: unreadable ({err})") from None
    domain = meta.spec.domain
    if domain != "highway":
        raise _fail(f"--pool {campaign}: a {domain or 'unknown'} campaign; the cross-check "
                    "needs a campaign of the own Highway (domain highway)")
    usable = [r for r in records if isinstance(r, dict) and "state" in r and "seed" in r]
    if not usable:
        raise _fail(f"--pool {campaign}: {POOL_FILE} holds no pool states")
    from envs.highway.serialize import state_from_json

    for r in usable:
        try:
            state_from_json(r["state"])
        except ValueError as err:
            raise _fail(f"--pool {campaign}: pool record {r.get('index')}: {err}") from None
    return usable


def crosscheck(
    out: Annotated[Path, typer.Option("--out", help="Folder for crosscheck.json/.md/.png.")],
    n: Annotated[int, typer.Option("--n", help="Number of states to transcribe.")] = 200,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the sampling (states, seeds, "
                                      "weave timing, relaxations).")] = 0,
    pool: Annotated[
        Path | None,
        typer.Option("--pool", help="A Highway campaign folder whose pool.jsonl supplies half "
                     "the states (default: states reached by random walks)."),
    ] = None,
    policy: Annotated[
        Path | None,
        typer.Option("--policy", help="The policy whose own action sequences are replayed "
                     "(default policies/highway_dqn.zip; read weights-only)."),
    ] = None,
    figures: Annotated[
        int, typer.Option("--figures", help="Disagreeing cases drawn in crosscheck.png.")
    ] = 4,
) -> None:
    """Cross-check the own Highway against highway-env on the same states and actions.

    Reports the share of runs with the same outcome, the confusion matrix (own ×
    highway-env), crash-step agreement, agreement per sequence kind, every disagreement
    with its class, and metamorphic-consistency violations per simulator."""
    if n < 1:
        raise _fail(f"--n {n}: must be ≥ 1")
    if figures < 0:
        raise _fail(f"--figures {figures}: must be ≥ 0")
    if not 0 <= seed < 2**63:
        raise _fail(f"--seed {seed}: must be in 0..2**63-1")
    if out.exists() and not out.is_dir():
        raise _fail(f"--out {out}: exists and is not a folder")
    pool_records = _read_pool(pool) if pool is not None else None
    policy_path = policy if policy is not None else DEFAULT_POLICY
    if not policy_path.is_file():
        raise _fail(f"--policy {policy_path}: no such file")

    started = time.perf_counter()
    import numpy as np

    from envs.highway.adapter import HighwayAdapter
    from envs.highway_env import crosscheck as cc
    from envs.highway_env.crosscheck_report import FIGURE_FILE, draw_cases, markdown, pick_cases
    from envs.highway_env.transcribe import DEFAULT
    from pifuzz_dsl.compiler.runtime import CompileError, Rejected, compile_file
    from pifuzz_dsl.engine.adapter import CandidateRejected
    from pifuzz_dsl.policies import PolicyLoadError, load_policy

    try:
        compiled = compile_file(SPEC)
    except (CompileError, OSError) as err:
        raise _fail(f"{SPEC}: cannot compile ({err})") from None
    # the spec's traffic law (Highway-v1's stochastic re-entry), in both simulators
    traffic = str(compiled.adapter_kwargs.get("traffic", "entry"))
    adapter = HighwayAdapter(traffic=traffic)
    tr = replace(DEFAULT, traffic=traffic)
    try:
        loaded = load_policy(str(policy_path), adapter.observation_space, adapter.action_space)
    except PolicyLoadError as err:
        raise _fail(str(err)) from None
    ops = [op for op in compiled.relaxations if op.name == RELAXATION]
    if not ops:
        raise _fail(f"{SPEC}: no relaxation named {RELAXATION}")
    op = ops[0]
    helpers = adapter.helpers()

    def relax(state: Any, rng: np.random.Generator) -> Any:
        result = op.apply(adapter.to_view(state), rng, helpers)
        if isinstance(result, Rejected):
            return None
        try:
            return adapter.from_view(state, result.view)
        except CandidateRejected:
            return None

    rng = np.random.default_rng(seed)
    cases = cc.sample_cases(n, rng, pool_records, loaded.act, traffic)
    policy_runs = adapter.rollout_batch([c.state for c in cases], [c.seed for c in cases],
                                        loaded.act)
    jobs = cc.sequences_for(cases, rng, [r.actions for r in policy_runs])

    err_console = Console(stderr=True, highlight=False)
    progress = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[note]}"),
        TimeElapsedColumn(),
        console=err_console,
        transient=True,
    )
    comparisons = []
    with progress:
        task = progress.add_task("cross-checking", total=len(jobs), note="")
        for case, kind, actions in jobs:
            comparisons.append(cc.compare(case, kind, actions, tr))
            disagree = sum(not c.agree for c in comparisons)
            progress.update(task, advance=1, note=f"{disagree} disagree")
        pairs = progress.add_task("consistency", total=len(cases), note="")
        consistency = cc.check_consistency(
            comparisons, relax, rng, tr,
            on_pair=lambda: progress.update(pairs, advance=1),
        )

    summary = cc.summarize(comparisons)
    disagreements = [c.to_json() for c in comparisons if not c.agree]
    sources: dict[str, int] = {}
    for c in cases:
        sources[c.source] = sources.get(c.source, 0) + 1
    from importlib.metadata import version

    data: dict[str, Any] = {
        "n": n,
        "seed": seed,
        "sources": ", ".join(f"{v} {k}" for k, v in sources.items()),
        "pool": str(pool) if pool is not None else None,
        "policy": {"source": str(policy_path), "sha256": loaded.sha256},
        "transcription": tr.to_json(),
        "highway_env_version": version("highway-env"),
        **summary,
        "class_descriptions": cc.CLASSES,
        "disagreements": disagreements,
        "consistency": consistency.to_json(),
    }
    try:
        out.mkdir(parents=True, exist_ok=True)
        figure = None
        if figures:
            draw_cases(pick_cases(disagreements, figures), out / FIGURE_FILE, tr)
            figure = FIGURE_FILE
        data["elapsed_s"] = round(time.perf_counter() - started, 2)
        _write(out / JSON_FILE, json.dumps(data, indent=2, sort_keys=True) + "\n")
        _write(out / REPORT_FILE, markdown(data, figure))
    except OSError as err:
        raise _fail(f"--out {out}: cannot write ({err.strerror or err})") from None

    console = Console(highlight=False)
    rows = [
        [kind, str(row["runs"]), f"{100 * row['agreement']:.1f}%"]
        for kind, row in summary["per_kind"].items()
    ]
    rows.append(["all", str(summary["runs"]), f"{100 * summary['agreement']:.1f}%"])
    console.print(_rich_table("Same outcome in both simulators", ["kind", "runs", "agreement"],
                              rows))
    counts = consistency.to_json()["violation_counts"]
    console.print(
        f"consistency ({consistency.pairs} pairs): own {counts['own']} violation(s), "
        f"highway-env {counts['highway_env']} violation(s)")
    console.print(f"results: {escape(str(out / JSON_FILE))}, {escape(str(out / REPORT_FILE))}",
                  soft_wrap=True)


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def register(app: typer.Typer) -> None:
    """Add ``crosscheck`` to ``app``."""
    app.command("crosscheck")(crosscheck)
