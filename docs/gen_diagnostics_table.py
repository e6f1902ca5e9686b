"""Regenerate the diagnostics table in docs/language.md from the fixture pairs.

For every code in ``CODES`` the table gives its severity (as the compiler reports it on the
broken fixture), its meaning, the line(s) of the broken fixture that its fixed counterpart
changes and what they become (taken with difflib from the actual pair), and links to both
files. The table sits between ``<!-- diagnostics-table:start -->`` and
``<!-- diagnostics-table:end -->``.

    python docs/gen_diagnostics_table.py          # rewrite docs/language.md
    python docs/gen_diagnostics_table.py --check  # exit 1 if the table is out of date
"""

from __future__ import annotations

import difflib
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from pifuzz_dsl.compiler.compile import compile_path  # noqa: E402
from pifuzz_dsl.language.diagnostics import CODES, DYNAMIC_CODES, GENERATED_CODES  # noqa: E402

DOC = ROOT / "docs" / "language.md"
BROKEN_DIR = ROOT / "tests" / "fixtures" / "specs" / "broken"
FIXED_DIR = ROOT / "tests" / "fixtures" / "specs" / "fixed"
DYNAMIC_DIR = ROOT / "tests" / "fixtures" / "specs" / "dynamic"
"""Pairs for the codes only `lint --dynamic` reports: ``broken/`` and ``fixed/`` inside."""
START = "<!-- diagnostics-table:start -->"
END = "<!-- diagnostics-table:end -->"
_CODE_PREFIX = re.compile(r"^(rlx\d{3})_", re.IGNORECASE)
_MAX_CODE_CHARS = 44
_MAX_CELL_CHARS = 100
"""A changed line longer than this even after trimming (a 1,100-character string, 200
nested `not`s) is cut, so that the table stays readable."""
LIMITS_TEST = "tests/language/test_limits.py"
"""Where the inputs of the GENERATED_CODES (too big for a fixture file) are built."""
_CONTEXT_WORDS = 2


def read_lines(path: Path) -> list[str]:
    """The file's lines; bytes that are not UTF-8 are shown as ``\\xNN``."""
    return path.read_bytes().decode("utf-8", errors="backslashreplace").splitlines()


def changed_lines(broken: Path, fixed: Path) -> tuple[list[str], list[str]]:
    """The lines only in ``broken`` and the lines only in ``fixed`` (difflib, in order)."""
    old, new = [], []
    for line in difflib.unified_diff(read_lines(broken), read_lines(fixed), lineterm="", n=0):
        if line.startswith(("---", "+++", "@@")):
            continue
        if line.startswith("-"):
            old.append(line[1:])
        elif line.startswith("+"):
            new.append(line[1:])
    return old, new


def _shorten(line: str, other: str | None) -> str:
    """Trim a long line (or one with a long counterpart ``other``) to the words that differ,
    with a little context."""
    line = line.strip()
    if other is None or max(len(line), len(other.strip())) <= _MAX_CODE_CHARS:
        return line
    a, b = line.split(), other.strip().split()
    pre = 0
    while pre < min(len(a), len(b)) and a[pre] == b[pre]:
        pre += 1
    suf = 0
    while suf < min(len(a), len(b)) - pre and a[-1 - suf] == b[-1 - suf]:
        suf += 1
    lo, hi = max(0, pre - _CONTEXT_WORDS), len(a) - max(0, suf - _CONTEXT_WORDS)
    words = a[lo:hi]
    return " ".join((["…"] if lo > 0 else []) + words + (["…"] if hi < len(a) else []))


def _cell(lines: list[str], others: list[str]) -> str:
    if not lines:
        return "—"
    paired = others if len(others) == len(lines) else [None] * len(lines)
    out = []
    for line, other in zip(lines, paired, strict=True):
        text = _shorten(line, other)
        if len(text) > _MAX_CELL_CHARS:
            text = text[: _MAX_CELL_CHARS - 1].rstrip() + "…"
        text = text.replace("|", "\\|")
        out.append(f"`{text}`")
    return "<br>".join(out)


def _code_of(path: Path) -> str:
    m = _CODE_PREFIX.match(path.name)
    return m.group(1).upper() if m else ""


def _severity(code: str, paths: list[Path]) -> str:
    if code in DYNAMIC_CODES:  # the simulator's verdict; compiling the fixture shows nothing
        from pifuzz_dsl.engine.dynamic_lint import SEVERITIES

        return f"{SEVERITIES[code]} (`--dynamic`)"
    if code in GENERATED_CODES:  # a limit: always an error, its input built by a test
        return "error"
    sev = set()
    for p in paths:
        sev |= {d.severity for d in compile_path(p, display=p.name).bag.items if d.code == code}
    return "/".join(sorted(sev)) or "?"


def render_table() -> str:
    by_code: dict[str, list[Path]] = {}
    for p in sorted(BROKEN_DIR.glob("*.relax")) + sorted((DYNAMIC_DIR / "broken").glob("*.relax")):
        by_code.setdefault(_code_of(p), []).append(p)
    rows = [
        "| Code | Severity | Meaning | Broken | Fixed | Fixtures |",
        "|---|---|---|---|---|---|",
    ]
    for code, meaning in CODES.items():
        paths = by_code.get(code, [])
        broken_cell = fixed_cell = "—"
        links = []
        for i, p in enumerate(paths):
            fixed = (FIXED_DIR if p.parent == BROKEN_DIR else p.parent.parent / "fixed") / p.name
            b_rel = p.relative_to(ROOT).as_posix()
            f_rel = fixed.relative_to(ROOT).as_posix()
            links.append(f"[{p.stem}](../{b_rel}) → [fixed](../{f_rel})")
            if i == 0 and fixed.exists():
                old, new = changed_lines(p, fixed)
                broken_cell, fixed_cell = _cell(old, new), _cell(new, old)
        if code in GENERATED_CODES:
            links.append(f"generated by [{Path(LIMITS_TEST).name}](../{LIMITS_TEST})")
        meaning_cell = meaning.replace("|", "\\|")
        rows.append(f"| {code} | {_severity(code, paths)} | {meaning_cell} | {broken_cell} | "
                    f"{fixed_cell} | {'<br>'.join(links) or '—'} |")
    return "\n".join(rows)


def update(text: str) -> str:
    """``text`` with the block between the markers replaced by a fresh table."""
    start, end = text.index(START), text.index(END)
    return text[: start + len(START)] + "\n" + render_table() + "\n" + text[end:]


def main(argv: list[str]) -> int:
    text = DOC.read_text(encoding="utf-8")
    new = update(text)
    if "--check" in argv:
        if new != text:
            print(f"{DOC.relative_to(ROOT)}: the diagnostics table is out of date; run "
                  "python docs/gen_diagnostics_table.py", file=sys.stderr)
            return 1
        return 0
    if new != text:
        DOC.write_text(new, encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
