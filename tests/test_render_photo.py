import cv2
import numpy as np
import pytest

from puba_env.skeleton import KEYPOINT_INDEX as K
from puba_render.demo_person import demo_person
from puba_render.photo import PhotoAnimator, ThinPlateSpline

GREY = 128


def grey_person():
    """A grey 256x256 photo with a red right forearm; keypoints of a front-facing person."""
    kp = np.zeros((13, 2))
    kp[K["hip"]] = (128, 190)
    kp[K["r_hip"]] = (110, 190)
    kp[K["l_hip"]] = (146, 190)
    kp[K["spine"]] = (128, 150)
    kp[K["thorax"]] = (128, 110)
    kp[K["nose"]] = (128, 92)
    kp[K["head"]] = (128, 72)
    kp[K["r_shoulder"]] = (98, 112)
    kp[K["l_shoulder"]] = (158, 112)
    kp[K["r_elbow"]] = (88, 150)
    kp[K["l_elbow"]] = (168, 150)
    kp[K["r_wrist"]] = (84, 186)
    kp[K["l_wrist"]] = (172, 186)
    img = np.full((256, 256, 3), GREY, np.uint8)
    e, w = kp[K["r_elbow"]], kp[K["r_wrist"]]
    cv2.line(img, tuple(int(v) for v in e), tuple(int(v) for v in w), (230, 20, 20), 6, cv2.LINE_AA)
    return img, kp


def red_mask(img):
    f = img.astype(int)
    return (f[..., 0] > 150) & (f[..., 1] < 90) & (f[..., 2] < 90)


def rotate(p, c, ang):
    d = p - c
    cs, sn = np.cos(ang), np.sin(ang)
    return c + np.array([cs * d[0] - sn * d[1], sn * d[0] + cs * d[1]])


@pytest.mark.parametrize("angle", [0.0, 0.6, 1.3, 2.2, -0.8])
def test_red_forearm_follows_its_keypoints(angle):
    img, kp = grey_person()
    anim = PhotoAnimator(img, kp)
    new = kp.copy()
    # Swing the whole right arm about the shoulder and bend the elbow a little more.
    for name in ("r_elbow", "r_wrist"):
        new[K[name]] = rotate(kp[K[name]], kp[K["r_shoulder"]], angle)
    new[K["r_wrist"]] = rotate(new[K["r_wrist"]], new[K["r_elbow"]], 0.3 * angle)
    frame = anim.render(new)
    assert frame.shape == img.shape and frame.dtype == np.uint8
    m = red_mask(frame)
    assert m.sum() > 0.7 * red_mask(img).sum()
    ys, xs = np.nonzero(m)
    centroid = np.array([xs.mean(), ys.mean()])
    # The drawn red segment is elbow-to-wrist, so its centroid is their midpoint.
    ref = 0.5 * (kp[K["r_elbow"]] + kp[K["r_wrist"]])
    rest_centroid = np.array(np.nonzero(red_mask(img))[::-1]).mean(axis=1)
    expected = 0.5 * (new[K["r_elbow"]] + new[K["r_wrist"]]) + (rest_centroid - ref)
    assert np.linalg.norm(centroid - expected) < 2.0
    if abs(angle) > 0.5:
        # The old place of the forearm is filled from its surroundings (grey), not red.
        ox, oy = ref.round().astype(int)
        assert not m[oy - 2 : oy + 3, ox - 2 : ox + 3].any()
        assert np.abs(frame[oy, ox].astype(int) - GREY).max() < 12


def test_rest_pose_reproduces_the_photo():
    img, kp = demo_person(256)
    frame = PhotoAnimator(img, kp).render(kp)
    np.testing.assert_array_equal(frame, img)


def test_torso_warp_moves_a_torso_marker_and_pins_the_border():
    img, kp = grey_person()
    # A green marker on the chest, between thorax and spine.
    cv2.circle(img, (128, 130), 4, (20, 220, 20), -1)
    anim = PhotoAnimator(img, kp)
    new = kp.copy()
    for name in ("spine", "thorax", "nose", "head", "r_shoulder", "l_shoulder", "r_elbow", "l_elbow", "r_wrist", "l_wrist"):
        new[K[name]] += (8.0, 0.0) if name != "spine" else (4.0, 0.0)
    frame = anim.render(new)
    f = frame.astype(int)
    g = (f[..., 1] > 150) & (f[..., 0] < 100)
    ys, xs = np.nonzero(g)
    # Between spine (+4) and thorax (+8): about +6 px.
    assert 4.0 < xs.mean() - 128 < 8.0
    assert abs(ys.mean() - 130) < 1.5
    np.testing.assert_array_equal(frame[0], img[0])  # the top row is pinned


