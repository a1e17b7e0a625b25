import json

import numpy as np
import pytest

from puba_env.dataset import SOURCES, SPLITS, DatasetError, load_dataset
from puba_env.datagen import cli
from puba_env.datagen.motions import FAMILIES, MotionLibrary
from puba_env.datagen.pipeline import (MIXES, Episode, GenerateConfig, ShardBuilder, generate)
from puba_env.inverse_dynamics import inverse_dynamics
from puba_env.simulation import Simulator

SMALL = dict(frames=3000, frames_per_shard=1500, seed=7)


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds")
    generate(out, GenerateConfig(**SMALL), progress=False, log=lambda s: None)
    return out


@pytest.mark.parametrize("family", FAMILIES)
def test_motion_families_are_human_and_in_range(agent, family):
    lib = MotionLibrary(agent)
    rng = np.random.default_rng(1)
    for _ in range(3):
        clip = lib.sample(rng, family)
        q = clip.qpos
        assert q.shape[1] == agent.num_dofs and q.shape[0] >= 60
        assert np.all(q >= agent.lower) and np.all(q <= agent.upper)
        assert not lib.passes_through_torso(q)
        speed = np.abs(np.diff(q, axis=0)).max() * 50
        assert speed < 12.0  # rad/s: brisk human motion, no jumps
        idyn = inverse_dynamics(agent, q)
        assert idyn.saturated.mean() < 0.02


def test_torso_penetration_is_detected(agent):
    lib = MotionLibrary(agent)
    q = agent.rest_qpos()
    # Right arm swung across the body into the torso.
    q[agent.dof_index("r_shoulder_abd")] = np.radians(-40)
    q[agent.dof_index("r_shoulder_flex")] = np.radians(10)
    q[agent.dof_index("r_elbow")] = np.radians(100)
    q[agent.dof_index("r_shoulder_rot")] = np.radians(70)
    assert lib.passes_through_torso(q[None])
    assert not lib.passes_through_torso(agent.rest_qpos()[None])


def test_stored_transitions_replay_in_mujoco(agent, small_dataset):
    ds = load_dataset(small_dataset)
    act = ds["action"]
    idx = np.nonzero(np.all(np.isfinite(act), axis=1))[0]
    assert np.all(ds["episode"][idx] == ds["episode"][idx + 1])
    nq, _ = Simulator(agent).step(ds["qpos"][idx], ds["qvel"][idx], act[idx])
    err = np.abs(agent.keypoints(nq) - ds["keypoints"][idx + 1]).max()
    assert err < 0.01
    np.testing.assert_allclose(ds["keypoints"][idx + 1] - ds["keypoints"][idx], ds["dx"][idx + 1],
                               atol=1e-3)
    # One NaN action per episode: its last frame.
    assert np.sum(~np.all(np.isfinite(act), axis=1)) == ds.episodes().size


def test_sources_splits_and_stats(small_dataset):
    ds = load_dataset(small_dataset)
    for s in SOURCES:
        present = np.sum(ds["source"] == SOURCES.index(s)) > 0
        # "policy" frames come only from policy rollouts (puba-aggregate).
        assert present == (s in MIXES["coverage"]), s
    for e in ds.episodes():
        assert np.unique(ds["split"][ds["episode"] == e]).size == 1
    st = ds.stats
    assert len(st["torque_std"]) == 14 and np.all(np.array(st["torque_std"]) > 0)
    assert np.array(st["keypoint_min"]).shape == (13, 2)
    kp = ds["keypoints"][ds["split"] == SPLITS.index("train")]
    assert np.all(kp >= np.array(st["keypoint_min"]) - 1e-3)
    dxn = ds["dx"] / np.array(st["dx_scale"])
    assert np.abs(dxn[ds["split"] == 0]).max() <= 1.0
    assert st["counts"]["frames"] == len(ds)
    # Most frames are augmented, as in the paper.
    frac = np.mean(ds["source"] == SOURCES.index("mocap"))
    assert 0.15 < frac < 0.4


