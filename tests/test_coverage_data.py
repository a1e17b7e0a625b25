"""The coverage mix: whole range of motion and of torques, pushes, and the paper's mix kept."""

import numpy as np
import pytest

from puba_env.dataset import SOURCES, load_dataset
from puba_env.datagen import cli
from puba_env.datagen.motions import PAPER_FAMILIES, MotionLibrary, speed_up
from puba_env.datagen.pipeline import (DATA_FAMILIES, MIXES, PUSH_JOINTS, GenerateConfig,
                                       ShardBuilder, generate)
from puba_env.simulation import Simulator


@pytest.fixture(scope="module")
def builder(agent):
    sigma = np.linspace(1, 14, 14)
    return ShardBuilder(agent, Simulator(agent), GenerateConfig(frames=100), sigma,
                        np.random.default_rng(0))


def test_paper_mix_has_only_the_papers_sources_and_families(tmp_path):
    generate(tmp_path, GenerateConfig(frames=1500, frames_per_shard=1500, seed=3, mix="paper"),
             progress=False, log=lambda s: None)
    ds = load_dataset(tmp_path)
    present = {SOURCES[s] for s in np.unique(ds["source"])}
    assert present == set(MIXES["paper"])
    fams = {DATA_FAMILIES[f] for f in np.unique(ds["family"])}
    assert fams <= set(PAPER_FAMILIES)


def test_unknown_mix_is_refused():
    with pytest.raises(ValueError, match="mix must be one of"):
        GenerateConfig(frames=10, mix="everything")


def test_new_families_reach_what_people_do(agent):
    lib = MotionLibrary(agent)
    rng = np.random.default_rng(2)
    flex = [agent.dof_index(n) for n in ("l_shoulder_flex", "r_shoulder_flex")]
    rot = [agent.dof_index(n) for n in ("l_shoulder_rot", "r_shoulder_rot")]
    over = [lib.sample(rng, "overhead").qpos for _ in range(4)]
    assert max(np.degrees(q[:, flex]).max() for q in over) > 107
    rotq = [lib.sample(rng, "rotate").qpos for _ in range(4)]
    span = np.degrees(np.ptp(np.concatenate(rotq)[:, rot], axis=0))
    assert np.all(span > 0.8 * np.degrees(agent.upper[rot] - agent.lower[rot]))
    face = lib.sample(rng, "face").qpos
    lm = agent.landmarks(face)
    from puba_env.skeleton import KEYPOINT_INDEX as K
    d = np.minimum(np.linalg.norm(lm[:, K["r_wrist"]] - lm[:, K["nose"]], axis=-1),
                   np.linalg.norm(lm[:, K["l_wrist"]] - lm[:, K["nose"]], axis=-1))
    assert d.min() < 0.15  # metres: a hand comes to the face


def test_fast_clips_are_faster_but_capped(agent):
    lib = MotionLibrary(agent)
    q = lib.sample(np.random.default_rng(0), "reach").qpos
    fast = speed_up(q, 2.0)
    assert abs(len(fast) - (len(q) - 1) / 2 - 1) <= 1
    v, vf = (np.abs(np.diff(x, axis=0)).max() * 50 for x in (q, fast))
    assert 1.7 * v < vf < 2.3 * v
    rng = np.random.default_rng(5)
    for _ in range(5):
        clip = lib.sample(rng, "gesture", fast_prob=1.0)
        assert np.abs(np.diff(clip.qpos, axis=0)).max() * 50 < 7.5


def test_ou_torques_visit_every_scale(builder, agent):
    base = np.zeros((400, 60, 14))
    a = builder.ou_torques(base) / agent.torque_limit
    per_window = a.std(axis=(1, 2))
    assert per_window.min() < 0.06 and per_window.max() > 0.5
    # Smooth: neighbouring steps are strongly correlated.
    c = np.corrcoef(a[:, 1:].ravel(), a[:, :-1].ravel())[0, 1]
    assert c > 0.7


def test_bangbang_torques_hold_levels(builder, agent):
    a = builder.bangbang_torques(np.zeros((50, 60, 14))) / agent.torque_limit
    changes = np.mean(np.abs(np.diff(a, axis=1)) > 1e-9)
    assert changes < 0.2  # held for several steps at a time
    assert np.abs(a).max() > 0.95


