"""Real and cropped photos: the fitted start, the photo's own proportions, no holes.

The thresholds are the product's targets (a still first step, bones that keep their length);
they hold for any dynamics model that keeps a body near rest still for one step."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from puba_env.skeleton import KEYPOINT_INDEX as K, PARENTS
from puba_render.animator import Animator, Segment
from puba_render.demo_person import demo_person
from puba_render.pose_io import parse_pose
from puba_render.segment import PART_LABEL

skimage_data = pytest.importorskip("skimage.data")
DATA = Path(__file__).parent / "data"
OBJECT = (90, 120, 60)
BONES = [(p, c) for c, p in enumerate(PARENTS) if p >= 0]
TORSO_HEAD = [(K["spine"], K["thorax"]), (K["thorax"], K["nose"]), (K["nose"], K["head"]),
              (K["thorax"], K["l_shoulder"]), (K["thorax"], K["r_shoulder"])]


def camera_photo():
    gray = skimage_data.camera()
    # Lifted off black, so that an unfilled (zero) pixel in the output cannot hide in the coat.
    gray = (16 + gray.astype(np.float64) * (239 / 255)).astype(np.uint8)
    kp, conf = parse_pose(json.loads((DATA / "camera_coco17.json").read_text()))
    return cv2.cvtColor(gray, cv2.COLOR_GRAY2RGB), kp, conf


def bone_lengths(traj, bones):
    return np.stack([np.linalg.norm(traj[:, c] - traj[:, p], axis=1) for p, c in bones], axis=1)


def passive(photo, kp, conf, steps):
    anim = Animator(photo, kp, [Segment("passive", steps)], confidence=conf)
    frames = list(anim.frames())
    anim.close()
    return anim, frames, np.array([f.photo_keypoints for f in frames])


def first_step_against_physics(anim, photo, kp, conf, traj):
    """Per-keypoint photo-pixel motion in the first step: on the learned model (traj) and on
    MuJoCo physics from the same fitted start."""
    first = np.linalg.norm(traj[1] - traj[0], axis=1)
    physics = Animator(photo, kp, [Segment("passive", 1)], confidence=conf, fit=anim.fit,
                       renderer=anim.renderer, dynamics="mujoco", smooth=False)
    physics.simulate()
    ref = np.linalg.norm(physics.transfer(physics.canonical[1]) - traj[0], axis=1)
    print("first-step motion per keypoint (px):", first.round(2), "physics:", ref.round(2))
    return first, ref


def test_camera_man_starts_still_keeps_bones_and_has_no_holes():
    photo, kp, conf = camera_photo()
    anim, frames, traj = passive(photo, kp, conf, 150)
    assert len(frames) == 151
    # Frame 0 is the photo's own pose, exactly.
    given = anim.fit.given
    np.testing.assert_allclose(traj[0][given], kp[given], atol=1e-9)
    # This photo's man leans far forward with raised arms, and 1 canonical pixel is 4.9 of its
    # pixels: true physics (the proxy on MuJoCo, from the same fitted start) already moves the
    # head 3 px in the first 20 ms. The proxy cannot take this profile pose (the fit twists
    # its waist and bends its neck to their limits and still misses by 7.6 canonical px), and
    # the shipped models' first step from it has been 0.7-1.3 canonical px off physics
    # (1.1 with v3's). The learned start must stay within 1.5 canonical px of physics (the
    # old 4-DoF start snapped the head by tens of pixels).
    first, ref = first_step_against_physics(anim, photo, kp, conf, traj)
    assert first.max() <= ref.max() + 1.5 / anim.fit.mapping.scale_x
    ratio = bone_lengths(traj, BONES) / bone_lengths(traj[:1], BONES)
    assert ratio.max() <= 1.10 + 1e-9
    for f in frames[::10]:
        assert f.image.shape == photo.shape
        assert f.image.min() >= 8, f"unfilled pixels in frame {f.index}"


def chest_crop(hide_forearm=False):
    """The demo person at 512 px, cut just above the hips: the hips are not given, the wrists
    lie below the frame (given there, as a user who knows where they are would)."""
    photo, kp = demo_person(512)
    cut = int(kp[K["hip"]][1] - 0.1 * (kp[K["hip"]][1] - kp[K["spine"]][1]))
    assert kp[K["r_wrist"]][1] > cut and kp[K["r_elbow"]][1] < cut
    photo = np.ascontiguousarray(photo[:cut])
    kp = kp.copy()
    conf = np.ones(13)
    for name in ("hip", "r_hip", "l_hip"):
        kp[K[name]] = np.nan
        conf[K[name]] = 0.0
    if hide_forearm:
        e, w = kp[K["l_elbow"]], kp[K["l_wrist"]]
        x0, y0 = np.minimum(e, w).astype(int) - 14
        x1, y1 = np.maximum(e, w).astype(int) + 14
        photo[max(y0, 0):y1, x0:x1] = OBJECT  # an object in front of the forearm
        kp[K["l_wrist"]] = np.nan
        conf[K["l_wrist"]] = 0.0
    return photo, kp, conf


@pytest.mark.parametrize("hide_forearm", [False, True])
def test_chest_up_portrait_keeps_head_and_torso(hide_forearm):
    photo, kp, conf = chest_crop(hide_forearm)
    anim, frames, traj = passive(photo, kp, conf, 50)  # the default --passive: 1 s
    fit = anim.fit
    # The hips the fit implies lie below the frame, under the thorax.
    assert fit.photo_keypoints[K["hip"], 1] > photo.shape[0]
    assert abs(fit.photo_keypoints[K["hip"], 0] - kp[K["thorax"], 0]) < 0.2 * photo.shape[1]
    first = np.linalg.norm(traj[1] - traj[0], axis=1)
    print("first-step motion per keypoint (px):", first.round(2))
    assert first.max() <= 2.0
    ratio = bone_lengths(traj, TORSO_HEAD) / bone_lengths(traj[:1], TORSO_HEAD)
    # Torso, shoulders and face keep their length within 5 %. Let go, the head nods forward,
    # which foreshortens the neck in 2D: that bone must stay within 5 % of what true physics
    # (the proxy on MuJoCo from the same start) gives, and never stretch.
    physics = Animator(photo, kp, [Segment("passive", 50)], confidence=conf, fit=fit,
                       renderer=anim.renderer, dynamics="mujoco")
    ptraj = np.array([physics.transfer(physics.smoothed(t)) for t in range(len(physics.simulate()))])
    pratio = bone_lengths(ptraj, TORSO_HEAD) / bone_lengths(ptraj[:1], TORSO_HEAD)
    print("bone length ratio min/max:", ratio.min(0).round(3), ratio.max(0).round(3),
          "physics min:", pratio.min(0).round(3))
    torso_and_face = [0, 2, 3, 4]
    assert np.all(np.abs(ratio[:, torso_and_face] - 1.0) <= 0.05 + 1e-9)
    assert ratio.max() <= 1.05 + 1e-9
    assert ratio[:, 1].min() >= pratio[:, 1].min() - 0.05  # the neck, against physics
    if hide_forearm:
        # The object stays in front: the hidden forearm is neither cut out nor drawn.
        obj = np.all(photo == OBJECT, axis=2)
        assert obj.sum() > 100
        for f in frames:
            assert np.abs(f.image[obj].astype(int) - OBJECT).max(axis=1).mean() < 20
        assert not (anim.renderer.segmentation.labels == PART_LABEL["l_forearm"]).any()


def test_astronaut_portrait_hips_out_of_frame_forearm_behind_the_helmet():
    """scikit-image's astronaut: a real chest-up portrait, the left forearm behind a helmet."""
    rgb = skimage_data.astronaut()
    photo = (16 + rgb.astype(np.float64) * (239 / 255)).astype(np.uint8)  # off black, as above
    kp, conf = parse_pose(json.loads((DATA / "astronaut_coco17.json").read_text()))
    anim, frames, traj = passive(photo, kp, conf, 50)
    fit = anim.fit
    assert not fit.given[K["l_wrist"]] and not fit.given[K["hip"]]
    assert fit.photo_keypoints[K["hip"], 1] > photo.shape[0]  # the hips lie below the frame
    # Frontal: the fit does not twist the waist to explain her wide suit.
    assert abs(np.degrees(fit.qpos[2])) < 15
    first, ref = first_step_against_physics(anim, photo, kp, conf, traj)
    assert first.max() <= ref.max() + 1.0 / anim.fit.mapping.scale_x  # one canonical px
    ratio = bone_lengths(traj, TORSO_HEAD) / bone_lengths(traj[:1], TORSO_HEAD)
    print("bone length ratio min/max:", ratio.min(0).round(3), ratio.max(0).round(3))
    assert np.all(np.abs(ratio[:, [3, 4]] - 1.0) <= 0.05 + 1e-9)  # thorax to shoulders
    assert ratio.max() <= 1.05 + 1e-9
    for f in frames[::10]:
        assert f.image.min() >= 8, f"unfilled pixels in frame {f.index}"
    # The helmet in front of the hidden forearm stays in the picture.
    helmet = (slice(440, 480), slice(440, 480))
    before = photo[helmet].astype(int)
    assert np.abs(frames[-1].image[helmet].astype(int) - before).mean() < 12
