"""A campaign folder as an attacker leaves it (issue 13): every campaign file is read
through one regular-file, size-limited reader; campaign.json and bug lines are checked
before use; `replay --all` notices torn, repeated and missing bug lines.

Everything runs on the toy domain in-process (``report_commands.open_campaign`` is the
seam), so each case takes milliseconds; a FIFO that were read would hang, and
pytest-timeout would fail the test instead of the suite hanging.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import typer
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from pifuzz_dsl.cli import report_commands
from pifuzz_dsl.engine import store
from pifuzz_dsl.engine.loading import LoadError, campaign_policy_source, read_campaign
from pifuzz_dsl.engine.resume import plan_resume, read_campaign_meta
from pifuzz_dsl.engine.store import (
    BUGS_FILE,
    CAMPAIGN_FILE,
    ERRORS_FILE,
    POOL_FILE,
    SUMMARY_FILE,
    plan_repair,
)
from tests.reports.toy_helpers import make_toy_campaign, open_toy_campaign

app = typer.Typer(pretty_exceptions_enable=False)
report_commands.register(app)
runner = CliRunner()
Meta = dict[str, Any]
FILES = (CAMPAIGN_FILE, POOL_FILE, BUGS_FILE, ERRORS_FILE, SUMMARY_FILE)


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = make_toy_campaign(tmp_path_factory.mktemp("files") / "toy", seed=5, pool_size=30)
    summary = {"oracles": {}, "pool_size": 30}
    for bug in store.read_jsonl(root / BUGS_FILE):
        row = summary["oracles"].setdefault(bug["oracle"], {"bugs": 0})
        row["bugs"] += 1
    (root / SUMMARY_FILE).write_text(json.dumps(summary))
    return root


@pytest.fixture(autouse=True)
def toy_opener(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(report_commands, "open_campaign", open_toy_campaign)


def copy_of(campaign: Path, tmp_path: Path, name: str = "c") -> Path:
    out = tmp_path / name
    shutil.rmtree(out, ignore_errors=True)
    shutil.copytree(campaign, out)
    return out


def run(*args: str | Path) -> Any:
    return runner.invoke(app, [str(a) for a in args])


def one_line(output: str) -> str:
    return " ".join(output.split())


def edit_meta(root: Path, change: Callable[[Meta], None]) -> None:
    meta = json.loads((root / CAMPAIGN_FILE).read_text())
    change(meta)
    (root / CAMPAIGN_FILE).write_text(json.dumps(meta))


def bug_lines(root: Path) -> list[str]:
    return (root / BUGS_FILE).read_text().splitlines(keepends=True)


def test_the_untouched_campaign_verifies(campaign: Path) -> None:
    result = run("replay", campaign, "--all")
    assert result.exit_code == 0, result.output
    assert "integrity" not in result.output


# -- F11: never a FIFO, a device, a directory or a huge file ----------------------------------
COMMANDS = (("report",), ("replay", "--all"), ("replay", "--index", "0"))


def _reads(command: tuple[str, ...], name: str) -> bool:
    """Replay does not read errors.jsonl, and one record's replay not summary.json."""
    if command[0] == "replay" and name == ERRORS_FILE:
        return False
    return not (command[-1] == "0" and name == SUMMARY_FILE)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("kind", ["fifo", "dev_zero", "dev_urandom", "directory"])
@pytest.mark.parametrize(("command", "name"),
                         [(c, n) for c in COMMANDS for n in FILES if _reads(c, n)],
                         ids=lambda x: "-".join(x) if isinstance(x, tuple) else str(x))
def test_a_campaign_file_that_is_not_a_regular_file_exits_2(
        campaign: Path, tmp_path: Path, name: str, kind: str, command: tuple[str, ...]) -> None:
    root = copy_of(campaign, tmp_path)
    target = root / name
    target.unlink()
    if kind == "fifo":
        os.mkfifo(target)
    elif kind == "directory":
        target.mkdir()
    else:
        target.symlink_to("/dev/zero" if kind == "dev_zero" else "/dev/urandom")
    result = run(command[0], root, *command[1:])
    assert result.exit_code == 2, result.output
    text = one_line(result.output)
    assert f"{name}:" in text and "not a regular file" in text
    assert "Traceback" not in result.output


@pytest.mark.timeout(60)
@pytest.mark.parametrize("name", [POOL_FILE, BUGS_FILE])
def test_a_record_line_longer_than_the_limit_exits_2(
        campaign: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str) -> None:
    root = copy_of(campaign, tmp_path)
    monkeypatch.setattr(store, "MAX_RECORD_BYTES", 4096)
    with (root / name).open("a") as fh:
        fh.write("[" * 10_000)  # no end of line, ever: a stream that never ends looks so
    for command in (("report",), ("replay", "--all")):
        result = run(command[0], root, *command[1:])
        assert result.exit_code == 2, result.output
        assert f"{name}:" in result.output and "line longer than 4 KiB" in one_line(result.output)


