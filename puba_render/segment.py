"""Where the person is in a photo, and which body part each of their pixels belongs to.

Photo animation moves parts of the person, so it must know the person's silhouette (not
capsules around bones, which cut background and held objects out with a limb) and, inside
it, which pixels ride on which bones. This module computes, once per photo:

* **A person mask.** OpenCV's GrabCut on the person's crop, seeded from the fitted body:
  thin lines along the shown bones and the core of the torso are sure foreground, wide
  capsules around them probable foreground, the rest of the crop probable background and
  everything far from the body sure background. It runs at reduced resolution (the crop's
  long side at most `GRABCUT_SIDE` px), and its edges are refined at full resolution by a
  guided filter (opencv-contrib's ``ximgproc``) into a soft matte. A mask the user made
  (``mask=``) replaces GrabCut; so does the MediaPipe selfie segmenter, which ships inside
  the ``detect`` extra's wheel and runs offline, whenever that extra is installed.
* **Part labels.** A watershed flood inside the mask from markers on each part's bones,
  over the photo's gradient, so that part boundaries follow the photo's edges (a sleeve
  against the shirt) and each part is reached through the mask (a geodesic, not a straight
  line). Each part is also kept within a generous reach of its own bones, so a bat or a pole
  that the mask took in belongs to no part and stays where it is.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from puba_env.skeleton import KEYPOINT_INDEX, NUM_KEYPOINTS

_K = KEYPOINT_INDEX
#: Parts, in label order (label = index + 1; 0 is "no part").
PARTS: tuple[str, ...] = ("torso", "head", "r_upper_arm", "r_forearm", "l_upper_arm", "l_forearm")
PART_LABEL: dict[str, int] = {name: i + 1 for i, name in enumerate(PARTS)}
GRABCUT_SIDE = 200  # px: the long side of the crop GrabCut runs on
GRABCUT_SEED = 0
HAND_EXTENSION = 0.45  # forearm lengths past the wrist that the hand reaches


@dataclass(frozen=True)
class BodyGeometry:
    """Sizes of the person in photo pixels, from their keypoints (13, 2)."""

    keypoints: np.ndarray
    scale: float  # a shoulder width, kept sane for side views and portraits without hips
    head_length: float  # nose to crown
    up: np.ndarray  # unit vector from the pelvis towards the thorax
    side: np.ndarray  # unit vector towards the person's left shoulder, normal to ``up``

    @classmethod
    def of(cls, keypoints: np.ndarray) -> "BodyGeometry":
        kp = np.asarray(keypoints, np.float64)
        shoulders = float(np.linalg.norm(kp[_K["l_shoulder"]] - kp[_K["r_shoulder"]]))
        torso = float(np.linalg.norm(kp[_K["thorax"]] - kp[_K["hip"]]))
        head = float(np.linalg.norm(kp[_K["head"]] - kp[_K["thorax"]]))
        scale = max(shoulders, 0.45 * torso, 0.6 * head, 2.0)
        up = kp[_K["thorax"]] - kp[_K["hip"]]
        up = up / max(float(np.linalg.norm(up)), 1e-9) if torso > 1e-6 else np.array([0.0, -1.0])
        side = np.array([-up[1], up[0]])
        if side @ (kp[_K["l_shoulder"]] - kp[_K["r_shoulder"]]) < 0:
            side = -side
        return cls(kp, scale, float(np.linalg.norm(kp[_K["head"]] - kp[_K["nose"]])), up, side)

    def segments(self, part: str) -> list[tuple[np.ndarray, np.ndarray]]:
        """The bone segments (start, end) of a part, in photo pixels; the forearm runs on past
        the wrist into the hand."""
        kp = self.keypoints
        if part == "torso":
            return [(kp[_K["hip"]], kp[_K["spine"]]), (kp[_K["spine"]], kp[_K["thorax"]]),
                    (kp[_K["thorax"]], kp[_K["l_shoulder"]]), (kp[_K["thorax"]], kp[_K["r_shoulder"]]),
                    (kp[_K["r_hip"]], kp[_K["l_hip"]])]
        if part == "head":
            return [(kp[_K["thorax"]], kp[_K["nose"]]), (kp[_K["nose"]], kp[_K["head"]])]
        s = part[0]
        sh, el, wr = kp[_K[f"{s}_shoulder"]], kp[_K[f"{s}_elbow"]], kp[_K[f"{s}_wrist"]]
        if part.endswith("upper_arm"):
            return [(sh, el)]
        return [(el, wr + HAND_EXTENSION * (wr - el))]

    def torso_hull(self, flank: float = 0.05) -> np.ndarray:
        """A polygon (N, 2) around the trunk, shoulders to hips and up into the neck, its
        flanks ``flank`` shoulder widths outside the shoulders (and 1.8 ``flank`` hip widths
        outside the hips): where the trunk is, even behind an arm or the chin."""
        kp, s, side, up = self.keypoints, self.scale, self.side, self.up
        hip_w = max(float(np.linalg.norm(kp[_K["l_hip"]] - kp[_K["r_hip"]])), 0.5 * s)
        neck = kp[_K["thorax"]] + 0.3 * (kp[_K["nose"]] - kp[_K["thorax"]])
        return np.array([
            kp[_K["r_hip"]] - side * 1.8 * flank * hip_w - up * 0.1 * s,
            kp[_K["r_shoulder"]] - side * flank * s - up * 0.1 * s,
            kp[_K["r_shoulder"]] + up * 0.12 * s,
            neck - side * 0.18 * s,
            neck + side * 0.18 * s,
            kp[_K["l_shoulder"]] + up * 0.12 * s,
            kp[_K["l_shoulder"]] + side * flank * s - up * 0.1 * s,
            kp[_K["l_hip"]] + side * 1.8 * flank * hip_w - up * 0.1 * s,
        ])

    def allowed(self, part: str, gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
        """Where (bool, at points gx, gy) a part's pixels may lie: within a generous reach of
        its bones (the trunk: inside its hull, a little grown), so that what the silhouette
        took in beyond the body (a bat, a pole, a flag behind a sleeve) stays out."""
        s, kp = self.scale, self.keypoints
        if part == "torso":
            hull = self.torso_hull()
            inside = np.zeros(gx.shape, np.uint8)
            off = np.array([gx[0, 0], gy[0, 0]])
            cv2.fillPoly(inside, [np.round(hull - off).astype(np.int32)], 1)
            grow = max(1, int(round(0.1 * s)))
            return cv2.dilate(inside, np.ones((2 * grow + 1, 2 * grow + 1), np.uint8)) > 0
        if part == "head":
            neck = segment_distance(gx, gy, kp[_K["thorax"]], kp[_K["nose"]]) <= 0.2 * s
            return neck | (segment_distance(gx, gy, kp[_K["nose"]], kp[_K["head"]])
                           <= max(1.05 * self.head_length, 0.3 * s))
        (a, b), = self.segments(part)
        r = 0.25 * s if part.endswith("upper_arm") else 0.22 * s
        return segment_distance(gx, gy, a, b) <= r

    def reach(self, part: str) -> float:
        """The widest a part's seed capsule may be (px) for the segmenter."""
        s = self.scale
        return {"torso": 0.45 * s, "head": max(1.05 * self.head_length, 0.3 * s),
                "r_upper_arm": 0.25 * s, "l_upper_arm": 0.25 * s,
                "r_forearm": 0.22 * s, "l_forearm": 0.22 * s}[part]


