"""Deliberate suppression of a lint: ``# pifuzz: allow RLX503`` comments.

A comment ``# pifuzz: allow CODE[, CODE...]`` (an optional reason may follow the codes)
suppresses the warnings and notes with those codes

- on its own line, when it trails a statement or declaration, and
- in the whole operation, when it is on the operation's header line (the line of
  ``relax``/``unrelax``).

Errors are never suppressed: an error means the spec is wrong (or unproven), and no IR is
emitted, so hiding it would only hide why compilation fails. Nor is RLX404 (an
`unchecked` operation): `lint --strict` passing must mean every operation is proven.
A suppression that suppresses nothing — its code never fires in its scope, the code does
not exist, or it names an error — is itself reported, as the note RLX704, so that stale or mistyped
suppressions do not pile up. Codes only ``lint --dynamic`` reports (RLX801) are judged
only when the dynamic check ran.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Iterable
from dataclasses import dataclass

from pifuzz_dsl.language import ast
from pifuzz_dsl.language.diagnostics import CODES, Diagnostic, DiagnosticBag

UNUSED_CODE = "RLX704"
UNSUPPRESSIBLE = frozenset({"RLX404"})
"""Warnings a comment cannot accept: RLX404 says an operation opted out of the direction
proof (`unchecked`), and `lint --strict` passing must mean every operation is proven, so a
spec (perhaps someone else's) cannot make an unproven operation look clean."""

_DIRECTIVE = re.compile(r"#\s*pifuzz\s*:\s*allow\b", re.IGNORECASE)
_CODE = re.compile(r"RLX\d+", re.IGNORECASE)
_SEPARATOR = re.compile(r"\s*,\s*|\s+")


@dataclass
class Suppression:
    """One code of one ``# pifuzz: allow`` comment, and the lines it covers."""

    code: str
    line: int
    column: int  # of the code inside the comment, for the RLX704 note
    first_line: int
    last_line: int
    used: bool = False  # it covered a diagnostic
    judged: bool = False  # whether it was used has been decided (and RLX704 reported)
    operation: str | None = None  # the operation it covers, if on a header line

    def covers(self, d: Diagnostic) -> bool:
        return d.code == self.code and self.first_line <= d.line <= self.last_line

    def pos(self) -> ast.Pos:
        return ast.Pos(line=self.line, column=self.column, end_line=self.line,
                       end_column=self.column + len(self.code))


@dataclass
class Malformed:
    """A ``# pifuzz: allow`` comment without a code list."""

    line: int
    column: int
    text: str


def find_suppressions(spec: ast.Spec) -> tuple[list[Suppression], list[Malformed]]:
    """The suppressions the spec's comments declare, with their scopes."""
    headers = {op.pos.line: op for op in spec.items
               if isinstance(op, ast.OpDecl) and op.pos is not None}
    out: list[Suppression] = []
    bad: list[Malformed] = []
    for c in spec.comments:
        m = _DIRECTIVE.match(c.text)
        if m is None:
            continue
        codes = _codes(c.text, m.end())
        if not codes:
            bad.append(Malformed(c.line, c.column, c.text))
            continue
        op = headers.get(c.line)
        first, last = c.line, c.line
        if op is not None and op.pos is not None:
            first, last = op.pos.line, op.pos.end_line
        for code, offset in codes:
            out.append(Suppression(code=code, line=c.line, column=c.column + offset,
                                   first_line=first, last_line=last,
                                   operation=op.name if op is not None else None))
    return out, bad


def _codes(text: str, start: int) -> list[tuple[str, int]]:
    """``(CODE, offset)`` of each code after ``allow``: a list of words that look like codes
    separated by commas or spaces; the first word that does not ends it (the reason)."""
    out: list[tuple[str, int]] = []
    i = start
    while True:
        sep = _SEPARATOR.match(text, i)
        j = sep.end() if sep else i
        m = _CODE.match(text, j)
        if m is None or (m.end() < len(text) and text[m.end()] not in " \t,"):
            return out
        out.append((m.group(0).upper(), j))
        i = m.end()


def apply_suppressions(bag: DiagnosticBag, suppressions: Iterable[Suppression],
                       not_judged: frozenset[str] = frozenset(),
                       extra: list[Diagnostic] | None = None) -> list[Diagnostic]:
    """Move the warnings and notes the suppressions cover from ``bag.items`` to
    ``bag.suppressed`` (marked ``suppressed=True``).

    ``extra`` are further diagnostics of the same file (``lint --dynamic``'s): the ones no
    suppression covers are returned, the others go to ``bag.suppressed`` too. Then each
    suppression that covered nothing gets an RLX704 note in ``bag.items``, except those for
    a code in ``not_judged`` (the codes of a check that did not run). A suppression is
    judged once, so a second call, for the dynamic check's diagnostics, reports only the
    ones the first left open."""
    sups = list(suppressions)
    kept: list[Diagnostic] = []
    pending = list(bag.items)
    bag.items.clear()
    for source, sink in ((pending, bag.items), (extra or [], kept)):
        for d in source:
            allowed = d.severity != "error" and d.code not in UNSUPPRESSIBLE
            hit = [s for s in sups if s.covers(d)] if allowed else []
            if not hit:
                sink.append(d)
                continue
            for s in hit:
                s.used = True
            bag.suppressed.append(dataclasses.replace(d, suppressed=True))
    errors = {(d.code, d.line) for d in [*bag.items, *kept] if d.severity == "error"}
    for s in sups:
        if s.judged or s.code in not_judged:
            continue
        s.judged = True
        if not s.used:
            bag.note(UNUSED_CODE, _unused_message(s, errors), s.pos(),
                     help="remove the suppression, or correct its code")
    return kept


def _unused_message(s: Suppression, errors: set[tuple[str, int]]) -> str:
    if s.code not in CODES:
        return f"`allow {s.code}` suppresses nothing: there is no code {s.code}"
    if any(code == s.code and s.first_line <= line <= s.last_line for code, line in errors):
        return (f"`allow {s.code}` suppresses nothing: {s.code} is an error here, and "
                "errors cannot be suppressed")
    if s.code in UNSUPPRESSIBLE:
        return (f"`allow {s.code}` suppresses nothing: {s.code} cannot be suppressed (an "
                "unproven operation must stay visible to `lint --strict`)")
    where = f"in operation `{s.operation}`" if s.operation else "on this line"
    return f"`allow {s.code}` suppresses nothing: no {s.code} {where}"


def report_malformed(bag: DiagnosticBag, bad: Iterable[Malformed]) -> None:
    """An RLX704 note for each ``# pifuzz: allow`` comment that names no code."""
    for m in bad:
        bag.note(UNUSED_CODE, "`# pifuzz: allow` names no code, so it suppresses nothing",
                 ast.Pos(line=m.line, column=m.column, end_line=m.line,
                         end_column=m.column + len(m.text)),
                 help="write the codes after `allow`, e.g. `# pifuzz: allow RLX503`")

