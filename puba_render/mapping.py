"""The 4-DoF map between a photo's pixels and the canonical pose space of the envs.

The dynamics model and the policies only know poses in the 256x256 canonical image of
`puba_env.camera.Camera`. The paper normalises a photo's 2D pose into that space with a
"4-DoF linear transformation" (a scale and a translation per axis); the synthesized canonical
motion is mapped back to the photo with its inverse. The map is fitted by least squares between
the photo's keypoints and a canonical reference pose (for example the proxy agent's rest pose),
by default on the torso and head keypoints only: those barely depend on what the arms are
doing, so a photo with raised arms still gets the right scale.

It also retargets motion between subjects ("aligning the source 2D pose sequence with the
target's scale and pelvis position").
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from puba_env.skeleton import KEYPOINT_INDEX, NUM_KEYPOINTS

#: Keypoints whose layout does not depend on the arm pose: pelvis, hips, spine, thorax, nose,
#: head and shoulders.
TORSO_INDICES: tuple[int, ...] = tuple(
    KEYPOINT_INDEX[n]
    for n in ("hip", "r_hip", "l_hip", "spine", "thorax", "nose", "head", "l_shoulder", "r_shoulder")
)
PELVIS: int = KEYPOINT_INDEX["hip"]


def _points(points: np.ndarray, name: str) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.shape[-1] != 2:
        raise ValueError(f"{name} must have shape (..., 2), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return p


@dataclass(frozen=True)
class PoseMapping:
    """canonical = scale * photo + translation, per axis (u, v): the paper's 4-DoF map."""

    scale_x: float
    scale_y: float
    translation_x: float
    translation_y: float

    def __post_init__(self) -> None:
        for name in ("scale_x", "scale_y"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be positive and finite, got {v}")

    @property
    def scale(self) -> np.ndarray:
        return np.array([self.scale_x, self.scale_y])

    @property
    def translation(self) -> np.ndarray:
        return np.array([self.translation_x, self.translation_y])

    def to_canonical(self, points: np.ndarray) -> np.ndarray:
        """Photo pixels (..., 2) to canonical pixels (..., 2)."""
        return _points(points, "points") * self.scale + self.translation

    def to_photo(self, points: np.ndarray) -> np.ndarray:
        """Canonical pixels (..., 2) to photo pixels (..., 2); the exact inverse of to_canonical."""
        return (_points(points, "points") - self.translation) / self.scale

    def inverse(self) -> PoseMapping:
        """The map from canonical to photo pixels as a PoseMapping of its own."""
        sx, sy = 1.0 / self.scale_x, 1.0 / self.scale_y
        return PoseMapping(sx, sy, -self.translation_x * sx, -self.translation_y * sy)

    @classmethod
    def identity(cls) -> PoseMapping:
        return cls(1.0, 1.0, 0.0, 0.0)

    @classmethod
    def fit(
        cls,
        photo_keypoints: np.ndarray,
        canonical_reference: np.ndarray,
        indices: Sequence[int] | None = TORSO_INDICES,
        weights: np.ndarray | None = None,
        uniform: bool = False,
    ) -> PoseMapping:
        """Least-squares map taking ``photo_keypoints`` (K, 2) onto ``canonical_reference`` (K, 2).

        ``indices`` picks the keypoints used in the fit (default: torso and head; None: all);
        ``weights`` (K,) weights each keypoint. ``uniform=True`` fits one scale for both axes
        (a similarity without rotation), which is safer when the photo's pose differs a lot
        from the reference, e.g. a person seen at an angle whose shoulders look narrow.
        """
        src = _points(photo_keypoints, "photo_keypoints")
        dst = _points(canonical_reference, "canonical_reference")
        if src.shape != dst.shape or src.ndim != 2:
            raise ValueError(f"keypoint arrays must both be (K, 2), got {src.shape} and {dst.shape}")
        w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=np.float64)
        if w.shape != (len(src),) or np.any(w < 0):
            raise ValueError(f"weights must be non-negative with shape ({len(src)},)")
        if indices is not None:
            mask = np.zeros(len(src), bool)
            mask[list(indices)] = True
            w = np.where(mask, w, 0.0)
        if np.count_nonzero(w) < 2:
            raise ValueError("the fit needs at least two weighted keypoints")
        wsum = w.sum()
        ms = (w[:, None] * src).sum(0) / wsum
        md = (w[:, None] * dst).sum(0) / wsum
        cs, cd = src - ms, dst - md
        var = (w[:, None] * cs**2).sum(0)
        cov = (w[:, None] * cs * cd).sum(0)
        if uniform:
            if var.sum() <= 1e-12:
                raise ValueError("the photo keypoints used for the fit all coincide")
            s = np.full(2, cov.sum() / var.sum())
        else:
            if np.any(var <= 1e-12 * max(var.max(), 1.0)):
                raise ValueError(
                    "the photo keypoints used for the fit do not spread along both axes; "
                    "use uniform=True or more keypoints"
                )
            s = cov / var
        if np.any(s <= 0):
            raise ValueError(
                f"the fitted scale {s} is not positive: the photo pose is mirrored or flipped "
                "relative to the reference (are left and right swapped?)"
            )
        t = md - s * ms
        return cls(float(s[0]), float(s[1]), float(t[0]), float(t[1]))


def body_size(keypoints: np.ndarray, indices: Sequence[int] = TORSO_INDICES) -> float:
    """Root-mean-square distance of the given keypoints (..., K, 2) from the pelvis: a scale
    measure that does not depend on the arm pose."""
    kp = _points(keypoints, "keypoints")
    d = kp[..., list(indices), :] - kp[..., PELVIS : PELVIS + 1, :]
    return float(np.sqrt(np.mean(np.sum(d**2, axis=-1))))


def retarget(
    sequence: np.ndarray,
    target_keypoints: np.ndarray,
    source_reference: np.ndarray | None = None,
) -> np.ndarray:
    """Apply a keypoint sequence (T, 13, 2) of one subject to another subject's pose.

    The sequence is scaled about its pelvis by the ratio of body sizes (target over source,
    see `body_size`) and moved so that its pelvis sits on the target's pelvis. The source's
    size and pelvis are taken from ``source_reference`` (13, 2), default the first frame.
    """
    seq = _points(sequence, "sequence")
    if seq.ndim != 3 or seq.shape[1] != NUM_KEYPOINTS:
        raise ValueError(f"sequence must have shape (T, {NUM_KEYPOINTS}, 2), got {seq.shape}")
    tgt = _points(target_keypoints, "target_keypoints")
    ref = seq[0] if source_reference is None else _points(source_reference, "source_reference")
    if tgt.shape != (NUM_KEYPOINTS, 2) or ref.shape != (NUM_KEYPOINTS, 2):
        raise ValueError("target_keypoints and source_reference must have shape (13, 2)")
    src_size = body_size(ref)
    if src_size <= 1e-9:
        raise ValueError("the source reference pose has zero size")
    s = body_size(tgt) / src_size
    return (seq - ref[PELVIS]) * s + tgt[PELVIS]
