"""Session-scoped tiny bundles (real twin cuts -> dataset -> observer -> policy) for the runtime tests."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture(scope="session")
def bundles_dir(tmp_path_factory):
    from bundles import make_bundles

    obs, pol, _ = make_bundles(tmp_path_factory.mktemp("rt_bundles"))
    return obs, pol


@pytest.fixture(scope="session")
def bundles(bundles_dir):
    from runtime.config import TrialConfig
    from runtime.trial import load_bundles

    obs, pol = bundles_dir
    return load_bundles(TrialConfig(policy=pol, observer=obs, out=Path(".")))
