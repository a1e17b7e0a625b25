"""What lies behind the person: a clean plate of the scene, and the trunk behind the arms.

When a limb moves, the photo shows what it covered. Two fills are made once per photo:

* **The clean plate**: the photo with the person removed and the hole filled by texture
  synthesis (opencv-contrib's ``xphoto.inpaint`` with the fast frequency-selective
  reconstruction), not diffusion: stripes, clouds and walls continue into the hole instead of
  smearing across it. The fill runs on the hole's crop, downsampled until the hole has at most
  `PLATE_BUDGET` pixels (its cost grows with the hole's area), then upsampled; outside the
  hole the plate is the photo itself. Deep inside the trunk, where nothing is ever revealed,
  the scene is first continued from its left and right (`_fill_rows`), so the synthesis
  does not draw what lies below the trunk (trousers, a chair) up along its flanks.
* **The trunk behind the arms and chin**: where an arm (or the neck) covers the trunk's hull,
  the trunk layer is filled from the trunk's own pixels alone, so that a raised arm uncovers
  shirt, not scenery and not a copy of the arm: continued along the trunk's flanks
  (`fill_along`: a flank's shading band, a seam) where that agrees with the same synthesis
  run on the trunk (everything that is not trunk counting as unknown), else by it.
"""

from __future__ import annotations

import cv2
import numpy as np

from puba_env.jit import njit

PLATE_BUDGET = 4000  # hole pixels the texture synthesis works on (about 0.9 s on one core)


def _box(mask: np.ndarray, pad: int) -> tuple[int, int, int, int] | None:
    ys, xs = np.nonzero(mask)
    if len(ys) == 0:
        return None
    H, W = mask.shape
    return (max(xs.min() - pad, 0), max(ys.min() - pad, 0),
            min(xs.max() + pad + 1, W), min(ys.max() + pad + 1, H))


