"""The joint-space model's step and the body's kinematics, compiled, without torch.

`joint_space` defines and fits the model in torch; an env steps it once per 20 ms of simulated
time, where torch's dispatch costs far more than the arithmetic of one small MLP. This module
reads its file (`read_file`, also what `joint_space.load` builds the torch module from) and
runs the same step in numba: features, the MLP in float32 (weights in torch's (out, in)
layout, so every output is a contiguous dot product), the simulator's integration and its
projection into the joint ranges, then the keypoints by the body's forward kinematics and
the canonical camera. Large batches leave the MLP's products to BLAS.

The kinematics are built from the MuJoCo model (its body tree, hinge axes and anchors, site
offsets) as `puba_env.kinematics.TorchKinematics` is, and agree with MuJoCo to 1e-9 px.
"""

from __future__ import annotations

import contextlib
import functools
import io
import json
import math
import warnings
import zipfile
from importlib import resources
from pathlib import Path

import mujoco
import numpy as np

from puba_env.agent import ProxyAgent
from puba_env.dynamics.config import JOINT_SPACE_SUFFIX, is_joint_space_file
from puba_env.dynamics.integrity import CheckpointError, verify_checksum, with_checksum
from puba_env.dynamics.kernels import bias_silu, silu_row
from puba_env.jit import njit

FORMAT = "puba-joint-space-2"
#: The shipped joint-space model, the envs' default dynamics.
DEFAULT_FILE = "dynamics_joint.joint.npz"
#: Batches up to this size run the whole MLP in the compiled loop; larger ones use BLAS.
SMALL_BATCH = 16
#: A joint this close to an end of its range counts as at it (a feature of the MLP).
AT_LIMIT_RAD = 1e-4


def default_path() -> Path:
    """Where the shipped joint-space model lives (the envs' default `model_path`)."""
    return Path(str(resources.files("puba_env") / "data" / DEFAULT_FILE))


def read_file(path: str | Path) -> tuple[dict[str, np.ndarray], dict]:
    """The arrays of a joint-space model file (`layers` of (weight, bias) as w0, b0, ...;
    `qd_std`, `dqd_std`) and its info, with clear errors for anything else.

    The file's checksum (`puba_env.dynamics.integrity`, as the 2D checkpoints carry) is
    checked before anything is read: an empty, truncated or changed file raises
    `CheckpointError` naming it. A file from before checksums loads with a warning."""
    path = Path(path)
    if not is_joint_space_file(path):
        raise ValueError(f"a joint-space model file must end in {JOINT_SPACE_SUFFIX}, got "
                         f"{path}")
    if not path.is_file():
        raise FileNotFoundError(f"joint-space model {path} does not exist")
    data = path.read_bytes()
    if not data:
        raise CheckpointError(f"joint-space model {path} is empty (0 bytes)")
    if not verify_checksum(data, path, what="joint-space model"):
        _warn_unverified(path)
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
        raise CheckpointError(f"cannot read joint-space model {path}: the file is corrupt or "
                              f"not a joint-space model file ({FORMAT}) "
                              f"({type(exc).__name__}: {exc})") from exc
    fmt = str(arrays.pop("format", ""))
    if fmt != FORMAT:
        raise CheckpointError(f"{path} is not a joint-space model file ({FORMAT}; it says "
                              f"{fmt or 'nothing'})")
    try:
        info = json.loads(str(arrays.pop("info", "{}")))
    except ValueError as exc:
        raise CheckpointError(f"{path}: unreadable info record ({exc})") from exc
    return arrays, info


@functools.lru_cache(maxsize=None)
def _warn_unverified(path: Path) -> None:
    warnings.warn(f"joint-space model {path} carries no checksum (written before PUBA added "
                  f"them), so damage to it cannot be detected; write it again with "
                  f"`puba_env.dynamics.joint_inference.write_file`", stacklevel=4)


def check_output_path(path: str | Path) -> Path:
    path = Path(path)
    if not is_joint_space_file(path):
        raise ValueError(f"a joint-space model file must end in {JOINT_SPACE_SUFFIX} (envs "
                         f"pick the backend by it), got {path}")
    return path


def write_file(path: str | Path, arrays: dict[str, np.ndarray], info: dict) -> Path:
    """Write a joint-space model file, with its checksum, through a temporary file (a crash
    leaves no half file)."""
    from puba_env.dataset import write_bytes_atomic
    path = check_output_path(path)
    buf = io.BytesIO()
    np.savez(buf, format=np.array(FORMAT), info=np.array(json.dumps(info)), **arrays)
    return write_bytes_atomic(path, with_checksum(buf.getvalue()))


