"""PUBA on Ray: sweeps, data shards, aggregate rollouts and RLlib, on a local cluster.

Marked `ray` and left out of the default run (setup.cfg's addopts): they need the ray
extra and start a cluster of two CPUs. `.ci/run` runs them in a virtual environment of
their own: `python -m pytest -m ray tests/test_ray.py`.
"""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.ray


@pytest.fixture(scope="module")
def ray_local():
    import ray
    ray.init(num_cpus=2, include_dashboard=False)
    yield ray
    ray.shutdown()


def _same_files(a: Path, b: Path) -> list[str]:
    names = sorted(p.name for p in a.iterdir())
    assert names == sorted(p.name for p in b.iterdir())
    for name in names:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    return names


def test_data_on_ray_is_the_local_bytes_and_resumes_like_it(ray_local, tmp_path, capsys):
    from test_mocap import motion_angles, root_position, write_bvh

    from puba_env.datagen import cli
    bvh_dir = tmp_path / "bvh"
    bvh_dir.mkdir()
    angles = {k: np.repeat(v, 3, axis=0) for k, v in motion_angles().items()}
    write_bvh(bvh_dir / "a_raise.bvh", angles=angles, root=np.repeat(root_position(), 3, axis=0))
    (bvh_dir / "b_broken.bvh").write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n")

    def args(out):
        return ["generate", "--frames", "3000", "--frames-per-shard", "1500", "--seed", "7",
                "--out", str(out), "--bvh", str(bvh_dir), "--quiet"]
    on_ray = tmp_path / "ray"
    # The broken file's task fails; the shards running beside it are finished and kept.
    assert cli.main(args(on_ray) + ["--ray"]) == 1
    assert "b_broken.bvh" in capsys.readouterr().err
    kept = sorted(p.name for p in on_ray.glob("shard_*.npz"))
    assert kept == ["shard_00000.npz", "shard_00001.npz", "shard_00002.npz"]
    stamps = {n: (on_ray / n).stat().st_mtime_ns for n in kept}
    (bvh_dir / "b_broken.bvh").write_bytes((bvh_dir / "a_raise.bvh").read_bytes())
    assert cli.main(args(on_ray) + ["--ray"]) == 0  # resumes after the kept shards
    assert {n: (on_ray / n).stat().st_mtime_ns for n in kept} == stamps
    here = tmp_path / "here"
    assert cli.main(args(here)) == 0
    names = _same_files(here, on_ray)
    assert {"shard_00003.npz", "shard_00003.clips.json", "stats.json", "config.json",
            "mocap_report.json"} <= set(names)


def test_aggregate_rollouts_on_ray_are_the_local_ones(ray_local, tmp_path, tiny_model):
    from puba_agents.aggregate import ENVS, collect_round
    policies = {e: Path("pretrained") for e in ENVS}
    kw = dict(episodes=6, seed=3, noise=0.15, rest_share=0.5, release_share=0.5)
    (tmp_path / "here").mkdir()
    (tmp_path / "ray").mkdir()
    here = collect_round(tmp_path / "here", 1, policies, tiny_model, **kw)
    there = collect_round(tmp_path / "ray", 1, policies, tiny_model, ray=ray_local, **kw)
    assert here == there and all(n > 6 * 51 for n in here.values())  # release: 151 frames
    for env_id in ENVS:
        with np.load(tmp_path / "here" / f"policy_{env_id}.npz") as a, \
                np.load(tmp_path / "ray" / f"policy_{env_id}.npz") as b:
            assert sorted(a.files) == sorted(b.files)
            for key in a.files:
                np.testing.assert_array_equal(a[key], b[key], err_msg=f"{env_id} {key}")


SWEEP = """\
name: two
envs: [Puba-Reach-v0]
algos: [ppo]
seeds: 2
timesteps: 3072
report_every: 1024
n_envs: 8
curve_episodes: 8
score_episodes: 10
hyperparams:
  ppo: {n_steps: 64, batch_size: 256, n_epochs: 2}
"""


