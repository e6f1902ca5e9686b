"""A domain kept outside the project, beside its spec, runs from any working folder.

Issue 14's "done when": an adapter (split into modules that import each other both
absolutely and relatively), a policy module and their spec, copied from
tests/fixtures/specs/beside/toy_project into a temporary folder outside the repository,
go through `lint --strict`, `compile`, `fuzz` (of the compiled IR), `report` and
`replay --all` run from *other* folders, as separate processes with no PYTHONPATH or
other variable set. campaign.json records every file that ran from beside the spec with
its sha256, and a replay refuses one that changed before any of its code runs. Two spec
folders whose modules have the same names share nothing in one process.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pifuzz_dsl import trust
from pifuzz_dsl.engine.loading import load_adapter, load_spec_or_ir

ROOT = Path(__file__).resolve().parents[2]
PROJECT = ROOT / "tests" / "fixtures" / "specs" / "beside" / "toy_project"
PIFUZZ = Path(sys.executable).with_name("pifuzz")
FILES = ("greedy.py", "toyenv/adapter.py", "toyenv/dynamics.py", "toyenv/schema.py")


def clean_env() -> dict[str, str]:
    """Only what a shell needs: no PYTHONPATH, nothing pifuzz could lean on."""
    return {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": str(Path.home()),
            "COLUMNS": "200", "LANG": "C.UTF-8"}


def run(cwd: Path, *args: str | Path, code: int = 0) -> str:
    result = subprocess.run([str(PIFUZZ), *map(str, args)], cwd=cwd, env=clean_env(),
                            capture_output=True, text=True, timeout=600)
    output = result.stdout + result.stderr
    assert "Traceback" not in output, output
    assert result.returncode == code, output
    return output


def copy_project(where: Path) -> Path:
    shutil.copytree(PROJECT, where, ignore=shutil.ignore_patterns("__pycache__", "mutant_*"))
    return where


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The project outside the repository, linted and compiled from one folder, fuzzed
    from a second (the compiled IR, which must find its spec's folder again)."""
    base = tmp_path_factory.mktemp("outside")
    assert not base.resolve().is_relative_to(ROOT)
    project = copy_project(base / "my_domain")
    first, second = base / "work" / "deep", base / "elsewhere"
    first.mkdir(parents=True)
    second.mkdir()
    run(first, "lint", "--strict", project / "corridor.relax")
    run(first, "compile", os.path.relpath(project / "corridor.relax", first), "-o",
        "build/corridor.json")
    out = second / "runs" / "c1"
    run(second, "fuzz", first / "build" / "corridor.json", "--out", out, "--pool-size", "12",
        "--seed", "1", "--oracle", "failureseedbug,mmseedbugbasic", "--quiet")
    return {"base": base, "project": project, "out": out}


def test_campaign_json_records_every_file_that_ran_beside_the_spec(
    campaign: dict[str, Path]
) -> None:
    meta = json.loads((campaign["out"] / "campaign.json").read_text())
    project = campaign["project"].resolve()
    assert meta["trust"]["spec_file"] == str(project / "corridor.relax")
    assert meta["trust"]["adapter"]["file"] == str(project / "toyenv" / "adapter.py")
    recorded = {e["file"]: e["sha256"] for e in meta["trust"]["spec_files"]}
    assert recorded == {str(project / f): sha(project / f) for f in FILES}
    assert meta["policy"]["source"] == f"{project / 'greedy.py'}:act"
    assert meta["policy"]["sha256"] == sha(project / "greedy.py")


def test_report_and_replay_run_from_a_third_folder(campaign: dict[str, Path]) -> None:
    third = campaign["base"] / "third"
    third.mkdir(exist_ok=True)
    folder = os.path.relpath(campaign["out"], third)
    report = run(third, "report", folder)
    assert "Guard rejections per operation" in report, report
    replay = run(third, "replay", folder, "--all")
    summary = next(line for line in replay.splitlines() if "bug records reproduced" in line)
    assert " 0 failed, 0 not verifiable" in summary, replay
    assert not summary.startswith("0 of "), summary  # the campaign found bugs to replay
    assert "replay: " in replay  # progress went to stderr meanwhile


