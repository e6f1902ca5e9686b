"""`pifuzz fuzz`: run a campaign with a live progress display, keep everything found."""

from __future__ import annotations

import signal
import time
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.live import Live
from rich.markup import escape
from rich.table import Table

from pifuzz_dsl import trust
from pifuzz_dsl.compiler.settings import parse_setting_overrides
from pifuzz_dsl.engine.builder import BuildError, CampaignRequest, build
from pifuzz_dsl.engine.campaign import Progress
from pifuzz_dsl.engine.executors import ExecutorError, import_ray
from pifuzz_dsl.engine.oracles import ORACLE_NAMES
from pifuzz_dsl.engine.preflight import CHECKS
from pifuzz_dsl.policies import POLICY_HELP, TRUST_PICKLE_HELP
from pifuzz_dsl.policies.base import PolicyCallError

console = Console()
err_console = Console(stderr=True)


class _StopNow(BaseException):
    """A second Ctrl-C (or SIGTERM) during a graceful stop. A BaseException, like
    KeyboardInterrupt, so that the oracles' handler of environment faults (which records
    an ``Exception`` and goes on) lets it through."""


def fail(message: str) -> typer.Exit:
    # Escaped: messages quote paths and settings such as `[tool.pifuzz]`, not markup.
    err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    return typer.Exit(2)


def _out_problem(out: Path) -> str | None:
    """Why ``--out`` cannot become the campaign folder, found before any work is done."""
    if out.exists() and not out.is_dir():
        return f"--out {out}: exists and is not a folder; name a new or empty folder"
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                return f"--out {out}: {parent} is a file, not a folder"
            break
    return None


def _progress_table(p: Progress, limit: str) -> Table:
    table = Table(title=f"pifuzz fuzz — {limit}", title_justify="left", expand=False)
    table.add_column("pool", justify="right")
    table.add_column("trials", justify="right")
    table.add_column("elapsed", justify="right")
    table.add_column("rollouts/s", justify="right")
    table.add_column("rejections", justify="left")
    rejected = ", ".join(f"{k} {v}" for k, v in sorted(p.rejections.items())) or "none"
    table.add_row(
        str(p.pool_size),
        str(p.trials),
        f"{p.elapsed_s:,.0f} s",
        f"{p.rollouts_per_s:,.0f}",
        rejected,
    )
    bugs = Table(show_header=True, expand=False)
    bugs.add_column("oracle")
    bugs.add_column("bugs", justify="right")
    bugs.add_column("unique", justify="right")
    for name, tally in p.oracles.items():
        bugs.add_row(name, str(tally.bugs), str(tally.unique_bugs))
    outer = Table.grid()
    outer.add_row(table)
    outer.add_row(bugs)
    return outer


def summary_table(summary: dict[str, Any]) -> Table:
    table = Table(title="bugs found", title_justify="left")
    table.add_column("oracle")
    table.add_column("bugs", justify="right")
    table.add_column("unique bugs", justify="right")
    table.add_column("flagged states", justify="right")
    table.add_column("s / state", justify="right")
    for name, tally in summary["oracles"].items():
        per_state = tally["seconds_per_state"]
        table.add_row(
            name,
            str(tally["bugs"]),
            str(tally["unique_bugs"]),
            str(tally["flagged_states"]),
            "-" if per_state is None else f"{per_state:.4f}",
        )
    return table


