"""Photo animation: make the person in one photo follow a keypoint sequence, fast, on a CPU.

The paper renders with a person-specific generator trained on minutes of video of the
subject. With one photo and a CPU, PUBA moves the photo's own pixels, in layers:

* **The person, not capsules** (`puba_render.segment`): a silhouette from GrabCut seeded by
  the fitted body (or a mask the user gives), cut into parts by a watershed from the bones:
  the trunk, the head with the neck, and each arm (upper arm, forearm with the hand). What
  belongs to no part (the scene, a held object out of a limb's reach) never moves.
* **A clean plate** (`puba_render.plate`): the scene behind the person, filled once by
  texture synthesis, so a limb that moves reveals scenery, not a copy of itself. The trunk's
  layer reaches under the arms and the chin, filled from the trunk's own pixels (continued
  along its flanks), so a raised arm uncovers shirt.
* **Meshes, not global warps** (`puba_render.mesh`): each layer is a triangle mesh over its
  pixels. The arms and head are skinned from their bones (each bone's map is its rotation
  plus a stretch along it by the change of its projected length, the stretch across following
  within `MAX_ANISOTROPY`, so no triangle is sheared into a streak); the trunk bends by a
  thin-plate spline through its own keypoints, applied to its mesh alone. Layers have soft
  edges, whose colour is unmixed from the scene behind them, and are drawn in depth order
  (the nearest last), over the clean plate. Where a part's outline has the scene or a layer
  under it beside it, its opacity is the outline's own anti-aliasing, read from the colours
  either side of it (`puba_render.segment.edge_matte`), not a cut along the label map's
  pixels. An arm follows its bones by its part labels (the sleeve rides on the upper arm
  round its cap, the forearm is drawn over it). Warped textures are pre-sharpened by what
  cubic sampling between texels takes on average (`PRESHARPEN`), so a moved limb keeps its
  texture.
* **A still photo where nothing moved.** Only the footprints, old and new, of the layers
  that moved are composed anew; every other pixel is the photo's own, and a pose equal to
  the photo's is the photo exactly.

Set-up (segmentation, plate, meshes) takes well under 2 s for a 512-px photo; a frame costs a
rasterisation and a small remap per moved layer (`benchmarks/photo_quality.py` prints both).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from puba_env.skeleton import KEYPOINT_INDEX, NUM_KEYPOINTS
from puba_render.mesh import Mesh, grid_mesh, rasterise
from puba_render.plate import PLATE_BUDGET, clean_plate, fill_along
from puba_render.segment import PART_LABEL, BodyGeometry, Segmentation, edge_matte, segment_person

if TYPE_CHECKING:
    from puba_render.fit import BodyFit

_K = KEYPOINT_INDEX

TORSO_WARP_KEYPOINTS: tuple[int, ...] = tuple(
    _K[n] for n in ("hip", "r_hip", "l_hip", "spine", "thorax", "l_shoulder", "r_shoulder")
)
#: Along the head's axis, in nose-to-crown lengths from the nose (negative: towards the
#: thorax), where the head layer passes from the neck's map (below) to the head's (above).
#: The chin lies about 0.65 below the nose, so face and hair move as one piece.
HEAD_BLEND = (-1.0, -0.7)
#: The largest ratio of a bone map's stretch along the bone to its stretch across it.
MAX_ANISOTROPY = 1.3
MOVED_PX = 0.05  # a layer whose vertices all moved less than this is drawn as it was
SURE_LIMB = 0.6  # the score an elbow or a wrist needs for its limb's layer to move
#: RGB distances between the trunk's continuation along its flanks and its synthesised fill
#: below which the continuation is taken, and above which the synthesis (blended between).
ALONG_AGREE = (50.0, 80.0)
TRUNK_FLANK = 0.12  # shoulder widths the trunk's hull reaches outside the shoulders
PRESHARPEN = 0.2  # how much the warped texture is sharpened before sampling (see _Layer)
PRESHARPEN_SIGMA = 0.7
UNMIX_ALPHA = 0.25  # below this edge opacity a colour solved from the photo is mostly noise
_LAYER_LABELS = {"torso": [PART_LABEL["torso"]], "head": [PART_LABEL["head"]],
                 **{s: [PART_LABEL[f"{s}_upper_arm"], PART_LABEL[f"{s}_forearm"]] for s in "lr"}}


@dataclass(frozen=True)
class Bone:
    """One bone of a skinned layer: the segment start->end (keypoint indices) extended past
    ``end`` by ``extension`` times its length (the hand beyond the wrist)."""

    name: str
    start: int
    end: int
    extension: float = 0.0


def _tps_kernel(r2: np.ndarray) -> np.ndarray:
    # U(r) = r^2 log r^2 (the 2D biharmonic Green's function up to a constant), 0 at r = 0.
    with np.errstate(divide="ignore", invalid="ignore"):
        u = r2 * np.log(r2)
    return np.nan_to_num(u, nan=0.0, posinf=0.0, neginf=0.0)


class ThinPlateSpline:
    """A 2D->2D thin-plate spline through control points, with optional smoothing ``reg``."""

    def __init__(self, centres: np.ndarray, values: np.ndarray, reg: float = 1e-6) -> None:
        c = np.asarray(centres, dtype=np.float64)
        v = np.asarray(values, dtype=np.float64)
        n = len(c)
        K = _tps_kernel(((c[:, None, :] - c[None, :, :]) ** 2).sum(-1))
        A = np.zeros((n + 3, n + 3))
        A[:n, :n] = K + reg * np.eye(n)
        A[:n, n] = 1.0
        A[:n, n + 1 :] = c
        A[n, :n] = 1.0
        A[n + 1 :, :n] = c.T
        rhs = np.zeros((n + 3, v.shape[1]))
        rhs[:n] = v
        # lstsq rather than solve: coincident control points make A singular, not unusable.
        sol = np.linalg.lstsq(A, rhs, rcond=None)[0]
        self.centres = c
        self.weights = sol[:n]
        self.affine = sol[n:]

    def __call__(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=np.float64)
        U = _tps_kernel(((p[:, None, :] - self.centres[None, :, :]) ** 2).sum(-1))
        return U @ self.weights + self.affine[0] + p @ self.affine[1:]


def _bbox(mask: np.ndarray, pad: int, shape: tuple[int, int]) -> tuple[int, int, int, int]:
    ys, xs = np.nonzero(mask)
    H, W = shape
    return (max(int(xs.min()) - pad, 0), max(int(ys.min()) - pad, 0),
            min(int(xs.max()) + pad + 1, W), min(int(ys.max()) + pad + 1, H))


def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _extend_colours(img: np.ndarray, region: np.ndarray) -> np.ndarray:
    """``img`` with every pixel outside ``region`` given the colour of the nearest region
    pixel: a layer's soft edge then fades its own colour, not the scene's."""
    if region.all() or not region.any():
        return img.copy()
    _, idx = cv2.distanceTransformWithLabels((~region).astype(np.uint8), cv2.DIST_L2, 3,
                                             labelType=cv2.DIST_LABEL_PIXEL)
    flat = img.reshape(-1, img.shape[2])
    src = np.zeros((int(idx.max()) + 1, img.shape[2]), img.dtype)
    src[idx[region]] = flat[np.flatnonzero(region.ravel())]
    return src[idx]


def layer_depth(depth: np.ndarray) -> dict[str, float]:
    """Camera distance (m) of each layer from the depths (13,) of a pose's keypoints (a fitted
    body's `BodyFit.depth`): the arms by elbow and wrist, the head by nose and crown, the
    trunk by thorax and shoulders. `PhotoAnimator` draws the nearest last."""
    d = np.asarray(depth, np.float64)
    out = {side: float(np.mean(d[[_K[f"{side}_elbow"], _K[f"{side}_wrist"]]])) for side in "lr"}
    out["head"] = float(np.mean(d[[_K["nose"], _K["head"]]]))
    out["torso"] = float(np.mean(d[[_K["thorax"], _K["l_shoulder"], _K["r_shoulder"]]]))
    return out


@dataclass
class _Layer:
    """One part's texture (RGBA, top-left at ``origin`` in rest photo px), its mesh and how
    the mesh follows the bones."""

    name: str
    mesh: Mesh
    rgba: np.ndarray
    origin: tuple[int, int]
    bones: tuple[Bone, ...]
    weights: np.ndarray | None  # (V, bones) skinning weights; None: the trunk's spline
    # Each texel's 3x3 neighbourhood's least and greatest colour: cubic sampling is sharp
    # but rings past its neighbours at an edge, and is clamped back between them.
    low: np.ndarray | None = None
    high: np.ndarray | None = None
    warp_rgba: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.refresh_bounds()

    def refresh_bounds(self) -> None:
        """Recompute `low` and `high` after the texture's colours changed."""
        k = np.ones((3, 3), np.uint8)
        rgb = np.ascontiguousarray(self.rgba[..., :3])
        self.low = cv2.erode(rgb, k)
        self.high = cv2.dilate(rgb, k)
        # The texture the warp samples: cubic interpolation between texels attenuates what
        # varies from one texel to the next (by up to a third, half-way between them), and
        # is given it back beforehand (clamped after sampling, as above, so no halo).
        f = rgb.astype(np.float32)
        sharp = f + PRESHARPEN * (f - cv2.GaussianBlur(f, (0, 0), PRESHARPEN_SIGMA))
        self.warp_rgba = self.rgba.copy()
        self.warp_rgba[..., :3] = np.clip(sharp + 0.5, 0, 255).astype(np.uint8)

    @property
    def box(self) -> tuple[int, int, int, int]:
        x0, y0 = self.origin
        return x0, y0, x0 + self.rgba.shape[1], y0 + self.rgba.shape[0]


