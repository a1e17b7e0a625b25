"""puba-sweep's config, grid and tables, and the Ray flags' checks, without Ray.

The sweep itself runs on a Ray cluster (tests/test_ray.py, marked `ray`); what is decided
before a cluster is joined, or after the trials are back, is tested here in milliseconds.
"""

import sys

import numpy as np
import pytest

from puba_agents.sweep import SweepConfig, load_sweep_config, main
from puba_agents.sweep_report import TrialRecord, markdown_table, summarize, write_report
from puba_agents.sweep_trial import segment_ends

BASE = "envs: [Puba-Reach-v0, Puba-Track-v0]\nalgos: [ppo, sac]\nseeds: 3\ntimesteps: 1000\n"


def _config(tmp_path, text):
    path = tmp_path / "s.yml"
    path.write_text(text)
    return load_sweep_config(path)


def test_the_grid_is_seeds_by_algorithms_by_hyperparameters_by_envs(tmp_path):
    c = _config(tmp_path, BASE + "hyperparams:\n  ppo: {learning_rate: [1.0e-4, 3.0e-4], "
                "n_epochs: 2}\n  sac: {learning_starts: 100}\n")
    assert c.name == "s" and c.seeds == [0, 1, 2] and c.report_every == 100
    trials = c.trials()
    assert len(trials) == 2 * (2 + 1) * 3
    cells = {t["cell"] for t in trials}
    assert len(cells) == 6
    assert "Puba-Track-v0 ppo learned learning_rate=0.0003, n_epochs=2" in cells
    names = [t["name"] for t in trials]
    assert len(set(names)) == len(names)
    t = trials[0]
    assert (t["torch_threads"], t["env_threads"], t["n_envs"]) == (1, 1, 16)


@pytest.mark.parametrize("extra, message", [
    ("algos: [ppo, a2c]\n", "algos: unknown"),
    ("envs: [Puba-Reach-v9]\n", "envs: unknown"),
    ("dynamics: [mujoco, mujoco]\n", "twice"),
    ("seeds: [0, 0]\n", "distinct"),
    ("timesteps: 0\n", "timesteps"),
    ("hyperparams: {ppo: {lr: 0.1}}\n", "hyperparams.ppo: unknown keys"),
    ("hyperparams: {td3: {ent_coef: 0.1}}\n", "hyperparams.td3: unknown keys"),
    ("hyperparams: {ppo: {n_epochs: []}}\n", "empty list"),
    ("resources: {gpus: 1}\n", "resources"),
    ("resources: {cpus_per_trial: 0}\n", "cpus_per_trial"),
    ("asha: {grace_period: 0}\n", "grace_period"),
    ("model_path: nowhere.pt\n", "not a file"),
    ("colour: blue\n", "unknown keys"),
    ("name: a/b\n", "plain folder name"),
])
def test_bad_configs_are_refused_with_the_reason(tmp_path, extra, message):
    text = BASE
    key = extra.split(":")[0]
    text = "\n".join(line for line in text.splitlines() if not line.startswith(key + ":"))
    with pytest.raises(ValueError, match=message):
        _config(tmp_path, text + "\n" + extra)


def test_report_boundaries_are_whole_updates():
    assert segment_ends(3072, 1024, 512) == [1024, 2048, 3072]
    assert segment_ends(3000, 1000, 512) == [1024, 2048, 3072]  # rounded up to rollouts
    assert segment_ends(100, 1000, 16) == [112]
    assert segment_ends(1000, 300, 1) == [300, 600, 900, 1000]


def _record(seed, status="done", **scores):
    return TrialRecord(cell="Puba-Reach-v0 ppo learned defaults", name=f"t{seed}",
                       env_id="Puba-Reach-v0", algo="ppo", dynamics="learned",
                       hyperparams={}, seed=seed, status=status, timesteps=2048,
                       scores=scores,
                       curve={"timesteps": np.array([1024.0, 2048.0]),
                              "eval_error_px": np.array([40.0 + seed, 30.0 + seed]),
                              "train_return": np.array([5.0, 6.0])})


