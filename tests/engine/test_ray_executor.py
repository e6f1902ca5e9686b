"""The Ray executor gives the records of the serial one (issue 6).

Ray is an optional extra; this test is skipped only when it is not installed (CI
installs ``.[dev,ray]``). The Ray run starts a local Ray with two CPUs and no dashboard.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from pifuzz_dsl.engine.store import load_campaign

ROOT = Path(__file__).resolve().parents[2]
SPEC = ROOT / "specs" / "highway.relax"
WEAK_DQN = ROOT / "tests" / "fixtures" / "policies" / "highway_dqn_50k.zip"


def fuzz(out: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "pifuzz_dsl.cli.main", "fuzz", str(SPEC), "--policy",
         str(WEAK_DQN), "--pool-size", "25", "--seed", "3", "--quiet", "--out", str(out),
         *extra],
        cwd=ROOT, capture_output=True, text=True, timeout=400,
    )


def bugs_without_timing(out: Path) -> list[dict]:
    return [{k: v for k, v in b.items() if k != "elapsed_s"} for b in load_campaign(out)["bugs"]]


def test_ray_actors_give_the_same_bugs_as_serial(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    serial = fuzz(tmp_path / "serial", "--executor", "serial")
    assert serial.returncode == 0, serial.stderr[-2000:]
    ray_run = fuzz(tmp_path / "ray", "--executor", "ray", "--workers", "2")
    assert ray_run.returncode == 0, ray_run.stderr[-2000:]
    assert "Traceback" not in ray_run.stderr
    expected = bugs_without_timing(tmp_path / "serial")
    assert expected, "the campaign should find bugs, or the comparison proves little"
    assert bugs_without_timing(tmp_path / "ray") == expected
    pool = [r["verdicts"] for r in load_campaign(tmp_path / "ray")["pool"]]
    assert pool == [r["verdicts"] for r in load_campaign(tmp_path / "serial")["pool"]]


def test_address_without_ray_executor_is_a_usage_error(tmp_path: Path) -> None:
    done = fuzz(tmp_path / "x", "--address", "auto")
    assert done.returncode == 2
    assert "--address needs --executor ray" in done.stderr


def test_a_missing_ray_gives_an_install_hint(monkeypatch: pytest.MonkeyPatch) -> None:
    from pifuzz_dsl.engine.executors import ExecutorError, import_ray

    monkeypatch.setitem(sys.modules, "ray", None)  # what `import ray` sees when absent
    with pytest.raises(ExecutorError, match=r"pip install 'pifuzz_dsl\[ray\]'"):
        import_ray()


def test_a_dead_ray_actor_is_replaced_and_its_states_judged_again(tmp_path: Path) -> None:
    """An actor process that dies in the middle of a state (``os._exit`` inside a step,
    once): its states go to the other actor, a new actor takes its place, and the
    campaign writes the bugs of a campaign where nothing died."""
    pytest.importorskip("ray")
    import ray

    from pifuzz_dsl.engine.campaign import Campaign, CampaignOptions, resolve_oracles
    from pifuzz_dsl.engine.executors import RayExecutor
    from pifuzz_dsl.engine.store import CampaignStore
    from tests.engine.conftest import run_toy_campaign, toy_meta
    from tests.fixtures.faulty_env import FaultyToyContextFactory
    from tests.fixtures.toy_domain import GreedyToyPolicy, ToyAdapter, toy_compiled

    run_toy_campaign(tmp_path / "clean", pool_size=12)
    marker = tmp_path / "actor-died"
    adapter = ToyAdapter()  # the fuzzer (this process) is healthy; one actor dies once
    opts = CampaignOptions(oracles=resolve_oracles(None, adapter), master_seed=5, pool_size=12)
    assert not ray.is_initialized()
    executor = RayExecutor(FaultyToyContextFactory(opts, {"die_marker": str(marker)}),
                           opts.oracles, 2)
    store = CampaignStore.create(tmp_path / "died", toy_meta(opts), {"toy": True})
    campaign = Campaign(toy_compiled(), adapter, GreedyToyPolicy(), opts, store, executor=executor)
    try:
        campaign.run()
    finally:
        executor.close()
        store.close()
    assert marker.exists(), "the actor must really have died"
    assert executor.restarts == 1
    clean, died = load_campaign(tmp_path / "clean"), load_campaign(tmp_path / "died")
    timing = ("elapsed_s", "oracle_seconds")

    def strip(records: list[dict]) -> list[dict]:
        return [{k: v for k, v in r.items() if k not in timing} for r in records]

    assert strip(died["bugs"]) == strip(clean["bugs"]) and died["bugs"]
    assert strip(died["pool"]) == strip(clean["pool"])
