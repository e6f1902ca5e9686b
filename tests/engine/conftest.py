from pathlib import Path

import pytest

from pifuzz_dsl.engine.campaign import Campaign, CampaignOptions, resolve_oracles
from pifuzz_dsl.engine.executors import ProcessExecutor
from pifuzz_dsl.engine.store import CampaignStore
from tests.fixtures.toy_domain import (
    GreedyToyPolicy,
    ToyAdapter,
    ToyContextFactory,
    toy_compiled,
)


def run_toy_campaign(
    out: Path | None, *, pool_size: int = 40, seed: int = 5, workers: int = 0, **options
):
    adapter = ToyAdapter()
    compiled = toy_compiled()
    opts = CampaignOptions(
        oracles=resolve_oracles(None, adapter), master_seed=seed, pool_size=pool_size, **options
    )
    store = CampaignStore.create(out, toy_meta(opts), {"toy": True}) if out else None
    executor = None
    if workers:
        executor = ProcessExecutor(ToyContextFactory(opts), opts.oracles, workers)
    campaign = Campaign(compiled, adapter, GreedyToyPolicy(), opts, store, executor=executor)
    try:
        summary = campaign.run()
    finally:
        if executor:
            executor.close()
    if store:
        store.close()
    return campaign, summary


def toy_meta(opts: CampaignOptions) -> dict:
    """The least campaign.json a campaign folder must hold (records.CampaignMeta)."""
    return {"master_seed": opts.master_seed, "oracles": list(opts.oracles),
            "policy": {"source": "toy"}, "spec": {"domain": "toy"}}


@pytest.fixture(scope="module")
def toy_campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("toy") / "run"
    campaign, summary = run_toy_campaign(out)
    return out, campaign, summary
