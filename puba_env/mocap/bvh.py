"""Biovision Hierarchy (BVH) motion files to PUBA keypoint clips.

Most freely available motion capture (CMU, Mixamo, Truebones, exports from Blender, Unity and
MotionBuilder) is BVH, with its own skeleton, joint names, channel orders, units and up axis.
This module parses any hierarchy, runs its forward kinematics, finds our 13 keypoints by joint
name (the naming families of `puba_env.mocap.names`, or a user map), derives the keypoints that
a skeleton lacks, and converts the result to metres with z up. Nothing depends on the rig's
zero pose (all rotations zero), which for many rigs is no real pose: body axes come from the
motion, the face direction from the head joint's own rotation.

BVH conventions used here: the rotation channels of a joint are applied in the order listed
(intrinsic rotations, so "Zrotation Xrotation Yrotation" is Rz·Rx·Ry), angles in degrees; a
joint's position channels replace the matching components of its OFFSET (what exporters write:
the root's channels hold its absolute position); translation comes before rotation whatever the
channel order. End Sites are addressed in joint maps as "<parent name>/End Site".
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from puba_env.mocap.clip import MocapClip, MocapError
from puba_env.mocap.names import (END_SITE, REQUIRED, check_joint_map, detect_joints,
                                  missing_joints_message, normalize_joint_name)
from puba_env.skeleton import KEYPOINT_INDEX, NUM_KEYPOINTS

_CHANNELS = {c.lower(): c for c in ("Xposition", "Yposition", "Zposition",
                                    "Xrotation", "Yrotation", "Zrotation")}

#: Frame times outside this range (seconds) are taken as a broken header, not as a rate.
FRAME_TIME_RANGE: tuple[float, float] = (1e-4, 1.0)

# Typical Human3.6M segment lengths, metres (the proxy agent's), used to detect units.
_TYPICAL = {("l_shoulder", "l_elbow"): 0.2789, ("r_shoulder", "r_elbow"): 0.2789,
            ("l_elbow", "l_wrist"): 0.2517, ("r_elbow", "r_wrist"): 0.2517,
            ("r_hip", "l_hip"): 0.2658, ("hip", "thorax"): 0.4906}
_TORSO = 0.4906
_SPINE_FRACTION = 0.2335 / 0.4906  # pelvis-to-spine over pelvis-to-thorax, Human3.6M
# Head top and nose relative to the neck joint (thorax) of the proxy agent's MJCF, as
# (up, forward) in metres: the derived face follows the agent's geometry, so its IK is exact.
_HEAD_TOP_UF = np.array([0.202, 0.02])
_NOSE_UF = np.array([0.098, 0.07])
# A head joint's calibrated forward (or up) axis within this angle of one of its own
# coordinate axes is taken to be that axis: rigs set their joint frames along the anatomy.
_SNAP_DEG = 30.0
# No capture volume is this large in any unit (a kilometre in millimetres is 1e6).
_FARTHEST = 1e9

#: Metres per file unit for the units a BVH file may use. "cmu" is the Acclaim unit the CMU
#: database keeps in its BVH conversions (1/0.45 inch, about 5.6 cm).
UNITS: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254,
                           "cmu": 0.0254 / 0.45}

# Proper rotations taking each possible up axis to +z. Y-up (the BVH norm, facing +z) becomes
# z-up facing -y, i.e. towards PUBA's camera, with x unchanged.
_UP_TO_Z = {
    "+z": np.eye(3),
    "-z": np.diag([1.0, -1.0, -1.0]),
    "+y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
    "-y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),
    "+x": np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]),
    "-x": np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]),
}


@dataclass(frozen=True)
class BvhJoint:
    """One node of a BVH hierarchy; End Sites are nodes without channels."""

    name: str
    parent: int  # index into BvhFile.joints, -1 for the root
    offset: np.ndarray  # (3,), file units
    channels: tuple[str, ...]  # canonical names, e.g. ("Zrotation", "Xrotation", "Yrotation")
    first_channel: int  # column of the first channel in a motion row


@dataclass(frozen=True)
class BvhFile:
    """A parsed BVH file: hierarchy (parents before children) and motion (T, channels)."""

    path: str
    joints: tuple[BvhJoint, ...]
    frame_time: float
    motion: np.ndarray
    motion_line: int = 0  # line number of frame 0 in the file (0: unknown)

    def where(self, frame: int) -> str:
        """'path: line N: frame F' for error messages."""
        line = f"line {self.motion_line + frame}: " if self.motion_line else ""
        return f"{self.path}: {line}frame {frame}"

    def index(self, name: str) -> int | None:
        """Node index of a joint by exact name, else by normalised name; None if absent."""
        for i, j in enumerate(self.joints):
            if j.name == name:
                return i
        key = normalize_joint_name(name)
        for i, j in enumerate(self.joints):
            if normalize_joint_name(j.name) == key:
                return i
        return None


# -- parsing ---------------------------------------------------------------------------------

class _Tokens:
    """Hierarchy tokens with line numbers, so that every error can say where it happened."""

    def __init__(self, fname: str, lines: list[str]) -> None:
        self.fname = fname
        self.toks: list[tuple[str, int]] = [
            (tok, n) for n, line in enumerate(lines, start=1) for tok in line.split()]
        self.i = 0
        self.last_line = len(lines)

    def fail(self, line: int, msg: str) -> MocapError:
        return MocapError(f"{self.fname}: line {line}: {msg}")

    def peek(self) -> str | None:
        return self.toks[self.i][0] if self.i < len(self.toks) else None

    def next(self, expected: str) -> tuple[str, int]:
        if self.i >= len(self.toks):
            raise self.fail(self.last_line, f"unexpected end of file, expected {expected}")
        tok = self.toks[self.i]
        self.i += 1
        return tok

    def expect(self, word: str) -> int:
        tok, line = self.next(word)
        if tok.lower() != word.lower():
            raise self.fail(line, f"expected {word}, got {tok!r}")
        return line

    def number(self, what: str) -> float:
        tok, line = self.next(what)
        try:
            value = float(tok)
        except ValueError:
            raise self.fail(line, f"expected a number for {what}, got {tok!r}") from None
        if not math.isfinite(value):
            raise self.fail(line, f"{what} is not finite: {tok!r}")
        return value

    def rest_of_line(self, line: int) -> list[str]:
        out = []
        while self.i < len(self.toks) and self.toks[self.i][1] == line:
            out.append(self.toks[self.i][0])
            self.i += 1
        return out


def _parse_hierarchy(tk: _Tokens) -> list[BvhJoint]:
    joints: list[BvhJoint] = []
    n_channels = 0
    first_line: dict[str, int] = {}  # joint name -> the line naming it

    def offset(owner: str) -> np.ndarray:
        tk.expect("OFFSET")
        return np.array([tk.number(f"{owner} OFFSET {c}") for c in "xyz"])

    def node(parent: int, keyword_line: int) -> None:
        nonlocal n_channels
        words = tk.rest_of_line(keyword_line)
        brace = bool(words) and words[-1] == "{"
        if brace:
            words = words[:-1]
        elif words and words[-1].endswith("{"):  # "Name{"
            words[-1] = words[-1][:-1]
            brace = True
        name = " ".join(words)
        if not name:
            raise tk.fail(keyword_line, "joint without a name")
        if name in first_line:
            # Keypoints find their joints by name: a second joint of that name makes the
            # match ambiguous, and a rig's bones would silently come from the wrong one.
            raise tk.fail(keyword_line, f"duplicate joint name {name!r} (first on line "
                                        f"{first_line[name]}); every joint needs its own name")
        first_line[name] = keyword_line
        if not brace:
            tk.expect("{")
        off = offset(name)
        line = tk.expect("CHANNELS")
        count_tok, _ = tk.next("the channel count")
        if not count_tok.isdigit() or not 0 <= int(count_tok) <= 6:
            raise tk.fail(line, f"{name}: channel count must be 0 to 6, got {count_tok!r}")
        chans = []
        for _ in range(int(count_tok)):
            tok, cline = tk.next(f"a channel name of {name}")
            canon = _CHANNELS.get(tok.lower())
            if canon is None:
                raise tk.fail(cline, f"{name}: unknown channel {tok!r}")
            if canon in chans:
                raise tk.fail(cline, f"{name}: channel {canon} listed twice")
            chans.append(canon)
        me = len(joints)
        joints.append(BvhJoint(name, parent, off, tuple(chans), n_channels))
        n_channels += len(chans)
        while True:
            tok, line = tk.next(f"JOINT, End Site or }} closing {name}")
            low = tok.lower()
            if low == "joint":
                node(me, line)
            elif low == "end":
                tk.expect("Site")
                tk.expect("{")
                joints.append(BvhJoint(name + END_SITE, me, offset(name + END_SITE), (),
                                       n_channels))
                tk.expect("}")
            elif tok == "}":
                return
            else:
                raise tk.fail(line, f"expected JOINT, End Site or }} in {name}, got {tok!r}")

    tk.expect("HIERARCHY")
    line = tk.expect("ROOT")
    node(-1, line)
    tok = tk.peek()
    if tok is not None:
        _, line = tk.next("end of hierarchy")
        if tok.lower() == "root":
            raise tk.fail(line, "more than one ROOT is not supported")
        raise tk.fail(line, f"unexpected {tok!r} after the root joint")
    return joints


def _parse_motion(fname: str, lines: list[str], first: int, n_channels: int
                  ) -> tuple[float, np.ndarray, int]:
    """Parse the MOTION section; `first` is the 0-based index of the line after MOTION."""
    body = [(n + 1, line) for n, line in enumerate(lines) if n >= first and line.strip()]
    if len(body) < 2:
        raise MocapError(f"{fname}: MOTION section lacks Frames and Frame Time")
    (ln_f, frames_line), (ln_t, time_line) = body[0], body[1]
    m = re.fullmatch(r"\s*Frames\s*:\s*(\S+)\s*", frames_line, re.IGNORECASE)
    if m is None:
        raise MocapError(f"{fname}: line {ln_f}: expected 'Frames: N', got {frames_line.strip()!r}")
    if not m.group(1).isdigit():
        raise MocapError(f"{fname}: line {ln_f}: frame count must be an integer, "
                         f"got {m.group(1)!r}")
    n_frames = int(m.group(1))
    m = re.fullmatch(r"\s*Frame\s*Time\s*:\s*(\S+)\s*", time_line, re.IGNORECASE)
    if m is None:
        raise MocapError(f"{fname}: line {ln_t}: expected 'Frame Time: dt', "
                         f"got {time_line.strip()!r}")
    try:
        frame_time = float(m.group(1))
    except ValueError:
        raise MocapError(f"{fname}: line {ln_t}: frame time is not a number: "
                         f"{m.group(1)!r}") from None
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise MocapError(f"{fname}: line {ln_t}: frame time must be positive, got {frame_time}")
    lo, hi = FRAME_TIME_RANGE
    if not lo <= frame_time <= hi:
        raise MocapError(f"{fname}: line {ln_t}: frame time {frame_time:g} s "
                         f"({1.0 / frame_time:.6g} FPS) is not a plausible capture rate; "
                         f"expected {lo:g} to {hi:g} s per frame ({1 / hi:g} to {1 / lo:g} "
                         f"FPS). Fix the 'Frame Time:' line")
    rows = body[2:]
    if n_frames == 0 or not rows:
        raise MocapError(f"{fname}: zero frames in MOTION")
    if n_channels == 0:
        raise MocapError(f"{fname}: the hierarchy has no channels")
    tokens = []
    for ln, line in rows:
        vals = line.split()
        if len(vals) != n_channels:
            raise MocapError(f"{fname}: line {ln}: expected {n_channels} channel values, "
                             f"got {len(vals)}")
        tokens.extend(vals)
    if len(rows) < n_frames:
        raise MocapError(f"{fname}: truncated: the header says {n_frames} frames, found "
                         f"{len(rows)}")
    if len(rows) > n_frames:
        raise MocapError(f"{fname}: the header says {n_frames} frames, found {len(rows)} "
                         f"motion lines")
    try:
        motion = np.array(tokens, dtype=np.float64).reshape(n_frames, n_channels)
    except ValueError:
        # Find the culprit only on failure: per-token conversion is slow on big files.
        for ln, line in rows:
            for tok in line.split():
                try:
                    float(tok)
                except ValueError:
                    raise MocapError(f"{fname}: line {ln}: non-numeric value {tok!r}") from None
        raise
    bad = ~np.all(np.isfinite(motion), axis=1)
    if bad.any():
        ln = rows[int(np.argmax(bad))][0]
        raise MocapError(f"{fname}: line {ln}: NaN or infinite channel value")
    return frame_time, motion, rows[0][0]


def read_bvh(path: str | Path) -> BvhFile:
    """Parse a BVH file; any problem raises MocapError naming the file and the line."""
    path = Path(path)
    fname = str(path)
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except UnicodeDecodeError:
        try:  # exporters on Windows write Latin-1 joint names
            text = path.read_text(encoding="latin-1")
        except OSError as exc:
            raise MocapError(f"{fname}: cannot read: {exc}") from exc
    except OSError as exc:
        raise MocapError(f"{fname}: cannot read: {exc}") from exc
    lines = text.splitlines()
    motion_at = next((n for n, line in enumerate(lines) if line.strip().upper() == "MOTION"),
                     None)
    tk = _Tokens(fname, lines if motion_at is None else lines[:motion_at])
    joints = _parse_hierarchy(tk)
    if motion_at is None:
        raise MocapError(f"{fname}: no MOTION section (truncated file?)")
    n_channels = sum(len(j.channels) for j in joints)
    frame_time, motion, first_line = _parse_motion(fname, lines, motion_at + 1, n_channels)
    return BvhFile(fname, tuple(joints), frame_time, motion, first_line)


# -- kinematics ------------------------------------------------------------------------------

def forward_kinematics(bvh: BvhFile, rest: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """World positions (T, J, 3) and rotations (T, J, 3, 3) of every node, file units and axes.

    `rest=True` gives the rest pose (T = 1): zero rotations, offsets only.
    """
    motion = np.zeros((1, bvh.motion.shape[1])) if rest else bvh.motion
    n = motion.shape[0]
    nj = len(bvh.joints)
    pos = np.empty((n, nj, 3))
    rot = np.empty((n, nj, 3, 3))
    for j, jt in enumerate(bvh.joints):
        trans = np.repeat(jt.offset[None], n, axis=0)
        seq, angles = "", []
        for k, ch in enumerate(jt.channels):
            col = motion[:, jt.first_channel + k]
            if ch.endswith("position"):
                if not rest:
                    trans[:, "XYZ".index(ch[0])] = col
            else:
                seq += ch[0]
                angles.append(col)
        if seq:
            # Upper-case sequence: intrinsic rotations, i.e. R = R_first · R_second · ...
            local = Rotation.from_euler(seq, np.stack(angles, axis=1), degrees=True).as_matrix()
        else:
            local = np.broadcast_to(np.eye(3), (n, 3, 3))
        if jt.parent < 0:
            pos[:, j] = trans
            rot[:, j] = local
        else:
            pr = rot[:, jt.parent]
            pos[:, j] = pos[:, jt.parent] + np.einsum("tij,tj->ti", pr, trans)
            rot[:, j] = pr @ local
    return pos, rot


# -- keypoints -------------------------------------------------------------------------------

def _rotating_ancestor(bvh: BvhFile, node: int) -> int:
    """The node itself if it has rotation channels, else its nearest ancestor that has."""
    i = node
    while i >= 0:
        if any(c.endswith("rotation") for c in bvh.joints[i].channels):
            return i
        i = bvh.joints[i].parent
    return node


def _resolve(bvh: BvhFile, joint_map: dict[str, str] | None
             ) -> tuple[dict[str, int], str, int]:
    """Node of each keypoint the file has, the naming family, and the head's rotating joint.

    The best-matching built-in family comes first; the user's map overrides any of it.
    """
    names = [j.name for j in bvh.joints]
    family, resolved, head_joint = detect_joints(names)
    if joint_map:
        for kp, joint in check_joint_map(joint_map, bvh.path).items():
            idx = bvh.index(joint)
            if idx is None:
                raise MocapError(f"{bvh.path}: joint_map[{kp!r}] = {joint!r}: no such joint; "
                                 f"joints: {', '.join(names)}")
            resolved[kp] = idx
        family = f"{family}+joint map"
    resolved.setdefault("hip", 0)  # the root is the pelvis in every rig we know
    missing = [kp for kp in REQUIRED if kp not in resolved]
    if missing:
        raise MocapError(missing_joints_message(bvh.path, missing, names))
    if head_joint is None:
        # Lacking a joint named Head, the head top's own (or nearest rotating) joint turns the
        # head; lacking that too, the neck's, or the pelvis's.
        base = resolved.get("head", resolved.get("thorax", resolved["hip"]))
        head_joint = _rotating_ancestor(bvh, base)
    return resolved, family, head_joint


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _chain(bvh: BvhFile, ancestor: int, descendant: int) -> list[int] | None:
    """Nodes from `ancestor` down to `descendant`, both included; None if it is not one."""
    path = [descendant]
    i = descendant
    while i != ancestor:
        i = bvh.joints[i].parent
        if i < 0:
            return None
        path.append(i)
    return path[::-1]


def _point_along(points: np.ndarray, fraction: float) -> np.ndarray:
    """Point at `fraction` of the arc length of polylines (T, n, 3)."""
    seg = np.linalg.norm(np.diff(points, axis=1), axis=-1)  # (T, n-1)
    cum = np.concatenate([np.zeros((points.shape[0], 1)), np.cumsum(seg, axis=1)], axis=1)
    target = fraction * cum[:, -1]
    out = np.empty((points.shape[0], 3))
    for t in range(points.shape[0]):
        k = int(np.clip(np.searchsorted(cum[t], target[t], side="right") - 1, 0, len(seg[t]) - 1))
        w = 0.0 if seg[t, k] <= 0 else (target[t] - cum[t, k]) / seg[t, k]
        out[t] = points[t, k] + w * (points[t, k + 1] - points[t, k])
    return out


_AXES = {f"{s}{a}": (1.0 if s == "+" else -1.0) * np.eye(3)[i]
         for i, a in enumerate("xyz") for s in "+-"}


def _local_axis(world: np.ndarray, rot: np.ndarray, across: np.ndarray | None = None
                ) -> tuple[np.ndarray, str]:
    """The fixed direction in a joint's own frame that best follows `world` (T, 3) over a clip.

    The mean of R(t)^T world(t), made perpendicular to `across` if given; a result within
    `_SNAP_DEG` of one of the joint's coordinate axes is that axis (returned with its name),
    else the mean itself ("calibrated").
    """
    v = np.einsum("tji,tj->i", rot, world)  # sum over frames of R^T w
    if across is not None:
        v = v - (v @ across) * across
    n = float(np.linalg.norm(v))
    if n < 1e-9 * world.shape[0]:
        raise ValueError("the direction is not consistent over the clip")
    v = v / n
    name, axis = max(_AXES.items(), key=lambda kv: float(kv[1] @ v))
    if float(axis @ v) >= np.cos(np.radians(_SNAP_DEG)):
        return axis, name
    return v, "calibrated"


def _keypoints(bvh: BvhFile, pos: np.ndarray, rot: np.ndarray, resolved: dict[str, int],
               head_joint: int) -> tuple[np.ndarray, dict[str, str]]:
    """Keypoints (T, 13, 3) in file units and axes, deriving those the rig lacks.

    Nothing here uses the rig's zero pose, which for many rigs is no real pose: the body's
    up and forward come from the pose of every frame (pelvis to shoulders, the shoulder and
    hip lines), and the face direction from the head joint's own rotation, along the axis of
    its frame that follows the body's forward over the clip.
    """
    ki = KEYPOINT_INDEX
    out = np.full((pos.shape[0], NUM_KEYPOINTS, 3), np.nan)
    for kp, idx in resolved.items():
        out[:, ki[kp]] = pos[:, idx]
    if "thorax" not in resolved:  # the neck base lies between the shoulders
        out[:, ki["thorax"]] = 0.5 * (out[:, ki["l_shoulder"]] + out[:, ki["r_shoulder"]])
    if "spine" not in resolved:
        # Follow the rig's own spine so a bent back keeps its bend, at the Human3.6M height.
        chain = None
        if "thorax" in resolved:
            chain = _chain(bvh, resolved["hip"], resolved["thorax"])
        if chain is not None and len(chain) > 1:
            out[:, ki["spine"]] = _point_along(pos[:, chain], _SPINE_FRACTION)
        else:
            out[:, ki["spine"]] = (out[:, ki["hip"]] + _SPINE_FRACTION
                                   * (out[:, ki["thorax"]] - out[:, ki["hip"]]))
    hip, thorax = out[:, ki["hip"]], out[:, ki["thorax"]]
    size = float(np.median(np.linalg.norm(thorax - hip, axis=-1)))
    if not size > 0:
        raise MocapError(f"{bvh.path}: the pelvis and the neck coincide; cannot find the torso")
    mid_sh = 0.5 * (out[:, ki["l_shoulder"]] + out[:, ki["r_shoulder"]])
    up = _unit(mid_sh - hip)
    left = (out[:, ki["l_shoulder"]] - out[:, ki["r_shoulder"]]
            + out[:, ki["l_hip"]] - out[:, ki["r_hip"]])
    left = left - np.sum(left * up, axis=-1, keepdims=True) * up
    if float(np.median(np.linalg.norm(left, axis=-1))) <= 1e-6 * size:
        raise MocapError(f"{bvh.path}: the left and right shoulders and hips coincide; "
                         f"cannot tell left from right")
    # Right-handed axes: forward = left x up (z up, left +x gives forward -y).
    fwd = _unit(np.cross(_unit(left), up))
    head_rot = rot[:, head_joint]
    info = {"head_joint": bvh.joints[head_joint].name}
    try:
        top = resolved.get("head")
        offset = None if top is None else pos[:, top] - pos[:, head_joint]
        if offset is not None and float(np.median(np.linalg.norm(offset, axis=-1))) > 1e-6 * size:
            up_local, info["head_up_axis"] = _local_axis(_unit(offset), head_rot)
        else:
            up_local, info["head_up_axis"] = _local_axis(up, head_rot)
        fwd_local, info["head_forward_axis"] = _local_axis(fwd, head_rot, across=up_local)
    except ValueError as exc:
        raise MocapError(f"{bvh.path}: cannot find the head's axes from joint "
                         f"{bvh.joints[head_joint].name!r}: {exc}") from None
    head_up = head_rot @ up_local
    face = head_rot @ fwd_local
    if "head" not in resolved:
        scale = size / _TORSO
        out[:, ki["head"]] = thorax + scale * (_HEAD_TOP_UF[0] * head_up
                                               + _HEAD_TOP_UF[1] * face)
    if "nose" not in resolved:
        # Place the nose in the plane of the neck-to-head-top line and the face direction,
        # in the proxy agent's proportions, so the head is a rigid shape the agent can match.
        a = out[:, ki["head"]] - thorax
        a_len = np.linalg.norm(a, axis=-1, keepdims=True)
        a_hat = a / np.maximum(a_len, 1e-12)
        f_perp = _unit(face - np.sum(face * a_hat, axis=-1, keepdims=True) * a_hat)
        agent_a = _HEAD_TOP_UF
        alpha = float(_NOSE_UF @ agent_a / (agent_a @ agent_a))
        beta = float(np.linalg.norm(_NOSE_UF - alpha * agent_a) / np.linalg.norm(agent_a))
        out[:, ki["nose"]] = thorax + alpha * a + beta * a_len * f_perp
    return out, info


def _detect_unit(fname: str, kp: np.ndarray) -> float:
    """Metres per file unit: the unit that makes the rig's bones closest to a typical adult's."""
    ratios = []
    for (a, b), typical in _TYPICAL.items():
        length = float(np.median(np.linalg.norm(kp[:, KEYPOINT_INDEX[a]]
                                                - kp[:, KEYPOINT_INDEX[b]], axis=-1)))
        if length > 0:
            ratios.append(length / typical)
    if not ratios:
        raise MocapError(f"{fname}: the skeleton has zero-length bones; cannot detect units")
    r = float(np.median(ratios))
    return min(UNITS.values(), key=lambda u: abs(math.log(r * u)))


def _axis_key(v: np.ndarray) -> str:
    k = int(np.argmax(np.abs(v)))
    return ("+" if v[k] > 0 else "-") + "xyz"[k]


def load_bvh(path: str | Path, joint_map: dict[str, str] | None = None, *,
             scale: float | None = None, up_axis: str | None = None) -> MocapClip:
    """Load a BVH file as a clip of PUBA keypoints, metres, z up, at the file's frame rate.

    Joints are found by name (`puba_env.mocap.names.FAMILIES`: CMU, Mixamo, Unity, Rokoko,
    3ds Max Biped, Unreal, Biovision, Motive, SMPL styles; case and separators ignored);
    `joint_map` maps keypoint names to joint names (End Sites as "<joint>/End Site") and
    overrides the detection. Units are detected from the rig's size (m, cm, mm, inches or
    CMU's 1/0.45 inch, see `UNITS`) unless `scale` (metres per file unit) is given; the up
    axis is the dominant axis of the pelvis-to-shoulders direction over the motion unless
    `up_axis` ("+y", "z", "-x" ...) is given. Derived keypoints: spine at the Human3.6M height
    along the rig's spine chain, thorax between the shoulders (if no Neck), head top from the
    head's End Site or above the neck, nose in front of the neck-to-head line, facing where the
    head joint's rotation says. `clip.info` records the family, units, up axis and head axes.
    """
    bvh = read_bvh(path)
    resolved, family, head_joint = _resolve(bvh, joint_map)
    pos, rot = forward_kinematics(bvh)
    far = ~np.all(np.isfinite(pos), axis=(1, 2)) | (np.nanmax(np.abs(pos), axis=(1, 2))
                                                     > _FARTHEST)
    if far.any():
        raise MocapError(f"{bvh.where(int(np.argmax(far)))}: joint positions beyond "
                         f"{_FARTHEST:g} file units: a position channel is corrupt")
    kp, info = _keypoints(bvh, pos, rot, resolved, head_joint)
    ki = KEYPOINT_INDEX

    if scale is None:
        scale = _detect_unit(bvh.path, kp)
    elif not (math.isfinite(scale) and scale > 0):
        raise MocapError(f"{bvh.path}: scale must be positive, got {scale}")
    if up_axis is None:
        mid_sh = 0.5 * (kp[:, ki["l_shoulder"]] + kp[:, ki["r_shoulder"]])
        key = _axis_key(np.mean(_unit(mid_sh - kp[:, ki["hip"]]), axis=0))
    else:
        key = up_axis.strip().lower()
        key = key if key[:1] in "+-" else "+" + key
        if key not in _UP_TO_Z:
            raise MocapError(f"{bvh.path}: up_axis must be one of x, y, z with an optional "
                             f"sign, got {up_axis!r}")
    positions = (kp @ _UP_TO_Z[key].T) * scale
    fps = 1.0 / bvh.frame_time
    if abs(fps - round(fps)) < 5e-4 * fps:
        # Exporters round the frame time ("0.008333"): 120.005 FPS is meant as 120.
        fps = float(round(fps))
    unit = next((k for k, v in UNITS.items() if v == scale), f"{scale:g} m")
    info.update({"family": family, "unit": unit, "up_axis": key,
                 "joints": {kp_name: bvh.joints[i].name for kp_name, i in resolved.items()}})
    return MocapClip(name=Path(path).stem, fps=fps, positions=positions,
                     source=str(path), action=None, info=info)


def bvh_files(path: str | Path) -> list[Path]:
    """The *.bvh files (any case) of a directory, sorted; errors name the directory."""
    root = Path(path)
    if not root.is_dir():
        raise MocapError(f"{root}: not a directory")
    files = sorted(p for p in root.iterdir() if p.suffix.lower() == ".bvh" and p.is_file())
    if not files:
        raise MocapError(f"{root}: no .bvh files")
    return files


def load_mocap_dir(path: str | Path, joint_map: dict[str, str] | None = None) -> list[MocapClip]:
    """Load every *.bvh of a directory in sorted order; the first bad file raises MocapError.

    A missing directory or one without BVH files raises too: a training run that silently
    finds no mocap would train on nothing useful.
    """
    return [load_bvh(p, joint_map) for p in bvh_files(path)]