def test_noise_augmentation_has_half_the_torque_std(agent):
    cfg = GenerateConfig(frames=100)
    sigma = np.linspace(1, 14, 14)
    b = ShardBuilder(agent, Simulator(agent), cfg, sigma, np.random.default_rng(0))
    q = np.tile(agent.rest_qpos(), (200, 1))
    act = np.zeros((200, 14))
    act[-1] = np.nan
    ep = Episode(q, np.zeros_like(q), act, "mocap", 0, 0)
    noisy = b.noise_windows([ep], 40)
    a = np.concatenate([e.action[:-1] for e in noisy])
    assert all(e.source == SOURCES.index("noise") for e in noisy)
    np.testing.assert_allclose(a.std(axis=0), 0.5 * sigma, rtol=0.1)
    passive = b.passive_windows([ep], 20)
    pa = np.concatenate([e.action[:-1] for e in passive])
    assert np.abs(pa).max() < 0.05 * sigma.max() * 6


def test_torque_calibration_is_worked_out_once_per_body_and_seed(agent, monkeypatch):
    from puba_env.datagen import pipeline
    monkeypatch.setattr(pipeline, "_sigma_cache", {})
    lib = MotionLibrary(agent)
    first = pipeline.calibrate_torque_sigma(agent, lib, seed=11, clips=4)
    first[:] = -1.0  # the caller's copy: the kept answer stays as it was
    again = pipeline.calibrate_torque_sigma(agent, lib, seed=11, clips=4)
    assert len(pipeline._sigma_cache) == 1 and np.all(again > 0)
    monkeypatch.setattr(pipeline, "_sigma_cache", {})
    np.testing.assert_array_equal(pipeline.calibrate_torque_sigma(agent, lib, 11, clips=4),
                                  again)  # worked out afresh: the same
    other = pipeline.calibrate_torque_sigma(agent, lib, seed=12, clips=4)
    assert len(pipeline._sigma_cache) == 2 and not np.array_equal(other, again)


def test_generation_is_deterministic_and_resumes(tmp_path, small_dataset):
    out = tmp_path / "again"
    generate(out, GenerateConfig(**SMALL), progress=False, log=lambda s: None)
    a, b = load_dataset(small_dataset), load_dataset(out)
    for k in a.arrays:
        np.testing.assert_array_equal(a[k], b[k])
    shards = sorted(out.glob("shard_*.npz"))
    assert len(shards) == 2
    keep_mtime = shards[0].stat().st_mtime_ns
    shards[1].unlink()
    generate(out, GenerateConfig(**SMALL), progress=False, log=lambda s: None)
    assert shards[0].stat().st_mtime_ns == keep_mtime  # not redone
    c = load_dataset(out)
    for k in a.arrays:
        np.testing.assert_array_equal(a[k], c[k])
    with pytest.raises(DatasetError, match="other settings"):
        generate(out, GenerateConfig(frames=3000, frames_per_shard=1500, seed=8),
                 progress=False, log=lambda s: None)


def test_bad_mocap_keeps_shards_and_fails(tmp_path):
    def loader(spec):
        raise ValueError(f"{spec.split(':', 1)[1]}: line 3: expected ROOT")
    out = tmp_path / "m"
    cfg = GenerateConfig(frames=1500, frames_per_shard=1500, bvh_files=["/x/broken.bvh"])
    with pytest.raises(ValueError, match="broken.bvh"):
        generate(out, cfg, load_mocap=loader, progress=False, log=lambda s: None)
    assert (out / "shard_00000.npz").is_file()
    assert not (out / "stats.json").exists()
    assert not list(out.glob("*.tmp"))


def test_cli_inspect_and_errors(small_dataset, tmp_path, capsys):
    sheet = tmp_path / "sheet.png"
    assert cli.main(["inspect", "--data", str(small_dataset), "--sheet", str(sheet)]) == 0
    out = capsys.readouterr().out
    assert "| mocap |" in out and "contact sheet" in out
    assert sheet.stat().st_size > 1000
    assert cli.main(["inspect", "--data", str(tmp_path / "missing")]) == 1
    assert cli.main(["generate", "--frames", "10", "--out", str(tmp_path / "o"),
                     "--bvh", str(tmp_path / "nodir")]) == 2
    stats = json.loads((small_dataset / "stats.json").read_text())
    assert stats["families"][:len(FAMILIES)] == list(FAMILIES)


