"""`pifuzz lint`, `pifuzz compile`, `pifuzz fmt`: the language's command-line face.

Exit status: 0 clean, 1 when an error was reported (``lint --strict``: also a warning,
``fmt --check``: a file would change), 2 on a usage error (missing file, bad option).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from pifuzz_dsl.compiler.binding import DEFAULT_ALLOWED_PREFIXES
from pifuzz_dsl.compiler.compile import (
    CompileResult,
    canonical_json,
    compile_path,
    display_name,
)
from pifuzz_dsl.language.diagnostics import FORMATS, Diagnostic, render

FormatOpt = Annotated[
    str, typer.Option("--format", help=f"Diagnostics format: {', '.join(FORMATS)}.")
]
AllowOpt = Annotated[
    list[str] | None,
    typer.Option("--allow-adapter-module", metavar="PREFIX",
                 help="Also allow adapter modules under PREFIX (default: envs.)."),
]


def _usage(msg: str) -> typer.Exit:
    typer.echo(f"error: {msg}", err=True)
    return typer.Exit(2)


def _check_inputs(paths: list[Path], fmt: str | None = None) -> None:
    if fmt is not None and fmt not in FORMATS:
        raise _usage(f"unknown format {fmt!r}; choose one of {', '.join(FORMATS)}")
    for p in paths:
        if not p.exists():
            raise _usage(f"{p}: no such file")
        if not p.is_file():
            raise _usage(f"{p}: not a file")


def _prefixes(extra: list[str] | None) -> tuple[str, ...]:
    out = list(DEFAULT_ALLOWED_PREFIXES)
    for p in extra or []:
        out.append(p if p.endswith(".") else p + ".")
    return tuple(out)


def _emit(diags: list[Diagnostic], fmt: str, sources: dict[str, str], err: bool) -> None:
    if fmt in ("json", "sarif") or diags:
        text = render(diags, fmt, sources)
        if text:
            typer.echo(text, err=err)


def _counts(diags: list[Diagnostic]) -> tuple[int, int]:
    errors = sum(d.severity == "error" for d in diags)
    return errors, len(diags) - errors


def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def lint(
    specs: Annotated[list[Path], typer.Argument(help="The .relax files to check.")],
    fmt: FormatOpt = "full",
    strict: Annotated[bool, typer.Option("--strict", help="Exit 1 on warnings too.")] = False,
    allow: AllowOpt = None,
    dynamic: Annotated[bool, typer.Option(
        "--dynamic", help="Also run each operation on sampled states: the `harder when` "
        "order on the concrete states (RLX802), faults (RLX803), Definition 2 in the "
        "simulator (RLX801, RLX804, RLX805 notes).")]
    = False,
    policy: Annotated[str | None, typer.Option(
        "--policy", "-p", help="--dynamic: the policy under test, a witness on easier states "
        "(default: the spec's policy, if it loads).")] = None,
    samples: Annotated[int, typer.Option(
        "--samples", help="--dynamic: sampled states per spec.")] = 30,
    seed: Annotated[int, typer.Option("--seed", help="--dynamic: seed of the sampling.")] = 0,
    out: Annotated[Path | None, typer.Option(
        "--out", help="--dynamic: write the per-operation counts and every counterexample "
        "(both states, seed, actions) to this JSON file.")] = None,
) -> None:
    """Check .relax specs and print diagnostics (file:line:col: CODE message).

    With --dynamic, each spec that compiles is also checked against its adapter's
    simulator; that is sampling, so passing it is evidence, not a proof."""
    _check_inputs(specs, fmt)
    if dynamic and samples < 1:
        raise _usage("--samples must be at least 1")
    if dynamic and seed < 0:
        raise _usage("--seed must be non-negative")
    diags: list[Diagnostic] = []
    sources: dict[str, str] = {}
    reports: dict[str, object] = {}
    for p in specs:
        r = compile_path(p, allowed_prefixes=_prefixes(allow))
        file_diags = r.bag.sorted()
        if dynamic:
            file_diags = sorted(
                file_diags + _dynamic(p, r, policy, samples, seed, allow, fmt, reports),
                key=lambda d: (d.line, d.column, d.code, d.message),
            )
        diags += file_diags
        sources[r.file] = r.text or ""
    if dynamic and out is not None:
        import json

        try:
            out.write_text(json.dumps(reports, indent=2, sort_keys=True) + "\n", encoding="utf-8")
        except OSError as exc:
            raise _usage(f"{out}: cannot write: {exc.strerror or exc}") from None
    _emit(diags, fmt, sources, err=False)
    errors, warnings = _counts(diags)
    if fmt in ("full", "concise"):
        if diags:
            typer.echo(f"\nFound {_plural(errors, 'error')} and {_plural(warnings, 'warning')} "
                       f"in {_plural(len(specs), 'file')}.")
        else:
            typer.echo(f"All checks passed ({_plural(len(specs), 'file')}).")
    if errors or (strict and warnings):
        raise typer.Exit(1)


def _dynamic(path: Path, r: CompileResult, policy: str | None, samples: int, seed: int,
             allow: list[str] | None, fmt: str, reports: dict[str, object]) -> list[Diagnostic]:
    """The dynamic check of one compiled spec; its table goes to stderr for the machine
    formats, so that their stdout stays parseable."""
    from pifuzz_dsl.compiler import runtime
    from pifuzz_dsl.engine import dynamic_lint
    from pifuzz_dsl.engine.loading import LoadError, instantiate_adapter

    err = fmt not in ("full", "concise")
    if r.ir is None:
        typer.echo(f"{r.file}: not checked dynamically (it does not compile)", err=True)
        return []
    compiled = runtime.load_ir(r.ir, reprove=False)  # just compiled
    if not compiled.adapter:
        typer.echo(f"{r.file}: not checked dynamically (no adapter binding)", err=True)
        return []
    try:
        adapter = instantiate_adapter(compiled.adapter, compiled.adapter_kwargs,
                                      _prefixes(allow))
    except LoadError as exc:  # e.g. a schema-only binding: the static result stands
        typer.echo(f"{r.file}: not checked dynamically: {exc}", err=True)
        return []
    act, name = _dynamic_policy(policy, compiled, path, adapter, r.file)
    try:
        import torch

        torch.set_num_threads(1)
        report = dynamic_lint.check_operations(compiled, adapter, act, samples=samples,
                                               seed=seed, policy_name=name)
    except (AttributeError, NotImplementedError, TypeError) as exc:
        raise _usage(f"{r.file}: --dynamic: the adapter cannot run the check: {exc}") from None
    finally:
        adapter.close()
    reports[r.file] = report.to_json()
    for line in dynamic_lint.summary_lines(report, r.file):
        typer.echo(line, err=err)
    return dynamic_lint.diagnostics(report, r.file)


def _dynamic_policy(policy: str | None, compiled: object, path: Path, adapter: object,
                    file: str) -> tuple[object | None, str | None]:
    """The explicit --policy must load; the spec's own policy is used if it loads (a
    missing file is a note, not an error: the check still has random and searched runs)."""
    from pifuzz_dsl.policies import PolicyLoadError, load_policy

    source = policy
    if source is None and getattr(compiled, "policy", None):
        candidate = Path(compiled.policy)  # type: ignore[attr-defined]
        beside = path.resolve().parent / candidate
        source = str(candidate if candidate.exists() or candidate.is_absolute() or
                     not beside.exists() else beside)
    if source is None:
        return None, None
    try:
        loaded = load_policy(source, adapter.observation_space,  # type: ignore[attr-defined]
                             adapter.action_space)  # type: ignore[attr-defined]
    except PolicyLoadError as exc:
        if policy is not None:
            raise _usage(f"--policy: {exc}") from None
        typer.echo(f"{file}: the spec's policy does not load ({exc}); using none", err=True)
        return None, None
    return loaded.act, source


def default_output(spec: Path) -> Path:
    return Path("build") / f"{spec.stem}.json"


def compile_cmd(
    spec: Annotated[Path, typer.Argument(help="The .relax file to compile.")],
    output: Annotated[Path | None, typer.Option("-o", "--output",
                                                help="IR file (default build/<stem>.json).")]
    = None,
    fmt: FormatOpt = "full",
    allow: AllowOpt = None,
) -> None:
    """Compile a .relax spec to versioned JSON IR; prints a one-line summary."""
    _check_inputs([spec], fmt)
    r: CompileResult = compile_path(spec, allowed_prefixes=_prefixes(allow))
    diags = r.bag.sorted()
    if diags:
        _emit(diags, fmt, {r.file: r.text or ""}, err=True)
    if r.ir is None:
        errors, warnings = _counts(diags)
        typer.echo(f"{r.file}: not compiled ({_plural(errors, 'error')}, "
                   f"{_plural(warnings, 'warning')})", err=True)
        raise typer.Exit(1)
    out = output or default_output(spec)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(canonical_json(r.ir), encoding="utf-8")
    except OSError as exc:
        raise _usage(f"{out}: cannot write: {exc.strerror or exc}") from None
    ops = r.ir["operators"]
    n_relax = sum(o["direction"] == "relax" for o in ops)
    typer.echo(
        f"compiled {r.file} -> {display_name(out)}: domain {r.ir['domain']}, "
        f"{_plural(n_relax, 'relax')}, {_plural(len(ops) - n_relax, 'unrelax')} "
        f"({', '.join(o['name'] for o in ops)}), schema {r.ir['schema_version']}, "
        f"ir {r.ir['ir_hash'][:12]}"
    )


def fmt_cmd(
    specs: Annotated[list[Path], typer.Argument(help="The .relax files to format.")],
    check: Annotated[bool, typer.Option("--check",
                                        help="Do not write; exit 1 if a file would change.")]
    = False,
    fmt: FormatOpt = "full",
) -> None:
    """Rewrite .relax specs in the canonical layout (comments are kept)."""
    from pifuzz_dsl.language.formatter import format_source

    _check_inputs(specs, fmt)
    changed, failed = [], False
    for p in specs:
        name = display_name(p)
        result = format_source(p.read_bytes(), name)
        if result.text is None:
            _emit(result.diagnostics, fmt, {name: result.source or ""}, err=True)
            failed = True
            continue
        if result.text != result.source:
            changed.append(name)
            if not check:
                p.write_text(result.text, encoding="utf-8")
    for name in changed:
        typer.echo(f"{'would reformat' if check else 'reformatted'} {name}")
    if not changed and not failed:
        typer.echo(f"{_plural(len(specs), 'file')} already formatted")
    if failed or (check and changed):
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    """Add this module's commands to ``app``."""
    app.command("lint")(lint)
    app.command("compile")(compile_cmd)
    app.command("fmt")(fmt_cmd)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(0)
