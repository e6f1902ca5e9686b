"""Replay as an attacker sees it: forged records of every oracle kind are refused, each
with the check it fails.

A real Highway campaign (the weak 50k-step DQN, seed 5: its 25 pool states hold records
of all nine oracles) is verified as recorded, then every record kind is forged the ways
an attacker would — the witness replaced by an empty road, seeds swapped, actions,
parameters, picks, counts, p-values and seeds edited, summary fields made to agree with
the forgery — and each forged record must come out ``failed`` naming the expected check.
The counts per oracle kind are printed (``pytest -s``) for the record.
"""

from __future__ import annotations

import copy
import json
import shutil
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from pifuzz_dsl.reports.bug_replay import campaign_evidence, read_bug_records, replay_bug
from tests.fixtures.highway_campaigns import fuzz_weak_highway

ROOT = Path(__file__).resolve().parents[2]
SPEC = ROOT / "specs" / "highway.relax"
WEAK_DQN = ROOT / "tests" / "fixtures" / "policies" / "highway_dqn_50k.zip"
PER_KIND = 3
"""Records of each oracle kind every forgery is applied to."""

Record = dict[str, Any]


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("forged") / "hw"
    return fuzz_weak_highway(out, seed=5)


@pytest.fixture(scope="module")
def opened(campaign: Path) -> Any:
    import torch

    from pifuzz_dsl.engine.loading import open_campaign

    torch.set_num_threads(1)
    return open_campaign(campaign)


@pytest.fixture(scope="module")
def evidence(opened: Any) -> Any:
    return campaign_evidence(opened)


@pytest.fixture(scope="module")
def records(campaign: Path) -> list[Record]:
    return read_bug_records(campaign / "bugs.jsonl")


def empty_road(state: Any) -> Any:
    """A Highway state with every car slot empty (the issue's forged witness)."""
    out = copy.deepcopy(state)
    for key in ("cell", "lane", "speed", "status"):
        out[key] = [0] * len(out[key])
    return out


def other_seed(rec: Record, records: list[Record]) -> int:
    return next(r["seed"] for r in records
                if r.get("seed") is not None and r["pool_index"] != rec["pool_index"])


def edit(path: str, fn: Callable[[Any], Any]) -> Callable[[Record, list[Record]], None]:
    """A forgery that replaces the value at ``path`` (dotted keys) by ``fn(value)``."""
    keys = path.split(".")

    def forge(rec: Record, _records: list[Record]) -> None:
        node = rec
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = fn(node[keys[-1]])

    return forge


def both(*forgeries: Callable[[Record, list[Record]], None]
         ) -> Callable[[Record, list[Record]], None]:
    def forge(rec: Record, records: list[Record]) -> None:
        for f in forgeries:
            f(rec, records)

    return forge


def swap_seed(rec: Record, records: list[Record]) -> None:
    rec["seed"] = other_seed(rec, records)


def bump(x: int) -> int:
    return x + 1


def other_action(actions: list[int]) -> list[int]:
    return [(actions[0] + 1) % 5, *actions[1:]]


