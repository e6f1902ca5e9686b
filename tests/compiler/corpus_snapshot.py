"""What the compiler says about every spec file in the repository, as one JSON document.

The checker was split into phases (``types_check``, ``infer``, ``proof``, ``emit``) with
the promise that no diagnostic and no IR byte changes. This module records, for every
``.relax`` file of the compiler's fixture corpus ``tests/fixtures/specs/`` (valid, broken,
fixed, unsound, dynamic, phases), the diagnostics in the order the phases emitted them
(not sorted: order is behaviour too) and the sha256 of the canonical IR JSON. (The shipped
``specs/`` change with their domains, so they are left out; the split itself was checked
on them too, and on generated specs, before it was committed.)
``test_corpus_snapshot.py`` compares it with the stored snapshot in
``tests/fixtures/compiler_snapshot/corpus.json``.

A deliberate change to a message or to the IR (or to the schema of an adapter a fixture
binds, which the IR embeds) updates the snapshot::

    .venv/bin/python -m tests.compiler.corpus_snapshot --write

and the diff of ``corpus.json`` shows, in review, exactly what changed.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
from pathlib import Path
from typing import Any

from pifuzz_dsl.compiler.compile import CompileResult, canonical_json, compile_path

ROOT = Path(__file__).resolve().parents[2]
SNAPSHOT = ROOT / "tests" / "fixtures" / "compiler_snapshot" / "corpus.json"
CORPUS_DIRS = ("tests/fixtures/specs",)


def corpus_files() -> list[Path]:
    """Every spec file of the corpus, in a stable order (paths relative to the root)."""
    out: list[Path] = []
    for d in CORPUS_DIRS:
        out.extend(p.relative_to(ROOT) for p in (ROOT / d).rglob("*.relax"))
    return sorted(out, key=lambda p: p.as_posix())


def describe(result: CompileResult) -> dict[str, Any]:
    """Diagnostics (emission order, suppressed ones apart) and the IR's hash."""
    def one(d: Any) -> list[Any]:
        return [d.code, str(d.severity), d.line, d.column, d.end_line, d.end_column,
                d.message, d.help]

    ir_sha = None
    if result.ir is not None:
        ir_sha = hashlib.sha256(canonical_json(result.ir).encode("utf-8")).hexdigest()
    return {"diagnostics": [one(d) for d in result.bag.items],
            "suppressed": [one(d) for d in result.bag.suppressed],
            "ir_sha256": ir_sha}


def snapshot() -> dict[str, Any]:
    """The whole corpus, compiled from the repository root (file names are relative)."""
    cwd = Path.cwd()
    os.chdir(ROOT)
    try:
        return {p.as_posix(): describe(compile_path(p)) for p in corpus_files()}
    finally:
        os.chdir(cwd)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help="store the snapshot")
    ap.add_argument("--out", type=Path, default=None, help="write here instead")
    args = ap.parse_args(argv)
    data = snapshot()
    text = json.dumps(data, indent=1, sort_keys=True, ensure_ascii=False) + "\n"
    if args.write or args.out:
        target = args.out or SNAPSHOT
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(text, encoding="utf-8")
        print(f"{len(data)} spec files -> {target}")
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
