"""`pifuzz regress` on a real Highway campaign (the weak 50k-step DQN, seed 5, 25 pool
states: records of all nine oracles).

Re-judged with its own policy every bug still fails and nothing regresses (exit 1); with
the shipped DQN and with planted callables (always KEEP, a hashed "random" policy) the
counts move, and the verdicts are checked against runs made here by hand, the JSON
against the JUnit XML. Bad input exits 2 with one message and no traceback.
"""

from __future__ import annotations

import json
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from pifuzz_dsl.cli.main import app
from tests.fixtures.highway_campaigns import fuzz_weak_highway

ROOT = Path(__file__).resolve().parents[2]
SPEC = ROOT / "specs" / "highway_v0.relax"  # v0 traffic: the weak DQN was trained on it
WEAK_DQN = ROOT / "tests" / "fixtures" / "policies" / "highway_dqn_50k.zip"
SHIPPED_DQN = ROOT / "policies" / "highway_dqn_v0.zip"
PLANTED = ROOT / "tests" / "fixtures" / "policies" / "highway_planted.py"
CARTPOLE = ROOT / "tests" / "fixtures" / "policies" / "cartpole_dqn.zip"
TIMING = ("seconds", "seconds_per_pool_state", "workers")

runner = CliRunner()


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("regress") / "hw"
    return fuzz_weak_highway(out, seed=5)


def regress(campaign: Path, tmp: Path, *args: str) -> tuple[Any, dict, ET.Element]:
    """Run the command; its exit code and output, the JSON and the JUnit root."""
    out_json, out_xml = tmp / "r.json", tmp / "r.xml"
    result = runner.invoke(app, ["regress", str(campaign), "--json", str(out_json),
                                 "--junit-xml", str(out_xml), "--quiet", *args])
    assert result.exception is None or isinstance(result.exception, SystemExit), \
        result.output
    return result, json.loads(out_json.read_text()), ET.parse(out_xml).getroot()


def records(campaign: Path, name: str) -> list[dict]:
    return [json.loads(line) for line in (campaign / name).read_text().splitlines()]


def assert_junit_agrees(report: dict, junit: ET.Element) -> None:
    """One test case per bug and per regressed state; failures exactly the still-failing
    bugs and the new failures, by id and pool index."""
    cases = junit.findall(".//testcase")
    regressed = [s for s in report["states"] if s["status"] != "clean"]
    assert int(junit.get("tests")) == len(cases) == report["bugs_judged"] + len(regressed)
    assert int(junit.get("failures")) == report["still_failing"] + report["new_failures"]
    failing = {c.get("name").split(" · ")[0] for c in cases
               if c.get("classname") != "pifuzz.regress.pool" and c.find("failure") is not None}
    assert failing == {b["id"] for b in report["bugs"] if b["status"] == "still_failing"}
    new = {c.get("name") for c in cases if c.get("classname") == "pifuzz.regress.pool"
           and c.find("failure") is not None}
    assert new == {f"pool state {s['pool_index']} · seed {s['seed']}"
                   for s in report["states"] if s["status"] == "new_failure"}
    per_oracle = {}
    for c in cases:
        oracle = c.get("classname").removeprefix("pifuzz.regress.")
        if oracle != "pool":
            per_oracle[oracle] = per_oracle.get(oracle, 0) + 1
    assert per_oracle == {o: row["bugs"] for o, row in report["oracles"].items()}


def assert_consistent(report: dict) -> None:
    assert report["passed"] == (report["still_failing"] == report["new_failures"]
                                == report["errors"] == 0)
    assert report["fixed"] + report["still_failing"] + report["errors"] == report["bugs_judged"]
    assert report["clean_states"] + report["new_failures"] == report["states_judged"]
    for key in ("fixed", "still_failing"):
        assert sum(row[key] for row in report["oracles"].values()) == report[key]
    assert report["states_judged"] + report["states_failed_before"] + \
        report["states_unknown"] == report["pool_states"]


