"""The differential oracle itself finds what it is meant to find (so that the differential
test and the corpus test cannot pass by checking nothing)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from pifuzz_dsl.compiler.compile import compile_text, ir_hash
from pifuzz_dsl.compiler.runtime import Applied
from tests.fixtures.spec_gen import DOMAINS, SHAPES, specs
from tests.fixtures.spec_oracle import (
    ALLOWED_PREFIXES,
    Hang,
    SpecReport,
    _apply_one,
    check_ops,
    random_view,
    step_violation,
    strict_rejects,
    time_limit,
)

GEN = DOMAINS["gen"]
HEAD = GEN.header + "harder when {\n  higher level\n}\n"
TAIL = "fuzz { div_thresh 1.0 walk_length 3 }\n"


def _compiled(body: str, drop: tuple[str, ...] = ()) -> Any:
    result = compile_text(HEAD + body + TAIL, "<oracle-test>", ALLOWED_PREFIXES)
    result.bag.items = [d for d in result.bag.items if d.code not in drop]
    return result


def test_a_wrong_direction_is_found() -> None:
    # `unchecked` skips the proof; dropping its RLX404 warning makes the oracle test it
    result = _compiled('relax up "raise the level" unchecked {\n  param d in (0.0, 0.2]\n'
                       '  level += d\n  require level <= 1.0\n}\n', drop=("RLX404", "RLX504"))
    assert result.ir is not None and not strict_rejects(result)
    report = check_ops(result, GEN, n_states=10)
    assert {(f.mode, f.kind) for f in report.findings} >= {("plain", "direction")}


def test_a_missing_guard_is_found_only_without_the_write_check() -> None:
    result = _compiled('unrelax up "raise the level" {\n  param d in (0.0, 0.2]\n'
                       '  level += d\n  require level <= 1.0\n  require level <= 0.9\n}\n',
                       drop=("RLX504",))
    assert result.ir is not None and not strict_rejects(result)
    body = result.ir["operators"][0]["body"]
    result.ir["operators"][0]["body"] = [s for s in body if s.get("k") != "require"]
    result.ir["ir_hash"] = ir_hash(result.ir)  # (the oracle loads without re-proving)
    report = check_ops(result, GEN, n_states=20, modes=("plain", "nowrite"))
    kinds = {(f.mode, f.kind) for f in report.findings}
    assert ("nowrite", "bounds") in kinds
    assert not [k for k in kinds if k[0] == "plain"]  # the runtime's write check held


def test_a_large_step_is_found() -> None:
    before = {"level": 0.0, "pos": {"x": 0.0, "n": 0, "on": True}}
    after = {"level": 0.3, "pos": {"x": 0.0, "n": 0, "on": True}}
    variables = {k: v.model_dump() for k, v in GEN.schema.variables.items()
                 if k in ("level", "pos")}
    assert step_violation(before, after, variables) is not None
    assert step_violation(before, {**after, "level": 0.25}, variables) is None


class _Looping:
    name, direction = "loops", "relax"

    def apply(self, view: Any, rng: Any, helpers: Any, check: bool = True) -> Any:
        n = 0
        while True:  # busy: the limit counts CPU time
            n += 1


class _Raising:
    name, direction = "raises", "relax"

    def apply(self, view: Any, rng: Any, helpers: Any, check: bool = True) -> Any:
        raise RuntimeError("boom")


class _Mutating:
    name, direction = "mutates", "relax"

    def apply(self, view: Any, rng: Any, helpers: Any, check: bool = True) -> Any:
        view["level"] = 0.5
        return Applied(dict(view), {}, {})


def test_hangs_raises_and_mutation_are_found() -> None:
    variables = {k: v.model_dump() for k, v in GEN.schema.variables.items()}
    view = random_view(variables, np.random.default_rng(0))
    view["level"] = 0.0
    found = {}
    for op in (_Looping(), _Raising(), _Mutating()):
        f = _apply_one(op, "plain", dict(view), 0, {}, variables, [], {}, False, 0.2,
                       SpecReport(True, []))
        assert f is not None
        found[op.name] = f.kind
    assert found == {"loops": "hang", "raises": "raises", "mutates": "mutates"}


def test_time_limit_interrupts() -> None:
    start = time.monotonic()
    try:
        with time_limit(0.1):
            while True:
                pass
    except Hang:
        pass
    assert time.monotonic() - start < 2.0


def test_generated_states_fit_their_schema() -> None:
    from pifuzz_dsl.compiler.view_check import view_violation

    rng = np.random.default_rng(1)
    for name, d in DOMAINS.items():
        variables = {k: v.model_dump() for k, v in d.schema.variables.items()}
        for _ in range(50):
            assert view_violation(random_view(variables, rng, (0.0,)), variables) is None, name


def test_every_schema_has_a_shape() -> None:
    assert set(SHAPES) == set(DOMAINS)
    for shape in SHAPES.values():
        assert shape.nums
    assert specs() is not None
