"""The typed, versioned campaign records (engine/records.py) and their one loader.

Version 1 folders (tests/fixtures/campaigns/v1, written by pifuzz before the records were
versioned) must keep loading, reporting and replaying; a campaign written now must give
the same bug records as the fixture did for the same seed (apart from timing); and any
malformed record is one ``RecordError`` naming its file, line and field — never another
exception.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pifuzz_dsl.engine import records
from pifuzz_dsl.engine.records import (
    RECORD_VERSION,
    RecordError,
    load_folder,
    parse_bug_record,
    parse_campaign_meta,
    parse_pool_record,
    parse_summary,
    read_campaign_meta,
)
from pifuzz_dsl.engine.store import BUGS_FILE, CAMPAIGN_FILE, POOL_FILE, SUMMARY_FILE, StoreError
from pifuzz_dsl.reports.report import write_report
from pifuzz_dsl.reports.runs import read_run

ROOT = Path(__file__).resolve().parents[2]
V1 = ROOT / "tests" / "fixtures" / "campaigns" / "v1"
FOLDERS = sorted(p for p in V1.iterdir() if p.is_dir())
WEAK_DQN = "tests/fixtures/policies/highway_dqn_50k.zip"
SPEC_V0 = "specs/highway_v0.relax"
"""The fixtures ran specs/highway.relax when it was the v0 traffic (now highway_v0.relax)."""
TIMING = {"elapsed_s", "oracle_seconds"}
"""Fields that depend on the machine's speed, not on the campaign."""


def copy_of(folder: Path, tmp_path: Path) -> Path:
    out = tmp_path / folder.name
    shutil.copytree(folder, out)
    return out


