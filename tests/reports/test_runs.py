import json
import shutil

import numpy as np
import pytest

from pifuzz_dsl.reports.runs import ReportError, cumulative_unique, read_run
from tests.reports.toy_helpers import FIXTURES


def test_cumulative_unique_counts_each_bug_at_its_pool_index_plus_one():
    run = read_run(FIXTURES / "unfinished")
    assert run.pool_size == 6
    # failureseedbug: unique bugs on pool states 0, 3, 5 (the one on state 6 is unfinished)
    assert cumulative_unique(run.bugs, "failureseedbug", 6).tolist() == [0, 1, 1, 1, 2, 2, 3]
    # mmseedbugext: one unique bug on state 1, its duplicates (states 1 and 4) do not count
    assert cumulative_unique(run.bugs, "mmseedbugext", 6).tolist() == [0, 0, 1, 1, 1, 1, 1]
    assert cumulative_unique(run.bugs, "mmbug", 6).tolist() == [0, 0, 0, 0, 1, 1, 1]
    assert cumulative_unique(run.bugs, "perfectbug", 6).tolist() == [0] * 7


def test_cumulative_unique_on_a_real_campaign_ends_at_the_summary_count(toy_dir):
    run = read_run(toy_dir)
    summary = json.loads((toy_dir / "summary.json").read_text())
    for oracle, tally in summary["oracles"].items():
        curve = cumulative_unique(run.bugs, oracle, run.pool_size)
        assert curve[-1] == tally["unique_bugs"]
        assert np.all(np.diff(curve) >= 0)


def test_a_campaign_without_summary_is_derived_from_its_records():
    run = read_run(FIXTURES / "unfinished")
    assert not run.finished
    assert run.oracles == ["failureseedbug", "mmseedbugext", "mmbug"]
    counts = run.counts
    assert (counts["failureseedbug"].bugs, counts["failureseedbug"].unique_bugs) == (3, 3)
    assert (counts["mmseedbugext"].bugs, counts["mmseedbugext"].unique_bugs) == (3, 1)
    assert counts["mmseedbugext"].flagged_states == 2
    assert counts["mmbug"].seconds_per_state is None
    # B000007 concerns state 6, which has no pool record: its judgement was cut off.
    assert run.dropped_bugs == 1
    assert [b["id"] for b in run.bugs][-1] == "B000006"
    assert run.bug_lines == list(range(7))
    assert any("no summary.json" in note for note in run.notes)


def test_a_finished_campaign_takes_its_counts_from_the_summary():
    run = read_run(FIXTURES / "finished")
    assert run.finished and run.pool_size == 4
    assert run.counts["mmbug"].seconds_per_state == 0.5
    assert run.counts["failureseedbug"].bugs == 2


def test_missing_folder(tmp_path):
    with pytest.raises(ReportError, match=r"no such folder"):
        read_run(tmp_path / "nope")


def test_a_file_is_not_a_folder_and_the_message_points_at_its_folder():
    with pytest.raises(ReportError, match=r"not a folder \(pass its folder"):
        read_run(FIXTURES / "finished" / "bugs.jsonl")


def test_a_folder_without_campaign_json(tmp_path):
    with pytest.raises(ReportError, match=r"not a campaign folder \(no campaign.json\)"):
        read_run(tmp_path)


def test_a_corrupt_bug_line_is_reported_with_its_line(tmp_path):
    shutil.copytree(FIXTURES / "finished", tmp_path / "c")
    path = tmp_path / "c" / "bugs.jsonl"
    lines = path.read_text().splitlines()
    lines[1] = "{not json"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ReportError, match=r"bugs.jsonl:2: not a JSON record"):
        read_run(tmp_path / "c")


def test_a_torn_last_line_from_a_kill_is_dropped(tmp_path):
    shutil.copytree(FIXTURES / "unfinished", tmp_path / "k")
    with (tmp_path / "k" / "bugs.jsonl").open("a") as fh:
        fh.write('{"id": "B000008", "oracle": "mmb')
    run = read_run(tmp_path / "k")
    assert run.counts["failureseedbug"].bugs == 3
