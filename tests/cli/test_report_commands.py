import json
import shutil

import pytest
import typer
from matplotlib.image import imread
from typer.testing import CliRunner

from pifuzz_dsl.cli import report_commands
from tests.reports.toy_helpers import FIXTURES, make_toy_campaign, open_toy_campaign

app = typer.Typer(pretty_exceptions_enable=False)
report_commands.register(app)
runner = CliRunner()


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    return make_toy_campaign(tmp_path_factory.mktemp("cli") / "toy", seed=5, pool_size=30)


@pytest.fixture
def toy_opener(monkeypatch):
    """The toy domain has no compiled IR, so the loader's seam opens it directly."""
    monkeypatch.setattr(report_commands, "open_campaign", open_toy_campaign)


def _bug_line(campaign, oracle):
    lines = (campaign / "bugs.jsonl").read_text().splitlines()
    return next(n for n, line in enumerate(lines) if json.loads(line)["oracle"] == oracle)


def test_report_prints_the_table_and_writes_the_report(tmp_path, campaign):
    result = runner.invoke(app, ["report", str(campaign), "--out", str(tmp_path / "r")])
    assert result.exit_code == 0, result.output
    summary = json.loads((campaign / "summary.json").read_text())
    for oracle, tally in summary["oracles"].items():
        row = next(line for line in result.output.splitlines() if f" {oracle} " in line)
        cells = [c.strip() for c in row.strip("│ ").split("│")]
        expected = [tally["bugs"], tally["unique_bugs"], tally["flagged_states"]]
        assert cells[1:4] == [str(v) for v in expected]
    assert (tmp_path / "r" / "report.md").exists()
    assert imread(tmp_path / "r" / "bugs_vs_pool.png").shape[0] > 300


def test_report_html_over_several_campaigns(tmp_path, campaign):
    args = ["report", str(campaign), str(FIXTURES / "finished"), "--out", str(tmp_path)]
    result = runner.invoke(app, [*args, "--format", "html"])
    assert result.exit_code == 0, result.output
    assert "mean ± std over 2 runs" in result.output
    assert (tmp_path / "report.html").read_text().startswith("<!DOCTYPE html>")


def test_report_defaults_to_the_campaign_folder(tmp_path):
    shutil.copytree(FIXTURES / "unfinished", tmp_path / "c")
    result = runner.invoke(app, ["report", str(tmp_path / "c")])
    assert result.exit_code == 0, result.output
    assert "no summary.json" in result.output
    assert (tmp_path / "c" / "report.md").exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["report", "{tmp}/missing"], "{tmp}/missing: no such folder"),
        (["report", "{tmp}"], "{tmp}: not a campaign folder (no campaign.json)"),
        (["report", "{fx}/finished", "{fx}/unfinished"], "give --out REPORT_DIR"),
        (["report", "{fx}/finished", "--format", "pdf"], "--format 'pdf': choose md or html"),
        (["replay", "{tmp}/bugs.jsonl", "--index", "0"], "{tmp}/bugs.jsonl: no such file"),
        (["replay", "{fx}/finished/bugs.jsonl", "--index", "7"], "out of range (0..2)"),
        (["replay", "{fx}/finished/bugs.jsonl"], "name the bug to replay with --index"),
    ],
)
def test_user_errors_are_one_line_and_exit_2(tmp_path, args, message):
    def fill(text):
        return text.format(tmp=tmp_path, fx=FIXTURES)

    result = runner.invoke(app, [fill(a) for a in args])
    assert result.exit_code == 2
    assert result.exception is None or isinstance(result.exception, SystemExit)
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert fill(message) in lines[0]


def test_replay_of_a_recorded_bug_exits_0(campaign, toy_opener):
    index = _bug_line(campaign, "mmseedbugbasic")
    result = runner.invoke(app, ["replay", str(campaign / "bugs.jsonl"), "--index", str(index)])
    assert result.exit_code == 0, result.output
    assert "✓ the policy fails on the bug state under its seed" in result.output
    assert "✓ the policy succeeds on the witness under the same seed" in result.output
    assert "✓ the witness is recomputed from the pool state by the recorded operation" in (
        result.output)
    assert "✓ the witness is harder than the bug state by `harder when`" in result.output
    assert result.output.rstrip().endswith("verified: reproduced, and every check of the "
                                           "claim passed")


def test_replay_by_id_of_a_folder(campaign, toy_opener):
    result = runner.invoke(app, ["replay", str(campaign), "--id", "B000002"])
    assert result.exit_code == 0, result.output
    assert "bug B000002 (line 2)" in result.output


def test_replay_of_a_tampered_record_exits_1(tmp_path, campaign, toy_opener):
    shutil.copytree(campaign, tmp_path / "c")
    path = tmp_path / "c" / "bugs.jsonl"
    records = [json.loads(line) for line in path.read_text().splitlines()]
    index = _bug_line(campaign, "mmbug")
    records[index]["evidence"]["failures"] += 1  # a P_φ count that did not happen
    path.write_text("".join(json.dumps(r) + "\n" for r in records))
    result = runner.invoke(app, ["replay", str(path), "--index", str(index)])
    assert result.exit_code == 1, result.output
    assert "✗ P_φ(bug state) counts reproduce" in result.output
    assert "NOT reproduced" in result.output


def test_replay_render_writes_the_picture(tmp_path, campaign, toy_opener):
    index = _bug_line(campaign, "mmseedbugbasic")
    out = tmp_path / "pics" / "bug.png"
    args = ["replay", str(campaign / "bugs.jsonl"), "--index", str(index), "--render", str(out)]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert f"picture: {out}" in result.output
    image = imread(out)
    assert image.shape[0] > 150 and image.shape[1] > 400
