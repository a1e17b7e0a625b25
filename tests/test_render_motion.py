"""The animated person's motion on the project's own photos, simulated without rendering:
holding still is still, letting go drops the arms and keeps the head, a push moves the
pushed point by about the drag and the body comes back, and a target out of reach is
reached as far as the arm goes. Each on the learned model and on MuJoCo physics.

Distances are in shoulder widths S (`puba_render.probes.shoulder_width`)."""

import json
from pathlib import Path

import numpy as np
import pytest

from puba_env import ENV_IDS
from puba_env.skeleton import KEYPOINT_INDEX as K
from puba_render import probes
from puba_render.demo_person import demo_person
from puba_render.fit import fit_body
from puba_render.pose_io import parse_pose
from puba_render.studio.push_probe import drag

skimage_data = pytest.importorskip("skimage.data")
DATA = Path(__file__).parent / "data"
PHOTOS = ("demo", "astronaut", "camera")
DYNAMICS = ("joint", "mujoco")  # the worlds photos are animated in
WRISTS = [K["r_wrist"], K["l_wrist"]]


@pytest.fixture(scope="module")
def photos():
    """name -> (RGB photo, keypoints (13, 2) photo px, confidence or None)."""
    out = {}
    img, kp = demo_person(512)
    out["demo"] = (img, kp, None)
    kp, conf = parse_pose(json.loads((DATA / "astronaut_coco17.json").read_text()))
    out["astronaut"] = (skimage_data.astronaut(), kp, conf)
    kp, conf = parse_pose(json.loads((DATA / "camera_coco17.json").read_text()))
    out["camera"] = (np.repeat(skimage_data.camera()[..., None], 3, axis=2), kp, conf)
    return out


@pytest.fixture(scope="module")
def fits(photos):
    return {name: fit_body(kp, conf) for name, (_, kp, conf) in photos.items()}


@pytest.fixture(scope="module")
def policy():
    from puba_agents.shipped import pretrained
    return pretrained(ENV_IDS["reach"], method="distilled")  # the policy photos move with


def test_shoulder_width_is_the_photos_or_the_bodys_for_a_profile(fits):
    demo, camera = fits["demo"], fits["camera"]
    pk = demo.photo_keypoints
    assert probes.shoulder_width(demo) == pytest.approx(np.linalg.norm(pk[K["l_shoulder"]] - pk[K["r_shoulder"]]))
    pk = camera.photo_keypoints  # seen from the side: the shoulders nearly overlap
    assert probes.shoulder_width(camera) > 3 * np.linalg.norm(pk[K["l_shoulder"]] - pk[K["r_shoulder"]])


# -- holding still ---------------------------------------------------------------------------

@pytest.mark.parametrize("dynamics", DYNAMICS)
@pytest.mark.parametrize("name", PHOTOS)
def test_wrists_asked_to_stay_keep_the_photo_for_10_s(fits, policy, name, dynamics):
    fit = fits[name]
    traj = probes.hold(fit, policy, dynamics, seconds=10)
    assert len(traj) == 501
    np.testing.assert_allclose(traj[0], fit.photo_keypoints, atol=1e-9)
    # at rest with nothing acting on it the body does not move: every frame is the photo's pose
    np.testing.assert_array_equal(traj, np.broadcast_to(traj[:1], traj.shape))


@pytest.mark.parametrize("dynamics", DYNAMICS)
@pytest.mark.parametrize("name", PHOTOS)
def test_the_posture_hold_alone_drifts_less_than_a_tenth_of_a_shoulder_in_10_s(fits, policy, name,
                                                                             dynamics):
    """With the dynamics stepped at every step (no skipping at rest), the posture feedback
    alone holds the pose; the shipped Reach policy drifted 0.3-12 S here."""
    fit = fits[name]
    traj = probes.hold(fit, policy, dynamics, seconds=10, hold_mode="posture")
    width = probes.shoulder_width(fit)
    print(name, dynamics, "drift", round(probes.largest_motion(traj) / width, 3), "S")
    assert probes.largest_motion(traj) <= 0.1 * width
    assert probes.first_step(traj) <= 2.0


