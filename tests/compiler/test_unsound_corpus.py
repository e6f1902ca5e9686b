"""The unsound corpus: specs that `lint --strict` accepted although their operations were
wrong on concrete states (found by hand and by ``test_differential.py``).

Each file in ``tests/fixtures/specs/unsound/`` says in its header what is wrong. It passes
when it is rejected (an error, or a warning ``lint --strict`` does not accept) or when
every operation is correct on random states by the differential oracle
(``tests/fixtures/spec_oracle.py``: direction, bounds, no error, termination, parameters
in their domains, no step beyond RLX503's 25 %). A file whose header says
``# expect: rejected`` is wrong in a way the oracle cannot observe (a lint that should
fire) and passes only when rejected.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from tests.fixtures.spec_gen import DOMAINS
from tests.fixtures.spec_oracle import check_text, strict_rejects

CORPUS = Path(__file__).resolve().parents[1] / "fixtures" / "specs" / "unsound"
FILES = sorted(CORPUS.glob("*.relax"))
N_STATES = 20
SEEDS_PER_STATE = 3


def test_corpus_is_there() -> None:
    assert len(FILES) >= 15
    for f in FILES:
        head = f.read_text(encoding="utf-8").splitlines()[0]
        assert head.startswith("# unsound: "), f"{f.name}: the header names no class"


@pytest.mark.parametrize("path", FILES, ids=[f.stem for f in FILES])
def test_unsound_spec_is_rejected_or_correct(path: Path) -> None:
    text = path.read_text(encoding="utf-8")
    domain = DOMAINS[re.search(r"^domain (\w+)", text, re.M).group(1)]
    result, report = check_text(text, domain, f"tests/fixtures/specs/unsound/{path.name}",
                                strict_file=True, n_states=N_STATES,
                                seeds_per_state=SEEDS_PER_STATE, limit_s=1.0)
    if strict_rejects(result):
        return  # rejected by `lint --strict`
    if re.search(r"^# expect: rejected$", text, re.M):
        pytest.fail(f"{path.name}: `lint --strict` accepts it; its header says it must be "
                    "rejected")
    assert not report.findings, (
        f"{path.name}: `lint --strict` accepts it, but on concrete states:\n"
        + "\n".join(f"  {f.text()}" for f in report.findings)
        + f"\n  (before: {report.findings[0].before})")
