"""The campaign builder (``engine.builder``): one assembly for the CLI, bench and tests.

``pifuzz fuzz`` and a direct ``build`` of the same request write the same bugs (so the
CLI adds nothing but flags and display); a campaign without a folder finds the same bugs
as one with; and whatever is wrong with a request (every broken spec of the fixture
corpus, a missing file or policy, a folder that is not a campaign, an unknown executor)
is one ``BuildError`` with a message naming it, never another exception, and a failed
resume leaves no lock behind.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from pifuzz_dsl.cli.main import app
from pifuzz_dsl.engine.builder import BuildError, CampaignRequest, build

ROOT = Path(__file__).resolve().parents[2]
TOY = ROOT / "tests" / "fixtures" / "builder" / "toy.relax"
BROKEN = sorted((ROOT / "tests" / "fixtures" / "specs" / "broken").glob("*.relax"))
PREFIXES = ("tests.fixtures",)


def _request(**kw: object) -> CampaignRequest:
    base: dict[str, object] = {"spec": TOY, "pool_size": 6, "seed": 3,
                               "adapter_prefixes": PREFIXES, "policy_prefixes": PREFIXES}
    base.update(kw)
    return CampaignRequest(**base)  # type: ignore[arg-type]


def _bugs(folder: Path) -> list[dict[str, object]]:
    """The bug records without their timing, which no two runs share."""
    out = []
    for line in (folder / "bugs.jsonl").read_text().splitlines():
        rec = json.loads(line)
        rec.pop("elapsed_s", None)
        out.append(rec)
    return out


def test_the_cli_and_the_builder_write_the_same_bugs(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(ROOT)
    done = CliRunner().invoke(app, [
        "fuzz", str(TOY), "--out", str(tmp_path / "cli"), "--pool-size", "6", "--seed", "3",
        "--quiet", "--allow-adapter-module", "tests.fixtures",
        "--allow-policy-module", "tests.fixtures"])
    assert done.exit_code == 0, done.output
    built = build(_request(out=tmp_path / "built"))
    try:
        summary = built.campaign.run()
    finally:
        built.close()
    assert summary["pool_size"] == 6
    cli, direct = _bugs(tmp_path / "cli"), _bugs(tmp_path / "built")
    assert cli and cli == direct


def test_a_campaign_without_a_folder_finds_the_same_bugs(tmp_path: Path) -> None:
    with_store = build(_request(out=tmp_path / "c"))
    without = build(_request(store=False))
    try:
        a, b = with_store.campaign.run(), without.campaign.run()
    finally:
        with_store.close()
        without.close()
    assert without.store is None and without.out is None
    assert {k: (v["bugs"], v["unique_bugs"]) for k, v in a["oracles"].items()} == {
        k: (v["bugs"], v["unique_bugs"]) for k, v in b["oracles"].items()}


@pytest.mark.parametrize("spec", BROKEN, ids=[p.stem for p in BROKEN])
def test_every_broken_spec_is_a_build_error(spec: Path, tmp_path: Path) -> None:
    with pytest.raises(BuildError) as err:
        build(_request(spec=spec, out=tmp_path / "c"))
    msg = str(err.value)
    assert spec.name in msg or "policy" in msg, msg  # the spec, or the policy it names
    assert not (tmp_path / "c").exists()  # nothing written for a spec that failed


@pytest.mark.parametrize("change, words", [
    ({"spec": ROOT / "no_such.relax"}, "no_such.relax"),
    ({"policy": "no_such_policy.zip"}, "no_such_policy.zip"),
    ({"executor": "cluster"}, "unknown executor 'cluster'"),
    ({"oracles": ["nosuchoracle"]}, "nosuchoracle"),
    ({"out": None}, "--out FOLDER"),
])
def test_a_bad_request_is_one_error_type(change: dict[str, object], words: str,
                                         tmp_path: Path) -> None:
    kw: dict[str, object] = {"out": tmp_path / "c", **change}
    with pytest.raises(BuildError) as err:
        build(_request(**kw))
    assert words in str(err.value)


def test_a_failed_resume_leaves_no_lock(tmp_path: Path) -> None:
    folder = tmp_path / "not_a_campaign"
    folder.mkdir()
    (folder / "notes.txt").write_text("hello\n")
    messages = []
    for _ in range(2):  # the second attempt meets the same problem, not a held lock
        with pytest.raises(BuildError) as err:
            build(CampaignRequest(resume=folder))
        messages.append(str(err.value))
    assert messages[0] == messages[1]
    assert "lock" not in messages[1].lower() or "held" not in messages[1].lower()
