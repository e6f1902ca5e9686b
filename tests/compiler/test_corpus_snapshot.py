"""Every spec file in the repository compiles to the stored diagnostics and IR.

The snapshot (``tests/fixtures/compiler_snapshot/corpus.json``) was taken before the
checker was split into phases; a refactoring of the compiler must leave it unchanged.
A deliberate change regenerates it (see ``corpus_snapshot``) and shows up in the diff.
"""

from __future__ import annotations

import json

from tests.compiler.corpus_snapshot import SNAPSHOT, corpus_files, snapshot


def test_the_corpus_is_not_empty_and_covers_both_outcomes() -> None:
    stored = json.loads(SNAPSHOT.read_text(encoding="utf-8"))
    assert len(stored) >= 100
    assert any(v["ir_sha256"] is None for v in stored.values())  # broken specs
    assert any(v["ir_sha256"] is not None for v in stored.values())  # valid ones
    assert {p.as_posix() for p in corpus_files()} == set(stored), (
        "a spec file was added or removed: regenerate the snapshot "
        "(.venv/bin/python -m tests.compiler.corpus_snapshot --write)")


def test_every_diagnostic_and_ir_byte_is_unchanged() -> None:
    stored = json.loads(SNAPSHOT.read_text(encoding="utf-8"))
    now = snapshot()
    changed = sorted(f for f in stored.keys() & now.keys() if stored[f] != now[f])
    detail = []
    for f in changed[:5]:
        detail.append(f"{f}:\n  stored {json.dumps(stored[f])}\n  now    {json.dumps(now[f])}")
    assert not changed, f"{len(changed)} spec file(s) compile differently:\n" + "\n".join(
        detail)
