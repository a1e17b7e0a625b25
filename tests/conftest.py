import pytest

from puba_env.agent import ProxyAgent


@pytest.fixture(scope="session")
def agent() -> ProxyAgent:
    return ProxyAgent()