WITNESS = [
    ("witness is an empty road", edit("witness.state", empty_road),
     "the witness is recomputed from the pool state by the recorded operation"),
    ("witness params edited", edit("witness.params", lambda p: {**p, "gap": p["gap"] + 1}),
     "the witness is recomputed from the pool state by the recorded operation"),
    ("witness operation renamed", edit("witness.operation", lambda _: "remove_car_ahead"),
     "the witness is recomputed from the pool state by the recorded operation"),
    ("another candidate index", edit("evidence.candidate_index", bump),
     "the witness is recomputed from the pool state by the recorded operation"),
    ("witness is the bug state itself", lambda r, _: r["witness"].update(state=r["state"]),
     "the witness is recomputed from the pool state by the recorded operation"),
    ("witness role flipped", edit("witness.role", lambda _: "relaxed-from"),
     "the witness has its oracle's role"),
]
SEED_RUN = [
    ("bug state is an empty road", edit("state", empty_road), "the bug state is pool state"),
    ("seeds swapped", swap_seed, "the record's seed is the pool state's seed"),
    ("actions edited", edit("evidence.actions", other_action),
     "the failing run reproduces with the recorded actions"),
    ("another pool index", edit("pool_index", lambda i: (i + 1) % 25),
     "the bug state is pool state"),
    ("identity edited", edit("identity", lambda s: "0" * len(s)),
     "the bug's identity is its (oracle, seed, state) hash"),
    ("kind edited", edit("kind", lambda _: "bug"),
     "the record's kind and outcomes agree with its evidence"),
]
WITNESS_RUN = [
    ("witness actions edited", edit("evidence.witness_actions", other_action),
     "the witness run reproduces with the recorded actions"),
    ("witness outcome says it failed",
     both(edit("evidence.witness_outcome", lambda _: "failure"),
          edit("outcomes.witness", lambda _: "failure")),
     "the witness run reproduces with the recorded actions"),
]
PHI = [
    ("P_φ count edited", edit("evidence.failures", lambda n: n - 1),
     "P_φ(bug state) counts reproduce"),
    ("witness count edited", edit("evidence.witness_failures", bump),
     "P_φ(witness) counts reproduce"),
    ("a φ seed replaced", edit("evidence.phi_seeds", lambda s: [s[0] + 1, *s[1:]]),
     "the φ seeds are the pool state's, derived from the master seed"),
    ("estimate edited (and its summary)",
     both(edit("evidence.p_phi", lambda _: 0.99), edit("outcomes.p_phi", lambda _: 0.99)),
     "the recorded estimates are the counts over the seeds"),
]
FORGERIES: dict[str, list[tuple[str, Callable[[Record, list[Record]], None], str]]] = {
    "failureseedbug": SEED_RUN,
    "ruleseedbug": [
        *WITNESS, *SEED_RUN, *WITNESS_RUN,
        ("first action edited", edit("evidence.first_action", lambda a: (a + 1) % 5),
         "the first actions reproduce"),
    ],
    "mmseedbugbasic": [*WITNESS, *SEED_RUN, *WITNESS_RUN],
    "mmseedbugext": [
        ("relaxed state is an empty road", edit("state", empty_road),
         "the bug state is recomputed from the pool state by the recorded operation"),
        ("pool state (witness) edited", edit("witness.state", empty_road),
         "the witness is pool state"),
        ("picked car edited", edit("witness.picked", lambda p: {"c": p["c"] + 1}),
         "the bug state is recomputed from the pool state by the recorded operation"),
        ("another candidate index", edit("evidence.candidate_index", bump),
         "the bug state is recomputed from the pool state by the recorded operation"),
        ("seeds swapped", swap_seed, "the record's seed is the pool state's seed"),
        ("actions edited", edit("evidence.actions", other_action),
         "the failing run reproduces with the recorded actions"),
        *WITNESS_RUN,
        ("direction flipped", edit("witness.direction", lambda _: "unrelax"),
         "the witness has its oracle's role"),
    ],
    "mmbug": [*WITNESS[:5], *PHI],
    "mmbugsound": [
        *WITNESS[:5],
        ("p-value edited (and its summary)",
         both(edit("evidence.p_value", lambda _: 1e-9), edit("outcomes.p_value", lambda _: 1e-9)),
         "the p-value reproduces"),
        ("b edited", edit("evidence.b", bump), "the discordant pairs reproduce"),
        ("c edited", edit("evidence.c", bump), "the discordant pairs reproduce"),
        ("alpha raised", edit("evidence.alpha", lambda _: 0.5),
         "the test's level is the campaign's alpha"),
        ("confirmation seeds are the selection seeds",
         lambda r, _: r["evidence"].update(
             confirm_seeds=(r["evidence"]["selection_seeds"] * 4)[: r["evidence"]["n"]]),
         "the confirmation seeds are the derived ones"),
        ("selection count edited", edit("evidence.selection_witness_failures", bump),
         "selection counts reproduce"),
        ("selection block edited", edit("evidence.selection_block", lambda b: [b[0] + 16, b[1]]),
         "the witness is the one the selection seeds choose"),
        ("confirmation count edited", edit("evidence.failures", lambda n: n - 1),
         "the confirmation counts reproduce"),
    ],
    "mmseedbug2bug": [*WITNESS[:5], *SEED_RUN[:3], *PHI[:3]],
    "perfectseedbug": [
        *SEED_RUN,
        ("winning sequence is the failing one",
         lambda r, _: r["evidence"].update(winning_actions=r["evidence"]["actions"]),
         "the recorded winning actions succeed from the bug state under its seed"),
        ("winning sequence cut short", edit("evidence.winning_actions", lambda a: a[:-1]),
         "the recorded winning actions succeed from the bug state under its seed"),
    ],
    "perfectbug": [
        ("P_φ count edited", edit("evidence.failures", lambda n: n - 1),
         "P_φ(bug state) counts reproduce"),
        ("optimum edited", edit("evidence.unsolvable_seeds", bump),
         "the per-seed optimum reproduces"),
        ("exact P* edited (and its summary)",
         both(edit("evidence.p_star_exact", lambda p: p + 0.25),
              edit("outcomes.p_star_exact", lambda p: p + 0.25)),
         "the exact P*_φ reproduces"),
        ("a φ seed replaced", edit("evidence.phi_seeds", lambda s: [s[0] + 1, *s[1:]]),
         "the φ seeds are the pool state's, derived from the master seed"),
        ("bug state is an empty road", edit("state", empty_road),
         "the bug state is pool state"),
    ],
}


