"""Group commit of the campaign store (issue 18 §7): records are flushed to the OS at once
and fsynced in groups, at most once per window, except that a bug is fsynced before the
campaign reports it.

The window rule is checked with hypothesis on a fake clock and a fake fsync (which
records what it was asked to make durable); a SIGKILLed writer is checked with a real
process that never fsyncs at all: the kernel keeps what was flushed, so nothing is lost.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pifuzz_dsl.engine.campaign import Campaign, CampaignOptions, resolve_oracles
from pifuzz_dsl.engine.store import (
    BUGS_FILE,
    DEFAULT_COMMIT_WINDOW_S,
    ERRORS_FILE,
    POOL_FILE,
    CampaignStore,
    GroupCommit,
    load_campaign,
)
from tests.engine.conftest import toy_meta
from tests.fixtures.toy_domain import GreedyToyPolicy, ToyAdapter, toy_compiled

ROOT = Path(__file__).resolve().parents[2]
TIMING = {"elapsed_s", "oracle_seconds"}


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def meta() -> dict:
    return {"master_seed": 0, "oracles": ["mmbug"], "policy": {"source": "toy"},
            "spec": {"domain": "toy"}}


EVENTS = st.lists(
    st.tuples(st.floats(min_value=0.0, max_value=0.2), st.sampled_from(["pool", "bug", "error"])),
    min_size=1, max_size=60,
)


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(events=EVENTS, window=st.sampled_from([0.0, 0.01, 0.05, 0.5]))
def test_the_window_bounds_fsyncs_and_bugs_are_synced_before_their_pool_record_returns(
    tmp_path_factory: pytest.TempPathFactory, events: list[tuple[float, str]], window: float
) -> None:
    clock = FakeClock()
    synced_fds: list[int] = []
    root = tmp_path_factory.mktemp("gc") / "c"
    store = CampaignStore.create(root, meta(), {}, commit_window_s=window, clock=clock,
                                 fsync=synced_fds.append)
    assert store.pool is not None and store.bugs is not None and store.errors is not None
    bug_rounds = 0  # pool records that had to commit because bug records were waiting
    for number, (dt, kind) in enumerate(events):
        clock.now += dt
        if kind == "pool":
            bug_rounds += store.bugs.dirty
            store.add_pool_state({"index": number})
            # a state's bug records come before its pool record: once that is written,
            # every bug record is durable (the campaign reports bugs only after this)
            assert not store.bugs.dirty
        elif kind == "bug":
            store.add_bug({"id": number})
        else:
            store.add_error({"trial": number})
        # the bounded window: a record still waiting for its fsync was written less than
        # one window after the last commit
        waiting = store.pool.dirty or store.errors.dirty
        assert not waiting or clock.now - store.group.last < window
        if window == 0:
            assert not (waiting or store.bugs.dirty)  # 0: every record at once
    elapsed = clock.now
    if window > 0:
        assert store.group.commits <= 1 + math.floor(elapsed / window) + bug_rounds
    # each commit fsyncs each file at most once, and only files that changed
    writers = (store.pool, store.bugs, store.errors)
    assert len(synced_fds) == sum(w.fsyncs for w in writers) <= 3 * store.group.commits
    store.close()
    assert all(w.synced == w.written for w in writers)  # close commits everything
    assert len(synced_fds) <= 3 * store.group.commits


def test_the_default_window_is_50_ms_and_a_bad_window_is_refused() -> None:
    assert DEFAULT_COMMIT_WINDOW_S == 0.05
    assert GroupCommit().window_s == 0.05
    for bad in (-0.01, math.inf, math.nan):
        with pytest.raises(ValueError, match="commit window"):
            GroupCommit(bad)


def test_write_summary_commits_the_records_it_counts(tmp_path: Path) -> None:
    clock = FakeClock()
    store = CampaignStore.create(tmp_path / "c", meta(), {}, commit_window_s=10.0, clock=clock)
    assert store.pool is not None
    for i in range(3):
        store.add_pool_state({"index": i})
    assert store.pool.dirty  # only the first was committed, the window is 10 s
    store.write_summary({"pool_size": 3, "elapsed_s": 0.0, "stopped_by": "pool-size",
                         "trials": 3, "oracles": {}})
    assert not store.pool.dirty
    store.close()


WRITER = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from pifuzz_dsl.engine.store import CampaignStore
    meta = {"master_seed": 0, "oracles": ["mmbug"], "policy": {"source": "toy"},
            "spec": {"domain": "toy"}}
    # never fsync: what survives the kill is what was flushed to the kernel
    store = CampaignStore.create(Path(sys.argv[1]), meta, {}, commit_window_s=3600.0,
                                 fsync=lambda fd: None)
    for i in range(40):
        if i % 7 == 3:
            store.add_bug({"id": f"B{i:06d}", "oracle": "mmbug", "pool_index": i})
        if i % 11 == 5:
            store.add_error({"pool_index": i, "trial": i})
        store.add_pool_state({"index": i, "trial": i, "payload": "x" * 3000})
    store.add_bug({"id": "last", "oracle": "mmbug", "pool_index": 40})  # no pool record yet
    print("written", flush=True)
    time.sleep(600)
    """
)


def test_a_sigkill_right_after_writing_loses_no_record(tmp_path: Path) -> None:
    root = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(root)], cwd=ROOT,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "written"
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=30) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()

    def read(name: str) -> list[dict]:
        return [json.loads(line) for line in (root / name).read_text().splitlines()]

    assert [r["index"] for r in read(POOL_FILE)] == list(range(40))
    assert [r["id"] for r in read(BUGS_FILE)] == [
        *(f"B{i:06d}" for i in range(40) if i % 7 == 3), "last"]
    assert [r["trial"] for r in read(ERRORS_FILE)] == [i for i in range(40) if i % 11 == 5]


def toy_run(out: Path, window: float, check_reported=None) -> CampaignStore:
    adapter = ToyAdapter()
    opts = CampaignOptions(oracles=resolve_oracles(None, adapter), master_seed=5, pool_size=30)
    store = CampaignStore.create(out, toy_meta(opts), {"toy": True}, commit_window_s=window)
    campaign = Campaign(toy_compiled(), adapter, GreedyToyPolicy(), opts, store)
    try:
        campaign.run(None if check_reported is None else lambda p: check_reported(store, p))
    finally:
        store.close()
    return store


def strip(records: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMING} for r in records]


def test_group_commit_writes_what_fsync_each_writes_with_fewer_fsyncs(tmp_path: Path) -> None:
    reported: list[int] = []

    def check(store: CampaignStore, progress) -> None:
        # when the campaign reports progress (and so its bugs), they are all durable
        assert store.bugs is not None and not store.bugs.dirty
        reported.append(sum(t.bugs for t in progress.oracles.values()))

    each = toy_run(tmp_path / "each", 0.0)
    grouped = toy_run(tmp_path / "grouped", 10.0, check)
    a, b = load_campaign(tmp_path / "each"), load_campaign(tmp_path / "grouped")
    assert a["bugs"], "the toy campaign should find bugs"
    for key in ("pool", "bugs", "errors"):
        assert strip(a[key]) == strip(b[key])
    assert reported and reported[-1] == len(b["bugs"])
    records = len(a["pool"]) + len(a["bugs"]) + len(a["errors"])
    assert each.fsyncs == records
    # with a 10 s window only states with bugs (and the first record) commit
    bug_states = len({bug["pool_index"] for bug in b["bugs"]})
    assert grouped.fsyncs <= 2 * (bug_states + 1) + 3
    assert grouped.fsyncs < each.fsyncs
