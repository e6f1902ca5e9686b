"""`pifuzz regress`: re-judge a finished campaign's bugs and pool states with a policy.

For policy CI: did the new version fix the recorded bugs, and does it now fail where the
old one won? The command only reads the campaign folder (like ``replay``), runs no
fuzzer and draws no new candidate; the verdict rules are in
``pifuzz_dsl.engine.regress``. Exit 0 when every judged bug is fixed and no pool state
regressed, 1 otherwise, 2 on a user's mistake (one line on stderr, no traceback). Heavy
imports (torch through the policy loader) happen inside the command.
"""

from __future__ import annotations

from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from pifuzz_dsl.cli.report_commands import TRUST_PICKLE_HELP, _fail, _meta
from pifuzz_dsl.engine import regress as engine

EXIT_FAILING = 1
EXIT_INTERRUPTED = 130

POLICY_HELP = (
    "The policy to re-judge with (default: the campaign's own, checked against its "
    "recorded sha256 before it is loaded): a stable-baselines3 .zip, a TorchScript file, "
    "or pkg.module:callable / file.py:callable (imports that module, which runs its code; "
    "a policy named here is trusted because you name it, see docs/security.md)."
)


def open_target(campaign: Path, policy: str | None, **kwargs: object) -> engine.RegressTarget:
    """The campaign opened for re-judging (a seam: tests substitute their own domain)."""
    return engine.open_target(campaign, policy, **kwargs)  # type: ignore[arg-type]


def _output_problem(flag: str, path: Path | None) -> str | None:
    if path is None:
        return None
    if path.is_dir():
        return f"{flag} {path}: is a folder; name a file"
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                return f"{flag} {path}: {parent} is a file, not a folder"
            break
    return None


