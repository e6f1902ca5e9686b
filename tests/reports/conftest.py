import pytest

from tests.reports.toy_helpers import make_toy_campaign


@pytest.fixture(scope="session")
def toy_dir(tmp_path_factory):
    return make_toy_campaign(tmp_path_factory.mktemp("reports") / "toy", seed=5, pool_size=40)


@pytest.fixture(scope="session")
def toy_dirs(tmp_path_factory, toy_dir):
    """Three repeated runs (different master seeds, different final pool sizes)."""
    root = tmp_path_factory.mktemp("repeats")
    return [
        toy_dir,
        make_toy_campaign(root / "s6", seed=6, pool_size=25),
        make_toy_campaign(root / "s7", seed=7, pool_size=30),
    ]
