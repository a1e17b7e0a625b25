"""The MuJoCo proxy agent: a 3D human upper body whose joint torques are PUBA's actions.

The agent is what gives the 2D state its physics: the data pipeline runs inverse kinematics and
inverse dynamics on it, simulates it forward, and projects its landmarks through the canonical
camera. This module loads the model and offers its description (degrees of freedom, ranges,
torque limits) and batched forward kinematics. Inverse kinematics, inverse dynamics and forward
simulation live in their own modules and take a `ProxyAgent`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import mujoco
import numpy as np

from puba_env.camera import Camera
from puba_env.skeleton import KEYPOINT_NAMES, NUM_KEYPOINTS

#: The frame rate of every trajectory in PUBA; it equals the model's timestep.
FPS: int = 50


def default_model_path() -> Path:
    """Path of the shipped MJCF file of the proxy agent."""
    return Path(str(resources.files("puba_env") / "assets" / "upper_body.xml"))


@dataclass(frozen=True)
class Dof:
    """One actuated hinge of the proxy agent."""

    name: str
    range_rad: tuple[float, float]
    torque_limit: float  # N·m: the motor's gear with ctrl in [-1, 1]
    damping: float  # N·m·s/rad
    stiffness: float  # N·m/rad, passive spring to 0 rad
    armature: float  # kg·m²


#: A relaxed standing pose: arms hanging a little away from the body, elbows slightly bent.
REST_POSE_DEG: dict[str, float] = {
    "l_shoulder_abd": 8.0,
    "r_shoulder_abd": 8.0,
    "l_elbow": 10.0,
    "r_elbow": 10.0,
}


class ProxyAgent:
    """The proxy agent's MuJoCo model with the camera that observes it.

    Joint angles `qpos` are in radians in the order of `dofs`; `nq == nv == nu == len(dofs)`.
    """

    def __init__(self, model_path: str | Path | None = None, camera: Camera | None = None) -> None:
        path = Path(model_path) if model_path is not None else default_model_path()
        try:
            self.model = mujoco.MjModel.from_xml_path(str(path))
        except Exception as exc:  # mujoco raises ValueError with its own message
            raise ValueError(f"cannot load the proxy agent model {path}: {exc}") from exc
        self.model_path = path
        self.camera = camera if camera is not None else Camera()
        m = self.model
        if not (m.nq == m.nv == m.nu):
            raise ValueError(f"{path}: expected one hinge and one motor per DoF, got "
                             f"nq={m.nq}, nv={m.nv}, nu={m.nu}")
        if abs(m.opt.timestep - 1.0 / FPS) > 1e-12:
            raise ValueError(f"{path}: timestep must be 1/{FPS} s, got {m.opt.timestep}")
        # Discrete inverse dynamics: mj_inverse becomes the exact inverse of mj_step.
        m.opt.enableflags |= int(mujoco.mjtEnableBit.mjENBL_INVDISCRETE)
        self.site_ids = np.array([m.site(name).id for name in KEYPOINT_NAMES])
        dofs = []
        for i in range(m.nu):
            jnt = m.actuator_trnid[i, 0]
            if m.actuator_trnid[i, 0] != i or m.jnt_type[jnt] != mujoco.mjtJoint.mjJNT_HINGE:
                raise ValueError(f"{path}: actuator {i} must drive hinge joint {i}")
            dofs.append(Dof(
                name=m.joint(jnt).name,
                range_rad=(float(m.jnt_range[jnt, 0]), float(m.jnt_range[jnt, 1])),
                torque_limit=float(m.actuator_gear[i, 0]),
                damping=float(m.dof_damping[jnt]),
                stiffness=float(m.jnt_stiffness[jnt]),
                armature=float(m.dof_armature[jnt]),
            ))
        self.dofs: tuple[Dof, ...] = tuple(dofs)
        self.dof_names: tuple[str, ...] = tuple(d.name for d in dofs)
        self.lower = np.array([d.range_rad[0] for d in dofs])
        self.upper = np.array([d.range_rad[1] for d in dofs])
        self.torque_limit = np.array([d.torque_limit for d in dofs])
        self._data = mujoco.MjData(m)

    @property
    def num_dofs(self) -> int:
        return self.model.nu

    @property
    def dt(self) -> float:
        return float(self.model.opt.timestep)

    @property
    def total_mass(self) -> float:
        """Mass of the moving bodies (everything above the fixed pelvis), kg."""
        return float(self.model.body_subtreemass[self.model.body("torso").id])

    def dof_index(self, name: str) -> int:
        try:
            return self.dof_names.index(name)
        except ValueError:
            raise KeyError(f"unknown DoF {name!r}; known: {', '.join(self.dof_names)}") from None

    def rest_qpos(self) -> np.ndarray:
        q = np.zeros(self.num_dofs)
        for name, deg in REST_POSE_DEG.items():
            q[self.dof_index(name)] = np.radians(deg)
        return q

    def check_qpos(self, qpos: np.ndarray) -> np.ndarray:
        qpos = np.asarray(qpos, dtype=np.float64)
        if qpos.shape[-1:] != (self.num_dofs,):
            raise ValueError(f"qpos must end with {self.num_dofs} DoFs, got shape {qpos.shape}")
        if not np.all(np.isfinite(qpos)):
            raise ValueError("qpos contains NaN or infinite values")
        return qpos

    def landmarks(self, qpos: np.ndarray) -> np.ndarray:
        """Forward kinematics: joint angles (..., nq) to 3D keypoints (..., 13, 3), metres."""
        qpos = self.check_qpos(qpos)
        flat = qpos.reshape(-1, self.num_dofs)
        out = np.empty((flat.shape[0], NUM_KEYPOINTS, 3))
        m, d = self.model, self._data
        for i, q in enumerate(flat):
            d.qpos[:] = q
            mujoco.mj_kinematics(m, d)
            out[i] = d.site_xpos[self.site_ids]
        return out.reshape(qpos.shape[:-1] + (NUM_KEYPOINTS, 3))

    def keypoints(self, qpos: np.ndarray) -> np.ndarray:
        """Joint angles (..., nq) to 2D keypoints (..., 13, 2) in canonical-image pixels."""
        return self.camera.project(self.landmarks(qpos))

    def clip_qpos(self, qpos: np.ndarray) -> np.ndarray:
        """Clip joint angles into the joint ranges."""
        return np.clip(qpos, self.lower, self.upper)

    def dof_table_markdown(self) -> str:
        """The DoF table (name, range in degrees, torque limit, damping, stiffness, armature)."""
        rows = ["| DoF | range (deg) | torque limit (N·m) | damping (N·m·s/rad) "
                "| stiffness (N·m/rad) | armature (kg·m²) |", "|---|---|---|---|---|---|"]
        for d in self.dofs:
            lo, hi = np.degrees(d.range_rad)
            rows.append(f"| {d.name} | {lo:.0f} to {hi:.0f} | {d.torque_limit:g} | {d.damping:g} "
                        f"| {d.stiffness:g} | {d.armature:g} |")
        return "\n".join(rows)


@functools.lru_cache(maxsize=1)
def shared_agent() -> ProxyAgent:
    """The default proxy agent, built once per process, for read-only uses (its DoF names, the
    holding torque of a pose)."""
    return ProxyAgent()
