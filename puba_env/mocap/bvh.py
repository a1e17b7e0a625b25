"""Biovision Hierarchy (BVH) motion files to PUBA keypoint clips.

Most freely available motion capture (CMU, Mixamo, Truebones, exports from Blender, Unity and
MotionBuilder) is BVH, with its own skeleton, joint names, channel orders, units and up axis.
This module parses any hierarchy, runs its forward kinematics, finds our 13 keypoints by joint
name (built-in maps for the common naming styles, or a user map), derives the keypoints that a
skeleton lacks, and converts the result to metres with z up.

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
from puba_env.skeleton import KEYPOINT_INDEX, KEYPOINT_NAMES, NUM_KEYPOINTS

END_SITE: str = "/End Site"

_CHANNELS = {c.lower(): c for c in ("Xposition", "Yposition", "Zposition",
                                    "Xrotation", "Yrotation", "Zrotation")}

#: Built-in joint-name maps: for each keypoint, candidate joint names, first found wins.
#: Names are compared after `normalize_joint_name`, so "mixamorig:LeftArm", "Left_Arm" and
#: "leftarm" are the same joint. Keypoints not listed (spine, nose) are derived, see
#: `load_bvh`; so is any listed keypoint whose joints the file lacks (thorax, head).
JOINT_MAPS: dict[str, dict[str, tuple[str, ...]]] = {
    # CMU (cgspeed conversion), Mixamo, Truebones and most MotionBuilder-style rigs.
    "cmu": {
        "hip": ("Hips",),
        "r_hip": ("RightUpLeg",),
        "l_hip": ("LeftUpLeg",),
        "thorax": ("Neck",),
        "head": ("HeadTop_End", "Head" + END_SITE),
        "l_shoulder": ("LeftArm",),
        "l_elbow": ("LeftForeArm",),
        "l_wrist": ("LeftHand",),
        "r_shoulder": ("RightArm",),
        "r_elbow": ("RightForeArm",),
        "r_wrist": ("RightHand",),
    },
    # Unity humanoid avatar names (Hips, Spine, Chest, UpperChest, Neck, Head, ...).
    "unity": {
        "hip": ("Hips",),
        "r_hip": ("RightUpperLeg",),
        "l_hip": ("LeftUpperLeg",),
        "thorax": ("Neck",),
        "head": ("Head" + END_SITE, "HeadTop_End"),
        "l_shoulder": ("LeftUpperArm",),
        "l_elbow": ("LeftLowerArm",),
        "l_wrist": ("LeftHand",),
        "r_shoulder": ("RightUpperArm",),
        "r_elbow": ("RightLowerArm",),
        "r_wrist": ("RightHand",),
    },
    # 3ds Max Biped ("Bip01 L UpperArm"; the "Bip01" prefix is dropped by normalisation).
    "biped": {
        "hip": ("Pelvis",),
        "r_hip": ("R Thigh",),
        "l_hip": ("L Thigh",),
        "thorax": ("Neck",),
        "head": ("HeadNub", "Head" + END_SITE),
        "l_shoulder": ("L UpperArm",),
        "l_elbow": ("L Forearm",),
        "l_wrist": ("L Hand",),
        "r_shoulder": ("R UpperArm",),
        "r_elbow": ("R Forearm",),
        "r_wrist": ("R Hand",),
    },
}

#: Joints whose orientation gives the face direction, for deriving the nose (and head top).
HEAD_JOINTS: tuple[str, ...] = ("Head",)

#: Keypoints that cannot be derived from others: a file must provide them.
REQUIRED: tuple[str, ...] = ("l_hip", "r_hip", "l_shoulder", "l_elbow", "l_wrist",
                             "r_shoulder", "r_elbow", "r_wrist")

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


def normalize_joint_name(name: str) -> str:
    """Compare joint names across rigs: drop namespaces ("mixamorig:"), rig prefixes
    ("Bip01"), case and punctuation; keep the End Site suffix distinct."""
    end = name.endswith(END_SITE)
    base = name[: -len(END_SITE)] if end else name
    base = base.rsplit(":", 1)[-1]
    key = re.sub(r"[^0-9a-z]", "", base.lower())
    for prefix in ("mixamorig", "bip001", "bip01"):
        if key.startswith(prefix) and len(key) > len(prefix):
            key = key[len(prefix):]
            break
    return key + ("/end" if end else "")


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
                  ) -> tuple[float, np.ndarray]:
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
    return frame_time, motion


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
    frame_time, motion = _parse_motion(fname, lines, motion_at + 1, n_channels)
    return BvhFile(fname, tuple(joints), frame_time, motion)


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

def _resolve(bvh: BvhFile, joint_map: dict[str, str] | None) -> tuple[dict[str, int], str]:
    """Node index of each keypoint the file has: best built-in map, then the user's map."""
    best_name, best = "", {}
    for style, table in JOINT_MAPS.items():
        found = {}
        for kp, candidates in table.items():
            for cand in candidates:
                idx = bvh.index(cand)
                if idx is not None:
                    found[kp] = idx
                    break
        if len(found) > len(best):
            best_name, best = style, found
    resolved = dict(best)
    if joint_map:
        for kp, joint in joint_map.items():
            if kp not in KEYPOINT_INDEX:
                raise MocapError(f"{bvh.path}: joint_map key {kp!r} is not a keypoint; "
                                 f"keypoints: {', '.join(KEYPOINT_NAMES)}")
            idx = bvh.index(joint)
            if idx is None:
                raise MocapError(f"{bvh.path}: joint_map[{kp!r}] = {joint!r}: no such joint; "
                                 f"joints: {', '.join(j.name for j in bvh.joints)}")
            resolved[kp] = idx
        best_name = f"{best_name}+user" if best_name else "user"
    resolved.setdefault("hip", 0)  # the root is the pelvis in every rig we know
    missing = [kp for kp in REQUIRED if kp not in resolved]
    if missing:
        names = ", ".join(j.name for j in bvh.joints if not j.name.endswith(END_SITE))
        raise MocapError(f"{bvh.path}: cannot find joints for {', '.join(missing)}; pass "
                         f"joint_map=... (joints in file: {names})")
    return resolved, best_name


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