def test_sweep_runs_to_a_table_and_resumes_after_an_interruption(ray_local, tmp_path):
    """Two trials (two seeds of one cell), interrupted with Ctrl+C after the first report,
    then resumed: every trial finishes, one from the checkpoint it had reached."""
    from puba_agents.sweep import main
    cfg = tmp_path / "sweep.yml"
    cfg.write_text(SWEEP)
    out = tmp_path / "sweeps"
    address = ray_local.get_runtime_context().gcs_address
    proc = subprocess.Popen([sys.executable, "-m", "puba_agents.sweep", str(cfg), "--out",
                             str(out), "--address", address], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.time() + 480
        while not list((out / "two").glob("*/checkpoint_*")):
            assert proc.poll() is None, proc.stdout.read()
            assert time.time() < deadline, "no trial reported in time"
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        log = proc.communicate(timeout=120)[0]
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, log
    assert "unfinished" in log and "--resume" in log
    assert main([str(cfg), "--out", str(out)]) == 2  # a second start is refused
    assert main([str(cfg), "--out", str(out), "--resume"]) == 0
    exp = out / "two"
    table = (exp / "results.md").read_text()
    row = [line for line in table.splitlines() if line.startswith("| Puba-Reach-v0")]
    assert len(row) == 1 and "| 2 / 2 |" in row[0] and row[0].count("±") == 5, table
    import csv
    trials = list(csv.DictReader(open(exp / "trials.csv")))
    assert [t["status"] for t in trials] == ["done", "done"]
    resumed = []
    for t in trials:
        assert int(t["timesteps"]) == 3072
        for key in ("learned_l2_final", "mujoco_l2_final"):
            assert 0 < float(t[key]) < 300
        ckpt = Path(t["checkpoint"])
        assert (ckpt / "policy.pt").exists() and (ckpt / "model.zip").exists()
        resumed += json.loads((ckpt / "progress.json").read_text())["resumed_at"]
    # At least one trial went on from a report (1024 or 2048 steps), not from the start.
    assert any(s in (1024, 2048) for s in resumed), resumed
    # Each cell's learning curve: one point per report, from the trials' reports.
    (png,) = (exp / "curves").glob("*.png")
    import cv2
    assert cv2.imread(str(png)).shape[1] == 1280
    import pandas as pd
    curves = pd.read_csv(exp / "curves.csv")
    for name in (t["trial"] for t in trials):
        assert curves[curves.trial == name]["timesteps"].tolist() == [1024, 2048, 3072]
    for p in exp.glob("*/progress.csv"):
        # Tune's own log of each trial's reports. A report that reached the driver after
        # Tune last saved its state is logged again when the trial reruns it; curves.csv
        # keeps the last of each.
        steps = pd.read_csv(p)["timesteps"].tolist()
        assert sorted(set(steps)) == [1024, 2048, 3072] and steps[-1] == 3072, steps


def test_rllib_ppo_trains_on_both_envs_and_restores(ray_local, tmp_path):
    import gymnasium as gym
    from ray.rllib.algorithms.algorithm import Algorithm
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.tune.registry import register_env

    def creator(env_id):
        def make(env_config):
            import puba_env  # noqa: F401  (in the env runner's process)
            kw = dict(env_config)
            n = kw.pop("num_envs", None)
            return gym.make(env_id, **kw) if n is None else gym.make_vec(
                env_id, num_envs=n, vectorization_mode="vector_entry_point", **kw)
        return make
    for env_id in ("Puba-Reach-v0", "Puba-Track-v0"):
        register_env(f"test-{env_id}", creator(env_id))
        algo = (PPOConfig().environment(f"test-{env_id}")
                .env_runners(num_env_runners=1, num_envs_per_env_runner=4,
                             gym_env_vectorize_mode="vector_entry_point")
                .training(train_batch_size_per_learner=400, minibatch_size=100, num_epochs=1)
                .build_algo())
        for _ in range(2):
            r = algo.train()["env_runners"]
            assert r["num_episodes"] > 0 and np.isfinite(r["episode_return_mean"])
            assert 1 <= r["episode_len_mean"] <= 50
        path = tmp_path / env_id
        algo.save(str(path))
        algo.stop()
        again = Algorithm.from_checkpoint(str(path))
        assert again.iteration == 2
        assert again.train()["training_iteration"] == 3
        again.stop()


def test_nothing_imports_ray_unless_asked():
    """With the extra installed, importing PUBA (its Ray-aware modules too) loads no Ray."""
    code = ("import sys\n"
            "import puba_env, puba_agents, puba_render\n"
            "import puba_agents.sweep, puba_agents.sweep_trial, puba_agents.aggregate\n"
            "import puba_env.datagen.cli, puba_env.datagen.pipeline, puba_env.ray_cluster\n"
            "assert 'ray' not in sys.modules, sorted(m for m in sys.modules if 'ray' in m)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    import importlib.util
    assert importlib.util.find_spec("ray") is not None  # the check means something
