"""`pifuzz retrain`: fine-tune an SB3 policy on a campaign's bug states (issue 16 §2).

The loop it closes: ``fuzz`` finds bugs, ``retrain`` trains on them
(``pifuzz_dsl.training``), ``regress`` on a fresh campaign measures what was fixed and
what regressed (docs/retraining.md). Exit 0 when the new policy and its record are
written, 2 on a user's mistake (one line on stderr naming the file, no traceback), 130 on
Ctrl-C (nothing but checkpoints written). Heavy imports happen inside the command.
"""

from __future__ import annotations

import json
import shlex
import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from pifuzz_dsl.cli.report_commands import _fail

EXIT_INTERRUPTED = 130

TRUST_HELP = (
    "Load the zip with SB3's own loader (keeps its saved hyper-parameters), which "
    "unpickles it and so RUNS CODE stored in the file. Only for files you trust; without "
    "it retrain reads the zip's JSON and weights only and rebuilds the model."
)


def _check_out(out: Path) -> str | None:
    if out.suffix != ".zip":
        return f"--out {out}: name a .zip file (an SB3 model; its record goes beside it as .json)"
    if out.is_dir():
        return f"--out {out}: is a folder; name a file"
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                return f"--out {out}: {parent} is a file, not a folder"
            break
    return None


SAME_ENVIRONMENT = ("domain", "env_id", "adapter", "variables")
"""The IR entries training depends on: the simulator, its binding and the state schema.
The operators, the ranking and the settings do not change what a start state is."""


def _other_spec(campaign: Path, recorded_hash: str | None, ir: dict[str, Any],
                spec: Path) -> str | None:
    """Why the campaign's states are not states of ``spec``'s environment (None: they are).

    The same IR hash is the same spec. A spec whose text changed since (a comment, an
    operator) still fits when it binds the same environment, adapter and state variables
    as the campaign's IR copy, which is compared entry by entry."""
    if recorded_hash is not None and recorded_hash == ir.get("ir_hash"):
        return None
    from pifuzz_dsl.engine.store import IR_FILE, StoreError, read_json_file

    path = campaign / IR_FILE
    try:
        recorded = read_json_file(path, "IR file")
    except StoreError as err:
        return str(err)
    if not isinstance(recorded, dict):
        return f"{path}: not a JSON object"
    for key in SAME_ENVIRONMENT:
        if recorded.get(key) != ir.get(key):
            shown = json.dumps(recorded.get(key))
            shown = shown if len(shown) <= 60 else shown[:57] + "..."
            return (f"{path}: the campaign was grown from another spec: its {key} is "
                    f"{shown}, {spec}'s differs; retrain on a campaign of this spec")
    return None


