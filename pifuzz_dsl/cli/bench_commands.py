"""`pifuzz bench`: measure the batched, KD-tree and parallel paths against the plain ones.

The measurement lives in ``pifuzz_dsl.engine.bench``; this module only picks a preset,
shows progress and writes the JSON. See BENCHMARKS.md for what each number means.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

console = Console()


def bench(
    out: Annotated[Path, typer.Option("--out", "-o", help="Where to write the JSON results.")],
    quick: Annotated[
        bool,
        typer.Option(
            "--quick",
            help="Small pools and, for Box2D, a few states with small ORACLE_BUDGET "
            "overrides (under two minutes on 2 cores); default: the longer preset.",
        ),
    ] = False,
    tiny: Annotated[
        bool, typer.Option("--tiny", hidden=True, help="Seconds-long smoke run (tests).")
    ] = False,
    seed: Annotated[int, typer.Option("--seed", help="Master seed of the pools.")] = 0,
    spec: Annotated[
        list[Path] | None,
        typer.Option("--spec", help="Measure this spec (repeatable; its own policy) with "
                     "the preset's numbers for its first spec, instead of the specs the "
                     "preset names in specs/bench.json."),
    ] = None,
) -> None:
    """Time the optimised paths beside the plain ones on the same states; write ratios.

    Oracles (MMSeedBugBasic, MMSeedBugExt, MMBug) per pool state batched vs one rollout
    at a time, per spec; the fuzzer per added state with the KD-tree vs a full scan at
    the spec's DIV_THRESH and at 0; the process and Ray executors vs serial; peak memory.
    The specs and sizes of each preset are in specs/bench.json.
    """
    from pifuzz_dsl.engine.bench import BenchError, count_steps, for_specs, preset, run_bench

    try:
        sizes = preset("tiny" if tiny else "quick" if quick else "full")
    except BenchError as err:
        console.print(f"[bold red]error:[/] {escape(str(err))}", highlight=False)
        raise typer.Exit(2) from None
    domains = None
    if spec:
        sizes, domains = for_specs(sizes, list(spec))
    with Progress(
        TextColumn("[bold]bench[/] {task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(),
        console=console,
        transient=not console.is_terminal,
    ) as progress:
        task = progress.add_task("starting", total=count_steps(sizes))
        first = [True]

        def step(label: str) -> None:
            if not first[0]:
                progress.advance(task)
            first[0] = False
            progress.update(task, description=label)

        results = run_bench(sizes, seed, step, domains)
        progress.update(task, completed=count_steps(sizes), description="done")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
    table = Table(
        title=f"speed-ups ({sizes.name}, {results['total_seconds']:.0f} s)", title_justify="left"
    )
    table.add_column("ratio")
    table.add_column("×", justify="right")
    for name, value in results["ratios"].items():
        table.add_row(name, f"{value:,.2f}")
    console.print(table)
    for name, reason in results["skipped"].items():
        console.print(f"skipped {name}: {reason}", highlight=False)
    console.print(f"results in {out}", highlight=False)


def register(app: typer.Typer) -> None:
    app.command("bench")(bench)
