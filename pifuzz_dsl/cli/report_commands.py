"""``pifuzz report`` and ``pifuzz replay``: reading what a campaign found.

Both commands only read a campaign folder. Heavy imports (matplotlib, torch through the
policy loader) happen inside the commands so that ``pifuzz --help`` and the other
commands stay fast. A user's mistake (a missing folder, a bad index) is one line on
stderr and exit status 2; ``replay`` exits 0 when every check of the record's claim
passes and 1 when one does not.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from pifuzz_dsl.engine.loading import LoadError, OpenedCampaign

if TYPE_CHECKING:
    from pifuzz_dsl.reports.bug_replay import BugReplay

TRUST_PICKLE_HELP = (
    "Load a stable-baselines3 zip with SB3's own loader, which unpickles it and so RUNS "
    "CODE stored in the file. Only for files you trust; without it pifuzz never unpickles."
)

BUGS_FILE = "bugs.jsonl"
EXIT_NOT_REPRODUCED = 1
EXIT_USAGE = 2


def _fail(message: str) -> typer.Exit:
    console = Console(stderr=True, highlight=False)
    console.print(f"[bold red]error:[/] {escape(message)}", soft_wrap=True)
    return typer.Exit(EXIT_USAGE)


def _rich_table(title: str, header: list[str], rows: list[list[str]]) -> Table:
    table = Table(title=title, title_justify="left")
    for n, name in enumerate(header):
        table.add_column(name, justify="left" if n == 0 else "right")
    for row in rows:
        table.add_row(*row)
    return table


def report(
    dirs: Annotated[
        list[Path],
        typer.Argument(help="Campaign folder(s); several folders are aggregated as repeated runs."),
    ],
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="Folder for the report and bugs_vs_pool.png (default: the campaign "
            "folder; required with several folders).",
        ),
    ] = None,
    fmt: Annotated[str, typer.Option("--format", help="Report format: md or html.")] = "md",
) -> None:
    """Print the bug tables and write report.md with the bugs-vs-pool-size plot.

    The plot is the paper's Figure 3: cumulative unique bugs per oracle against pool
    size; several folders are aggregated as repeated runs (mean ± std)."""
    from pifuzz_dsl.reports.report import (
        FIGURE_FILE,
        operation_rejection_table,
        seed_precision_warnings,
        write_report,
    )
    from pifuzz_dsl.reports.runs import ReportError, read_run
    from pifuzz_dsl.reports.table import (
        COLUMNS,
        fuzzer_table,
        ground_truth_table,
        oracle_rows,
        rejection_table,
    )

    if fmt not in ("md", "html"):
        raise _fail(f"--format {fmt!r}: choose md or html")
    if out is None:
        if len(dirs) > 1:
            raise _fail("several campaign folders: give --out REPORT_DIR for the joint report")
        out = dirs[0]
    try:
        runs = [read_run(d) for d in dirs]
    except ReportError as err:
        raise _fail(str(err)) from None
    if out.exists() and not out.is_dir():
        raise _fail(f"--out {out}: exists and is not a folder")
    try:
        path = write_report(runs, out, fmt)
    except OSError as err:
        raise _fail(f"--out {out}: cannot write the report ({err.strerror or err})") from None

    console = Console(highlight=False)
    for run in runs:
        for note in run.notes:
            console.print(f"[yellow]note:[/] {escape(note)}", soft_wrap=True)
    title = "Bugs per oracle" + (f" (mean ± std over {len(runs)} runs)" if len(runs) > 1 else "")
    console.print(_rich_table(title, list(COLUMNS), [r.cells() for r in oracle_rows(runs)]))
    header, rows = ground_truth_table(runs)
    if rows:
        console.print(_rich_table("Against the perfect oracles", header, rows))
        for warning in seed_precision_warnings(runs):
            console.print(f"[yellow]warning:[/] {escape(warning)}", soft_wrap=True)
    header, rows = rejection_table(runs)
    if rows:
        console.print(_rich_table("Guard rejections", header, rows))
    header, rows = operation_rejection_table(runs)
    if rows:
        console.print(_rich_table("Guard rejections per operation", header, rows))
    header, rows = fuzzer_table(runs)
    console.print(_rich_table("Fuzzer", header, rows))
    console.print(f"report: {escape(str(path))}\nfigure: {escape(str(out / FIGURE_FILE))}")


def replay(
    bugs: Annotated[Path, typer.Argument(help="A campaign's bugs.jsonl (or its folder).")],
    index: Annotated[
        int | None, typer.Option("--index", help="0-based line of the bug in bugs.jsonl.")
    ] = None,
    bug_id: Annotated[
        str | None,
        typer.Option(
            "--id", help="The bug's id (e.g. B000123), instead of or as a check on --index."
        ),
    ] = None,
    render: Annotated[
        Path | None,
        typer.Option("--render", help="Write a PNG: the failing run above its witness run."),
    ] = None,
    replay_all: Annotated[
        bool,
        typer.Option("--all", help="Verify every record of bugs.jsonl; a tally per oracle."),
    ] = False,
    trust_pickle: Annotated[bool, typer.Option("--trust-pickle", help=TRUST_PICKLE_HELP)] = False,
) -> None:
    """Verify a recorded bug from its record and the campaign folder alone.

    Not only are the runs re-run: the bug state must be the pool state the record names,
    the witness is recomputed from it by the recorded operation (and must lie on the
    required side of the spec's `harder when` order), and the oracle's condition (counts,
    p-value, per-seed optimum) is recomputed on seeds re-derived from the master seed.
    Exit 0 when every check passes, 1 when one does not or the record lacks what a
    check needs (with --all: any record; each is named with the check it failed), 2 on
    a usage error or a policy file whose sha256 differs from the campaign's."""
    import torch

    from pifuzz_dsl.reports.bug_replay import (
        ReplayUsageError,
        bugs_file,
        check_policy_file,
        read_bug_records,
        replay_bug,
        select_record,
    )

    torch.set_num_threads(1)  # as `pifuzz fuzz` does: threads only fight on small batches
    if replay_all:
        if index is not None or bug_id is not None or render is not None:
            raise _fail("--all replays every record; it cannot be combined with "
                        "--index, --id or --render")
        _replay_every_record(bugs, trust_pickle)
        return
    console = Console(highlight=False)
    try:
        path = bugs_file(bugs)
        line, record = select_record(read_bug_records(path), path, index, bug_id)
        note = check_policy_file(path.parent, _meta(path.parent))
        opened = open_campaign(path.parent, trust_pickle=trust_pickle)
        result = replay_bug(opened, record, line, for_picture=render is not None)
    except (ReplayUsageError, LoadError) as err:
        raise _fail(str(err)) from None
    if note:
        console.print(f"[yellow]note:[/] {escape(note)}", soft_wrap=True)
    seed = record.get("seed")
    header = (
        f"bug {record.get('id', '?')} (line {line}): oracle {record['oracle']}, "
        f"pool state {record.get('pool_index', '?')}"
        + (f", seed {seed}" if seed is not None else "")
    )
    console.print(escape(header), soft_wrap=True)
    for name, ok in result.result.checks:
        detail = result.result.details.get(name)
        text = name + (f" ({detail})" if detail and not ok else "")
        console.print(("[green]✓[/] " if ok else "[red]✗[/] ") + escape(text), soft_wrap=True)
    for what in result.result.unverified:
        console.print("[yellow]?[/] " + escape(what), soft_wrap=True)
    if render is not None:
        _render(opened, result, render, console)
    if result.status == "verified":
        console.print("[bold green]verified: reproduced, and every check of the claim passed[/]")
        return
    if result.status == "unverifiable":
        console.print("[bold red]NOT verified:[/] the runs reproduce, but "
                      + escape("; ".join(result.result.unverified)), soft_wrap=True)
        raise typer.Exit(EXIT_NOT_REPRODUCED)
    console.print("[bold red]NOT reproduced:[/] " + escape(_failure(result)), soft_wrap=True)
    raise typer.Exit(EXIT_NOT_REPRODUCED)


def _meta(root: Path) -> dict:
    """campaign.json as read before anything is loaded (the policy hash is checked
    against it first): a regular file under a size limit, its fields checked, else a
    ``ReplayUsageError`` naming the file (and field). A missing one is left to the loader."""
    from pifuzz_dsl.engine.store import CAMPAIGN_FILE, StoreError, read_campaign_record
    from pifuzz_dsl.reports.bug_replay import ReplayUsageError

    if not (root / CAMPAIGN_FILE).exists() and not (root / CAMPAIGN_FILE).is_symlink():
        return {"policy": {"source": ""}}
    try:
        return read_campaign_record(root)
    except StoreError as err:
        raise ReplayUsageError(str(err)) from None


def _failure(result: BugReplay) -> str:
    """The failed checks of a replay, each with why."""
    details = result.result.details
    return "; ".join(
        name + (f" ({details[name]})" if name in details else "")
        for name in result.result.failed_checks
    )


def _replay_every_record(bugs: Path, trust_pickle: bool) -> None:
    """Verify each record in file order against one campaign evidence (the pool, the
    operators' candidate streams and the runs records share are computed once)."""
    from pifuzz_dsl.engine.store import StoreError, live_writer, scan_jsonl
    from pifuzz_dsl.reports.bug_replay import (
        ReplayUsageError,
        bugs_file,
        campaign_evidence,
        check_policy_file,
        integrity_problems,
        replay_bug,
        tally,
    )

    console = Console(highlight=False)
    progress = ReplayProgress(Console(stderr=True, highlight=False))
    try:
        path = bugs_file(bugs)
        try:
            scan = scan_jsonl(path)  # a regular file, line by line; damage is reported
        except StoreError as err:
            raise ReplayUsageError(str(err)) from None
        records = scan.records
        note = check_policy_file(path.parent, _meta(path.parent))
        with progress.phase("loading the campaign's adapter, policy and IR"):
            opened = open_campaign(path.parent, trust_pickle=trust_pickle)
        with progress.phase("reading the pool and the operators' streams"):
            evidence = campaign_evidence(opened)
        writing = live_writer(path.parent) is not None
        problems = integrity_problems(path.parent, scan, evidence.pool, writing,
                                      evidence.dedup_tolerance)
    except (ReplayUsageError, LoadError) as err:
        raise _fail(str(err)) from None
    if note:
        console.print(f"[yellow]note:[/] {escape(note)}", soft_wrap=True)
    records, pending = _judged_records(path.parent, records, len(evidence.pool))
    if pending:
        console.print(f"[yellow]note:[/] {escape(pending)}", soft_wrap=True)
    replays: list[BugReplay] = []
    with progress.records(len(records)) as advance:
        for line, record in enumerate(records):
            replays.append(replay_bug(opened, record, line, evidence=evidence))
            advance(replays[-1])
    counts = tally(replays)
    rows = [[name, str(t.records), str(t.verified), str(t.failed), str(t.unverifiable)]
            for name, t in counts.items()]
    console.print(_rich_table("Replay: records verified per oracle",
                              ["oracle", "records", "verified", "failed", "not verifiable"],
                              rows))
    failed = [r for r in replays if r.status == "failed"]
    unverifiable = [r for r in replays if r.status == "unverifiable"]
    console.print(f"{len(records) - len(failed)} of {len(records)} bug records reproduced "
                  f"({len(records) - len(failed) - len(unverifiable)} verified, "
                  f"{len(failed)} failed, {len(unverifiable)} not verifiable)")
    for rep in failed:
        name = f"{rep.record.get('id', '?')} (line {rep.line}, {rep.record.get('oracle')})"
        console.print(f"[bold red]NOT reproduced[/] {escape(name)}: {escape(_failure(rep))}",
                      soft_wrap=True)
    reasons = Counter(w for rep in unverifiable for w in rep.result.unverified)
    for reason, n in sorted(reasons.items()):
        console.print(f"[yellow]not verifiable[/] {n} records: {escape(reason)}",
                      soft_wrap=True)
    if problems:
        console.print(f"[bold red]{len(problems)} integrity check(s) of {BUGS_FILE} "
                      "failed[/] (the file was torn, edited or cut short):")
    for problem in problems:
        console.print(f"[red]✗[/] {escape(problem)}", soft_wrap=True)
    if failed or unverifiable or problems:
        raise typer.Exit(EXIT_NOT_REPRODUCED)


class ReplayProgress:
    """What `replay --all` is doing, on stderr (stdout keeps the tables): on a terminal a
    rich progress bar with the running tally per oracle, else a line at each phase and
    every `LINE_EVERY_S` seconds. A campaign of a few hundred records takes minutes, and
    printing nothing for that long reads as a hang."""

    LINE_EVERY_S = 10.0

    def __init__(self, console: Console) -> None:
        self.console = console
        self.live = console.is_terminal

    @contextmanager
    def phase(self, what: str) -> Iterator[None]:
        if not self.live:
            self.console.print(f"replay: {what} …", soft_wrap=True)
            yield
            return
        with self.console.status(f"{what} …"):
            yield

    @contextmanager
    def records(self, total: int) -> Iterator[Callable[[BugReplay], None]]:
        """A callback to call after each record, with its replay."""
        from pifuzz_dsl.reports.bug_replay import tally

        seen: list[BugReplay] = []
        start = last = time.monotonic()
        done = [0]

        def text() -> str:
            per = ", ".join(f"{name} {t.verified}/{t.records}"
                            for name, t in tally(seen).items())
            return f"verified per oracle: {per}" if per else "replaying bug records"

        def note(rep: BugReplay) -> None:
            done[0] += 1
            seen.append(rep)

        if not self.live:
            def advance(rep: BugReplay) -> None:
                nonlocal last
                note(rep)
                now = time.monotonic()
                if now - last >= self.LINE_EVERY_S or done[0] == total:
                    last = now
                    self.console.print(f"replay: {done[0]} of {total} records, "
                                       f"{now - start:.0f} s; {text()}", soft_wrap=True)

            yield advance
            return
        bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                       TimeElapsedColumn(), TimeRemainingColumn(), console=self.console,
                       transient=True)
        with bar:
            task = bar.add_task("replaying bug records", total=total)

            def advance_live(rep: BugReplay) -> None:
                note(rep)
                bar.update(task, advance=1, description=text())

            yield advance_live


