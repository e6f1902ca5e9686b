"""`pifuzz search` against ground truth: on the own Highway the bounded search is the
exact exhaustive search, so its verdicts must be PerfectSeedBug's.

The campaign is the short real one of ``tests/cli/test_fuzz_highway.py`` (the 50k-step
DQN, 25 pool states, seed 3: about 15 s), holding avoidable and unavoidable failures.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from envs.highway.adapter import HighwayAdapter
from pifuzz_dsl.cli import search_commands
from pifuzz_dsl.engine.adapter import BoundedSearch, SearchBudget
from pifuzz_dsl.engine.search import SearchUnavailable, replay_succeeds, search_records
from pifuzz_dsl.engine.store import load_campaign
from tests.fixtures.highway_campaigns import fuzz_weak_highway
from tests.fixtures.toy_domain import ToyAdapter

ROOT = Path(__file__).resolve().parents[2]
SPEC = ROOT / "specs" / "highway_v0.relax"  # v0 traffic: the weak DQN was trained on it
WEAK_DQN = ROOT / "tests" / "fixtures" / "policies" / "highway_dqn_50k.zip"


def search_app() -> typer.Typer:
    """The command on its own app (a callback keeps `search` a sub-command)."""
    app = typer.Typer(pretty_exceptions_enable=False)

    @app.callback()
    def _root() -> None:
        """pifuzz (test app)."""

    search_commands.register(app)
    return app


def run_search(*args: str | Path) -> tuple[int, str, str]:
    result = CliRunner().invoke(search_app(), ["search", *map(str, args)])
    return result.exit_code, result.stdout, result.stderr


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("search") / "highway"
    return fuzz_weak_highway(out, seed=3)


def flagged(bugs: list[dict], oracle: str) -> set[tuple[int, int]]:
    return {(b["pool_index"], b["seed"]) for b in bugs if b["oracle"] == oracle and b["unique"]}


def test_verdicts_are_perfect_seed_bugs(campaign: Path) -> None:
    code, stdout, stderr = run_search(campaign, "--budget-s", "0", "--max-nodes", "100000")
    assert code == 0, stderr
    assert "shown avoidable" in stdout and "Traceback" not in stderr
    data = json.loads((campaign / "search.json").read_text())
    bugs = load_campaign(campaign)["bugs"]
    failing, perfect = flagged(bugs, "failureseedbug"), flagged(bugs, "perfectseedbug")
    assert perfect and failing - perfect, "the campaign must hold both kinds of failure"
    records = data["records"]
    avoidable = {(r["pool_index"], r["seed"]) for r in records if r["verdict"] == "avoidable"}
    unavoidable = {(r["pool_index"], r["seed"]) for r in records if r["verdict"] == "unavoidable"}
    assert avoidable == perfect
    assert unavoidable == failing - perfect
    totals = data["totals"]
    assert totals["searched"] == len(failing) == totals["oracle_records"]
    assert totals["shown_avoidable"] == len(perfect)
    assert totals["proven_unavoidable"] == len(failing - perfect)
    assert totals["undecided"] == totals["unverified_finds"] == 0
    assert data["deterministic"] is True
    assert all(r["verified"] for r in records if r["found"])


def test_out_and_limit(campaign: Path, tmp_path: Path) -> None:
    target = tmp_path / "sub" / "s.json"
    code, _, stderr = run_search(campaign, "--limit", "2", "--out", target)
    assert code == 0, stderr
    totals = json.loads(target.read_text())["totals"]
    assert totals["searched"] == 2 and totals["oracle_records"] >= 2


def test_found_sequences_replay_to_success(campaign: Path) -> None:
    adapter = HighwayAdapter()
    assert isinstance(adapter, BoundedSearch)
    records = [(i, b) for i, b in enumerate(load_campaign(campaign)["bugs"])
               if b["oracle"] == "perfectseedbug"]
    summary = search_records(adapter, None, records, SearchBudget(max_nodes=10**6),
                             oracle="perfectseedbug")
    for item, (_, record) in zip(summary.records, records, strict=True):
        state = adapter.state_from_json(record["state"])
        assert item.found and replay_succeeds(adapter, state, item.seed, item.actions)
        assert not replay_succeeds(adapter, state, item.seed, record["evidence"]["actions"])


def test_an_adapter_without_bounded_search_is_refused() -> None:
    with pytest.raises(SearchUnavailable, match="no bounded search"):
        search_records(ToyAdapter(), None, [], SearchBudget(max_nodes=1), oracle="failureseedbug")


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--oracle", "nope"], "--oracle 'nope'"),
        (["--budget-s", "0"], "--max-nodes"),
        (["--max-nodes", "0"], "--max-nodes 0"),
    ],
)
def test_usage_mistakes_are_one_line(campaign: Path, args: list[str], message: str) -> None:
    code, _, stderr = run_search(campaign, *args)
    assert code == 2 and message in stderr and "Traceback" not in stderr


def test_missing_campaign_is_one_line(tmp_path: Path) -> None:
    code, _, stderr = run_search(tmp_path / "none")
    assert code == 2 and "no such campaign folder" in stderr
