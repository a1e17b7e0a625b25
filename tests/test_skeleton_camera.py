import mujoco
import numpy as np
import pytest

from puba_env import skeleton
from puba_env.camera import Camera


def test_skeleton_is_a_tree_over_13_keypoints():
    assert skeleton.NUM_KEYPOINTS == 13
    assert len(skeleton.EDGES) == 12
    assert skeleton.KEYPOINT_NAMES[skeleton.R_WRIST] == "r_wrist"
    assert skeleton.KEYPOINT_NAMES[skeleton.L_WRIST] == "l_wrist"
    # Every keypoint reaches the root through its parents.
    for k in range(skeleton.NUM_KEYPOINTS):
        seen = 0
        while skeleton.PARENTS[k] >= 0:
            k = skeleton.PARENTS[k]
            seen += 1
            assert seen < 13
    assert skeleton.SIDES.count("l") == skeleton.SIDES.count("r") == 4


def test_h36m_map_keeps_parent_structure():
    # Our parent relation is the H36M one restricted to the subset.
    for ours, parent in enumerate(skeleton.PARENTS):
        if parent < 0:
            continue
        h_child = skeleton.H36M17_INDEX[ours]
        h_parent = skeleton.H36M17_INDEX[parent]
        # Walk up the H36M tree from the child; the parent must be the first subset member.
        p = skeleton.H36M17_PARENTS[h_child]
        while p not in skeleton.H36M17_INDEX:
            p = skeleton.H36M17_PARENTS[p]
        assert p == h_parent
    pts = np.arange(17 * 3, dtype=float).reshape(17, 3)
    out = skeleton.from_h36m17(pts)
    assert out.shape == (13, 3)
    assert np.all(out[skeleton.KEYPOINT_INDEX["l_wrist"]] == pts[13])
    with pytest.raises(ValueError):
        skeleton.from_h36m17(np.zeros((13, 3)))


def test_coco17_conversion():
    coco = np.zeros((17, 2))
    coco[5], coco[6] = [140, 100], [116, 100]  # l/r shoulder
    coco[11], coco[12] = [138, 160], [118, 160]  # l/r hip
    coco[0] = [128, 80]
    coco[1:5] = [[131, 76], [125, 76], [135, 78], [121, 78]]
    coco[9], coco[10] = [150, 150], [106, 150]
    ours = skeleton.from_coco17(coco)
    idx = skeleton.KEYPOINT_INDEX
    np.testing.assert_allclose(ours[idx["thorax"]], [128, 100])
    np.testing.assert_allclose(ours[idx["hip"]], [128, 160])
    np.testing.assert_allclose(ours[idx["spine"]], [128, 130])
    np.testing.assert_allclose(ours[idx["r_wrist"]], [106, 150])
    # Head top above the face centre (y=77) by 0.18 torso lengths (60 px).
    np.testing.assert_allclose(ours[idx["head"]], [128, 77 - 0.18 * 60])


def test_projection_roundtrip_and_jacobian():
    cam = Camera()
    rng = np.random.default_rng(0)
    p = rng.uniform([-0.8, -0.8, 0.6], [0.8, 0.8, 2.0], size=(50, 3))
    px = cam.project(p)
    np.testing.assert_allclose(cam.unproject(px, cam.depth(p)), p, atol=1e-12)
    jac = cam.project_jacobian(p)
    eps = 1e-6
    for i in range(3):
        dp = np.zeros(3)
        dp[i] = eps
        fd = (cam.project(p + dp) - cam.project(p - dp)) / (2 * eps)
        np.testing.assert_allclose(jac[:, :, i], fd, rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError):
        cam.project(np.array([0.0, -5.0, 1.3]))
    with pytest.raises(ValueError):
        Camera(width=0)


def test_camera_matches_the_mjcf_camera(agent):
    """Our projection equals a pinhole model built from MuJoCo's own camera pose and fovy."""
    m, d = agent.model, mujoco.MjData(agent.model)
    mujoco.mj_forward(m, d)
    cid = m.camera("canonical").id
    pos, rot = d.cam_xpos[cid], d.cam_xmat[cid].reshape(3, 3)
    f = 0.5 * agent.camera.height / np.tan(np.radians(m.cam_fovy[cid]) / 2)
    p = agent.landmarks(agent.rest_qpos())
    pc = (p - pos) @ rot
    u = agent.camera.width / 2 + f * pc[:, 0] / -pc[:, 2]
    v = agent.camera.height / 2 - f * pc[:, 1] / -pc[:, 2]
    np.testing.assert_allclose(agent.keypoints(agent.rest_qpos()), np.stack([u, v], 1), atol=1e-9)


def test_every_pose_in_range_is_inside_the_image(agent):
    rng = np.random.default_rng(1)
    q = rng.uniform(agent.lower, agent.upper, size=(5000, agent.num_dofs))
    corners = np.where(rng.random((5000, agent.num_dofs)) < 0.5, agent.lower, agent.upper)
    px = agent.keypoints(np.concatenate([q, corners]))
    assert px.min() > 5.0
    assert px[..., 0].max() < agent.camera.width - 5.0
    assert px[..., 1].max() < agent.camera.height - 5.0
    # The body is not tiny either: the rest pose spans a good part of the image height.
    rest = agent.keypoints(agent.rest_qpos())
    assert rest[:, 1].max() - rest[:, 1].min() > 60
