import json

import numpy as np
import pytest

from puba_env.skeleton import KEYPOINT_INDEX as K
from puba_env.skeleton import KEYPOINT_NAMES
from puba_render.pose_io import (
    BODY25_TO_COCO17,
    PoseFileError,
    keypoints_to_coco17,
    load_keypoints,
    save_keypoints,
)


def coco17():
    """A plausible front-facing COCO-17 pose in a 400x600 photo, as (17, 3)."""
    pts = {
        0: (200, 100), 1: (210, 90), 2: (190, 90), 3: (222, 95), 4: (178, 95),
        5: (250, 160), 6: (150, 160), 7: (265, 240), 8: (135, 240), 9: (270, 310),
        10: (130, 310), 11: (230, 330), 12: (170, 330), 13: (230, 450), 14: (170, 450),
        15: (230, 560), 16: (170, 560),
    }
    return np.array([[*pts[i], 0.9] for i in range(17)])


def write(tmp_path, data, name="kp.json"):
    p = tmp_path / name
    p.write_text(json.dumps(data) if not isinstance(data, str) else data)
    return p


def test_coco_list_flat_and_annotation_agree(tmp_path):
    c = coco17()
    a = load_keypoints(write(tmp_path, c.tolist(), "a.json"))
    b = load_keypoints(write(tmp_path, {"keypoints": c.ravel().tolist()}, "b.json"))
    d = load_keypoints(write(tmp_path, {"annotations": [{"keypoints": c.ravel().tolist()}]}, "d.json"))
    e = load_keypoints(write(tmp_path, c[:, :2].tolist(), "e.json"))
    for x in (b, d, e):
        np.testing.assert_allclose(x, a)
    assert a.shape == (13, 2)
    np.testing.assert_allclose(a[K["hip"]], [200, 330])
    np.testing.assert_allclose(a[K["thorax"]], [200, 160])
    np.testing.assert_allclose(a[K["l_wrist"]], [270, 310])
    np.testing.assert_allclose(a[K["r_elbow"]], [135, 240])
    assert a[K["head"], 1] < a[K["nose"], 1]  # head top above the nose


def test_openpose_body25(tmp_path):
    c = coco17()
    body = np.zeros((25, 3))
    for coco_i, b_i in enumerate(BODY25_TO_COCO17):
        body[b_i] = c[coco_i]
    body[1] = (200, 158, 0.8)  # Neck
    body[8] = (200, 332, 0.8)  # MidHip
    kp = load_keypoints(write(tmp_path, {"version": 1.3, "people": [{"pose_keypoints_2d": body.ravel().tolist()}]}))
    np.testing.assert_allclose(kp[K["thorax"]], [200, 158])
    np.testing.assert_allclose(kp[K["hip"]], [200, 332])
    np.testing.assert_allclose(kp[K["spine"]], [200, 245])
    np.testing.assert_allclose(kp[K["r_shoulder"]], [150, 160])
    np.testing.assert_allclose(kp[K["l_wrist"]], [270, 310])
    with pytest.raises(PoseFileError, match="no people"):
        load_keypoints(write(tmp_path, {"people": []}, "none.json"))
    with pytest.raises(PoseFileError, match="75 numbers"):
        load_keypoints(write(tmp_path, {"people": [{"pose_keypoints_2d": [0.0] * 54}]}, "c18.json"))


def test_puba_format_round_trip_and_name_order(tmp_path):
    rng = np.random.default_rng(0)
    kp = rng.uniform(10, 300, size=(13, 2))
    p = save_keypoints(tmp_path / "mine.json", kp, image_size=(320, 320))
    data = json.loads(p.read_text())
    assert data["format"] == "puba-13" and data["names"] == list(KEYPOINT_NAMES)
    assert data["image_size"] == [320, 320]
    np.testing.assert_allclose(load_keypoints(p, image_size=(320, 320)), kp, atol=1e-4)
    # Names in another order are put back into ours.
    order = list(reversed(range(13)))
    shuffled = {"format": "puba-13", "names": [KEYPOINT_NAMES[i] for i in order], "keypoints": kp[order].tolist()}
    np.testing.assert_allclose(load_keypoints(write(tmp_path, shuffled, "s.json")), kp)
    assert not list(tmp_path.glob(".*.part"))


def test_helper_coco_rows_round_trip(tmp_path):
    kp = load_keypoints(write(tmp_path, coco17().tolist()))
    again = load_keypoints(write(tmp_path, keypoints_to_coco17(kp), "again.json"))
    for name in ("l_shoulder", "r_wrist", "hip", "thorax", "nose"):
        np.testing.assert_allclose(again[K[name]], kp[K[name]])


