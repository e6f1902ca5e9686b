"""Diagnostics: what every phase reports, and the renderers the CLI prints them with.

A diagnostic carries a stable code (``RLX1xx`` syntax and limits, ``RLX2xx`` names/types,
``RLX3xx`` bounds, ``RLX4xx`` monotonicity, ``RLX5xx`` guards and safety lint, ``RLX6xx``
settings, ``RLX7xx`` unused declarations and suppressions, ``RLX8xx`` the dynamic check of
``lint --dynamic``), a severity (``error``, ``warning`` or ``note``), a 1-based position
and an optional help line. Renderers: ``concise`` (one line each, like ruff), ``full``
(with a caret frame and the help line, like rustc), ``json``, ``sarif`` (2.1.0) and
``github`` (workflow commands, so CI annotates the diff).

A warning or note that a ``# pifuzz: allow CODE`` comment covers is *suppressed*
(``language.suppress``): it moves from ``DiagnosticBag.items`` to
``DiagnosticBag.suppressed`` with ``suppressed=True``. The human formats never print it;
``json`` and ``sarif`` list it, marked, so that a CI dashboard can show what was allowed.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from typing import Literal

Severity = Literal["error", "warning", "note"]

FORMATS = ("concise", "full", "json", "sarif", "github")

# One line of documentation per code; the SARIF rule table and docs/language.md use it.
CODES: dict[str, str] = {
    "RLX101": "syntax error: unexpected token",
    "RLX102": "syntax error: unexpected end of file",
    "RLX103": "syntax error: unexpected character",
    "RLX104": "the file is not valid UTF-8 text",
    "RLX105": "duplicate or missing top-level declaration",
    "RLX106": "nesting too deep (an expression, type or loop more than 200 levels deep)",
    "RLX107": "file too large (more than 4 MiB)",
    "RLX108": "string literal too long (more than 1024 characters)",
    "RLX109": "too many operations (more than 10,000 in one spec)",
    "RLX201": "unknown name",
    "RLX202": "unknown field",
    "RLX203": "type error",
    "RLX204": "bad helper call (unknown helper, wrong arity or argument type)",
    "RLX205": "duplicate name",
    "RLX206": "state variable the adapter's schema does not have",
    "RLX207": "state type differs from the adapter's schema",
    "RLX208": "adapter binding not allowed or malformed",
    "RLX209": "adapter schema not found; checked against the spec's own state block",
    "RLX210": "domain differs from the adapter schema's domain",
    "RLX211": "added element: missing or unknown field",
    "RLX212": "not an assignable target",
    "RLX213": "`remove` that can succeed at most once runs more than once",
    "RLX214": "helper argument can lie outside the helper's declared domain",
    "RLX215": "adapter cannot be loaded (no such file, module or class, not an adapter "
    "class, or its module fails to import); follow-on diagnostics are dropped",
    "RLX216": "policy the spec names cannot be found (model file, code file or module, "
    "or the name in it)",
    "RLX217": "effect changes a variable the adapter's schema marks read-only",
    "RLX301": "spec bounds exceed the adapter's bounds",
    "RLX302": "effect can leave the variable's declared domain (no guard or clamp)",
    "RLX303": "empty or malformed range",
    "RLX304": "added element's field can leave its declared domain",
    "RLX305": "division by an interval that contains zero",
    "RLX306": "constant index out of range",
    "RLX307": "number too large, or an expression that can overflow to infinity",
    "RLX401": "effect goes the wrong direction for its operation",
    "RLX402": "effect on a variable that no `harder when` entry mentions",
    "RLX403": "direction of the effect cannot be proven",
    "RLX404": "operation opts out of the monotonicity proof (unchecked)",
    "RLX405": "`harder when` entry does not fit the variable's type",
    "RLX406": "contradictory `harder when` entries",
    "RLX501": "unrelax operation without a guard",
    "RLX502": "guard covers only part of what the effect changes",
    "RLX503": "parameter range is large relative to the variable's domain",
    "RLX504": "domain has operations in one direction only",
    "RLX505": "guard that is always or never true",
    "RLX601": "setting out of range",
    "RLX602": "unknown setting",
    "RLX603": "setting absent; a default is used",
    "RLX604": "duplicate setting",
    "RLX605": "setting has the wrong type",
    "RLX701": "unused parameter",
    "RLX702": "unused bound variable (pick, loop or `as`)",
    "RLX703": "`harder when` entry that no operation changes",
    "RLX704": "`# pifuzz: allow` that suppresses nothing (unused, unknown code, or an error)",
    "RLX801": "`lint --dynamic`: a state the operation calls easier is proven unsolvable "
    "under a seed its harder state is won under (Definition 2 counterexample)",
    "RLX802": "`lint --dynamic`: on a concrete state the operation goes against the spec's "
    "own `harder when` order, or leaves the declared state",
    "RLX803": "`lint --dynamic`: applying the operation raised or did not finish in time",
    "RLX804": "`lint --dynamic`: an `unrelax` turned a solvable state unsolvable (its guards "
    "do not keep failures avoidable)",
    "RLX805": "`lint --dynamic`: pairs no witness was found for within the budget (not "
    "confirmed, not refuted)",
}

DYNAMIC_CODES = frozenset({"RLX801", "RLX802", "RLX803", "RLX804", "RLX805"})
"""Codes only ``lint --dynamic`` reports (it runs the simulator); the static compiler
never does, so their fixtures live in ``tests/fixtures/specs/dynamic/``."""

GENERATED_CODES = frozenset({"RLX107", "RLX109"})
"""Codes whose trigger is too large to keep as a fixture file (a spec over 4 MiB, one with
over 10,000 operations); ``tests/language/test_limits.py`` builds their inputs instead."""


@dataclass(frozen=True)
class Diagnostic:
    code: str
    severity: Severity
    message: str
    line: int
    column: int
    end_line: int | None = None
    end_column: int | None = None
    help: str | None = None
    file: str = "<spec>"
    suppressed: bool = False

    def location(self) -> str:
        return f"{self.file}:{self.line}:{self.column}"


@dataclass
class DiagnosticBag:
    """Collects diagnostics of one file; phases append, the CLI renders."""

    file: str = "<spec>"
    items: list[Diagnostic] = field(default_factory=list)
    suppressed: list[Diagnostic] = field(default_factory=list)
    """Warnings and notes a ``# pifuzz: allow`` comment covers; not in ``items``."""

    def add(
        self,
        code: str,
        severity: Severity,
        message: str,
        pos: object | None,
        help: str | None = None,
    ) -> None:
        line = getattr(pos, "line", 1) or 1
        col = getattr(pos, "column", 1) or 1
        self.items.append(
            Diagnostic(
                code=code,
                severity=severity,
                message=message,
                line=line,
                column=col,
                end_line=getattr(pos, "end_line", None),
                end_column=getattr(pos, "end_column", None),
                help=help,
                file=self.file,
            )
        )

    def error(self, code: str, message: str, pos: object | None, help: str | None = None) -> None:
        self.add(code, "error", message, pos, help)

    def warning(
        self, code: str, message: str, pos: object | None, help: str | None = None
    ) -> None:
        self.add(code, "warning", message, pos, help)

    def note(self, code: str, message: str, pos: object | None, help: str | None = None) -> None:
        self.add(code, "note", message, pos, help)

    @property
    def has_errors(self) -> bool:
        return any(d.severity == "error" for d in self.items)

    def sorted(self) -> list[Diagnostic]:
        return sorted(self.items, key=lambda d: (d.line, d.column, d.code, d.message))


