"""Real campaign folders on the toy domain, and an opener for them.

``open_campaign`` needs the compiler's IR runtime; the toy domain has no IR (its
"compiled spec" is a Python stand-in), so replay tests open toy campaigns with
``open_toy_campaign``, which builds the same ``OpenedCampaign`` the loader would, with
the two IR entries replay reads (the `harder when` order and the variables).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from pifuzz_dsl.engine.loading import OpenedCampaign
from pifuzz_dsl.engine.oracles import ORACLE_NAMES
from tests.engine.conftest import run_toy_campaign
from tests.fixtures import toy_domain
from tests.fixtures.toy_domain import GreedyToyPolicy, ToyAdapter, ToySettings, toy_compiled

FIXTURES = Path(__file__).parent / "fixtures"
TOY_POLICY_SHA256 = hashlib.sha256(Path(toy_domain.__file__).read_bytes()).hexdigest()
"""What the loader records for the toy policy (``module:attr``): its module file's hash."""
_CELL = {"kind": "int", "lo": 0, "hi": 11}
_LANE = {"kind": "int", "lo": 0, "hi": 2}
TOY_IR = {
    "harder": [{"direction": "more", "ref": "obstacles", "baseline": None, "src": "toy:1:1"}],
    "variables": {
        "agent": {"kind": "record", "fields": {"lane": _LANE, "cell": _CELL}},
        "obstacles": {"kind": "set", "max_size": 8,
                      "element": {"kind": "record", "fields": {"lane": _LANE, "cell": _CELL}}},
    },
}


def make_toy_campaign(out: Path, *, seed: int = 5, pool_size: int = 40) -> Path:
    """Run a toy campaign into ``out`` and give it a campaign.json like ``pifuzz fuzz``'s."""
    run_toy_campaign(out, pool_size=pool_size, seed=seed)
    meta = {
        "spec": {
            "domain": "toy",
            "source": "toy",
            "adapter": "tests.fixtures.toy_domain:ToyAdapter",
            "ir_hash": toy_compiled().ir_hash,  # as pifuzz fuzz records it
        },
        "policy": {"source": GreedyToyPolicy.source, "sha256": TOY_POLICY_SHA256},
        "master_seed": seed,
        "oracles": list(ORACLE_NAMES),
        "settings": ToySettings().model_dump(),
        "options": {"pool_size": pool_size, "batched": True, "allowed_adapter_modules": ["tests."]},
    }
    (out / "campaign.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    return out


def open_toy_campaign(root: Path, *, trust_pickle: bool = False) -> OpenedCampaign:
    meta = json.loads((Path(root) / "campaign.json").read_text())
    compiled = toy_compiled()
    compiled.ir = TOY_IR  # type: ignore[attr-defined]
    return OpenedCampaign(Path(root), meta, compiled, ToyAdapter(), GreedyToyPolicy())
