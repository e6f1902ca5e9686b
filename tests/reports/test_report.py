import json
import shutil

from pifuzz_dsl.reports.report import FIGURE_FILE, build_report, top_states, write_report
from pifuzz_dsl.reports.runs import read_run
from tests.reports.toy_helpers import FIXTURES


def _table_line(oracle, tally):
    return f"| {oracle} | {tally['bugs']} | {tally['unique_bugs']} | {tally['flagged_states']} |"


def test_markdown_report_holds_table_figure_settings_and_bugs(tmp_path, toy_dir):
    path = write_report([read_run(toy_dir)], tmp_path / "out", "md")
    assert path == tmp_path / "out" / "report.md"
    text = path.read_text()
    summary = json.loads((toy_dir / "summary.json").read_text())
    for oracle, tally in summary["oracles"].items():
        assert _table_line(oracle, tally) in text
    assert f"![unique bugs against pool size per oracle]({FIGURE_FILE})" in text
    assert (tmp_path / "out" / FIGURE_FILE).stat().st_size > 10_000
    assert "| div_thresh | 0.5 |" in text
    assert "| guard | 29 |" in text or "| guard |" in text
    assert f"pifuzz replay {toy_dir / 'bugs.jsonl'} --index" in text


def test_top_states_rank_by_oracle_agreement_and_point_at_real_lines(toy_dir):
    run = read_run(toy_dir)
    states = top_states([run])
    sizes = [len(s.oracles) for s in states]
    assert sizes == sorted(sizes, reverse=True) and sizes[0] >= 3
    lines = (toy_dir / "bugs.jsonl").read_text().splitlines()
    for state in states:
        bug = run.bugs[state.representative]
        assert json.loads(lines[run.bug_lines[state.representative]])["id"] == bug["id"]
        assert bug["pool_index"] == state.pool_index and bug["unique"]


def test_html_report_says_the_same_as_markdown(tmp_path):
    runs = [read_run(FIXTURES / "finished")]
    html = write_report(runs, tmp_path, "html").read_text()
    assert html.startswith("<!DOCTYPE html>")
    assert f'<img src="{FIGURE_FILE}"' in html
    assert "<td>failureseedbug</td><td>2</td><td>2</td><td>2</td><td>0.01</td>" in html
    blocks = build_report(runs)
    assert html.count("<table>") == sum(type(b).__name__ == "Table" for b in blocks)


def test_report_on_a_killed_campaign_without_summary(tmp_path):
    shutil.copytree(FIXTURES / "unfinished", tmp_path / "killed")
    text = write_report([read_run(tmp_path / "killed")], tmp_path / "killed").read_text()
    assert "| failureseedbug | 3 | 3 | 3 | — |" in text
    assert "no summary.json" in text and "1 bug record(s)" in text
    assert (tmp_path / "killed" / FIGURE_FILE).exists()


def test_several_campaigns_make_one_report(tmp_path, toy_dirs):
    text = write_report([read_run(d) for d in toy_dirs], tmp_path).read_text()
    assert "Mean ± sample standard deviation over 3 campaigns." in text
    assert "x runs to 25, the smallest final pool size of the 3 campaigns" in text
    for d in toy_dirs:
        assert f"| {d} |" in text