def part_bones(part: str) -> tuple[int, ...]:
    """The keypoints a part's texture depends on (all must be shown for it to move)."""
    return {"torso": (_K["thorax"],), "head": (_K["nose"], _K["head"]),
            "r_upper_arm": (_K["r_shoulder"], _K["r_elbow"]), "r_forearm": (_K["r_elbow"], _K["r_wrist"]),
            "l_upper_arm": (_K["l_shoulder"], _K["l_elbow"]), "l_forearm": (_K["l_elbow"], _K["l_wrist"])}[part]


def segment_distance(px: np.ndarray, py: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of points (px, py) to the segment a-b."""
    d = b - a
    L2 = float(d @ d)
    if L2 < 1e-12:
        return np.hypot(px - a[0], py - a[1])
    t = np.clip(((px - a[0]) * d[0] + (py - a[1]) * d[1]) / L2, 0.0, 1.0)
    return np.hypot(px - (a[0] + t * d[0]), py - (a[1] + t * d[1]))


def _draw_segments(img: np.ndarray, segs, value: int, thickness: float, scale: float = 1.0,
                   trim: tuple[float, float] = (0.0, 1.0)) -> None:
    t = max(1, int(round(thickness * scale)))
    for a, b in segs:
        p = (a + trim[0] * (b - a)) * scale
        q = (a + trim[1] * (b - a)) * scale
        cv2.line(img, (int(round(p[0])), int(round(p[1]))), (int(round(q[0])), int(round(q[1]))), value, t)


@dataclass
class Segmentation:
    """A person's soft matte (H, W) float32 in [0, 1] of the moving parts, part labels (H, W)
    uint8 (0: no part, else ``PART_LABEL``) and the whole silhouette, for one photo."""

    alpha: np.ndarray
    labels: np.ndarray
    silhouette: np.ndarray  # (H, W) bool: the whole person, parts that never move included

    @property
    def person(self) -> np.ndarray:
        """Pixels of the person that belong to a part (bool)."""
        return self.labels > 0


def _crop_box(geo: BodyGeometry, parts: list[str], H: int, W: int) -> tuple[int, int, int, int]:
    pts = [p for part in parts for seg in geo.segments(part) for p in seg]
    pts.append(geo.keypoints[_K["head"]] + geo.up * 0.5 * geo.head_length)
    pts = np.array(pts)
    m = 0.7 * geo.scale
    x0, y0 = np.floor(pts.min(0) - m).astype(int)
    x1, y1 = np.ceil(pts.max(0) + m).astype(int)
    return max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)


def grabcut_mask(photo: np.ndarray, geo: BodyGeometry, parts: list[str]) -> np.ndarray:
    """The person (H, W) bool by GrabCut seeded from the bones of ``parts``."""
    H, W = photo.shape[:2]
    x0, y0, x1, y1 = _crop_box(geo, parts, H, W)
    if x1 - x0 < 4 or y1 - y0 < 4:
        return np.zeros((H, W), bool)
    k = min(1.0, GRABCUT_SIDE / max(x1 - x0, y1 - y0))
    cw, ch = max(4, int(round((x1 - x0) * k))), max(4, int(round((y1 - y0) * k)))
    small = cv2.resize(photo[y0:y1, x0:x1], (cw, ch), interpolation=cv2.INTER_AREA)
    sx, sy = cw / (x1 - x0), ch / (y1 - y0)
    s = 0.5 * (sx + sy)
    off = np.array([x0, y0], np.float64)

    def local(seg):
        return [((a - off) * [sx, sy] / s, (b - off) * [sx, sy] / s) for a, b in seg]

    seeds = np.full((ch, cw), cv2.GC_BGD, np.uint8)
    probable_fg = np.zeros((ch, cw), np.uint8)
    sure_fg = np.zeros((ch, cw), np.uint8)
    near = np.zeros((ch, cw), np.uint8)
    for part in parts:
        segs = local(geo.segments(part))
        r = geo.reach(part)
        _draw_segments(near, segs, 1, 2 * (r + 0.35 * geo.scale), s)
        _draw_segments(probable_fg, segs, 1, 2 * 0.7 * r, s)
        core = 0.05 * geo.scale if part != "torso" else 0.08 * geo.scale
        _draw_segments(sure_fg, segs, 1, 2 * core, s, (0.15, 0.85) if part != "head" else (0.45, 1.0))
    hull = (geo.torso_hull() - off) * [sx, sy]
    if "torso" in parts:
        # The trunk's middle: the hull shrunk towards its centre.
        c = hull.mean(0)
        cv2.fillPoly(sure_fg, [np.round(c + 0.45 * (hull - c)).astype(np.int32)], 1)
        cv2.fillPoly(probable_fg, [np.round(hull).astype(np.int32)], 1)
    seeds[near > 0] = cv2.GC_PR_BGD
    seeds[probable_fg > 0] = cv2.GC_PR_FGD
    seeds[sure_fg > 0] = cv2.GC_FGD
    if not (seeds == cv2.GC_BGD).any() and not (seeds == cv2.GC_PR_BGD).any():
        return np.zeros((H, W), bool)
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    # GrabCut seeds its colour models' k-means from OpenCV's global random generator: seeded
    # here, one photo always gives one mask (and one animation), whatever ran before.
    cv2.setRNGSeed(GRABCUT_SEED)
    cv2.grabCut(np.ascontiguousarray(small[..., ::-1]), seeds, None, bgd, fgd, 4, cv2.GC_INIT_WITH_MASK)
    fg = ((seeds == cv2.GC_FGD) | (seeds == cv2.GC_PR_FGD)).astype(np.float32)
    full = np.zeros((H, W), np.float32)
    full[y0:y1, x0:x1] = cv2.resize(fg, (x1 - x0, y1 - y0), interpolation=cv2.INTER_LINEAR)
    return full > 0.5


def refine_matte(photo: np.ndarray, mask: np.ndarray, scale: float) -> np.ndarray:
    """A soft matte (H, W) float32 from a hard mask: a guided filter with the photo as guide,
    so the edge follows the photo's own edge at full resolution."""
    m = mask.astype(np.float32)
    r = max(2, int(round(0.02 * scale)))
    ys, xs = np.nonzero(mask)
    if len(ys) == 0:
        return m
    H, W = mask.shape
    pad = 3 * r + 2
    y0, y1 = max(ys.min() - pad, 0), min(ys.max() + pad + 1, H)
    x0, x1 = max(xs.min() - pad, 0), min(xs.max() + pad + 1, W)
    guide = np.ascontiguousarray(photo[y0:y1, x0:x1])
    out = np.zeros_like(m)
    if hasattr(cv2, "ximgproc"):
        soft = cv2.ximgproc.guidedFilter(guide, m[y0:y1, x0:x1], r, 1e-3 * 255 ** 2)
    else:  # pragma: no cover - opencv-contrib is a dependency; plain OpenCV blurs instead
        soft = cv2.GaussianBlur(m[y0:y1, x0:x1], (0, 0), 0.6 * r)
    out[y0:y1, x0:x1] = np.clip(soft, 0.0, 1.0)
    return out


EDGE_WIDTH = 2  # px either side of a part's outline where its edge is matted by colour
EDGE_CONTRAST = 25.0  # RGB distance a part and what lies beside it need for that matte


def _nearest_colours(img: np.ndarray, source: np.ndarray, ys: np.ndarray, xs: np.ndarray,
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """At the pixels (``ys``, ``xs``): the mean colour of ``source``'s 3x3 neighbourhood
    (``source`` pixels only) at the nearest ``source`` pixel, that neighbourhood's spread
    (RGB distance, rms) and the distance to it."""
    dist, idx = cv2.distanceTransformWithLabels((~source).astype(np.uint8), cv2.DIST_L2, 3,
                                                labelType=cv2.DIST_LABEL_PIXEL)
    # The nearest source pixel of each label (labels number the source pixels in raster order).
    sy, sx = np.nonzero(source)
    lut = np.zeros(int(idx.max()) + 1, np.int64)
    lut[idx[sy, sx]] = np.arange(len(sy))
    k = lut[idx[ys, xs]]
    cy, cx = sy[k], sx[k]
    H, W = source.shape
    total = np.zeros((len(ys), img.shape[2]), np.float32)
    sq = np.zeros(len(ys), np.float32)
    n = np.zeros(len(ys), np.float32)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            y, x = np.clip(cy + dy, 0, H - 1), np.clip(cx + dx, 0, W - 1)
            m = source[y, x].astype(np.float32)
            c = img[y, x]
            total += c * m[:, None]
            sq += (c * c).sum(axis=1) * m
            n += m
    mean = total / n[:, None]
    spread = np.sqrt(np.maximum(sq / n - (mean * mean).sum(axis=1), 0.0))
    return mean, spread, dist[ys, xs]


def edge_matte(photo: np.ndarray, own: np.ndarray, beside: np.ndarray,
               width: int = EDGE_WIDTH, contrast: float = EDGE_CONTRAST) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A part's edge matted against what lies beside it, by two colours.

    ``own`` (bool) is the part's label region in ``photo`` (crop, RGB uint8), ``beside``
    (bool) the pixels it may be matted against (the scene, parts drawn under it). Within
    ``width`` px of the outline, each pixel is taken as a mix of the colour B beside the
    part (the nearest pixels more than ``width`` px outside) and the part's colour F there:
    of its own pixels within ``width`` px, the one least like B (the part's side of a step
    edge, or the line an outline draws between two parts of one colour, which is the front
    part's). Its opacity is its position on the line from B to F; pixels deeper in the part
    than that F are opaque. That is the outline's own anti-aliasing, where a label map (a
    hard cut along whole pixels, a pixel or two off) and a matte smoothed from it are jagged
    or wide. It needs F and B ``contrast`` apart and twice as far apart as the spread of the
    colours around them (no texture read as an edge). Returns the opacity (float32), the
    part's colour there (float32, unmixed: (photo - (1 - a) B) / a, or F where ``a`` is
    small) and where both hold (bool).
    """
    img = photo.astype(np.float32)
    H, W = own.shape
    alpha = own.astype(np.float32)
    colour = img.copy()
    valid = np.zeros((H, W), bool)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * width + 1, 2 * width + 1))
    inner = cv2.erode(own.astype(np.uint8), k) > 0
    grown = cv2.dilate(own.astype(np.uint8), k) > 0
    outer = ~grown
    if not inner.any() or not outer.any():
        return alpha, colour, valid
    ys, xs = np.nonzero(grown & ~inner)
    F_in, sF, dF = _nearest_colours(img, inner, ys, xs)
    B, sB, dB = _nearest_colours(img, outer, ys, xs)
    # What lies nearest outside must be something the part may be matted against.
    _, idx = cv2.distanceTransformWithLabels(grown.astype(np.uint8), cv2.DIST_L2, 3,
                                             labelType=cv2.DIST_LABEL_PIXEL)
    ok = np.zeros(int(idx.max()) + 1, bool)
    ok[idx[outer]] = beside[outer]
    # Depth inside the part (px; negative outside).
    depth = (cv2.distanceTransform(own.astype(np.uint8), cv2.DIST_L2, 3)
             - cv2.distanceTransform((~own).astype(np.uint8), cv2.DIST_L2, 3))
    # F: the part's pixel within `width` px least like B.
    I = img[ys, xs]
    F = np.zeros_like(I)
    depth_F = np.zeros(len(ys), np.float32)
    far = np.full(len(ys), -1.0, np.float32)
    w = width
    for dy in range(-w, w + 1):
        for dx in range(-w, w + 1):
            if dx * dx + dy * dy > w * w + w:
                continue
            y, x = ys + dy, xs + dx
            inside = (y >= 0) & (y < H) & (x >= 0) & (x < W)
            y, x = np.clip(y, 0, H - 1), np.clip(x, 0, W - 1)
            c = img[y, x]
            d2 = np.where(inside & own[y, x], ((c - B) ** 2).sum(axis=1), -1.0)
            better = d2 > far
            far[better] = d2[better]
            F[better] = c[better]
            depth_F[better] = depth[y, x][better]
    d = F - B
    c2 = (d * d).sum(axis=1)
    a = np.clip(((I - B) * d).sum(axis=1) / np.maximum(c2, 1e-6), 0.0, 1.0)
    a = np.where(depth[ys, xs] > depth_F + 0.5, 1.0, a)
    need = np.maximum(contrast, 2.0 * (sF + sB))
    ok_here = ok[idx[ys, xs]] & (c2 >= need * need) & (far >= 0) & (dF <= 2 * w + 1) & (dB <= 2 * w + 1)
    # Outside its label the part grows only where F is more like the part's inside than
    # like what lies beside it: the dark outline of a sleeve against the sky, yes; a
    # shirt's dark flank next to a forearm (an F the label took from the shirt), no.
    ok_here &= own[ys, xs] | (4.0 * ((F - F_in) ** 2).sum(axis=1) < c2)
    k1 = np.maximum(a, 1e-3)[:, None]
    col = (I - (1.0 - k1) * B) / k1
    # Between the pixel's own colour and F: the solve amplifies noise by 1 / a.
    col = np.clip(col, np.minimum(F, I), np.maximum(F, I))
    col = np.where(a[:, None] >= 0.25, col, F)
    ys, xs = ys[ok_here], xs[ok_here]
    alpha[ys, xs] = a[ok_here]
    colour[ys, xs] = col[ok_here]
    valid[ys, xs] = True
    return alpha, colour, valid


def mediapipe_mask(photo: np.ndarray) -> np.ndarray:
    """The person (H, W) bool by MediaPipe's selfie segmenter (the ``detect`` extra), offline."""
    from puba_render.detect import _import_mediapipe
    mp = _import_mediapipe()  # a clear error with the install steps when it is missing
    with mp.solutions.selfie_segmentation.SelfieSegmentation(model_selection=0) as seg:
        res = seg.process(np.ascontiguousarray(photo))
    return np.asarray(res.segmentation_mask) > 0.5


def label_parts(photo: np.ndarray, person: np.ndarray, geo: BodyGeometry, parts: list[str]) -> np.ndarray:
    """Part labels (H, W) uint8 inside ``person`` by a watershed flood from each part's bones
    over the photo's gradient, each part kept where `BodyGeometry.allowed` lets it be."""
    H, W = person.shape
    labels = np.zeros((H, W), np.uint8)
    ys, xs = np.nonzero(person)
    if len(ys) == 0 or not parts:
        return labels
    pad = 4
    y0, y1 = max(ys.min() - pad, 0), min(ys.max() + pad + 1, H)
    x0, x1 = max(xs.min() - pad, 0), min(xs.max() + pad + 1, W)
    off = np.array([x0, y0], np.float64)
    inside = person[y0:y1, x0:x1]
    gy, gx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
    allowed = np.zeros((len(parts),) + inside.shape, bool)
    markers = np.zeros(inside.shape, np.int32)
    for i, part in enumerate(parts):
        segs = geo.segments(part)
        allowed[i] = geo.allowed(part, gx, gy)
        mk = np.zeros(inside.shape, np.uint8)
        # Limb markers are most of a limb wide: where a sleeve's rim lies on a trunk of the
        # same colour, no edge tells them apart, and the limb's own width decides.
        core = (0.08 if part.endswith("upper_arm") else 0.06 if part.endswith("forearm") else 0.03) * geo.scale
        trim = (0.45, 1.0) if part == "head" else (0.1, 0.9) if part.endswith("upper_arm") else \
            (0.15, 1.0) if part.endswith("forearm") else (0.0, 1.0)
        if part == "torso":
            # The shoulder joint belongs to the arm: a sleeve starts there.
            segs = segs[:2] + [(a, a + 0.5 * (b - a)) for a, b in segs[2:4]] + segs[4:]
        _draw_segments(mk, [(a - off, b - off) for a, b in segs], 1, 2 * core, 1.0, trim)
        markers[(mk > 0) & inside & allowed[i]] = PART_LABEL[part]
    markers[~inside] = 255  # the outside floods nothing
    gray = cv2.cvtColor(np.ascontiguousarray(photo[y0:y1, x0:x1]), cv2.COLOR_RGB2GRAY)
    grad = cv2.morphologyEx(cv2.GaussianBlur(gray, (3, 3), 0), cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8))
    land = cv2.cvtColor(grad, cv2.COLOR_GRAY2BGR)
    cv2.watershed(land, markers)
    out = markers.copy()
    out[(out < 0) | (out == 255)] = 0
    # Watershed lines (-1) inside the person go to the nearest labelled pixel.
    gap = inside & (out == 0)
    if gap.any() and (out > 0).any():
        _, idx = cv2.distanceTransformWithLabels((out == 0).astype(np.uint8), cv2.DIST_L2, 3,
                                                 labelType=cv2.DIST_LABEL_PIXEL)
        src = np.zeros(int(idx.max()) + 1, np.int32)
        src[idx[out > 0]] = out[out > 0]
        out[gap] = src[idx[gap]]
    # A limb's own width wins over the trunk where no edge split them (a sleeve's rim on a
    # shirt of the same colour): trunk pixels within a limb's typical half-width of its bone
    # go to the limb.
    trunk = PART_LABEL["torso"]
    for part in parts:
        if part.endswith(("upper_arm", "forearm")):
            (a, b), = geo.segments(part)
            width = (0.16 if part.endswith("upper_arm") else 0.11) * geo.scale
            out[(out == trunk) & (segment_distance(gx, gy, a, b) <= width)] = PART_LABEL[part]
    for i, part in enumerate(parts):
        lab = PART_LABEL[part]
        out[(out == lab) & ~allowed[i]] = 0
    labels[y0:y1, x0:x1] = out.astype(np.uint8)
    return labels