def test_the_campaign_holds_every_oracle_kind_and_all_of_it_verifies(
    opened: Any, evidence: Any, records: list[Record]
) -> None:
    kinds = Counter(r["oracle"] for r in records)
    assert set(kinds) == set(FORGERIES), kinds
    for line, rec in enumerate(records):
        rep = replay_bug(opened, rec, line, evidence=evidence)
        assert rep.status == "verified", (rec["id"], rep.result.failed_checks,
                                          rep.result.details, rep.result.unverified)


def test_every_forged_record_is_refused_naming_the_check(
    opened: Any, evidence: Any, records: list[Record]
) -> None:
    refused: Counter[str] = Counter()
    forged: Counter[str] = Counter()
    for oracle, forgeries in FORGERIES.items():
        chosen = [r for r in records if r["oracle"] == oracle][:PER_KIND]
        for rec in chosen:
            for what, forge, check in forgeries:
                bad = copy.deepcopy(rec)
                forge(bad, records)
                if bad == rec:
                    continue  # the forgery changes nothing on this record
                forged[oracle] += 1
                rep = replay_bug(opened, bad, 0, evidence=evidence)
                failed = rep.result.failed_checks
                assert rep.status == "failed", (oracle, what, rec["id"])
                assert any(name.startswith(check) for name in failed), (
                    oracle, what, rec["id"], failed)
                refused[oracle] += 1
    print("\nforged records refused per oracle kind:",
          {k: f"{refused[k]}/{forged[k]}" for k in FORGERIES})
    assert refused == forged
    assert all(forged[k] > 0 for k in FORGERIES)


def test_a_record_without_candidate_index_is_not_verifiable(
    opened: Any, evidence: Any, records: list[Record]
) -> None:
    rec = copy.deepcopy(next(r for r in records if r["oracle"] == "mmseedbugbasic"))
    del rec["evidence"]["candidate_index"]
    rep = replay_bug(opened, rec, 0, evidence=evidence)
    assert rep.status == "unverifiable"
    assert rep.result.unverified == ["witness not verifiable (old record)"]


# -- edited campaign folders, through the CLI -------------------------------------------------
def cli(*args: str | Path) -> Any:
    from pifuzz_dsl.cli.main import app

    return CliRunner().invoke(app, [str(a) for a in args])


def forged_folder(campaign: Path, tmp_path: Path,
                  change: Callable[[list[Record]], None]) -> Path:
    out = tmp_path / "edited"
    shutil.copytree(campaign, out)
    path = out / "bugs.jsonl"
    recs = [json.loads(line) for line in path.read_text().splitlines()]
    change(recs)
    path.write_text("".join(json.dumps(r, sort_keys=True) + "\n" for r in recs))
    return out


