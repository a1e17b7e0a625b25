"""Wrist targets the body can reach: a target out of reach becomes the nearest point towards it.

A user clicks anywhere in their photo; the proxy body's arms are only so long, and the envs
take targets inside the canonical image only. So each wrist's target is moved along the line
from its shoulder towards the target, as far as the hand can go: no further than the arm's
length from the shoulder (the upper arm and forearm stretched in the image plane, as the
canonical camera sees the proxy at rest), inside the canonical image, and inside the range
the wrists took in the training data (where the policies learned to reach). The arm then
points at the target, and a reachable target is left where it is. A wrist already beyond
those bounds (a photo of a pose the data never held) counts them as reachable where it is.
"""

from __future__ import annotations

import numpy as np

from puba_env.skeleton import KEYPOINT_INDEX as K

#: (shoulder, elbow, wrist) keypoint indices of the right and the left arm, in target order.
ARMS = ((K["r_shoulder"], K["r_elbow"], K["r_wrist"]), (K["l_shoulder"], K["l_elbow"], K["l_wrist"]))


def arm_lengths(rest: np.ndarray) -> np.ndarray:
    """The right and left arm's length (2,), canonical px, from keypoints (13, 2) of a pose
    whose arms hang straight in the image plane (the proxy's rest pose)."""
    rest = np.asarray(rest, np.float64)
    return np.array([np.linalg.norm(rest[e] - rest[s]) + np.linalg.norm(rest[w] - rest[e])
                     for s, e, w in ARMS])


def clamp_targets(targets: np.ndarray, keypoints: np.ndarray, reach: np.ndarray,
                  low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Wrist targets (..., 2, 2) (right, left; canonical px) moved towards their shoulders in
    ``keypoints`` (13, 2), the body now, until each lies within ``reach`` (2,) px of its
    shoulder and inside the box ``low``..``high`` (each (2, 2): per wrist, u and v)."""
    tg = np.asarray(targets, np.float64)
    x = np.asarray(keypoints, np.float64)
    if tg.shape[-2:] != (2, 2) or not np.all(np.isfinite(tg)):
        raise ValueError(f"wrist targets must be finite with shape (..., 2, 2), got {tg.shape}")
    out = np.empty_like(tg)
    for w, (s, _, wr) in enumerate(ARMS):
        sh, now = x[s], x[wr]
        # The body's present place always counts as reachable.
        lo = np.minimum(np.minimum(low[w], high[w]), now)
        hi = np.maximum(np.maximum(low[w], high[w]), now)
        radius = max(float(reach[w]), float(np.linalg.norm(now - sh)))
        p = tg[..., w, :]
        d = p - sh
        t = np.ones(p.shape[:-1])
        n = np.linalg.norm(d, axis=-1)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.minimum(t, np.where(n > radius, radius / n, 1.0))
            if np.all((sh >= lo) & (sh <= hi)):
                for a in range(2):
                    da = d[..., a]
                    lim = np.where(da > 0, (hi[a] - sh[a]) / da, np.where(da < 0, (lo[a] - sh[a]) / da, np.inf))
                    t = np.minimum(t, lim)
        t = np.clip(t, 0.0, 1.0)[..., None]
        out[..., w, :] = np.clip(sh + t * d, lo, hi)
    return out