def regress(
    campaign: Annotated[Path, typer.Argument(help="A campaign folder (pifuzz fuzz --out DIR).")],
    policy: Annotated[str | None, typer.Option("--policy", "-p", help=POLICY_HELP)] = None,
    json_out: Annotated[
        Path | None,
        typer.Option("--json", help="Write the counts, a per-oracle breakdown and every "
                     "record's result as JSON to this file."),
    ] = None,
    junit_xml: Annotated[
        Path | None,
        typer.Option("--junit-xml", help="Write JUnit XML: one test case per bug (a failure "
                     "when it still fails) and per regressed pool state."),
    ] = None,
    workers: Annotated[
        int,
        typer.Option("--workers", help="Compute the runs in this many spawned worker "
                     "processes (0: in this process). The verdicts do not depend on it."),
    ] = 0,
    oracle: Annotated[
        str | None,
        typer.Option("--oracle", help="Comma-separated oracles whose bugs to re-judge "
                     "(default: all; e.g. leave out failureseedbug, whose reports include "
                     "unavoidable failures that no policy fixes). Pool states are always "
                     "re-judged."),
    ] = None,
    step_timeout: Annotated[
        float,
        typer.Option("--step-timeout", help="Seconds per step of the horizon a run may take "
                     "before it counts as hung (an error); 0 turns it off."),
    ] = 10.0,
    trust_pickle: Annotated[bool, typer.Option("--trust-pickle", help=TRUST_PICKLE_HELP)] = False,
    allow_adapter_module: Annotated[
        list[str] | None,
        typer.Option("--allow-adapter-module", metavar="PREFIX",
                     help="Also import the campaign's adapter from modules under this prefix "
                     "(docs/security.md). Repeatable."),
    ] = None,
    allow_policy_module: Annotated[
        list[str] | None,
        typer.Option("--allow-policy-module", metavar="PREFIX",
                     help="Also import the campaign's recorded pkg.module:callable policy "
                     "from modules under this prefix (docs/security.md). Repeatable."),
    ] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Re-judge a finished campaign with another policy (default: its own), on the same
    states and seeds, without fuzzing.

    Every unique bug is *fixed* (the policy now wins where the campaign's failed, and a
    witness the campaign's policy won is still won; P_φ-bugs are re-estimated on their
    recorded seeds) or *still failing*. Every pool state the campaign's policy won under
    its seed is *clean* or a *new failure* (a regression; with exhaustive search, whether
    it was avoidable). Exit 0 when nothing still fails and nothing regressed, 1 otherwise,
    2 on bad input."""
    import torch

    from pifuzz_dsl import trust
    from pifuzz_dsl.engine.loading import LoadError
    from pifuzz_dsl.engine.oracles import ORACLE_NAMES
    from pifuzz_dsl.policies.base import PolicyCallError
    from pifuzz_dsl.reports.bug_replay import ReplayUsageError, check_policy_file
    from pifuzz_dsl.reports.regress_report import (
        bug_table,
        failure_lines,
        state_table,
        verdict_line,
        write_json,
        write_junit,
    )

    if workers < 0:
        raise _fail("--workers must be 0 or more")
    if step_timeout < 0:
        raise _fail("--step-timeout must be 0 (off) or positive")
    oracles: list[str] | None = None
    if oracle is not None:
        oracles = [o.strip().lower() for o in oracle.split(",") if o.strip()]
        unknown = [o for o in oracles if o not in ORACLE_NAMES]
        if unknown or not oracles:
            raise _fail(f"--oracle {oracle!r}: choose from {', '.join(ORACLE_NAMES)}")
    for flag, path in (("--json", json_out), ("--junit-xml", junit_xml)):
        if (problem := _output_problem(flag, path)) is not None:
            raise _fail(problem)
    if json_out is not None and junit_xml is not None \
            and json_out.resolve() == junit_xml.resolve():
        raise _fail("--json and --junit-xml name the same file")
    try:
        for flag, given in (("--allow-adapter-module", allow_adapter_module or ()),
                            ("--allow-policy-module", allow_policy_module or ())):
            for prefix in given:
                trust.normalize_prefix(prefix, flag)
    except trust.TrustError as err:
        raise _fail(str(err)) from None

    torch.set_num_threads(1)  # as `pifuzz fuzz` does: threads only fight on small batches
    err_console = Console(stderr=True, highlight=False)
    try:
        if policy is None:
            # As `pifuzz replay`: the recorded policy's file is hashed before it is loaded.
            note = check_policy_file(campaign, _meta(campaign))
            if note:
                err_console.print(f"[yellow]note:[/] {escape(note)}", soft_wrap=True)
        target = open_target(
            campaign, policy, trust_pickle=trust_pickle,
            adapter_prefixes=tuple(allow_adapter_module or ()),
            policy_prefixes=tuple(allow_policy_module or ()),
            step_timeout=step_timeout or None)
    except (LoadError, ReplayUsageError) as err:
        raise _fail(str(err)) from None
    try:
        records = engine.read_records(campaign, oracles)
    except engine.RegressInputError as err:
        target.close()
        raise _fail(str(err)) from None

    progress = Progress(
        TextColumn("regress {task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=err_console,
        transient=True,
        disable=quiet,
    )
    tasks: dict[str, int] = {}

    def on_progress(phase: str, done: int, total: int) -> None:
        if phase not in tasks:
            tasks[phase] = progress.add_task(phase, total=total)
        progress.update(tasks[phase], completed=done, total=total)

    runner = None
    try:
        with progress:
            runner = target.runner(workers)
            report = engine.regress_campaign(
                campaign, records, target.adapter, runner,
                truncation=target.compiled.settings.truncation,
                policy=target.policy_info, campaign_policy=target.campaign_policy,
                oracle_filter=oracles, progress=on_progress)
    except PolicyCallError as err:
        raise _fail(f"{err}; the policy cannot be re-judged") from None
    except KeyboardInterrupt:
        err_console.print("interrupted: nothing written (regress only reads the campaign)")
        raise typer.Exit(EXIT_INTERRUPTED) from None
    except BrokenProcessPool:
        raise _fail("a worker process died while computing the runs; try --workers 0") \
            from None
    finally:
        if runner is not None:
            runner.close()
        target.close()

    try:
        if json_out is not None:
            write_json(report, json_out)
        if junit_xml is not None:
            write_junit(report, junit_xml)
    except OSError as err:
        raise _fail(f"cannot write the results ({err.strerror or err})") from None

    console = Console(highlight=False)
    for note in report.notes:
        console.print(f"[yellow]note:[/] {escape(note)}", soft_wrap=True)
    if policy is not None and report.own_policy:
        console.print("[yellow]note:[/] --policy has the campaign's own sha256: this "
                      "re-judges the campaign's policy", soft_wrap=True)
    if report.bugs_judged:
        console.print(bug_table(report))
    else:
        console.print("no unique bug records to re-judge"
                      + (f" for --oracle {oracle}" if oracle else ""))
    console.print(state_table(report))
    for line in failure_lines(report):
        console.print(escape(line), soft_wrap=True)
    console.print(escape(verdict_line(report)), soft_wrap=True)
    for flag, path in (("json", json_out), ("junit", junit_xml)):
        if path is not None:
            console.print(f"{flag}: {escape(str(path))}", soft_wrap=True)
    if not report.passed:
        raise typer.Exit(EXIT_FAILING)


def register(app: typer.Typer) -> None:
    """Add ``regress`` to ``app``."""
    app.command("regress")(regress)
