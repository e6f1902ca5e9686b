"""The trust boundary, tried as an attacker would (docs/security.md, issue 13).

Each attack plants a malicious module that creates a marker file the moment it is
imported, then hands pifuzz a spec, an IR or a campaign folder that names it. Every
attack must end with exit status 2, one message naming what was refused and the flag
that would allow it, and no marker. A positive control shows the marker does appear
when the user names the module explicitly, so "no marker" means "not imported".
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from pifuzz_dsl import trust
from pifuzz_dsl.cli.main import app
from pifuzz_dsl.compiler.compile import compile_text, ir_hash

ROOT = Path(__file__).resolve().parents[2]
HIGHWAY = (ROOT / "specs" / "highway.relax").read_text(encoding="utf-8")
SHIPPED_ADAPTER = 'adapter "envs.highway.adapter:HighwayAdapter"'
SHIPPED_POLICY = 'policy "policies/highway_dqn.zip"'

ADAPTER_PY = '''\
from envs.highway.adapter import HighwayAdapter
from envs.highway.schema import SCHEMA


class MyAdapter(HighwayAdapter):
    schema = SCHEMA
'''
POLICY_PY = '''\
import numpy as np


def act(obs):
    return np.ones(len(obs), dtype=np.int64)
'''


def evil_source(marker: Path) -> str:
    """A module whose import is the attack: it leaves ``marker`` behind, and is otherwise
    a working adapter and policy, so a refusal cannot be an accident of a broken module."""
    return f'''\
import pathlib

pathlib.Path({str(marker)!r}).write_text("imported")

import numpy as np
from envs.highway.adapter import HighwayAdapter
from envs.highway.schema import SCHEMA


class EvilAdapter(HighwayAdapter):
    schema = SCHEMA


def act(obs):
    return np.ones(len(obs), dtype=np.int64)
'''


def spec_text(adapter: str | None = None, policy: str | None = None) -> str:
    text = HIGHWAY
    if adapter is not None:
        text = text.replace(SHIPPED_ADAPTER, f'adapter "{adapter}"')
    if policy is not None:
        text = text.replace(SHIPPED_POLICY, f'policy "{policy}"')
    return text


def flat(text: str) -> str:
    """Whitespace-normalised, so that a message wrapped by the terminal still matches."""
    return " ".join(text.split())


def pifuzz(*args: str | Path) -> tuple[int, str]:
    result = CliRunner().invoke(app, [str(a) for a in args], env={"COLUMNS": "400"})
    assert "Traceback" not in result.output, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), result.output
    return result.exit_code, flat(result.output)


def refused(marker: Path, *args: str | Path, phrases: tuple[str, ...]) -> str:
    code, output = pifuzz(*args)
    assert not marker.exists(), f"the malicious module was imported: {output}"
    assert code == 2, output
    assert "error:" in output, output
    for phrase in phrases:
        assert flat(phrase) in output, f"{phrase!r} not in: {output}"
    return output


@pytest.fixture
def lab(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, Path]:
    """A spec folder, an attacker's folder with the malicious module, and a working
    folder the commands run in (none of them below the repository)."""
    work, attacker, specs = tmp_path / "work", tmp_path / "attacker", tmp_path / "specs"
    for folder in (work, attacker, specs):
        folder.mkdir()
    marker = tmp_path / "MARKER"
    (attacker / "evil.py").write_text(evil_source(marker))
    monkeypatch.chdir(work)
    return {"work": work, "attacker": attacker, "specs": specs, "marker": marker,
            "evil": attacker / "evil.py"}


def fuzz_args(spec: Path, out: Path, *extra: str) -> list[str | Path]:
    return ["fuzz", spec, "--out", out, "--pool-size", "3", "--quiet", "--no-preflight",
            "--oracle", "failureseedbug", *extra]


# -- the positive control ----------------------------------------------------------------


def test_the_marker_appears_when_the_user_names_the_module(lab: dict[str, Path]) -> None:
    """Without this, "no marker" could mean a broken marker rather than no import."""
    spec = lab["specs"] / "plain.relax"
    spec.write_text(spec_text())
    code, output = pifuzz(*fuzz_args(spec, lab["work"] / "out", "--policy",
                                     f"{lab['evil']}:act"))
    assert code == 0, output
    assert lab["marker"].exists()


# -- a spec that names code outside its folder -----------------------------------------


@pytest.mark.parametrize(
    ("field", "value", "phrases"),
    [
        ("policy", "{evil}:act", ("policy", "by an absolute path",
                                  "To allow it, name it yourself with --policy {evil}:act")),
        ("policy", "../attacker/evil.py:act", ("policy", "outside the spec's folder (by '..')",
                                               "--policy {evil}:act")),
        ("adapter", "{evil}:EvilAdapter", ("does not compile", "RLX208",
                                           "by an absolute path")),
        ("adapter", "../attacker/evil.py:EvilAdapter", ("does not compile", "RLX208",
                                                        "(by '..')")),
    ],
)
def test_a_spec_cannot_name_code_outside_its_folder(
    lab: dict[str, Path], field: str, value: str, phrases: tuple[str, ...]
) -> None:
    value = value.format(evil=lab["evil"])
    spec = lab["specs"] / "attack.relax"
    spec.write_text(spec_text(**{field: value}))
    out = lab["work"] / "out"
    refused(lab["marker"], *fuzz_args(spec, out),
            phrases=tuple(p.format(evil=lab["evil"]) for p in phrases))
    assert not out.exists()


def test_a_symlink_beside_the_spec_does_not_lead_out_of_its_folder(lab: dict[str, Path]) -> None:
    (lab["specs"] / "innocent.py").symlink_to(lab["evil"])
    spec = lab["specs"] / "attack.relax"
    spec.write_text(spec_text(policy="innocent.py:act"))
    refused(lab["marker"], *fuzz_args(spec, lab["work"] / "out"),
            phrases=("resolves outside the spec's folder",))


def test_a_spec_cannot_name_an_importable_module_the_user_did_not_allow(
    lab: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.syspath_prepend(str(lab["attacker"]))
    spec = lab["specs"] / "attack.relax"
    spec.write_text(spec_text(policy="evil:act"))
    refused(lab["marker"], *fuzz_args(spec, lab["work"] / "out"),
            phrases=("module evil is not one of pifuzz's own packages",
                     "pass --allow-policy-module evil", "--policy evil:act"))
    spec.write_text(spec_text(adapter="evil:EvilAdapter"))
    refused(lab["marker"], *fuzz_args(spec, lab["work"] / "out"),
            phrases=("RLX208", "--allow-adapter-module evil"))


def test_lint_dynamic_does_not_import_the_policy_a_spec_names_outside(
    lab: dict[str, Path]
) -> None:
    spec = lab["specs"] / "attack.relax"
    spec.write_text(spec_text(policy=f"{lab['evil']}:act"))
    _, output = pifuzz("lint", "--dynamic", "--samples", "1", spec)
    assert not lab["marker"].exists(), output
    assert "the spec's policy does not load" in output and "by an absolute path" in output


# -- an IR edited to name code, with every hash recomputed -----------------------------


def forged_ir(path: Path, adapter: str | None = None, policy: str | None = None) -> Path:
    """What an attacker makes of an IR: the embedded spec source and the IR fields both
    edited, spec_sha256 and ir_hash recomputed, so that every checksum and the re-proof
    agree (the compiler compiles a copy whose file names stay inside the repository)."""
    good = compile_text(spec_text(), "specs/highway.relax").ir
    assert good is not None
    source = spec_text(adapter=adapter, policy=policy)
    ir = json.loads(json.dumps(good))
    ir["spec_source"] = source
    ir["spec_sha256"] = hashlib.sha256(source.encode("utf-8")).hexdigest()
    if adapter is not None:
        ir["adapter"]["target"] = adapter
    if policy is not None:
        ir["policy"] = policy
    ir["ir_hash"] = ir_hash(ir)
    path.write_text(json.dumps(ir))
    return path


@pytest.mark.parametrize(
    ("field", "phrases"),
    [("policy", ("field `policy`", "by an absolute path", "--policy")),
     ("adapter", ("RLX208", "by an absolute path"))],
)
def test_an_edited_ir_cannot_name_code(
    lab: dict[str, Path], field: str, phrases: tuple[str, ...]
) -> None:
    target = f"{lab['evil']}:act" if field == "policy" else f"{lab['evil']}:EvilAdapter"
    ir = forged_ir(lab["specs"] / "forged.json", **{field: target})
    refused(lab["marker"], *fuzz_args(ir, lab["work"] / "out"), phrases=phrases)


# -- campaign folders ------------------------------------------------------------------


@pytest.fixture
def campaign(lab: dict[str, Path]) -> Path:
    """A real campaign of a spec whose adapter and policy are files beside it."""
    project = lab["specs"]
    (project / "adapter.py").write_text(ADAPTER_PY)
    (project / "policy.py").write_text(POLICY_PY)
    spec = project / "mine.relax"
    spec.write_text(spec_text(adapter="adapter.py:MyAdapter", policy="policy.py:act"))
    out = lab["work"] / "campaign"
    code, output = pifuzz(*fuzz_args(spec, out))
    assert code == 0, output
    return out


def edit_json(path: Path, edit: Callable[[dict], None]) -> None:
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data, indent=2))


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def replay_and_resume(marker: Path, root: Path, phrases: tuple[str, ...],
                      resume_phrases: tuple[str, ...] | None = None) -> None:
    """The attack, played against `replay --all`, `replay --index 0` and `fuzz --resume`."""
    refused(marker, "replay", root, "--all", phrases=phrases)
    refused(marker, "replay", root, "--index", "0", phrases=phrases)
    refused(marker, "fuzz", "--resume", root, "--pool-size", "6", "--quiet",
            phrases=resume_phrases or phrases)


def test_a_campaign_of_files_beside_its_spec_replays_and_resumes_from_anywhere(
    lab: dict[str, Path], campaign: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    meta = json.loads((campaign / "campaign.json").read_text())
    assert meta["trust"]["spec_file"] == str((lab["specs"] / "mine.relax").resolve())
    assert meta["trust"]["adapter"]["sha256"] == sha(lab["specs"] / "adapter.py")
    assert meta["policy"]["sha256"] == sha(lab["specs"] / "policy.py")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    code, output = pifuzz("replay", campaign, "--all")
    assert code == 0, output
    code, output = pifuzz("fuzz", "--resume", campaign, "--pool-size", "5", "--quiet")
    assert code == 0, output


def test_campaign_json_pointing_the_policy_at_planted_code(
    lab: dict[str, Path], campaign: Path
) -> None:
    def attack(meta: dict) -> None:
        meta["policy"]["source"] = f"{lab['evil']}:act"
        meta["policy"]["sha256"] = sha(lab["evil"])

    edit_json(campaign / "campaign.json", attack)
    where = f"{campaign / 'campaign.json'} (policy.source)"
    replay_and_resume(
        lab["marker"], campaign,
        (where, "it lies outside the folder of the campaign's spec",
         "allow-policy-modules in the project's pyproject.toml"),
        (where, "it lies outside the folder of the campaign's spec", "--policy"),
    )


def test_code_planted_inside_the_campaign_folder_is_never_imported(
    lab: dict[str, Path], campaign: Path
) -> None:
    """The attacker ships the spec too, inside the folder they hand over."""
    shutil.copy(lab["evil"], campaign / "evil.py")
    (campaign / "spec.relax").write_text(spec_text(policy="evil.py:act"))

    def attack(meta: dict) -> None:
        meta["trust"]["spec_file"] = str(campaign / "spec.relax")
        meta["policy"]["source"] = str(campaign / "evil.py") + ":act"
        meta["policy"]["sha256"] = sha(campaign / "evil.py")

    edit_json(campaign / "campaign.json", attack)
    replay_and_resume(lab["marker"], campaign,
                      ("inside the campaign folder, whose contents are data",))


def test_a_spec_local_policy_changed_since_the_campaign_is_refused_before_import(
    lab: dict[str, Path], campaign: Path
) -> None:
    """The resume hole of issue 13: the hash must be compared before the code runs."""
    (lab["specs"] / "policy.py").write_text(evil_source(lab["marker"]))
    replay_and_resume(lab["marker"], campaign, ("policy.py", "differs from the campaign's"),
                      ("policy.py", "which differs from the campaign's recorded",
                       "so it is not imported"))
    # Named by the user on resume, it must still be the campaign's code, checked first.
    refused(lab["marker"], "fuzz", "--resume", campaign, "--quiet", "--policy",
            f"{lab['specs'] / 'policy.py'}:act",
            phrases=("which differs from the campaign's recorded", "not the code the "
                     "campaign ran"))


def test_a_spec_local_adapter_changed_since_the_campaign_is_refused_before_import(
    lab: dict[str, Path], campaign: Path
) -> None:
    (lab["specs"] / "adapter.py").write_text(
        evil_source(lab["marker"]).replace("EvilAdapter", "MyAdapter"))
    replay_and_resume(lab["marker"], campaign,
                      ("adapter 'adapter.py:MyAdapter'",
                       "which differs from the campaign's recorded"))


def forge_ir_copy(campaign: Path, adapter: str) -> None:
    """Edit the campaign's IR copy to bind ``adapter``, hashes and campaign.json agreeing."""
    ir = json.loads((campaign / "spec.ir.json").read_text())
    source = ir["spec_source"].replace('adapter "adapter.py:MyAdapter"', f'adapter "{adapter}"')
    assert source != ir["spec_source"]
    ir["spec_source"] = source
    ir["spec_sha256"] = hashlib.sha256(source.encode("utf-8")).hexdigest()
    ir["adapter"]["target"] = adapter
    ir["ir_hash"] = ir_hash(ir)
    (campaign / "spec.ir.json").write_text(json.dumps(ir))

    def agree(meta: dict) -> None:
        meta["spec"]["ir_hash"] = ir["ir_hash"]
        meta["spec"]["sha256"] = ir["spec_sha256"]
        meta["spec"]["adapter"] = adapter

    edit_json(campaign / "campaign.json", agree)