def test_own_policy_exits_1_and_lists_every_bug_as_still_failing(
        campaign: Path, tmp_path: Path) -> None:
    def snapshot() -> dict[str, tuple[int, int]]:
        return {p.name: (p.stat().st_size, p.stat().st_mtime_ns) for p in campaign.iterdir()}

    before = snapshot()
    result, report, junit = regress(campaign, tmp_path)
    assert result.exit_code == 1, result.output
    assert snapshot() == before, "regress only reads the campaign folder"
    unique = [b for b in records(campaign, "bugs.jsonl") if b["unique"]]
    assert report["own_policy"] is True
    assert report["bugs_judged"] == len(unique) == report["still_failing"]
    assert report["fixed"] == 0 and report["new_failures"] == 0 and report["errors"] == 0
    assert {b["oracle"] for b in unique} == set(report["oracles"]), "all nine oracles"
    assert len(report["oracles"]) == 9
    pool = records(campaign, "pool.jsonl")
    won = sum(not p["verdicts"]["failureseedbug"] for p in pool)
    assert report["clean_states"] == report["states_judged"] == won
    for oracle in report["oracles"]:
        assert oracle in result.output
    assert f"0 fixed, {len(unique)} still failing, 0 new failures" in result.output
    assert_consistent(report)
    assert_junit_agrees(report, junit)
    for b in report["bugs"]:  # P_φ before = the record's, and the own policy repeats it
        if b["phi"] is not None:
            assert b["phi"]["failures_after"] == b["phi"]["failures_before"]


def test_the_shipped_dqn_fixes_bugs_and_each_verdict_holds_by_hand(
        campaign: Path, tmp_path: Path) -> None:
    from envs.highway.adapter import HighwayAdapter
    from pifuzz_dsl.engine.rollout import single_rollout
    from pifuzz_dsl.policies import load_policy

    result, report, junit = regress(campaign, tmp_path, "--policy", str(SHIPPED_DQN))
    assert report["own_policy"] is False
    assert result.exit_code == (0 if report["passed"] else 1)
    assert report["fixed"] > 0  # on this campaign: all 51, and no pool state regresses
    assert_consistent(report)
    assert_junit_agrees(report, junit)

    adapter = HighwayAdapter()
    policy = load_policy(str(SHIPPED_DQN), adapter.observation_space, adapter.action_space)
    by_id = {b["id"]: b for b in records(campaign, "bugs.jsonl")}

    def outcome(state_json: dict, seed: int) -> str:
        run = single_rollout(adapter, policy.act, adapter.state_from_json(state_json), seed)
        return run.outcome.value

    seed_bugs = [b for b in report["bugs"] if b["seed"] is not None]
    for b in seed_bugs[:12]:
        rec = by_id[b["id"]]
        got = outcome(rec["state"], rec["seed"])
        assert b["run"]["outcome"] == got
        witness = outcome(rec["witness"]["state"], rec["seed"]) if rec["witness"] else None
        if b["status"] == "fixed":  # really won under the recorded seed, witness too
            assert got == "success" and witness in (None, "success")
        else:
            assert "failure" in (got, witness) or "truncated" in (got, witness)
    fixed_phi = [b for b in report["bugs"] if b["phi"] and b["status"] == "fixed"]
    for b in fixed_phi[:3]:
        rec = by_id[b["id"]]
        ev = rec["evidence"]
        seeds = ev["confirm_seeds"] if b["oracle"] == "mmbugsound" else ev["phi_seeds"]
        f_s = sum(outcome(rec["state"], r) != "success" for r in seeds)
        assert f_s == b["phi"]["failures_after"]
        assert b["phi"]["p_phi_before"] == rec["outcomes"]["p_phi"]
    assert_states_hold(campaign, report, policy)


def assert_states_hold(campaign: Path, report: dict, policy: Any) -> None:
    """Each judged pool state was won by the campaign's policy; the new policy's run,
    made here one step at a time, ends as the verdict says; a new failure's recorded
    winning sequence really wins."""
    from envs.highway.adapter import HighwayAdapter
    from pifuzz_dsl.engine.rollout import single_rollout
    from pifuzz_dsl.engine.search import replay_succeeds

    adapter = HighwayAdapter()
    pool = {p["index"]: p for p in records(campaign, "pool.jsonl")}
    for s in report["states"]:
        p = pool[s["pool_index"]]
        assert p["verdicts"]["failureseedbug"] is False
        state = adapter.state_from_json(p["state"])
        run = single_rollout(adapter, policy.act, state, p["seed"])
        assert (run.outcome.value == "success") == (s["status"] == "clean")
        assert run.actions == s["run"]["actions"]
        if s["status"] == "new_failure":
            assert s["avoidable"] is True
            assert replay_succeeds(adapter, state, p["seed"], s["winning_actions"])


