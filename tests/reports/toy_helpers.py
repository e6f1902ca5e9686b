"""Real campaign folders on the toy domain, and an opener for them.

``open_campaign`` needs the compiler's IR runtime; the toy domain has no IR (its
"compiled spec" is a Python stand-in), so replay tests open toy campaigns with
``open_toy_campaign``, which builds the same ``OpenedCampaign`` the loader would.
"""

from __future__ import annotations

import json
from pathlib import Path

from pifuzz_dsl.engine.loading import OpenedCampaign
from pifuzz_dsl.engine.oracles import ORACLE_NAMES
from tests.engine.conftest import run_toy_campaign
from tests.fixtures.toy_domain import GreedyToyPolicy, ToyAdapter, ToySettings, toy_compiled

FIXTURES = Path(__file__).parent / "fixtures"


def make_toy_campaign(out: Path, *, seed: int = 5, pool_size: int = 40) -> Path:
    """Run a toy campaign into ``out`` and give it a campaign.json like ``pifuzz fuzz``'s."""
    run_toy_campaign(out, pool_size=pool_size, seed=seed)
    meta = {
        "spec": {
            "domain": "toy",
            "source": "toy",
            "adapter": "tests.fixtures.toy_domain:ToyAdapter",
        },
        "policy": {"source": GreedyToyPolicy.source, "sha256": GreedyToyPolicy.sha256},
        "master_seed": seed,
        "oracles": list(ORACLE_NAMES),
        "settings": ToySettings().model_dump(),
        "options": {"pool_size": pool_size, "batched": True, "allowed_adapter_modules": ["tests."]},
    }
    (out / "campaign.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    return out


def open_toy_campaign(root: Path, *, trust_pickle: bool = False) -> OpenedCampaign:
    meta = json.loads((Path(root) / "campaign.json").read_text())
    return OpenedCampaign(Path(root), meta, toy_compiled(), ToyAdapter(), GreedyToyPolicy())
