"""Entry point of the `pifuzz` command.

Sub-commands live in one module per pipeline stage (``lang_commands``: lint, compile,
fmt; ``engine_commands``: fuzz; ``report_commands``: report, replay); this module only
assembles them and turns a user's mistake into a one-line message with exit status 2
instead of a traceback. A command that belongs to a domain (the Highway cross-check
against highway-env) is contributed by the domain's package through the
``pifuzz.commands`` entry point group, so the CLI names no domain.
"""

from __future__ import annotations

import sys
from importlib.metadata import entry_points

import typer

from pifuzz_dsl.cli import (
    adapter_commands,
    bench_commands,
    engine_commands,
    init_commands,
    lang_commands,
    regress_commands,
    report_commands,
    retrain_commands,
    search_commands,
)

app = typer.Typer(
    name="pifuzz",
    help=(
        "Find avoidable failures (bugs) in learned action policies.\n\n"
        "A .relax spec says what makes a state of an environment harder and how to relax "
        "or unrelax it; pifuzz fuzzes a policy for test states and reports states where the "
        "policy fails although an easier or equally hard variant shows the failure was "
        "avoidable (the π-fuzz method).\n\n"
        "Typical use:  pifuzz lint SPEC;  pifuzz compile SPEC -o IR;  "
        "pifuzz fuzz IR --out DIR;  pifuzz report DIR;  pifuzz replay DIR/bugs.jsonl --index 0"
    ),
    no_args_is_help=True,
    rich_markup_mode="markdown",
    pretty_exceptions_enable=False,
    add_completion=False,
)

lang_commands.register(app)
engine_commands.register(app)
report_commands.register(app)
search_commands.register(app)
bench_commands.register(app)
regress_commands.register(app)
retrain_commands.register(app)
adapter_commands.register(app)
init_commands.register(app)

PLUGIN_GROUP = "pifuzz.commands"
"""Entry points ``name = "module:register"`` whose ``register(app)`` adds a command."""


def register_plugins(app: typer.Typer) -> None:
    """Add the commands installed packages contribute (``pyproject.toml``'s
    ``[project.entry-points."pifuzz.commands"]``). These are installed code, not data a
    spec names; one that cannot be imported leaves its command out, with a one-line note,
    rather than breaking every other command."""
    for point in sorted(entry_points(group=PLUGIN_GROUP), key=lambda p: p.name):
        try:
            register = point.load()
            register(app)
        except Exception as err:  # a broken plugin must not break every other command
            print(f"pifuzz: command {point.name!r} ({point.value}) is not available: "
                  f"{type(err).__name__}: {err}", file=sys.stderr)


register_plugins(app)


def run() -> None:
    app()


if __name__ == "__main__":
    run()
