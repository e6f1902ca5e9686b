"""`pifuzz search`: how many of a campaign's failures were avoidable, by bounded search.

For each unique record of a seed-bug oracle (default FailureSeedBug: the failing pool
states) the campaign's adapter searches for an action sequence that succeeds from the
record's state under its seed (the optional ``BoundedSearch`` capability), the driver
replays every sequence found, and the verdicts go to ``DIR/search.json`` and a table.
Heavy imports (the policy loader pulls torch) happen inside the command. A user's
mistake is one line on stderr and exit status 2.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from pifuzz_dsl.cli.report_commands import TRUST_PICKLE_HELP, _fail, _rich_table, open_campaign
from pifuzz_dsl.engine.loading import LoadError


def _share(part: int, whole: int) -> str:
    return f"{part / whole:.0%}" if whole else "–"


def search(
    campaign: Annotated[Path, typer.Argument(help="A campaign folder (pifuzz fuzz --out DIR).")],
    oracle: Annotated[
        str, typer.Option("--oracle", help="Whose bug records to search (a seed-bug oracle).")
    ] = "failureseedbug",
    budget_s: Annotated[
        float,
        typer.Option(
            "--budget-s",
            help="Seconds per record; 0 = no time bound (then give --max-nodes). Only a "
            "node bound alone makes the verdicts reproducible.",
        ),
    ] = 10.0,
    max_nodes: Annotated[
        int | None,
        typer.Option("--max-nodes", help="Search nodes per record (what a node is: the adapter)."),
    ] = None,
    limit: Annotated[
        int | None, typer.Option("--limit", help="Search only the first K records.")
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Where to write the results (default DIR/search.json)."),
    ] = None,
    trust_pickle: Annotated[bool, typer.Option("--trust-pickle", help=TRUST_PICKLE_HELP)] = False,
) -> None:
    """Count how many of a campaign's failures were avoidable, by bounded search.

    Each failing (state, seed) is searched for a winning action sequence; the result is
    shown avoidable (a sequence found and replayed), proven unavoidable (the whole space
    searched) or undecided within the budget."""
    from pifuzz_dsl.engine.adapter import SearchBudget
    from pifuzz_dsl.engine.oracles import ORACLE_NAMES
    from pifuzz_dsl.engine.search import (
        SEARCH_FILE,
        RecordVerdict,
        SearchUnavailable,
        perfect_flags,
        search_records,
        searchable_records,
    )
    from pifuzz_dsl.engine.store import StoreError

    if oracle not in ORACLE_NAMES:
        raise _fail(f"--oracle {oracle!r}: choose one of {', '.join(ORACLE_NAMES)}")
    if budget_s < 0:
        raise _fail(f"--budget-s {budget_s}: must be ≥ 0")
    if max_nodes is not None and max_nodes < 1:
        raise _fail(f"--max-nodes {max_nodes}: must be ≥ 1")
    if budget_s == 0 and max_nodes is None:
        raise _fail("--budget-s 0 leaves the search unbounded: give --max-nodes N")
    if limit is not None and limit < 0:
        raise _fail(f"--limit {limit}: must be ≥ 0")
    budget = SearchBudget(max_seconds=budget_s or None, max_nodes=max_nodes)
    target = out if out is not None else campaign / SEARCH_FILE
    if target.is_dir():
        raise _fail(f"--out {target}: is a folder")

    try:
        opened = open_campaign(campaign, trust_pickle=trust_pickle)
        records = searchable_records(campaign, oracle)
        perfect = perfect_flags(campaign, opened.meta.get("oracles", []))
    except (LoadError, SearchUnavailable, StoreError) as err:
        raise _fail(str(err)) from None
    from pifuzz_dsl.engine.adapter import BoundedSearch

    if not isinstance(opened.adapter, BoundedSearch):
        raise _fail(
            f"the campaign's adapter ({type(opened.adapter).__name__}) has no bounded search "
            "(BoundedSearch.search_winning_actions); nothing to search with"
        )
    selected = records if limit is None else records[:limit]

    err_console = Console(stderr=True, highlight=False)
    progress = Progress(
        TextColumn("searching"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[tally]}"),
        TimeElapsedColumn(),
        console=err_console,
        transient=True,
    )
    tally = {"avoidable": 0, "unavoidable": 0, "undecided": 0}
    with progress:
        task = progress.add_task("search", total=len(selected), tally="")

        def on_record(item: RecordVerdict) -> None:
            tally[item.verdict] += 1
            text = ", ".join(f"{k} {v}" for k, v in tally.items())
            progress.update(task, advance=1, tally=text)

        try:
            summary = search_records(
                opened.adapter,
                opened.policy.act,
                selected,
                budget,
                oracle=oracle,
                perfect=perfect,
                on_record=on_record,
            )
        except SearchUnavailable as err:
            raise _fail(str(err)) from None
    summary.oracle_records = len(records)
    data = summary.to_json()
    data["campaign"] = str(campaign)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.with_name(target.name + ".tmp")
        tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n", encoding="utf-8")
        os.replace(tmp, target)
    except OSError as err:
        raise _fail(f"--out {target}: cannot write ({err.strerror or err})") from None

    totals = summary.totals()
    n = totals["searched"]
    bound = " and ".join(
        part
        for part in (
            f"{budget.max_seconds:g} s" if budget.max_seconds is not None else "",
            f"{budget.max_nodes} nodes" if budget.max_nodes is not None else "",
        )
        if part
    )
    rows = [
        ["searched", str(n), f"of {totals['oracle_records']} unique records"],
        ["shown avoidable", str(totals["shown_avoidable"]), _share(totals["shown_avoidable"], n)],
        [
            "proven unavoidable",
            str(totals["proven_unavoidable"]),
            _share(totals["proven_unavoidable"], n),
        ],
        ["undecided", str(totals["undecided"]), _share(totals["undecided"], n)],
        ["seconds", f"{totals['seconds']:.1f}", ""],
    ]
    console = Console(highlight=False)
    title = f"{oracle} reports searched ({bound} per record)"
    console.print(_rich_table(title, ["", "records", "share"], rows))
    if totals["unverified_finds"]:
        console.print(
            f"[yellow]note:[/] {totals['unverified_finds']} found sequence(s) did not replay "
            "to success and count as undecided",
            soft_wrap=True,
        )
    if perfect is not None:
        agree = sum(
            (r.verdict == "avoidable") == bool(r.perfectseedbug)
            for r in summary.records
            if r.verdict != "undecided"
        )
        decided = n - totals["undecided"]
        console.print(f"agrees with PerfectSeedBug on {agree} of {decided} decided records")
    if budget.max_seconds is not None:
        console.print("[dim]time-bounded verdicts vary with machine speed; "
                      "--budget-s 0 --max-nodes N is reproducible[/]", soft_wrap=True)
    console.print(f"results: {escape(str(target))}", soft_wrap=True)


def register(app: typer.Typer) -> None:
    """Add ``search`` to ``app``."""
    app.command("search")(search)
