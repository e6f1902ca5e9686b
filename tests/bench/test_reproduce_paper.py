"""bench/reproduce_paper.py (`make paper`): the plan it runs, the numbers it derives from
campaign folders, and a real (tiny) run that reuses its finished campaigns."""

from __future__ import annotations

import importlib.util
import json
import sys
from itertools import combinations
from pathlib import Path

import numpy as np
import pytest

from pifuzz_dsl.reports.runs import read_run

ROOT = Path(__file__).resolve().parents[2]
CAMPAIGNS = ROOT / "tests" / "fixtures" / "campaigns" / "v1"


def _script():
    spec = importlib.util.spec_from_file_location("reproduce_paper",
                                                  ROOT / "bench" / "reproduce_paper.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up by name
    spec.loader.exec_module(module)
    return module


rp = _script()


def test_the_full_plan_runs_every_configuration_for_every_seed() -> None:
    preset, paper = rp.load_preset("full")
    jobs = rp.plan_jobs(preset, None)
    for domain in preset["domains"]:
        mine = [j for j in jobs if j.domain == domain]
        assert sorted({j.seed for j in mine}) == sorted(preset["seeds"])
        assert len([j for j in mine if j.kind == "figure3"]) == len(preset["seeds"])
        for kind in ("div_pol0", "div0_pol0.2", "div0_pol0"):
            t1 = [j for j in mine if j.kind == kind]
            assert len(t1) == len(preset["seeds"])
            assert all(j.oracles == ["mmseedbugbasic"] and j.overrides == rp.CONFIGS[kind]
                       for j in t1)
        assert domain in paper["table1"]
    assert {j.folder_name for j in jobs if j.domain == "highway"} >= {"figure3_seed1",
                                                                        "div0_pol0_seed3"}


def test_distances_are_those_among_the_bug_states_vectors() -> None:
    run = read_run(CAMPAIGNS / "highway_seed9")
    got = rp.bug_distances(run, "mmbug")
    vectors = {p["index"]: p["vector"] for p in run.pool}
    states = sorted({b["pool_index"] for b in run.bugs
                     if b["oracle"] == "mmbug" and b.get("unique", True)})
    assert got["bug_states"] == len(states) >= 2
    pairs = [np.linalg.norm(np.subtract(vectors[a], vectors[b]))
             for a, b in combinations(states, 2)]
    assert got["min"] == pytest.approx(min(pairs))
    assert got["max"] == pytest.approx(max(pairs))
    assert got["avg"] == pytest.approx(float(np.mean(pairs)))
    counts = rp.figure3_counts([run, run])
    assert counts["mmbug"]["per_run"] == [run.counts["mmbug"].unique_bugs] * 2
    assert counts["mmbug"]["std"] == 0.0


def test_search_shares_count_each_verdict() -> None:
    results = [{"records": [{"verdict": "avoidable", "elapsed_s": 1.0},
                            {"verdict": "unavoidable", "elapsed_s": 3.0}]},
               {"records": [{"verdict": "undecided", "elapsed_s": 2.0}]}]
    shares = rp.search_shares(results)
    assert (shares["records"], shares["avoidable"], shares["unavoidable"],
            shares["undecided"]) == (3, 1, 1, 1)
    assert shares["mean_seconds"] == pytest.approx(2.0)


def test_a_tiny_reproduction_runs_writes_its_tables_and_reuses_its_campaigns(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    presets = {"paper": json.loads((ROOT / "bench" / "paper.json").read_text())["paper"],
               "presets": {"t": {"seeds": [4], "workers": 0, "domains": {"highway": {
                   "spec": "specs/highway.relax",
                   "oracles": ["failureseedbug", "mmseedbugbasic"],
                   "pool_size": 3, "time_limit_s": 60}}}}}
    presets_file = tmp_path / "paper.json"
    presets_file.write_text(json.dumps(presets))
    out = tmp_path / "out"
    args = ["--preset", "t", "--out", str(out), "--presets-file", str(presets_file)]
    assert rp.main(args) == 0
    first = json.loads((out / "reproduction.json").read_text())
    counts = first["domains"]["highway"]["figure3"]["counts"]
    assert set(counts) == {"failureseedbug", "mmseedbugbasic"}
    assert first["domains"]["highway"]["figure3"]["pool_sizes"] == [3]
    assert (out / "figure3.png").stat().st_size > 0
    assert "| mmseedbugbasic |" in (out / "reproduction.md").read_text()
    capsys.readouterr()
    assert rp.main(args) == 0
    assert "reuse" in capsys.readouterr().out
    again = json.loads((out / "reproduction.json").read_text())
    assert again["domains"] == first["domains"]
    presets["presets"]["t"]["domains"]["highway"]["pool_size"] = 4
    presets_file.write_text(json.dumps(presets))
    with pytest.raises(SystemExit, match="another preset"):
        rp.main(args)


def test_each_campaign_has_its_own_job_file_whatever_dots_its_name_holds(tmp_path: Path) -> None:
    preset, _ = rp.load_preset("full")
    folders = {rp.beside(tmp_path / j.domain / j.folder_name, ".job.json")
               for j in rp.plan_jobs(preset, None)}
    assert len(folders) == len(rp.plan_jobs(preset, None))
    assert rp.beside(tmp_path / "div0_pol0.2_seed1", ".job.json").name == (
        "div0_pol0.2_seed1.job.json")
