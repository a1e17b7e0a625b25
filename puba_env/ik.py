"""Inverse kinematics of the proxy agent to 3D landmarks or to 2D keypoints.

Mocap retargeting, the reaching augmentation and the 3D-simulation baseline all need joint
angles that put the agent's landmarks where a target says. This solves a bounded nonlinear
least-squares problem with MuJoCo's own minimiser and site Jacobians:

    min_q  Σ_k w_k ‖p_k(q) − p̄_k‖²  +  λ ‖q − q_prior‖²,   lower ≤ q ≤ upper

with p in metres (3D) or in pixels scaled to metres at the subject's depth (2D). The prior term
(λ small) is what makes the problem well posed where the landmarks do not say everything: the
twist of the upper arm with a straight elbow, and depth in the 2D case. Solving a sequence
warm-starts each frame from the previous solution and pulls it towards it. A target outside the
reachable set returns the nearest reachable pose; only malformed input raises.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from mujoco import minimize

from puba_env.agent import ProxyAgent
from puba_env.skeleton import NUM_KEYPOINTS


@dataclass(frozen=True)
class IKResult:
    qpos: np.ndarray  # (nq,) or (T, nq)
    error: np.ndarray  # weighted-mean landmark error per frame: metres (3D) or pixels (2D)


class InverseKinematics:
    """IK solver bound to one agent; keeps its own MjData so it can be reused cheaply."""

    def __init__(self, agent: ProxyAgent, prior_weight: float = 1e-6, max_iter: int = 100,
                 restarts: int = 64, patience: int | None = 16) -> None:
        """`restarts`: random restarts at most when the first solution misses; `patience`:
        stop them after that many in a row that lower the best cost by less than 0.1 %
        (None: try them all). Targets no pose reaches (keypoints off the body's fixed
        pelvis, say) end every restart in the same minimum, and trying all 64 takes
        seconds; poses the body can take are found within a few."""
        if prior_weight < 0:
            raise ValueError(f"prior_weight must be >= 0, got {prior_weight}")
        if patience is not None and patience < 1:
            raise ValueError(f"patience must be >= 1 or None, got {patience}")
        self.agent = agent
        self.prior_weight = float(prior_weight)
        self.max_iter = int(max_iter)
        self.restarts = int(restarts)
        self.patience = patience
        self._data = mujoco.MjData(agent.model)
        self._jacp = np.zeros((3, agent.model.nv))

    # -- kinematics with Jacobians ---------------------------------------------------------
    def _landmarks_and_jac(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m, d = self.agent.model, self._data
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        pos = d.site_xpos[self.agent.site_ids].copy()
        jac = np.empty((NUM_KEYPOINTS, 3, m.nv))
        for k, sid in enumerate(self.agent.site_ids):
            mujoco.mj_jacSite(m, d, self._jacp, None, int(sid))
            jac[k] = self._jacp
        return pos, jac

    def _check_weights(self, weights: np.ndarray | None) -> np.ndarray:
        if weights is None:
            return np.ones(NUM_KEYPOINTS)
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (NUM_KEYPOINTS,) or np.any(w < 0) or not np.all(np.isfinite(w)):
            raise ValueError(f"weights must be {NUM_KEYPOINTS} finite values >= 0, got {w}")
        return w

    def _solve(self, residual_and_jac, q_init: np.ndarray, q_prior: np.ndarray,
               good_enough: float, restarts: int | None, prior_weight: float | None = None
               ) -> np.ndarray:
        """Minimise from `q_init`; if the data term stays above `good_enough` (a squared
        residual), retry from a few fixed random starts and keep the lowest total cost."""
        a = self.agent
        lam = self.prior_weight if prior_weight is None else float(prior_weight)
        sqrt_lam = np.sqrt(lam)

        def residual(x: np.ndarray) -> np.ndarray:
            cols = [np.concatenate([residual_and_jac(xi)[0], sqrt_lam * (xi - q_prior)])
                    for xi in x.T]
            return np.stack(cols, axis=1)

        def jacobian(x: np.ndarray, r: np.ndarray) -> np.ndarray:
            j = residual_and_jac(x[:, 0])[1]
            return np.concatenate([j, sqrt_lam * np.eye(a.num_dofs)], axis=0)

        def run(x0: np.ndarray) -> tuple[np.ndarray, float, float]:
            x, _ = minimize.least_squares(np.clip(x0, a.lower, a.upper), residual,
                                          bounds=(a.lower, a.upper), jacobian=jacobian,
                                          max_iter=self.max_iter, verbose=0)
            x = np.clip(x, a.lower, a.upper)
            data = float(np.sum(residual_and_jac(x)[0] ** 2))
            return x, data, data + lam * float(np.sum((x - q_prior) ** 2))

        restarts = self.restarts if restarts is None else restarts
        best = run(q_init)
        if best[1] > good_enough and restarts > 0:
            # Fixed seed: IK stays deterministic. Starts mix the prior with uniform samples.
            rng = np.random.default_rng(12345)
            stale = 0
            for _ in range(restarts):
                u = rng.uniform(a.lower, a.upper)
                cand = run(u if rng.random() < 0.5 else 0.5 * (u + q_prior))
                stale = 0 if cand[2] < (1.0 - 1e-3) * best[2] else stale + 1
                if cand[2] < best[2]:
                    best = cand
                if best[1] <= good_enough or (self.patience is not None
                                              and stale >= self.patience):
                    break
        if best[1] > good_enough and restarts > 0:
            # The prior biases the fit by up to a few mm; re-centre it on the solution so it
            # only keeps the unobservable directions where they are.
            q_prior = best[0]
            best = run(best[0])
        return best[0]

    # -- 3D --------------------------------------------------------------------------------
    def solve(self, targets: np.ndarray, q_init: np.ndarray | None = None,
              q_prior: np.ndarray | None = None, weights: np.ndarray | None = None,
              restarts: int | None = None, prior_weight: float | None = None) -> IKResult:
        """Joint angles whose 3D landmarks best match `targets` (13, 3), metres, world frame.

        Landmarks with weight 0 (or NaN targets) are ignored. `q_init` defaults to the rest
        pose, `q_prior` to `q_init`. `restarts` overrides the solver's number of random
        restarts, tried only when the first solution misses a landmark by more than ~1 mm;
        `prior_weight` overrides λ for this call.
        """
        targets = np.asarray(targets, dtype=np.float64)
        if targets.shape != (NUM_KEYPOINTS, 3):
            raise ValueError(f"3D IK targets must be ({NUM_KEYPOINTS}, 3), got {targets.shape}")
        w = self._check_weights(weights) * np.all(np.isfinite(targets), axis=1)
        if not np.any(w > 0):
            raise ValueError("3D IK needs at least one finite target with a positive weight")
        tgt = np.nan_to_num(targets)
        sw = np.sqrt(w)[:, None]
        q_init = self.agent.rest_qpos() if q_init is None else self.agent.check_qpos(q_init)
        q_prior = q_init if q_prior is None else self.agent.check_qpos(q_prior)

        def res_jac(q):
            pos, jac = self._landmarks_and_jac(q)
            return ((pos - tgt) * sw).ravel(), (jac * sw[:, :, None]).reshape(-1, jac.shape[-1])

        # Restart unless every landmark is within about 1 mm.
        q = self._solve(res_jac, q_init, q_prior, float(np.sum(w)) * 1e-6, restarts,
                        prior_weight)
        err = np.linalg.norm(self.agent.landmarks(q) - tgt, axis=1)
        return IKResult(qpos=q, error=np.asarray(np.sum(err * w) / np.sum(w)))

    def solve_sequence(self, targets: np.ndarray, q_init: np.ndarray | None = None,
                       weights: np.ndarray | None = None, progress: bool = False,
                       pull_weight: float = 1e-4) -> IKResult:
        """Solve frames (T, 13, 3) in order, each warm-started from and pulled to the last.

        Only the first frame may restart: later frames stay on the branch found, so the
        motion is continuous. `pull_weight` (λ towards the previous frame) is stronger than
        the single-frame default: where the landmarks leave a joint free (the twist of a
        straight arm) a weak pull lets it flip between frames, which inverse dynamics turns
        into torque spikes.
        """
        targets = np.asarray(targets, dtype=np.float64)
        if targets.ndim != 3:
            raise ValueError(f"sequence targets must be (T, {NUM_KEYPOINTS}, 3), got {targets.shape}")
        qs, errs = [], []
        q = self.agent.rest_qpos() if q_init is None else q_init
        frames = range(targets.shape[0])
        if progress:
            from tqdm import tqdm
            frames = tqdm(frames, desc="inverse kinematics", unit="frame")
        for t in frames:
            r = self.solve(targets[t], q_init=q, q_prior=q, weights=weights,
                           restarts=None if t == 0 else 0,
                           prior_weight=None if t == 0 else pull_weight)
            q = r.qpos
            qs.append(q)
            errs.append(r.error)
        return IKResult(qpos=np.array(qs), error=np.array(errs))

    # -- 2D --------------------------------------------------------------------------------
    def solve_2d(self, keypoints_px: np.ndarray, q_init: np.ndarray | None = None,
                 q_prior: np.ndarray | None = None, weights: np.ndarray | None = None,
                 depths: np.ndarray | None = None, depth_weight: float = 1.0,
                 restarts: int | None = None) -> IKResult:
        """Joint angles whose projected keypoints best match `keypoints_px` (13, 2).

        Depth is not observable from one view; it comes from the prior pose (`q_prior`,
        default the rest pose) and, optionally, from per-keypoint depths along the optical
        axis (`depths`, metres, NaN where unknown) weighted by `depth_weight`.
        """
        a = self.agent
        cam = a.camera
        kp = np.asarray(keypoints_px, dtype=np.float64)
        if kp.shape != (NUM_KEYPOINTS, 2):
            raise ValueError(f"2D IK targets must be ({NUM_KEYPOINTS}, 2) pixels, got {kp.shape}")
        w = self._check_weights(weights) * np.all(np.isfinite(kp), axis=1)
        if not np.any(w > 0):
            raise ValueError("2D IK needs at least one finite keypoint with a positive weight")
        kp = np.nan_to_num(kp)
        if depths is None:
            depths = np.full(NUM_KEYPOINTS, np.nan)
        depths = np.asarray(depths, dtype=np.float64)
        if depths.shape != (NUM_KEYPOINTS,):
            raise ValueError(f"depths must have {NUM_KEYPOINTS} entries, got {depths.shape}")
        wd = np.where(np.isfinite(depths), float(depth_weight), 0.0)
        depths = np.nan_to_num(depths)
        q_init = a.rest_qpos() if q_init is None else a.check_qpos(q_init)
        q_prior = q_init if q_prior is None else a.check_qpos(q_prior)
        # Pixels to metres at the subject's depth, so λ means the same as in 3D.
        scale = float(cam.depth(a.landmarks(q_prior)[0])) / cam.focal_px
        sw, swd = np.sqrt(w)[:, None] * scale, np.sqrt(wd)
        view_axis = -cam.rotation[:, 2]  # d depth / d p

        def res_jac(q):
            pos, jac = self._landmarks_and_jac(q)
            px = cam.project(pos)
            jpx = cam.project_jacobian(pos) @ jac  # (13, 2, nv)
            r_px = ((px - kp) * sw).ravel()
            j_px = (jpx * sw[:, :, None]).reshape(-1, jac.shape[-1])
            r_d = swd * (cam.depth(pos) - depths)
            j_d = swd[:, None] * np.einsum("i,kiv->kv", view_axis, jac)
            return np.concatenate([r_px, r_d]), np.concatenate([j_px, j_d], axis=0)

        # Restart unless every keypoint is within about 0.5 px.
        q = self._solve(res_jac, q_init, q_prior, float(np.sum(w)) * (0.5 * scale) ** 2,
                        restarts)
        err = np.linalg.norm(a.keypoints(q) - kp, axis=1)
        return IKResult(qpos=q, error=np.asarray(np.sum(err * w) / np.sum(w)))
