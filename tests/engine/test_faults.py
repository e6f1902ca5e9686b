"""Fault isolation: an environment that raises or hangs costs one judgement, never the
campaign and never a false bug; a dead worker process is replaced."""

from __future__ import annotations

import time
from pathlib import Path

from pifuzz_dsl.engine.campaign import Campaign, CampaignOptions, resolve_oracles
from pifuzz_dsl.engine.executors import ProcessExecutor
from pifuzz_dsl.engine.faults import EnvTimeout, deadline
from pifuzz_dsl.engine.rollout import single_rollout
from pifuzz_dsl.engine.store import CampaignStore, load_campaign
from tests.engine.conftest import run_toy_campaign, toy_meta
from tests.fixtures.faulty_env import FaultyToyAdapter, FaultyToyContextFactory
from tests.fixtures.toy_domain import GreedyToyPolicy, ToyAdapter, toy_compiled

FAULTS = {"raise_rate": 1.5e-3, "hang_rate": 4e-4, "hang_s": 30.0, "fault_seed": 11}


def strip(records: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "elapsed_s"} for r in records]


def faulty_campaign(out: Path, pool_size: int = 30) -> tuple[Campaign, dict]:
    adapter = FaultyToyAdapter(**FAULTS)
    opts = CampaignOptions(
        oracles=resolve_oracles(None, adapter), master_seed=5, pool_size=pool_size,
        step_timeout=0.01,  # × 20 steps: a hung rollout is cut off after 0.2 s
    )
    store = CampaignStore.create(out, toy_meta(opts), {"toy": True})
    campaign = Campaign(toy_compiled(), adapter, GreedyToyPolicy(), opts, store)
    try:
        summary = campaign.run()
    finally:
        store.close()
    return campaign, summary


def test_deadline_interrupts_a_hang_and_disarms() -> None:
    started = time.monotonic()
    try:
        with deadline(0.05):
            time.sleep(5)
        raise AssertionError("the deadline did not fire")
    except EnvTimeout:
        pass
    assert time.monotonic() - started < 1.0
    with deadline(0.05):
        pass
    time.sleep(0.1)  # a disarmed timer must not fire later


def test_raising_and_hanging_environment_is_recorded_and_survived(tmp_path: Path) -> None:
    started = time.monotonic()
    campaign, summary = faulty_campaign(tmp_path / "faulty")
    took = time.monotonic() - started
    loaded = load_campaign(tmp_path / "faulty")
    errors, bugs = loaded["errors"], loaded["bugs"]
    adapter = campaign.adapter
    assert isinstance(adapter, FaultyToyAdapter)
    injected = adapter.raised + adapter.hung
    kinds = {e["kind"] for e in errors}
    print(f"faults injected {injected} (raised {adapter.raised}, hung {adapter.hung}); "
          f"error records {len(errors)}; {took:.1f} s")
    assert summary["pool_size"] == 30 and summary["stopped_by"] == "pool-size"
    assert kinds == {"exception", "timeout"}, "both kinds of fault must have been injected"
    assert len(errors) == injected  # each fault aborted exactly one oracle or walk
    assert summary["environment_errors"]["total"] == len(errors)
    assert all("InjectedFault" in e["error"] for e in errors if e["kind"] == "exception")
    # An oracle that errored on a state gives that state no verdict and no bug.
    errored = {(e["pool_index"], e["oracle"]) for e in errors if e["pool_index"] is not None}
    assert errored, "some faults must hit oracle rollouts, not only walks"
    assert not {(b["pool_index"], b["oracle"]) for b in bugs} & errored
    pool = {r["index"]: r for r in loaded["pool"]}
    for index, oracle in errored:
        assert pool[index]["verdicts"][oracle] is False
        assert pool[index]["judgement"]["errors"] >= 1
    # Every reported seed-bug reproduces on the fault-free environment.
    clean, policy = ToyAdapter(), GreedyToyPolicy()
    for bug in bugs:
        if bug["kind"] == "seed-bug":
            state = clean.state_from_json(bug["state"])
            run = single_rollout(clean, policy.act, state, bug["seed"])
            assert run.outcome.value == bug["outcomes"]["bug"]


def test_faulty_campaign_is_deterministic(tmp_path: Path) -> None:
    faulty_campaign(tmp_path / "a", pool_size=12)
    faulty_campaign(tmp_path / "b", pool_size=12)
    a, b = load_campaign(tmp_path / "a"), load_campaign(tmp_path / "b")
    assert strip(a["errors"]) == strip(b["errors"]) and strip(a["bugs"]) == strip(b["bugs"])


def test_a_dead_worker_is_replaced_and_its_work_requeued(tmp_path: Path) -> None:
    _, clean_summary = run_toy_campaign(tmp_path / "clean", pool_size=12)
    marker = tmp_path / "worker-died"
    adapter = ToyAdapter()  # the fuzzer (this process) is healthy; a worker dies once
    opts = CampaignOptions(oracles=resolve_oracles(None, adapter), master_seed=5, pool_size=12)
    factory = FaultyToyContextFactory(opts, {"die_marker": str(marker)})
    executor = ProcessExecutor(factory, opts.oracles, 1)
    store = CampaignStore.create(tmp_path / "died", toy_meta(opts), {"toy": True})
    campaign = Campaign(toy_compiled(), adapter, GreedyToyPolicy(), opts, store, executor=executor)
    try:
        campaign.run()
    finally:
        executor.close()
        store.close()
    assert marker.exists(), "the worker must really have died"
    assert executor.restarts == 1
    clean, died = load_campaign(tmp_path / "clean"), load_campaign(tmp_path / "died")
    assert strip(died["bugs"]) == strip(clean["bugs"])
    assert [r["index"] for r in died["pool"]] == list(range(12))
    assert clean_summary["pool_size"] == 12
