"""Checks before a campaign is resumed: the folder must hold a campaign, and the spec and
the policy must be the very ones it was started with.

A resumed campaign only continues the records faithfully if every input of the
deterministic fuzzer (spec, policy, master seed, oracles, batching) is unchanged, so
each is compared with what ``campaign.json`` recorded and any difference is refused with
a message naming it, before the folder is touched.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pifuzz_dsl.engine.loading import LoadedSpec, LoadError, load_spec_or_ir
from pifuzz_dsl.engine.store import CAMPAIGN_FILE, IR_FILE


@dataclass
class ResumePlan:
    meta: dict[str, Any]
    loaded: LoadedSpec
    spec_source: str


def read_campaign_meta(root: Path) -> dict[str, Any]:
    path = root / CAMPAIGN_FILE
    if not root.is_dir():
        raise LoadError(f"{root}: no such campaign folder; nothing to resume")
    if not path.exists():
        raise LoadError(f"{root} holds no campaign (no {CAMPAIGN_FILE}); nothing to resume")
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise LoadError(f"{path}: unreadable campaign record ({err})") from None
    needed = ("spec", "policy", "master_seed", "oracles", "options")
    if not isinstance(meta, dict) or any(k not in meta for k in needed):
        raise LoadError(f"{path}: not a pifuzz campaign record (missing fields); cannot resume")
    return meta


def plan_resume(
    root: Path, spec: Path | None, allowed_prefixes: tuple[str, ...] | None
) -> ResumePlan:
    """The campaign's record and its spec: ``spec`` if given (it must compile to the
    recorded IR hash), else the IR copy kept in the folder."""
    meta = read_campaign_meta(root)
    recorded = meta["spec"].get("ir_hash")
    loaded = load_spec_or_ir(spec if spec is not None else root / IR_FILE, allowed_prefixes)
    if loaded.compiled.ir_hash != recorded:
        raise LoadError(
            f"{spec if spec is not None else root / IR_FILE}: IR hash {loaded.compiled.ir_hash} "
            f"differs from the campaign's {recorded}; a resumed campaign must use the same "
            "spec (start a new campaign for a changed spec)"
        )
    source = str(spec) if spec is not None else str(meta["spec"].get("source"))
    return ResumePlan(meta, loaded, source)


def check_resume_inputs(
    meta: dict[str, Any],
    policy: Any,
    seed: int | None,
    oracles: list[str] | None,
    plain: bool | None,
) -> None:
    """Refuse a resume whose policy, seed, oracles or batching differ from the record's."""
    recorded_sha = meta["policy"].get("sha256")
    if recorded_sha is not None and getattr(policy, "sha256", None) != recorded_sha:
        raise LoadError(
            f"policy {policy.source}: sha256 {policy.sha256} differs from the campaign's "
            f"{recorded_sha} ({meta['policy'].get('source')}); resume with the same policy"
        )
    if seed is not None and seed != meta["master_seed"]:
        raise LoadError(f"--seed {seed} differs from the campaign's seed {meta['master_seed']}")
    if oracles is not None and list(oracles) != list(meta["oracles"]):
        raise LoadError(
            f"--oracle {','.join(oracles)} differs from the campaign's oracles "
            f"({','.join(meta['oracles'])})"
        )
    batched = bool(meta["options"].get("batched", True))
    if plain is not None and plain == batched:
        raise LoadError("--plain differs from the campaign's setting; resume without it")