def retrain(
    spec: Annotated[Path, typer.Argument(help="The campaign's spec (.relax) or compiled IR.")],
    campaign: Annotated[Path, typer.Option("--campaign", help="A campaign folder of this "
                                           "spec (pifuzz fuzz --out DIR) whose bugs to train on.")],
    policy: Annotated[Path, typer.Option("--policy", "-p", help="The SB3 .zip (DQN or PPO) "
                                         "to continue training.")],
    steps: Annotated[int, typer.Option("--steps", help="Environment steps to train.", min=1)],
    out: Annotated[Path, typer.Option("--out", "-o", help="Where to write the new .zip; "
                                      "its evaluation record is written as OUT.json.")],
    share: Annotated[float, typer.Option("--share", min=0.0, max=1.0, help="Share of "
                                         "episodes started from the campaign's bug and "
                                         "witness states (the rest from the "
                                         "environment's initial states).")] = 0.5,
    oracle: Annotated[str | None, typer.Option("--oracle", help="Comma-separated oracles "
                                               "whose bug records to train on (default: "
                                               "all).")] = None,
    witnesses: Annotated[bool, typer.Option("--witnesses/--no-witnesses", help="Also start "
                                            "from each bug's witness state, under its "
                                            "seed.")] = True,
    seed: Annotated[int, typer.Option("--seed", min=0, help="Seed of training.")] = 0,
    learning_rate: Annotated[float, typer.Option("--learning-rate", min=0.0)] = 1e-4,
    exploration: Annotated[float, typer.Option("--exploration", min=0.0, max=1.0,
                                               help="DQN: constant epsilon.")] = 0.05,
    learning_starts: Annotated[int, typer.Option("--learning-starts", min=0,
                                                 help="DQN: steps before updates.")] = 1_000,
    n_envs: Annotated[int, typer.Option("--n-envs", min=1, help="Vectorised envs.")] = 1,
    checkpoint_every: Annotated[int, typer.Option("--checkpoint-every", min=0, help="Save "
                                                  "OUT_<steps>_steps.zip under "
                                                  "OUT's folder/_checkpoints every N steps "
                                                  "(0: none).")] = 0,
    eval_episodes: Annotated[int, typer.Option("--eval-episodes", min=1, help="Episodes of "
                                               "the evaluation of both policies.")] = 500,
    trust_pickle: Annotated[bool, typer.Option("--trust-pickle", help=TRUST_HELP)] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Fine-tune a stable-baselines3 policy on the bug states a campaign found.

    A share of training episodes starts from the campaign's bug states (and their
    witnesses), under the seeds they were found with; the rest start from the
    environment's own initial states. Writes OUT (.zip), OUT.json (an evaluation of the
    new and the original policy on the same episodes) and checkpoints. Then measure it on
    a fresh campaign: `pifuzz regress FRESH --policy OUT`. Loading the policy reads its
    JSON and weights only unless --trust-pickle (which runs code stored in the zip)."""
    from pifuzz_dsl.engine.loading import LoadError, load_adapter, load_spec_or_ir
    from pifuzz_dsl.engine.records import RecordError, StoreError, read_campaign_meta
    from pifuzz_dsl.policies import PolicyLoadError, load_policy
    from pifuzz_dsl.training import finetune
    from pifuzz_dsl.training.starts import StartsError, load_starts

    problem = _check_out(out)
    if problem:
        raise _fail(problem)
    if out.resolve() == policy.resolve():
        raise _fail(f"--out {out}: is the --policy file; write the new policy elsewhere")
    try:
        loaded = load_spec_or_ir(spec)
        meta = read_campaign_meta(campaign)
    except (LoadError, RecordError, StoreError) as err:
        raise _fail(str(err)) from None
    compiled = loaded.compiled
    problem = _other_spec(campaign, meta.spec.ir_hash, loaded.ir, spec)
    if problem:
        raise _fail(problem)
    oracles = [o.strip() for o in oracle.split(",") if o.strip()] if oracle else None

    def make_adapter() -> Any:
        return load_adapter(compiled.adapter, compiled.adapter_kwargs, loaded.gate)[0]

    try:
        adapter = make_adapter()
        _algo, _cls, _kw, _w, data = finetune.read_sb3_model(str(policy))
        finetune.check_spaces(str(policy), data, adapter)
        starts = load_starts(campaign, oracles=oracles, witnesses=witnesses)
    except (LoadError, PolicyLoadError, StartsError) as err:
        raise _fail(str(err)) from None

    err_console = Console(stderr=True, highlight=False)
    kinds = {k: sum(s.kind == k for s in starts) for k in ("bug", "witness")}
    err_console.print(f"retrain: {kinds['bug']} bug states, {kinds['witness']} witnesses "
                      f"from {campaign}; share {share}, {steps} steps", soft_wrap=True)
    config = finetune.FineTuneConfig(
        steps=steps, share=share, seed=seed, n_envs=n_envs, learning_rate=learning_rate,
        exploration=exploration, learning_starts=learning_starts,
        checkpoint_every=checkpoint_every, checkpoint_dir=out.parent / "_checkpoints")
    progress = Progress(TextColumn("retrain"), BarColumn(), MofNCompleteColumn(),
                        TimeElapsedColumn(), console=err_console, transient=True,
                        disable=quiet)
    task = progress.add_task("train", total=steps)
    try:
        with progress:
            result = finetune.fine_tune(
                str(policy), make_adapter, starts, config, out, trust_pickle=trust_pickle,
                progress=lambda done, total: progress.update(task, completed=done))
    except PolicyLoadError as err:
        raise _fail(str(err)) from None
    except KeyboardInterrupt:
        err_console.print("interrupted: the new policy was not written")
        raise typer.Exit(EXIT_INTERRUPTED) from None

    evaluations: dict[str, dict[str, Any]] = {}
    for name, source in (("retrained", out), ("original", policy)):
        try:
            pol = load_policy(str(source), adapter.observation_space, adapter.action_space,
                              trust_pickle=trust_pickle)
        except PolicyLoadError as err:
            raise _fail(str(err)) from None
        evaluations[name] = finetune.evaluate(adapter, pol.act, eval_episodes)
    adapter.close()
    record: dict[str, Any] = {
        "training_seconds": result.seconds,
        "timesteps": steps,
        **evaluations["retrained"],
        "original": {"policy": str(policy), **evaluations["original"]},
        "env": compiled.env_id or meta.spec.domain,
        "algorithm": result.algorithm,
        "retrained_from": str(policy),
        "campaign": {"folder": str(campaign), "master_seed": meta.master_seed,
                     "oracles": oracles or meta.oracles, "bug_starts": kinds["bug"],
                     "witness_starts": kinds["witness"]},
        "config": {"share": share, "seed": seed, "learning_rate": learning_rate,
                   "exploration": exploration, "learning_starts": learning_starts,
                   "n_envs": n_envs, "trust_pickle": trust_pickle},
        "checkpoints": result.checkpoints,
        "command": shlex.join(["pifuzz", *sys.argv[1:]]),
    }
    record_path = out.with_suffix(".json")
    try:
        record_path.write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    except OSError as err:
        raise _fail(f"cannot write {record_path} ({err.strerror or err})") from None
    console = Console(highlight=False)
    o, n = evaluations["original"], evaluations["retrained"]
    console.print(f"win rate {o['win_rate']:.3f} -> {n['win_rate']:.3f}, mean discounted "
                  f"return {o['mean_discounted_return']:.2f} -> "
                  f"{n['mean_discounted_return']:.2f} over {eval_episodes} episodes")
    console.print(f"policy: {out}\nrecord: {record_path}", soft_wrap=True)


def register(app: typer.Typer) -> None:
    """Add ``retrain`` to ``app``."""
    app.command("retrain")(retrain)
