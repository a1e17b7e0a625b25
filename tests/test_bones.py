"""Bone limits: measured on the proxy body, respected by physics, enforced on the model."""

import numpy as np
import pytest

from puba_env.bones import (BONES, bone_lengths, load_bone_limits, measure_bone_maxima,
                            project_bones)
from puba_env.skeleton import PARENTS


def test_shipped_limits_bound_every_physical_pose(agent):
    limits = load_bone_limits()
    rng = np.random.default_rng(11)
    q = rng.uniform(agent.lower, agent.upper, (20000, agent.num_dofs))
    L = bone_lengths(agent.keypoints(q))
    assert np.all(L <= limits * (1 + 1e-6))
    # Tight: the sampled poses come close to every limit (within 5 %).
    assert np.all(L.max(axis=0) > 0.95 * limits)
    rest = bone_lengths(agent.keypoints(agent.rest_qpos()))
    assert np.all(limits >= rest - 1e-9)


def test_measurement_is_reproducible_and_matches_the_shipped_file():
    m = measure_bone_maxima(samples=40_000, seed=0, refine=32, progress=False)
    shipped = load_bone_limits()
    np.testing.assert_allclose(m["max_px"], shipped, rtol=0.02)
    assert m["bones"] == [list(b) for b in BONES]


def test_projection_shortens_only_long_bones_and_moves_subtrees_rigidly(agent):
    limits = load_bone_limits()
    x = np.repeat(agent.keypoints(agent.rest_qpos())[None], 2, axis=0)
    before = x.copy()
    # Env 1: stretch the right upper arm to twice its length.
    r_sh, r_el, r_wr = 10, 11, 12
    x[1, [r_el, r_wr]] += 1.0 * (x[1, r_el] - x[1, r_sh])
    counts = np.zeros(len(BONES) + 1, dtype=np.int64)
    project_bones(x, limits, counts)
    np.testing.assert_array_equal(x[0], before[0])  # physical pose untouched
    L = bone_lengths(x)
    assert np.all(L <= limits + 1e-9)
    assert L[1, r_el - 1] == pytest.approx(limits[r_el - 1])
    # The forearm moved with the elbow: its own vector is unchanged.
    np.testing.assert_allclose(x[1, r_wr] - x[1, r_el], before[1, r_wr] - before[1, r_el])
    assert counts[r_el - 1] == 1 and counts[-1] == 1 and counts.sum() == 2
    # Everything off the arm is untouched.
    others = [k for k in range(13) if k not in (r_el, r_wr)]
    np.testing.assert_array_equal(x[1, others], before[1, others])


def test_projection_handles_chains_of_long_bones():
    limits = load_bone_limits()
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 256, (500, 13, 2))
    project_bones(x, limits)
    assert np.all(bone_lengths(x) <= limits + 1e-9)
    # Directions are kept: each bone still points where it pointed.
    y = rng.uniform(0, 256, (1, 13, 2))
    z = project_bones(y.copy(), limits)
    for c in range(1, 13):
        p = PARENTS[c]
        u, v = y[0, c] - y[0, p], z[0, c] - z[0, p]
        assert np.dot(u, v) / (np.linalg.norm(u) * np.linalg.norm(v)) == pytest.approx(1.0)


def test_projection_refuses_bad_arrays():
    with pytest.raises(ValueError, match="float64"):
        project_bones(np.zeros((2, 13, 2), np.float32), load_bone_limits())
    with pytest.raises(ValueError, match="counts"):
        project_bones(np.zeros((2, 13, 2)), load_bone_limits(), np.zeros(12, np.int64))


def test_bad_limits_file_is_refused(tmp_path):
    p = tmp_path / "b.json"
    p.write_text('{"bones": [[0, 1]], "max_px": [1.0]}')
    with pytest.raises(ValueError, match="do not match"):
        load_bone_limits(p)
    with pytest.raises(ValueError, match="cannot read"):
        load_bone_limits(tmp_path / "missing.json")


def test_learned_env_never_grows_bones_past_the_limits(tiny_model):
    from puba_agents.gap import BangBang, run, bone_violation_rate
    limits = load_bone_limits()
    on = run("Puba-Track-v0", BangBang(0), 16, model_path=tiny_model)
    assert np.all(bone_lengths(on.keypoints[:, 1:]) <= limits + 1e-6)
    off = run("Puba-Track-v0", BangBang(0), 16, model_path=tiny_model, bone_limits=False)
    # The tiny model does stretch bones: the projection is what keeps them in.
    assert bone_violation_rate(off, limits, factor=1.0) > 0
    assert on.bone_projections > 0


def test_projection_keeps_points_inside_a_box():
    limits = load_bone_limits()
    rng = np.random.default_rng(3)
    lo = np.full((13, 2), 60.0)
    hi = np.full((13, 2), 200.0)
    x = rng.uniform(0, 256, (300, 13, 2))
    project_bones(x, limits, lo=lo, hi=hi)
    assert np.all(x >= lo) and np.all(x <= hi)
    assert np.all(bone_lengths(x) <= limits + 1e-9)


def test_demo_scenes_never_show_a_bone_past_its_maximum():
    """The four scenes of `puba-animate --demo`, on the shipped model and policies: every
    simulated frame's bones stay within their physical maxima."""
    from puba_render.animator import Animator
    from puba_render.demo_person import demo_person
    from puba_render.demo_scenes import demo_scenes
    photo, kp = demo_person(256)
    limits = load_bone_limits()
    for scene in demo_scenes(kp, 256, 50):
        anim = Animator(None, kp, scene.plan, pushes=scene.pushes)
        x = anim.simulate()
        anim.close()
        assert len(x) > 50
        assert np.all(bone_lengths(x) <= limits * (1 + 1e-6)), scene.name
