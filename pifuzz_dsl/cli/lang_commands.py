"""`pifuzz lint`, `pifuzz compile`, `pifuzz fmt`: the language's command-line face.

Exit status: 0 clean, 1 when an error was reported (``lint --strict``: also a warning
that no ``# pifuzz: allow`` suppresses, ``fmt --check``: a file would change), 2 on a
usage error (bad option, or an input that is missing, not a regular file, or too large).
Every file is read through ``inputs.read_input_file``, so a FIFO, a directory or
``/dev/zero`` is refused at once instead of hanging; a bad input is reported and the
other files are still processed, and the exit status is 2 at the end.
"""

from __future__ import annotations

import sys
from collections import Counter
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
from pifuzz_dsl.inputs import InputFileError, read_input_file
from pifuzz_dsl.language.diagnostics import FORMATS, Diagnostic, render
from pifuzz_dsl.language.limits import MAX_SOURCE_BYTES
from pifuzz_dsl.language.suppress import apply_suppressions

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


def _check_format(fmt: str) -> None:
    if fmt not in FORMATS:
        raise _usage(f"unknown format {fmt!r}; choose one of {', '.join(FORMATS)}")


def _bad_input(exc: InputFileError) -> None:
    """Report an input that cannot be read; the command goes on with the other files."""
    typer.echo(f"error: {exc}", err=True)


def _by_position(d: Diagnostic) -> tuple[int, int, str, str]:
    return (d.line, d.column, d.code, d.message)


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


def _counts(diags: list[Diagnostic]) -> tuple[int, int, int]:
    """(errors, warnings, notes) among the diagnostics that are not suppressed."""
    shown = [d for d in diags if not d.suppressed]
    errors = sum(d.severity == "error" for d in shown)
    notes = sum(d.severity == "note" for d in shown)
    return errors, len(shown) - errors - notes, notes


def _count_text(diags: list[Diagnostic], sep: str = " and ") -> str:
    errors, warnings, notes = _counts(diags)
    parts = [_plural(errors, "error"), _plural(warnings, "warning")]
    if notes:
        return f"{parts[0]}, {parts[1]}{sep}{_plural(notes, 'note')}"
    return sep.join(parts)


def _suppressed_text(diags: list[Diagnostic]) -> str:
    """``; 3 suppressed (RLX503 x2, RLX701)``, or nothing when none was suppressed."""
    counts = Counter(d.code for d in diags if d.suppressed)
    if not counts:
        return ""
    codes = ", ".join(code if n == 1 else f"{code} x{n}" for code, n in sorted(counts.items()))
    return f"; {sum(counts.values())} suppressed ({codes})"


def _plural(n: int, word: str) -> str:
    ending = "es" if word.endswith(("s", "x")) else "s"  # 3 unrelaxes, not 3 unrelaxs
    return f"{n} {word}{'' if n == 1 else ending}"


