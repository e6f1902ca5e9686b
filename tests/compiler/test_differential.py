"""Differential test of the compiler's proofs against concrete execution.

Hypothesis generates random specs from the grammar (``tests/fixtures/spec_gen.py``) over
the toy domain, the own Highway, LunarLander and a synthetic schema with every kind of
variable. Every operation that ``lint --strict`` would accept is applied to random states
that fit the spec, and the differential oracle (``tests/fixtures/spec_oracle.py``) checks
that the concrete ``harder when`` order moves the declared way or not at all, that every
variable stays in its declared range, that applying raises nothing and terminates, that
parameters stay in their domains and that no variable moves by more than RLX503's step.

Profiles (environment variable ``PIFUZZ_DIFFERENTIAL``):

- ``ci`` (default): derandomized, ``CI_EXAMPLES`` specs per schema (a few thousand in all);
- ``big``: random, ``PIFUZZ_DIFFERENTIAL_EXAMPLES`` specs per schema (default 25,000);
  ``bench/bench_differential.py`` runs ≥ 100,000 specs and reports every finding instead
  of stopping at the first.

The test also asserts that a healthy share of the generated operations compiles clean and
is applied, so that it cannot pass by testing nothing. Run with ``-s`` to see the counts.
"""

from __future__ import annotations

import os
from collections import Counter

import pytest
from hypothesis import HealthCheck, event, given, settings, target

from tests.fixtures.spec_gen import DOMAINS, GenSpec, check_generated, specs

CI_EXAMPLES = 500
MIN_ACCEPTED = 0.30
"""Share of generated operations that must compile clean (no error, no warning)."""
MIN_APPLIED = 0.10
"""Share of applications that must produce a candidate (not a rejection)."""

_COMMON = {
    "deadline": None,
    "database": None,
    "suppress_health_check": [HealthCheck.too_slow, HealthCheck.data_too_large,
                              HealthCheck.filter_too_much],
    "print_blob": True,
}
settings.register_profile("differential-ci", max_examples=CI_EXAMPLES, derandomize=True,
                          **_COMMON)
settings.register_profile(
    "differential-big",
    max_examples=int(os.environ.get("PIFUZZ_DIFFERENTIAL_EXAMPLES", "25000")),
    derandomize=False, **_COMMON)
PROFILE = settings.get_profile("differential-" + os.environ.get("PIFUZZ_DIFFERENTIAL", "ci"))


def _run(domain: str, counts: Counter[str]) -> None:
    @PROFILE
    @given(specs(domain))
    def check(g: GenSpec) -> None:
        r = check_generated(g, n_states=4, seeds_per_state=2, limit_s=1.0)
        counts["specs"] += 1
        counts["operations"] += r.n_ops
        counts["accepted"] += r.n_accepted
        for _, rep in r.parts:
            counts["applications"] += rep.applications
            counts["applied"] += rep.applied
        event(f"accepted operations: {r.n_accepted} of {r.n_ops}")
        target(float(r.n_accepted), label="accepted operations")
        if r.findings:
            raise AssertionError("a lint-clean operation is wrong on a concrete state:\n"
                                 + r.explain())

    check()


@pytest.mark.parametrize("domain", sorted(DOMAINS))
def test_lint_clean_operations_are_correct(domain: str) -> None:
    counts: Counter[str] = Counter()
    try:
        _run(domain, counts)
    finally:
        print(f"\n[differential {domain}] {counts['specs']} specs, {counts['operations']} "
              f"operations, {counts['accepted']} compiled clean, "
              f"{counts['applications']} applications, {counts['applied']} applied")
    assert counts["accepted"] >= MIN_ACCEPTED * counts["operations"], (
        f"only {counts['accepted']} of {counts['operations']} generated operations compiled "
        "clean: the generator has drifted away from what the compiler accepts")
    assert counts["applied"] >= MIN_APPLIED * counts["applications"], (
        f"only {counts['applied']} of {counts['applications']} applications produced a "
        "candidate")