def _keypoints(bvh: BvhFile, pos: np.ndarray, rot: np.ndarray, resolved: dict[str, int],
               up_rest: np.ndarray, fwd_rest: np.ndarray, size: float) -> np.ndarray:
    """Keypoints (T, 13, 3) in file units and axes, deriving those the rig lacks.

    `up_rest`/`fwd_rest` are the body's up and forward in the rest pose, where every joint's
    frame equals the world frame, so a joint's world rotation maps them to its current up
    and forward. `size` is the pelvis-to-thorax length at rest, file units.
    """
    out = np.full((pos.shape[0], NUM_KEYPOINTS, 3), np.nan)
    for kp, idx in resolved.items():
        out[:, KEYPOINT_INDEX[kp]] = pos[:, idx]
    ki = KEYPOINT_INDEX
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
    # The face direction comes from the head's joint (the head top's node, a Head joint, or,
    # lacking both, the thorax's or the root's).
    face_node = resolved.get("head")
    if face_node is None:
        face_node = next((i for i in (bvh.index(n) for n in HEAD_JOINTS) if i is not None),
                         resolved.get("thorax", resolved["hip"]))
    head_rot = rot[:, face_node]
    up = head_rot @ up_rest
    fwd = head_rot @ fwd_rest
    thorax = out[:, ki["thorax"]]
    if "head" not in resolved:
        scale = size / _TORSO
        out[:, ki["head"]] = thorax + scale * (_HEAD_TOP_UF[0] * up + _HEAD_TOP_UF[1] * fwd)
    if "nose" not in resolved:
        # Place the nose in the plane of the neck-to-head-top line and the face direction,
        # in the proxy agent's proportions, so the head is a rigid shape the agent can match.
        a = out[:, ki["head"]] - thorax
        a_len = np.linalg.norm(a, axis=-1, keepdims=True)
        a_hat = a / np.maximum(a_len, 1e-12)
        f_perp = _unit(fwd - np.sum(fwd * a_hat, axis=-1, keepdims=True) * a_hat)
        agent_a = _HEAD_TOP_UF
        alpha = float(_NOSE_UF @ agent_a / (agent_a @ agent_a))
        beta = float(np.linalg.norm(_NOSE_UF - alpha * agent_a) / np.linalg.norm(agent_a))
        out[:, ki["nose"]] = thorax + alpha * a + beta * a_len * f_perp
    return out


