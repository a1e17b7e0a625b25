"""Real-world BVH rigs: naming families, rigs whose zero pose is no real pose, faithful
retargeting (head facing, handedness, shoulders under a high neck), smooth resampling, the
per-clip report, and the error messages a user sees.

Every BVH file is written here from a skeleton with world-aligned joint frames and known
motion; a rig's own joint frames ("joint orients") can be set, which rewrites offsets and
channel values the way exporters from Maya-style rigs do, leaving the world motion the same.
"""

from __future__ import annotations

import io
import json
import pickle
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from puba_env.agent import FPS
from puba_env.datagen import cli as data_cli
from puba_env.mocap import (FAMILIES, MocapClip, MocapError, fit_clip, load_bvh, load_h36m_npz,
                            name_keys, resample)
from puba_env.mocap.report import dataset_reports
from puba_env.skeleton import KEYPOINT_INDEX as KI

# A Bandai-Namco-style research rig: cm, Y up, facing +z, person's left +x; the neck joint sits
# 4 cm above the shoulder joints, clavicles ("Shoulder_L") between chest and upper arms.
# (name, parent, offset cm)
RIG = [
    ("Hips", None, (0.0, 0.0, 0.0)),
    ("UpperLeg_L", "Hips", (10.0, -5.0, 0.0)),
    ("LowerLeg_L", "UpperLeg_L", (0.0, -42.0, 0.0)),
    ("Foot_L", "LowerLeg_L", (0.0, -40.0, 0.0)),
    ("UpperLeg_R", "Hips", (-10.0, -5.0, 0.0)),
    ("LowerLeg_R", "UpperLeg_R", (0.0, -42.0, 0.0)),
    ("Foot_R", "LowerLeg_R", (0.0, -40.0, 0.0)),
    ("Spine", "Hips", (0.0, 12.0, 0.0)),
    ("Chest", "Spine", (0.0, 22.0, 0.0)),
    ("Neck", "Chest", (0.0, 19.0, 0.0)),
    ("Head", "Neck", (0.0, 9.0, 1.0)),
    ("Head/End Site", "Head", (0.0, 14.0, 1.0)),
    ("Shoulder_L", "Chest", (3.0, 15.0, 0.0)),
    ("UpperArm_L", "Shoulder_L", (14.0, 0.0, 0.0)),
    ("LowerArm_L", "UpperArm_L", (0.0, -28.0, 0.0)),
    ("Hand_L", "LowerArm_L", (0.0, -25.0, 0.0)),
    ("Hand_L/End Site", "Hand_L", (0.0, -8.0, 0.0)),
    ("Shoulder_R", "Chest", (-3.0, 15.0, 0.0)),
    ("UpperArm_R", "Shoulder_R", (-14.0, 0.0, 0.0)),
    ("LowerArm_R", "UpperArm_R", (0.0, -28.0, 0.0)),
    ("Hand_R", "LowerArm_R", (0.0, -25.0, 0.0)),
    ("Hand_R/End Site", "Hand_R", (0.0, -8.0, 0.0)),
]
ORDER = "ZXY"  # channel order of every joint

# Our keypoint -> the joint of RIG that is it (head: the head's End Site).
KEYPOINT_JOINT = {"hip": "Hips", "l_hip": "UpperLeg_L", "r_hip": "UpperLeg_R", "thorax": "Neck",
                  "head": "Head/End Site", "l_shoulder": "UpperArm_L",
                  "l_elbow": "LowerArm_L", "l_wrist": "Hand_L", "r_shoulder": "UpperArm_R",
                  "r_elbow": "LowerArm_R", "r_wrist": "Hand_R"}