def lines(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def without(record: dict[str, Any], keys: set[str]) -> dict[str, Any]:
    return {k: v for k, v in record.items() if k not in keys}


# -- version 1 folders keep loading ----------------------------------------------------------
def test_the_fixtures_are_version_1_folders() -> None:
    assert [p.name for p in FOLDERS] == ["highway_ext_seed23", "highway_seed9"]
    for folder in FOLDERS:
        raw = json.loads((folder / CAMPAIGN_FILE).read_text())
        assert "record_version" not in raw  # written before the records were versioned


@pytest.mark.parametrize("folder", FOLDERS, ids=lambda p: p.name)
def test_a_version_1_folder_loads_every_record_typed(folder: Path) -> None:
    loaded = load_folder(folder)
    assert loaded.record_version == 1
    assert loaded.meta.options.record_duplicates  # version 1 wrote every duplicate
    assert loaded.meta.as_dict() == json.loads((folder / CAMPAIGN_FILE).read_text())
    assert loaded.summary is not None
    assert loaded.summary.record_version == 1
    for n, raw in enumerate(loaded.pool, start=1):
        pool = parse_pool_record(raw, folder / POOL_FILE, n)
        assert pool.index == n - 1 and pool.judgement is not None
    bugs = [parse_bug_record(raw, folder / BUGS_FILE, n)
            for n, raw in enumerate(loaded.bugs, start=1)]
    for name, tally in loaded.summary.oracles.items():
        assert tally.bugs == sum(b.oracle == name for b in bugs)


@pytest.mark.parametrize("folder", FOLDERS, ids=lambda p: p.name)
def test_a_version_1_folder_reports(folder: Path, tmp_path: Path) -> None:
    run = read_run(folder)
    assert run.finished and run.bugs
    report = write_report([run], tmp_path / "report").read_text()
    assert "Top unique bugs" in report and "B000000" in report


@pytest.mark.timeout(600)
@pytest.mark.parametrize("folder", FOLDERS, ids=lambda p: p.name)
def test_a_version_1_folder_replays_every_record_verified(folder: Path, tmp_path: Path) -> None:
    """The fixtures' absolute paths (``policy.resolved``, ``trust.spec_file``) no longer
    exist: a moved campaign finds its policy by its relative source, from the repository."""
    out = replay_all(copy_of(folder, tmp_path))
    n = len(lines(folder / BUGS_FILE))
    assert f"{n} of {n} bug records reproduced ({n} verified, 0 failed" in out, out[-3000:]


# -- behaviour is unchanged: the same command gives the same bugs -----------------------------
FIXTURE_COMMANDS = {
    "highway_seed9": ["--pool-size", "2", "--seed", "9"],
    "highway_ext_seed23": ["--pool-size", "1", "--seed", "23", "--oracle", "mmseedbugext",
                           "--record-duplicates"],
}


def fuzz(out: Path, *args: str) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "pifuzz_dsl.cli.main", "fuzz", SPEC_V0, "--policy", WEAK_DQN,
         *args, "--quiet", "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]


def replay_all(root: Path) -> str:
    done = subprocess.run(
        [sys.executable, "-m", "pifuzz_dsl.cli.main", "replay", str(root), "--all"],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return " ".join(done.stdout.split())


@pytest.mark.timeout(600)
@pytest.mark.parametrize("folder", FOLDERS, ids=lambda p: p.name)
def test_the_fixture_campaign_run_again_writes_the_same_bugs(folder: Path,
                                                             tmp_path: Path) -> None:
    """bugs.jsonl of the same seed is identical to version 1's apart from timing; the
    pool records too, apart from timing and the judgement's cost counters."""
    out = tmp_path / "again"
    fuzz(out, *FIXTURE_COMMANDS[folder.name])
    old, new = lines(folder / BUGS_FILE), lines(out / BUGS_FILE)
    assert [without(b, TIMING) for b in new] == [without(b, TIMING) for b in old]
    cost = TIMING | {"judgement"}
    assert [without(p, cost) for p in lines(out / POOL_FILE)] == [
        without(p, cost) for p in lines(folder / POOL_FILE)]
    meta = read_campaign_meta(out)
    assert meta.record_version == RECORD_VERSION
    summary = records.read_summary(out)
    assert summary is not None and summary.record_version == RECORD_VERSION
    old_summary = json.loads((folder / SUMMARY_FILE).read_text())
    for name, tally in summary.oracles.items():
        assert (tally.bugs, tally.unique_bugs, tally.flagged_states) == tuple(
            old_summary["oracles"][name][k] for k in ("bugs", "unique_bugs", "flagged_states"))


# -- versions ---------------------------------------------------------------------------------
def test_absence_is_version_1_and_a_newer_version_is_refused(tmp_path: Path) -> None:
    raw = json.loads((FOLDERS[0] / CAMPAIGN_FILE).read_text())
    assert parse_campaign_meta(raw, tmp_path / CAMPAIGN_FILE).record_version == 1
    assert parse_campaign_meta({**raw, "record_version": 2}, tmp_path).record_version == 2
    with pytest.raises(RecordError, match=r"record_version 3 is newer than this pifuzz"):
        parse_campaign_meta({**raw, "record_version": RECORD_VERSION + 1}, tmp_path)
    summary = json.loads((FOLDERS[0] / SUMMARY_FILE).read_text())
    with pytest.raises(RecordError, match=r"summary.json: record_version 3 is newer"):
        parse_summary({**summary, "record_version": 3}, tmp_path / SUMMARY_FILE)


def test_the_loader_names_a_missing_folder_and_a_missing_record(tmp_path: Path) -> None:
    with pytest.raises(StoreError, match="no such campaign folder"):
        read_campaign_meta(tmp_path / "nope")
    with pytest.raises(StoreError, match=r"holds no campaign \(no campaign.json\)"):
        read_campaign_meta(tmp_path)


def test_a_record_read_keeps_its_exact_values() -> None:
    """A reader that rewrites campaign.json (resume) writes back what it read: no int
    becomes a float, no default is added."""
    raw = {"master_seed": 1, "oracles": ["mmbug"], "policy": {"source": "p"},
           "spec": {"domain": "d"}, "options": {"time_limit": 60}, "mine": [1]}
    meta = parse_campaign_meta(raw, Path("campaign.json"))
    assert json.dumps(meta.as_dict()) == json.dumps(raw)
    assert meta.options.time_limit == 60.0 and meta.options.batched


# -- one error type, with the file, the line and the field ------------------------------------
BAD_VALUES = st.one_of(st.none(), st.booleans(), st.text(max_size=5), st.just(-1),
                       st.just([1, "a"]), st.just({"x": None}), st.just(1.5))


def _paths(value: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix] if prefix else []
    if isinstance(value, dict):
        for k, v in value.items():
            out += _paths(v, (*prefix, k))
    return out


def _replace(value: Any, path: tuple[Any, ...], new: Any) -> Any:
    if not path:
        return new
    copy = dict(value)
    copy[path[0]] = _replace(value[path[0]], path[1:], new)
    return copy


REAL_META = json.loads((FOLDERS[1] / CAMPAIGN_FILE).read_text())
REAL_POOL = lines(FOLDERS[1] / POOL_FILE)[0]
REAL_BUG = lines(FOLDERS[1] / BUGS_FILE)[0]
REAL_SUMMARY = json.loads((FOLDERS[1] / SUMMARY_FILE).read_text())
CASES = [("campaign", REAL_META, parse_campaign_meta), ("pool", REAL_POOL, parse_pool_record),
         ("bug", REAL_BUG, parse_bug_record), ("summary", REAL_SUMMARY, parse_summary)]


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=st.sampled_from(CASES), data=st.data(), value=BAD_VALUES, line=st.integers(1, 99))
def test_any_edited_field_is_accepted_or_a_record_error_naming_file_line_and_field(
        case: Any, data: st.DataObject, value: Any, line: int) -> None:
    """Every field of a real record of each kind is replaced by a value of another kind:
    the parse accepts it (the field takes any JSON, like a state) or raises RecordError,
    whose message starts with the file (and line) and names the field it kept."""
    kind, record, parse = case
    path = data.draw(st.sampled_from(_paths(record)))
    edited = _replace(record, path, value)
    where = Path("/c") / f"{kind}.json"
    try:
        if kind in ("pool", "bug"):
            parse(edited, where, line)
        else:
            parse(edited, where)
    except RecordError as err:
        prefix = f"{where}:{line}: " if kind in ("pool", "bug") else f"{where}: "
        assert str(err).startswith(prefix), str(err)
        assert err.path == where and err.line == (line if kind in ("pool", "bug") else None)
        assert err.field and err.field.split(".")[0] in {str(p) for p in path} | {
            "record_version"}, (err.field, path)
        assert "\n" not in str(err)


@settings(max_examples=100, deadline=None)
@given(value=st.one_of(st.lists(st.integers(), max_size=3), st.integers(), st.text(max_size=3),
                       st.none()))
def test_a_record_that_is_not_an_object_is_a_record_error(value: Any) -> None:
    for kind, _, parse in CASES:
        with pytest.raises(RecordError, match="not a JSON object"):
            parse(value, Path(f"/c/{kind}"))


def test_the_store_refuses_to_write_a_campaign_record_readers_would_refuse(
        tmp_path: Path) -> None:
    from pifuzz_dsl.engine.store import CampaignStore

    with pytest.raises(RecordError, match=r"campaign.json: master_seed: Field required"):
        CampaignStore.create(tmp_path / "c", {"oracles": []}, {})
    assert not (tmp_path / "c" / CAMPAIGN_FILE).exists()


# -- duplicates are counted, not written, unless asked for (version 2) -------------------------
@pytest.mark.timeout(600)
def test_without_record_duplicates_only_the_first_of_each_repeat_is_written(
        tmp_path: Path) -> None:
    """The version 1 fixture holds one MMSeedBugExt bug and 38 repeats of it; run again
    without --record-duplicates the campaign writes the bug alone (the same record), counts
    the 38, judges the state the same way, and replays."""
    folder = V1 / "highway_ext_seed23"
    out = tmp_path / "nodup"
    fuzz(out, "--pool-size", "1", "--seed", "23", "--oracle", "mmseedbugext")
    old, new = lines(folder / BUGS_FILE), lines(out / BUGS_FILE)
    firsts = [b for b in old if b["duplicate_of"] is None]
    assert [without(b, TIMING) for b in new] == [without(b, TIMING) for b in firsts]
    summary = records.read_summary(out)
    assert summary is not None
    ext = summary.oracles["mmseedbugext"]
    assert ext.duplicates_skipped == len(old) - len(firsts) == 38
    assert ext.bugs == len(new) and ext.flagged_states == 1
    pool = lines(out / POOL_FILE)[0]
    assert pool["judgement"]["duplicates_skipped"] == {"mmseedbugext": 38}
    assert pool["judgement"]["bugs"] == len(new)
    assert pool["verdicts"] == lines(folder / POOL_FILE)[0]["verdicts"]
    assert pool["judgement"]["rollouts"] < lines(folder / POOL_FILE)[0]["judgement"]["rollouts"]
    assert read_campaign_meta(out).options.record_duplicates is False
    n = len(new)
    assert f"{n} of {n} bug records reproduced ({n} verified" in replay_all(out)
