"""Damaged files and impossible sizes are refused up front, naming the file, and a failed
run leaves nothing behind that it does not report."""

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import puba_env  # noqa: F401  (registers the envs)
from puba_env.dynamics.integrity import CheckpointError
from puba_env.dynamics.joint_inference import default_path, read_file, write_file


def _damaged(tmp_path: Path) -> dict[str, Path]:
    """The shipped joint-space model with one byte flipped, cut in half, and empty."""
    data = default_path().read_bytes()
    flipped = bytearray(data)
    flipped[len(data) // 2] ^= 0xFF
    files = {"flipped": bytes(flipped), "truncated": data[:len(data) // 2], "empty": b""}
    for name, content in files.items():
        (tmp_path / f"{name}.joint.npz").write_bytes(content)
    return {name: tmp_path / f"{name}.joint.npz" for name in files}


def test_the_shipped_joint_model_carries_a_checksum(tmp_path):
    assert default_path().read_bytes()[-76:].startswith(b"puba-sha256:")
    arrays, info = read_file(default_path())
    again = write_file(tmp_path / "again.joint.npz", arrays, info)
    assert again.read_bytes()[-76:].startswith(b"puba-sha256:")
    np.testing.assert_array_equal(read_file(again)[0]["w0"], arrays["w0"])


def test_damaged_joint_models_are_refused_by_name_in_gym_make(tmp_path):
    for name, path in _damaged(tmp_path).items():
        with pytest.raises(CheckpointError, match=f"{name}.joint.npz") as exc:
            gym.make("Puba-Reach-v0", dynamics="joint", model_path=str(path))
        assert ("corrupt" in str(exc.value)) or ("empty" in str(exc.value)), name


@pytest.fixture(scope="module")
def toy_data(tmp_path_factory):
    from puba_env.dynamics.toydata import make_toy_dataset
    return make_toy_dataset(tmp_path_factory.mktemp("toy") / "data", episodes=12, length=30,
                            seed=0)


@pytest.mark.parametrize("command", ["eval", "eval-joint", "joint-train"])
def test_damaged_joint_models_are_refused_by_name_on_the_command_line(tmp_path, capsys,
                                                                    toy_data, command):
    from puba_env.dynamics.cli import main
    for name, path in _damaged(tmp_path).items():
        argv = {"eval": ["eval", "--data", str(toy_data), "--model-path", str(path)],
                "eval-joint": ["eval", "--data", str(toy_data),
                               "--joint-model", str(path)],
                "joint-train": ["joint-train", "--data", str(toy_data), "--out",
                                str(tmp_path / "out.joint.npz"), "--init", str(path),
                                "--rollout", "2"]}[command]
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert f"{name}.joint.npz" in err and "Traceback" not in err, err
        assert not (tmp_path / "out.joint.npz").exists()


def test_generate_refuses_impossible_sizes_before_planning(tmp_path, capsys):
    from puba_env.datagen import cli
    out = tmp_path / "huge"
    assert cli.main(["generate", "--frames", "1000000000000", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "at most 100,000,000" in err and "puba-data link" in err
    assert cli.main(["generate", "--frames", "1000", "--frames-per-shard", "100000000",
                     "--out", str(out)]) == 2
    assert "frames_per_shard must be at most" in capsys.readouterr().err
    assert not out.exists()


def test_generate_refuses_a_run_its_disk_cannot_hold(tmp_path, capsys, monkeypatch):
    import shutil
    from collections import namedtuple

    from puba_env.datagen import cli, sizes
    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(sizes.shutil, "disk_usage", lambda p: usage(10**9, 10**9 - 10**6,
                                                                    10**6))
    out = tmp_path / "a" / "b"
    assert cli.main(["generate", "--frames", "50000", "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "need about 30.5 MB" in err and "1.0 MB free" in err and str(tmp_path) in err
    assert "left nothing behind" in err and not (tmp_path / "a").exists()
    monkeypatch.setattr(sizes.shutil, "disk_usage", shutil.disk_usage)
    assert sizes.estimate_bytes(50000) == int(50000 * 1.1 * 555)


def test_a_run_that_fails_before_its_first_shard_leaves_nothing(tmp_path, capsys,
                                                               monkeypatch):
    from puba_env.datagen import cli, pipeline
    # The torque-noise calibration (seconds) plays no part in how a run fails.
    monkeypatch.setattr(pipeline, "calibrate_torque_sigma", lambda *a: np.ones(14))
    bvh = tmp_path / "clips"
    bvh.mkdir()
    (bvh / "broken.bvh").write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n")
    out = tmp_path / "ds"
    assert cli.main(["generate", "--frames", "0", "--bvh", str(bvh), "--out", str(out),
                     "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "broken.bvh" in err and "left nothing behind" in err and "kept" not in err
    assert not out.exists()
    # Into a folder that was there: its own files stay, the run's go.
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert cli.main(["generate", "--frames", "0", "--bvh", str(bvh), "--out", str(out),
                     "--quiet"]) == 1
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_a_failed_dynamics_train_init_leaves_no_run_folder(tmp_path, toy_data, capsys):
    from puba_env.dynamics.cli import main
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"")
    out = tmp_path / "run"
    assert main(["train", "--data", str(toy_data), "--out", str(out), "--init", str(bad),
                 "--epochs", "1", "--hidden", "16", "--window", "10"]) == 2
    err = capsys.readouterr().err
    assert "bad.pt" in err and "empty" in err and "Traceback" not in err
    assert not out.exists()
    # A folder that was there before stays, whatever the run did.
    out.mkdir()
    assert main(["train", "--data", str(toy_data), "--out", str(out), "--init", str(bad),
                 "--epochs", "1", "--window", "10"]) == 2
    assert out.is_dir()


def test_bvh_files_with_a_duplicate_joint_name_are_refused_naming_it(tmp_path, capsys,
                                                                     monkeypatch):
    from test_mocap import write_bvh

    from puba_env.datagen import cli, pipeline
    monkeypatch.setattr(pipeline, "calibrate_torque_sigma", lambda *a: np.ones(14))
    from puba_env.mocap import MocapError, load_bvh
    clips = tmp_path / "clips"
    clips.mkdir()
    # Both legs' upper joints named alike: the right hip's joint would be the left one's.
    path = write_bvh(clips / "twice.bvh", names={"RightUpLeg": "LeftUpLeg"})
    with pytest.raises(MocapError, match=r"twice\.bvh: line \d+: duplicate joint name "
                                         r"'LeftUpLeg' \(first on line \d+\)"):
        load_bvh(path)
    out = tmp_path / "ds"
    assert cli.main(["generate", "--frames", "0", "--bvh", str(clips), "--out", str(out),
                     "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "duplicate joint name 'LeftUpLeg'" in err and "r_hip" not in err
    assert not out.exists()