def fill_small_holes(mask: np.ndarray, max_area: float) -> np.ndarray:
    """``mask`` with its enclosed holes smaller than ``max_area`` px filled (eyes, buttons,
    a dark stripe): larger enclosed background (between an arm on the hip and the waist)
    stays background."""
    n, comp, stats, _ = cv2.connectedComponentsWithStats((~mask).astype(np.uint8), connectivity=4)
    H, W = mask.shape
    out = mask.copy()
    for i in range(1, n):
        x, y, w, h, area = stats[i]
        touches = x == 0 or y == 0 or x + w == W or y + h == H
        if not touches and area <= max_area:
            out[comp == i] = True
    return out


SEGMENTERS = ("auto", "grabcut", "mediapipe")


def segment_person(photo: np.ndarray, keypoints: np.ndarray, shown: np.ndarray | None = None, *,
                   mask: np.ndarray | None = None, segmenter: str = "auto") -> Segmentation:
    """The person's matte and part labels in ``photo`` (H, W, 3 uint8 RGB) with keypoints
    (13, 2) photo px. ``shown`` (13,) bool: joints the photo shows; a part with a hidden
    joint gets no label (its pixels stay). ``mask`` (H, W), nonzero = person, replaces the
    segmenter; ``segmenter`` is "grabcut" (no extra dependencies), "mediapipe" (the detect
    extra's selfie segmenter: cleaner silhouettes, hair included) or "auto" (MediaPipe when
    it is installed, else GrabCut)."""
    if segmenter not in SEGMENTERS:
        raise ValueError(f"segmenter must be one of {', '.join(SEGMENTERS)}, got {segmenter!r}")
    if segmenter == "auto":
        from puba_render.detect import detector_available
        segmenter = "mediapipe" if detector_available() else "grabcut"
    img = np.asarray(photo)
    H, W = img.shape[:2]
    geo = BodyGeometry.of(keypoints)
    ok = np.ones(NUM_KEYPOINTS, bool) if shown is None else np.asarray(shown, bool)
    parts = [p for p in PARTS if all(ok[j] for j in part_bones(p))]
    if mask is not None:
        m = np.asarray(mask)
        if m.shape[:2] != (H, W):
            raise ValueError(f"mask is {m.shape[1] if m.ndim > 1 else '?'}x{m.shape[0]} px, "
                             f"the photo {W}x{H}: they must be the same size")
        if m.ndim == 3:
            m = m.max(axis=2)
        person = m > (127 if m.dtype == np.uint8 else 0.5)
    elif segmenter == "mediapipe":
        person = mediapipe_mask(img)
    else:
        person = grabcut_mask(img, geo, parts)
    # Keep the pieces connected to a bone: specks GrabCut left in the background go.
    n, comp = cv2.connectedComponents(person.astype(np.uint8), connectivity=8)
    if n > 2:
        seed = np.zeros((H, W), np.uint8)
        for part in parts:
            _draw_segments(seed, geo.segments(part), 1, 2.0)
        keep = np.unique(comp[(seed > 0) & person])
        person = np.isin(comp, keep[keep > 0])
    if mask is None:  # a user's mask is taken as drawn
        person = fill_small_holes(person, (0.12 * geo.scale) ** 2)
    labels = label_parts(img, person, geo, parts)
    alpha = refine_matte(img, labels > 0, geo.scale)
    return Segmentation(alpha=alpha, labels=labels, silhouette=person | (labels > 0))
