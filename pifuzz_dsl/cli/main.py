"""Entry point of the `pifuzz` command.

Sub-commands live in one module per pipeline stage (``lang_commands``: lint, compile,
fmt; ``engine_commands``: fuzz; ``report_commands``: report, replay); this module only
assembles them and turns a user's mistake into a one-line message with exit status 2
instead of a traceback.
"""

from __future__ import annotations

import typer

from pifuzz_dsl.cli import (
    adapter_commands,
    bench_commands,
    crosscheck_commands,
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
crosscheck_commands.register(app)
regress_commands.register(app)
retrain_commands.register(app)
adapter_commands.register(app)
init_commands.register(app)


def run() -> None:
    app()


if __name__ == "__main__":
    run()