def _frame(d: Diagnostic, source_lines: list[str]) -> list[str]:
    if not (1 <= d.line <= len(source_lines)):
        return []
    text = source_lines[d.line - 1].rstrip("\n").expandtabs(1)
    width = 1
    if d.end_line == d.line and d.end_column and d.end_column > d.column:
        width = d.end_column - d.column
    gutter = str(d.line)
    pad = " " * len(gutter)
    return [
        f" {pad} |",
        f" {gutter} | {text}",
        f" {pad} | {' ' * (d.column - 1)}{'^' * width}",
    ]


def render(diags: list[Diagnostic], fmt: str, sources: dict[str, str] | None = None) -> str:
    """Render diagnostics of one or more files in the format ``fmt`` (see ``FORMATS``).
    Suppressed diagnostics appear, marked, in ``json`` and ``sarif`` only."""
    sources = sources or {}
    if fmt == "json":
        return json.dumps([asdict(d) for d in diags], indent=2, sort_keys=True)
    if fmt == "sarif":
        return json.dumps(_sarif(diags), indent=2, sort_keys=True)
    diags = [d for d in diags if not d.suppressed]
    if fmt == "concise":
        return "\n".join(f"{d.location()}: {d.code} {d.message}" for d in diags)
    if fmt == "full":
        blocks = []
        for d in diags:
            lines = [f"{d.severity}[{d.code}]: {d.message}", f"  --> {d.location()}"]
            src = sources.get(d.file)
            if src is not None:
                lines += _frame(d, src.splitlines())
            if d.help:
                lines.append(f"  = help: {d.help}")
            blocks.append("\n".join(lines))
        return "\n\n".join(blocks)
    if fmt == "github":
        out = []
        for d in diags:
            kind = {"error": "error", "note": "notice"}.get(d.severity, "warning")
            msg = d.message.replace("%", "%25").replace("\r", "%0D").replace("\n", "%0A")
            out.append(
                f"::{kind} file={d.file},line={d.line},col={d.column},title={d.code}::{msg}"
            )
        return "\n".join(out)
    raise ValueError(f"unknown format {fmt!r}; choose one of {', '.join(FORMATS)}")


def _sarif(diags: list[Diagnostic]) -> dict:
    used = sorted({d.code for d in diags})
    rules = [{"id": c, "shortDescription": {"text": CODES.get(c, c)}} for c in used]
    results = []
    for d in diags:
        region: dict[str, int] = {"startLine": d.line, "startColumn": d.column}
        if d.end_line:
            region["endLine"] = d.end_line
        if d.end_column:
            region["endColumn"] = d.end_column
        result: dict = {
            "ruleId": d.code,
            "level": d.severity,
            "message": {"text": d.message + (f" (help: {d.help})" if d.help else "")},
            "locations": [
                {
                    "physicalLocation": {
                        "artifactLocation": {"uri": d.file},
                        "region": region,
                    }
                }
            ],
        }
        if d.suppressed:
            result["suppressions"] = [{"kind": "inSource", "justification":
                                       f"# pifuzz: allow {d.code}"}]
        results.append(result)
    return {
        "$schema": "https://json.schemastore.org/sarif-2.1.0.json",
        "version": "2.1.0",
        "runs": [
            {
                "tool": {"driver": {"name": "pifuzz", "informationUri": "docs/language.md",
                                    "rules": rules}},
                "results": results,
            }
        ],
    }
