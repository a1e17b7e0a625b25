"""The gap report's joint-limit figure: how often a torque presses MuJoCo's body into the end
of a joint's range."""

import numpy as np
import pytest

from puba_agents.baselines import ZeroTorque
from puba_agents.gap import BangBang, format_report, limit_press_rate, run


def _press(agent, r):
    return limit_press_rate(r, agent.lower, agent.upper, agent.torque_limit)


def test_bang_bang_presses_joints_into_their_limits_and_a_hanging_arm_does_not(agent):
    bang = run("Puba-Track-v0", BangBang(0), 16, seed=0, dynamics="mujoco")
    still = run("Puba-Track-v0", ZeroTorque(), 16, seed=0, dynamics="mujoco")
    assert _press(agent, bang) > 0.5
    # Without torque nothing presses, though straight elbows rest on their limits.
    q = still.qpos[:, 1:]
    assert ((q <= agent.lower + 1e-3) | (q >= agent.upper - 1e-3)).any(-1).mean() > 0.1
    assert _press(agent, still) == 0.0
    # By hand: a joint at an end (1 mrad) with the torque pushing on by > 10 % of its limit.
    q, tau, lim = bang.qpos[:, 1:], bang.torque, 0.1 * agent.torque_limit
    hand = (((q <= agent.lower + 1e-3) & (tau < -lim)) | ((q >= agent.upper - 1e-3)
                                                           & (tau > lim))).any(-1)
    assert _press(agent, bang) == pytest.approx(hand[bang.alive[:, 1:]].mean())


def test_a_learned_rollout_has_no_joint_angles_to_read(agent, tiny_model):
    r = run("Puba-Track-v0", ZeroTorque(), 2, seed=0, model_path=tiny_model)
    with pytest.raises(ValueError, match="MuJoCo rollout"):
        _press(agent, r)


def test_report_rows_show_the_limits_and_older_reports_still_format():
    rec = {k: {"success": 0.5, "wrist_l2": 9.0} for k in
           ("learned", "mujoco", "learned_push", "mujoco_push")}
    rec.update(closed_learned_replay_mujoco_px=1.0, closed_mujoco_replay_learned_px=2.0,
               closed_loops_px=1.5, bones_raw=0.0, bone_projection_rate=0.01, bones_mujoco=0.0)
    base = {"episodes": 4, "seed": 0, "policies": {"Puba-Reach-v0": dict(rec)},
            "open_loop": {"zero": 1.0}, "bones": {"zero": {"raw": 0, "mujoco": 0,
                                                           "projection_rate": 0}},
            "push": {"learned": {"thorax_t30": 1, "thorax_max": 2},
                     "mujoco": {"thorax_t30": 1, "thorax_max": 2}, "ratio_t30": 1.0}}
    old = format_report(base)
    assert "pressed into its limit |" not in old.split("open-loop")[0]
    assert "| zero | 1.00 px | 0.00 % / 0.00 % | 0.00 % | — |" in old
    base["policies"]["Puba-Reach-v0"]["limit_press_mujoco"] = 0.718
    base["limit_press"] = {"zero": 0.0}
    new = format_report(base)
    assert "| Reach: steps with a joint pressed into its limit | — | 71.8 % |" in new
    assert "| zero | 1.00 px | 0.00 % / 0.00 % | 0.00 % | 0.0 % |" in new
