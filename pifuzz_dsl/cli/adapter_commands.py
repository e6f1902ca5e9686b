"""`pifuzz check-adapter SPEC`: run the adapter contract on the adapter a spec names.

A new adapter is where a campaign's soundness is decided: the oracles trust that a state
and a seed fix a run, that views round-trip, that randomness is keyed. This command loads
the spec's adapter and policy as `pifuzz fuzz` does (the same trust rule, the same
loader) and runs the named checks of `pifuzz_dsl.engine.contract` on them, printing one
row per check. Exit 0 when no check failed (skipped ones are fine), 1 when one did, 2 on
a user's mistake (a missing spec, one that does not compile, an adapter or policy that
cannot be loaded), with one located line on stderr and no traceback.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from pifuzz_dsl.engine.contract import CHECKS, DEFAULT, QUICK, ContractReport, set_horizon

EXIT_FAILED = 1
EXIT_BAD_INPUT = 2

console = Console()
err_console = Console(stderr=True)

_STYLE = {"pass": "green", "fail": "bold red", "skip": "yellow"}


def _bad_input(message: str) -> typer.Exit:
    err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    return typer.Exit(EXIT_BAD_INPUT)


def _help() -> str:
    checks = "\n".join(f"* **{name}**: {meaning}." for name, meaning in CHECKS.items())
    return (
        "Check that the adapter a spec names keeps the adapter contract.\n\n"
        "The oracles' verdicts are only as sound as the adapter: each check below tests "
        "one rule of the protocol (pifuzz_dsl/engine/adapter.py) on states drawn with "
        "fixed seeds, and reports pass, fail or skipped with a one-line reason. A check "
        "an adapter cannot take part in (no set-typed variable, no batching, no search) "
        "is skipped. Runs use the spec's policy (or --policy), or with --no-policy a "
        "stand-in whose action is a function of the observation.\n\n"
        f"{checks}\n\n"
        "Exit 0: no check failed; 1: a check failed; 2: the spec, adapter or policy "
        "cannot be loaded.\n\n"
        "What runs as code: the adapter's module is imported (its code runs) under the "
        "same trust rule as `pifuzz fuzz` (docs/security.md). A stable-baselines3 zip is "
        "read as weights only, unless --trust-pickle, which unpickles it and so runs any "
        "code stored in the file; a pkg.module:callable policy is imported."
    )


def _spec_site(spec: Path, kind: str) -> str:
    """``file:line:col`` of the spec's ``adapter``/``policy`` line (else the file)."""
    from pifuzz_dsl.engine import loading

    try:
        return loading._decl_site(spec, kind)
    except Exception:  # a location is a courtesy; the message stands without it
        return str(spec)


def _located(spec: Path, kind: str, message: str) -> str:
    return message if message.startswith(str(spec)) else f"{_spec_site(spec, kind)}: {message}"


def _table(report: ContractReport, title: str) -> Table:
    table = Table(title=title, title_justify="left")
    table.add_column("check")
    table.add_column("result")
    table.add_column("reason", overflow="fold")
    table.add_column("s", justify="right")
    for r in report.results:
        table.add_row(r.name, f"[{_STYLE[r.status]}]{r.status}[/]", escape(r.reason),
                      f"{r.seconds:.2f}")
    return table


@dataclass(frozen=True)
class SpecAdapterFactory:
    """Builds the spec's adapter again, here or in a spawned process (plain data: the
    target, its keyword arguments, the trust context it was allowed by and the spec's
    horizon), for the ``fresh-adapter`` and ``fresh-process`` checks."""

    target: str
    kwargs: dict[str, Any] | None
    gate: Any
    horizon: int | None

    def __call__(self) -> Any:
        from pifuzz_dsl.engine.loading import load_adapter

        adapter, _ = load_adapter(self.target, self.kwargs, self.gate)
        if self.horizon:
            set_horizon(adapter, self.horizon)  # the spec's horizon, as `fuzz` runs it
        return adapter


@dataclass
class CheckTarget:
    """What `check-adapter` checks: the adapter a spec names, a way to build another like
    it (the spec's keyword arguments and horizon), and the policy whose runs compare."""

    target: str
    adapter: Any
    factory: Callable[[], Any]
    policy: Any = None
    policy_source: str | None = None


def load_target(spec: Path, *, policy: str | None = None, no_policy: bool = False,
                trust_pickle: bool = False, allowed: tuple[str, ...] = (),
                policy_allowed: tuple[str, ...] = ()) -> CheckTarget:
    """Spec, adapter (with a factory for a second one) and policy, loaded as `fuzz` loads
    them; a `LoadError` or `PolicyLoadError` for anything that cannot be. The spec's own
    policy is loaded unless ``no_policy`` (or ``policy`` names another)."""
    from pifuzz_dsl import trust
    from pifuzz_dsl.engine.loading import LoadError, load_spec_or_ir, spec_policy
    from pifuzz_dsl.policies import load_policy

    loaded = load_spec_or_ir(spec, allowed, policy_prefixes=policy_allowed)
    compiled = loaded.compiled
    gate = loaded.gate or trust.trust_of(allowed)
    horizon = int(compiled.settings.max_steps) if compiled.settings.max_steps else None

    build = SpecAdapterFactory(str(compiled.adapter), compiled.adapter_kwargs, gate, horizon)
    try:
        adapter = build()
    except LoadError as err:
        raise LoadError(_located(spec, "adapter", str(err))) from None
    source: str | None = None
    loaded_policy = None
    if not no_policy:
        if policy is not None:
            source, policy_gate = policy, trust.Trust()
        else:
            named = spec_policy(loaded)
            source, policy_gate = named if named is not None else (None, trust.Trust())
        if source is not None:
            import torch

            torch.set_num_threads(1)  # as `fuzz` runs it (and batch-independent sums)
            expected = None
            if trust.is_code_source(source) and not Path(source).is_file():
                expected = trust.resolve(source, "policy", policy_gate, None).sha256
            try:
                loaded_policy = load_policy(source, adapter.observation_space,
                                            adapter.action_space, trust_pickle=trust_pickle,
                                            gate=policy_gate, expected_sha256=expected)
            except Exception:
                adapter.close()
                raise
    return CheckTarget(str(compiled.adapter), adapter, build, loaded_policy, source)


