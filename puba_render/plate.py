"""What lies behind the person: a clean plate of the scene, and the trunk behind the arms.

When a limb moves, the photo shows what it covered. Two fills are made once per photo:

* **The clean plate**: the photo with the person removed and the hole filled by texture
  synthesis (opencv-contrib's ``xphoto.inpaint`` with the fast frequency-selective
  reconstruction), not diffusion: stripes, clouds and walls continue into the hole instead of
  smearing across it. The fill runs on the hole's crop, downsampled until the hole has at most
  `PLATE_BUDGET` pixels (its cost grows with the hole's area), then upsampled; outside the
  hole the plate is the photo itself.
* **The trunk behind the arms and chin**: where an arm (or the neck) covers the trunk's hull,
  the trunk layer is filled the same way from the trunk's own pixels alone (everything that
  is not trunk counts as unknown), so that a raised arm uncovers shirt, not scenery and not a
  copy of the arm.
"""

from __future__ import annotations

import cv2
import numpy as np

PLATE_BUDGET = 4000  # hole pixels the texture synthesis works on (about 0.9 s on one core)


def _box(mask: np.ndarray, pad: int) -> tuple[int, int, int, int] | None:
    ys, xs = np.nonzero(mask)
    if len(ys) == 0:
        return None
    H, W = mask.shape
    return (max(xs.min() - pad, 0), max(ys.min() - pad, 0),
            min(xs.max() + pad + 1, W), min(ys.max() + pad + 1, H))


def clean_plate(photo: np.ndarray, hole: np.ndarray, core: np.ndarray | None = None) -> np.ndarray:
    """``photo`` (H, W, 3 uint8) with ``hole`` (H, W bool) filled by texture synthesis from
    the scene around it; a new array, equal to the photo outside the hole and ``core``.

    ``core`` (bool) marks pixels that are not the scene either but that nothing will ever
    reveal (deep inside a layer that always covers them). They are filled smoothly first
    (Telea), so that the synthesis neither continues what they show (a mark on a shirt would
    be copied across the scene) nor faces one hole as large as the person (where it invents
    glare)."""
    out = np.array(photo, copy=True)
    if not hole.any():
        return out
    core = np.zeros_like(hole) if core is None else (core & ~hole)
    unknown = hole | core
    area = int(hole.sum())
    k = max(1.0, float(np.sqrt(area / PLATE_BUDGET)))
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
    up = cv2.resize(fill, (x1 - x0, y1 - y0), interpolation=cv2.INTER_LINEAR)
    region = out[y0:y1, x0:x1]
    filled = hcrop | core[y0:y1, x0:x1]
    region[filled] = up[filled]
    return out