def test_a_sibling_module_changed_since_the_campaign_is_refused_before_it_runs(
    campaign: dict[str, Path], tmp_path: Path
) -> None:
    """Not only the named adapter file: what it imports from beside the spec is checked
    against its recorded sha256 too, before it runs."""
    dynamics = campaign["project"] / "toyenv" / "dynamics.py"
    original = dynamics.read_text(encoding="utf-8")
    marker = tmp_path / "MARKER"
    dynamics.write_text(f"import pathlib\npathlib.Path({str(marker)!r}).write_text('ran')\n"
                        + original, encoding="utf-8")
    try:
        output = run(tmp_path, "replay", campaign["out"], "--all", code=2)
    finally:
        dynamics.write_text(original, encoding="utf-8")
    assert not marker.exists(), output
    flat = " ".join(output.split())
    assert "dynamics.py" in flat and "differs from the campaign's recorded" in flat, flat


def test_two_spec_folders_with_the_same_module_names_share_nothing(tmp_path: Path) -> None:
    """Both folders hold toyenv/adapter.py, toyenv/schema.py and greedy.py; in one process
    each spec gets its own modules, and no bare `toyenv` lands in sys.modules."""
    a, b = copy_project(tmp_path / "a"), copy_project(tmp_path / "b")
    adapter_b = b / "toyenv" / "adapter.py"
    adapter_b.write_text(adapter_b.read_text().replace("max_steps = 20", "max_steps = 13"))
    adapters = []
    for folder in (a, b):
        loaded = load_spec_or_ir(folder / "corridor.relax")
        adapter, resolved = load_adapter(loaded.compiled.adapter, {}, loaded.gate)
        adapters.append((adapter, resolved, folder))
    (ad_a, res_a, _), (ad_b, res_b, _) = adapters
    assert (ad_a.max_steps, ad_b.max_steps) == (20, 13)
    assert type(ad_a) is not type(ad_b)
    assert res_a.module != res_b.module
    for adapter, resolved, folder in adapters:
        assert resolved.module.startswith(trust.SPEC_PACKAGE_PREFIX)
        schema_module = sys.modules[resolved.module.rsplit(".", 1)[0] + ".schema"]
        assert Path(schema_module.__file__).resolve() == (folder / "toyenv" / "schema.py"
                                                          ).resolve()
        assert adapter.schema is schema_module.SCHEMA
    assert "toyenv" not in sys.modules and "toyenv.schema" not in sys.modules


def test_resume_and_regress_run_from_a_fourth_folder(campaign: dict[str, Path]) -> None:
    """Last (it grows the campaign): the record alone brings back the spec's folder."""
    fourth = campaign["base"] / "fourth"
    fourth.mkdir(exist_ok=True)
    # its own policy: every bug still fails (exit 1), and nothing new fails
    regress = run(fourth, "regress", campaign["out"], code=1)
    assert "0 fixed" in regress and "0 new failures" in regress, regress
    run(fourth, "fuzz", "--resume", campaign["out"], "--pool-size", "14", "--quiet")
    pool = (campaign["out"] / "pool.jsonl").read_text().splitlines()
    assert len(pool) == 14


def test_a_campaign_recorded_before_spec_files_replays_as_it_did(tmp_path: Path) -> None:
    """A campaign.json written before `trust.spec_files` existed (the only difference in
    a spec-local campaign's records) by a user who set PYTHONPATH for the adapter's
    plain imports of its siblings: replayed the same way, it still verifies."""
    project = copy_project(tmp_path / "old_style")
    adapter = project / "toyenv" / "adapter.py"
    # before this change a sibling could be imported only by its plain name
    adapter.write_text(adapter.read_text().replace("from .dynamics import",
                                                   "from toyenv.dynamics import"))
    out = tmp_path / "runs" / "old"
    run(tmp_path, "fuzz", project / "corridor.relax", "--out", out, "--pool-size", "6",
        "--seed", "4", "--oracle", "failureseedbug", "--quiet")
    meta_path = out / "campaign.json"
    meta = json.loads(meta_path.read_text())
    del meta["trust"]["spec_files"]
    meta_path.write_text(json.dumps(meta, indent=2))
    env = {**clean_env(), "PYTHONPATH": str(project)}
    result = subprocess.run([str(PIFUZZ), "replay", str(out), "--all"], cwd=tmp_path,
                            env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    summary = next(line for line in result.stdout.splitlines() if "reproduced" in line)
    assert " 0 failed, 0 not verifiable" in summary and not summary.startswith("0 of "), summary