def check_adapter_command(
    spec: Annotated[Path, typer.Argument(help="A .relax spec (or its compiled IR) naming "
                                         "the adapter to check.")],
    quick: Annotated[bool, typer.Option(
        "--quick", help=f"A small budget ({QUICK.states} drawn states, runs of at most "
        f"{QUICK.horizon} steps, {QUICK.views} views per state): seconds, for CI. Default: "
        f"{DEFAULT.states} states, {DEFAULT.horizon} steps, {DEFAULT.views} views.")] = False,
    json_out: Annotated[Path | None, typer.Option(
        "--json", help="Also write every check's result and reason as JSON to this file.")]
    = None,
    seed: Annotated[int, typer.Option(
        "--seed", help="Seed of every state, view and run the checks draw (same seed, same "
        "results).")] = 0,
    policy: Annotated[str | None, typer.Option(
        "--policy", "-p", help="The policy whose runs the checks compare (default: the "
        "spec's policy).")] = None,
    no_policy: Annotated[bool, typer.Option(
        "--no-policy", help="Check the adapter alone: runs use a stand-in policy keyed by "
        "the observation, and no model is loaded.")] = False,
    skip: Annotated[list[str] | None, typer.Option(
        "--skip", metavar="CHECK", help="Skip this check (repeatable): " + ", ".join(CHECKS)
        + ".")] = None,
    trust_pickle: Annotated[bool, typer.Option(
        "--trust-pickle", help="Load a stable-baselines3 zip with SB3's own loader, which "
        "unpickles it and so runs any code stored in the file.")] = False,
    allow_adapter_module: Annotated[list[str] | None, typer.Option(
        "--allow-adapter-module", metavar="PREFIX", help="Also import adapters from modules "
        "under this prefix (importing runs the module's code). Repeatable.")] = None,
    allow_policy_module: Annotated[list[str] | None, typer.Option(
        "--allow-policy-module", metavar="PREFIX", help="Also import a spec's "
        "pkg.module:callable policy from modules under this prefix. Repeatable.")] = None,
) -> None:
    from pifuzz_dsl import trust
    from pifuzz_dsl.engine.contract import check_adapter
    from pifuzz_dsl.engine.loading import LoadError
    from pifuzz_dsl.policies import PolicyLoadError

    for name in skip or ():
        if name not in CHECKS:
            raise _bad_input(f"--skip {name!r}: no such check; choose from {', '.join(CHECKS)}")
    if seed < 0:
        raise _bad_input("--seed must be non-negative")
    if no_policy and policy is not None:
        raise _bad_input("--policy and --no-policy exclude each other")
    if json_out is not None and json_out.is_dir():
        raise _bad_input(f"--json {json_out}: is a folder; name a file")
    allowed = tuple(allow_adapter_module or ())
    policy_allowed = tuple(allow_policy_module or ())
    try:
        for flag, given in (("--allow-adapter-module", allowed),
                            ("--allow-policy-module", policy_allowed)):
            for prefix in given:
                trust.normalize_prefix(prefix, flag)
        parts = load_target(spec, policy=policy, no_policy=no_policy, trust_pickle=trust_pickle,
                            allowed=allowed, policy_allowed=policy_allowed)
    except (LoadError, trust.TrustError) as err:
        raise _bad_input(str(err)) from None
    except PolicyLoadError as err:
        raise _bad_input(_located(spec, "policy", str(err)) if policy is None else str(err)) \
            from None
    adapter = parts.adapter
    budget = QUICK if quick else DEFAULT
    status = err_console.status("", spinner="dots")
    status.start()

    def started(name: str) -> None:
        status.update(f"check-adapter: {name} …")

    try:
        report = check_adapter(adapter, factory=parts.factory, policy=parts.policy,
                               budget=budget, seed=seed, skip=tuple(skip or ()),
                               on_start=started)
    finally:
        status.stop()
        adapter.close()
    target = parts.target
    who = parts.policy_source or "a stand-in policy keyed by the observation"
    console.print(_table(report, f"pifuzz check-adapter {spec} — {target}, {budget.name} "
                                 f"budget, policy: {who}"))
    counts = {s: sum(r.status == s for r in report.results) for s in ("pass", "fail", "skip")}
    console.print(f"{counts['pass']} passed, {counts['fail']} failed, {counts['skip']} skipped "
                  f"in {report.seconds:.1f} s", highlight=False)
    if json_out is not None:
        data = {"spec": str(spec), "adapter": target, "policy": parts.policy_source,
                **report.to_json()}
        try:
            json_out.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
        except OSError as err:
            raise _bad_input(f"--json {json_out}: cannot write: {err.strerror or err}") \
                from None
    if not report.ok:
        raise typer.Exit(EXIT_FAILED)


def register(app: typer.Typer) -> None:
    """Add ``check-adapter`` to ``app``."""
    app.command("check-adapter", help=_help())(check_adapter_command)
