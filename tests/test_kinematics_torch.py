"""TorchKinematics: MuJoCo's keypoints, with gradients."""

import numpy as np
import torch

from puba_env.kinematics import TorchKinematics


def test_equals_mujoco_over_the_joint_ranges(agent):
    fk = TorchKinematics(agent)
    q = np.random.default_rng(0).uniform(agent.lower, agent.upper, (300, agent.num_dofs))
    np.testing.assert_allclose(fk(torch.tensor(q)).numpy(), agent.keypoints(q), atol=1e-9)
    np.testing.assert_allclose(fk.landmarks(torch.tensor(q[:7])).numpy(),
                               agent.landmarks(q[:7]), atol=1e-12)
    # Leading dimensions are kept.
    assert fk(torch.tensor(q.reshape(3, 100, -1))).shape == (3, 100, 13, 2)


def test_gradient_is_mujocos_jacobian_through_the_camera(agent):
    """d keypoints / d q by autograd against central differences of MuJoCo's kinematics."""
    fk = TorchKinematics(agent)
    q0 = agent.rest_qpos() + 0.2
    jac = torch.autograd.functional.jacobian(fk, torch.tensor(q0)).numpy()  # (13, 2, 14)
    eps = 1e-6
    for j in range(agent.num_dofs):
        dq = np.zeros_like(q0)
        dq[j] = eps
        num = (agent.keypoints(q0 + dq) - agent.keypoints(q0 - dq)) / (2 * eps)
        np.testing.assert_allclose(jac[..., j], num, atol=1e-4)
    assert np.abs(jac).max() > 10  # px per rad: the arms move in the image


def test_wrong_width_is_refused(agent):
    import pytest
    with pytest.raises(ValueError, match="14 joint angles"):
        TorchKinematics(agent)(torch.zeros(3, 13, dtype=torch.float64))