def num_layers(arrays: dict[str, np.ndarray]) -> int:
    n = 0
    while f"w{n}" in arrays:
        n += 1
    return n


class BodyKinematics:
    """Joint angles (B, nq) rad to keypoints (B, 13, 2) in canonical-image pixels, compiled.

    Handles what the proxy agent's model holds: a tree of bodies with fixed offsets and
    orientations, hinge joints (several per body, applied in order about their anchors) and
    keypoint sites fixed to bodies.
    """

    def __init__(self, agent: ProxyAgent) -> None:
        m = agent.model
        if np.any(m.jnt_type != mujoco.mjtJoint.mjJNT_HINGE):
            raise ValueError("BodyKinematics handles hinge joints only")
        mats = np.zeros((m.nbody, 9))
        for b in range(m.nbody):
            mujoco.mju_quat2Mat(mats[b], m.body_quat[b])
        self.parent = m.body_parentid.astype(np.int64)
        self.body_pos = np.ascontiguousarray(m.body_pos, dtype=np.float64)
        self.body_mat = mats.reshape(-1, 3, 3)
        self.jnt_start = m.body_jntadr.astype(np.int64)
        self.jnt_num = m.body_jntnum.astype(np.int64)
        self.axis = np.ascontiguousarray(m.jnt_axis, dtype=np.float64)
        self.anchor = np.ascontiguousarray(m.jnt_pos, dtype=np.float64)
        self.qadr = m.jnt_qposadr.astype(np.int64)
        self.site_body = m.site_bodyid[agent.site_ids].astype(np.int64)
        self.site_pos = np.ascontiguousarray(m.site_pos[agent.site_ids], dtype=np.float64)
        cam = agent.camera
        self.cam = np.array([cam.focal_px, 0.5 * cam.width, 0.5 * cam.height])
        self.cam_pos = np.asarray(cam.position, dtype=np.float64)
        self.cam_rot = np.ascontiguousarray(cam.rotation, dtype=np.float64)
        self.nq = m.nq
        self.num_keypoints = len(agent.site_ids)
        self._args = (self.parent, self.body_pos, self.body_mat, self.jnt_start, self.jnt_num,
                      self.axis, self.anchor, self.qadr, self.site_body, self.site_pos,
                      self.cam, self.cam_pos, self.cam_rot)

    def __call__(self, qpos: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        q = np.ascontiguousarray(qpos, dtype=np.float64)
        if q.ndim != 2 or q.shape[1] != self.nq:
            raise ValueError(f"qpos must be (B, {self.nq}), got {q.shape}")
        if out is None:
            out = np.empty((len(q), self.num_keypoints, 2))
        elif out.shape != (len(q), self.num_keypoints, 2) or out.dtype != np.float64:
            raise ValueError(f"out must be float64 ({len(q)}, {self.num_keypoints}, 2), got "
                             f"{out.dtype}{out.shape}")
        return self.into(q, out)

    def into(self, q: np.ndarray, out: np.ndarray) -> np.ndarray:
        """`__call__` without its checks, for a step's own buffers: q C-contiguous float64
        (B, nq), out float64 (B, 13, 2)."""
        _keypoints(q, *self._args, out)
        return out


@njit(fastmath=True)
def _keypoints(q, parent, body_pos, body_mat, jnt_start, jnt_num, axis, anchor, qadr,
               site_body, site_pos, cam, cam_pos, cam_rot, out):
    nb = parent.shape[0]
    rot = np.empty((nb, 3, 3))
    pos = np.empty((nb, 3))
    r = np.empty((3, 3))
    tmp = np.empty((3, 3))
    rr = np.empty((3, 3))
    for e in range(q.shape[0]):
        for i in range(3):
            pos[0, i] = 0.0
            for j in range(3):
                rot[0, i, j] = 1.0 if i == j else 0.0
        for b in range(1, nb):
            p = parent[b]
            for i in range(3):
                s = pos[p, i]
                for k in range(3):
                    s += rot[p, i, k] * body_pos[b, k]
                pos[b, i] = s
                for j in range(3):
                    s = 0.0
                    for k in range(3):
                        s += rot[p, i, k] * body_mat[b, k, j]
                    r[i, j] = s
            for jj in range(jnt_start[b], jnt_start[b] + jnt_num[b]):
                # MuJoCo: rotate about the anchor, which stays where it is.
                ax, ay, az = axis[jj, 0], axis[jj, 1], axis[jj, 2]
                th = q[e, qadr[jj]]
                sn, cs = math.sin(th), math.cos(th)
                c1 = 1.0 - cs
                tmp[0, 0] = cs + ax * ax * c1
                tmp[0, 1] = ax * ay * c1 - az * sn
                tmp[0, 2] = ax * az * c1 + ay * sn
                tmp[1, 0] = ay * ax * c1 + az * sn
                tmp[1, 1] = cs + ay * ay * c1
                tmp[1, 2] = ay * az * c1 - ax * sn
                tmp[2, 0] = az * ax * c1 - ay * sn
                tmp[2, 1] = az * ay * c1 + ax * sn
                tmp[2, 2] = cs + az * az * c1
                for i in range(3):
                    for j in range(3):
                        s = 0.0
                        for k in range(3):
                            s += r[i, k] * tmp[k, j]
                        rr[i, j] = s
                for i in range(3):
                    # anchor (world) = x + r a;  x' = anchor - r' a
                    s = 0.0
                    for k in range(3):
                        s += (r[i, k] - rr[i, k]) * anchor[jj, k]
                    pos[b, i] += s
                for i in range(3):
                    for j in range(3):
                        r[i, j] = rr[i, j]
            for i in range(3):
                for j in range(3):
                    rot[b, i, j] = r[i, j]
        for si in range(site_body.shape[0]):
            b = site_body[si]
            pc0 = 0.0
            pc1 = 0.0
            pc2 = 0.0
            for i in range(3):
                w = pos[b, i] - cam_pos[i]
                for k in range(3):
                    w += rot[b, i, k] * site_pos[si, k]
                pc0 += w * cam_rot[i, 0]
                pc1 += w * cam_rot[i, 1]
                pc2 += w * cam_rot[i, 2]
            depth = -pc2
            out[e, si, 0] = cam[1] + cam[0] * pc0 / depth
            out[e, si, 1] = cam[2] - cam[0] * pc1 / depth


@njit(fastmath={"contract", "reassoc", "nsz", "arcp"})
def _features(q, qd, tau, lo, hi, limit, qd_std, out):
    D = q.shape[1]
    for e in range(q.shape[0]):
        for d in range(D):
            mid, half = 0.5 * (lo[d] + hi[d]), 0.5 * (hi[d] - lo[d])
            x = q[e, d]
            t = tau[e, d] / limit[d]
            out[e, d] = (x - mid) / half
            out[e, D + d] = math.sin(x)
            out[e, 2 * D + d] = math.cos(x)
            out[e, 3 * D + d] = qd[e, d] / qd_std[d]
            out[e, 4 * D + d] = min(max(t, -1.0), 1.0)
            out[e, 5 * D + d] = 1.0 if x <= lo[d] + AT_LIMIT_RAD else 0.0
            out[e, 6 * D + d] = 1.0 if x >= hi[d] - AT_LIMIT_RAD else 0.0


@njit(fastmath={"contract", "reassoc", "nsz", "arcp"}, error_model="numpy")
def _dense(x, w, b, out, silu):
    O, n_in = w.shape
    for e in range(x.shape[0]):
        # Four outputs at a time share each load of x (15 % faster than one at a time).
        o = 0
        while o + 4 <= O:
            s0, s1, s2, s3 = b[o], b[o + 1], b[o + 2], b[o + 3]
            for i in range(n_in):
                xi = x[e, i]
                s0 += w[o, i] * xi
                s1 += w[o + 1, i] * xi
                s2 += w[o + 2, i] * xi
                s3 += w[o + 3, i] * xi
            out[e, o], out[e, o + 1], out[e, o + 2], out[e, o + 3] = s0, s1, s2, s3
            o += 4
        while o < O:
            s = b[o]
            for i in range(n_in):
                s += w[o, i] * x[e, i]
            out[e, o] = s
            o += 1
        if silu:
            # A pass of its own (compiled without "reassoc"), eight lanes wide.
            silu_row(out, e)


@njit(fastmath={"nsz"})
def _integrate(q, qd, dqd, dqd_std, lo, hi, dt):
    """qd += dqd x scale; q += dt qd; the simulator's projection into the ranges."""
    for e in range(q.shape[0]):
        for d in range(q.shape[1]):
            v = qd[e, d] + np.float64(dqd[e, d]) * dqd_std[d]
            x = q[e, d] + dt * v
            if x > hi[d]:
                x = hi[d]
                v = min(v, 0.0)
            elif x < lo[d]:
                x = lo[d]
                v = max(v, 0.0)
            q[e, d] = x
            qd[e, d] = v


class JointSpaceModel:
    """A joint-space model file's step in numpy and numba: `step(q, qd, tau)` advances
    (B, nq) angles and velocities in place under torques (B, nq) N·m; `keypoints(q)` are
    the body's. `num_threads`: BLAS threads of large batches' products (None: numpy's
    setting)."""

    def __init__(self, path: str | Path, agent: ProxyAgent | None = None,
                 num_threads: int | None = None) -> None:
        from puba_env.dynamics.inference import BlasThreads
        self._blas = BlasThreads(num_threads) if num_threads is not None else None
        from puba_env.shared import shared
        self.agent = agent or ProxyAgent()
        # One read-only copy of a file's weights for every model of the process.
        arrays, info = shared(read_file, path)
        self.info = dict(info)
        self.path = Path(path)
        n = num_layers(arrays)
        D = self.agent.num_dofs
        try:
            self.layers = [(np.ascontiguousarray(arrays[f"w{i}"], dtype=np.float32),
                            np.ascontiguousarray(arrays[f"b{i}"], dtype=np.float32))
                           for i in range(n)]
            self.qd_std = np.asarray(arrays["qd_std"], dtype=np.float64)
            self.dqd_std = np.asarray(arrays["dqd_std"], dtype=np.float64)
        except KeyError as exc:
            raise ValueError(f"{path} lacks the array {exc} of a joint-space model") from exc
        widths = [w.shape for w, _ in self.layers]
        if n < 2 or widths[0][1] != 7 * D or widths[-1][0] != D or any(
                a[0] != b[1] for a, b in zip(widths, widths[1:])) or self.qd_std.shape != (D,):
            raise ValueError(f"{path}: layers {widths} do not fit a joint-space model of "
                             f"{D} DoFs")
        a = self.agent
        self.lo, self.hi = np.asarray(a.lower, float), np.asarray(a.upper, float)
        self.limit = np.asarray(a.torque_limit, float)
        self.dt = float(a.dt)
        self.fk = BodyKinematics(a)
        self._buffers: dict[int, list[np.ndarray]] = {}

    def _scratch(self, B: int) -> list[np.ndarray]:
        if B not in self._buffers:
            if len(self._buffers) > 4:
                self._buffers.clear()
            # The features go straight into the MLP's float32 input (rounded as a cast
            # would), so a step allocates nothing.
            self._buffers[B] = [np.empty((B, 7 * self.agent.num_dofs), dtype=np.float32)] + [
                np.empty((B, w.shape[0]), dtype=np.float32) for w, _ in self.layers]
        return self._buffers[B]

    def step(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> None:
        """Advance float64 C-contiguous (B, nq) q and qd in place by one step."""
        B = len(q)
        feats, *outs = self._scratch(B)
        _features(q, qd, np.ascontiguousarray(tau, dtype=np.float64), self.lo, self.hi,
                  self.limit, self.qd_std, feats)
        x = feats
        last = len(self.layers) - 1
        if B <= SMALL_BATCH:
            for i, ((w, b), out) in enumerate(zip(self.layers, outs)):
                _dense(x, w, b, out, i < last)
                x = out
        else:
            with self._blas or contextlib.nullcontext():
                for i, ((w, b), out) in enumerate(zip(self.layers, outs)):
                    np.matmul(x, w.T, out=out)
                    if i < last:
                        bias_silu(out, b)
                    else:
                        out += b
                    x = out
        _integrate(q, qd, x, self.dqd_std, self.lo, self.hi, self.dt)

    def keypoints(self, q: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        return self.fk(q, out)

    def rollout(self, qpos0: np.ndarray, qvel0: np.ndarray, torque: np.ndarray,
                batch: int = 4096) -> np.ndarray:
        """Keypoints (N, T, 13, 2) px of rollouts from (N, nq) starts under torques
        (N, T, nq) N·m (the body's kinematics of the angles, no offset)."""
        torque = np.asarray(torque, dtype=np.float64)
        N, T = torque.shape[:2]
        out = np.empty((N, T, self.fk.num_keypoints, 2))
        for i in range(0, N, batch):
            q = np.array(qpos0[i:i + batch], dtype=np.float64)
            qd = np.array(qvel0[i:i + batch], dtype=np.float64)
            for t in range(T):
                self.step(q, qd, torque[i:i + batch, t])
                out[i:i + batch, t] = self.keypoints(q)
        return out