def _judged_records(root: Path, records: list[dict], pool_size: int
                    ) -> tuple[list[dict], str | None]:
    """Beside a running campaign, the last bug records may belong to the state being
    judged, whose pool record comes after them: those are left for a later replay
    (a note says so) instead of failing. Without a live writer nothing is left out."""
    from pifuzz_dsl.engine.store import live_writer

    tail = len(records)
    while tail and isinstance(records[tail - 1].get("pool_index"), int) and (
            records[tail - 1]["pool_index"] >= pool_size):
        tail -= 1
    pid = live_writer(root) if tail < len(records) else None
    if pid is None:
        return records, None
    return records[:tail], (f"{len(records) - tail} records of the pool state being judged "
                            f"(pid {pid} is writing the campaign) are not replayed yet")


def _render(opened: OpenedCampaign, result: BugReplay, path: Path, console: Console) -> None:
    from pifuzz_dsl.reports.replay_render import render_replay

    if not result.rows:
        console.print("[yellow]note:[/] this bug has no run to draw; no picture written")
        return
    record = result.record
    title = f"{record.get('id', '?')} · {record['oracle']} · pool state {record.get('pool_index')}"
    title += f" · seed {result.rows[0].seed}"
    try:
        replays = render_replay(opened.adapter, result.rows, path, title)
    except OSError as err:
        raise _fail(f"--render {path}: cannot write ({err.strerror or err})") from None
    for row, rep in zip(result.rows, replays, strict=True):
        if rep.outcome is not row.run.outcome:
            got = rep.outcome.value if rep.outcome is not None else "unfinished"
            console.print(
                f"[yellow]note:[/] the step-by-step replay of the {row.role} run ended "
                f"{got}, the rollout {row.run.outcome.value}",
                soft_wrap=True,
            )
    console.print(f"picture: {escape(str(path))}", soft_wrap=True)


def open_campaign(root: Path, *, trust_pickle: bool = False) -> OpenedCampaign:
    """The campaign's adapter and policy (a seam: tests substitute their own domain)."""
    from pifuzz_dsl.engine.loading import open_campaign as _open

    return _open(root, trust_pickle=trust_pickle)


def register(app: typer.Typer) -> None:
    """Add ``report`` and ``replay`` to ``app``."""
    app.command("report")(report)
    app.command("replay")(replay)