@pytest.mark.parametrize("name", [CAMPAIGN_FILE, SUMMARY_FILE])
def test_a_json_file_larger_than_the_limit_exits_2(
        campaign: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str) -> None:
    root = copy_of(campaign, tmp_path)
    limit = 64 if name == CAMPAIGN_FILE else (root / CAMPAIGN_FILE).stat().st_size + 10
    if name == SUMMARY_FILE:
        summary = json.loads((root / SUMMARY_FILE).read_text())
        (root / SUMMARY_FILE).write_text(json.dumps(summary) + " " * limit)
    monkeypatch.setattr(store, "MAX_JSON_FILE_BYTES", limit)
    for command in (("report",), ("replay", "--all")):
        result = run(command[0], root, *command[1:])
        assert result.exit_code == 2, result.output
        assert f"{name}:" in result.output and "larger than the" in one_line(result.output)


# -- F6/F14: malformed values are one line, exit 2, naming the file and field ------------------
BAD_OPTIONS: dict[str, st.SearchStrategy[Any]] = {
    "alpha": st.one_of(st.floats(max_value=0.0), st.floats(min_value=1.0), st.text(),
                       st.lists(st.integers(), max_size=2), st.booleans()),
    "dedup_tolerance": st.one_of(st.floats(max_value=-1e-9), st.just(math.inf),
                                 st.just(math.nan), st.text()),
    "pool_size": st.one_of(st.integers(max_value=0), st.floats(), st.booleans(), st.text()),
    "time_limit": st.one_of(st.floats(max_value=-1e-9), st.just(math.nan), st.just(math.inf),
                            st.text(), st.lists(st.floats(), max_size=1)),
}


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_a_malformed_option_exits_2_naming_the_field(campaign: Path, tmp_path: Path,
                                                      data: st.DataObject) -> None:
    field = data.draw(st.sampled_from(sorted(BAD_OPTIONS)))
    value = data.draw(BAD_OPTIONS[field])
    root = copy_of(campaign, tmp_path)
    edit_meta(root, lambda m: m["options"].__setitem__(field, value))
    for command in (("report",), ("replay", "--all"), ("replay", "--index", "0")):
        result = run(command[0], root, *command[1:])
        assert result.exit_code == 2, (command, value, result.output)
        assert f"{CAMPAIGN_FILE}: options.{field}:" in one_line(result.output)
    for reader in (read_campaign, read_campaign_meta):  # search, fuzz --resume
        with pytest.raises(LoadError, match=rf"campaign\.json: options\.{field}:"):
            reader(root)


@pytest.mark.parametrize("section,value", [
    ("options", [1, 2]), ("policy", "policies/x.zip"), ("policy", None), ("spec", [1]),
    ("master_seed", "5"), ("master_seed", -1), ("oracles", "failureseedbug"),
])
def test_a_malformed_section_exits_2_naming_it(campaign: Path, tmp_path: Path,
                                               section: str, value: Any) -> None:
    root = copy_of(campaign, tmp_path)
    edit_meta(root, lambda m: m.__setitem__(section, value))
    for command in (("report",), ("replay", "--all")):
        result = run(command[0], root, *command[1:])
        assert result.exit_code == 2, result.output
        assert f"{CAMPAIGN_FILE}: {section}" in one_line(result.output)
        assert "Traceback" not in result.output


JSON_NON_OBJECTS = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(),
    lambda inner: st.lists(inner, max_size=3), max_leaves=5)


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(value=JSON_NON_OBJECTS)
def test_a_bug_line_that_is_not_an_object_is_named(campaign: Path, tmp_path: Path,
                                                   value: Any) -> None:
    root = copy_of(campaign, tmp_path)
    lines = bug_lines(root)
    lines.insert(1, json.dumps(value) + "\n")
    (root / BUGS_FILE).write_text("".join(lines))
    result = run("report", root)
    assert result.exit_code == 2, result.output
    assert f"{BUGS_FILE}:2: not a JSON object" in one_line(result.output)
    result = run("replay", root, "--index", "0")
    assert result.exit_code == 2, result.output
    result = run("replay", root, "--all")
    assert result.exit_code == 1, result.output
    assert "line 2 is not a JSON object" in one_line(result.output)
    assert "Traceback" not in result.output


# -- F8: torn, repeated, reordered or missing bug lines fail `replay --all` ---------------------
def _torn(lines: list[str]) -> list[str]:
    return [*lines[:-1], lines[-1][:-40]]


def _dup_last(lines: list[str]) -> list[str]:
    return [*lines, lines[-1]]


def _drop_middle(lines: list[str]) -> list[str]:
    return lines[:1] + lines[2:]


def _drop_last(lines: list[str]) -> list[str]:
    return lines[:-1]


def _swap(lines: list[str]) -> list[str]:
    return [lines[1], lines[0], *lines[2:]]


