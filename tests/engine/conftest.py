from pathlib import Path

import pytest

from pifuzz_dsl.engine.campaign import Campaign, CampaignOptions, resolve_oracles
from pifuzz_dsl.engine.store import CampaignStore
from tests.fixtures.toy_domain import GreedyToyPolicy, ToyAdapter, toy_compiled


def run_toy_campaign(out: Path | None, *, pool_size: int = 40, seed: int = 5, **options):
    adapter = ToyAdapter()
    compiled = toy_compiled()
    opts = CampaignOptions(
        oracles=resolve_oracles(None, adapter), master_seed=seed, pool_size=pool_size, **options
    )
    store = CampaignStore.create(out, {"toy": True}, {"toy": True}) if out else None
    campaign = Campaign(compiled, adapter, GreedyToyPolicy(), opts, store)
    summary = campaign.run()
    if store:
        store.close()
    return campaign, summary


@pytest.fixture(scope="module")
def toy_campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("toy") / "run"
    campaign, summary = run_toy_campaign(out)
    return out, campaign, summary
