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


@pytest.fixture(scope="session")
def tiny_joint_model(tmp_path_factory):
    """A small joint-space model fitted for a few seconds on a toy dataset."""
    from puba_env.dynamics.cli import main
    from puba_env.dynamics.toydata import make_toy_dataset
    root = tmp_path_factory.mktemp("joint")
    data = make_toy_dataset(root / "data", episodes=18, length=80, seed=0)
    assert main(["joint-train", "--data", str(data), "--out", str(root / "m.joint.npz"),
                 "--epochs", "2", "--hidden", "32"]) == 0
    return root / "m.joint.npz"


@pytest.fixture(scope="session")
def toy_flat_model(tmp_path_factory):
    """(root, train settings, checkpoint) of a 2D GRU trained one epoch on a small toy
    dataset in root/data; tests of models that gain inputs train them from it into root."""
    from puba_env.dynamics.toydata import make_toy_dataset
    from puba_env.dynamics.train import TrainConfig, train
    root = tmp_path_factory.mktemp("toy_flat")
    data = make_toy_dataset(root / "data", episodes=12, length=30, seed=0)
    base = dict(data=str(data), epochs=1, epoch_windows=20, window=10, batch=10,
                progress=False, val_max_windows=8, threads=1, hidden=16, action_size=8)
    train(TrainConfig(out=str(root / "flat"), **base))
    return root, base, root / "flat" / "best.pt"


@pytest.fixture()
def write_person(tmp_path):
    """Writes the demo person, ``size`` px square, as tmp/p.png with its keypoints in PUBA's
    own JSON format as tmp/kp.json; returns (photo path, keypoint path, keypoints)."""
    import json

    import cv2

    from puba_render.demo_person import demo_person

    def write(size: int):
        photo, kp = demo_person(size)
        cv2.imwrite(str(tmp_path / "p.png"), cv2.cvtColor(photo, cv2.COLOR_RGB2BGR))
        (tmp_path / "kp.json").write_text(json.dumps({"format": "puba-13",
                                                      "keypoints": kp.tolist()}))
        return tmp_path / "p.png", tmp_path / "kp.json", kp
    return write


@pytest.fixture(scope="module")
def browser():
    """Debian's Chromium driven by Playwright (never its own browser download), one per test
    module: Playwright's sync API holds an event loop while it runs, which `asyncio.run` in
    other modules' tests must not meet."""
    from pathlib import Path

    from puba_render.studio.background import CHROMIUM, CHROMIUM_ARGS
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:  # pragma: no cover - playwright is in the test extra
        pytest.skip("needs playwright (the test extra)")
    if not Path(CHROMIUM).exists():
        pytest.skip(f"needs {CHROMIUM} (apt-get install chromium)")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()
