import pytest

from puba_env.agent import ProxyAgent


@pytest.fixture(scope="session")
def agent() -> ProxyAgent:
    return ProxyAgent()


@pytest.fixture(scope="session")
def tiny_model(tmp_path_factory):
    """A small GRU dynamics checkpoint trained for seconds on a toy dataset.

    Env tests need some learned model; the shipped one is tested on its own.
    """
    from puba_env.dynamics.toydata import make_toy_dataset
    from puba_env.dynamics.train import TrainConfig, train

    root = tmp_path_factory.mktemp("tiny_model")
    data = make_toy_dataset(root / "data", episodes=18, length=80, seed=0)
    train(TrainConfig(data=str(data), out=str(root / "run"), hidden=16, epochs=1,
                      epoch_windows=64, window=10, batch=32, progress=False,
                      val_max_windows=32, threads=1), log=lambda *a, **k: None)
    return root / "run" / "best.pt"
