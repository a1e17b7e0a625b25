"""Photo animation: make the person in one photo follow a keypoint sequence, fast, on a CPU.

The paper renders with a person-specific generator network trained on minutes of video of
the subject. Without such a network, PUBA warps the photo itself:

* **Limbs and head are skinned layers.** One global smooth warp (a thin-plate spline through
  all keypoints) smears a limb that swings across the body, and rigid per-bone cut-outs tear
  at the elbow. Instead each arm (upper arm, forearm and hand) and the head with the neck are
  cut out once, as one layer each, with feathered capsules around their bones. A frame pulls
  every output pixel back through a blend of the layer's bones' inverse maps, weighted by its
  distance to each moved bone (linear blend skinning evaluated in the posed space, on a
  coarse grid, then one ``cv2.remap``), so joints bend smoothly. A bone's map is its rotation
  plus a stretch along it by the change of its projected length (a bone turning towards the
  camera looks shorter, not thinner), clipped. Only the moved capsules show texture, so no
  part is pulled through the wrong bone's map. Layers are drawn far to near. The head layer
  passes from the neck's map to the head's below the chin, not by distance, so face and hair
  turn as one piece. A layer cut by the photo's border (hair above a portrait's top)
  continues the border's pixels.
* **The vacated area is inpainted once.** The layers' capsules are inpainted (Telea, at
  reduced resolution when large) and the base image shows that fill as far as each layer's
  matte takes the photo away, so a limb that moves away reveals the body or background behind
  it, not a copy of itself, and an unmoved layer redraws the photo. A joint the photo does not
  show (``textured``) is neither cut out nor drawn, so an object in front of it stays.
* **The torso bends smoothly.** The base image is warped by a thin-plate spline from the rest
  torso keypoints (pelvis, hips, spine, thorax, shoulders) to their new places, with the image
  border pinned so the background stays put. The spline is solved per frame in numpy,
  evaluated on a coarse grid and upsampled, then applied with one ``cv2.remap``: OpenCV's TPS
  transformer would evaluate the spline at every pixel.

Set-up costs one inpainting; a frame costs one remap of the image and one small remap per
layer, over 100 frames/s at 256x256 and 40 at 512x512 (``benchmarks/bench_photo_animation.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from puba_env.skeleton import KEYPOINT_INDEX, NUM_KEYPOINTS

_K = KEYPOINT_INDEX

#: Keypoints that drive the smooth torso/head warp.
WARP_KEYPOINTS: tuple[int, ...] = tuple(
    _K[n] for n in ("hip", "r_hip", "l_hip", "spine", "thorax", "nose", "head", "l_shoulder", "r_shoulder")
)


NECK_RADIUS = 0.35  # of the thorax-to-nose length
#: Along the head's axis, in nose-to-crown lengths from the nose (negative: towards the
#: thorax), where the head layer passes from the neck's map (below) to the head's (above).
#: The chin lies about 0.65 below the nose, so face and hair move as one piece.
HEAD_BLEND = (-1.0, -0.7)

TORSO_WARP_KEYPOINTS: tuple[int, ...] = tuple(
    _K[n] for n in ("hip", "r_hip", "l_hip", "spine", "thorax", "l_shoulder", "r_shoulder")
)


@dataclass(frozen=True)
class Bone:
    """One bone of a skinned layer: the segment start->end (keypoint indices) extended past
    ``end`` by ``extension`` times its length (the hand beyond the wrist), with a capsule
    ``radius`` in px."""

    name: str
    start: int
    end: int
    radius: float
    extension: float = 0.0


def _segment_distance(px: np.ndarray, py: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of pixel centres (px, py) to the segment a-b."""
    d = b - a
    L2 = float(d @ d)
    if L2 < 1e-12:
        return np.hypot(px - a[0], py - a[1])
    t = np.clip(((px - a[0]) * d[0] + (py - a[1]) * d[1]) / L2, 0.0, 1.0)
    return np.hypot(px - (a[0] + t * d[0]), py - (a[1] + t * d[1]))


