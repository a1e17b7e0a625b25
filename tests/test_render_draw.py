import numpy as np
import pytest

from puba_env.skeleton import KEYPOINT_INDEX as K
from puba_render import draw
from puba_render.demo_person import rest_keypoints


def near(img, color, tol=40):
    return np.all(np.abs(img.astype(int) - np.array(color)) < tol, axis=-1)


@pytest.mark.parametrize("size", [(256, 256), (480, 320), (101, 77)])
def test_skeleton_colours_sides_on_any_size(size):
    w, h = size
    kp = rest_keypoints() * np.array([w / 256, h / 256])
    img = draw.draw_skeleton(draw.canvas(w, h), kp)
    assert img.shape == (h, w, 3)
    left_mid = (0.5 * (kp[K["l_elbow"]] + kp[K["l_wrist"]])).round().astype(int)
    right_mid = (0.5 * (kp[K["r_elbow"]] + kp[K["r_wrist"]])).round().astype(int)
    win = lambda p: img[p[1] - 1 : p[1] + 2, p[0] - 1 : p[0] + 2]  # noqa: E731
    assert near(win(left_mid), draw.LEFT_COLOR).any()
    assert near(win(right_mid), draw.RIGHT_COLOR).any()
    assert not near(win(left_mid), draw.RIGHT_COLOR).any()


def test_overlays_and_inplace():
    base = draw.canvas(200, 200)
    out = draw.draw_targets(base, np.array([[50.0, 50.0]]))
    assert near(out[48:53, 48:53], draw.TARGET_COLOR, 10).all()
    assert np.array_equal(base, draw.canvas(200, 200))  # not modified
    traj = np.stack([np.linspace(20, 180, 30), np.full(30, 100.0)], 1)
    draw.draw_achieved_trajectory(base, traj, inplace=True)
    assert near(base[99:102, 30:170], draw.ACHIEVED_COLOR, 30).any(axis=0).all()
    gap = traj.copy()
    gap[10:20] = np.nan
    img = draw.draw_target_trajectory(draw.canvas(200, 200), gap)
    assert not near(img[98:103, 90:105], draw.TARGET_COLOR, 40).any()
    arrow = draw.draw_push(draw.canvas(200, 200), (150, 150), (60, 0))
    assert near(arrow[145:156, 100:150], draw.PUSH_COLOR, 40).any()
    txt = draw.draw_text(draw.canvas(200, 200), "t = 10")
    assert (txt[:30, :100] > 200).all(axis=-1).any()


def test_nan_keypoints_are_skipped():
    kp = rest_keypoints()
    kp[K["l_wrist"]] = np.nan
    img = draw.draw_skeleton(draw.canvas(), kp)
    assert img.shape == (256, 256, 3)


def test_grid_layouts():
    a = np.full((10, 20, 3), 50, np.uint8)
    b = np.full((30, 15, 3), 200, np.uint8)
    g = draw.grid([a, b, a], cols=2, pad=2)
    assert g.shape == (2 * 30 + 3 * 2, 2 * 20 + 3 * 2, 3)
    row = draw.grid([a, a, a])
    assert row.shape == (10, 60, 3)
    vids = draw.grid_videos([[a] * 3, [a] * 5], cols=2)
    assert len(vids) == 5 and vids[0].shape == (10, 40, 3)
    with pytest.raises(ValueError):
        draw.grid([])