# Each family's names for RIG's joints (joints not listed keep RIG's name).
FAMILY_NAMES: dict[str, dict[str, str]] = {
    "cmu": {"UpperLeg_L": "LeftUpLeg", "LowerLeg_L": "LeftLeg", "Foot_L": "LeftFoot",
            "UpperLeg_R": "RightUpLeg", "LowerLeg_R": "RightLeg", "Foot_R": "RightFoot",
            "Chest": "Spine1", "Shoulder_L": "LeftShoulder", "UpperArm_L": "LeftArm",
            "LowerArm_L": "LeftForeArm", "Hand_L": "LeftHand", "Shoulder_R": "RightShoulder",
            "UpperArm_R": "RightArm", "LowerArm_R": "RightForeArm", "Hand_R": "RightHand"},
    "mixamo": {},  # the CMU names with a "mixamorig:" namespace, below
    "unity": {},  # RIG's own names: UpperArm_L, LowerArm_L, Hand_L, UpperLeg_L
    "unity humanoid": {"UpperLeg_L": "LeftUpperLeg", "UpperLeg_R": "RightUpperLeg",
                       "UpperArm_L": "LeftUpperArm", "LowerArm_L": "LeftLowerArm",
                       "Hand_L": "LeftHand", "UpperArm_R": "RightUpperArm",
                       "LowerArm_R": "RightLowerArm", "Hand_R": "RightHand"},
    "unity, odd case and separators": {"UpperLeg_L": "upperleg.l", "UpperLeg_R": "UPPERLEG-R",
                                       "UpperArm_L": "upper_arm_l", "LowerArm_L": "Lower Arm L",
                                       "Hand_L": "hand_l", "UpperArm_R": "UpperArm.R",
                                       "LowerArm_R": "lowerArm_r", "Hand_R": "HAND_R",
                                       "Hips": "HIPS", "Neck": "neck"},
    "biped": {"Hips": "Bip01 Pelvis", "UpperLeg_L": "Bip01 L Thigh",
              "LowerLeg_L": "Bip01 L Calf", "UpperLeg_R": "Bip01 R Thigh",
              "LowerLeg_R": "Bip01 R Calf", "Spine": "Bip01 Spine", "Chest": "Bip01 Spine1",
              "Neck": "Bip01 Neck", "Head": "Bip01 Head", "Shoulder_L": "Bip01 L Clavicle",
              "UpperArm_L": "Bip01 L UpperArm", "LowerArm_L": "Bip01 L Forearm",
              "Hand_L": "Bip01 L Hand", "Shoulder_R": "Bip01 R Clavicle",
              "UpperArm_R": "Bip01 R UpperArm", "LowerArm_R": "Bip01 R Forearm",
              "Hand_R": "Bip01 R Hand"},
    "rokoko": {"UpperLeg_L": "LeftThigh", "LowerLeg_L": "LeftShin", "UpperLeg_R": "RightThigh",
               "LowerLeg_R": "RightShin", "Chest": "Spine4", "Shoulder_L": "LeftShoulder",
               "UpperArm_L": "LeftArm", "LowerArm_L": "LeftForeArm", "Hand_L": "LeftHand",
               "Shoulder_R": "RightShoulder", "UpperArm_R": "RightArm",
               "LowerArm_R": "RightForeArm", "Hand_R": "RightHand"},
    "unreal": {"Hips": "pelvis", "UpperLeg_L": "thigh_l", "LowerLeg_L": "calf_l",
               "UpperLeg_R": "thigh_r", "LowerLeg_R": "calf_r", "Spine": "spine_01",
               "Chest": "spine_02", "Neck": "neck_01", "Head": "head",
               "Shoulder_L": "clavicle_l", "UpperArm_L": "upperarm_l",
               "LowerArm_L": "lowerarm_l", "Hand_L": "hand_l", "Shoulder_R": "clavicle_r",
               "UpperArm_R": "upperarm_r", "LowerArm_R": "lowerarm_r", "Hand_R": "hand_r"},
    "motive": {"Hips": "Hip", "UpperLeg_L": "LThigh", "LowerLeg_L": "LShin",
               "UpperLeg_R": "RThigh", "LowerLeg_R": "RShin", "Spine": "Ab",
               "Shoulder_L": "LShoulder", "UpperArm_L": "LUArm", "LowerArm_L": "LFArm",
               "Hand_L": "LHand", "Shoulder_R": "RShoulder", "UpperArm_R": "RUArm",
               "LowerArm_R": "RFArm", "Hand_R": "RHand"},
    "smpl": {"Hips": "Pelvis", "UpperLeg_L": "L_Hip", "LowerLeg_L": "L_Knee",
             "UpperLeg_R": "R_Hip", "LowerLeg_R": "R_Knee", "Spine": "Spine1",
             "Chest": "Spine3", "Shoulder_L": "L_Collar", "UpperArm_L": "L_Shoulder",
             "LowerArm_L": "L_Elbow", "Hand_L": "L_Wrist", "Shoulder_R": "R_Collar",
             "UpperArm_R": "R_Shoulder", "LowerArm_R": "R_Elbow", "Hand_R": "R_Wrist"},
}
FAMILY_NAMES["mixamo"] = {n: "mixamorig:" + FAMILY_NAMES["cmu"].get(n, n) for n, _, _ in RIG
                          if not n.endswith("End Site")}
