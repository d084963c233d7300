import pytest

from pbetc_core import load_config


@pytest.fixture(scope="session")
def paper_config():
    return load_config(None)


@pytest.fixture(scope="session")
def paper_plant(paper_config):
    return paper_config.plant()
