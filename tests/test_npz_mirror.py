"""Torch-free mirrors of the weights files: the same payload, used only while current."""

import subprocess
import sys

import numpy as np
import pytest
import torch

from puba_env.dynamics.checkpoint import load_checkpoint
from puba_env.dynamics.inference import DynamicsModel, default_weights_path
from puba_env.dynamics.integrity import CheckpointError
from puba_env.npz_mirror import mirror_path, read_fresh, read_mirror, write_mirror
from puba_agents.shipped import METHODS, file_names, pretrained_dir

SHIPPED = [default_weights_path()] + [pretrained_dir(m) / file_names(e)[0] for m in METHODS
                                      for e in ("Puba-Reach-v0", "Puba-Track-v0")]


def saved(tmp_path, payload):
    path = tmp_path / "w.pt"
    torch.save(payload, path)
    return path


def test_round_trip_keeps_every_value_and_array(tmp_path):
    payload = {"format": "x", "n": 3, "f": float("inf"), "none": None, "flag": True,
               "names": ("a", "b"), "nested": {"w": torch.arange(6.0).reshape(2, 3),
                                               "i": torch.tensor([1, 2], dtype=torch.int64)},
               "scalar": torch.tensor(2.5)}
    path = saved(tmp_path, payload)
    assert write_mirror(path) == mirror_path(path) == tmp_path / "w.npz"
    got = read_fresh(path)
    assert got["n"] == 3 and got["f"] == float("inf") and got["none"] is None
    assert got["flag"] is True and got["names"] == ["a", "b"]
    np.testing.assert_array_equal(got["nested"]["w"], np.arange(6.0).reshape(2, 3))
    assert got["nested"]["w"].dtype == np.float32 and got["nested"]["i"].dtype == np.int64
    assert got["scalar"].shape == () and float(got["scalar"]) == 2.5


def test_a_stale_or_damaged_mirror_is_never_used(tmp_path):
    path = saved(tmp_path, {"w": torch.ones(4)})
    write_mirror(path)
    assert read_fresh(path) is not None
    torch.save({"w": torch.zeros(4)}, path)  # the file replaced after its mirror was written
    assert read_fresh(path) is None
    write_mirror(path)
    np.testing.assert_array_equal(read_fresh(path)["w"], np.zeros(4))
    data = bytearray(mirror_path(path).read_bytes())
    data[len(data) // 3] ^= 0xFF
    mirror_path(path).write_bytes(bytes(data))
    assert read_fresh(path) is None
    with pytest.raises(CheckpointError, match="checksum"):
        read_mirror(mirror_path(path))
    assert read_fresh(tmp_path / "missing.pt") is None


def test_only_plain_data_is_mirrored(tmp_path):
    for bad in ({1: torch.ones(2)}, {"x": object()}):
        path = saved(tmp_path, {"ok": 1})
        with pytest.raises(TypeError):
            write_mirror(path, bad)
    assert not (tmp_path / "w.npz").exists()


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_shipped_mirrors_are_current(path):
    assert read_fresh(path) is not None, (
        f"{mirror_path(path)} does not mirror {path}: rewrite it with "
        f"`python -c \"from puba_env.npz_mirror import write_mirror; write_mirror('{path}')\"`")


def test_dynamics_from_its_mirror_equals_the_checkpoint(tmp_path, agent):
    src = tmp_path / "m.pt"
    src.write_bytes(default_weights_path().read_bytes())
    rng = np.random.default_rng(0)
    x0 = agent.keypoints(agent.lower + (agent.upper - agent.lower)
                         * rng.uniform(0.3, 0.7, (3, agent.num_dofs)))
    dx0 = rng.normal(0, 0.5, x0.shape)
    torque = rng.normal(0, 20, (3, 40, agent.num_dofs))
    want = DynamicsModel(load_checkpoint(src)).rollout(x0, dx0, torque)[0]
    out = subprocess.run([sys.executable, "-m", "puba_env.dynamics.cli", "export", "--model-path",
                          str(src), "--out", str(tmp_path / "e.pt")],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "mirror" in out.stdout and read_fresh(tmp_path / "e.pt") is not None
    for name in ("e.pt", "e.npz"):  # the checkpoint read through its mirror, or the mirror
        model = DynamicsModel.load(tmp_path / name)
        assert model.path == tmp_path / name
        np.testing.assert_array_equal(model.rollout(x0, dx0, torque)[0], want)
    np.testing.assert_allclose(DynamicsModel.load(tmp_path / "e.npz", backend="torch")
                               .rollout(x0, dx0, torque)[0], want, atol=1e-3)
    refused = subprocess.run([sys.executable, "-m", "puba_env.dynamics.cli", "export",
                              "--model-path", str(src), "--out", str(tmp_path / "x.npz")],
                             capture_output=True, text=True)
    assert refused.returncode == 2 and "beside it" in refused.stderr


def test_envs_and_shipped_policies_run_without_torch():
    code = ("import sys, gymnasium as gym, puba_env; from puba_agents import pretrained\n"
            "for e in ('Puba-Reach-v0', 'Puba-Track-v0'):\n"
            "  for world, method in (('learned', 'ppo'), ('joint', 'distilled')):\n"
            "    env = gym.make(e, dynamics=world); obs, _ = env.reset(seed=0)\n"
            "    pol = pretrained(e, method=method)\n"
            "    for _ in range(5): obs, *_ = env.step(pol.predict(obs)[0])\n"
            "assert 'torch' not in sys.modules, 'torch was imported'\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
