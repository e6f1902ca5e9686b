"""`pifuzz fuzz --resume`: a killed campaign continues with nothing lost and nothing
duplicated, and ends with the records an uninterrupted run writes.

The toy tests cut a finished folder back to what a kill at a chosen moment leaves (a
torn last line, bugs of a state whose pool record never came) and resume in-process;
the CLI test SIGKILLs real `pifuzz fuzz` processes on Highway at seeded random moments.
"""

from __future__ import annotations

import json
import random
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pifuzz_dsl.engine.campaign import Campaign, CampaignOptions, resolve_oracles
from pifuzz_dsl.engine.store import BUGS_FILE, POOL_FILE, CampaignStore, load_campaign
from tests.engine.conftest import run_toy_campaign
from tests.fixtures.toy_domain import GreedyToyPolicy, ToyAdapter, toy_compiled

ROOT = Path(__file__).resolve().parents[2]
TIMING = {"elapsed_s", "oracle_seconds"}


def strip(records: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMING} for r in records]


def lines(path: Path) -> list[str]:
    return path.read_text().splitlines(keepends=True)


def simulate_kill(src: Path, dst: Path, keep_pool: int, orphan_bugs: int) -> None:
    """The folder as a kill leaves it: ``keep_pool`` pool records, the bugs of those
    states plus ``orphan_bugs`` of the next one, and a torn line at the end of each."""
    shutil.copytree(src, dst)
    (dst / "summary.json").unlink()
    pool = lines(src / POOL_FILE)
    (dst / POOL_FILE).write_text("".join(pool[:keep_pool]) + pool[keep_pool][:40])
    bugs = lines(src / BUGS_FILE)
    kept = [b for b in bugs if json.loads(b)["pool_index"] < keep_pool]
    following = [b for b in bugs if json.loads(b)["pool_index"] == keep_pool]
    tail = following[:orphan_bugs]
    torn = following[orphan_bugs][:25] if len(following) > orphan_bugs else '{"id": "B'
    (dst / BUGS_FILE).write_text("".join(kept + tail) + torn)


def resume_toy(root: Path, pool_size: int) -> dict:
    adapter = ToyAdapter()
    opts = CampaignOptions(oracles=resolve_oracles(None, adapter), master_seed=5,
                           pool_size=pool_size)
    store, records = CampaignStore.reopen(root)
    campaign = Campaign(toy_compiled(), adapter, GreedyToyPolicy(), opts, store)
    campaign.restore(records)
    try:
        return campaign.run()
    finally:
        store.close()


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("toy") / "whole"
    _, summary = run_toy_campaign(out, pool_size=30)
    return out, summary


@pytest.mark.parametrize(("keep", "orphans"), [(0, 0), (7, 1), (18, 0), (29, 2)])
def test_resume_after_a_kill_gives_the_uninterrupted_records(
    uninterrupted: tuple[Path, dict], tmp_path: Path, keep: int, orphans: int
) -> None:
    whole, whole_summary = uninterrupted
    killed = tmp_path / "killed"
    simulate_kill(whole, killed, keep, orphans)
    summary = resume_toy(killed, 30)
    a, b = load_campaign(whole), load_campaign(killed)
    assert strip(b["pool"]) == strip(a["pool"])
    assert strip(b["bugs"]) == strip(a["bugs"])
    for key in ("pool_size", "trials", "fuzzer", "rollouts", "rollout_steps", "rejections"):
        assert summary[key] == whole_summary[key], key
    counts = {k: {f: v[f] for f in ("bugs", "unique_bugs", "flagged_states")}
              for k, v in summary["oracles"].items()}
    assert counts == {k: {f: v[f] for f in ("bugs", "unique_bugs", "flagged_states")}
                      for k, v in whole_summary["oracles"].items()}
    assert summary["resumed_from_pool_size"] == keep


def test_resume_of_a_finished_campaign_grows_it(uninterrupted: tuple[Path, dict],
                                                tmp_path: Path) -> None:
    whole, _ = uninterrupted
    longer = tmp_path / "longer"
    shutil.copytree(whole, longer)
    resume_toy(longer, 36)
    reference = tmp_path / "reference"
    run_toy_campaign(reference, pool_size=36)
    assert strip(load_campaign(longer)["bugs"]) == strip(load_campaign(reference)["bugs"])


# -- real processes, real SIGKILLs ------------------------------------------------------

SPEC = ROOT / "specs" / "highway_v0.relax"  # v0 traffic: the weak DQN was trained on it
WEAK_DQN = ROOT / "tests" / "fixtures" / "policies" / "highway_dqn_50k.zip"
POOL = 20
ORACLES = "failureseedbug,mmseedbugbasic,mmseedbugext,perfectseedbug"
KILLS = 4


def cli(*args: str | Path) -> list[str]:
    return [sys.executable, "-m", "pifuzz_dsl.cli.main", "fuzz", *map(str, args), "--quiet"]


def count_lines(path: Path) -> int:
    try:
        return path.read_bytes().count(b"\n")
    except FileNotFoundError:
        return 0


def test_sigkill_at_random_moments_loses_nothing(tmp_path: Path) -> None:
    common = ("--pool-size", POOL)
    base_out = tmp_path / "uninterrupted"
    baseline = subprocess.Popen(
        cli(SPEC, "--policy", WEAK_DQN, "--seed", 3, "--oracle", ORACLES, "--out", base_out,
            *common), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    rng = random.Random(20240607)
    targets = sorted(rng.sample(range(1, POOL - 2), KILLS))
    out = tmp_path / "killed"
    killed = 0
    seen_pool = 0
    for n, target in enumerate(targets):
        args = (cli(SPEC, "--policy", WEAK_DQN, "--seed", 3, "--oracle", ORACLES, "--out", out,
                    *common) if n == 0 else cli("--resume", out, *common))
        proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
        while proc.poll() is None and count_lines(out / POOL_FILE) < target:
            time.sleep(0.01)
        time.sleep(rng.uniform(0.0, 0.4))  # mid-state, mid-write or between states
        if proc.poll() is None:
            proc.kill()
            killed += 1
        _, err = proc.communicate(timeout=60)
        assert "Traceback" not in err, err[-2000:]
        pool_now = count_lines(out / POOL_FILE)
        assert pool_now >= seen_pool, "a kill must never lose a finished pool record"
        seen_pool = pool_now
    final = subprocess.run(cli("--resume", out, *common), cwd=ROOT, capture_output=True,
                           text=True, timeout=300)
    assert final.returncode == 0, final.stderr[-2000:]
    _, base_err = baseline.communicate(timeout=300)
    assert baseline.returncode == 0, base_err[-2000:]
    a, b = load_campaign(base_out), load_campaign(out)
    ids = [bug["id"] for bug in b["bugs"]]
    print(f"kills survived: {killed} of {KILLS} at pool sizes {targets}; "
          f"{len(b['pool'])} pool records, {len(b['bugs'])} bug records")
    assert killed == KILLS
    assert len(ids) == len(set(ids)), "duplicate bug records"
    assert [r["index"] for r in b["pool"]] == list(range(POOL))
    assert strip(b["bugs"]) == strip(a["bugs"])
    assert strip(b["pool"]) == strip(a["pool"])
    assert b["summary"]["pool_size"] == POOL and b["summary"]["stopped_by"] == "pool-size"
    assert b["summary"]["trials"] == a["summary"]["trials"]