@pytest.mark.parametrize(
    "content,reason",
    [
        ("{not json", "not valid JSON"),
        ([[1, 2]] * 16, "17 COCO keypoints"),
        ({"keypoints": [1.0] * 50}, "51 numbers"),
        ({"format": "puba-13", "keypoints": [[1, 2]] * 12}, "13"),
        ({"format": "puba-13", "keypoints": [[1, 2]] * 12 + [["a", 2]]}, "only numbers"),
        ({"format": "puba-99", "keypoints": []}, "unknown format"),
        ({"hello": 1}, "no keypoints found"),
        ("42", "expected a JSON object or list"),
        ({"format": "puba-13", "names": ["x"] * 13, "keypoints": [[1, 2]] * 13}, "names"),
    ],
)
def test_bad_files_name_file_and_reason(tmp_path, content, reason):
    p = write(tmp_path, content)
    with pytest.raises(PoseFileError, match=reason) as e:
        load_keypoints(p)
    assert str(p) in str(e.value)


def test_missing_nan_outside(tmp_path):
    with pytest.raises(PoseFileError, match="no such keypoint file"):
        load_keypoints(tmp_path / "absent.json")
    c = coco17()
    c[9, 2] = 0  # left wrist not labelled
    with pytest.raises(PoseFileError, match="left_wrist"):
        load_keypoints(write(tmp_path, c.tolist(), "miss.json"))
    c = coco17()
    c[1:5, 2] = 0  # no eyes or ears: the head is placed from the nose
    assert np.all(np.isfinite(load_keypoints(write(tmp_path, c.tolist(), "noeyes.json"))))
    kp = [[1.0, 2.0]] * 12 + [[float("nan"), 2.0]]
    p = tmp_path / "nan.json"
    p.write_text(json.dumps({"format": "puba-13", "keypoints": kp}))  # json writes NaN
    with pytest.raises(PoseFileError, match="NaN.*r_wrist"):
        load_keypoints(p)
    with pytest.raises(PoseFileError, match="outside the 300x300 image: .*l_wrist"):
        load_keypoints(write(tmp_path, coco17().tolist(), "big.json"), image_size=(300, 300))


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity"])
def test_puba13_nan_or_infinity_is_refused_with_the_joints_name(tmp_path, token):
    from puba_render.pose_io import load_pose
    rows = [[10.0 + i, 20.0 + i] for i in range(13)]
    text = json.dumps({"format": "puba-13", "keypoints": rows}).replace("22.0]", f"{token}]", 1)
    with pytest.raises(PoseFileError, match=f"NaN or infinite values: {KEYPOINT_NAMES[2]} "
                                            r"\(write null for a missing joint\)"):
        load_pose(write(tmp_path, text))
    # with names in another order the name is the joint's, not the row's
    names = list(reversed(KEYPOINT_NAMES))
    text = json.dumps({"format": "puba-13", "names": names, "keypoints": rows}).replace("22.0]", f"{token}]", 1)
    with pytest.raises(PoseFileError, match=f"values: {names[2]} "):
        load_pose(write(tmp_path, text, "named.json"))


def test_puba13_null_is_a_missing_joint_and_confidence_follows_the_names(tmp_path):
    from puba_render.pose_io import load_pose
    names = list(reversed(KEYPOINT_NAMES))
    rows = [[10.0 + i, 20.0 + i] for i in range(13)]
    rows[0] = None  # names[0], the last of ours
    conf = [1.0] * 13
    conf[1] = 0.0  # names[1]
    kp, c = load_pose(write(tmp_path, {"format": "puba-13", "names": names, "keypoints": rows,
                                       "confidence": conf}))
    missing = {KEYPOINT_NAMES[i] for i in range(13) if np.isnan(kp[i, 0])}
    assert missing == {names[0], names[1]}
    assert c[K[names[1]]] == 0 and c[K[names[2]]] == 1
    with pytest.raises(PoseFileError, match=f"NaN or infinite scores: {names[3]}$"):
        conf[3] = float("nan")
        load_pose(write(tmp_path, {"format": "puba-13", "names": names, "keypoints": rows,
                                   "confidence": conf}, "c.json"))


def test_coco_and_body25_nan_is_refused_where_the_joint_is_given(tmp_path):
    from puba_render.pose_io import load_pose
    c = coco17()
    c[10, 0] = np.nan
    with pytest.raises(PoseFileError, match="NaN or infinite values: right_wrist$"):
        load_pose(write(tmp_path, c.tolist()))
    with pytest.raises(PoseFileError, match="NaN or infinite values: right_wrist$"):
        load_keypoints(write(tmp_path, c.tolist()))
    c[10, 2] = 0.0  # not labelled: its coordinates mean nothing
    kp, conf = load_pose(write(tmp_path, c.tolist()))
    assert np.isnan(kp[K["r_wrist"]]).all() and conf[K["r_wrist"]] == 0
    c = coco17()
    c[3, 2] = np.inf
    with pytest.raises(PoseFileError, match="NaN or infinite scores: left_ear$"):
        load_pose(write(tmp_path, c.tolist()))
    body = np.zeros((25, 3))
    for coco_i, b_i in enumerate(BODY25_TO_COCO17):
        body[b_i] = coco17()[coco_i]
    body[1] = (np.nan, 158, 0.8)  # Neck
    people = {"people": [{"pose_keypoints_2d": body.ravel().tolist()}]}
    for read in (load_pose, load_keypoints):
        with pytest.raises(PoseFileError, match="NaN or infinite values: Neck$"):
            read(write(tmp_path, people))
