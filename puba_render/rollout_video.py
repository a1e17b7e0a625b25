"""Turn one rollout (a canonical keypoint sequence plus its goals and pushes) into video frames.

This is the single place that combines the renderer's parts the way the paper's figures do:
optional smoothing (window 11), skeleton frames on the canonical 256x256 image or photo frames
(through the 4-DoF map back to the photo), green targets and target trajectories, red achieved
wrist trajectories, push arrows while a push acts, and a side-by-side photo | skeleton layout.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from puba_env.skeleton import FIXED_KEYPOINTS, L_WRIST, NUM_KEYPOINTS, R_WRIST
from puba_render import draw
from puba_render.mapping import PoseMapping
from puba_render.photo import PhotoAnimator
from puba_render.smoothing import PAPER_WINDOW, smooth_keypoints

CANONICAL_SIZE = (256, 256)


@dataclass(frozen=True)
class PushMarker:
    """A push to show: an arrow ending at ``point`` (a keypoint index, or canonical pixels),
    pointing along ``vector`` (canonical pixels), drawn on frames start <= t < stop."""

    start: int
    stop: int
    point: int | tuple[float, float]
    vector: tuple[float, float]
    label: str = ""

    @classmethod
    def coerce(cls, push: PushMarker | Mapping) -> PushMarker:
        if isinstance(push, PushMarker):
            return push
        if isinstance(push, Mapping):
            p = push["point"]
            return cls(
                int(push["start"]), int(push["stop"]), p if isinstance(p, (int, np.integer)) else tuple(map(float, p)),
                tuple(map(float, push["vector"])), str(push.get("label", "")),
            )
        raise TypeError(f"a push must be a PushMarker or a mapping, got {type(push).__name__}")


def _achieved_indices(achieved) -> tuple[int, ...] | np.ndarray | None:
    if achieved is None or achieved is False:
        return None
    if achieved is True:
        return (R_WRIST, L_WRIST)
    arr = np.asarray(achieved)
    if arr.dtype.kind in "iu" and arr.ndim == 1:
        return tuple(int(i) for i in arr)
    arr = arr.astype(np.float64)
    if arr.ndim != 3 or arr.shape[2] != 2:
        raise ValueError(f"achieved must be keypoint indices or points (T, P, 2), got shape {arr.shape}")
    return arr


def render_rollout(
    keypoints_seq: np.ndarray,
    targets: np.ndarray | None = None,
    achieved: Sequence[int] | np.ndarray | bool | None = None,
    pushes: Sequence[PushMarker | Mapping] | None = None,
    photo: np.ndarray | None = None,
    photo_keypoints: np.ndarray | None = None,
    side_by_side: bool = False,
    smooth: bool = True,
    *,
    mapping: PoseMapping | None = None,
    skeleton_scale: float = 1.0,
    labels: Sequence[str] | str | None = None,
    animator: PhotoAnimator | None = None,
) -> list[np.ndarray]:
    """Frames (RGB uint8) for a rollout of canonical keypoints ``keypoints_seq`` (T, 13, 2).

    * ``targets``: canonical target points, (P, 2) fixed (Reach: green dots) or (T, P, 2) moving
      (Track: the whole green trajectory plus the current target dot).
    * ``achieved``: red trails of what the body did up to each frame: keypoint indices, True
      for both wrists, or explicit canonical points (T, P, 2).
    * ``pushes``: `PushMarker`s (or dicts with the same keys) drawn as arrows while active.
    * ``photo`` with ``photo_keypoints`` (13, 2, photo pixels): animate the photo. The sequence
      is mapped to the photo with ``mapping`` (default: the 4-DoF least-squares fit of the
      photo's keypoints onto the first frame), and each keypoint keeps its frame-0 offset from
      the photo's own keypoint, so the first frame is the photo itself.
    * ``side_by_side``: photo frames next to skeleton frames (needs a photo).
    * ``smooth``: the paper's moving average (window 11) first; the end frames are kept.
    * ``skeleton_scale``: without a photo, frames are the canonical image scaled by this
      (2.0 gives 512x512).
    * ``labels``: one text per frame, or one text for all, written in the top-left corner.
    * ``animator``: a ready `PhotoAnimator` for this photo (saves its set-up across calls).
    """
    seq = np.asarray(keypoints_seq, dtype=np.float64)
    if seq.ndim != 3 or seq.shape[1:] != (NUM_KEYPOINTS, 2) or len(seq) == 0:
        raise ValueError(f"keypoints_seq must have shape (T, {NUM_KEYPOINTS}, 2) with T >= 1, got {seq.shape}")
    if not np.all(np.isfinite(seq)):
        raise ValueError("keypoints_seq contains NaN or infinite values")
    T = len(seq)
    if smooth and T > 2:
        seq = smooth_keypoints(seq, PAPER_WINDOW, fixed=FIXED_KEYPOINTS)

    tgt = None if targets is None else np.asarray(targets, dtype=np.float64)
    if tgt is not None:
        if tgt.ndim == 1:
            tgt = tgt.reshape(1, 2)
        if not ((tgt.ndim == 2 and tgt.shape[1] == 2) or (tgt.ndim == 3 and tgt.shape[0] == T and tgt.shape[2] == 2)):
            raise ValueError(f"targets must have shape (P, 2) or ({T}, P, 2), got {tgt.shape}")
    ach = _achieved_indices(achieved)
    if isinstance(ach, np.ndarray) and ach.shape[0] != T:
        raise ValueError(f"achieved points must have {T} frames, got {ach.shape[0]}")
    push_list = [PushMarker.coerce(p) for p in (pushes or ())]
    if isinstance(labels, str):
        labels = [labels] * T
    if labels is not None and len(labels) != T:
        raise ValueError(f"labels must have one entry per frame ({T}), got {len(labels)}")

    use_photo = photo is not None
    if use_photo:
        if photo_keypoints is None:
            raise ValueError("photo animation needs photo_keypoints (13, 2) in photo pixels")
        pkp = np.asarray(photo_keypoints, dtype=np.float64)
        if pkp.shape != (NUM_KEYPOINTS, 2):
            raise ValueError(f"photo_keypoints must have shape (13, 2), got {pkp.shape}")
        m = PoseMapping.fit(pkp, seq[0]) if mapping is None else mapping
        seq_photo = m.to_photo(seq)
        # Residual per-keypoint offsets of the 4-DoF fit stay constant, so the photo's own
        # proportions are kept and frame 0 reproduces the photo exactly.
        seq_photo = seq_photo + (pkp - seq_photo[0])
        to_view = m.to_photo
        anim = animator if animator is not None else PhotoAnimator(photo, pkp)
        view_size = (anim.width, anim.height)
    elif side_by_side:
        raise ValueError("side_by_side needs a photo (photo and photo_keypoints)")
    else:
        k = float(skeleton_scale)
        if not k > 0:
            raise ValueError(f"skeleton_scale must be positive, got {skeleton_scale}")
        seq_photo = seq * k
        to_view = lambda p: np.asarray(p, np.float64) * k  # noqa: E731
        view_size = (int(round(CANONICAL_SIZE[0] * k)), int(round(CANONICAL_SIZE[1] * k)))

    def overlays(img: np.ndarray, t: int, tf) -> np.ndarray:
        # tf maps canonical points into this panel's pixels.
        if tgt is not None:
            if tgt.ndim == 3:
                for p in range(tgt.shape[1]):
                    draw.draw_target_trajectory(img, tf(tgt[:, p]), inplace=True)
                draw.draw_targets(img, tf(tgt[t]), inplace=True)
            else:
                draw.draw_targets(img, tf(tgt), inplace=True)
        if ach is not None:
            if isinstance(ach, np.ndarray):
                trails = [tf(ach[: t + 1, p]) for p in range(ach.shape[1])]
            else:
                trails = [panel_seq[: t + 1, i] for i in ach]
            for trail in trails:
                draw.draw_achieved_trajectory(img, trail, inplace=True)
        for push in push_list:
            if push.start <= t < push.stop:
                if isinstance(push.point, (int, np.integer)):
                    end = panel_seq[t, int(push.point)]
                else:
                    end = tf(np.asarray(push.point, np.float64))
                scale = tf(np.array([[1.0, 1.0]]))[0] - tf(np.array([[0.0, 0.0]]))[0]
                vec = np.asarray(push.vector, np.float64) * scale
                draw.draw_push(img, end, vec, inplace=True)
                if push.label:
                    draw.draw_text(img, push.label, end + np.array([4.0, 4.0]), inplace=True)
        if labels is not None and labels[t]:
            draw.draw_text(img, labels[t], (6, 6), inplace=True)
        return img

    panel_seq = seq_photo  # the drawn keypoints, in the panels' pixels
    frames: list[np.ndarray] = []
    for t in range(T):
        if use_photo:
            main = overlays(anim.render(seq_photo[t]), t, to_view)
            if side_by_side:
                panel = draw.canvas(*view_size)
                draw.draw_skeleton(panel, seq_photo[t], inplace=True)
                panel = overlays(panel, t, to_view)
                main = draw.grid([main, panel], 2)
        else:
            img = draw.canvas(*view_size)
            draw.draw_skeleton(img, seq_photo[t], inplace=True)
            main = overlays(img, t, to_view)
        frames.append(main)
    return frames
