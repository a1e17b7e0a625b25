"""Keep a posture on the proxy body: the torques of a person holding still, or keeping the
trunk and head up while the arms hang.

The Reach policy moves the wrists; it was never asked to keep every joint where it is, and
left to hold a pose it drifts (the head by a third of a shoulder width in 10 s on a portrait).
Holding is a posture controller's job instead: computed-torque feedback towards a reference
pose ``q_ref``, with the desired joint accelerations

    qacc = omega² (q_ref - q) - 2 zeta omega qvel + omega³ / 4 * integral

turned into torques by the proxy body's exact discrete inverse dynamics (gravity, the passive
springs and damping, and the coupling between joints included). On MuJoCo physics the joints
then return to ``q_ref`` as a critically damped spring of ``omega`` rad/s (8: within 1 % of a
disturbance in 0.8 s); on the learned model, whose dynamics approximate the same body, the
feedback corrects what the approximation misses, and the integral of the error (``integral``,
rad·s, kept by the caller) takes out the steady offset its bias would leave (with omega = 8
the closed loop's poles lie at -11.4 and -2.3 ± 2.4j rad/s). Joints left out of ``joints`` get no
feedback: their accelerations are taken as zero when the others' torques are computed.
Torques are returned as actions, normalised by the actuators' limits and clipped to [-1, 1].
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from puba_env.agent import ProxyAgent

#: What letting go relaxes: the arms only (the trunk and neck keep their posture), or every
#: joint (a ragdoll).
RELAX_MODES = ("arms", "all")
#: Natural frequency (rad/s) and damping ratio of the posture feedback, and its integral
#: gain over omega cubed.
OMEGA = 8.0
ZETA = 1.0
INTEGRAL_SHARE = 0.25


def joint_groups(agent: ProxyAgent) -> tuple[np.ndarray, np.ndarray]:
    """(trunk and neck, arms): index arrays into the agent's DoFs (its actuators drive the
    DoFs one to one). The waist and neck joints are the trunk's; shoulders and elbows the arms'."""
    names = agent.dof_names
    trunk = [i for i, n in enumerate(names) if n.startswith(("waist", "neck"))]
    arms = [i for i, n in enumerate(names) if "shoulder" in n or "elbow" in n]
    if sorted(trunk + arms) != list(range(len(names))):
        raise ValueError(f"cannot split the proxy body's joints into trunk and arms: {names}")
    return np.array(trunk), np.array(arms)


class Posture:
    """Posture feedback on ``agent``: actions (num_dofs,) from the body's state."""

    def __init__(self, agent: ProxyAgent, omega: float = OMEGA, zeta: float = ZETA) -> None:
        import mujoco
        if not (np.isfinite(omega) and omega > 0 and np.isfinite(zeta) and zeta >= 0):
            raise ValueError(f"posture gains need omega > 0 and zeta >= 0, got {omega}, {zeta}")
        self.agent = agent
        self.omega, self.zeta = float(omega), float(zeta)
        self._data = mujoco.MjData(agent.model)
        self.trunk, self.arms = joint_groups(agent)

    def _inverse(self, q: np.ndarray, qvel: np.ndarray, qacc: np.ndarray) -> np.ndarray:
        import mujoco
        d = self._data
        d.qpos[:] = q
        d.qvel[:] = qvel
        d.qacc[:] = qacc
        mujoco.mj_inverse(self.agent.model, d)
        return d.qfrc_inverse.copy()

    def _action(self, torque: np.ndarray) -> np.ndarray:
        return np.clip(torque / self.agent.torque_limit, -1.0, 1.0)

    def holding(self, q: np.ndarray) -> np.ndarray:
        """The action that keeps the body at rest in pose q (gravity and springs balanced)."""
        q = np.asarray(q, np.float64)
        return self._action(self._inverse(q, np.zeros_like(q), np.zeros_like(q)))

    def action(self, q: np.ndarray, qvel: np.ndarray, q_ref: np.ndarray,
               joints: np.ndarray | None = None, integral: np.ndarray | None = None
               ) -> np.ndarray:
        """The action that brings ``joints`` (default: all) of a body at ``q``, ``qvel`` back
        to ``q_ref``, with ``integral`` the time integral of ``q_ref - q`` so far (rad·s;
        None: zero); the other entries are what holds them unaccelerated (callers replace
        them)."""
        q = np.asarray(q, np.float64)
        qvel = np.asarray(qvel, np.float64)
        q_ref = np.asarray(q_ref, np.float64)
        for name, v in (("q", q), ("qvel", qvel), ("q_ref", q_ref)):
            if v.shape != (self.agent.num_dofs,) or not np.all(np.isfinite(v)):
                raise ValueError(f"{name} must be {self.agent.num_dofs} finite numbers, got "
                                 f"shape {v.shape}")
        w = self.omega
        acc = w * w * (q_ref - q) - 2.0 * self.zeta * w * qvel
        if integral is not None:
            acc = acc + INTEGRAL_SHARE * w ** 3 * np.asarray(integral, np.float64)
        if joints is not None:
            keep = np.zeros(len(q), bool)
            keep[np.asarray(joints)] = True
            acc = np.where(keep, acc, 0.0)
        return self._action(self._inverse(q, qvel, acc))
