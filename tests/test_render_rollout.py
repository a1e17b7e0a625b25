import numpy as np
import pytest

from puba_env.skeleton import KEYPOINT_INDEX as K
from puba_env.skeleton import R_WRIST
from puba_render import draw
from puba_render.demo_person import demo_person, rest_keypoints
from puba_render.mapping import PoseMapping
from puba_render.rollout_video import PushMarker, render_rollout


def reach_sequence(T=20):
    rest = rest_keypoints()
    seq = np.repeat(rest[None], T, axis=0).copy()
    s = np.linspace(0, 1, T)[:, None]
    seq[:, K["r_wrist"]] = rest[K["r_wrist"]] + s * np.array([-30.0, -50.0])
    seq[:, K["r_elbow"]] = rest[K["r_elbow"]] + s * np.array([-15.0, -20.0])
    return seq


def green(img):
    return np.all(np.abs(img.astype(int) - np.array(draw.TARGET_COLOR)) < 30, axis=-1)


def test_skeleton_rollout_with_targets_pushes_and_trails():
    seq = reach_sequence()
    target = seq[-1, [R_WRIST]]
    push = PushMarker(5, 8, K["thorax"], (25.0, 0.0), "push")
    frames = render_rollout(seq, targets=target, achieved=True, pushes=[push], labels="reach")
    assert len(frames) == 20 and frames[0].shape == (256, 256, 3)
    tx, ty = target[0].round().astype(int)
    assert green(frames[0][ty - 2 : ty + 3, tx - 2 : tx + 3]).any()
    yellow = lambda f: np.all(np.abs(f.astype(int) - np.array(draw.PUSH_COLOR)) < 40, axis=-1).sum()  # noqa: E731
    assert yellow(frames[6]) > 20 and yellow(frames[12]) == 0
    big = render_rollout(seq, skeleton_scale=2.0)
    assert big[0].shape == (512, 512, 3)
    track = render_rollout(seq, targets=seq[:, [R_WRIST]] + 5.0)
    assert green(track[0]).sum() > green(frames[0]).sum()  # the whole path is drawn


def test_photo_rollout_side_by_side_starts_at_the_photo():
    photo, pkp = demo_person(320)
    mapping = PoseMapping.fit(pkp, rest_keypoints())
    seq = reach_sequence()
    frames = render_rollout(seq, photo=photo, photo_keypoints=pkp, mapping=mapping, smooth=False)
    assert len(frames) == 20 and frames[0].shape == (320, 320, 3)
    assert np.abs(frames[0].astype(int) - photo.astype(int)).mean() < 0.5
    # The reaching arm moved: pixels of its old and new places change outright (the rest of
    # the photo, not moving, stays as it was).
    changed = np.abs(frames[-1].astype(int) - photo.astype(int)).max(axis=2) > 40
    assert changed.mean() > 0.005
    sbs = render_rollout(seq, photo=photo, photo_keypoints=pkp, side_by_side=True)
    assert sbs[0].shape == (320, 640, 3)


def test_rollout_errors():
    seq = reach_sequence()
    with pytest.raises(ValueError, match="side_by_side needs a photo"):
        render_rollout(seq, side_by_side=True)
    with pytest.raises(ValueError, match="photo_keypoints"):
        render_rollout(seq, photo=np.zeros((64, 64, 3), np.uint8))
    with pytest.raises(ValueError, match="shape"):
        render_rollout(seq[:, :12])
    with pytest.raises(ValueError, match="targets"):
        render_rollout(seq, targets=np.zeros((3, 2, 2)))
