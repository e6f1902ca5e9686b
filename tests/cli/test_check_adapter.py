"""`pifuzz check-adapter SPEC`: a table and JSON of the contract's checks, exit 0 when no
check failed, 1 when one did, 2 (one located `error:` line, no traceback) when the spec,
its adapter or its policy cannot be loaded."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from pifuzz_dsl.cli.main import app
from pifuzz_dsl.engine.contract import CHECKS

ROOT = Path(__file__).resolve().parents[2]
HIGHWAY = ROOT / "specs" / "highway.relax"
DYNAMIC = ROOT / "tests" / "fixtures" / "specs" / "dynamic"
TOY_SPEC = DYNAMIC / "fixed" / "rlx803_raising_helper.relax"
"""A toy-domain spec whose adapter (HelperToyAdapter) keeps the contract."""
RAISING_SPEC = DYNAMIC / "broken" / "rlx803_raising_helper.relax"
"""The same spec naming RaisingHelperToyAdapter, whose helper raises on odd cells."""
NOT_COMPILING = ROOT / "tests" / "fixtures" / "specs" / "broken" / "rlx101_unexpected_token.relax"
ALLOW = ["--allow-adapter-module", "tests.fixtures"]


def invoke(args: list[str], monkeypatch: pytest.MonkeyPatch) -> tuple[int, str]:
    monkeypatch.setenv("COLUMNS", "200")
    monkeypatch.chdir(ROOT)
    result = CliRunner().invoke(app, ["check-adapter", *args])
    assert result.exception is None or isinstance(result.exception, SystemExit), result.output
    assert "Traceback" not in result.output
    return result.exit_code, result.output


def with_adapter(tmp_path: Path, target: str) -> Path:
    """The toy spec with its adapter line naming ``target``."""
    text = TOY_SPEC.read_text(encoding="utf-8")
    line = next(ln for ln in text.splitlines() if ln.startswith("adapter "))
    spec = tmp_path / "spec.relax"
    spec.write_text(text.replace(line, f'adapter "{target}"'), encoding="utf-8")
    return spec


def test_a_shipped_spec_with_its_policy_passes(tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "contract.json"
    code, output = invoke([str(HIGHWAY), "--quick", "--json", str(out)], monkeypatch)
    assert code == 0, output
    for name in CHECKS:
        assert name in output
    assert "policies/highway_dqn.zip" in output
    data = json.loads(out.read_text())
    assert data["ok"] is True and data["budget"] == "quick"
    assert data["adapter"] == "envs.highway.adapter:HighwayAdapter"
    assert [c["name"] for c in data["checks"]] == list(CHECKS)
    assert {c["result"] for c in data["checks"]} <= {"pass", "skip"}
    assert all(c["reason"] for c in data["checks"])


def test_a_contract_breach_exits_1_and_names_the_check(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "contract.json"
    code, output = invoke([str(RAISING_SPEC), "--quick", *ALLOW, "--json", str(out)],
                          monkeypatch)
    assert code == 1, output
    checks = {c["name"]: c for c in json.loads(out.read_text())["checks"]}
    assert checks["helpers"]["result"] == "fail"
    assert "HelperFault" in checks["helpers"]["reason"]
    assert [n for n, c in checks.items() if c["result"] == "fail"] == ["helpers"]
    assert "1 failed" in output


def test_a_good_fixture_adapter_exits_0_and_skip_is_honoured(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "contract.json"
    code, output = invoke([str(TOY_SPEC), "--quick", *ALLOW, "--skip", "restore", "--json",
                           str(out)], monkeypatch)
    assert code == 0, output
    checks = {c["name"]: c for c in json.loads(out.read_text())["checks"]}
    assert checks["restore"] == {"name": "restore", "result": "skip",
                                 "reason": "skipped on request", "seconds": 0.0}
    assert checks["helpers"]["result"] == "pass"


def test_the_same_seed_gives_the_same_results(tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    reasons = []
    for name in ("a.json", "b.json"):
        invoke([str(RAISING_SPEC), "--quick", *ALLOW, "--seed", "5", "--json",
                str(tmp_path / name)], monkeypatch)
        data = json.loads((tmp_path / name).read_text())
        reasons.append([(c["name"], c["result"], c["reason"]) for c in data["checks"]])
    assert reasons[0] == reasons[1]


BAD = {
    "missing spec": (lambda tmp: [str(tmp / "nope.relax")], "nope.relax"),
    "spec does not compile": (lambda tmp: [str(NOT_COMPILING)], "does not compile"),
    "adapter module missing": (
        lambda tmp: [str(with_adapter(tmp, "tests.fixtures.no_such_module:ToyAdapter")),
                     *ALLOW], "spec.relax:"),
    "adapter class missing": (
        lambda tmp: [str(with_adapter(tmp, "tests.fixtures.toy_domain:NoSuchAdapter")),
                     *ALLOW], "spec.relax:"),
    "adapter not allowed": (
        lambda tmp: [str(with_adapter(tmp, "tests.fixtures.toy_domain:ToyAdapter"))],
        "spec.relax"),
    "policy missing": (
        lambda tmp: [str(TOY_SPEC), *ALLOW, "--policy", str(tmp / "nope.zip")], "nope.zip"),
    "unknown check": (lambda tmp: [str(TOY_SPEC), "--skip", "restor"], "restor"),
    "policy and no policy": (
        lambda tmp: [str(TOY_SPEC), "--policy", "x.zip", "--no-policy"], "exclude"),
    "json is a folder": (lambda tmp: [str(TOY_SPEC), "--json", str(tmp)], "is a folder"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_exits_2_with_one_located_message(
        case: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    make, phrase = BAD[case]
    code, output = invoke(["--quick", *make(tmp_path)], monkeypatch)
    assert code == 2, output
    assert "error:" in output and phrase in output, output
    assert "check" not in output.split("error:")[0], "no table before the error"


def test_help_teaches_every_check_and_the_pickle_rule(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "200")
    result = CliRunner().invoke(app, ["check-adapter", "--help"])
    assert result.exit_code == 0
    text = " ".join(result.output.split())
    for name, meaning in CHECKS.items():
        assert name in text
        assert " ".join(meaning.split()[:4]) in text
    assert "unpickles" in text and "runs any code" in text