def fuzz(
    spec: Annotated[
        Path | None,
        typer.Argument(
            help="A .relax spec (compiled on the fly) or its IR (.json). With --resume: "
            "optional (default: the campaign's IR copy), and it must be the same spec."
        ),
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="New folder for the campaign's records.")
    ] = None,
    resume: Annotated[
        Path | None,
        typer.Option(
            "--resume",
            help="Continue the stopped or killed campaign in this folder (same spec, policy "
            "and seed); --pool-size is the total, --time-limit this session's; without "
            "them the campaign's own limits are kept (its time limit for all sessions).",
        ),
    ] = None,
    step_timeout: Annotated[
        float,
        typer.Option(
            "--step-timeout",
            help="Seconds per step of the horizon a rollout may take before it counts as "
            "hung (recorded in errors.jsonl, the campaign goes on); 0 turns it off.",
        ),
    ] = 10.0,
    no_preflight: Annotated[
        bool, typer.Option("--no-preflight", help="Skip the health checks before fuzzing.")
    ] = False,
    skip_check: Annotated[
        list[str] | None,
        typer.Option("--skip-check", help="Skip one health check: " + ", ".join(CHECKS) + "."),
    ] = None,
    policy: Annotated[
        str | None,
        typer.Option("--policy", "-p", help=POLICY_HELP + " Default: the spec's policy."),
    ] = None,
    oracle: Annotated[
        str | None,
        typer.Option(
            "--oracle",
            help="Comma-separated oracles to run (default: every oracle the adapter supports): "
            + ", ".join(ORACLE_NAMES)
            + ".",
        ),
    ] = None,
    time_limit: Annotated[
        float | None, typer.Option("--time-limit", help="Stop after this many seconds.")
    ] = None,
    pool_size: Annotated[
        int | None, typer.Option("--pool-size", help="Stop when the pool holds this many states.")
    ] = None,
    seed: Annotated[
        int | None, typer.Option("--seed", help="Master seed: same seed, same bugs (default 0).")
    ] = None,
    plain: Annotated[
        bool,
        typer.Option("--plain", help="One rollout at a time (no batching); same verdicts, slower."),
    ] = False,
    record_duplicates: Annotated[
        bool,
        typer.Option(
            "--record-duplicates",
            help="Also write a bug record for each MMSeedBugExt candidate that realises a "
            "state already judged for the pool state (a duplicate; by default they are "
            "counted in summary.json, not written, and not rolled out again). A resumed "
            "campaign keeps the setting it started with.",
        ),
    ] = False,
    fixed_threshold: Annotated[
        bool,
        typer.Option(
            "--fixed-threshold",
            help="Keep the spec's DIV_THRESH for the whole campaign. By default it is the "
            "starting threshold and shrinks (x0.8 after 1,000 trials that added < 5 %, down "
            "to DIV_THRESH/16) so the pool keeps growing (docs/pool.md). A resumed "
            "campaign keeps the rule it started with.",
        ),
    ] = False,
    trust_pickle: Annotated[bool, typer.Option("--trust-pickle", help=TRUST_PICKLE_HELP)] = False,
    allow_adapter_module: Annotated[
        list[str] | None,
        typer.Option(
            "--allow-adapter-module",
            metavar="PREFIX",
            help="Also import adapters from modules under this prefix (importing runs the "
            "module's code; see docs/security.md). Repeatable.",
        ),
    ] = None,
    allow_policy_module: Annotated[
        list[str] | None,
        typer.Option(
            "--allow-policy-module",
            metavar="PREFIX",
            help="Also import a spec's pkg.module:callable policy from modules under this "
            "prefix (importing runs the module's code; see docs/security.md). Repeatable.",
        ),
    ] = None,
    workers: Annotated[
        int,
        typer.Option(
            "--workers",
            help="Judge pool states in this many worker processes (0: in this process). "
            "The bugs do not depend on it.",
        ),
    ] = 0,
    executor_name: Annotated[
        str | None,
        typer.Option(
            "--executor",
            help="Where oracles run: serial (this process), process (--workers spawned "
            "processes) or ray (--workers Ray actors; pip install 'pifuzz_dsl[ray]'). "
            "Default: process if --workers is given, else serial; process and ray without "
            "--workers use 2. The bugs do not depend on it.",
        ),
    ] = None,
    address: Annotated[
        str | None,
        typer.Option(
            "--address",
            help="With --executor ray: join this Ray cluster (auto or HOST:PORT) instead of "
            "starting a local one.",
        ),
    ] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No live progress display.")] = False,
    alpha: Annotated[
        float | None,
        typer.Option(
            "--alpha",
            help="Significance level of mmbugsound, in (0, 1); overrides the spec's `alpha`.",
        ),
    ] = None,
    set_setting: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            metavar="NAME=VALUE",
            help="Replace one setting of the spec's `fuzz` block for this campaign, e.g. "
            "--set pol_prob=0 --set div_thresh=0 (checked by the spec's own rules; the "
            "campaign's spec.ir.json holds the settings it ran with, so --resume keeps "
            "them). Repeatable; not with --resume.",
        ),
    ] = None,
) -> None:
    """Fuzz a policy: grow a pool of diverse test states and judge each with the oracles.

    Stops at --time-limit, --pool-size, or Ctrl-C (a graceful stop after the state being
    judged, keeping every record; a second Ctrl-C stops at once and drops that state).
    Without either limit it runs until interrupted. The folder --out receives campaign.json,
    spec.ir.json, pool.jsonl, bugs.jsonl and summary.json, written as they are found.

    What runs as code: a stable-baselines3 zip is read as weights only, unless
    --trust-pickle, which unpickles it and so runs any code stored in the file. Python
    code is imported only from pifuzz's own packages, from what you name here (--policy,
    --allow-adapter-module, --allow-policy-module, or [tool.pifuzz] in the project's
    pyproject.toml), and from .py files inside the spec's own folder that the spec names
    by a relative path; code a campaign folder names (--resume) must also have its
    recorded sha256. Anything else is refused with exit 2. See docs/security.md.
    """
    import torch

    torch.set_num_threads(1)
    if pool_size is not None and pool_size < 1:
        raise fail("--pool-size must be at least 1")
    if time_limit is not None and time_limit <= 0:
        raise fail("--time-limit must be positive")
    if seed is not None and seed < 0:
        raise fail("--seed must be non-negative")
    if step_timeout < 0:
        raise fail("--step-timeout must be 0 (off) or positive")
    if resume is None and (spec is None or out is None):
        raise fail("give a spec and --out FOLDER, or --resume FOLDER")
    if resume is not None and out is not None and out.resolve() != resume.resolve():
        raise fail("--out and --resume name different folders; --resume alone is enough")
    skipped = set(skip_check or ())
    for name in sorted(skipped - set(CHECKS)):
        raise fail(f"unknown --skip-check {name!r}; choose from {', '.join(CHECKS)}")
    if workers < 0:
        raise fail("--workers must be 0 or more")
    executor_name = executor_name or ("process" if workers else "serial")
    if executor_name not in ("serial", "process", "ray"):
        raise fail(f"unknown --executor {executor_name!r}; choose serial, process or ray")
    if executor_name != "serial" and not workers:
        workers = 2
    if address is not None and executor_name != "ray":
        raise fail("--address needs --executor ray")
    if executor_name == "ray":
        try:
            import_ray()
        except ExecutorError as err:
            raise fail(str(err)) from None
    if alpha is not None and not 0.0 < alpha < 1.0:
        raise fail("--alpha must lie strictly between 0 and 1")
    if set_setting and resume is not None:
        raise fail("--set starts a campaign; a resumed one keeps the settings it ran with")
    try:
        overrides = parse_setting_overrides(set_setting or [])
    except ValueError as err:
        raise fail(str(err)) from None
    if resume is None and out is not None and (problem := _out_problem(out)) is not None:
        raise fail(problem)
    # The user's own grants for this run; a campaign's recorded allow-lists grant nothing.
    allowed = tuple(allow_adapter_module or ())
    policy_allowed = tuple(allow_policy_module or ())
    try:
        for flag, given in (("--allow-adapter-module", allowed),
                            ("--allow-policy-module", policy_allowed)):
            for prefix in given:
                trust.normalize_prefix(prefix, flag)
    except trust.TrustError as err:
        raise fail(str(err)) from None
    request = CampaignRequest(
        spec=spec, out=out, resume=resume, policy=policy,
        oracles=oracle.split(",") if oracle else None, seed=seed, time_limit=time_limit,
        pool_size=pool_size, plain=plain, alpha=alpha, step_timeout=step_timeout,
        preflight=not no_preflight, skip_checks=frozenset(skipped), trust_pickle=trust_pickle,
        adapter_prefixes=allowed, policy_prefixes=policy_allowed, executor=executor_name,
        workers=workers, address=address,
        settings_overrides=overrides,
        options_extra={"record_duplicates": record_duplicates,
                       "diversity": "fixed" if fixed_threshold else "adaptive"})

    def on_note(note: str) -> None:
        err_console.print(f"note: {escape(note)}", highlight=False, soft_wrap=True)

    try:
        built = build(request, on_note)
    except BuildError as err:
        raise fail(str(err)) from None
    campaign, store, adapter, executor = (built.campaign, built.store, built.adapter,
                                          built.executor)
    out = built.out
    limit = " · ".join(
        part
        for part in (
            f"time limit {time_limit:g} s" if time_limit else "",
            f"pool size {pool_size}" if pool_size else "",
            "Ctrl-C stops and keeps everything",
        )
        if part
    )

    # Set once the campaign has stopped: from then on a second signal has nothing left to
    # cut short (closing files, printing the summary), so the command ends as after one.
    winding_down = False
    signalled = False

    def on_signal(signum: int, _frame: object) -> None:
        nonlocal signalled
        signalled = True
        if winding_down:
            return
        if campaign.stop_requested:
            raise _StopNow  # a second signal: do not wait for the state being judged
        campaign.request_stop("interrupted" if signum == signal.SIGINT else "terminated")
        err_console.print(
            "stopping after the state being judged (a Box2D state can take minutes); "
            "Ctrl-C again stops at once and drops only that state",
            highlight=False,
            soft_wrap=True,
        )

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        stopped_at_once = False
        try:
            if quiet or not console.is_terminal:
                last = [0.0]

                def on_progress(p: Progress) -> None:
                    now = time.monotonic()
                    if not quiet and now - last[0] > 10:
                        last[0] = now
                        # unique bugs: a duplicate (the same bug again) is no news
                        bugs = sum(t.unique_bugs for t in p.oracles.values())
                        console.print(
                            f"pool {p.pool_size}  trials {p.trials}  {p.elapsed_s:.0f} s  "
                            f"{p.rollouts_per_s:,.0f} rollouts/s  unique bugs {bugs}",
                            highlight=False,
                        )

                summary = campaign.run(on_progress)
                winding_down = True
            else:
                with Live(console=console, refresh_per_second=4, transient=False) as live:
                    last = [0.0]

                    def on_live(p: Progress) -> None:
                        now = time.monotonic()
                        if now - last[0] > 0.25:
                            last[0] = now
                            live.update(_progress_table(p, limit))

                    summary = campaign.run(on_live)
                    winding_down = True
                    live.update(_progress_table(campaign.progress(), limit))
        except (PolicyCallError, ExecutorError) as err:
            # Every record written so far is kept; the message names the policy or the workers.
            raise fail(f"{err}; the campaign stopped (continue it with --resume {out})") from None
        except _StopNow:
            stopped_at_once = True
            err_console.print(
                f"stopped at once: every finished record is kept in {out}; the state being "
                f"judged was dropped (pifuzz fuzz --resume {out} judges it again)",
                highlight=False,
                soft_wrap=True,
            )
            raise typer.Exit(130) from None
        finally:
            winding_down = True
            if executor is not None:
                executor.close(wait=not stopped_at_once)
            if store is not None:
                store.close()
            adapter.close()
        console.print(summary_table(summary))
        console.print(
            f"pool {summary['pool_size']} states, {summary['trials']} trials, "
            f"{summary['rollouts']:,} rollouts in {summary['elapsed_s']:.1f} s "
            f"(stopped by {summary['stopped_by']}); records in {out}/",
            highlight=False,
        )
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if signalled:
            # The process is only ending now, and the interpreter's shutdown with torch
            # loaded takes a moment, in which another Ctrl-C would end it as an uncaught
            # KeyboardInterrupt (exit -2): the user's stop is already done, so ignore it.
            # (A Python-level handler would not do: shutdown resets those to the default.)
            signal.signal(signal.SIGINT, signal.SIG_IGN)


def register(app: typer.Typer) -> None:
    app.command("fuzz")(fuzz)