class PhotoAnimator:
    """Animate the person in ``photo`` (H, W, 3 uint8 RGB) whose keypoints are ``keypoints``
    (13, 2, photo pixels; they may lie outside the photo): `render` gives the photo with the
    person in a new pose.

    ``textured`` (13,) bool says which joints the photo really shows: a part with a hidden
    joint (a forearm behind an object) is not cut out and does not move, so the object stays
    in front of it. ``mask`` (H, W; nonzero or > 127 = person) replaces the automatic
    segmentation, ``segmenter`` picks it ("auto": MediaPipe's with the detect extra installed,
    else "grabcut").
    ``layer_depth`` {"torso"|"head"|"l"|"r": metres from the camera} orders the layers: the
    nearest is drawn last (default: trunk, head, then the arms). ``max_stretch`` bounds how
    much a bone's texture may lengthen (a bone may shorten to 0.25 of its length).
    ``grid_step`` is the mesh's cell size in px (default: 4 % of the shoulder width, at least
    3), ``feather`` the soft edge's width in px (default: 1.2 % of it, at least 1).
    """

    def __init__(
        self,
        photo: np.ndarray,
        keypoints: np.ndarray,
        *,
        textured: np.ndarray | None = None,
        mask: np.ndarray | None = None,
        segmenter: str = "auto",
        layer_depth: dict[str, float] | None = None,
        max_stretch: float = 1.5,
        grid_step: int | None = None,
        feather: float | None = None,
    ) -> None:
        img = np.asarray(photo)
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"photo must be an RGB uint8 image (H, W, 3), got {img.dtype} {img.shape}")
        self.photo = np.ascontiguousarray(img)
        self.rest = self._check(keypoints)
        self.height, self.width = img.shape[:2]
        self.max_stretch = float(max_stretch)
        if not self.max_stretch >= 1.0:
            raise ValueError(f"max_stretch must be at least 1, got {max_stretch}")
        shown = np.ones(NUM_KEYPOINTS, bool) if textured is None else np.asarray(textured, bool)
        if shown.shape != (NUM_KEYPOINTS,):
            raise ValueError(f"textured must have {NUM_KEYPOINTS} entries, got {shown.shape}")
        self.geometry = geo = BodyGeometry.of(self.rest)
        for a, b, what in ((_K["r_shoulder"], _K["r_elbow"], "r_upper_arm"), (_K["l_shoulder"], _K["l_elbow"], "l_upper_arm"),
                           (_K["r_elbow"], _K["r_wrist"], "r_forearm"), (_K["l_elbow"], _K["l_wrist"], "l_forearm")):
            if np.linalg.norm(self.rest[b] - self.rest[a]) < 1.0:
                raise ValueError(f"{what} is shorter than 1 px in the photo's keypoints; cannot animate it")
        self.grid_step = max(3, round(0.04 * geo.scale)) if grid_step is None else max(2, int(grid_step))
        self.feather = max(1.0, 0.012 * geo.scale) if feather is None else max(float(feather), 0.5)

        self.segmentation: Segmentation = segment_person(self.photo, self.rest, shown, mask=mask,
                                                         segmenter=segmenter)
        labels = self.segmentation.labels
        person = labels > 0
        grow = max(1, int(np.ceil(self.feather + 1)))
        hole = cv2.dilate(person.astype(np.uint8), cv2.getStructuringElement(
            cv2.MORPH_ELLIPSE, (2 * grow + 1, 2 * grow + 1))) > 0
        # Deep inside the trunk its own layer always covers the plate: that core is filled
        # smoothly, the rest of the person's footprint by texture synthesis.
        trunk = labels == PART_LABEL["torso"]
        core = np.zeros_like(hole)
        if trunk.any():
            deep = max(1, int(round(0.2 * geo.scale)))
            core = cv2.erode(trunk.astype(np.uint8), cv2.getStructuringElement(
                cv2.MORPH_ELLIPSE, (2 * deep + 1, 2 * deep + 1))) > 0
            hole &= ~core
        depth = {"torso": 1e9, "head": 0.0, "l": -1.0, "r": -1.0}
        if layer_depth is not None:
            depth.update({k: float(v) for k, v in layer_depth.items()})
            depth.setdefault("torso", 1e9)
        self._layers: list[_Layer] = []
        self._solved: dict[str, np.ndarray] = {}  # per layer: edge pixels matted by colour
        self._last: tuple[np.ndarray, np.ndarray] | None = None  # the last pose and its frame
        # The plate's texture synthesis runs beside the layers' (the trunk's fill): OpenCV
        # releases the GIL, so the two take one's time on two cores.
        with ThreadPoolExecutor(1) as pool:
            plate = pool.submit(clean_plate, self.photo, hole, core)
            # A layer's edge is matted against the scene and the layers drawn under it.
            beside = labels == 0
            for name in sorted(("torso", "head", "r", "l"), key=lambda n: -depth[n]):  # farthest first
                layer = self._build_layer(name, labels, person, beside)
                if layer is not None:
                    self._layers.append(layer)
                beside = beside | np.isin(labels, _LAYER_LABELS[name])
            #: The scene without the person (the photo outside the person's footprint).
            self.plate: np.ndarray = plate.result()
        for layer in self._layers:
            self._unmix_edges(layer)

    def _unmix_edges(self, layer: "_Layer") -> None:
        """Give the layer's soft silhouette edge its own colour: where the photo mixes the
        person with the scene, solve photo = a F + (1 - a) plate for the person's colour F,
        so that the edge composed over the plate is the photo again, and over a new place
        carries no rim of the old scene."""
        x0, y0, x1, y1 = layer.box
        cx0, cy0, cx1, cy1 = max(x0, 0), max(y0, 0), min(x1, self.width), min(y1, self.height)
        sub = layer.rgba[cy0 - y0:cy1 - y0, cx0 - x0:cx1 - x0]
        a = sub[..., 3].astype(np.float32) / 255.0
        edge = (self.segmentation.alpha[cy0:cy1, cx0:cx1] < 0.98) & (a > UNMIX_ALPHA) & (a < 1.0)
        edge &= ~self._solved[layer.name][cy0:cy1, cx0:cx1]
        if not edge.any():
            return
        photo = self.photo[cy0:cy1, cx0:cx1][edge].astype(np.float32)
        plate = self.plate[cy0:cy1, cx0:cx1][edge].astype(np.float32)
        k = a[edge][:, None]
        # Within the colours the layer has where it is opaque: the solve amplifies the
        # plate's error by 1 / a.
        solid = sub[..., :3][a >= 0.999]
        lo, hi = (solid.min(axis=0), solid.max(axis=0)) if len(solid) else (0, 255)
        sub[..., :3][edge] = np.clip((photo - (1.0 - k) * plate) / k + 0.5, lo, hi).astype(np.uint8)
        layer.refresh_bounds()

    @classmethod
    def for_fit(cls, photo: np.ndarray, fit: "BodyFit", confidence: np.ndarray | None = None,
                mask: np.ndarray | None = None) -> "PhotoAnimator":
        """The renderer of ``photo`` for a fitted body (`puba_render.fit.BodyFit`): its filled
        keypoints, layers in the fitted pose's depth order, and parts moved only where the
        photo shows them: a joint the fit filled in is hidden, and so is an elbow or a wrist
        scored below `SURE_LIMB` in ``confidence`` (a detector's guess at an occluded limb,
        whose layer would tear what covers it, a held helmet say)."""
        shown = np.asarray(fit.given, bool).copy()
        if confidence is not None:
            c = np.nan_to_num(np.asarray(confidence, np.float64), nan=0.0)
            for name in ("l_elbow", "r_elbow", "l_wrist", "r_wrist"):
                shown[_K[name]] &= bool(c[_K[name]] >= SURE_LIMB)
        return cls(photo, fit.photo_keypoints, textured=shown, mask=mask, layer_depth=layer_depth(fit.depth))

    # ------------------------------------------------------------------ set-up
    def _build_layer(self, name: str, labels: np.ndarray, person: np.ndarray,
                     beside: np.ndarray) -> _Layer | None:
        geo, H, W = self.geometry, self.height, self.width
        if name == "torso":
            own = labels == PART_LABEL["torso"]
            bones: tuple[Bone, ...] = ()
        elif name == "head":
            own = labels == PART_LABEL["head"]
            bones = (Bone("neck", _K["thorax"], _K["nose"]), Bone("head", _K["nose"], _K["head"], 0.15))
        else:
            up, fo = labels == PART_LABEL[f"{name}_upper_arm"], labels == PART_LABEL[f"{name}_forearm"]
            if not up.any():
                return None  # a forearm without its upper arm has nothing to hang from
            own = up | fo
            bones = (Bone(f"{name}_upper_arm", _K[f"{name}_shoulder"], _K[f"{name}_elbow"]),)
            if fo.any():
                bones += (Bone(f"{name}_forearm", _K[f"{name}_elbow"], _K[f"{name}_wrist"], 0.45),)
        if not own.any():
            return None
        region = own
        colour = self.photo
        if name == "torso":
            # The trunk reaches under the arms and the chin, filled from its own pixels.
            # Its hidden outline is the hull's, anti-aliased.
            hull = np.zeros((H, W), np.uint8)
            cv2.fillPoly(hull, [np.round(geo.torso_hull(flank=TRUNK_FLANK) * 16).astype(np.int32)], 255,
                         cv2.LINE_AA, 4)
            region = own | (person & (hull > 0))
            # Sources only a few px away from the other parts: pixels where a limb meets the
            # trunk mix both, and a fill spreads whatever colour it starts from.
            edge = max(1, int(round(0.02 * geo.scale)))
            near = cv2.dilate((person & ~own).astype(np.uint8), np.ones((2 * edge + 1, 2 * edge + 1), np.uint8)) > 0
            src = own & ~near
            colour = self._trunk_fill(region & ~src, src) if src.any() else self.photo
        f = self.feather
        pad = int(np.ceil(2 * f)) + 2
        ys, xs = np.nonzero(region)
        x0, y0 = max(int(xs.min()) - pad, 0), max(int(ys.min()) - pad, 0)
        x1, y1 = min(int(xs.max()) + pad + 1, W), min(int(ys.max()) + pad + 1, H)
        reg = region[y0:y1, x0:x1]
        # Soft edge: the silhouette's matte outside, a ramp of `feather` px where the part
        # meets another part (which lies under or over it).
        outside = cv2.distanceTransform((~reg).astype(np.uint8), cv2.DIST_L2, 3)
        ramp = np.clip(1.0 - outside / f, 0.0, 1.0)
        matte = self.segmentation.alpha[y0:y1, x0:x1]
        inner = cv2.erode(reg.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        alpha = ramp * np.where(inner, 1.0, np.clip(matte * 1.15, 0.0, 1.0))
        if name == "torso":
            # Where the trunk was hidden behind an arm it is opaque: the arm's matte is no edge.
            alpha = np.where(reg & ~own[y0:y1, x0:x1], hull[y0:y1, x0:x1] / 255.0, alpha)
        rgb = _extend_colours(colour[y0:y1, x0:x1], reg)
        # Where the part's outline has the scene or a layer under it beside it, its opacity
        # and colour come from the two colours there (the outline's own anti-aliasing).
        own_c = own[y0:y1, x0:x1]
        edge_a, edge_rgb, solved = edge_matte(self.photo[y0:y1, x0:x1], own_c, beside[y0:y1, x0:x1])
        solved &= ~(reg & ~own_c)
        alpha = np.where(solved, edge_a, alpha)
        rgb = np.where(solved[..., None], np.clip(edge_rgb + 0.5, 0, 255).astype(np.uint8), rgb)
        self._solved[name] = np.zeros((H, W), bool)
        self._solved[name][y0:y1, x0:x1] = solved
        rgba = np.empty((y1 - y0, x1 - x0, 4), np.uint8)
        rgba[..., :3] = rgb
        rgba[..., 3] = np.round(alpha * 255).astype(np.uint8)
        # A part cut by the photo's border (hair above a portrait's top) continues the
        # border's pixels a little beyond it, fading out, so moving inwards it shows no hard
        # edge (and no long streak of repeated rows).
        # Hair continues well; a limb's unseen rest is better faded out soon.
        b = int(np.ceil((0.12 if name == "head" else 0.05) * geo.scale))
        cut = [b * bool(np.any(rgba[0 if i == 0 else -1, :, 3])) if i < 2 else
               b * bool(np.any(rgba[:, 0 if i == 2 else -1, 3])) for i in range(4)]
        cut = [c if edge else 0 for c, edge in zip(cut, (y0 == 0, y1 == H, x0 == 0, x1 == W))]
        if any(cut):
            h0, w0 = rgba.shape[:2]
            cut = [2 * c for c in cut]
            rgba = cv2.copyMakeBorder(rgba, cut[0], cut[1], cut[2], cut[3], cv2.BORDER_REPLICATE)
            yy = np.arange(rgba.shape[0], dtype=np.float32)[:, None]
            xx = np.arange(rgba.shape[1], dtype=np.float32)[None, :]
            out_y = np.maximum(cut[0] - yy, yy - (cut[0] + h0 - 1)).clip(0)
            out_x = np.maximum(cut[2] - xx, xx - (cut[2] + w0 - 1)).clip(0)
            fade = np.clip(2.0 - np.maximum(out_y, out_x) / (b + 0.5), 0.0, 1.0)
            rgba[..., 3] = np.round(rgba[..., 3] * fade).astype(np.uint8)
            x0, y0 = x0 - cut[2], y0 - cut[0]
        mesh = grid_mesh(rgba[..., 3] > 0, self.grid_step, (x0, y0))
        weights = None if name == "torso" else self._weights(name, bones, mesh.rest)
        if weights is not None and weights.shape[1] > 1:
            # The child bone's triangles are rasterised last: where a bent joint folds the
            # mesh over itself, the forearm lies on the sleeve (the face on the neck).
            order = np.argsort(weights[mesh.triangles, 1].mean(axis=1), kind="stable")
            mesh = Mesh(mesh.rest, mesh.triangles[order])
        return _Layer(name, mesh, rgba, (x0, y0), bones, weights)

    def _trunk_fill(self, fill: np.ndarray, source: np.ndarray) -> np.ndarray:
        """The photo with the trunk behind the arms and the chin (``fill``) filled from its
        own visible pixels (``source``): by texture synthesis (`clean_plate`), and where the
        continuation along the flanks (`puba_render.plate.fill_along`) agrees with that
        (within `ALONG_AGREE` RGB), by the continuation. The synthesis has the trunk's
        colours but blurs its structure (the shading band of a flank, a seam); the
        continuation keeps the structure but carries whatever the line meets first (a
        collar's metal ring down a whole suit)."""
        # Only a reference for the continuation and what it cannot give: half the scene's budget.
        synth = clean_plate(self.photo, fill, ~source, core_fill="smooth",
                            budget=PLATE_BUDGET // 2).astype(np.float32)
        hull = self.geometry.torso_hull(flank=TRUNK_FLANK)
        flanks = ((hull[1], hull[0]), (hull[6], hull[7]))
        reach = 1.5 * float(np.linalg.norm(self.rest[_K["thorax"]] - self.rest[_K["hip"]])) + 0.5 * self.geometry.scale
        along, found = fill_along(self.photo, fill, source, flanks, reach)
        along = np.clip(along + 0.5, 0, 255).astype(np.uint8)
        rest = fill & ~found
        if rest.any():
            # What no line reaches (a pixel whose line runs under the arm all the way) is
            # filled smoothly from the trunk around it (what is not trunk first taking the
            # nearest trunk pixel's colour, so that no arm colour seeps in).
            x0, y0, x1, y1 = _bbox(rest, 4, fill.shape)
            sub = along[y0:y1, x0:x1]
            r = rest[y0:y1, x0:x1]
            known = (source | found)[y0:y1, x0:x1]
            if known.any():
                smooth = cv2.inpaint(_extend_colours(sub, known), r.astype(np.uint8), 3, cv2.INPAINT_TELEA)
                sub[r] = smooth[r]
        lo, hi = ALONG_AGREE
        gap = np.sqrt(((along.astype(np.float32) - synth) ** 2).sum(axis=2))
        w = _smoothstep((hi - gap) / (hi - lo))[..., None]
        return np.clip(w * along + (1.0 - w) * synth + 0.5, 0, 255).astype(np.uint8)

    def _weights(self, name: str, bones: tuple[Bone, ...], v: np.ndarray) -> np.ndarray:
        """Skinning weights (V, len(bones)) of the mesh vertices ``v`` (rest px)."""
        if len(bones) == 1:
            return np.ones((len(v), 1))
        kp = self.rest
        if name == "head":
            # Neck below the chin, head above: a blend by distance would run its seam through
            # the nose and shear the face whenever head and neck turn apart.
            nose, crown = kp[_K["nose"]], kp[_K["head"]]
            L = max(float(np.linalg.norm(crown - nose)), 1e-6)
            u = (crown - nose) / L
            t = ((v - nose) @ u) / L
            w1 = _smoothstep((t - HEAD_BLEND[0]) / (HEAD_BLEND[1] - HEAD_BLEND[0]))
        else:
            # By the part labels: the sleeve (the upper arm's label) rides on the upper arm
            # to its very end, round its cap past the elbow, and the forearm with the hand
            # on the forearm; only a band of `blend` px either side of where the two labels
            # meet is blended. (A blend by distance to the bones runs its seam across the
            # elbow's middle and carries the sleeve's cap off with the forearm.)
            up = self.segmentation.labels == PART_LABEL[f"{name}_upper_arm"]
            fo = self.segmentation.labels == PART_LABEL[f"{name}_forearm"]
            H, W = up.shape
            xi = np.clip(np.round(v[:, 0]).astype(np.int64), 0, W - 1)
            yi = np.clip(np.round(v[:, 1]).astype(np.int64), 0, H - 1)
            d_up = cv2.distanceTransform((~up).astype(np.uint8), cv2.DIST_L2, 3)[yi, xi]
            d_fo = cv2.distanceTransform((~fo).astype(np.uint8), cv2.DIST_L2, 3)[yi, xi]
            blend = max(1.0, 0.05 * self.geometry.scale)
            w1 = _smoothstep(0.5 - (d_fo - d_up) / (4 * blend))
        return np.stack([1.0 - w1, w1], axis=1)

    @staticmethod
    def _check(keypoints: np.ndarray) -> np.ndarray:
        kp = np.asarray(keypoints, dtype=np.float64)
        if kp.shape != (NUM_KEYPOINTS, 2):
            raise ValueError(f"keypoints must have shape ({NUM_KEYPOINTS}, 2), got {kp.shape}")
        bad = ~np.all(np.isfinite(kp), axis=1)
        if bad.any():
            from puba_env.skeleton import KEYPOINT_NAMES
            raise ValueError("keypoints contain NaN or infinite values: "
                             + ", ".join(KEYPOINT_NAMES[i] for i in np.flatnonzero(bad)))
        return kp

    # ------------------------------------------------------------------ bones
    def bone_pose(self, bone: Bone, keypoints: np.ndarray) -> tuple[np.ndarray, float]:
        """The bone's posed direction (unit vector) and clamped stretch along it."""
        v0 = self.rest[bone.end] - self.rest[bone.start]
        v1 = keypoints[bone.end] - keypoints[bone.start]
        L0, L1 = float(np.hypot(*v0)), float(np.hypot(*v1))
        # A collapsed bone keeps its direction; the clamp sets its length.
        u1 = v1 / L1 if L1 >= 1e-6 else v0 / L0
        return u1, float(np.clip(L1 / L0, 0.25, self.max_stretch))

    def bone_matrix(self, bone: Bone, keypoints: np.ndarray) -> np.ndarray:
        """The 2x3 affine map (photo pixels) taking the bone's rest pose to its pose in
        ``keypoints``: rotation, the stretch k along the bone, and across it the stretch
        nearest 1 that keeps k within `MAX_ANISOTROPY` of it."""
        a0, b0 = self.rest[bone.start], self.rest[bone.end]
        a1 = keypoints[bone.start]
        u0 = (b0 - a0) / float(np.hypot(*(b0 - a0)))
        n0 = np.array([-u0[1], u0[0]])
        u1, k = self.bone_pose(bone, keypoints)
        n1 = np.array([-u1[1], u1[0]])
        across = float(np.clip(1.0, k / MAX_ANISOTROPY, k * MAX_ANISOTROPY))
        M = k * np.outer(u1, u0) + across * np.outer(n1, n0)
        t = a1 - M @ a0
        return np.concatenate([M, t[:, None]], axis=1)

    def posed_vertices(self, layer: _Layer, keypoints: np.ndarray) -> np.ndarray:
        """The layer's mesh vertices (V, 2) in pose ``keypoints``."""
        v = layer.mesh.rest
        if layer.weights is None:
            idx = list(TORSO_WARP_KEYPOINTS)
            new, old = keypoints[idx], self.rest[idx]
            if np.max(np.abs(new - old)) < 1e-9:
                return v.copy()
            n = max(self.height, self.width)
            tps = ThinPlateSpline(old / n, (new - old) / n)
            return v + tps(v / n) * n
        out = np.zeros_like(v)
        for j, bone in enumerate(layer.bones):
            A = self.bone_matrix(bone, keypoints)
            out += layer.weights[:, j:j + 1] * (v @ A[:, :2].T + A[:, 2])
        return out

    # ------------------------------------------------------------------ per frame
    def render(self, keypoints: np.ndarray) -> np.ndarray:
        """The photo with the person in pose ``keypoints`` (13, 2, photo pixels); a new array."""
        kp = self._check(keypoints)
        # A person holding still repeats a pose exactly, frame after frame.
        if self._last is not None and np.array_equal(self._last[0], kp):
            return self._last[1].copy()
        out = self._compose(kp)
        self._last = (kp.copy(), out.copy())
        return out

    def _compose(self, kp: np.ndarray) -> np.ndarray:
        posed = [self.posed_vertices(layer, kp) for layer in self._layers]
        moved = [len(p) > 0 and float(np.max(np.abs(p - layer.mesh.rest))) > MOVED_PX
                 for layer, p in zip(self._layers, posed)]
        out = self.photo.copy()
        if not any(moved):
            return out
        H, W = self.height, self.width
        pad = int(np.ceil(2 * self.feather)) + 3
        boxes = []
        for layer, p, m in zip(self._layers, posed, moved):
            if m:
                boxes.append(layer.box)
                boxes.append((int(np.floor(p[:, 0].min())), int(np.floor(p[:, 1].min())),
                              int(np.ceil(p[:, 0].max())) + 1, int(np.ceil(p[:, 1].max())) + 1))
        b = np.array(boxes)
        x0, y0 = max(int(b[:, 0].min()) - pad, 0), max(int(b[:, 1].min()) - pad, 0)
        x1, y1 = min(int(b[:, 2].max()) + pad, W), min(int(b[:, 3].max()) + pad, H)
        if x1 <= x0 or y1 <= y0:
            return out
        comp = self.plate[y0:y1, x0:x1].copy()
        changed = np.zeros((y1 - y0, x1 - x0), np.float32)
        for layer, p, m in zip(self._layers, posed, moved):
            a = self._draw(layer, p if m else None, comp, (x0, y0, x1, y1))
            if m and a is not None:
                # The layer's old place and its new place both change.
                np.maximum(changed, a, out=changed)
                lx0, ly0, lx1, ly1 = layer.box
                cx0, cy0, cx1, cy1 = max(lx0, x0), max(ly0, y0), min(lx1, x1), min(ly1, y1)
                if cx1 > cx0 and cy1 > cy0:
                    old = layer.rgba[cy0 - ly0:cy1 - ly0, cx0 - lx0:cx1 - lx0, 3].astype(np.float32) / 255.0
                    sub = changed[cy0 - y0:cy1 - y0, cx0 - x0:cx1 - x0]
                    np.maximum(sub, old, out=sub)
        # Grow the changed area a little so the layers' soft edges show in full, then let it
        # fade into the untouched photo.
        k = 2 * int(np.ceil(self.feather)) + 1
        w = cv2.dilate((changed > 0.02).astype(np.float32), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
        w = cv2.GaussianBlur(w, (0, 0), 0.5 * self.feather)
        w = np.maximum(w, changed)
        region = out[y0:y1, x0:x1]
        region[...] = cv2.blendLinear(comp, region, w, 1.0 - w)
        return out

    def _draw(self, layer: _Layer, posed: np.ndarray | None, comp: np.ndarray,
              box: tuple[int, int, int, int]) -> np.ndarray | None:
        """Draw ``layer`` (posed, or as it was if ``posed`` is None) over ``comp``, the area
        ``box`` of the photo; its alpha over that area, or None if it misses it."""
        bx0, by0, bx1, by1 = box
        if posed is None:
            lx0, ly0, lx1, ly1 = layer.box
            x0, y0, x1, y1 = max(lx0, bx0), max(ly0, by0), min(lx1, bx1), min(ly1, by1)
            if x1 <= x0 or y1 <= y0:
                return None
            tex = layer.rgba[y0 - ly0:y1 - ly0, x0 - lx0:x1 - lx0]
            alpha = tex[..., 3].astype(np.float32) / 255.0
            rgb = np.ascontiguousarray(tex[..., :3])
        else:
            x0 = max(int(np.floor(posed[:, 0].min())), bx0)
            y0 = max(int(np.floor(posed[:, 1].min())), by0)
            x1 = min(int(np.ceil(posed[:, 0].max())) + 1, bx1)
            y1 = min(int(np.ceil(posed[:, 1].max())) + 1, by1)
            if x1 <= x0 or y1 <= y0:
                return None
            mx, my, cover = rasterise(layer.mesh, posed, (x0, y0, x1, y1), layer.origin)
            warped = cv2.remap(layer.warp_rgba, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_CONSTANT,
                               borderValue=(0, 0, 0, 0))
            alpha = warped[..., 3].astype(np.float32) * (cover.astype(np.float32) / 255.0)
            lo = cv2.remap(layer.low, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
            hi = cv2.remap(layer.high, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
            rgb = np.minimum(np.maximum(warped[..., :3], lo), hi)
        sub = comp[y0 - by0:y1 - by0, x0 - bx0:x1 - bx0]
        sub[...] = cv2.blendLinear(rgb, sub, alpha, 1.0 - alpha)
        full = np.zeros(comp.shape[:2], np.float32)
        full[y0 - by0:y1 - by0, x0 - bx0:x1 - bx0] = alpha
        return full

    def layer_alphas(self, keypoints: np.ndarray) -> dict[str, np.ndarray]:
        """Each layer's coverage (H, W) float32 in [0, 1] in pose ``keypoints``, by layer name
        ("torso", "head", "r", "l"): where it is drawn."""
        kp = self._check(keypoints)
        box = (0, 0, self.width, self.height)
        out = {}
        for layer in self._layers:
            a = self._draw(layer, self.posed_vertices(layer, kp), np.zeros((self.height, self.width, 3), np.uint8), box)
            out[layer.name] = np.zeros((self.height, self.width), np.float32) if a is None else a
        return out

    def render_sequence(self, keypoints_seq: np.ndarray) -> list[np.ndarray]:
        """Frames for a pose sequence (T, 13, 2) in photo pixels."""
        seq = np.asarray(keypoints_seq, dtype=np.float64)
        if seq.ndim != 3:
            raise ValueError(f"keypoints_seq must have shape (T, 13, 2), got {seq.shape}")
        return [self.render(k) for k in seq]
