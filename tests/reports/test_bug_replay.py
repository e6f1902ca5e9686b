import copy
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pifuzz_dsl.reports.bug_replay import (
    ReplayUsageError,
    campaign_evidence,
    read_bug_records,
    replay_bug,
    select_record,
)
from tests.reports.toy_helpers import FIXTURES, open_toy_campaign


def test_every_recorded_bug_reproduces(toy_dir):
    opened = open_toy_campaign(toy_dir)
    records = read_bug_records(toy_dir / "bugs.jsonl")
    assert len(records) > 20
    for line, record in enumerate(records):
        result = replay_bug(opened, record, line)
        assert result.reproduced, (record["id"], result.result.checks)


def test_every_recorded_bug_reproduces_in_a_fresh_process(toy_dir):
    script = Path(__file__).with_name("replay_all.py")
    root = Path(__file__).parents[2]
    env = {**os.environ, "PYTHONPATH": str(root)}
    out = subprocess.run(
        [sys.executable, str(script), str(toy_dir)],
        capture_output=True,
        text=True,
        check=True,
        cwd=root,
        env=env,
    )
    result = json.loads(out.stdout)
    assert result == {"records": len(read_bug_records(toy_dir / "bugs.jsonl")), "failed": []}


def test_a_tampered_seed_does_not_reproduce(toy_dir):
    records = read_bug_records(toy_dir / "bugs.jsonl")
    record = next(r for r in records if r["oracle"] == "mmseedbugbasic")
    opened = open_toy_campaign(toy_dir)
    tampered = json.loads(json.dumps(record))
    tampered["state"]["obstacles"] = []  # nothing left to crash into
    result = replay_bug(opened, tampered)
    assert not result.reproduced
    assert (f"the bug state is pool state {record['pool_index']}", False) in result.result.checks
    assert ("the policy fails on the bug state under its seed", False) in result.result.checks


def test_picture_rows_name_the_runs_state_and_seed(toy_dir):
    records = read_bug_records(toy_dir / "bugs.jsonl")
    opened = open_toy_campaign(toy_dir)
    seed_bug = next(r for r in records if r["oracle"] == "mmseedbugbasic")
    rows = replay_bug(opened, seed_bug, for_picture=True).rows
    assert [r.role for r in rows] == ["bug", "witness"]
    assert all(r.seed == seed_bug["seed"] for r in rows)
    mmbug = next(r for r in records if r["oracle"] == "mmbug")
    rows = replay_bug(opened, mmbug, for_picture=True).rows
    assert rows[0].seed in mmbug["evidence"]["phi_seeds"]
    # the picture of a P_φ-bug shows a seed where the two runs differ
    assert rows[0].run.outcome.value == "failure" and rows[1].run.outcome.value == "success"


def test_select_record_by_index_or_id():
    path = FIXTURES / "finished" / "bugs.jsonl"
    records = read_bug_records(path)
    assert select_record(records, path, 1, None)[1]["id"] == "B000001"
    assert select_record(records, path, None, "B000002")[0] == 2
    assert select_record(records, path, 2, "B000002")[0] == 2


@pytest.mark.parametrize(
    ("index", "bug_id", "message"),
    [
        (3, None, r"--index 3 is out of range \(0..2\)"),
        (-1, None, r"--index -1 is out of range"),
        (None, "B999999", r"no bug with id 'B999999'"),
        (1, "B000002", r"record 1 is 'B000001', not 'B000002'"),
        (None, None, r"name the bug to replay with --index"),
    ],
)
def test_select_record_usage_errors(index, bug_id, message):
    path = FIXTURES / "finished" / "bugs.jsonl"
    with pytest.raises(ReplayUsageError, match=message):
        select_record(read_bug_records(path), path, index, bug_id)


# -- any edit of a record: refused (or harmless), never a traceback ----------------------------
JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-3, 10**12) | st.floats(allow_nan=True)
    | st.text(max_size=4),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=3), inner,
                                                                max_size=3),
    max_leaves=5,
)
HARMLESS = {("elapsed_s",), ("unique",), ("duplicate_of",), ("pool_size",), ("id",)}
HARMLESS_EVIDENCE = {"proof", "claim", "confirmation", "test", "hypothesis", "solvable",
                     "selection_seeds_derivation", "confirm_seeds_derivation"}


def _paths(node, prefix=()):
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, (*prefix, i))


def _harmless(path) -> bool:
    return path[:1] in HARMLESS or (
        len(path) >= 2 and path[0] == "evidence" and path[1] in HARMLESS_EVIDENCE)


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_an_edited_record_is_refused_or_the_edit_was_harmless(toy_dir, data):
    opened = open_toy_campaign(toy_dir)
    evidence = _EVIDENCE.setdefault(str(toy_dir), campaign_evidence(opened))
    record = data.draw(st.sampled_from(read_bug_records(toy_dir / "bugs.jsonl")))
    path = data.draw(st.sampled_from([p for p in _paths(record) if p]), label="path")
    value = data.draw(JSON_VALUES, label="value")
    forged = copy.deepcopy(record)
    node = forged
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    result = replay_bug(opened, forged, evidence=evidence)  # must not raise
    if result.status == "verified":  # "failed" and "unverifiable" both exit 1
        assert _harmless(path) or forged == record, (path, value, result.result.checks)


_EVIDENCE: dict[str, object] = {}