def test_the_studio_left_alone_shows_the_photo_for_10_s(photos, policy):
    from puba_render.studio.session import StudioSession
    img, kp, conf = photos["astronaut"]
    s = StudioSession(img, kp, policy, conf, render=False)
    s.set_side_by_side(True)
    try:
        for _ in range(500):
            s.step()
        for d in DYNAMICS:
            np.testing.assert_allclose(s.keypoints(d), s.fit.photo_keypoints, atol=1e-9)
    finally:
        s.close()


# -- letting go ------------------------------------------------------------------------------

@pytest.mark.parametrize("dynamics", DYNAMICS)
@pytest.mark.parametrize("name", PHOTOS)
def test_letting_go_drops_the_arms_and_keeps_the_head_up(fits, name, dynamics):
    fit = fits[name]
    width = probes.shoulder_width(fit)
    arms = probes.let_go(fit, dynamics, "arms", seconds=5)
    head = probes.largest_motion(arms, probes.HEAD)
    assert head <= 0.15 * width
    assert probes.first_step(arms) <= 2.0
    # the arms do fall (the demo person's hang already: they swing in from 8 degrees out)
    assert probes.largest_motion(arms, tuple(WRISTS)) > 0.15 * width
    np.testing.assert_array_equal(arms[-1], arms[-2])  # and they come to rest: still
    ragdoll = probes.let_go(fit, dynamics, "all", seconds=5)
    print(name, dynamics, "head", round(head / width, 3), "S; ragdoll",
          round(probes.largest_motion(ragdoll, probes.HEAD) / width, 3), "S")
    assert probes.largest_motion(ragdoll, probes.HEAD) > 2 * head + 0.02 * width
    assert probes.first_step(ragdoll) <= 2.0


# -- pushes ----------------------------------------------------------------------------------

@pytest.mark.parametrize("name,keypoint,side", [
    ("demo", "thorax", 1), ("demo", "head", -1), ("astronaut", "head", 1),
    ("astronaut", "thorax", -1), ("camera", "head", 1)])
def test_a_drag_moves_the_point_about_as_far_and_it_comes_back_within_1_s(
        photos, fits, policy, name, keypoint, side):
    img, kp, conf = photos[name]
    d = 0.5 * probes.shoulder_width(fits[name])
    for dyn, r in drag(img, kp, policy, keypoint, [side * d, 0.0], conf).items():
        print(name, keypoint, dyn, f"peak {r.ratio:.2f} d, back in {r.back_s:.2f} s, "
              f"neck x{r.neck_stretch:.2f}, arms {r.arm_shift:.2f} S")
        assert 0.5 <= r.ratio <= 1.5
        assert r.back_s <= 1.0
        assert r.in_frame and r.neck_stretch <= 1.1
        assert r.wrists_end <= 0.02  # the hands are back where they held


def test_an_80_px_thorax_drag_moves_the_demo_thorax_40_to_120_px(photos, policy):
    img, kp, _ = photos["demo"]
    for r in drag(img, kp, policy, "thorax", [80.0, 0.0]).values():
        assert 40.0 <= r.peak <= 120.0 and r.back_s <= 1.0


def test_a_head_dragged_off_the_photo_stays_in_it_on_its_neck(photos, policy):
    img, kp, conf = photos["astronaut"]
    for r in drag(img, kp, policy, "head", [-2000.0, -1e6], conf).values():
        assert r.in_frame and r.neck_stretch <= 1.1 and r.back_s <= 1.0
        assert r.arm_shift <= 0.15  # the arms keep their posture on the shoulders


# -- targets anywhere ------------------------------------------------------------------------

