import os

import pytest


@pytest.fixture(scope="session", autouse=True)
def fresh_fmu_cache(tmp_path_factory):
    """Every test session builds the plant FMUs from our C sources into its own cache."""
    cache = tmp_path_factory.mktemp("cosim-cache")
    old = os.environ.get("COSIM_CACHE_DIR")
    os.environ["COSIM_CACHE_DIR"] = str(cache)
    yield cache
    if old is None:
        os.environ.pop("COSIM_CACHE_DIR", None)
    else:
        os.environ["COSIM_CACHE_DIR"] = old