def lint(
    specs: Annotated[list[Path], typer.Argument(help="The .relax files to check.")],
    fmt: FormatOpt = "full",
    strict: Annotated[bool, typer.Option(
        "--strict", help="Exit 1 on warnings too (not on suppressed ones).")] = False,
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
    _check_format(fmt)
    if dynamic and samples < 1:
        raise _usage("--samples must be at least 1")
    if dynamic and seed < 0:
        raise _usage("--seed must be non-negative")
    diags: list[Diagnostic] = []  # suppressed ones included, marked
    sources: dict[str, str] = {}
    reports: dict[str, object] = {}
    unreadable = 0
    for p in specs:
        try:
            r = compile_path(p, allowed_prefixes=_prefixes(allow))
        except InputFileError as exc:
            _bad_input(exc)
            unreadable += 1
            continue
        extra: list[Diagnostic] = []
        if dynamic:
            extra = _dynamic(p, r, policy, samples, seed, allow, fmt, reports)
            extra = apply_suppressions(r.bag, r.suppressions, extra=extra)
        diags += sorted(r.bag.items + r.bag.suppressed + extra, key=_by_position)
        sources[r.file] = r.text or ""
    if dynamic and out is not None:
        import json

        try:
            out.write_text(json.dumps(reports, indent=2, sort_keys=True) + "\n", encoding="utf-8")
        except OSError as exc:
            raise _usage(f"{out}: cannot write: {exc.strerror or exc}") from None
    _emit(diags, fmt, sources, err=False)
    errors, warnings, notes = _counts(diags)
    checked = _plural(len(specs) - unreadable, "file")
    if fmt in ("full", "concise") and len(specs) > unreadable:
        if errors or warnings or notes:
            typer.echo(f"\nFound {_count_text(diags)} in {checked}{_suppressed_text(diags)}.")
        else:
            typer.echo(f"All checks passed ({checked}){_suppressed_text(diags)}.")
    if unreadable:
        typer.echo(f"{_plural(unreadable, 'file')} could not be read.", err=True)
        raise typer.Exit(2)
    if errors or (strict and warnings):
        raise typer.Exit(1)


def _dynamic(path: Path, r: CompileResult, policy: str | None, samples: int, seed: int,
             allow: list[str] | None, fmt: str, reports: dict[str, object]) -> list[Diagnostic]:
    """The dynamic check of one compiled spec; its table goes to stderr for the machine
    formats, so that their stdout stays parseable."""
    from pifuzz_dsl.compiler import runtime
    from pifuzz_dsl.engine import dynamic_lint
    from pifuzz_dsl.engine.loading import LoadError, instantiate_adapter
    from pifuzz_dsl.trust import for_spec_file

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
                                      for_spec_file(_prefixes(allow), path))  # trust rule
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
    from pifuzz_dsl.engine.loading import spec_trust
    from pifuzz_dsl.policies import PolicyLoadError, load_policy

    # The trust rule: --policy is the user's; code the spec names loads only from its folder.
    gate = None if policy is not None else spec_trust(path, flags="lint")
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
                             adapter.action_space, gate=gate)  # type: ignore[attr-defined]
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
    _check_format(fmt)
    try:
        r: CompileResult = compile_path(spec, allowed_prefixes=_prefixes(allow))
    except InputFileError as exc:
        raise _usage(str(exc)) from None
    diags = sorted(r.bag.items + r.bag.suppressed, key=_by_position)
    if diags:
        _emit(diags, fmt, {r.file: r.text or ""}, err=True)
    if r.ir is None:
        typer.echo(f"{r.file}: not compiled ({_count_text(diags, sep=', ')})", err=True)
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

    _check_format(fmt)
    changed, failed, unusable = [], False, 0
    for p in specs:
        name = display_name(p)
        try:
            data = read_input_file(p, what="spec", max_bytes=MAX_SOURCE_BYTES)
        except InputFileError as exc:
            _bad_input(exc)
            unusable += 1
            continue
        result = format_source(data, name)
        if result.error is not None:
            typer.echo(f"error: {name}: not formatted, the file is left as it is: "
                       f"{result.error} (a bug in `pifuzz fmt`; please report it)", err=True)
            failed = True
            continue
        if result.text is None:
            _emit(result.diagnostics, fmt, {name: result.source or ""}, err=True)
            failed = True
            continue
        if result.text != result.source:
            if not check:
                try:
                    p.write_bytes(result.text.encode("utf-8"))
                except OSError as exc:
                    typer.echo(f"error: {p}: cannot write: {exc.strerror or exc}", err=True)
                    unusable += 1
                    continue
            changed.append(name)
    for name in changed:
        typer.echo(f"{'would reformat' if check else 'reformatted'} {name}")
    if not changed and not failed and not unusable:
        typer.echo(f"{_plural(len(specs), 'file')} already formatted")
    if unusable:
        raise typer.Exit(2)
    if failed or (check and changed):
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    """Add this module's commands to ``app``."""
    app.command("lint")(lint)
    app.command("compile")(compile_cmd)
    app.command("fmt")(fmt_cmd)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(0)
