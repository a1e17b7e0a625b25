"""The layered photo renderer: no ghosts, a still background, solid limbs, the photo where
nothing moved, depth order, bounded stretch, held objects left in place, a user's mask.

Thresholds are the product's targets (`benchmarks/photo_quality.py` prints the same figures
at 512 px); the photos are drawn here or ship with scikit-image."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from puba_env.skeleton import KEYPOINT_INDEX as K
from puba_render.demo_person import demo_person
from puba_render.fit import fit_body
from puba_render.mesh import stretch_ratios
from puba_render.photo import PhotoAnimator
from puba_render.pose_io import parse_pose
from puba_render.quality import (MARKER, background_change, far_from_bones, ghost_and_solid,
                                 illustrated_ground_truth, marker, reach_sharpness, reach_up_and_out, rotate)

DATA = Path(__file__).parent / "data"
SIZE = 256


@pytest.fixture(scope="module")
def marker_person():
    photo, kp = demo_person(SIZE, arm_colour=MARKER)
    return photo, kp, PhotoAnimator(photo, kp)


def test_arms_leave_no_ghost_and_stay_solid(marker_person):
    photo, kp, anim = marker_person
    area = marker(photo).sum()
    for pose in reach_up_and_out(kp, 40)[1::3]:
        truth, _ = demo_person(SIZE, pose * 256.0 / SIZE, arm_colour=MARKER)
        left, solid = ghost_and_solid(anim.render(pose), truth, area)
        assert left <= 0.01
        assert solid >= 0.6


def test_rest_pose_is_the_photo_and_only_moved_layers_change(marker_person):
    photo, kp, anim = marker_person
    np.testing.assert_array_equal(anim.render(kp), photo)
    new = kp.copy()
    for name in ("r_elbow", "r_wrist"):
        new[K[name]] = rotate(kp[K[name]], kp[K["r_shoulder"]], 1.2)
    frame = anim.render(new)
    alphas = anim.layer_alphas(new)
    old = anim.layer_alphas(kp)
    footprint = (alphas["r"] > 0) | (old["r"] > 0)
    footprint = cv2.dilate(footprint.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    np.testing.assert_array_equal(frame[~footprint], photo[~footprint])
    assert (np.abs(frame.astype(int) - photo.astype(int)).max(2)[footprint] > 40).any()


def test_illustrated_person_matches_its_redrawn_ground_truth():
    # The benchmark's measure: the 2 s reach at 512 px, every frame.
    scores, off = illustrated_ground_truth(512, 100)
    assert scores[0] >= 40.0
    assert min(scores) >= 30.0
    assert max(off) <= 0.01


def _real_photo(name):
    from skimage import data
    img = data.astronaut() if name == "astronaut" else cv2.cvtColor(data.camera(), cv2.COLOR_GRAY2RGB)
    kp, conf = parse_pose(json.loads((DATA / f"{name}_coco17.json").read_text()))
    fit = fit_body(kp, conf)
    return img, fit.photo_keypoints, fit.given


@pytest.mark.parametrize("name", ["illustrated", "astronaut", "camera"])
def test_moved_forearm_keeps_its_texture(name):
    # The benchmark's measure: at the end of the reach the moved forearm keeps >= 0.7 of its
    # Laplacian variance.
    if name == "illustrated":
        photo, kp = demo_person(512)
        shown = np.ones(len(kp), bool)
    else:
        pytest.importorskip("skimage")
        photo, kp, shown = _real_photo(name)
    anim = PhotoAnimator(photo, kp, textured=shown)
    seq = reach_up_and_out(kp, 100, raise_right=1.6, raise_left=1.0)
    side = "r" if shown[K["r_wrist"]] else "l"
    assert reach_sharpness(anim, seq, side) >= 0.7


def camera_photo():
    return _real_photo("camera")


def test_real_photo_background_stays_still_during_a_reach():
    pytest.importorskip("skimage")
    photo, kp, shown = camera_photo()
    anim = PhotoAnimator(photo, kp, textured=shown)
    np.testing.assert_array_equal(anim.render(kp), photo)
    for pose in reach_up_and_out(kp, 30)[::6]:
        frame = anim.render(pose)
        assert background_change(frame, photo, far_from_bones(kp, pose, photo.shape[:2])) <= 0.01
        assert frame.min() >= 0 and frame.shape == photo.shape


def _arm_over_torso():
    photo, kp = demo_person(SIZE)
    new = kp.copy()
    # The right forearm swung across the chest.
    new[K["r_wrist"]] = rotate(kp[K["r_wrist"]], kp[K["r_elbow"]], -1.5)
    return photo, kp, new


def test_layers_are_drawn_in_depth_order():
    photo, kp, new = _arm_over_torso()
    mid = (0.5 * (new[K["r_elbow"]] + new[K["r_wrist"]])).round().astype(int)
    skin = np.array((236, 188, 160))
    front = PhotoAnimator(photo, kp).render(new)
    assert np.abs(front[mid[1], mid[0]].astype(int) - skin).max() < 30  # the forearm is in front
    behind = PhotoAnimator(photo, kp, layer_depth={"torso": 3.0, "r": 3.3, "l": 2.9, "head": 2.9}).render(new)
    assert np.abs(behind[mid[1], mid[0]].astype(int) - skin).max() > 60  # hidden by the trunk


def test_bones_stretch_within_bounds_away_from_joints():
    photo, kp = demo_person(SIZE)
    anim = PhotoAnimator(photo, kp)
    new = kp.copy()
    new[K["r_wrist"]] = kp[K["r_elbow"]] + 0.5 * (kp[K["r_wrist"]] - kp[K["r_elbow"]])  # foreshortened
    new[K["l_wrist"]] = kp[K["l_elbow"]] + 1.4 * (kp[K["l_wrist"]] - kp[K["l_elbow"]])
    for layer in anim._layers:
        if layer.name in ("r", "l"):
            posed = anim.posed_vertices(layer, new)
            ratio = stretch_ratios(layer.mesh, posed)
            # Away from the elbow: triangles whose corners all follow one bone.
            w = layer.weights[layer.mesh.triangles]  # (T, 3, bones)
            away = (w.max(axis=2) == 1.0).all(axis=1)
            assert away.mean() > 0.6
            assert np.nanmax(ratio[away]) <= 1.3 + 1e-6
            assert np.nanmax(ratio) > 1.0  # the bones did stretch


def test_a_held_pole_beyond_the_arm_stays_where_it_is():
    photo, kp = demo_person(SIZE)
    photo = photo.copy()
    hand = kp[K["r_wrist"]]
    tip = hand + np.array([-70.0, 10.0])
    cv2.line(photo, tuple(int(v) for v in hand), tuple(int(v) for v in tip), (20, 160, 40), 3, cv2.LINE_AA)
    anim = PhotoAnimator(photo, kp)
    new = kp.copy()
    for name in ("r_elbow", "r_wrist"):
        new[K[name]] = rotate(kp[K[name]], kp[K["r_shoulder"]], 0.8)
    frame = anim.render(new)
    far = tip + 0.3 * (hand - tip)  # a point of the pole well out of the hand's reach
    x, y = far.round().astype(int)
    np.testing.assert_array_equal(frame[y - 1:y + 2, x - 1:x + 2], photo[y - 1:y + 2, x - 1:x + 2])


def test_a_user_mask_replaces_the_segmenter_and_is_checked():
    photo, kp = demo_person(SIZE)
    from puba_render import demo_person as drawing
    palette = [drawing.SKIN, drawing.SKIN_SHADE, drawing.SHIRT, drawing.SHIRT_SHADE, drawing.TROUSERS, drawing.HAIR]
    near = [np.abs(photo.astype(int) - np.array(c)).max(2) < 25 for c in palette]
    mask = np.logical_or.reduce(near).astype(np.uint8) * 255  # the person's own colours
    anim = PhotoAnimator(photo, kp, mask=mask)
    person = anim.segmentation.labels > 0
    assert (person & (mask == 0)).sum() == 0
    assert person.sum() > 0.4 * (mask > 0).sum()  # the trousers below the hips belong to no part
    with pytest.raises(ValueError, match="same size"):
        PhotoAnimator(photo, kp, mask=mask[:-1])


def test_a_nan_keypoint_is_named():
    photo, kp = demo_person(SIZE)
    bad = kp.copy()
    bad[K["l_elbow"]] = np.nan
    with pytest.raises(ValueError, match="l_elbow"):
        PhotoAnimator(photo, bad)