def test_tps_interpolates_its_control_points():
    rng = np.random.default_rng(0)
    c = rng.uniform(0, 1, size=(12, 2))
    v = rng.normal(size=(12, 2))
    tps = ThinPlateSpline(c, v, reg=0.0)
    np.testing.assert_allclose(tps(c), v, atol=1e-8)
    # An affine field is reproduced exactly everywhere.
    A = np.array([[1.5, 0.2], [-0.3, 0.7]])
    tps = ThinPlateSpline(c, c @ A.T + 0.5, reg=0.0)
    q = rng.uniform(0, 1, size=(20, 2))
    np.testing.assert_allclose(tps(q), q @ A.T + 0.5, atol=1e-8)


def test_bad_inputs():
    img, kp = grey_person()
    with pytest.raises(ValueError, match="RGB uint8"):
        PhotoAnimator(img.astype(np.float32), kp)
    with pytest.raises(ValueError, match="shape"):
        PhotoAnimator(img, kp[:12])
    anim = PhotoAnimator(img, kp)
    bad = kp.copy()
    bad[4, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        anim.render(bad)
    collapsed = kp.copy()
    collapsed[K["r_elbow"]] = collapsed[K["r_shoulder"]]
    with pytest.raises(ValueError, match="r_upper_arm"):
        PhotoAnimator(img, collapsed)
    # A pose that collapses a bone for one frame still renders.
    assert anim.render(collapsed).shape == img.shape


def test_odd_sized_photo_and_sequence():
    img, kp = demo_person(256)
    img = np.ascontiguousarray(img[:201, :187])
    anim = PhotoAnimator(img, kp)
    seq = np.repeat(kp[None], 3, axis=0)
    seq[1:, K["l_wrist"]] += (10, -20)
    frames = anim.render_sequence(seq)
    assert len(frames) == 3 and all(f.shape == (201, 187, 3) for f in frames)
    assert not np.array_equal(frames[0], frames[2])


def arm_person():
    """Grey photo, blue torso, a red right arm hanging down (shoulder, elbow, wrist)."""
    img, kp = grey_person()
    img[:] = GREY
    cv2.rectangle(img, (100, 108), (156, 190), (30, 60, 200), -1)
    pts = [tuple(int(v) for v in kp[K[n]]) for n in ("r_shoulder", "r_elbow", "r_wrist")]
    cv2.line(img, pts[0], pts[1], (230, 20, 20), 9, cv2.LINE_AA)
    cv2.line(img, pts[1], pts[2], (230, 20, 20), 7, cv2.LINE_AA)
    return img, kp


@pytest.mark.parametrize("bend", [0.6, 1.2, 1.9])
def test_bent_elbow_has_no_seam_or_gap_and_covers_the_torso(bend):
    img, kp = arm_person()
    anim = PhotoAnimator(img, kp)
    new = kp.copy()
    # Bend the elbow so that the forearm swings in front of the torso.
    new[K["r_wrist"]] = rotate(kp[K["r_wrist"]], kp[K["r_elbow"]], -bend)
    frame = anim.render(new)
    red = red_mask(frame).astype(np.uint8)
    n, _ = cv2.connectedComponents(red)
    assert n == 2, "the arm is in one piece (background + one component)"
    assert red.sum() > 0.85 * red_mask(img).sum()
    # The forearm's middle lies over the torso, and is drawn in front of it.
    mid = (0.5 * (new[K["r_elbow"]] + new[K["r_wrist"]])).round().astype(int)
    if 100 < mid[0] < 156 and 108 < mid[1] < 190:
        assert red[mid[1], mid[0]]
    # Along the bent arm's outer contour, no background shows through at the elbow.
    e = new[K["r_elbow"]].round().astype(int)
    assert red[e[1] - 2:e[1] + 3, e[0] - 2:e[0] + 3].all()


def test_hidden_joint_is_neither_cut_out_nor_drawn():
    img, kp = arm_person()
    shown = np.ones(13, bool)
    shown[K["r_wrist"]] = False
    anim = PhotoAnimator(img, kp, textured=shown)
    # The forearm stays in the photo (not inpainted) and does not move with the keypoints.
    np.testing.assert_array_equal(anim.plate[168:186, 78:92], img[168:186, 78:92])
    new = kp.copy()
    new[K["r_wrist"]] = rotate(kp[K["r_wrist"]], kp[K["r_elbow"]], 1.0)
    frame = anim.render(new)
    assert red_mask(frame[168:186, 78:92]).sum() > 0.8 * red_mask(img[168:186, 78:92]).sum()


def face_person(shift_y=0.0):
    """grey_person with a face: blue eyes above the nose and a green mouth below it."""
    img, kp = grey_person()
    kp = kp + (0.0, shift_y)
    nose = kp[K["nose"]]
    marks = {"l_eye": (nose + (-6, -6), (40, 40, 230)), "r_eye": (nose + (6, -6), (40, 40, 230)),
             "mouth": (nose + (0, 7), (20, 220, 20))}
    for p, colour in marks.values():
        cv2.circle(img, tuple(int(round(v)) for v in p), 2, colour, -1)
    return img, kp, {k: p for k, (p, _) in marks.items()}


def colour_centroid(img, channel):
    f = img.astype(int)
    others = [c for c in range(3) if c != channel]
    m = (f[..., channel] > 150) & (f[..., others[0]] < 100) & (f[..., others[1]] < 100)
    ys, xs = np.nonzero(m)
    return m, (np.array([xs.mean(), ys.mean()]) if len(xs) else None)


@pytest.mark.parametrize("turn", [0.35, 0.7, -0.7])
def test_face_turns_as_one_piece_when_head_and_neck_part(turn):
    """The head turns about the nose while the neck stays: eyes and mouth keep their places
    on the face (a blend of neck and head maps would shear the face at the nose)."""
    img, kp, marks = face_person()
    anim = PhotoAnimator(img, kp)
    new = kp.copy()
    nose = kp[K["nose"]]
    new[K["head"]] = rotate(kp[K["head"]], nose, turn)
    frame = anim.render(new)
    m, mouth = colour_centroid(frame, 1)
    assert mouth is not None and m.sum() > 0.7 * colour_centroid(img, 1)[0].sum()
    np.testing.assert_allclose(mouth, rotate(marks["mouth"], nose, turn), atol=1.5)
    m, eyes = colour_centroid(frame, 2)
    np.testing.assert_allclose(eyes, rotate(0.5 * (marks["l_eye"] + marks["r_eye"]), nose, turn),
                               atol=1.5)
    # The face is not squashed either: the mouth stays as far from the eyes as in the photo.
    assert np.linalg.norm(mouth - eyes) == pytest.approx(13.0, abs=1.5)


def test_head_cut_by_the_photo_edge_moves_without_a_hard_edge():
    """Hair reaching past the top of the photo: lowered, it continues the edge's pixels
    instead of ending in a line against the inpainted background."""
    img, kp, _ = face_person(shift_y=-60.0)  # head top at y = 12, its capsule past the top
    hair = (110, 70, 30)
    cv2.ellipse(img, (128, 12), (16, 14), 0, 0, 360, hair, -1)
    anim = PhotoAnimator(img, kp)
    new = kp.copy()
    new[K["nose"]] += (0.0, 10.0)
    new[K["head"]] += (0.0, 10.0)
    frame = anim.render(new).astype(int)
    # The hair's middle, from above the photo's old edge (now at y = 10) into the hair; the
    # top rows lie past the head's capsule, where the hair fades into the background.
    band = frame[5:24, 122:135]
    assert np.abs(band - np.array(hair)).max() < 25
    assert np.abs(np.diff(band, axis=0)).max() < 25


def test_nodding_head_does_not_spin_the_face():
    """A nod towards the camera leaves a short canonical nose-to-crown vector pointing
    sideways: the photo's face then turns with the neck (here not at all), not by the
    vector's 90 degrees (canonical motion -> `BoneTransfer` -> renderer, as animations run)."""
    from puba_render.transfer import BoneTransfer
    img, kp, marks = face_person()
    anim = PhotoAnimator(img, kp)
    canonical = kp.copy()
    canonical[K["head"]] = kp[K["nose"]] + (4.0, 0.0)  # a fifth of its length, pointing right
    frame = anim.render(BoneTransfer(kp, kp)(canonical))
    _, mouth = colour_centroid(frame, 1)
    _, eyes = colour_centroid(frame, 2)
    assert eyes[1] < mouth[1] - 8  # still upright: eyes above the mouth
    assert abs(eyes[0] - mouth[0]) < 2