def test_white_torques_change_every_step_at_every_scale(builder, agent):
    a = builder.white_torques(np.zeros((400, 60, 14))) / agent.torque_limit
    step = np.abs(np.diff(a, axis=1)).mean(axis=(1, 2))
    assert step.min() < 0.1 and step.max() > 0.8  # 5 % to 100 % of the limit
    flips = np.mean(np.sign(a[:, 1:]) != np.sign(a[:, :-1]))
    assert flips > 0.35  # PPO-like: the sign is redrawn often, unlike ou / bangbang
    # Around the mean it is given.
    mean = np.full((400, 60, 14), 0.5) * agent.torque_limit
    moved = builder.white_torques(mean) / agent.torque_limit
    assert abs(np.median(moved) - 0.5) < 0.1


def test_white_mix_spreads_its_starts(tmp_path, agent):
    generate(tmp_path, GenerateConfig(frames=3000, frames_per_shard=3000, seed=8, mix="white"),
             progress=False, log=lambda s: None)
    ds = load_dataset(tmp_path)
    assert {SOURCES[s] for s in np.unique(ds["source"])} == set(MIXES["white"])
    white = ds["source"] == SOURCES.index("white")
    assert white.mean() > 0.5
    # Half its windows start from states spread over the joint ranges, as coverage's do.
    assert 0.3 < np.mean(ds["family"][white] == DATA_FAMILIES.index("spread")) < 0.7
    act = ds["action"][white & ~np.isnan(ds["action"]).any(axis=1)]
    assert np.all(np.abs(act) <= agent.torque_limit + 1e-9)  # clipped as the envs clip


def test_push_torques_act_on_waist_or_neck(builder, agent):
    a = builder.push_torques(np.zeros((60, 60, 14)))
    big = np.abs(a) > 40
    dofs = set(np.nonzero(big.any(axis=(0, 1)))[0])
    assert dofs and dofs <= {agent.dof_index(j) for j in PUSH_JOINTS}
    assert np.abs(a).max() <= 400 + 1


def test_spread_states_cover_the_ranges(builder, agent):
    lib = MotionLibrary(agent)
    q, v = builder.spread_states(300, lib)
    assert np.all(q >= agent.lower) and np.all(q <= agent.upper)
    frac = (q - agent.lower) / (agent.upper - agent.lower)
    assert np.all(frac.min(0) < 0.1) and np.all(frac.max(0) > 0.9)
    assert not any(lib.passes_through_torso(x[None]) for x in q[:50])


def test_inspect_reports_coverage(tmp_path, capsys):
    generate(tmp_path, GenerateConfig(frames=1500, frames_per_shard=1500, seed=4),
             progress=False, log=lambda s: None)
    assert cli.main(["inspect", "--data", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "histogram over the range" in out and "r_shoulder_rot" in out
    assert "bangbang" in out and "ou" in out


def test_holding_torque_holds_a_pose_still(builder, agent):
    lib = MotionLibrary(agent)
    q, _ = builder.spread_states(20, lib)
    q = q[np.all(np.abs([builder.holding_torque(x) for x in q]) < agent.torque_limit, axis=1)]
    assert len(q) >= 5
    hold = np.stack([builder.holding_torque(x) for x in q])
    held, _ = builder.sim.step(q, np.zeros_like(q), hold)
    fell, _ = builder.sim.step(q, np.zeros_like(q), np.zeros_like(hold))
    assert np.abs(held - q).max() < 1e-9
    assert np.abs(fell - q).max() > 1e-5  # without it, gravity moves them


def test_rest_mix_starts_every_window_at_rest(tmp_path):
    generate(tmp_path, GenerateConfig(frames=4000, frames_per_shard=4000, seed=6, mix="rest"),
             progress=False, log=lambda s: None)
    ds = load_dataset(tmp_path)
    assert {SOURCES[s] for s in np.unique(ds["source"])} == set(MIXES["rest"])
    rest = ds["source"] == SOURCES.index("rest")
    ep = ds["episode"][rest]
    first = np.nonzero(rest)[0][np.r_[True, ep[1:] != ep[:-1]]]
    assert len(first) >= 20
    assert np.all(ds["qvel"][first] == 0) and np.all(ds["dx"][first] == 0)
    # Zero torque (the person lets go) and the holding torques are both there.
    act = ds["action"][first]
    let_go = np.all(act == 0, axis=1)
    assert 0.1 < let_go.mean() < 0.5
    moved = np.array([np.abs(ds["keypoints"][f + 10] - ds["keypoints"][f]).max() for f in first])
    assert np.median(moved[~let_go]) < np.median(moved[let_go])