def _tps_kernel(r2: np.ndarray) -> np.ndarray:
    # U(r) = r^2 log r^2 (the 2D biharmonic Green's function up to a constant), 0 at r = 0.
    with np.errstate(divide="ignore", invalid="ignore"):
        u = r2 * np.log(r2)
    return np.nan_to_num(u, nan=0.0, posinf=0.0, neginf=0.0)


def _inpaint(photo: np.ndarray, mask: np.ndarray, radius: float) -> np.ndarray:
    """Telea inpainting of ``mask`` (uint8) in ``photo``, at reduced resolution when the radius
    is large: its cost grows with the masked area times the radius squared (seconds for a
    512-px portrait's arms), while the fill it makes is smooth anyway. Pixels outside the mask
    keep the photo's values exactly."""
    k = max(1, int(radius // 3))
    if k == 1:
        return cv2.inpaint(photo, mask, radius, cv2.INPAINT_TELEA)
    H, W = mask.shape
    size = (max(1, W // k), max(1, H // k))
    small = cv2.resize(photo, size, interpolation=cv2.INTER_AREA)
    # A small pixel is masked when any of its full-resolution pixels is.
    small_mask = (cv2.resize(mask.astype(np.float32), size, interpolation=cv2.INTER_AREA) > 0)
    filled = cv2.inpaint(small, small_mask.astype(np.uint8), radius / k, cv2.INPAINT_TELEA)
    up = cv2.resize(filled, (W, H), interpolation=cv2.INTER_LINEAR)
    out = photo.copy()
    m = mask.astype(bool)
    out[m] = up[m]
    return out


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


class PhotoAnimator:
    """Animate the person in ``photo`` (H, W, 3 uint8 RGB) whose keypoints are ``keypoints``
    (13, 2, photo pixels; they may lie outside the photo): `render` gives the photo with the
    person in a new pose.

    Optional sizes are in photo pixels and default to fractions of the shoulder width S:
    ``upper_arm_radius`` 0.19 S, ``forearm_radius`` 0.15 S (covers the hand),
    ``hand_extension`` 0.4 forearm lengths beyond the wrist, ``feather`` 0.35 of a radius
    (at least 1 px). ``grid_step`` is the spacing in pixels of the coarse grid on which the
    torso warp is evaluated (default: 8, or 1/32 of the long side if larger). ``stretch_bones=False`` uses similarity maps (bones also get thinner
    as they get shorter). ``refine_matte`` makes the outer part of each capsule transparent
    where the photo looks like the inpainted background, so a capsule wider than the arm does
    not carry a rim of background along (the inner half stays opaque). ``textured`` (13,) bool
    says which joints the photo really shows: a bone with a hidden end (a forearm behind an
    object) is neither cut out nor drawn, so the object stays in front of it. ``head_layer``
    cuts the head and neck out as well (a capsule of ``head_radius``, default 0.9 nose-to-head
    lengths, around nose to head top; the neck ``neck_radius``, default 0.35 thorax-to-nose
    lengths), so that a turning head turns as a whole instead of being smeared by the torso warp. ``layer_depth`` {"l": m, "r": m, "head": m} orders the layers by
    distance from the camera: the nearest is drawn last (default: head, then the arms).
    """

    def __init__(
        self,
        photo: np.ndarray,
        keypoints: np.ndarray,
        *,
        upper_arm_radius: float | None = None,
        forearm_radius: float | None = None,
        hand_extension: float = 0.4,
        feather: float | None = None,
        grid_step: int | None = None,
        stretch_bones: bool = True,
        inpaint_radius: float | None = None,
        refine_matte: bool = True,
        textured: np.ndarray | None = None,
        layer_depth: dict[str, float] | None = None,
        max_stretch: float = 1.5,
        head_layer: bool = True,
        head_radius: float | None = None,
        neck_radius: float | None = None,
    ) -> None:
        img = np.asarray(photo)
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"photo must be an RGB uint8 image (H, W, 3), got {img.dtype} {img.shape}")
        self.photo = np.ascontiguousarray(img)
        self.rest = self._check(keypoints)
        self.height, self.width = img.shape[:2]
        self.stretch_bones = bool(stretch_bones)
        self.max_stretch = float(max_stretch)
        shown = np.ones(NUM_KEYPOINTS, bool) if textured is None else np.asarray(textured, bool)
        if shown.shape != (NUM_KEYPOINTS,):
            raise ValueError(f"textured must have {NUM_KEYPOINTS} entries, got {shown.shape}")

        shoulders = np.linalg.norm(self.rest[_K["l_shoulder"]] - self.rest[_K["r_shoulder"]])
        torso = np.linalg.norm(self.rest[_K["thorax"]] - self.rest[_K["hip"]])
        head = np.linalg.norm(self.rest[_K["head"]] - self.rest[_K["thorax"]])
        # A person seen from the side has narrow shoulders, and a portrait may have no hips:
        # the torso and neck lengths keep radii sane.
        s = max(float(shoulders), 0.45 * float(torso), 0.6 * float(head), 2.0)
        r_up = 0.19 * s if upper_arm_radius is None else float(upper_arm_radius)
        r_fo = 0.15 * s if forearm_radius is None else float(forearm_radius)
        if r_up <= 0 or r_fo <= 0:
            raise ValueError("arm radii must be positive")
        self.bones: tuple[Bone, ...] = (
            Bone("r_upper_arm", _K["r_shoulder"], _K["r_elbow"], r_up),
            Bone("l_upper_arm", _K["l_shoulder"], _K["l_elbow"], r_up),
            Bone("r_forearm", _K["r_elbow"], _K["r_wrist"], r_fo, hand_extension),
            Bone("l_forearm", _K["l_elbow"], _K["l_wrist"], r_fo, hand_extension),
        )
        for b in self.bones:
            if np.linalg.norm(self.rest[b.end] - self.rest[b.start]) < 1.0:
                raise ValueError(f"{b.name} is shorter than 1 px in the photo's keypoints; cannot cut it out")

        H, W = self.height, self.width
        removed = np.zeros((H, W), np.uint8)
        chains: dict[str, tuple[Bone, ...]] = {
            side: tuple(b for b in self.bones if b.name.startswith(side)) for side in "lr"}
        neck_len = float(np.linalg.norm(self.rest[_K["nose"]] - self.rest[_K["thorax"]]))
        head_len = float(np.linalg.norm(self.rest[_K["head"]] - self.rest[_K["nose"]]))
        self.head_layer = bool(head_layer) and neck_len >= 1.0 and head_len >= 1.0
        if self.head_layer:
            r_head = 0.9 * head_len if head_radius is None else float(head_radius)
            r_neck = min(NECK_RADIUS * neck_len, 0.6 * r_head) if neck_radius is None else float(neck_radius)
            chains["head"] = (Bone("neck", _K["thorax"], _K["nose"], r_neck),
                              Bone("head", _K["nose"], _K["head"], r_head, 0.15))
        # One layer per chain of shown bones, cut out together so that joints bend smoothly.
        depth = {"head": 1.0, "l": 0.0, "r": 0.0} if layer_depth is None else layer_depth
        self._arms: list[_SkinnedLayer] = []
        for name in sorted(chains, key=lambda n: -depth.get(n, 0.0)):  # farthest first
            bones = [b for b in chains[name] if shown[b.start] and shown[b.end]]
            if not bones:
                continue
            layer = _SkinnedLayer.build(self, bones, feather, refine_matte and name != "head", removed)
            if layer is not None:
                self._arms.append(layer)
        self.arm_mask = removed.astype(bool)
        radius = max(3.0, 0.5 * r_up) if inpaint_radius is None else float(inpaint_radius)
        self.base = _inpaint(self.photo, removed, radius) if removed.any() else self.photo.copy()
        for layer in self._arms:
            layer.finish(self, refine_matte and layer.bones[0].name != "neck")
        # The base shows the inpainted fill only as far as a layer takes the photo away: where
        # a capsule's matte says "background", the real background stays (and is revealed
        # unchanged when the limb moves off it), and an unmoved layer redraws the photo.
        taken = np.zeros((H, W), np.float32)
        for layer in self._arms:
            (ys, xs), (ly, lx) = layer.inside(H, W)
            np.maximum(taken[ys, xs], layer.rgba[ly, lx, 3].astype(np.float32) / 255.0,
                       out=taken[ys, xs])
        if self._arms:
            fill = self.base.astype(np.float32)
            photo_f = self.photo.astype(np.float32)
            self.base = np.clip(photo_f + taken[..., None] * (fill - photo_f) + 0.5, 0, 255).astype(np.uint8)
        # The torso warp is smooth: a grid of about 32 cells per side is exact enough at any size.
        self._grid_step = max(8, round(max(H, W) / 32)) if grid_step is None else max(1, int(grid_step))

        # Torso warp set-up: pinned border points and the coarse evaluation grid. The grid sits
        # on the sample positions cv2.resize(INTER_LINEAR) assumes, so upsampling is exact
        # bilinear interpolation of the spline's values.
        gw = max(2, int(np.ceil(W / self._grid_step)))
        gh = max(2, int(np.ceil(H / self._grid_step)))
        gx = (np.arange(gw) + 0.5) * (W / gw) - 0.5
        gy = (np.arange(gh) + 0.5) * (H / gh) - 0.5
        GX, GY = np.meshgrid(gx, gy)
        self._grid_shape = (gh, gw)
        self._norm = float(max(H, W))
        self._grid = np.stack([GX.ravel(), GY.ravel()], axis=1) / self._norm
        bx = np.linspace(0, W - 1, 5)
        by = np.linspace(0, H - 1, 5)
        border = [(x, 0) for x in bx] + [(x, H - 1) for x in bx] + [(0, y) for y in by[1:-1]] + [(W - 1, y) for y in by[1:-1]]
        self._border = np.asarray(border, np.float64)
        X, Y = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
        self._ident_x, self._ident_y = X, Y

    def _matte(self, photo: np.ndarray, base: np.ndarray, d: np.ndarray, radius: float) -> np.ndarray:
        """Soft foreground weight in a bone's crop (the photo's and the base's pixels there) from
        how far the photo is from the base."""
        diff = np.abs(photo.astype(np.int16) - base.astype(np.int16)).max(axis=2)
        fg = np.clip((diff.astype(np.float64) - 10.0) / 25.0, 0.0, 1.0)
        fg = cv2.GaussianBlur(fg, (0, 0), max(0.6, 0.08 * radius))
        core = np.clip((0.6 * radius - d) / max(0.15 * radius, 0.5), 0.0, 1.0)
        return np.maximum(fg, core)

    @staticmethod
    def _check(keypoints: np.ndarray) -> np.ndarray:
        kp = np.asarray(keypoints, dtype=np.float64)
        if kp.shape != (NUM_KEYPOINTS, 2):
            raise ValueError(f"keypoints must have shape ({NUM_KEYPOINTS}, 2), got {kp.shape}")
        if not np.all(np.isfinite(kp)):
            raise ValueError("keypoints contain NaN or infinite values")
        return kp

    # ------------------------------------------------------------------ per frame

    def warp_maps(self, keypoints: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The cv2.remap maps of the torso/head warp for a pose, or None when it is the identity."""
        kp = self._check(keypoints)
        # With a head layer the head moves by itself; the torso warp follows the body only.
        idx = list(TORSO_WARP_KEYPOINTS if self.head_layer else WARP_KEYPOINTS)
        new = kp[idx]
        old = self.rest[idx]
        if np.max(np.abs(new - old)) < 1e-3:
            return None
        # Backward map: for each output pixel, where to sample the base image. Border points
        # map to themselves.
        centres = np.concatenate([new, self._border]) / self._norm
        disp = np.concatenate([old - new, np.zeros_like(self._border)]) / self._norm
        tps = ThinPlateSpline(centres, disp)
        d = (tps(self._grid) * self._norm).astype(np.float32)
        gh, gw = self._grid_shape
        dx = cv2.resize(d[:, 0].reshape(gh, gw), (self.width, self.height), interpolation=cv2.INTER_LINEAR)
        dy = cv2.resize(d[:, 1].reshape(gh, gw), (self.width, self.height), interpolation=cv2.INTER_LINEAR)
        return self._ident_x + dx, self._ident_y + dy

    def bone_pose(self, bone: Bone, keypoints: np.ndarray) -> tuple[np.ndarray, float]:
        """The bone's posed direction (unit vector) and clamped stretch along it."""
        v0 = self.rest[bone.end] - self.rest[bone.start]
        v1 = keypoints[bone.end] - keypoints[bone.start]
        L0, L1 = float(np.hypot(*v0)), float(np.hypot(*v1))
        # A collapsed bone keeps its direction; the clamp sets its length.
        u1 = v1 / L1 if L1 >= 1e-6 else v0 / L0
        # Clamp the stretch: keypoint noise can make a bone almost vanish for a frame, and a
        # near-singular map would squash its texture to a line.
        return u1, float(np.clip(L1 / L0, 0.25, self.max_stretch))

    def bone_matrix(self, bone: Bone, keypoints: np.ndarray) -> np.ndarray:
        """The 2x3 affine map (photo pixels) taking the bone's rest pose to its pose in ``keypoints``."""
        a0, b0 = self.rest[bone.start], self.rest[bone.end]
        a1 = keypoints[bone.start]
        u0 = (b0 - a0) / float(np.hypot(*(b0 - a0)))
        n0 = np.array([-u0[1], u0[0]])
        u1, k = self.bone_pose(bone, keypoints)
        n1 = np.array([-u1[1], u1[0]])
        w = 1.0 if self.stretch_bones else k
        M = k * np.outer(u1, u0) + w * np.outer(n1, n0)
        t = a1 - M @ a0
        return np.concatenate([M, t[:, None]], axis=1)

    def render(self, keypoints: np.ndarray) -> np.ndarray:
        """The photo with the person in pose ``keypoints`` (13, 2, photo pixels); a new array."""
        kp = self._check(keypoints)
        maps = self.warp_maps(kp)
        if maps is None:
            out = self.base.copy()
        else:
            out = cv2.remap(self.base, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        for layer in self._arms:
            layer.draw(self, kp, out)
        return out

    def render_sequence(self, keypoints_seq: np.ndarray) -> list[np.ndarray]:
        """Frames for a pose sequence (T, 13, 2) in photo pixels."""
        seq = np.asarray(keypoints_seq, dtype=np.float64)
        if seq.ndim != 3:
            raise ValueError(f"keypoints_seq must have shape (T, 13, 2), got {seq.shape}")
        return [self.render(k) for k in seq]


class _SkinnedLayer:
    """One chain's texture (an arm: upper arm, forearm and hand, or the part the photo shows; or
    neck and head) with
    a smooth deformation: each output pixel is pulled back through a blend of the bones'
    inverse maps, weighted by how close it is to each moved bone (linear blend skinning,
    evaluated in the posed space), so the elbow bends without a seam or a gap."""

    def __init__(self, bones, crop, rgba, feather_w):
        self.bones = bones
        self.x0, self.y0, self.x1, self.y1 = crop
        self.rgba = rgba
        self.blend = feather_w  # px over which neighbouring bones' maps blend

    @classmethod
    def build(cls, anim: "PhotoAnimator", bones, feather, refine_matte, removed):
        H, W = anim.height, anim.width
        segs = []
        reach_all = 0.0
        for b in bones:
            f = max(1.0, 0.35 * b.radius) if feather is None else max(float(feather), 1e-3)
            a, e = anim.rest[b.start], anim.rest[b.end]
            tip = e + b.extension * (e - a)
            segs.append((b, a, tip, f))
            reach_all = max(reach_all, b.radius + 0.5 * f + 1.0)
        pts = np.array([p for _, a, t, _ in segs for p in (a, t)])
        # The crop may reach past the photo's border (a head cut by the top of a portrait):
        # there the texture continues the border's pixels, so a part that moves inwards does
        # not show the photo's edge as a hard line.
        x0 = int(np.floor(pts[:, 0].min() - reach_all))
        y0 = int(np.floor(pts[:, 1].min() - reach_all))
        x1 = int(np.ceil(pts[:, 0].max() + reach_all)) + 1
        y1 = int(np.ceil(pts[:, 1].max() + reach_all)) + 1
        if x1 <= 0 or y1 <= 0 or x0 >= W or y0 >= H:
            return None  # the arm lies outside the photo
        ys, xs = np.mgrid[y0:y1, x0:x1].astype(np.float64)
        cy0, cy1, cx0, cx1 = max(y0, 0), min(y1, H), max(x0, 0), min(x1, W)
        alpha = np.zeros(xs.shape)
        dists = []
        for b, a, tip, f in segs:
            d = _segment_distance(xs, ys, a, tip)
            dists.append((d, b.radius))
            t = np.clip((b.radius + 0.5 * f - d) / f, 0.0, 1.0)
            alpha = np.maximum(alpha, t * t * (3.0 - 2.0 * t))
            removed[cy0:cy1, cx0:cx1] |= (d[cy0 - y0:cy1 - y0, cx0 - x0:cx1 - x0]
                                          <= b.radius + 0.5 * f + 1.0).astype(np.uint8)
        layer = cls(tuple(b for b, *_ in segs), (x0, y0, x1, y1), None,
                    max(1.0, 0.5 * min(b.radius for b in bones)))
        layer._alpha, layer._dists = alpha, dists
        return layer

    def inside(self, H: int, W: int) -> tuple[tuple[slice, slice], tuple[slice, slice]]:
        """The crop's part inside an H x W photo: (rows, cols) in the photo, then in the crop."""
        cy0, cy1 = max(self.y0, 0), min(self.y1, H)
        cx0, cx1 = max(self.x0, 0), min(self.x1, W)
        return ((slice(cy0, cy1), slice(cx0, cx1)),
                (slice(cy0 - self.y0, cy1 - self.y0), slice(cx0 - self.x0, cx1 - self.x0)))

    def _crop(self, img: np.ndarray) -> np.ndarray:
        """The crop of ``img``, its border pixels repeated where the crop leaves the image."""
        H, W = img.shape[:2]
        (ys, xs), _ = self.inside(H, W)
        return cv2.copyMakeBorder(img[ys, xs], ys.start - self.y0, self.y1 - ys.stop,
                                  xs.start - self.x0, self.x1 - xs.stop, cv2.BORDER_REPLICATE)

    def finish(self, anim: "PhotoAnimator", refine_matte: bool) -> None:
        """Build the RGBA texture once the inpainted base exists (the matte compares with it)."""
        alpha = self._alpha
        photo = self._crop(anim.photo)
        if refine_matte:
            base = self._crop(anim.base)
            m = np.zeros_like(alpha)
            for d, r in self._dists:
                m = np.maximum(m, anim._matte(photo, base, d, r) * (d <= r * 1.6))
            alpha = alpha * m
        rgba = np.empty(photo.shape[:2] + (4,), np.uint8)
        rgba[..., :3] = photo
        rgba[..., 3] = np.round(alpha * 255.0).astype(np.uint8)
        self.rgba = rgba
        del self._alpha, self._dists

    def draw(self, anim: "PhotoAnimator", kp: np.ndarray, out: np.ndarray) -> None:
        H, W = anim.height, anim.width
        inv, segs = [], []
        for b in self.bones:
            A = anim.bone_matrix(b, kp)
            M = A[:, :2]
            Mi = np.linalg.inv(M)
            inv.append((Mi, -Mi @ A[:, 2]))
            a = kp[b.start]
            L0 = np.linalg.norm(anim.rest[b.end] - anim.rest[b.start])
            u, k = anim.bone_pose(b, kp)
            segs.append((a, a + u * L0 * k * (1.0 + b.extension), b.radius))
        pts = np.array([p for a, t, _ in segs for p in (a, t)])
        pad = max(r for *_, r in segs) * 1.3 + 3.0
        x0 = max(int(np.floor(pts[:, 0].min() - pad)), 0)
        y0 = max(int(np.floor(pts[:, 1].min() - pad)), 0)
        x1 = min(int(np.ceil(pts[:, 0].max() + pad)) + 1, W)
        y1 = min(int(np.ceil(pts[:, 1].max() + pad)) + 1, H)
        if x1 <= x0 or y1 <= y0:
            return
        # Evaluate the pull-back on a coarse grid laid out as cv2.resize expects, then upsample.
        g = max(1, min(anim._grid_step // 2, 4))
        bw, bh = x1 - x0, y1 - y0
        gw, gh = max(2, -(-bw // g)), max(2, -(-bh // g))
        gx = x0 + (np.arange(gw) + 0.5) * (bw / gw) - 0.5
        gy = y0 + (np.arange(gh) + 0.5) * (bh / gh) - 0.5
        GX, GY = np.meshgrid(gx, gy)
        src = [GX * Mi[0, 0] + GY * Mi[0, 1] + t[0] for Mi, t in inv], \
              [GX * Mi[1, 0] + GY * Mi[1, 1] + t[1] for Mi, t in inv]
        d = [_segment_distance(GX, GY, a, t) for a, t, _ in segs]
        if len(inv) == 1:
            sx, sy = src[0][0], src[1][0]
        elif self.bones[1].name == "head":
            # Neck below the chin, head above: a blend by distance would run its seam through
            # the nose and shear the face whenever head and neck turn apart.
            nose = kp[self.bones[1].start]
            u, _ = anim.bone_pose(self.bones[1], kp)
            L0 = float(np.linalg.norm(anim.rest[self.bones[1].end] - anim.rest[self.bones[1].start]))
            t = ((GX - nose[0]) * u[0] + (GY - nose[1]) * u[1]) / L0
            lo, hi = HEAD_BLEND
            w1 = np.clip((t - lo) / (hi - lo), 0.0, 1.0)
            w1 = w1 * w1 * (3.0 - 2.0 * w1)
            sx = src[0][0] + w1 * (src[0][1] - src[0][0])
            sy = src[1][0] + w1 * (src[1][1] - src[1][0])
        else:
            # Blend across the elbow over a band of `blend` px either side of equal distance.
            w1 = 1.0 / (1.0 + np.exp(np.clip((d[1] - d[0]) / self.blend, -30, 30)))
            sx = src[0][0] + w1 * (src[0][1] - src[0][0])
            sy = src[1][0] + w1 * (src[1][1] - src[1][0])
        # Only the moved capsules may show texture: a pixel far from every moved bone would
        # otherwise pull back, through the wrong bone's map, a ghost of some other part.
        reach = np.min([di - 1.2 * r for di, (_, _, r) in zip(d, segs)], axis=0)
        gate = np.clip(1.0 - reach / self.blend, 0.0, 1.0).astype(np.float32)
        mx = (sx - self.x0).astype(np.float32)
        my = (sy - self.y0).astype(np.float32)
        if (gw, gh) != (bw, bh):
            mx = cv2.resize(mx, (bw, bh), interpolation=cv2.INTER_LINEAR)
            my = cv2.resize(my, (bw, bh), interpolation=cv2.INTER_LINEAR)
            gate = cv2.resize(gate, (bw, bh), interpolation=cv2.INTER_LINEAR)
        layer = cv2.remap(self.rgba, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                          borderValue=(0, 0, 0, 0))
        alpha = cv2.multiply(layer[..., 3], gate, scale=1.0 / 255.0, dtype=cv2.CV_32F)
        region = out[y0:y1, x0:x1]
        region[...] = cv2.blendLinear(np.ascontiguousarray(layer[..., :3]), region, alpha, 1.0 - alpha)