def _fill_rows(img: np.ndarray, unknown: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``img`` with the ``target`` pixels interpolated along their rows between the nearest
    known (not ``unknown``) pixels left and right of them (the one there is, at an edge)."""
    out = img.copy()
    H, W = unknown.shape
    known = ~unknown
    x = np.arange(W)
    left = np.maximum.accumulate(np.where(known, x[None, :], -1), axis=1)
    right = np.minimum.accumulate(np.where(known, x[None, :], W)[:, ::-1], axis=1)[:, ::-1]
    ys, xs = np.nonzero(target)
    lo, hi = left[ys, xs], right[ys, xs]
    has_lo, has_hi = lo >= 0, hi < W
    ok = has_lo | has_hi
    c_lo = img[ys, lo.clip(0, W - 1)].astype(np.float32)
    c_hi = img[ys, hi.clip(0, W - 1)].astype(np.float32)
    w = np.where(has_lo & has_hi, (hi - xs) / np.maximum(hi - lo, 1), has_lo.astype(np.float64))[:, None]
    val = np.clip(w * c_lo + (1.0 - w) * c_hi + 0.5, 0, 255).astype(img.dtype)
    out[ys[ok], xs[ok]] = val[ok]
    return out


def clean_plate(photo: np.ndarray, hole: np.ndarray, core: np.ndarray | None = None,
                core_fill: str = "rows", budget: int = PLATE_BUDGET) -> np.ndarray:
    """``photo`` (H, W, 3 uint8) with ``hole`` (H, W bool) filled by texture synthesis from
    the scene around it; a new array, equal to the photo outside the hole and ``core``.

    ``core`` (bool) marks pixels that are not the scene either but that nothing will ever
    reveal (deep inside a layer that always covers them). They are filled first from the
    scene beside them, along rows (what is behind a standing trunk is what is to its left
    and right, not the trousers or the chair below it, which the synthesis would otherwise
    draw up along its flanks), so that the synthesis neither continues what they show (a
    mark on a shirt would be copied across the scene) nor faces one hole as large as the
    person (where it invents glare)."""
    out = np.array(photo, copy=True)
    if not hole.any():
        return out
    core = np.zeros_like(hole) if core is None else (core & ~hole)
    unknown = hole | core
    area = int(hole.sum())
    k = max(1.0, float(np.sqrt(area / budget)))
    box = _box(unknown, int(np.ceil(6 * k)))
    assert box is not None
    x0, y0, x1, y1 = box
    crop, hcrop = photo[y0:y1, x0:x1], hole[y0:y1, x0:x1]
    w, h = max(2, int(round((x1 - x0) / k))), max(2, int(round((y1 - y0) / k)))
    small = cv2.resize(crop, (w, h), interpolation=cv2.INTER_AREA)

    def shrink(mask: np.ndarray) -> np.ndarray:
        # A small pixel is in the mask when any of its full-resolution pixels is: the
        # person's edge never leaks into the known part.
        m = cv2.resize(mask[y0:y1, x0:x1].astype(np.float32), (w, h), interpolation=cv2.INTER_AREA) > 0
        return cv2.dilate(m.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0

    small_unknown = shrink(unknown)
    small_hole = small_unknown & ~(shrink(core) & ~shrink(hole))
    if small_unknown.all():
        small_hole = small_unknown
    elif core.any() and core_fill == "rows":
        small = _fill_rows(small, small_unknown, small_unknown & ~small_hole)
    elif core.any():
        smooth = cv2.inpaint(small, small_unknown.astype(np.uint8), 3, cv2.INPAINT_TELEA)
        small = np.where((small_unknown & ~small_hole)[..., None], smooth, small)
    if small_hole.all():
        fill = np.broadcast_to(np.median(photo[~hole], axis=0) if (~hole).any() else 128,
                               small.shape).astype(np.uint8)
    else:
        # A grey photo is filled as one channel: the reconstruction of three equal channels
        # can drift apart into colour.
        grey = bool(np.all(small[..., 0] == small[..., 1]) and np.all(small[..., 1] == small[..., 2]))
        src = np.ascontiguousarray(small[..., :1]) if grey else small
        # Padded by reflection: blocks at the photo's border otherwise come back garbled.
        p = 8
        padded = cv2.copyMakeBorder(src, p, p, p, p, cv2.BORDER_REFLECT).reshape(h + 2 * p, w + 2 * p, -1)
        known = cv2.copyMakeBorder((~small_hole).astype(np.uint8), p, p, p, p, cv2.BORDER_REFLECT)
        filled = np.zeros_like(padded)
        cv2.xphoto.inpaint(padded, known, filled, cv2.xphoto.INPAINT_FSR_FAST)
        fill = filled.reshape(padded.shape)[p:-p, p:-p]
        if grey:
            fill = np.repeat(fill, 3, axis=2)
        # The reconstruction rings past the scene's own range near strong edges: keep it
        # within the colours around the hole.
        known = small[~small_hole]
        fill = np.clip(fill, known.min(axis=0), known.max(axis=0)).astype(np.uint8)
    up = cv2.resize(fill, (x1 - x0, y1 - y0), interpolation=cv2.INTER_CUBIC)
    region = out[y0:y1, x0:x1]
    filled = hcrop | core[y0:y1, x0:x1]
    region[filled] = up[filled]
    return out


@njit()
def _march(ys, xs, dirs, source, img, reach, colours, dists):
    # For each pixel, both ways along its direction: the first source pixel's colour
    # (averaged with the next two along the line where they are sources too, so that one
    # pixel's noise is not drawn out into a streak) and its distance.
    H, W = source.shape
    C = img.shape[2]
    for n in range(ys.shape[0]):
        for side in range(2):
            sign = 1.0 if side == 0 else -1.0
            dx, dy = sign * dirs[n, 0], sign * dirs[n, 1]
            for s in range(1, reach + 1):
                x = int(np.floor(xs[n] + s * dx + 0.5))
                y = int(np.floor(ys[n] + s * dy + 0.5))
                if x < 0 or x >= W or y < 0 or y >= H:
                    break
                if source[y, x]:
                    cnt = 0
                    for extra in range(3):
                        x2 = int(np.floor(xs[n] + (s + extra) * dx + 0.5))
                        y2 = int(np.floor(ys[n] + (s + extra) * dy + 0.5))
                        if 0 <= x2 < W and 0 <= y2 < H and source[y2, x2]:
                            for c in range(C):
                                colours[side, n, c] += img[y2, x2, c]
                            cnt += 1
                    for c in range(C):
                        colours[side, n, c] /= cnt
                    dists[side, n] = s
                    break


def fill_along(photo: np.ndarray, fill: np.ndarray, source: np.ndarray,
               flanks: tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]],
               reach: float) -> tuple[np.ndarray, np.ndarray]:
    """``photo`` with the ``fill`` pixels continued from the ``source`` pixels along the
    trunk: a float32 copy of the photo, and which ``fill`` pixels found a source (bool).

    ``flanks`` are the trunk's right and left flanks, each (top, bottom) in photo px. A
    trunk's shading, its outline, the seams and folds of its clothes run along its flanks,
    so a hidden pixel is continued from the nearest visible trunk pixels on the line through
    it that runs like the flanks do (its direction interpolated between theirs by how far
    across the trunk it lies): between the nearest source above and below, by distance; from
    the one there is if only one lies within ``reach`` px. Texture synthesis from the whole
    trunk, instead, blurs the shading bands next to a hanging arm into the shirt's flat
    colour."""
    out = photo.astype(np.float32)
    H, W = fill.shape
    ys, xs = np.nonzero(fill)
    found = np.zeros((H, W), bool)
    if len(ys) == 0 or not source.any():
        return out, found
    (r0, r1), (l0, l1) = [(np.asarray(a, np.float64), np.asarray(b, np.float64)) for a, b in flanks]
    p = np.stack([xs, ys], axis=1).astype(np.float64)
    top, bottom = 0.5 * (r0 + l0), 0.5 * (r1 + l1)
    axis = bottom - top
    t = ((p - top) @ axis) / max(float(axis @ axis), 1e-9)
    R = r0 + t[:, None] * (r1 - r0)
    L = l0 + t[:, None] * (l1 - l0)
    across = L - R
    u = np.clip(((p - R) * across).sum(1) / np.maximum((across * across).sum(1), 1e-9), -0.5, 1.5)
    d = (1.0 - u)[:, None] * (r1 - r0) + u[:, None] * (l1 - l0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    colours = np.zeros((2, len(p), out.shape[2]), np.float32)
    dists = np.full((2, len(p)), np.inf)
    _march(p[:, 1].copy(), p[:, 0].copy(), np.ascontiguousarray(d), np.ascontiguousarray(source), out,
           int(np.ceil(reach)), colours, dists)
    (c1, c2), (s1, s2) = colours, dists
    both = np.isfinite(s1) & np.isfinite(s2)
    w1 = np.where(both, s2 / np.where(both, s1 + s2, 1.0), np.isfinite(s1).astype(np.float64))[:, None]
    val = w1 * c1 + (1.0 - w1) * c2
    ok = np.isfinite(s1) | np.isfinite(s2)
    out[ys[ok], xs[ok]] = val[ok]
    found[ys[ok], xs[ok]] = True
    return out, found
