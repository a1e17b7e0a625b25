"""Drive the photo's own skeleton by the canonical motion, bone by bone.

The dynamics move the fitted proxy body in the canonical image. Mapping those keypoints back to
the photo would give the person the proxy's proportions. Instead each of the photo's bones
(parent joint to child joint) turns by the angle its canonical bone has turned since the fitted
start and changes its length by the same ratio (foreshortening), and the joints are chained
from the fixed pelvis outwards. So the first frame is the photo exactly, and the person keeps
their own proportions throughout.

Guards keep the result drawable: optionally (``scale``, photo-to-canonical, given), a photo
bone longer than its canonical bone at the photo's scale turns by proportionally less, so its
end moves no further than the proxy's did (off by default: it breaks the angle transfer of
large motions); a canonical bone shorter than ``min_bone_px`` in the
start has no reliable direction, so its photo bone follows its parent bone's turn instead; and
the length ratio is clipped to ``stretch`` (default 0.3 to 1.1 of the photo's length; at most
``rigid_stretch``, 1.05, for the torso, shoulders, neck and head, whose texture is a face or a chest that
shows any stretch), so that a model that lets a bone grow cannot smear the texture along it.
The same textures show any squeeze too: the lower torso, the chest (spine to thorax, thorax to
shoulders) and the face (nose to head top) shorten to no less than ``rigid_shrink`` (0.95). A
real face that nods or a chest that turns does foreshorten, but a flat photo squeezed along
the bone reads as a squashed face or chest, not as a turn; their bones still turn freely. The
neck is left free, since a nod shows mostly as the nose closing in on the thorax. A nod towards
the camera also shortens the canonical nose-to-crown bone, whose direction then says little
(at a fifth of its length it can point anywhere): foreshortened below ``FORESHORTENED[1]`` of
its start length, the face's bone blends its turn into the neck's, and below
``FORESHORTENED[0]`` it follows the neck's alone, so the face does not spin.
"""

from __future__ import annotations

import numpy as np

from puba_env.skeleton import KEYPOINT_INDEX, NUM_KEYPOINTS, PARENTS
from puba_render.fit import tree_order


#: Length over start length of the face's canonical bone below which its turn blends into
#: its parent's (the neck's): fully below the first, not at all above the second.
FORESHORTENED = (0.3, 0.6)


def _angle(v: np.ndarray) -> np.ndarray:
    return np.arctan2(v[..., 1], v[..., 0])


def _wrapped(a: float) -> float:
    """An angle difference brought into (-pi, pi]."""
    return float(np.angle(np.exp(1j * a)))


class BoneTransfer:
    """Canonical keypoints (13, 2) of the moving proxy body -> photo keypoints (13, 2)."""

    def __init__(self, photo_start: np.ndarray, canonical_start: np.ndarray,
                 stretch: tuple[float, float] = (0.3, 1.1), min_bone_px: float = 1.5,
                 scale: float | None = None, rigid_stretch: float = 1.05,
                 rigid_shrink: float = 0.95) -> None:
        self.photo_start = np.asarray(photo_start, np.float64).copy()
        self.canonical_start = np.asarray(canonical_start, np.float64).copy()
        for name, a in (("photo_start", self.photo_start), ("canonical_start", self.canonical_start)):
            if a.shape != (NUM_KEYPOINTS, 2) or not np.all(np.isfinite(a)):
                raise ValueError(f"{name} must be finite with shape ({NUM_KEYPOINTS}, 2)")
        lo, hi = stretch
        if not 0 < lo <= 1 <= hi:
            raise ValueError(f"stretch must satisfy 0 < low <= 1 <= high, got {stretch}")
        if not 0 < rigid_shrink <= 1 <= rigid_stretch:
            raise ValueError(f"rigid_shrink and rigid_stretch must satisfy 0 < shrink <= 1 <= "
                             f"stretch, got {rigid_shrink} and {rigid_stretch}")
        self.stretch = (float(lo), float(hi))
        self._order = [c for c in tree_order() if PARENTS[c] >= 0]
        # The shoulders end bones of the chest, whose texture stretches as badly as a face's.
        rigid = {KEYPOINT_INDEX[n] for n in ("spine", "thorax", "nose", "head", "l_shoulder",
                                             "r_shoulder")}
        self._hi = np.array([min(hi, rigid_stretch) if c in rigid else hi for c in self._order])
        flat = rigid - {KEYPOINT_INDEX["nose"]}  # every rigid bone but the neck
        self._lo = np.array([max(lo, rigid_shrink) if c in flat else lo for c in self._order])
        v0 = self.canonical_start[self._order] - self.canonical_start[[PARENTS[c] for c in self._order]]
        self._len0 = np.linalg.norm(v0, axis=1)
        self._ang0 = _angle(v0)
        self._reliable = self._len0 >= float(min_bone_px)
        self._face = np.array([c == KEYPOINT_INDEX["head"] for c in self._order])
        self._photo_bone = self.photo_start[self._order] - self.photo_start[[PARENTS[c] for c in self._order]]
        self._gain = np.ones(len(self._order))
        if scale is not None:
            photo_len = np.linalg.norm(self._photo_bone, axis=1)
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = (self._len0 / float(scale)) / photo_len
            self._gain = np.clip(np.nan_to_num(ratio, nan=1.0, posinf=1.0), 0.0, 1.0)

    def __call__(self, canonical: np.ndarray) -> np.ndarray:
        x = np.asarray(canonical, np.float64)
        if x.shape != (NUM_KEYPOINTS, 2):
            raise ValueError(f"canonical keypoints must have shape ({NUM_KEYPOINTS}, 2), got {x.shape}")
        out = self.photo_start.copy()
        turn = np.zeros(NUM_KEYPOINTS)  # each joint's bone rotation, for unreliable children
        for j, c in enumerate(self._order):
            p = PARENTS[c]
            v = x[c] - x[p]
            if self._reliable[j]:
                L = float(np.hypot(v[0], v[1]))
                k = np.clip(L / self._len0[j], self._lo[j], self._hi[j])
                th = _wrapped(_angle(v) - self._ang0[j]) * self._gain[j]
                if self._face[j] and L < FORESHORTENED[1] * self._len0[j]:
                    lo, hi = FORESHORTENED
                    w = float(np.clip((L / self._len0[j] - lo) / (hi - lo), 0.0, 1.0))
                    th = turn[p] + w * w * (3.0 - 2.0 * w) * _wrapped(th - turn[p])
            else:
                k, th = 1.0, turn[p]
            turn[c] = th
            cs, sn = np.cos(th), np.sin(th)
            u = self._photo_bone[j]
            out[c] = out[p] + k * np.array([cs * u[0] - sn * u[1], sn * u[0] + cs * u[1]])
        return out

    def sequence(self, canonical_seq: np.ndarray) -> np.ndarray:
        """(T, 13, 2) canonical -> (T, 13, 2) photo pixels."""
        return np.stack([self(k) for k in np.asarray(canonical_seq, np.float64)])
