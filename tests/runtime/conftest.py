"""Session-scoped tiny bundles (real twin cuts -> dataset -> observer -> policy) for the runtime tests."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture(scope="session")
def bundles_made(tmp_path_factory):
    """(observer, policy, dataset) folders: the dataset of twin cuts both bundles were trained on."""
    from bundles import make_bundles

    return make_bundles(tmp_path_factory.mktemp("rt_bundles"))


@pytest.fixture(scope="session")
def bundles_dir(bundles_made):
    obs, pol, _ = bundles_made
    return obs, pol


@pytest.fixture(scope="session")
def bundles(bundles_dir):
    from runtime.config import TrialConfig
    from runtime.trial import load_bundles

    obs, pol = bundles_dir
    return load_bundles(TrialConfig(policy=pol, observer=obs, out=Path(".")))