@pytest.mark.parametrize("damage,expected", [
    (_torn, "is torn (no end of line)"),
    (_dup_last, "is repeated"),
    (_drop_middle, "ids out of sequence"),
    (_drop_last, "bug records missing or extra"),
    (_swap, "ids out of sequence"),
])
def test_replay_all_fails_integrity_checks(campaign: Path, tmp_path: Path,
                                           damage: Callable[[list[str]], list[str]],
                                           expected: str) -> None:
    root = copy_of(campaign, tmp_path)
    (root / BUGS_FILE).write_text("".join(damage(bug_lines(root))))
    result = run("replay", root, "--all")
    assert result.exit_code == 1, result.output
    text = one_line(result.output)
    assert "integrity check(s) of bugs.jsonl failed" in text
    assert expected in text


def test_a_cut_file_disagrees_with_the_summary(campaign: Path, tmp_path: Path) -> None:
    root = copy_of(campaign, tmp_path)
    (root / BUGS_FILE).write_text("".join(bug_lines(root)[:-1]))
    result = run("replay", root, "--all")
    assert result.exit_code == 1
    assert "summary.json: counts" in one_line(result.output)


# -- F9: duplicate marks are re-derived; unknown keys are not verified -------------------------
def _edit_record(root: Path, position: int, change: Callable[[Meta], None]) -> str:
    lines = bug_lines(root)
    record = json.loads(lines[position])
    change(record)
    lines[position] = json.dumps(record) + "\n"
    (root / BUGS_FILE).write_text("".join(lines))
    return str(record["id"])


@pytest.mark.parametrize("change", [
    lambda r: r.update(unique=not r["unique"]),
    lambda r: r.update(unique=False, duplicate_of="B000000"),
    lambda r: r.update(duplicate_of="B999999"),
], ids=["flipped", "made-a-duplicate", "other-original"])
def test_edited_duplicate_marks_fail(campaign: Path, tmp_path: Path,
                                     change: Callable[[Meta], None]) -> None:
    root = copy_of(campaign, tmp_path)
    rid = _edit_record(root, 1, change)
    result = run("replay", root, "--all")
    assert result.exit_code == 1, result.output
    text = one_line(result.output)
    assert "duplicate marks not what the duplicate filter gives" in text and rid in text


def test_an_unknown_key_is_not_verified(campaign: Path, tmp_path: Path) -> None:
    root = copy_of(campaign, tmp_path)
    rid = _edit_record(root, 0, lambda r: r.update(verified_by="the auditor"))
    result = run("replay", root, "--all")
    assert result.exit_code == 1, result.output
    assert f"keys no bug record has, so not verified ({rid}: verified_by)" in one_line(
        result.output)


# -- F10/F12: no spec.ir_hash, bad remembered limits ----------------------------------------
def test_a_missing_ir_hash_is_refused(campaign: Path, tmp_path: Path) -> None:
    root = copy_of(campaign, tmp_path)
    edit_meta(root, lambda m: m["spec"].pop("ir_hash"))
    result = run("replay", root, "--all")
    assert result.exit_code == 2, result.output
    assert "records no spec.ir_hash" in one_line(result.output)
    with pytest.raises(LoadError, match=r"records no spec\.ir_hash"):
        plan_resume(root, None, None)


@pytest.mark.parametrize("field,value,message", [
    ("pool_size", -5, "options.pool_size: Input should be greater than 0"),
    ("time_limit", math.nan, "options.time_limit: Input should be a finite number"),
    ("alpha", 0.0, "options.alpha: Input should be greater than 0"),
])
def test_resume_refuses_bad_remembered_options(campaign: Path, tmp_path: Path, field: str,
                                               value: Any, message: str) -> None:
    root = copy_of(campaign, tmp_path)
    edit_meta(root, lambda m: m["options"].__setitem__(field, value))  # NaN: JSON's NaN
    with pytest.raises(LoadError, match=message):
        read_campaign_meta(root)


# -- F13: the policy from another working folder; the repair note -----------------------------
def test_the_policy_is_found_from_another_folder(tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    model = tmp_path / "policies" / "p.zip"
    model.parent.mkdir()
    model.write_bytes(b"zip")
    meta = {"policy": {"source": "policies/p.zip", "resolved": str(model)}}
    monkeypatch.chdir(tmp_path)
    assert campaign_policy_source(meta) == "policies/p.zip"
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert campaign_policy_source(meta) == str(model)


def test_the_repair_note_of_a_counted_state_names_the_count(campaign: Path,
                                                             tmp_path: Path) -> None:
    root = copy_of(campaign, tmp_path)
    (root / BUGS_FILE).write_text("".join(bug_lines(root)[:-1]))
    notes = " ".join(plan_repair(root).notes)
    assert "older pifuzz" not in notes
    assert "judgement.bugs" in notes
