"""A first look at PUBA without any input: the proxy agent reaches and then goes limp.

It exercises the whole physical foundation in a few seconds (inverse kinematics to a 3D target,
exact inverse dynamics, forward simulation, projection to the canonical image) and prints what
happened, step by step, in pixels.
"""

from __future__ import annotations

import argparse

import numpy as np

from puba_env.agent import ProxyAgent
from puba_env.ik import InverseKinematics
from puba_env.inverse_dynamics import inverse_dynamics
from puba_env.simulation import Simulator
from puba_env.skeleton import KEYPOINT_INDEX, L_WRIST, R_WRIST


def minimum_jerk(q0: np.ndarray, q1: np.ndarray, steps: int) -> np.ndarray:
    """Joint path from q0 to q1 with the minimum-jerk time profile, (steps + 1, nq)."""
    s = np.linspace(0.0, 1.0, steps + 1)[:, None]
    return q0 + (q1 - q0) * (10 * s**3 - 15 * s**4 + 6 * s**5)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="puba-demo", allow_abbrev=False, description=__doc__)
    parser.add_argument("--reach-steps", type=int, default=40,
                        help="steps of 20 ms of the reach (default 40)")
    parser.add_argument("--drop-steps", type=int, default=25,
                        help="steps of 20 ms of the drop (default 25)")
    args = parser.parse_args(argv)

    agent = ProxyAgent()
    sim = Simulator(agent)
    q_rest = agent.rest_qpos()
    start_px = agent.keypoints(q_rest)
    print(f"proxy agent: {agent.num_dofs} DoFs, {agent.total_mass:.1f} kg above the pelvis, "
          f"canonical image {agent.camera.width}x{agent.camera.height} px")

    # Reach: right wrist out to the side at shoulder height, left wrist in front of the chest.
    target = agent.landmarks(q_rest)
    target[R_WRIST] = target[KEYPOINT_INDEX["r_shoulder"]] + np.array([-0.5, -0.1, 0.0])
    target[L_WRIST] = np.array([0.1, -0.35, 1.35])
    weights = np.zeros(len(target))
    weights[[R_WRIST, L_WRIST]] = 1.0
    ik = InverseKinematics(agent)
    q_goal = ik.solve(target, q_init=q_rest, weights=weights).qpos
    path = minimum_jerk(q_rest, q_goal, args.reach_steps)
    path = np.concatenate([path[:1], path, path[-1:].repeat(2, axis=0)])
    idyn = inverse_dynamics(agent, path)
    qs, vs = sim.simulate(idyn.qpos[0], idyn.qvel[0], idyn.torque)
    reach_px = agent.keypoints(qs)
    goal_px = agent.camera.project(target[[R_WRIST, L_WRIST]])
    print(f"reach: {args.reach_steps} steps of minimum-jerk motion, torques by inverse dynamics "
          f"(peak {np.abs(idyn.torque).max():.1f} N·m), replayed in MuJoCo")
    for t in range(0, len(qs), 10):
        print(f"  t={t:3d}  right wrist {reach_px[t, R_WRIST].round(1)}  "
              f"left wrist {reach_px[t, L_WRIST].round(1)}")
    err = np.linalg.norm(reach_px[-1, [R_WRIST, L_WRIST]] - goal_px, axis=1)
    print(f"  final wrist-to-target error: right {err[0]:.2f} px, left {err[1]:.2f} px")

    # Go limp: zero torque, gravity only.
    torques = np.zeros((args.drop_steps, agent.num_dofs))
    qd, _ = sim.simulate(qs[-1], np.zeros(agent.num_dofs), torques)
    drop_px = agent.keypoints(qd)
    print(f"passive: {args.drop_steps} steps with zero torque")
    for t in range(0, len(qd), 5):
        print(f"  t={t:3d}  right wrist {drop_px[t, R_WRIST].round(1)}  "
              f"left wrist {drop_px[t, L_WRIST].round(1)}")
    fall = drop_px[-1, [R_WRIST, L_WRIST], 1] - drop_px[0, [R_WRIST, L_WRIST], 1]
    print(f"  wrists fell by {fall[0]:.1f} px (right) and {fall[1]:.1f} px (left); "
          f"start pose wrists were at {start_px[[R_WRIST, L_WRIST]].round(1).tolist()}")
    sim.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
