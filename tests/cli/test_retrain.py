"""`pifuzz retrain` on the fixture campaign (tests/fixtures/training/highway_v1_seed31)
with the shipped Highway v1 DQN: a few hundred steps write a policy the safe loader reads,
its evaluation record (the fields of the shipped policies/*.json) and its checkpoints, the
same seed gives the same weights; a user's mistake is exit 2 with one message naming what
is wrong and no traceback; --help says where loading a pickle runs code."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from envs.highway.adapter import HighwayAdapter
from pifuzz_dsl.cli.main import app
from pifuzz_dsl.policies import load_policy

ROOT = Path(__file__).resolve().parents[2]
SPEC = ROOT / "specs" / "highway.relax"
CAMPAIGN = ROOT / "tests" / "fixtures" / "training" / "highway_v1_seed31"
OTHER_SPEC_CAMPAIGN = ROOT / "tests" / "fixtures" / "campaigns" / "v1" / "highway_seed9"
DQN = ROOT / "policies" / "highway_dqn.zip"
FIXTURE_POLICIES = ROOT / "tests" / "fixtures" / "policies"
SHIPPED_FIELDS = {"training_seconds", "timesteps", "episodes", "mean_discounted_return",
                  "std_discounted_return", "win_rate", "crash_rate", "truncation_rate",
                  "mean_episode_length", "env", "command", "evaluation"}

runner = CliRunner()


def retrain(out: Path, *extra: str, policy: Path = DQN, campaign: Path = CAMPAIGN,
            spec: Path = SPEC) -> object:
    return runner.invoke(app, [
        "retrain", str(spec), "--campaign", str(campaign), "--policy", str(policy),
        "--steps", "200", "--learning-starts", "50", "--eval-episodes", "20",
        "--out", str(out), "--quiet", *extra])


def weights(path: Path) -> dict[str, torch.Tensor]:
    with zipfile.ZipFile(path) as z:
        return torch.load(io.BytesIO(z.read("policy.pth")), weights_only=True)


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("retrain") / "new.zip"
    result = retrain(out, "--checkpoint-every", "100", "--seed", "4")
    assert result.exit_code == 0, result.output
    return out


def test_writes_policy_record_and_checkpoints(trained: Path) -> None:
    record = json.loads(trained.with_suffix(".json").read_text())
    assert SHIPPED_FIELDS <= set(record)
    assert record["timesteps"] == 200 and record["episodes"] == 20
    assert record["env"] == "pifuzz/Highway-v1" and record["algorithm"] == "DQN"
    assert record["original"]["episodes"] == 20
    assert record["original"]["evaluation"] == record["evaluation"]  # same episodes
    for rates in (record, record["original"]):
        total = rates["win_rate"] + rates["crash_rate"] + rates["truncation_rate"]
        assert total == pytest.approx(1.0)
    assert record["campaign"]["bug_starts"] > 0 and record["campaign"]["witness_starts"] > 0
    assert len(record["checkpoints"]) == 2
    assert all(Path(p).is_file() for p in record["checkpoints"])
    adapter = HighwayAdapter(traffic="stochastic")
    policy = load_policy(str(trained), adapter.observation_space, adapter.action_space)
    adapter.set_state(adapter.random_init(np.random.default_rng(0)))
    assert policy.act(adapter.observe()[None]).shape == (1,)
    assert any(not torch.equal(a, b) for a, b in
               zip(weights(trained).values(), weights(DQN).values(), strict=True))


def test_same_seed_same_weights(trained: Path, tmp_path: Path) -> None:
    again = tmp_path / "again.zip"
    assert retrain(again, "--seed", "4").exit_code == 0
    a, b = weights(trained), weights(again)
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize(("case", "needle"), [
    ("other-spec", "another spec"),
    ("spaces", "observation"),
    ("not-sb3", "not_a_model.zip"),
    ("out-not-zip", "name a .zip"),
    ("out-is-policy", "is the --policy file"),
    ("no-bugs", "no unique bug record of mmbug"),
    ("no-campaign", "no such campaign folder"),
])
def test_user_mistakes_exit_2(tmp_path: Path, case: str, needle: str) -> None:
    out = tmp_path / "q.zip"
    kwargs: dict = {}
    extra: list[str] = []
    if case == "other-spec":
        kwargs["campaign"] = OTHER_SPEC_CAMPAIGN
    elif case == "spaces":
        kwargs["policy"] = FIXTURE_POLICIES / "cartpole_dqn.zip"
    elif case == "not-sb3":
        kwargs["policy"] = FIXTURE_POLICIES / "not_a_model.zip"
    elif case == "out-not-zip":
        out = tmp_path / "q.pt"
    elif case == "out-is-policy":
        out = DQN
    elif case == "no-bugs":
        extra = ["--oracle", "mmbug"]
    else:
        kwargs["campaign"] = tmp_path / "nowhere"
    result = retrain(out, *extra, **kwargs)
    assert result.exit_code == 2, result.output
    assert needle in result.output
    assert "Traceback" not in result.output
    assert not (tmp_path / "q.zip").exists()


def test_help_says_pickles_run_code() -> None:
    result = runner.invoke(app, ["retrain", "--help"], env={"COLUMNS": "200"})
    assert result.exit_code == 0
    assert "RUNS CODE" in result.output and "--trust-pickle" in result.output


def test_a_spec_edited_since_the_campaign_still_fits_unless_its_environment_differs() -> None:
    """Comments or operators may change (another IR hash); domain, env, adapter and state
    variables may not."""
    from pifuzz_dsl.cli.retrain_commands import SAME_ENVIRONMENT, _other_spec

    ir = json.loads((CAMPAIGN / "spec.ir.json").read_text())
    edited = {**ir, "ir_hash": "0" * 64, "spec_source": "# a new comment\n" + ir["spec_source"],
              "operators": []}
    assert _other_spec(CAMPAIGN, ir["ir_hash"], edited, SPEC) is None
    for key in SAME_ENVIRONMENT:
        other = {**edited, key: "something else"}
        message = _other_spec(CAMPAIGN, ir["ir_hash"], other, SPEC)
        assert message is not None and f"its {key} is" in message
