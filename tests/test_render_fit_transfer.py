import json

import numpy as np
import pytest

from puba_env.skeleton import KEYPOINT_INDEX as K
from puba_render.demo_person import demo_person, rest_keypoints
from puba_render.fit import fit_body
from puba_render.pose_io import PoseFileError, load_pose, parse_pose
from puba_render.transfer import BoneTransfer


def test_fit_of_the_bodys_own_pose_is_exact_and_fills_missing_joints():
    photo, kp = demo_person(512)  # the rest pose, drawn at twice the canonical size
    fit = fit_body(kp)
    assert fit.residual_px < 0.5
    np.testing.assert_allclose(fit.canonical, rest_keypoints(), atol=0.5)
    np.testing.assert_allclose(fit.mapping.scale_x, 0.5, rtol=0.02)
    np.testing.assert_array_equal(fit.photo_keypoints, kp)
    hidden = kp.copy()
    conf = np.ones(13)
    hidden[K["l_wrist"]] = np.nan
    conf[K["r_elbow"]] = 0.1  # below the default threshold of 0.3: treated as missing
    fit = fit_body(hidden, conf)
    assert not fit.given[K["l_wrist"]] and not fit.given[K["r_elbow"]]
    for name in ("l_wrist", "r_elbow"):
        assert np.linalg.norm(fit.photo_keypoints[K[name]] - kp[K[name]]) < 12.0, name
    np.testing.assert_array_equal(fit.photo_keypoints[fit.given], hidden[fit.given])


def test_fit_refuses_too_little():
    kp = np.full((13, 2), np.nan)
    kp[K["nose"]] = (10, 10)
    with pytest.raises(ValueError, match="thorax or both shoulders"):
        fit_body(kp)


def test_transfer_starts_on_the_photo_and_turns_bones():
    canon = rest_keypoints()
    photo = canon * 1.7 + 20.0
    photo[K["r_wrist"]] += (6.0, 9.0)  # the photo's own proportions differ
    tr = BoneTransfer(photo, canon)
    np.testing.assert_allclose(tr(canon), photo, atol=1e-9)
    moved = canon.copy()
    e = canon[K["r_elbow"]]
    # The canonical forearm turns by 90 degrees about the elbow.
    v = canon[K["r_wrist"]] - e
    moved[K["r_wrist"]] = e + np.array([-v[1], v[0]])
    out = tr(moved)
    u0 = photo[K["r_wrist"]] - photo[K["r_elbow"]]
    u1 = out[K["r_wrist"]] - out[K["r_elbow"]]
    np.testing.assert_allclose(np.linalg.norm(u1), np.linalg.norm(u0))
    np.testing.assert_allclose(u1 @ u0, 0.0, atol=1e-6)
    # Everything else stays where the photo has it.
    others = [i for i in range(13) if i != K["r_wrist"]]
    np.testing.assert_allclose(out[others], photo[others], atol=1e-9)


def test_transfer_limits_stretch():
    canon = rest_keypoints()
    tr = BoneTransfer(canon * 2.0, canon)
    grown = canon.copy()
    grown[K["l_wrist"]] += 3.0 * (canon[K["l_wrist"]] - canon[K["l_elbow"]])  # 4x forearm
    grown[K["head"]] += 2.0 * (canon[K["head"]] - canon[K["nose"]])
    out = tr(grown)
    L = lambda k, a, b: np.linalg.norm(k[K[b]] - k[K[a]])  # noqa: E731
    assert L(out, "l_elbow", "l_wrist") == pytest.approx(1.1 * L(canon * 2, "l_elbow", "l_wrist"))
    assert L(out, "nose", "head") == pytest.approx(1.05 * L(canon * 2, "nose", "head"))


def test_transfer_limits_squeeze_of_face_and_chest_not_of_the_neck():
    canon = rest_keypoints()
    tr = BoneTransfer(canon * 2.0, canon)
    squeezed = canon.copy()
    squeezed[K["head"]] -= 0.5 * (canon[K["head"]] - canon[K["nose"]])  # face at half length
    # The neck at half length too; the face moves with the nose, so it keeps its offset.
    neck = 0.5 * (canon[K["nose"]] - canon[K["thorax"]])
    squeezed[K["nose"]] -= neck
    squeezed[K["head"]] -= neck
    squeezed[K["l_shoulder"]] -= 0.3 * (canon[K["l_shoulder"]] - canon[K["thorax"]])
    squeezed[K["l_elbow"]] = squeezed[K["l_shoulder"]] + 0.4 * (canon[K["l_elbow"]]
                                                                - canon[K["l_shoulder"]])
    out = tr(squeezed)
    L = lambda k, a, b: np.linalg.norm(k[K[b]] - k[K[a]])  # noqa: E731
    photo = canon * 2
    assert L(out, "nose", "head") == pytest.approx(0.95 * L(photo, "nose", "head"))
    assert L(out, "thorax", "l_shoulder") == pytest.approx(0.95 * L(photo, "thorax", "l_shoulder"))
    assert L(out, "thorax", "nose") == pytest.approx(0.5 * L(photo, "thorax", "nose"))
    # A limb foreshortens as the model says.
    assert L(out, "l_shoulder", "l_elbow") == pytest.approx(0.4 * L(photo, "l_shoulder", "l_elbow"))
    with pytest.raises(ValueError, match="rigid_shrink"):
        BoneTransfer(photo, canon, rigid_shrink=1.2)


def test_partial_poses_from_files(tmp_path):
    coco = [[0.0, 0.0, 0.0] for _ in range(17)]
    named = {0: (100, 60), 1: (104, 55), 2: (96, 55), 5: (120, 100), 6: (80, 100),
             7: (125, 140), 8: (75, 140), 9: (128, 175), 10: (72, 175)}
    for i, (x, y) in named.items():
        coco[i] = [x, y, 0.9]
    kp, conf = parse_pose(coco)
    for name in ("hip", "r_hip", "l_hip", "spine"):  # a portrait without hips
        assert np.all(np.isnan(kp[K[name]])) and conf[K[name]] == 0
    np.testing.assert_allclose(kp[K["thorax"]], (100, 100))
    assert kp[K["head"], 1] < kp[K["nose"], 1]
    path = tmp_path / "p.json"
    path.write_text(json.dumps(coco))
    kp2, _ = load_pose(path, image_size=(200, 150))
    np.testing.assert_array_equal(np.isnan(kp2), np.isnan(kp))
    coco[9] = [128, 250, 0.9]  # a wrist below the frame: accepted
    path.write_text(json.dumps(coco))
    assert load_pose(path, image_size=(200, 150))[0][K["l_wrist"], 1] == 250
    coco[9] = [128, 3000, 0.9]
    path.write_text(json.dumps(coco))
    with pytest.raises(PoseFileError, match="far outside.*l_wrist"):
        load_pose(path, image_size=(200, 150))
    puba = {"format": "puba-13", "keypoints": [[1.0, 2.0]] * 12 + [None],
            "confidence": [1.0] * 12 + [0.0]}
    path.write_text(json.dumps(puba))
    kp3, conf3 = load_pose(path)
    assert np.all(np.isnan(kp3[12])) and conf3[12] == 0