def test_reachable_targets_stay_and_others_come_within_reach_towards_them(fits):
    from puba_render.animator import Animator, Segment
    fit = fits["demo"]
    anim = Animator(None, fit.photo_keypoints, [Segment("passive", 1)], fit=fit)
    x = fit.canonical
    sh = x[[K["r_shoulder"], K["l_shoulder"]]]
    near = x[WRISTS] + [[-10.0, -5.0], [10.0, -5.0]]
    np.testing.assert_allclose(anim.reachable(near), near)
    far = np.array([[-500.0, -300.0], [900.0, 128.0]])
    got = anim.reachable(far)
    dist = np.linalg.norm(got - sh, axis=1)
    # (a wrist already further out, an arm hanging straight, counts as within reach)
    reach = np.maximum(anim.arm_reach, np.linalg.norm(x[WRISTS] - sh, axis=1))
    assert np.all(dist <= reach + 1e-9) and np.all(dist > 0.8 * reach)
    for w in range(2):  # on the way from the shoulder to the target
        u, v = got[w] - sh[w], far[w] - sh[w]
        assert abs(u[0] * v[1] - u[1] * v[0]) < 1e-6 * np.linalg.norm(v) and np.dot(u, v) > 0
    assert np.all((got >= 0) & (got < 256))


@pytest.mark.parametrize("dynamics", DYNAMICS)
@pytest.mark.parametrize("name", PHOTOS)
def test_a_target_out_of_reach_is_reached_as_far_as_the_arm_goes(fits, policy, name, dynamics):
    """The photo's top corners: the arms rise towards them and stay up, pointing at them."""
    fit = fits[name]
    asked = np.array([[0.0, 0.0], [511.0, 0.0]])
    traj, reach, miss = probes.reach(fit, asked, policy, dynamics, seconds=2)
    err = probes.pointing_error_deg(traj, asked)
    print(name, dynamics, "pointing off by", err.round(1), "deg")
    assert np.all(err <= 30.0)
    width = probes.shoulder_width(fit)
    start = np.linalg.norm(traj[0, WRISTS] - asked, axis=1)
    end = np.linalg.norm(traj[-1, WRISTS] - asked, axis=1)
    assert np.all(start - end > 0.5 * width)  # well on the way
    assert np.all(traj[-1, WRISTS, 1] < traj[-1, [K["r_elbow"], K["l_elbow"]], 1])  # hands up
    assert np.all(np.linalg.norm(reach - asked, axis=1) > 0)  # (it was out of reach)


def test_puba_animate_reaches_for_a_point_out_of_reach(write_person, tmp_path):
    from puba_render.cli import main
    photo, kpf, _ = write_person(128)
    out = tmp_path / "a.gif"
    assert main([str(photo), "--keypoints", str(kpf), "--reach", "0,0", "127,0", "--steps", "3",
                 "-o", str(out)]) == 0
    assert out.stat().st_size > 0


def test_the_studio_reports_where_the_hands_go_and_lets_go_in_two_ways(photos, policy):
    from puba_render.studio.session import StudioSession
    img, kp, _ = photos["demo"]
    s = StudioSession(img, kp, policy, render=False)
    try:
        s.set_target("r", [0.0, 0.0])
        s.step()
        st = s.state()
        assert st["targets"][0] == [0.0, 0.0] and st["let_go_mode"] == "arms"
        ring = np.array(st["reach_targets"][0])
        assert np.linalg.norm(ring) > 50  # the nearest reachable point, not the corner
        shoulder = np.array(st["keypoints"]["r_shoulder"])
        u, v = ring - shoulder, -shoulder
        assert np.dot(u, v) / np.linalg.norm(u) / np.linalg.norm(v) > 0.97  # towards it
        s.let_go()
        assert s.main.plan[0].relax == "arms" and s.state()["mode"] == "passive"
        s.let_go("all")
        assert s.main.plan[0].relax == "all" and s.let_go_mode == "all"
        with pytest.raises(ValueError, match="let-go mode"):
            s.let_go("limp")
    finally:
        s.close()