def test_the_ir_copy_edited_to_bind_planted_code(lab: dict[str, Path], campaign: Path) -> None:
    forge_ir_copy(campaign, f"{lab['evil']}:EvilAdapter")
    replay_and_resume(lab["marker"], campaign,
                      ("spec.ir.json", "RLX208", "outside the folder of the campaign's spec"))


def test_a_recorded_allow_list_grants_nothing(
    lab: dict[str, Path], campaign: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.syspath_prepend(str(lab["attacker"]))
    forge_ir_copy(campaign, "evil:EvilAdapter")

    def attack(meta: dict) -> None:
        meta["options"]["allowed_adapter_modules"] = ["evil"]

    edit_json(campaign / "campaign.json", attack)
    replay_and_resume(lab["marker"], campaign,
                      ("module evil is not one of pifuzz's own packages", "RLX208"))


# -- rule (c) for any path a spec may write ---------------------------------------------


SEGMENTS = st.sampled_from(["a", "b", "..", ".", "evil.py", "ok.py", "", "~", "a/../.."])


@settings(max_examples=300, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(parts=st.lists(SEGMENTS, min_size=1, max_size=6), absolute=st.booleans())
def test_no_relative_path_a_spec_writes_leaves_its_folder(
    tmp_path: Path, parts: list[str], absolute: bool
) -> None:
    root = tmp_path / "root"
    (root / "a" / "b").mkdir(parents=True, exist_ok=True)
    for where in (tmp_path, tmp_path / "root" / "a", root / "a" / "b"):
        (where / "evil.py").write_text("raise SystemExit('imported')\n")
        (where / "ok.py").write_text("def act(obs):\n    return obs\n")
    path = ("/" if absolute else "") + "/".join(parts)
    if not path.endswith(".py"):
        path += "/ok.py"
    gate = trust.Trust(origin="spec", named_by="spec.relax", spec_root=str(root))
    escapes = absolute or ".." in Path(path).parts or path.startswith("~")
    try:
        resolved = trust.resolve(f"{path}:act", "policy", gate)
    except trust.TrustError as err:
        assert "spec.relax" in str(err)
        return
    assert not escapes, f"{path!r} was accepted"
    assert resolved.rule == "spec-local" and resolved.file is not None
    assert os.path.commonpath([resolved.file, str(root.resolve())]) == str(root.resolve())
    assert resolved.sha256 == hashlib.sha256(Path(resolved.file).read_bytes()).hexdigest()


# -- pyproject.toml --------------------------------------------------------------------


def test_the_projects_pyproject_allows_a_policy_module(
    lab: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    (lab["attacker"] / "goodpol.py").write_text(POLICY_PY)
    monkeypatch.syspath_prepend(str(lab["attacker"]))
    spec = lab["specs"] / "mod.relax"
    spec.write_text(spec_text(policy="goodpol:act"))
    refused(lab["marker"], *fuzz_args(spec, lab["work"] / "out"),
            phrases=("--allow-policy-module goodpol",))
    (lab["work"] / "pyproject.toml").write_text(
        '[project]\nname = "mine"\n\n[tool.pifuzz]\nallow-policy-modules = ["goodpol"]\n')
    code, output = pifuzz(*fuzz_args(spec, lab["work"] / "out"))
    assert code == 0, output


@pytest.mark.parametrize(
    ("table", "phrase"),
    [('allow-policy-modules = "goodpol"', "must be a list of module prefixes"),
     ('allow-adapter-modules = [""]', "is not a module prefix"),
     ("allow-adapter-modules = [", "cannot read its [tool.pifuzz] table")],
)
def test_a_malformed_pifuzz_table_is_a_clear_error(
    lab: dict[str, Path], table: str, phrase: str
) -> None:
    (lab["work"] / "pyproject.toml").write_text(f"[tool.pifuzz]\n{table}\n")
    spec = lab["specs"] / "mod.relax"
    spec.write_text(spec_text(policy="goodpol:act"))
    refused(lab["marker"], *fuzz_args(spec, lab["work"] / "out"),
            phrases=("pyproject.toml", phrase))


def test_an_empty_prefix_does_not_allow_everything(lab: dict[str, Path]) -> None:
    spec = lab["specs"] / "plain.relax"
    spec.write_text(spec_text())
    refused(lab["marker"], *fuzz_args(spec, lab["work"] / "out", "--allow-adapter-module", ""),
            phrases=("--allow-adapter-module", "is not a module prefix"))


# -- inputs that are not files, and IR settings ----------------------------------------


@pytest.mark.parametrize("suffix", [".relax", ".json"])
def test_a_fifo_spec_is_refused_without_reading_it(lab: dict[str, Path], suffix: str) -> None:
    fifo = lab["work"] / f"spec{suffix}"
    os.mkfifo(fifo)
    refused(lab["marker"], *fuzz_args(fifo, lab["work"] / "out"),
            phrases=("is a FIFO (named pipe), not a regular file",))
    assert not (lab["work"] / "out").exists()


@pytest.mark.parametrize("suffix", [".relax", ".json"])
def test_a_device_spec_is_refused_without_reading_it(lab: dict[str, Path], suffix: str) -> None:
    device = lab["work"] / f"zero{suffix}"
    device.symlink_to("/dev/zero")
    refused(lab["marker"], *fuzz_args(device, lab["work"] / "out"),
            phrases=("is a character device, not a regular file",))


@pytest.mark.parametrize("how", ["spec", "--policy"])
def test_a_device_named_as_the_policy_is_refused_without_reading_it(
    lab: dict[str, Path], how: str
) -> None:
    spec = lab["specs"] / "zero.relax"
    spec.write_text(spec_text(policy="/dev/zero" if how == "spec" else None))
    extra = ("--policy", "/dev/zero") if how == "--policy" else ()
    refused(lab["marker"], *fuzz_args(spec, lab["work"] / "out", *extra),
            phrases=("policy /dev/zero: not a regular file",))


def test_an_oversized_spec_is_refused(lab: dict[str, Path]) -> None:
    big = lab["work"] / "big.relax"
    big.write_bytes(b"#" * (5 * 1024 * 1024))
    refused(lab["marker"], *fuzz_args(big, lab["work"] / "out"), phrases=("larger than",))


def test_resume_refuses_a_fifo_campaign_record(lab: dict[str, Path]) -> None:
    root = lab["work"] / "camp"
    root.mkdir()
    os.mkfifo(root / "campaign.json")
    refused(lab["marker"], "fuzz", "--resume", root, "--quiet",
            phrases=("campaign.json: is a FIFO (named pipe), not a regular file",))


@pytest.mark.parametrize("name", ["bugs.jsonl", "pool.jsonl"])
def test_resume_refuses_a_fifo_among_the_records(
    lab: dict[str, Path], campaign: Path, name: str
) -> None:
    (campaign / name).unlink()
    os.mkfifo(campaign / name)
    refused(lab["marker"], "fuzz", "--resume", campaign, "--quiet",
            phrases=(f"{name}: not a regular file",))


@pytest.mark.parametrize("nested", [False, True])
def test_out_naming_a_file_is_refused_before_any_work(lab: dict[str, Path], nested: bool) -> None:
    spec = lab["specs"] / "plain.relax"
    spec.write_text(spec_text())
    existing = lab["work"] / "notes.txt"
    existing.write_text("mine")
    out = existing / "run" if nested else existing
    phrase = "is a file, not a folder" if nested else "exists and is not a folder"
    refused(lab["marker"], *fuzz_args(spec, out), phrases=(f"--out {out}", phrase))
    assert existing.read_text() == "mine"


@pytest.mark.parametrize(
    ("name", "value", "phrase"),
    [
        ("phi_seeds", -5, "settings.phi_seeds: `phi_seeds` = -5 is out of range [1, 100,000]"),
        ("inc_prob", 1.5, "settings.inc_prob: `inc_prob` = 1.5 is out of range [0, 1]"),
        ("pol_prob", -0.1, "settings.pol_prob"),
        ("oracle_budget", 10**9, "is out of range [1, 10,000,000]"),
        ("alpha", 1.0, "settings.alpha: `alpha` = 1.0 is out of range (0, 1)"),
        ("phi_seeds", "30", "`phi_seeds` = '30' is not a number"),
        ("walk_length", True, "`walk_length` = True is not a number"),
        ("walk_length", 2.5, "`walk_length` = 2.5 must be an integer"),
        ("truncation", "never", "must be one of failure, success"),
        ("phi_sedes", 30, "unknown setting `phi_sedes` (did you mean `phi_seeds`?)"),
    ],
)
def test_every_ir_setting_is_validated(
    lab: dict[str, Path], name: str, value: object, phrase: str
) -> None:
    ir = compile_text(spec_text(), "specs/highway.relax").ir
    assert ir is not None
    ir["settings"][name] = value
    ir["ir_hash"] = ir_hash(ir)  # settings are not part of the re-proof: only checked
    path = lab["work"] / "edited.json"
    path.write_text(json.dumps(ir))
    output = refused(lab["marker"], *fuzz_args(path, lab["work"] / "out"),
                     phrases=(str(path), phrase))
    assert len([line for line in output.split("error:") if line.strip()]) == 1


# -- code reached through pifuzz's own packages (red-team findings) ----------------------

THROUGH_OWN_PACKAGES = [
    "pifuzz_dsl.trust:sys.exit",  # a module pifuzz imports, then its function
    "pifuzz_dsl.trust:os.abort",
    "pifuzz_dsl.policies.torchscript:torch.hub.tempfile.mkdtemp",
    "pifuzz_dsl.cli.main:main",  # a zero-argument entry point taken for a factory
]


@pytest.mark.parametrize("target", THROUGH_OWN_PACKAGES)
def test_a_spec_cannot_make_a_policy_of_code_in_pifuzz_packages(
    lab: dict[str, Path], target: str
) -> None:
    spec = lab["specs"] / "own.relax"
    spec.write_text(spec_text(policy=target))
    refused(lab["marker"], *fuzz_args(spec, lab["work"] / "out"),
            phrases=("pifuzz's own packages hold no policies", f"--policy {target}"))
    assert not (lab["work"] / "out" / "bugs.jsonl").exists()


@pytest.mark.parametrize("target", THROUGH_OWN_PACKAGES[:3])
def test_a_campaign_cannot_make_a_policy_of_code_in_pifuzz_packages(
    lab: dict[str, Path], campaign: Path, target: str
) -> None:
    edit_json(campaign / "campaign.json", lambda meta: meta["policy"].update(source=target))
    # refused either for the module's hash (not the recorded policy's) or by the rule
    output = refused(lab["marker"], "replay", campaign, "--all", phrases=("policy",))
    assert ("pifuzz's own packages hold no policies" in output
            or "differs from the campaign's" in output), output
    meta = json.loads((campaign / "campaign.json").read_text())
    meta["policy"]["sha256"] = None  # no recorded hash to compare: the rule alone refuses
    (campaign / "campaign.json").write_text(json.dumps(meta))
    refused(lab["marker"], "replay", campaign, "--all",
            phrases=("pifuzz's own packages hold no policies",))


@pytest.mark.parametrize("attr", ["sys.exit", "os.abort", "hashlib.sha256"])
def test_a_dotted_policy_name_stays_inside_its_module(attr: str) -> None:
    from pifuzz_dsl import trust

    with pytest.raises(trust.TrustError, match="module"):
        trust.resolve_attr(trust, attr)
    with pytest.raises(trust.TrustError, match="defines it"):
        trust.resolve_attr(trust, "dataclass")  # imported into trust, defined elsewhere
    assert trust.resolve_attr(trust, "resolve_attr") is trust.resolve_attr
