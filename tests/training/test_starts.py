"""`load_starts` on a real campaign (tests/fixtures/training/highway_v1_seed31): every
unique bug state once, under its record's seed, then the witnesses; an oracle filter; a
folder without bugs or with a broken record is one message naming the file."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from pifuzz_dsl.training import StartsError, load_starts

ROOT = Path(__file__).resolve().parents[2]
CAMPAIGN = ROOT / "tests" / "fixtures" / "training" / "highway_v1_seed31"


def bug_records() -> list[dict]:
    return [json.loads(line) for line in (CAMPAIGN / "bugs.jsonl").read_text().splitlines()]


def test_every_unique_bug_state_and_witness_once_under_its_seed() -> None:
    starts = load_starts(CAMPAIGN)
    recs = bug_records()
    expected = {(json.dumps(r["state"], sort_keys=True), r["seed"]) for r in recs}
    expected |= {(json.dumps(r["witness"]["state"], sort_keys=True), r["seed"])
                 for r in recs if r.get("witness")}
    got = [(json.dumps(s.state, sort_keys=True), s.seed) for s in starts]
    assert len(got) == len(set(got)) == len(expected)
    assert set(got) == expected
    kinds = [s.kind for s in starts]
    assert kinds == sorted(kinds)  # bugs first ("bug" < "witness"), then witnesses
    assert "witness" in kinds


def test_oracle_filter_and_no_witnesses() -> None:
    perfect = load_starts(CAMPAIGN, oracles=["perfectseedbug"])
    recs = [r for r in bug_records() if r["oracle"] == "perfectseedbug"]
    assert [s.seed for s in perfect] == [r["seed"] for r in recs]
    assert all(s.kind == "bug" and s.oracle == "perfectseedbug" for s in perfect)
    basic = load_starts(CAMPAIGN, oracles=["mmseedbugbasic"], witnesses=False)
    assert all(s.kind == "bug" for s in basic)
    assert len(load_starts(CAMPAIGN, oracles=["mmseedbugbasic"])) > len(basic)


def test_duplicates_are_left_out(tmp_path: Path) -> None:
    folder = tmp_path / "c"
    shutil.copytree(CAMPAIGN, folder)
    recs = bug_records()
    recs[0]["unique"] = False
    (folder / "bugs.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    ids = {s.bug_id for s in load_starts(folder, oracles=[recs[0]["oracle"]])}
    assert recs[0]["id"] not in ids


@pytest.mark.parametrize("edit", ["empty", "broken", "missing", "other-oracle"])
def test_no_usable_start_is_one_message(tmp_path: Path, edit: str) -> None:
    folder = tmp_path / "c"
    shutil.copytree(CAMPAIGN, folder)
    oracles = None
    if edit == "empty":
        (folder / "bugs.jsonl").write_text("")
    elif edit == "broken":
        lines = (folder / "bugs.jsonl").read_text().splitlines()
        lines[2] = json.dumps({"oracle": "failureseedbug", "seed": "seven", "state": {}})
        (folder / "bugs.jsonl").write_text("\n".join(lines) + "\n")
    elif edit == "missing":
        shutil.rmtree(folder)
    else:
        oracles = ["mmbug"]
    with pytest.raises(StartsError) as info:
        load_starts(folder, oracles=oracles)
    message = str(info.value)
    assert str(folder) in message
    if edit == "broken":
        assert "bugs.jsonl:3" in message and "seed" in message