def test_tables_give_mean_and_sample_std_over_the_finished_seeds(tmp_path):
    trials = [_record(0, learned_l2_final=10.0, mujoco_success=0.5),
              _record(1, learned_l2_final=14.0, mujoco_success=0.7),
              _record(2, status="stopped early"), _record(3, status="unfinished")]
    (row,) = summarize(trials)
    assert (row["seeds"], row["done"], row["stopped_early"], row["unfinished"]) == (4, 2, 1, 1)
    assert row["learned_l2_final_mean"] == 12.0
    assert row["learned_l2_final_std"] == pytest.approx(np.std([10.0, 14.0], ddof=1))
    md = markdown_table([row])
    assert "12.00 ± 2.83" in md and "60.0 ± 14.1 %" in md
    assert "2 / 4 (1 stopped early, 1 unfinished)" in md
    assert np.isnan(row["mujoco_l2_final_mean"]) and "| — |" in md
    paths = write_report(trials, tmp_path)
    assert paths["results_md"].read_text() == md
    assert len(paths["trials_csv"].read_text().splitlines()) == 5
    import csv
    curve = list(csv.DictReader(open(paths["curves_csv"])))
    assert [(r["trial"], r["timesteps"], float(r["eval_error_px"])) for r in curve[:3]] == \
        [("t0", "1024", 40.0), ("t0", "2048", 30.0), ("t1", "1024", 41.0)]
    assert len(curve) == 8
    import cv2
    png = cv2.imread(str(paths["curve:Puba-Reach-v0 ppo learned defaults"]))
    assert png.shape == (434, 1280, 3)
    assert not list(tmp_path.rglob("*.tmp*"))


def test_commands_say_how_to_install_ray_when_it_is_missing(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` fails as if not installed
    from puba_env.datagen import cli
    assert cli.main(["generate", "--frames", "100", "--out", str(tmp_path / "d"), "--ray",
                     "--quiet"]) == 2
    assert 'pip install -e ".[ray]"' in capsys.readouterr().err
    assert not (tmp_path / "d").exists()
    cfg = tmp_path / "s.yml"
    cfg.write_text(BASE)
    assert main([str(cfg), "--out", str(tmp_path / "sweeps")]) == 2
    assert 'pip install -e ".[ray]"' in capsys.readouterr().err
    from puba_agents.aggregate import main as aggregate
    assert aggregate(["--data", "d", "--out", str(tmp_path / "agg"), "--model-path", "m",
                      "--reach", "pretrained", "--track", "pretrained", "--ray"]) == 2
    assert 'pip install -e ".[ray]"' in capsys.readouterr().err
    assert not (tmp_path / "agg").exists()


def test_an_address_without_ray_is_refused(tmp_path, capsys):
    from puba_agents.aggregate import main as aggregate
    from puba_env.datagen import cli
    assert cli.main(["generate", "--frames", "100", "--out", str(tmp_path / "d"),
                     "--address", "auto"]) == 2
    assert "add --ray" in capsys.readouterr().err
    assert aggregate(["--data", "d", "--out", "o", "--model-path", "m", "--reach", "r",
                      "--track", "t", "--address", "auto"]) == 2
    assert "add --ray" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


def test_a_sweep_is_not_started_twice_nor_resumed_when_absent(tmp_path, capsys):
    cfg = tmp_path / "s.yml"
    cfg.write_text(BASE)
    assert main([str(cfg), "--out", str(tmp_path), "--resume"]) == 2
    assert "no sweep to resume" in capsys.readouterr().err
    c = SweepConfig(name="s", envs=["Puba-Reach-v0"], algos=["ppo"], seeds=[0])
    assert c.dynamics == ["learned"] and c.report_every == 10_000