EXPECTED_FAMILY = {"mixamo": "cmu", "unity humanoid": "unity",
                   "unity, odd case and separators": "unity"}


def rot(axis: str, deg) -> np.ndarray:
    deg = np.asarray(deg, dtype=float)
    if len(axis) == 1 and deg.ndim == 1:
        deg = deg[:, None]
    return Rotation.from_euler(axis, deg, degrees=True).as_matrix()


def wave_motion(n: int, fps: float, head_yaw: float = 0.0, hz: float = 1.25,
                swing_deg: float = 25.0) -> dict[str, np.ndarray]:
    """Local rotations (n, 3, 3) in world-aligned joint frames: the right hand waves (upper
    arm raised sideways, forearm up and swinging side to side `hz` times a second), the left
    arm hangs, the body sways a little on its hips (30 degrees heading), the head turns by
    `head_yaw` relative to the chest, about its own up axis (positive: to the person's left)."""
    t = np.arange(n) / fps
    swing = swing_deg * np.sin(2 * np.pi * hz * t)
    return {
        "Hips": rot("y", 30.0 + 5.0 * np.sin(2 * np.pi * 0.3 * t)),
        "Spine": rot("x", 4.0 + 2.0 * np.sin(2 * np.pi * 0.5 * t)),
        # Upper arm abducted 80 deg (-z turns the right arm, hanging along -y, towards -x,
        # the person's right); the forearm tilted 20 deg forward and turned up by 90 deg in
        # the frontal plane, then swinging about that.
        "UpperArm_R": rot("z", np.full(n, -80.0)),
        "LowerArm_R": np.einsum("nij,njk->nik", rot("z", -90.0 + swing),
                                rot("x", np.full(n, -20.0))),
        "UpperArm_L": rot("z", np.full(n, 8.0)),
        "LowerArm_L": rot("x", np.full(n, -15.0)),
        "Neck": rot("y", np.full(n, head_yaw)),
    }


def root_track(n: int) -> np.ndarray:
    return np.stack([np.linspace(0, 20, n), np.full(n, 95.0), np.linspace(0, -10, n)], axis=1)


def world_fk(local: dict[str, np.ndarray], root: np.ndarray) -> dict[str, np.ndarray]:
    """World positions (n, 3) cm, Y up, of every node, world-aligned frames."""
    n = root.shape[0]
    eye = np.broadcast_to(np.eye(3), (n, 3, 3))
    R, P = {}, {}
    for name, parent, off in RIG:
        L = local.get(name, eye)
        if parent is None:
            R[name], P[name] = L, root
        else:
            P[name] = P[parent] + R[parent] @ np.asarray(off)
            R[name] = R[parent] @ L
    return P


def y_up_cm_to_z_up_m(p: np.ndarray) -> np.ndarray:
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1) / 100.0


