"""The campaign folder as an attacker (or a failing disk) leaves it: torn, missing,
garbled and duplicated lines, bugs of states the pool does not hold, an edited
campaign.json, and two writers at once.

Toy campaigns are damaged and resumed in this process; hypothesis draws the damage
(where bugs.jsonl is cut, which line is lost). The promise checked each time: after the
resume, bugs.jsonl and pool.jsonl are what the undamaged campaign wrote (ids included),
and a repair that re-judged anything said so. The lock and the CLI's messages are
checked with real `pifuzz fuzz` processes on Highway.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pifuzz_dsl.engine.campaign import Campaign, CampaignOptions, resolve_oracles
from pifuzz_dsl.engine.executors import ProcessExecutor
from pifuzz_dsl.engine.loading import LoadError
from pifuzz_dsl.engine.resume import check_records, remember_limits
from pifuzz_dsl.engine.store import (
    BUGS_FILE,
    LOCK_FILE,
    POOL_FILE,
    CampaignLock,
    CampaignStore,
    StoreError,
    load_campaign,
    plan_repair,
)
from pifuzz_dsl.reports.bug_replay import read_bug_records, replay_bug
from tests.fixtures.toy_domain import (
    GreedyToyPolicy,
    ToyAdapter,
    ToyContextFactory,
    toy_compiled,
)
from tests.reports.toy_helpers import make_toy_campaign, open_toy_campaign

ROOT = Path(__file__).resolve().parents[2]
POOL = 20
TIMING = {"elapsed_s", "oracle_seconds"}
DAMAGE = settings(max_examples=10, deadline=None,
                  suppress_health_check=[HealthCheck.function_scoped_fixture])


def strip(records: list[dict[str, Any]], *, counts: bool = True) -> list[dict[str, Any]]:
    out = [{k: v for k, v in r.items() if k not in TIMING} for r in records]
    if not counts:
        for r in out:
            if isinstance(r.get("judgement"), dict):
                r["judgement"] = {k: v for k, v in r["judgement"].items() if k != "bugs"}
    return out


def lines(path: Path) -> list[str]:
    return path.read_text().splitlines(keepends=True)


def resume_toy(root: Path, pool_size: int | None = POOL, workers: int = 0
               ) -> tuple[list[str], dict[str, Any]]:
    """What `pifuzz fuzz --resume` does, on the toy domain: check, repair, continue."""
    meta = json.loads((root / "campaign.json").read_text())
    adapter, compiled = ToyAdapter(), toy_compiled()
    check_records(root, meta, compiled)
    opts = CampaignOptions(oracles=resolve_oracles(None, adapter),
                           master_seed=meta["master_seed"], pool_size=pool_size)
    store, records = CampaignStore.reopen(root)
    notes = [*records["notes"], *remember_limits(root, meta, opts, records, pool_size, None)]
    executor = ProcessExecutor(ToyContextFactory(opts), opts.oracles, workers) if workers else None
    campaign = Campaign(compiled, adapter, GreedyToyPolicy(), opts, store, executor=executor)
    campaign.restore(records)
    try:
        return notes, campaign.run()
    finally:
        if executor is not None:
            executor.close()
        store.close()


@pytest.fixture(scope="module")
def whole(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_toy_campaign(tmp_path_factory.mktemp("whole") / "toy", seed=5, pool_size=POOL)


def damaged_copy(whole: Path, factory: pytest.TempPathFactory, *, old: bool = False) -> Path:
    """A copy of the finished campaign; ``old``: pool records as an older pifuzz wrote them
    (without the bug count of each state)."""
    out = factory.mktemp("damaged") / "c"
    shutil.copytree(whole, out)
    (out / "summary.json").unlink()
    if old:
        pool = [json.loads(x) for x in lines(out / POOL_FILE)]
        for r in pool:
            r["judgement"].pop("bugs")
        (out / POOL_FILE).write_text("".join(json.dumps(r) + "\n" for r in pool))
    return out


def assert_same_as(whole: Path, damaged: Path, *, old: bool = False) -> None:
    a, b = load_campaign(whole), load_campaign(damaged)
    assert strip(b["bugs"]) == strip(a["bugs"])
    assert strip(b["pool"], counts=not old) == strip(a["pool"], counts=not old)


def test_the_toy_campaign_has_states_with_several_bugs(whole: Path) -> None:
    bugs = read_bug_records(whole / BUGS_FILE)
    per_state: dict[int, int] = {}
    for b in bugs:
        per_state[b["pool_index"]] = per_state.get(b["pool_index"], 0) + 1
    assert len(bugs) > 20 and max(per_state.values()) >= 3


@DAMAGE
@given(cut=st.floats(0.0, 1.0), old=st.booleans())
def test_a_truncated_bugs_file_gives_the_same_bugs_after_resume(
    whole: Path, tmp_path_factory: pytest.TempPathFactory, cut: float, old: bool
) -> None:
    damaged = damaged_copy(whole, tmp_path_factory, old=old)
    data = (damaged / BUGS_FILE).read_bytes()
    at = int(cut * len(data))
    (damaged / BUGS_FILE).write_bytes(data[:at])
    lost = data[:at].count(b"\n") < data.count(b"\n")
    notes, _ = resume_toy(damaged)
    assert_same_as(whole, damaged, old=old)
    if lost:
        assert any("judged again" in n for n in notes), notes  # never a silent drop


@DAMAGE
@given(data=st.data(), how=st.sampled_from(["delete", "garble", "duplicate"]))
def test_a_lost_garbled_or_repeated_bug_line_gives_the_same_bugs_after_resume(
    whole: Path, tmp_path_factory: pytest.TempPathFactory, data: st.DataObject, how: str
) -> None:
    damaged = damaged_copy(whole, tmp_path_factory)
    bug_lines = lines(damaged / BUGS_FILE)
    n = data.draw(st.integers(0, len(bug_lines) - 1), label="line")
    if how == "delete":
        del bug_lines[n]
    elif how == "garble":
        bug_lines[n] = bug_lines[n][: len(bug_lines[n]) // 2] + "\n"
    else:
        bug_lines.insert(n, bug_lines[n])
    (damaged / BUGS_FILE).write_text("".join(bug_lines))
    notes, _ = resume_toy(damaged)
    assert_same_as(whole, damaged)
    # said: a damaged line by its number; a deleted last line leaves no line to name, so
    # the count its pool record keeps says it (``pool state N has k bug records ...``)
    assert any(note.startswith(f"{BUGS_FILE}: ") for note in notes), notes


def test_the_repair_names_the_line_and_the_states(whole: Path,
                                                  tmp_path_factory: pytest.TempPathFactory
                                                  ) -> None:
    damaged = damaged_copy(whole, tmp_path_factory)
    bug_lines = lines(damaged / BUGS_FILE)
    victim = json.loads(bug_lines[10])
    bug_lines[10] = '{"id": "B0000'  # torn in the middle of the file
    (damaged / BUGS_FILE).write_text("".join(bug_lines))
    plan = plan_repair(damaged)
    assert len(plan.notes) == 1
    assert plan.notes[0].startswith(f"{BUGS_FILE}: line 11 is not a JSON record")
    assert f"pool states {json.loads(bug_lines[9])['pool_index']}–{POOL - 1}" in plan.notes[0]
    assert plan.rejudge and plan.rejudge[0]["index"] <= victim["pool_index"]
    assert [b["id"] for b in plan.bugs] == [f"B{i:06d}" for i in range(len(plan.bugs))]


def test_a_resume_with_worker_processes_rejudges_and_continues_the_same_way(
    whole: Path, tmp_path_factory: pytest.TempPathFactory
) -> None:
    """Worker processes hand judgements back in pool order from the resumed campaign's
    first state (they used to wait for state 0, and dropped every state of the session)."""
    damaged = damaged_copy(whole, tmp_path_factory)
    pool_lines = lines(damaged / POOL_FILE)
    (damaged / POOL_FILE).write_text("".join(pool_lines[:14]))
    data = (damaged / BUGS_FILE).read_bytes()
    (damaged / BUGS_FILE).write_bytes(data[: len(data) // 3])
    notes, summary = resume_toy(damaged, workers=2)
    assert any("judged again before the campaign goes on" in n for n in notes), notes
    assert summary["pool_size"] == POOL
    assert_same_as(whole, damaged)


def test_bugs_of_states_the_pool_does_not_hold_are_judged_again(
    whole: Path, tmp_path_factory: pytest.TempPathFactory
) -> None:
    """pool.jsonl cut back (a lost tail, an edit): every bug whose pool_index it lacks is
    dropped with a note, and the fuzzer finds those states again and judges them."""
    damaged = damaged_copy(whole, tmp_path_factory)
    pool_lines = lines(damaged / POOL_FILE)
    (damaged / POOL_FILE).write_text("".join(pool_lines[:8]))
    notes, _ = resume_toy(damaged)
    assert any("which pool.jsonl does not hold (it ends at 8)" in n for n in notes), notes
    assert_same_as(whole, damaged)


def test_a_routine_kill_needs_no_note(whole: Path,
                                      tmp_path_factory: pytest.TempPathFactory) -> None:
    """A kill while state 12 is judged: its pool record torn, some of its bugs written."""
    damaged = damaged_copy(whole, tmp_path_factory)
    pool_lines = lines(damaged / POOL_FILE)
    (damaged / POOL_FILE).write_text("".join(pool_lines[:12]) + pool_lines[12][:30])
    bug_lines = [b for b in lines(damaged / BUGS_FILE) if json.loads(b)["pool_index"] <= 12]
    (damaged / BUGS_FILE).write_text("".join(bug_lines[:-1]) + bug_lines[-1][:20])
    plan = plan_repair(damaged)
    assert plan.notes == [] and plan.rejudge == [] and len(plan.pool) == 12
    notes, _ = resume_toy(damaged, pool_size=None)
    assert notes == ["--pool-size 20, remembered from the campaign "
                                              "(give --pool-size to change it)"]
    assert_same_as(whole, damaged)


# -- campaign.json against the records --------------------------------------------------------
@pytest.mark.parametrize(
    ("edit", "compiled", "field"),
    [
        (lambda m: m.update(master_seed=6), {}, "master_seed (6) disagrees with pool.jsonl"),
        (lambda m: m["oracles"].remove("mmbug"), {}, "oracles ("),
        (lambda m: m["settings"].update(div_thresh=0.25), {},
         "settings.div_thresh (0.25) disagrees with the campaign's IR copy"),
        (lambda m: m["settings"].update(div_thresh=40.0), {"div_thresh": 40.0},
         "settings.div_thresh (40.0) disagrees with pool.jsonl: pool state 1 lies"),
        (lambda m: m["settings"].update(walk_length=0), {"walk_length": 0},
         "settings.walk_length (0) disagrees with pool.jsonl"),
        (lambda m: m["settings"].update(phi_seeds=5), {"phi_seeds": 5},
         "settings.phi_seeds (5) disagrees with bugs.jsonl"),
        (lambda m: m["settings"].update(oracle_budget=1), {"oracle_budget": 1},
         "settings.oracle_budget (1) disagrees with bugs.jsonl"),
    ],
)
def test_an_edited_campaign_json_is_refused_naming_the_field(
    whole: Path, tmp_path: Path, edit: Any, compiled: dict[str, Any], field: str
) -> None:
    meta = json.loads((whole / "campaign.json").read_text())
    edit(meta)
    with pytest.raises(LoadError) as err:
        check_records(whole, meta, toy_compiled(**compiled))
    assert field in str(err.value)
    assert "is not resumed" in str(err.value)


def test_the_recorded_campaign_json_agrees_with_its_records(whole: Path) -> None:
    check_records(whole, json.loads((whole / "campaign.json").read_text()), toy_compiled())


def test_resume_remembers_pool_size_and_time_limit(whole: Path,
                                                   tmp_path_factory: pytest.TempPathFactory
                                                   ) -> None:
    damaged = damaged_copy(whole, tmp_path_factory)
    notes, summary = resume_toy(damaged, pool_size=None)
    assert "--pool-size 20, remembered from the campaign (give --pool-size to change it)" in notes
    assert summary["pool_size"] == POOL
    resume_toy(damaged, pool_size=24)
    assert json.loads((damaged / "campaign.json").read_text())["options"]["pool_size"] == 24
    notes, summary = resume_toy(damaged, pool_size=None)
    assert summary["pool_size"] == 24 and "--pool-size 24" in notes[0]
    meta = json.loads((damaged / "campaign.json").read_text())
    loaded = load_campaign(damaged)
    records = {k: loaded[k] for k in ("pool", "bugs", "errors")}
    opts = CampaignOptions(oracles=[])
    with_time = {**meta, "options": {**meta["options"], "time_limit": 1e4}}
    notes = remember_limits(damaged, with_time, opts, records, 24, None)
    assert opts.total_time_limit == 1e4
    assert any("for the whole campaign, remembered from it" in n for n in notes)
    remember_limits(damaged, meta, opts, records, 24, 5.0)  # a new --time-limit 5
    recorded = json.loads((damaged / "campaign.json").read_text())["options"]["time_limit"]
    elapsed = max(r["elapsed_s"] for r in records["pool"][-1:] + records["bugs"][-1:])
    assert recorded == pytest.approx(elapsed + 5.0)


# -- one writer at a time ---------------------------------------------------------------------
LOCKER = "import sys; from pifuzz_dsl.engine.store import CampaignLock; " \
         "CampaignLock.acquire(__import__('pathlib').Path(sys.argv[1]))"


def test_a_second_writer_is_refused_with_the_holders_pid(whole: Path, tmp_path: Path) -> None:
    folder = tmp_path / "c"
    shutil.copytree(whole, folder)
    lock = CampaignLock.acquire(folder)
    try:
        assert (folder / LOCK_FILE).read_text().strip() == str(os.getpid())
        other = subprocess.run([sys.executable, "-c", LOCKER, str(folder)], cwd=ROOT,
                               capture_output=True, text=True, timeout=60)
        assert other.returncode != 0
        assert f"another pifuzz process (pid {os.getpid()}) is writing this campaign" in (
            other.stderr)
        with pytest.raises(StoreError, match=f"pid {os.getpid()}"):
            CampaignStore.reopen(folder)
        with pytest.raises(StoreError, match=f"pid {os.getpid()}"):
            CampaignStore.create(folder, {}, {})
    finally:
        lock.release()
    again = subprocess.run([sys.executable, "-c", LOCKER, str(folder)], cwd=ROOT,
                           capture_output=True, text=True, timeout=60)
    assert again.returncode == 0, again.stderr  # released, and a dead holder holds nothing


def test_replay_needs_no_lock_and_changes_nothing(whole: Path) -> None:
    def digest() -> dict[str, str]:
        return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
                for p in sorted(whole.iterdir()) if p.name != LOCK_FILE}

    before = digest()
    lock = CampaignLock.acquire(whole)
    try:
        opened = open_toy_campaign(whole)
        records = read_bug_records(whole / BUGS_FILE)
        assert all(replay_bug(opened, r, n).status == "verified" for n, r in enumerate(records))
    finally:
        lock.release()
    assert digest() == before


# -- the CLI, real processes on Highway --------------------------------------------------------
SPEC = ROOT / "specs" / "highway.relax"
WEAK_DQN = ROOT / "tests" / "fixtures" / "policies" / "highway_dqn_50k.zip"


def pifuzz(*args: str | Path) -> list[str]:
    return [sys.executable, "-m", "pifuzz_dsl.cli.main", *map(str, args)]


@pytest.fixture(scope="module")
def highway(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("hw") / "c"
    done = subprocess.run(pifuzz("fuzz", SPEC, "--policy", WEAK_DQN, "--pool-size", 10,
                                 "--seed", 3, "--quiet", "--out", out),
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    return out


def test_concurrent_resumes_the_second_gets_exit_2_with_the_pid(highway: Path,
                                                                 tmp_path: Path) -> None:
    """A resume runs (pool size 1000: it is still writing when the others try), a second
    resume and a new campaign into the same folder are refused with its pid, then the
    first is stopped with Ctrl-C (a graceful stop) and its records are whole."""
    folder = tmp_path / "c"
    shutil.copytree(highway, folder)
    start = (folder / POOL_FILE).read_text().count("\n")
    first = subprocess.Popen(pifuzz("fuzz", "--resume", folder, "--pool-size", 1000, "--quiet"),
                             cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             text=True)
    try:
        deadline = time.monotonic() + 120
        while (folder / POOL_FILE).read_text().count("\n") == start:
            assert first.poll() is None, first.communicate()[1][-2000:]
            assert time.monotonic() < deadline
            time.sleep(0.05)
        others = [subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL,
                                   stderr=subprocess.PIPE, text=True)
                  for args in (pifuzz("fuzz", "--resume", folder, "--quiet"),
                               pifuzz("fuzz", SPEC, "--out", folder, "--quiet"))]
        errors = [p.communicate(timeout=300)[1] for p in others]
        beside = subprocess.run(pifuzz("replay", folder, "--all"), cwd=ROOT,
                                capture_output=True, text=True, timeout=300)
        assert first.poll() is None, "the first resume ended before the others tried"
    finally:
        first.send_signal(signal.SIGINT)
        _, err = first.communicate(timeout=600)
    assert first.returncode == 0, err[-2000:]
    for proc, text in zip(others, errors, strict=True):
        assert proc.returncode == 2, text
        assert f"another pifuzz process (pid {first.pid}) is writing this campaign" in (
            " ".join(text.split()))
        assert "Traceback" not in text
    pool = load_campaign(folder)["pool"]
    assert [r["index"] for r in pool] == list(range(len(pool)))  # one writer: nothing doubled
    assert len(pool) > start
    # A replay beside the writer reads only; records of the state being judged wait.
    assert beside.returncode == 0, beside.stdout[-3000:] + beside.stderr[-2000:]
    assert " 0 failed, 0 not verifiable" in beside.stdout


def test_replay_beside_a_writer_leaves_the_state_being_judged(whole: Path,
                                                             tmp_path: Path) -> None:
    from pifuzz_dsl.cli.report_commands import _judged_records

    records = read_bug_records(whole / BUGS_FILE)
    last = records[-1]["pool_index"]
    assert _judged_records(whole, records, last) == (records, None)  # nobody writing
    writer = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        folder = tmp_path / "c"
        shutil.copytree(whole, folder)
        (folder / LOCK_FILE).write_text(f"{writer.pid}\n")
        kept, note = _judged_records(folder, records, last)
        waiting = sum(r["pool_index"] == last for r in records)
        assert kept == records[: len(records) - waiting]
        assert note == (f"{waiting} records of the pool state being judged (pid {writer.pid} "
                        "is writing the campaign) are not replayed yet")
    finally:
        writer.kill()
        writer.wait()


def test_resume_reports_a_torn_bug_line_and_remembers_the_pool_size(highway: Path,
                                                                    tmp_path: Path) -> None:
    folder = tmp_path / "c"
    shutil.copytree(highway, folder)
    data = (folder / BUGS_FILE).read_bytes()
    (folder / BUGS_FILE).write_bytes(data[: len(data) // 2])
    done = subprocess.run(pifuzz("fuzz", "--resume", folder, "--quiet"), cwd=ROOT,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    err = " ".join(done.stderr.split())
    assert "note: bugs.jsonl: line" in err and "is torn (no end of line)" in err
    assert "are judged again before the campaign goes on" in err
    assert "note: --pool-size 10, remembered from the campaign" in err
    assert strip(load_campaign(folder)["bugs"]) == strip(load_campaign(highway)["bugs"])


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda m: m.update(master_seed=4), "campaign.json: master_seed (4) disagrees with "
         "pool.jsonl: pool state 0 has seed"),
        (lambda m: m["oracles"].remove("perfectbug"), "pool state 0 was judged also by "
         "perfectbug"),
        (lambda m: m["settings"].update(phi_seeds=29), "settings.phi_seeds (29) disagrees "
         "with the campaign's IR copy (spec.ir.json: 30)"),
        (lambda m: m["options"].update(alpha=0.2), "options.alpha (0.2) disagrees with "
         "bugs.jsonl"),
    ],
)
def test_resume_of_an_edited_campaign_json_exits_2_naming_the_field(
    highway: Path, tmp_path: Path, edit: Any, message: str
) -> None:
    folder = tmp_path / "c"
    shutil.copytree(highway, folder)
    meta = json.loads((folder / "campaign.json").read_text())
    edit(meta)
    (folder / "campaign.json").write_text(json.dumps(meta))
    before = (folder / BUGS_FILE).read_bytes(), (folder / POOL_FILE).read_bytes()
    done = subprocess.run(pifuzz("fuzz", "--resume", folder, "--pool-size", 12, "--quiet"),
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 2, done.stderr
    assert message in " ".join(done.stderr.split())
    assert "Traceback" not in done.stderr
    assert ((folder / BUGS_FILE).read_bytes(), (folder / POOL_FILE).read_bytes()) == before
