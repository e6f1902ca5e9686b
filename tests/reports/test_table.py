import json

import numpy as np

from pifuzz_dsl.engine.oracles import ORACLE_NAMES
from pifuzz_dsl.reports.runs import read_run
from pifuzz_dsl.reports.table import (
    fuzzer_table,
    ground_truth_table,
    oracle_rows,
    rejection_table,
)
from tests.reports.toy_helpers import FIXTURES


def test_table_numbers_equal_summary_json(toy_dir):
    summary = json.loads((toy_dir / "summary.json").read_text())
    rows = oracle_rows([read_run(toy_dir)])
    # the engine's canonical oracle order (summary.json's keys are sorted by name)
    assert [r.oracle for r in rows] == [n for n in ORACLE_NAMES if n in summary["oracles"]]
    for row in rows:
        tally = summary["oracles"][row.oracle]
        assert row.cells()[1:4] == [
            str(tally["bugs"]),
            str(tally["unique_bugs"]),
            str(tally["flagged_states"]),
        ]
        assert row.seconds_per_state.values == [tally["seconds_per_state"]]


def test_several_runs_give_mean_and_sample_std(toy_dirs):
    summaries = [json.loads((d / "summary.json").read_text()) for d in toy_dirs]
    rows = {r.oracle: r for r in oracle_rows([read_run(d) for d in toy_dirs])}
    for oracle, row in rows.items():
        bugs = np.array([s["oracles"][oracle]["bugs"] for s in summaries], dtype=float)
        assert row.bugs.values == bugs.tolist()
        assert row.bugs.text() == f"{bugs.mean():.1f} ± {bugs.std(ddof=1):.1f}"


def test_unknown_cells_of_an_unfinished_run_show_a_dash():
    run = read_run(FIXTURES / "unfinished")
    row = oracle_rows([run])[0]
    assert row.cells() == ["failureseedbug", "3", "3", "3", "—"]
    _, rows = fuzzer_table([run])
    stats = {r[0]: r[1] for r in rows}
    assert stats["pool size"] == "6"
    assert stats["elapsed (s)"] == "3.0"
    assert stats["stopped by"].startswith("unfinished")
    assert stats["trials"] == "—"


def test_rejections_and_fuzzer_stats_come_from_the_summary():
    runs = [read_run(FIXTURES / "finished"), read_run(FIXTURES / "unfinished")]
    header, rows = rejection_table(runs)
    assert header[0] == "rejection" and len(header) == 3
    assert rows == [["guard", "7", "—"], ["not_applicable", "2", "—"]]
    _, rows = fuzzer_table(runs)
    stats = {r[0]: r[1:] for r in rows}
    assert stats["too close (DIV_THRESH)"] == ["3", "—"]
    assert stats["rollouts per s"] == ["400.0", "—"]


def test_ground_truth_table_counts_confirmed_states(toy_dir):
    bugs = [json.loads(line) for line in (toy_dir / "bugs.jsonl").read_text().splitlines()]

    def states(oracle):
        return {b["pool_index"] for b in bugs if b["oracle"] == oracle}

    header, rows = ground_truth_table([read_run(toy_dir)])
    by_oracle = {row[0]: dict(zip(header, row, strict=True)) for row in rows}
    assert "mmseedbugext" not in by_oracle  # its bugs are states the perfect oracles never saw
    for oracle, truth in (("failureseedbug", "perfectseedbug"), ("mmseedbugbasic",
                                                                 "perfectseedbug"),
                          ("mmbug", "perfectbug")):
        row = by_oracle[oracle]
        confirmed = states(oracle) & states(truth)
        assert row["truth from"] == truth
        assert (row["flagged"], row["conf."], row["truth"]) == (
            str(len(states(oracle))), str(len(confirmed)), str(len(states(truth))))
        assert float(row["recall"]) == round(len(confirmed) / len(states(truth)), 2)
    # The toy policy's failures are not all avoidable: FailureSeedBug is imprecise.
    assert float(by_oracle["failureseedbug"]["prec."]) < 1.0