def write_rig(path: Path, local: dict[str, np.ndarray], root: np.ndarray, fps: float = 30.0,
              names: dict[str, str] | None = None,
              orients: dict[str, np.ndarray] | None = None,
              frame_time: str | None = None) -> Path:
    """Write RIG as BVH. `orients[j]` is joint j's own frame in the world-aligned one: the
    file's offsets are O_parent^T offset, its channels the Euler angles of
    O_parent^T L O_j (root: L O_root), so the zero pose changes but the motion does not."""
    names = names or {}
    orients = orients or {}
    n = root.shape[0]
    eye = np.eye(3)
    children: dict[str | None, list[tuple[str, tuple]]] = {}
    for name, parent, off in RIG:
        children.setdefault(parent, []).append((name, off))
    lines, cols = ["HIERARCHY"], []

    def emit(name: str, parent: str | None, off, depth: int) -> None:
        pad = "\t" * depth
        o_par = orients.get(parent, eye) if parent else eye
        off_file = o_par.T @ np.asarray(off, dtype=float)
        if name.endswith("/End Site"):
            lines.extend([pad + "End Site", pad + "{",
                          pad + "\tOFFSET " + " ".join(f"{x:.6f}" for x in off_file), pad + "}"])
            return
        lines.append(pad + ("ROOT " if parent is None else "JOINT ") + names.get(name, name))
        lines.append(pad + "{")
        lines.append(pad + "\tOFFSET " + " ".join(f"{x:.6f}" for x in off_file))
        L = local.get(name, np.broadcast_to(eye, (n, 3, 3)))
        L_file = (o_par.T @ L @ orients.get(name, eye))
        with warnings.catch_warnings():
            # Right-angle joint frames hit gimbal lock; the angles still give the rotation.
            warnings.simplefilter("ignore", UserWarning)
            ang = Rotation.from_matrix(L_file).as_euler(ORDER, degrees=True)
        chans = " ".join(a + "rotation" for a in ORDER)
        if parent is None:
            lines.append(pad + "\tCHANNELS 6 Xposition Yposition Zposition " + chans)
            cols.extend(root.T)
        else:
            lines.append(pad + "\tCHANNELS 3 " + chans)
        cols.extend(ang.T)
        for child, coff in children.get(name, []):
            emit(child, name, coff, depth + 1)
        lines.append(pad + "}")

    emit("Hips", None, RIG[0][2], 0)
    data = np.stack(cols, axis=1)
    lines += ["MOTION", f"Frames: {n}",
              f"Frame Time: {frame_time if frame_time is not None else f'{1.0 / fps:.8f}'}"]
    lines += [" ".join(f"{x:.6f}" for x in row) for row in data]
    path.write_text("\n".join(lines) + "\n")
    return path


def scrambled_orients(seed: int, right_angles: bool) -> dict[str, np.ndarray]:
    """Own frames for every joint: random rotations, or random multiples of 90 degrees."""
    rng = np.random.default_rng(seed)
    out = {}
    for name, _, _ in RIG:
        if name.endswith("End Site"):
            continue
        if right_angles:
            out[name] = rot("zxy", rng.integers(0, 4, size=3) * 90.0)
        else:
            out[name] = Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
    return out


N, FPS_IN = 91, 30.0  # three seconds at 30 FPS


@pytest.fixture(scope="module")
def truth() -> dict[str, np.ndarray]:
    return {k: y_up_cm_to_z_up_m(v) for k, v in world_fk(wave_motion(N, FPS_IN),
                                                        root_track(N)).items()}


# -- naming families ---------------------------------------------------------------------------

@pytest.mark.parametrize("label", list(FAMILY_NAMES))
def test_every_naming_family_is_detected(tmp_path, truth, label):
    names = FAMILY_NAMES[label]
    path = write_rig(tmp_path / "clip.bvh", wave_motion(N, FPS_IN), root_track(N), names=names)
    clip = load_bvh(path)
    assert clip.info["family"] == EXPECTED_FAMILY.get(label, label)
    for kp, joint in KEYPOINT_JOINT.items():
        np.testing.assert_allclose(clip.positions[:, KI[kp]], truth[joint], atol=1e-5,
                                   err_msg=f"{label}: {kp}")
        if not joint.endswith("End Site"):
            assert clip.info["joints"][kp] == names.get(joint, joint)


def test_name_parsing_is_case_and_separator_insensitive():
    for name in ("LowerArm_L", "lowerarm.l", "LOWERARM-L", "LeftLowerArm", "leftlowerarm",
                 "L LowerArm", "Lower_Arm_Left", "mixamorig:LeftLowerArm", "Bip01 L LowerArm"):
        assert ("l", "lowerarm") in name_keys(name), name
    assert ("r", "uarm") in name_keys("RUArm")
    assert ("", "head/end") in name_keys("Head/End Site")
    assert set(FAMILIES) >= {"cmu", "unity", "rokoko", "biped", "unreal", "smpl"}


def test_undetected_rig_lists_its_joints_and_an_example_map(tmp_path, truth):
    odd = {"UpperArm_L": "arm_up_lf", "LowerArm_L": "arm_lo_lf", "Hand_L": "paw_lf"}
    path = write_rig(tmp_path / "odd.bvh", wave_motion(N, FPS_IN), root_track(N), names=odd)
    with pytest.raises(MocapError) as err:
        load_bvh(path)
    msg = str(err.value)
    assert "odd.bvh" in msg and "l_shoulder, l_elbow, l_wrist" in msg
    assert "arm_up_lf" in msg and "paw_lf" in msg and "Shoulder_R" in msg  # the rig's joints
    assert '"l_wrist": "LeftHand"' in msg and "--joint-map" in msg  # an example map
    jmap = {"l_shoulder": "arm_up_lf", "l_elbow": "arm_lo_lf", "l_wrist": "paw_lf"}
    clip = load_bvh(path, jmap)
    np.testing.assert_allclose(clip.positions[:, KI["l_wrist"]], truth["Hand_L"], atol=1e-5)