def _detect_unit(fname: str, rest_kp: np.ndarray) -> float:
    """Metres per file unit: the unit that makes the rig's bones closest to a typical adult's."""
    ratios = []
    for (a, b), typical in _TYPICAL.items():
        length = float(np.linalg.norm(rest_kp[KEYPOINT_INDEX[a]] - rest_kp[KEYPOINT_INDEX[b]]))
        if length > 0:
            ratios.append(length / typical)
    if not ratios:
        raise MocapError(f"{fname}: the rest pose has zero-length bones; cannot detect units")
    r = float(np.median(ratios))
    return min(UNITS.values(), key=lambda u: abs(math.log(r * u)))


def _axis_key(v: np.ndarray) -> str:
    k = int(np.argmax(np.abs(v)))
    return ("+" if v[k] > 0 else "-") + "xyz"[k]


def load_bvh(path: str | Path, joint_map: dict[str, str] | None = None, *,
             scale: float | None = None, up_axis: str | None = None) -> MocapClip:
    """Load a BVH file as a clip of PUBA keypoints, metres, z up, at the file's frame rate.

    `joint_map` maps keypoint names to joint names (End Sites as "<joint>/End Site") and
    overrides the auto-detected built-in map. Units are detected from the rig's size (m, cm,
    mm, inches or CMU's 1/0.45 inch, see `UNITS`) unless `scale` (metres per file unit) is
    given; the up axis is the dominant axis of the pelvis-to-thorax direction over the motion
    unless `up_axis` ("+y", "z", "-x" ...) is given. Derived keypoints: spine at the Human3.6M height along the rig's spine
    chain, thorax between the shoulders (if no Neck), head top from the head's End Site or
    above the neck, nose in front of the neck-to-head line.
    """
    bvh = read_bvh(path)
    resolved, _ = _resolve(bvh, joint_map)
    rest_pos, rest_rot = forward_kinematics(bvh, rest=True)
    pos, rot = forward_kinematics(bvh)
    ki = KEYPOINT_INDEX

    # Rest-pose body axes; the keypoints needed here never depend on them.
    rest_basic = _keypoints(bvh, rest_pos, rest_rot, resolved, np.array([0.0, 0.0, 1.0]),
                            np.array([0.0, -1.0, 0.0]), 1.0)[0]
    up_rest = rest_basic[ki["thorax"]] - rest_basic[ki["hip"]]
    size = float(np.linalg.norm(up_rest))
    if size <= 0:
        raise MocapError(f"{bvh.path}: pelvis and thorax coincide in the rest pose")
    up_rest = up_rest / size
    left = (rest_basic[ki["l_shoulder"]] - rest_basic[ki["r_shoulder"]]
            + rest_basic[ki["l_hip"]] - rest_basic[ki["r_hip"]])
    left = left - (left @ up_rest) * up_rest
    if np.linalg.norm(left) <= 1e-9 * size:
        raise MocapError(f"{bvh.path}: cannot tell left from right in the rest pose")
    # Right-handed axes: forward = left × up (z up, left +x gives forward -y).
    fwd_rest = _unit(np.cross(_unit(left), up_rest))

    kp = _keypoints(bvh, pos, rot, resolved, up_rest, fwd_rest, size)
    rest_kp = _keypoints(bvh, rest_pos, rest_rot, resolved, up_rest, fwd_rest, size)[0]

    if scale is None:
        scale = _detect_unit(bvh.path, rest_kp)
    elif not (math.isfinite(scale) and scale > 0):
        raise MocapError(f"{bvh.path}: scale must be positive, got {scale}")
    if up_axis is None:
        torso = np.mean(kp[:, ki["thorax"]] - kp[:, ki["hip"]], axis=0)
        key = _axis_key(torso if np.linalg.norm(torso) > 1e-9 * size else up_rest)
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
    return MocapClip(name=Path(path).stem, fps=fps, positions=positions,
                     source=str(path), action=None)


def load_mocap_dir(path: str | Path, joint_map: dict[str, str] | None = None) -> list[MocapClip]:
    """Load every *.bvh of a directory in sorted order; the first bad file raises MocapError.

    A missing directory or one without BVH files raises too: a training run that silently
    finds no mocap would train on nothing useful.
    """
    root = Path(path)
    if not root.is_dir():
        raise MocapError(f"{root}: not a directory")
    files = sorted(p for p in root.iterdir() if p.suffix.lower() == ".bvh" and p.is_file())
    if not files:
        raise MocapError(f"{root}: no .bvh files")
    return [load_bvh(p, joint_map) for p in files]