def test_cli_with_bvh_files_resumes_after_a_bad_file(tmp_path, capsys):
    from test_mocap import motion_angles, root_position, write_bvh
    bvh_dir = tmp_path / "bvh"
    bvh_dir.mkdir()
    # Three seconds: the one-second test rig motion, slowed down.
    angles = {k: np.repeat(v, 3, axis=0) for k, v in motion_angles().items()}
    root = np.repeat(root_position(), 3, axis=0)
    write_bvh(bvh_dir / "a_raise.bvh", angles=angles, root=root)
    (bvh_dir / "b_broken.bvh").write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n")
    out = tmp_path / "ds"
    args = ["generate", "--frames", "1500", "--frames-per-shard", "1500", "--out", str(out),
            "--bvh", str(bvh_dir), "--quiet"]
    assert cli.main(args) == 1
    err = capsys.readouterr().err
    assert "b_broken.bvh" in err
    kept = sorted(p.name for p in out.glob("shard_*.npz"))
    assert kept == ["shard_00000.npz", "shard_00001.npz"]  # procedural + a_raise
    (bvh_dir / "b_broken.bvh").write_bytes((bvh_dir / "a_raise.bvh").read_bytes())
    assert cli.main(args) == 0
    ds = load_dataset(out)
    bvh_code = ds.stats["families"].index("bvh")
    real = (ds["family"] == bvh_code) & (ds["source"] == SOURCES.index("mocap"))
    assert real.sum() > 200  # two 3 s clips at 50 FPS, minus the inverse-dynamics edges
    # The retargeted left arm rises as written: the wrist ends far above where it started.
    ep = ds["episode"][real][0]
    wrist = ds["keypoints"][ds["episode"] == ep][:, 9]
    assert wrist[0, 1] - wrist[-1, 1] > 60


def test_h36m_file_round_trip(tmp_path, agent):
    """A motion of the agent itself, written as Human3.6M-17 positions, comes back."""
    from puba_env.skeleton import H36M17_INDEX
    lib = MotionLibrary(agent)
    clip = lib.sample(np.random.default_rng(3), "wave")
    lm = agent.landmarks(clip.qpos)  # (T, 13, 3)
    h17 = np.zeros((len(lm), 17, 3))
    h17[:, list(H36M17_INDEX)] = lm
    for knee, foot, hip in ((2, 3, 1), (5, 6, 4)):  # legs straight down from the hips
        h17[:, knee] = h17[:, hip] - [0, 0, 0.45]
        h17[:, foot] = h17[:, hip] - [0, 0, 0.9]
    path = tmp_path / "data_3d_h36m.npz"
    np.savez(path, positions_3d={"S9": {"Greeting 1": h17.astype(np.float32),
                                        "Walking 1": h17.astype(np.float32)}})
    out = tmp_path / "ds"
    assert cli.main(["generate", "--frames", "1500", "--frames-per-shard", "1500",
                     "--out", str(out), "--h36m", str(path), "--quiet"]) == 0
    ds = load_dataset(out)
    real = (ds["family"] == ds.stats["families"].index("h36m")) & (ds["source"] == 0)
    # Only the Greeting clip (Walking is not one of the five classes), nearly all its frames.
    assert len(clip.qpos) - 10 <= real.sum() <= len(clip.qpos)
    got = ds["keypoints"][real]
    want = agent.keypoints(clip.qpos)[1:1 + len(got)]
    assert np.abs(got - want).mean() < 1.0  # px


def test_cli_link_joins_datasets_normalised_as_the_first(tmp_path, capsys):
    from puba_env.dynamics.toydata import make_toy_dataset
    a = make_toy_dataset(tmp_path / "a", episodes=6, length=20, seed=0)
    b = make_toy_dataset(tmp_path / "b", episodes=4, length=30, seed=1)
    out = tmp_path / "ab"
    for _ in range(2):  # a rerun replaces the links
        assert cli.main(["link", "--data", str(a), str(b), "--out", str(out)]) == 0
    assert f"{out.resolve()}" in capsys.readouterr().out
    joined, first, second = load_dataset(out), load_dataset(a), load_dataset(b)
    n = len(first.arrays["episode"]) + len(second.arrays["episode"])
    assert len(joined.arrays["episode"]) == n == joined.stats["counts"]["frames"]
    np.testing.assert_array_equal(joined.arrays["keypoints"], np.concatenate(
        [first.arrays["keypoints"], second.arrays["keypoints"]]))
    assert {k: v for k, v in joined.stats.items() if k not in ("counts", "linked_from")} == \
        {k: v for k, v in first.stats.items() if k != "counts"}
    assert cli.main(["link", "--data", str(a), str(tmp_path / "none"), "--out", str(tmp_path / "x")]) == 2
    assert cli.main(["link", "--data", str(a), "--out", str(a)]) == 2
    assert "is one of the datasets" in capsys.readouterr().err