def test_cli_joint_map_file(tmp_path, capsys):
    d = tmp_path / "clips"
    d.mkdir()
    write_rig(d / "a_plain.bvh", wave_motion(N, FPS_IN), root_track(N))
    write_rig(d / "odd.bvh", wave_motion(N, FPS_IN), root_track(N),
              names={"Hand_L": "paw_lf", "Hand_R": "paw_rt"})
    out = tmp_path / "ds"
    base = ["generate", "--frames", "0", "--bvh", str(d), "--out", str(out), "--quiet"]
    assert data_cli.main(base) == 1
    err = capsys.readouterr().err
    assert "odd.bvh" in err and "paw_lf" in err and "kept" in err
    first = out / "shard_00000.npz"
    stamp = first.stat().st_mtime_ns
    bad = tmp_path / "bad.json"
    bad.write_text('{\n "l_wrist": "paw_lf",\n}\n')
    assert data_cli.main(base + ["--joint-map", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "bad.json: line 3: not valid JSON" in err
    wrong = tmp_path / "wrong.json"
    wrong.write_text(json.dumps({"left_wrist": "paw_lf"}))
    assert data_cli.main(base + ["--joint-map", str(wrong)]) == 2
    assert "wrong.json" in capsys.readouterr().err
    good = tmp_path / "map.json"
    good.write_text(json.dumps({"l_wrist": "paw_lf", "r_wrist": "paw_rt"}))
    assert data_cli.main(base + ["--joint-map", str(good)]) == 0  # resumes after a_plain
    assert first.stat().st_mtime_ns == stamp
    printed = capsys.readouterr().out
    assert "| odd |" in printed and "| a_plain |" in printed and "IK mean / max" in printed
    plain, odd = dataset_reports(out)
    assert plain.info["family"] == "unity" and odd.info["family"] == "unity+joint map"
    assert odd.info["joints"]["l_wrist"] == "paw_lf"


# -- rigs whose zero pose is no real pose -------------------------------------------------------

@pytest.mark.parametrize("right_angles", [True, False])
def test_joint_orients_change_nothing_but_the_file(tmp_path, truth, right_angles):
    orients = scrambled_orients(7, right_angles)
    path = write_rig(tmp_path / "o.bvh", wave_motion(N, FPS_IN), root_track(N), orients=orients)
    clip = load_bvh(path)
    for kp, joint in KEYPOINT_JOINT.items():
        np.testing.assert_allclose(clip.positions[:, KI[kp]], truth[joint], atol=1e-5,
                                   err_msg=kp)
    # The face: in front of the neck, towards where the head points (heading 30 deg + sway).
    plain = load_bvh(write_rig(tmp_path / "p.bvh", wave_motion(N, FPS_IN), root_track(N)))
    np.testing.assert_allclose(clip.positions[:, KI["nose"]], plain.positions[:, KI["nose"]],
                               atol=2e-3)


def _neck_yaw_deg(agent, q):
    return np.degrees(q[:, agent.dof_index("neck_yaw")])


@pytest.mark.parametrize("orients", [None, "right angles", "random"])
def test_head_looking_ahead_gives_zero_neck_yaw(tmp_path, agent, orients):
    o = None if orients is None else scrambled_orients(3, orients == "right angles")
    path = write_rig(tmp_path / "ahead.bvh", wave_motion(N, FPS_IN), root_track(N), orients=o)
    fit = fit_clip(load_bvh(path), agent)
    yaw = _neck_yaw_deg(agent, fit.qpos)
    assert np.abs(yaw).max() < 3.0, yaw
    assert np.abs(np.degrees(fit.qpos[:, agent.dof_index("waist_twist")])).max() < 3.0
    # Shoulders matched although the rig's neck sits 4 cm above them; the target is met.
    mm = fit.error * 1000
    assert mm[:, [KI["l_shoulder"], KI["r_shoulder"]]].max() < 5.0
    assert mm[:, 3:].mean() < 15.0


@pytest.mark.parametrize("orients", [None, "right angles"])
def test_head_turned_left_stays_turned(tmp_path, agent, orients):
    """A head turned 25 deg left all clip long: the rig's own head axes say so."""
    o = None if orients is None else scrambled_orients(5, True)
    path = write_rig(tmp_path / "left.bvh", wave_motion(N, FPS_IN, head_yaw=25.0),
                     root_track(N), orients=o)
    clip = load_bvh(path)
    assert clip.info["head_forward_axis"] != "calibrated"
    yaw = _neck_yaw_deg(agent, fit_clip(clip, agent).qpos)
    np.testing.assert_allclose(yaw, 25.0, atol=3.0)


def test_right_hand_wave_moves_the_agents_right_wrist(tmp_path, agent):
    path = write_rig(tmp_path / "wave.bvh", wave_motion(N, FPS_IN), root_track(N))
    fit = fit_clip(load_bvh(path), agent)
    lm = agent.landmarks(fit.qpos)
    r, l = lm[:, KI["r_wrist"]], lm[:, KI["l_wrist"]]
    # The person's right is the agent's -x: the waving wrist is out there, above the elbow,
    # swinging sideways by tens of centimetres; the left wrist hangs still by the left hip.
    assert np.all(r[:, 0] < lm[:, KI["r_shoulder"], 0])
    assert np.all(r[:, 2] > lm[:, KI["r_elbow"], 2] + 0.1)
    assert np.ptp(r[:, 0]) > 0.15
    assert np.ptp(l, axis=0).max() < 0.05 and np.all(l[:, 0] > 0.1)
    assert fit.error[:, 3:].mean() * 1000 < 15.0


# -- resampling --------------------------------------------------------------------------------

def test_cubic_resampling_is_smooth_where_linear_kinks():
    t30 = np.arange(91) / 30.0
    x = np.sin(2 * np.pi * 1.3 * t30)[:, None]
    t50 = np.arange(151) / 50.0
    acc_true = -(2 * np.pi * 1.3) ** 2 * np.sin(2 * np.pi * 1.3 * t50)
    dt = 1 / 50.0
    results = {}
    for kind in ("cubic", "linear"):
        y = resample(x, 30.0, 50.0, kind=kind)[:, 0]
        assert y.shape == (151,)
        acc = np.diff(y, 2) / dt ** 2
        results[kind] = np.abs(acc - acc_true[1:-1])[5:-5].max() / np.abs(acc_true).max()
    assert results["cubic"] < 0.05  # accelerations follow the motion
    assert results["linear"] > 0.5  # kinks: accelerations jump at every source frame
    np.testing.assert_allclose(resample(x, 30.0, 50.0)[::5, 0], x[::3, 0], atol=1e-12)


def test_cubic_resampling_gives_smooth_torques_within_limits(tmp_path, agent):
    """A brisk wave (2.5 Hz) at 30 FPS: the torques of the cubic resampling are smooth and
    within every limit; linear resampling's jump at every source frame."""
    from puba_env.inverse_dynamics import inverse_dynamics
    path = write_rig(tmp_path / "wave.bvh", wave_motion(N, FPS_IN, hz=2.5, swing_deg=30.0),
                     root_track(N))
    clip = load_bvh(path)
    peak, rough = {}, {}
    for kind in ("cubic", "linear"):
        pos = resample(clip.positions, clip.fps, FPS, kind=kind)
        q = fit_clip(MocapClip("w", FPS, pos, "w"), agent).qpos
        q = np.clip(q, agent.lower + 1e-6, agent.upper - 1e-6)
        torque = inverse_dynamics(agent, q).torque
        peak[kind] = np.max(np.abs(torque) / agent.torque_limit)
        rough[kind] = np.abs(np.diff(torque, 2, axis=0)).mean()
    assert peak["cubic"] < 0.9, peak
    assert rough["linear"] > 5 * rough["cubic"], rough


# -- datasets of one's own clips, reports, errors -----------------------------------------------

def test_own_clips_dataset_report_and_eval(tmp_path, tiny_model, capsys):
    from puba_env.dataset import load_dataset
    from puba_env.dynamics import cli as dyn_cli
    d = tmp_path / "clips"
    d.mkdir()
    write_rig(d / "a_wave.BVH", wave_motion(N, FPS_IN), root_track(N))
    write_rig(d / "b_second.bvh", wave_motion(31, FPS_IN), root_track(31))  # 1 s
    write_rig(d / "c_blink.bvh", wave_motion(2, FPS_IN), root_track(2))  # 2 frames
    out = tmp_path / "ds"
    assert data_cli.main(["generate", "--frames", "0", "--bvh", str(d), "--out", str(out),
                          "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "| a_wave |" in printed and "| c_blink |" in printed and "skipped: too short" in printed
    assert "IK error per keypoint" in printed and "| clip | spine | thorax |" in printed
    ds = load_dataset(out)
    assert set(np.unique(ds["family"])) == {ds.stats["families"].index("bvh")}
    assert ds.stats["config"]["frames"] == 0
    reports = {r.name: r for r in dataset_reports(out)}
    a = reports["a_wave"]
    assert (a.frames_in, a.fps_in, a.frames_50fps) == (91, 30.0, 151)
    assert a.frames_kept == 150 and a.frames_cut["first frame (no velocity)"] == 1
    assert a.torque_violations == [] and a.ik_mean_mm < 15.0
    assert set(a.ik_error_mm) >= {"r_wrist", "nose"} and a.ik_error_mm["r_wrist"]["max"] >= 0
    assert reports["b_second"].frames_kept > 40
    assert reports["c_blink"].skipped and reports["c_blink"].frames_kept == 0
    # Augmentation came along: noise and smooth random torques from the user's clips.
    from puba_env.dataset import SOURCES
    assert {SOURCES.index(s) for s in ("mocap", "noise", "ou")} <= set(
        np.unique(ds["source"]).tolist())
    mocap = ds["source"] == 0
    assert set(np.unique(ds["episode"][mocap])) == set(a.episodes + reports["b_second"].episodes)

    assert dyn_cli.main(["eval", "--model-path", str(tiny_model), "--data", str(out),
                         "--split", "all", "--out", str(tmp_path / "eval")]) == 0
    table = capsys.readouterr().out
    saved = json.loads((tmp_path / "eval" / "ablation.json").read_text())
    assert [c["clip"] for c in saved["clips"]] == ["a_wave", "b_second", "c_blink"]
    assert saved["clips"][0]["models"]["gru"]["mean_l2"] > 0
    row = next(line for line in table.splitlines() if line.startswith("| a_wave |"))
    assert "| 150 | 2 |" in row  # 150 frames: 50-step windows from frames 0 and 50
    assert "too short for one 50-step window" in next(
        line for line in table.splitlines() if line.startswith("| b_second |"))
    assert "skipped at generation" in next(
        line for line in table.splitlines() if line.startswith("| c_blink |"))


def test_evaluate_bvh_dir_scores_each_clip(tmp_path, tiny_model):
    from puba_env.dynamics.evaluate import evaluate_bvh_dir
    d = tmp_path / "clips"
    d.mkdir()
    write_rig(d / "wave.bvh", wave_motion(N, FPS_IN), root_track(N))
    lines: list[str] = []
    report = evaluate_bvh_dir(d, tmp_path / "work", model=tiny_model, log=lines.append)
    (row,) = report["clips"]
    assert row["clip"] == "wave" and row["windows"] == 2
    assert np.isfinite(row["models"]["gru"]["mean_l2"])
    assert any(line.startswith("| wave | 150 | 2 |") for text in lines
               for line in text.splitlines())


def test_clip_report_names_the_torque_violation_and_cuts_only_it(tmp_path, agent):
    from puba_env.datagen.pipeline import GenerateConfig, ShardBuilder, mocap_clip_episodes
    from puba_env.ik import InverseKinematics
    from puba_env.simulation import Simulator
    local = wave_motion(N, FPS_IN)
    # A glitch: the left forearm snaps up for one frame, as a marker swap does.
    glitch = local["LowerArm_L"].copy()
    glitch[45] = rot("x", -120.0)
    local["LowerArm_L"] = glitch
    clip = load_bvh(write_rig(tmp_path / "glitch.bvh", local, root_track(N)))
    sim = Simulator(agent)
    builder = ShardBuilder(agent, sim, GenerateConfig(frames=1), np.ones(agent.num_dofs),
                           np.random.default_rng(0))
    eps, rep = mocap_clip_episodes(builder, clip, InverseKinematics(agent, restarts=8), 0, 0)
    sim.close()
    dofs = {v["dof"]: v for v in rep.torque_violations}
    assert "l_elbow" in dofs and dofs["l_elbow"]["max_ratio"] > 1.0
    assert dofs["l_elbow"]["max_over_nm"] > 0 and 1 <= dofs["l_elbow"]["frames"] <= 8
    cut = rep.transitions_cut["torque over the limit"]
    assert 1 <= cut <= 8
    # Only the violating transitions are lost: nearly every frame is kept.
    assert rep.frames_kept >= rep.frames_50fps - 1 - cut
    assert sum(len(e) for e in eps) == rep.frames_kept and len(eps) >= 2


@pytest.mark.parametrize("edit, message", [
    (lambda ls: ls[:-N] + ls[-N:][:1], r"short\.bvh: truncated: the header says 91 frames"),
    (lambda ls: [("Frame Time: 1e-9" if x.startswith("Frame Time") else x) for x in ls],
     r"short\.bvh: line \d+: frame time 1e-09 s \(1e\+09 FPS\) is not a plausible"),
    (lambda ls: [("Frame Time: 12" if x.startswith("Frame Time") else x) for x in ls],
     r"short\.bvh: line \d+: frame time 12 s"),
    (lambda ls: ls[:-1] + [" ".join(["inf"] + ls[-1].split()[1:])],
     r"short\.bvh: line \d+: NaN or infinite"),
    (lambda ls: ls[:-1] + [" ".join(["1e308"] * 3 + ls[-1].split()[3:])],
     r"short\.bvh: line \d+: frame 90: joint positions beyond 1e\+09 file units"),
])
def test_error_messages_name_file_and_line(tmp_path, edit, message):
    good = write_rig(tmp_path / "good.bvh", wave_motion(N, FPS_IN), root_track(N))
    path = tmp_path / "short.bvh"
    path.write_text("\n".join(edit(good.read_text().splitlines())) + "\n")
    with pytest.raises(MocapError, match=message):
        load_bvh(path)


def test_too_short_clip_names_the_file_when_retargeted(tmp_path, agent):
    from puba_env.mocap import retarget_to_agent
    clip = load_bvh(write_rig(tmp_path / "blink.bvh", wave_motion(2, FPS_IN), root_track(2)))
    with pytest.raises(MocapError, match=r"blink\.bvh: blink: too short: 2 frames at 30 FPS"):
        retarget_to_agent(clip, agent)


# -- Human3.6M: no code runs while loading ------------------------------------------------------

class _Payload:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        import os
        return (os.mkdir, (str(self.marker),))


def test_h36m_crafted_pickle_is_refused_without_running(tmp_path):
    marker = tmp_path / "pwned"
    evil = np.empty((), dtype=object)
    evil[()] = {"S1": {"Directions 1": _Payload(marker)}}
    path = tmp_path / "data_3d_h36m.npz"
    np.savez(path, positions_3d=evil)
    with pytest.raises(MocapError, match=r"data_3d_h36m\.npz: positions_3d: refused to load: "
                                         r"the pickle asks for (posix|os|nt)\.mkdir"):
        load_h36m_npz(path)
    assert not marker.exists()


def test_h36m_without_the_action_classes_is_an_error(tmp_path, capsys):
    path = tmp_path / "walks.npz"
    np.savez(path, positions_3d={"S1": {"Walking 1": np.zeros((9, 32, 3), np.float32)}})
    assert data_cli.main(["generate", "--frames", "0", "--h36m", str(path), "--out",
                          str(tmp_path / "ds"), "--quiet"]) == 1
    assert "walks.npz: no clips of the action classes Directions" in capsys.readouterr().err


def test_h36m_numpy1_protocol2_pickle_loads(tmp_path):
    """The common file was written by numpy 1.x: protocol 2, numpy.core module names."""
    import zipfile
    arr = np.arange(4 * 32 * 3, dtype=np.float32).reshape(4, 32, 3)
    obj = np.empty((), dtype=object)
    obj[()] = {"S1": {"Greeting": arr, "Walking": arr[:2]}}
    raw = pickle.dumps(obj, protocol=2).replace(b"numpy._core.", b"numpy.core.")
    assert b"numpy.core.multiarray" in raw
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "|O", "fortran_order": False,
                                                  "shape": ()})
    path = tmp_path / "data_3d_h36m.npz"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("positions_3d.npy", header.getvalue() + raw)  # the header has the magic
    (clip,) = load_h36m_npz(path)
    assert clip.name == "S1_Greeting" and clip.num_frames == 4
    np.testing.assert_array_equal(clip.positions[:, 0], arr[:, 0])
