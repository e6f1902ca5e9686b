"""Bad input to `pifuzz fuzz`: each case gives one clear `error:` message and exit code 2,
never a traceback, and never writes a campaign folder."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path

import pytest
from typer.testing import CliRunner

from pifuzz_dsl.cli.main import app
from pifuzz_dsl.compiler.compile import compile_path, ir_hash

ROOT = Path(__file__).resolve().parents[2]
SPEC = ROOT / "specs" / "highway.relax"
DQN = ROOT / "tests" / "fixtures" / "policies" / "highway_dqn_50k.zip"
POLICIES = ROOT / "tests" / "fixtures" / "policies"
BAD = ROOT / "tests" / "fixtures" / "bad_policies.py"


@pytest.fixture(scope="module")
def ir() -> dict:
    result = compile_path(SPEC)
    assert result.ir is not None
    return result.ir


def write_ir(tmp: Path, ir: dict, edit: Callable[[dict], None], rehash: bool) -> Path:
    data = json.loads(json.dumps(ir))
    edit(data)
    if rehash:
        data["ir_hash"] = ir_hash(data)
    path = tmp / "edited.ir.json"
    path.write_text(json.dumps(data))
    return path


def fake_campaign(tmp: Path, ir: dict, **changes: object) -> Path:
    """A campaign folder as `pifuzz fuzz` starts it, with recorded fields changed."""
    root = tmp / "campaign"
    root.mkdir()
    meta = {"spec": {"ir_hash": ir["ir_hash"], "source": str(SPEC)},
            "policy": {"source": str(DQN), "sha256": None}, "master_seed": 3,
            "oracles": ["failureseedbug"], "options": {"batched": True}}
    for key, value in changes.items():
        section, _, field = key.partition("__")
        if field:
            meta[section][field] = value
        else:
            meta[section] = value
    (root / "campaign.json").write_text(json.dumps(meta))
    (root / "spec.ir.json").write_text(json.dumps(ir))
    return root


def case_args(name: str, tmp: Path, ir: dict) -> tuple[list[str], str]:
    """(arguments, a phrase the message must contain) for one malformed input."""
    out = str(tmp / "out")
    new = ["--out", out, "--pool-size", "1", "--quiet"]
    if name == "missing spec":
        return [str(tmp / "nope.relax"), *new], "no such file"
    if name == "spec is a folder":
        (tmp / "dir.json").mkdir()
        return [str(tmp / "dir.json"), *new], "not a regular file"
    if name == "spec not utf-8":
        (tmp / "bin.relax").write_bytes(b"\xff\xfe\x00garbage")
        return [str(tmp / "bin.relax"), *new], "bin.relax"
    if name == "spec does not compile":
        (tmp / "bad.relax").write_text("domain highway\nstate {\n")
        return [str(tmp / "bad.relax"), *new], "does not compile"
    if name == "IR not JSON":
        (tmp / "x.json").write_text("{not json")
        return [str(tmp / "x.json"), *new], "cannot read IR"
    if name == "unknown IR version":
        path = write_ir(tmp, ir, lambda d: d.update(ir_version=99), rehash=True)
        return [str(path), *new], "IR version 99 is not supported"
    if name == "IR hash mismatch":
        path = write_ir(tmp, ir, lambda d: d["settings"].update(oracle_budget=7), rehash=False)
        return [str(path), *new], "hash mismatch"
    if name == "malformed IR":
        path = write_ir(tmp, ir, lambda d: d.pop("operators"), rehash=True)
        return [str(path), *new], "malformed IR"
    if name == "adapter outside the allow-list":
        def rebind(d: dict) -> None:  # a consistent forgery: the embedded spec source too
            d["adapter"]["target"] = "os.path:join"
            d["spec_source"] = d["spec_source"].replace(
                "envs.highway.adapter:HighwayAdapter", "os.path:join")
            d["spec_sha256"] = hashlib.sha256(d["spec_source"].encode()).hexdigest()

        path = write_ir(tmp, ir, rebind, rehash=True)
        return [str(path), *new], "is not one of pifuzz's own packages"
    if name == "policy spaces do not match":
        return [str(SPEC), "--policy", str(POLICIES / "cartpole_dqn.zip"), *new], "mismatch"
    if name == "missing policy":
        return [str(SPEC), "--policy", str(tmp / "gone.zip"), *new], "gone.zip"
    if name == "policy not a model":
        return [str(SPEC), "--policy", str(POLICIES / "not_a_model.zip"), *new], "not_a_model"
    if name == "truncated policy":
        return [str(SPEC), "--policy", str(POLICIES / "cartpole_dqn_truncated.zip"), *new], "trunc"
    if name == "policy raises":
        return [str(SPEC), "--policy", f"{BAD}:raises_on_real_states", *new], "exploded"
    if name == "policy raises during the campaign":
        return [str(SPEC), "--policy", f"{BAD}:raises_on_real_states", "--no-preflight",
                *new], "bad_policies.py"
    if name == "policy returns an invalid action":
        return [str(SPEC), "--policy", f"{BAD}:invalid_action_on_real_states", "--no-preflight",
                *new], "outside Discrete(5)"
    if name == "out holds another campaign":
        fake_campaign(tmp, ir)
        return [str(SPEC), "--out", str(tmp / "campaign"), "--quiet"], "--resume"
    if name == "out is not empty":
        (tmp / "out").mkdir()
        (tmp / "out" / "notes.txt").write_text("mine")
        return [str(SPEC), *new], "not empty"
    if name == "resume a folder without a campaign":
        (tmp / "empty").mkdir()
        return ["--resume", str(tmp / "empty"), "--quiet"], "holds no campaign"
    if name == "resume a missing folder":
        return ["--resume", str(tmp / "missing"), "--quiet"], "no such campaign folder"
    if name == "resume an unreadable campaign.json":
        (tmp / "broken").mkdir()
        (tmp / "broken" / "campaign.json").write_text("{")
        return ["--resume", str(tmp / "broken"), "--quiet"], "unreadable"
    if name == "resume with another spec":
        root = fake_campaign(tmp, ir, spec__ir_hash="0" * 16)
        return [str(SPEC), "--resume", str(root), "--quiet"], "differs from the campaign"
    if name == "resume with another policy":
        root = fake_campaign(tmp, ir, policy__sha256="f" * 64)
        return ["--resume", str(root), "--quiet"], "differs from the campaign"
    if name == "resume with another seed":
        root = fake_campaign(tmp, ir)
        return ["--resume", str(root), "--seed", "4", "--quiet"], "differs from the campaign"
    if name == "unknown oracle":
        return [str(SPEC), "--oracle", "nosuch", *new], "unknown oracle"
    if name == "unknown check":
        return [str(SPEC), "--skip-check", "nosuch", *new], "unknown --skip-check"
    if name == "no spec and no resume":
        return ["--quiet"], "--resume"
    if name == "bad pool size":
        return [str(SPEC), "--out", out, "--pool-size", "0"], "--pool-size"
    raise AssertionError(name)


CASES = [
    "missing spec", "spec is a folder", "spec not utf-8", "spec does not compile",
    "IR not JSON", "unknown IR version", "IR hash mismatch", "malformed IR",
    "adapter outside the allow-list", "policy spaces do not match", "missing policy",
    "policy not a model", "truncated policy", "policy raises",
    "policy raises during the campaign", "policy returns an invalid action",
    "out holds another campaign", "out is not empty", "resume a folder without a campaign",
    "resume a missing folder", "resume an unreadable campaign.json", "resume with another spec",
    "resume with another policy", "resume with another seed", "unknown oracle",
    "unknown check", "no spec and no resume", "bad pool size",
]


DIAGNOSTICS = {"spec does not compile", "spec not utf-8"}
"""Compiler diagnostics: one error line, then where and a hint."""
STARTED = {"policy raises during the campaign", "policy returns an invalid action"}
"""Caught in the campaign loop: the message, then the hint to resume."""


@pytest.mark.parametrize("name", CASES)
def test_bad_input_gives_one_clear_message_and_exit_2(
    name: str, tmp_path: Path, ir: dict, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("COLUMNS", "400")
    monkeypatch.chdir(ROOT)
    args, phrase = case_args(name, tmp_path, ir)
    before = sorted(p.name for p in tmp_path.iterdir())
    result = CliRunner().invoke(app, ["fuzz", *args])
    output = result.output
    assert result.exit_code == 2, output
    assert result.exception is None or isinstance(result.exception, SystemExit), output
    assert "Traceback" not in output
    assert "error:" in output and phrase in output, output
    if name not in DIAGNOSTICS | STARTED:
        message = [line for line in output.splitlines() if line.strip()]
        assert len(message) == 1, output
    if name in STARTED:  # stopped mid-campaign: the folder keeps every record so far
        assert (tmp_path / "out" / "campaign.json").exists()
    elif name != "out is not empty":
        assert not (tmp_path / "out").exists(), "a refused campaign must write nothing"
    assert sorted(p.name for p in tmp_path.iterdir() if p.name != "out") == [
        n for n in before if n != "out"
    ]