def test_a_planted_always_keep_policy_regresses(campaign: Path, tmp_path: Path) -> None:
    from tests.fixtures.policies.highway_planted import always_keep

    class Keep:
        act = staticmethod(always_keep)

    result, report, junit = regress(campaign, tmp_path, "--policy", f"{PLANTED}:always_keep")
    assert result.exit_code == 1
    assert report["new_failures"] > 0
    assert all(s["run"]["actions"] == [0] * s["run"]["steps"] for s in report["states"])
    assert "new failure: pool state" in result.output
    assert_consistent(report)
    assert_junit_agrees(report, junit)
    assert_states_hold(campaign, report, Keep())


def test_workers_give_the_same_report(campaign: Path, tmp_path: Path) -> None:
    source = f"{PLANTED}:hashed_random"
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    _, serial, _ = regress(campaign, tmp_path / "a", "--policy", source)
    result, parallel, _ = regress(campaign, tmp_path / "b", "--policy", source,
                                  "--workers", "2")
    assert result.exit_code == 1 and parallel["workers"] == 2
    assert {k: v for k, v in serial.items() if k not in TIMING} == \
        {k: v for k, v in parallel.items() if k not in TIMING}


def test_oracle_filter_can_pass(campaign: Path, tmp_path: Path) -> None:
    """Only the chosen oracles' bugs count; an oracle with no records passes if the pool
    did not regress (here: the campaign's own policy)."""
    result, report, _ = regress(campaign, tmp_path, "--oracle", "ruleseedbug,mmbugsound")
    assert set(report["oracles"]) <= {"ruleseedbug", "mmbugsound"}
    assert report["oracle_filter"] == ["ruleseedbug", "mmbugsound"]
    assert result.exit_code == (1 if report["still_failing"] else 0)


def _tamper_sha(root: Path) -> None:
    meta = json.loads((root / "campaign.json").read_text())
    meta["policy"]["sha256"] = "0" * 64
    (root / "campaign.json").write_text(json.dumps(meta))


def _garble_bugs(root: Path) -> None:
    lines = (root / "bugs.jsonl").read_text().splitlines(keepends=True)
    lines[1] = '{"id": "B000001", "oracle": "mmbug", "state": 3}\n'
    (root / "bugs.jsonl").write_text("".join(lines))


def _edit_ir(root: Path) -> None:
    meta = json.loads((root / "campaign.json").read_text())
    meta["spec"]["ir_hash"] = "f" * 64
    (root / "campaign.json").write_text(json.dumps(meta))


@pytest.mark.parametrize(
    ("args", "edit", "message"),
    [
        (["{tmp}/missing"], None, "no such campaign folder"),
        (["{tmp}"], None, "holds no campaign"),
        (["{c}", "--policy", str(CARTPOLE)], None, "observation space mismatch"),
        (["{c}", "--policy", "{tmp}/nope.zip"], None, "nope.zip"),
        (["{c}", "--policy", f"{PLANTED}:wrong_shape"], None, "wrong_shape"),
        (["{c}", "--oracle", "bogus"], None, "--oracle 'bogus': choose from"),
        (["{c}", "--json", "{tmp}"], None, "is a folder"),
        (["{c}", "--workers", "-1"], None, "--workers must be 0 or more"),
        (["{c}"], _tamper_sha, "differs from the campaign's"),
        (["{c}"], _garble_bugs, "bugs.jsonl:2: not a bug record regress can judge"),
        (["{c}", "--policy", str(SHIPPED_DQN)], _edit_ir, "the folder was edited"),
    ],
)
def test_bad_input_exits_2_with_one_message(campaign: Path, tmp_path: Path, args: list[str],
                                            edit: Any, message: str) -> None:
    root = campaign
    if edit is not None:
        root = tmp_path / "copy"
        shutil.copytree(campaign, root)
        edit(root)
    filled = [a.format(tmp=tmp_path, c=root) for a in args]
    result = runner.invoke(app, ["regress", *filled, "--quiet"])
    assert result.exit_code == 2, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)
    assert "Traceback" not in result.output
    assert message in result.output.replace("\n", " "), result.output