def test_replay_by_id_of_the_issues_forgery_exits_1_naming_the_check(
    campaign: Path, tmp_path: Path
) -> None:
    """The issue's case: an MMSeedBugBasic witness replaced by an empty road used to
    print "reproduced"."""
    recs = read_bug_records(campaign / "bugs.jsonl")
    target = next(r for r in recs if r["oracle"] == "mmseedbugbasic")["id"]

    def change(rs: list[Record]) -> None:
        rec = next(r for r in rs if r["id"] == target)
        rec["witness"]["state"] = empty_road(rec["witness"]["state"])

    out = forged_folder(campaign, tmp_path, change)
    result = cli("replay", out, "--id", target)
    assert result.exit_code == 1, result.output
    assert "✗ the witness is recomputed from the pool state by the recorded operation" in (
        result.output)
    assert "✗ the witness is harder than the bug state by `harder when` (it is easier)" in (
        result.output)
    assert "NOT reproduced:" in result.output


def test_replay_all_tallies_and_names_every_forged_record(campaign: Path,
                                                         tmp_path: Path) -> None:
    recs = read_bug_records(campaign / "bugs.jsonl")
    basic = next(r for r in recs if r["oracle"] == "mmseedbugbasic")["id"]
    sound = next(r for r in recs if r["oracle"] == "mmbugsound")["id"]

    def change(rs: list[Record]) -> None:
        for r in rs:
            if r["id"] == basic:
                r["witness"]["state"] = empty_road(r["witness"]["state"])
            if r["id"] == sound:
                r["evidence"]["p_value"] = r["outcomes"]["p_value"] = 1e-30

    out = forged_folder(campaign, tmp_path, change)
    result = cli("replay", out, "--all")
    assert result.exit_code == 1, result.output
    assert f"NOT reproduced {basic} (line" in result.output
    assert f"NOT reproduced {sound} (line" in result.output
    assert "the p-value reproduces" in result.output
    rows = {line.split("│")[1].strip(): [c.strip() for c in line.split("│")[2:6]]
            for line in result.output.splitlines() if line.startswith("│")}
    n_basic = sum(r["oracle"] == "mmseedbugbasic" for r in recs)
    assert rows["mmseedbugbasic"] == [str(n_basic), str(n_basic - 1), "1", "0"]
    assert f"{len(recs) - 2} of {len(recs)} bug records reproduced" in result.output


def test_replay_refuses_a_policy_whose_hash_differs_before_loading_it(
    campaign: Path, tmp_path: Path
) -> None:
    out = forged_folder(campaign, tmp_path, lambda rs: None)
    meta = json.loads((out / "campaign.json").read_text())
    meta["policy"]["sha256"] = "0" * 64
    (out / "campaign.json").write_text(json.dumps(meta))
    result = cli("replay", out, "--all")
    assert result.exit_code == 2, result.output
    assert "sha256" in result.output and "0" * 64 in result.output


def test_an_edited_master_seed_fails_every_seed_claim(campaign: Path, tmp_path: Path) -> None:
    out = forged_folder(campaign, tmp_path, lambda rs: None)
    meta = json.loads((out / "campaign.json").read_text())
    meta["master_seed"] = 6
    (out / "campaign.json").write_text(json.dumps(meta))
    result = cli("replay", out, "--all")
    assert result.exit_code == 1, result.output
    assert "0 verified" in result.output
    assert "seed derives from the master seed" in result.output


def test_an_edited_pool_state_fails_its_records(campaign: Path, tmp_path: Path) -> None:
    """Editing a pool record and every bug record of it consistently (an empty road)
    still fails: the witness no longer recomputes from it, and the runs change."""
    recs = read_bug_records(campaign / "bugs.jsonl")
    index = next(r for r in recs if r["oracle"] == "mmseedbugbasic")["pool_index"]

    def change(rs: list[Record]) -> None:
        for r in rs:
            if r["pool_index"] == index and r["oracle"] != "mmseedbugext":
                r["state"] = empty_road(r["state"])

    out = forged_folder(campaign, tmp_path, change)
    pool = [json.loads(line) for line in (out / "pool.jsonl").read_text().splitlines()]
    pool[index]["state"] = empty_road(pool[index]["state"])
    (out / "pool.jsonl").write_text("".join(json.dumps(p) + "\n" for p in pool))
    result = cli("replay", out, "--all")
    assert result.exit_code == 1, result.output
    failed_states = {line.split(" (line")[0].split()[-1]
                     for line in result.output.splitlines() if "NOT reproduced B" in line}
    expected = {r["id"] for r in recs if r["pool_index"] == index}
    assert failed_states == expected
