"""The report's two additions of issue 14: guard rejections per operation, and the
warning that the seed oracles' precision says nothing when PerfectSeedBug flags exactly
FailureSeedBug's states. Both are pure functions of campaign runs, generated here."""

from __future__ import annotations

from pathlib import Path

from hypothesis import given
from hypothesis import strategies as st

from pifuzz_dsl.reports.report import (
    build_report,
    operation_rejection_table,
    seed_precision_warnings,
    to_markdown,
)
from pifuzz_dsl.reports.runs import CampaignRun, OracleCounts

ORACLES = ["failureseedbug", "mmseedbugbasic", "perfectseedbug"]
KINDS = ["guard", "bounds", "not_applicable", "adapter"]
OPS = ["remove_rock_ahead", "add_rock_ahead", "shift_lane"]


def run(name: str, flagged: dict[str, set[int]], by_op: dict[str, dict[str, int]] | None,
        oracles: list[str] = ORACLES) -> CampaignRun:
    bugs = [{"oracle": o, "pool_index": i, "unique": True, "id": f"B{i:06d}"}
            for o in oracles for i in sorted(flagged.get(o, set()))]
    pool_size = 1 + max([i for s in flagged.values() for i in s], default=0)
    summary = {"oracles": {o: {"bugs": len(flagged.get(o, ()))} for o in oracles},
               "rejections": {k: sum(c.get(k, 0) for c in (by_op or {}).values())
                              for k in KINDS}}
    if by_op is not None:
        summary["rejections_by_operation"] = by_op
    counts = {o: OracleCounts(len(flagged.get(o, ())), len(flagged.get(o, ())),
                              len(flagged.get(o, ())), None) for o in oracles}
    return CampaignRun(Path(name), {}, [], bugs, summary, list(oracles), counts, pool_size,
                       bug_lines=list(range(len(bugs))))


states = st.sets(st.integers(0, 30), max_size=8)


@given(failures=states, perfect=states)
def test_the_warning_appears_exactly_when_the_two_oracles_flag_the_same_states(
    failures: set[int], perfect: set[int]
) -> None:
    perfect = perfect & failures  # a PerfectSeedBug state is a failure under its seed
    r = run("runs/c", {"failureseedbug": failures, "perfectseedbug": perfect}, {})
    warnings = seed_precision_warnings([r])
    assert bool(warnings) == (bool(failures) and perfect == failures), (failures, perfect)
    if warnings:
        assert "runs/c" in warnings[0] and f"{len(failures)} states" in warnings[0]


def test_the_warning_is_in_the_written_report_and_needs_both_oracles() -> None:
    same = run("runs/same", {"failureseedbug": {1, 4}, "perfectseedbug": {1, 4}}, {})
    text = to_markdown(build_report([same]))
    assert "Warning: runs/same: PerfectSeedBug flagged exactly the 2 states" in text
    without = run("runs/nope", {"failureseedbug": {1, 4}}, {},
                  oracles=["failureseedbug", "mmseedbugbasic"])
    assert seed_precision_warnings([without]) == []


counts = st.dictionaries(st.sampled_from(OPS),
                         st.dictionaries(st.sampled_from(KINDS), st.integers(1, 500),
                                         min_size=1),
                         max_size=3)


@given(first=counts, second=st.one_of(st.none(), counts))
def test_rejections_per_operation_list_every_count_of_every_run(
    first: dict[str, dict[str, int]], second: dict[str, dict[str, int]] | None
) -> None:
    runs = [run("a", {}, first), run("b", {}, second)]
    header, rows = operation_rejection_table(runs)
    assert header == ["operation", "rejection", "a", "b"]
    keys = {(op, kind) for table in (first, second or {}) for op, kinds in table.items()
            for kind in kinds}
    assert [(r[0], r[1]) for r in rows] == sorted(keys)
    for op, kind, a, b in rows:
        assert a == str(first.get(op, {}).get(kind, 0))
        assert b == ("—" if second is None else str(second.get(op, {}).get(kind, 0)))
    # the breakdown adds up to the totals the summary keeps
    for r, table in zip(runs, (first, second), strict=True):
        if table is not None:
            assert r.summary is not None
            for kind, total in r.summary["rejections"].items():
                assert total == sum(int(row[2 + runs.index(r)]) for row in rows
                                    if row[1] == kind)
