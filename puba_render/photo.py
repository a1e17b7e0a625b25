"""Photo animation: make the person in one photo follow a keypoint sequence, fast, on a CPU.

The paper renders with a person-specific generator network trained on minutes of video of
the subject. Without such a network, PUBA warps the photo itself:

* **Arms are rigid cut-outs.** One global smooth warp (a thin-plate spline through all
  keypoints) smears a limb that swings across the body. Instead each arm bone (upper arm,
  forearm with the hand) is cut out of the photo with a capsule mask around its rest segment,
  feathered at the edge, and moved by its own affine map from its rest endpoints to its new
  ones: rotation plus a stretch along the bone by the change of its projected length (a bone
  turning towards the camera looks shorter, not thinner). Upper arms are drawn first, forearms
  over them, so elbows overlap cleanly.
* **The vacated area is inpainted once.** The arms' capsules are removed from the photo at
  set-up (``cv2.inpaint``, Telea) to make a base image, so when an arm moves away the body or
  background behind it shows, not a copy of the arm.
* **Torso and head bend smoothly.** The base image is warped by a thin-plate spline from the
  rest torso/head keypoints (pelvis, hips, spine, thorax, nose, head, shoulders) to their new
  places, with the image border pinned so the background stays put. The spline is solved per
  frame in numpy (a 30x30 system), evaluated on a coarse grid and upsampled, then applied with
  one ``cv2.remap``: OpenCV's TPS transformer would evaluate the spline at every pixel.

Set-up costs one inpainting; a frame costs at most one remap and four small ``warpAffine`` of
each bone's bounding box, over 100 frames/s at 256x256 (``benchmarks/bench_photo_animation.py``).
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


@dataclass(frozen=True)
class Bone:
    """One rigid cut-out: the segment start->end (keypoint indices) extended past ``end`` by
    ``extension`` times its length (the hand beyond the wrist), with a capsule ``radius`` in px."""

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
    (13, 2, photo pixels): `render` gives the photo with the person in a new pose.

    Optional sizes are in photo pixels and default to fractions of the shoulder width S:
    ``upper_arm_radius`` 0.19 S, ``forearm_radius`` 0.15 S (covers the hand),
    ``hand_extension`` 0.4 forearm lengths beyond the wrist, ``feather`` 0.35 of a radius
    (at least 1 px). ``grid_step`` is the spacing in pixels of the coarse grid on which the
    torso warp is evaluated. ``stretch_bones=False`` uses similarity maps (bones also get
    thinner as they get shorter). ``refine_matte`` makes the outer part of each capsule
    transparent where the photo looks like the inpainted background, so a capsule wider than
    the arm does not carry a rim of background along (the inner half stays opaque, so an arm
    that matches its background is not cut into holes).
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
        grid_step: int = 8,
        stretch_bones: bool = True,
        inpaint_radius: float | None = None,
        refine_matte: bool = True,
    ) -> None:
        img = np.asarray(photo)
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"photo must be an RGB uint8 image (H, W, 3), got {img.dtype} {img.shape}")
        self.photo = np.ascontiguousarray(img)
        self.rest = self._check(keypoints)
        self.height, self.width = img.shape[:2]
        self.stretch_bones = bool(stretch_bones)

        shoulders = np.linalg.norm(self.rest[_K["l_shoulder"]] - self.rest[_K["r_shoulder"]])
        torso = np.linalg.norm(self.rest[_K["thorax"]] - self.rest[_K["hip"]])
        # A person seen from the side has narrow shoulders; the torso length keeps radii sane.
        s = max(float(shoulders), 0.45 * float(torso), 2.0)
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
        geometry = []  # per bone: crop box, distance to the segment, feather
        for b in self.bones:
            f = max(1.0, 0.35 * b.radius) if feather is None else max(float(feather), 1e-3)
            a, e = self.rest[b.start], self.rest[b.end]
            tip = e + b.extension * (e - a)
            reach = b.radius + 0.5 * f + 1.0
            x0 = int(np.floor(max(min(a[0], tip[0]) - reach, 0)))
            y0 = int(np.floor(max(min(a[1], tip[1]) - reach, 0)))
            x1 = int(np.ceil(min(max(a[0], tip[0]) + reach, W - 1))) + 1
            y1 = int(np.ceil(min(max(a[1], tip[1]) + reach, H - 1))) + 1
            if x1 <= x0 or y1 <= y0:
                geometry.append(None)  # the bone lies outside the photo: nothing to cut out
                continue
            ys, xs = np.mgrid[y0:y1, x0:x1].astype(np.float64)
            d = _segment_distance(xs, ys, a, tip)
            geometry.append((x0, y0, x1, y1, d, f))
            removed[y0:y1, x0:x1] |= (d <= reach).astype(np.uint8)
        self.arm_mask = removed.astype(bool)
        radius = max(3.0, 0.5 * r_up) if inpaint_radius is None else float(inpaint_radius)
        self.base = cv2.inpaint(self.photo, removed, radius, cv2.INPAINT_TELEA)

        self._layers: list[tuple[np.ndarray, np.ndarray]] = []  # (RGBA crop, crop origin xy)
        for b, g in zip(self.bones, geometry):
            if g is None:
                self._layers.append((np.zeros((0, 0, 4), np.uint8), np.zeros(2)))
                continue
            x0, y0, x1, y1, d, f = g
            # Opaque out to radius - f/2, fading to 0 at radius + f/2.
            t = np.clip((b.radius + 0.5 * f - d) / f, 0.0, 1.0)
            alpha = t * t * (3.0 - 2.0 * t)
            if refine_matte:
                alpha = alpha * self._matte(y0, y1, x0, x1, d, b.radius)
            rgba = np.empty((y1 - y0, x1 - x0, 4), np.uint8)
            rgba[..., :3] = self.photo[y0:y1, x0:x1]
            rgba[..., 3] = np.round(alpha * 255.0).astype(np.uint8)
            self._layers.append((rgba, np.array([x0, y0], np.float64)))

        # Torso warp set-up: pinned border points and the coarse evaluation grid. The grid sits
        # on the sample positions cv2.resize(INTER_LINEAR) assumes, so upsampling is exact
        # bilinear interpolation of the spline's values.
        self._grid_step = max(1, int(grid_step))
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

    def _matte(self, y0: int, y1: int, x0: int, x1: int, d: np.ndarray, radius: float) -> np.ndarray:
        """Soft foreground weight in a bone's crop from how far the photo is from the base."""
        diff = np.abs(self.photo[y0:y1, x0:x1].astype(np.int16) - self.base[y0:y1, x0:x1].astype(np.int16)).max(axis=2)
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
        new = kp[list(WARP_KEYPOINTS)]
        old = self.rest[list(WARP_KEYPOINTS)]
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

    def bone_matrix(self, bone: Bone, keypoints: np.ndarray) -> np.ndarray:
        """The 2x3 affine map (photo pixels) taking the bone's rest pose to its pose in ``keypoints``."""
        a0, b0 = self.rest[bone.start], self.rest[bone.end]
        a1, b1 = keypoints[bone.start], keypoints[bone.end]
        v0, v1 = b0 - a0, b1 - a1
        L0, L1 = float(np.hypot(*v0)), float(np.hypot(*v1))
        u0 = v0 / L0
        n0 = np.array([-u0[1], u0[0]])
        if L1 < 1e-6:
            u1, n1 = u0, n0  # collapsed bone: keep its direction, let the clamp set its length
        else:
            u1 = v1 / L1
            n1 = np.array([-u1[1], u1[0]])
        # Clamp the stretch: keypoint noise can make a bone almost vanish for a frame, and a
        # near-singular map would squash its texture to a line.
        k = float(np.clip(L1 / L0, 0.25, 4.0))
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
        H, W = self.height, self.width
        for bone, (rgba, origin) in zip(self.bones, self._layers):
            if rgba.size == 0:
                continue
            A = self.bone_matrix(bone, kp)
            M, t = A[:, :2], A[:, 2]
            h, w = rgba.shape[:2]
            corners = np.array([[0, 0], [w, 0], [0, h], [w, h]], np.float64) + origin - 0.5
            moved = corners @ M.T + t
            x0 = max(int(np.floor(moved[:, 0].min())) - 1, 0)
            y0 = max(int(np.floor(moved[:, 1].min())) - 1, 0)
            x1 = min(int(np.ceil(moved[:, 0].max())) + 2, W)
            y1 = min(int(np.ceil(moved[:, 1].max())) + 2, H)
            if x1 <= x0 or y1 <= y0:
                continue
            # Crop pixel q is photo pixel q + origin; output pixel r of the box is r + (x0, y0).
            shift = M @ origin + t - np.array([x0, y0], np.float64)
            Ac = np.concatenate([M, shift[:, None]], axis=1)
            layer = cv2.warpAffine(
                rgba, Ac, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0, 0),
            )
            region = out[y0:y1, x0:x1].astype(np.float32)
            alpha = layer[..., 3:4].astype(np.float32) * (1.0 / 255.0)
            region += alpha * (layer[..., :3].astype(np.float32) - region)
            out[y0:y1, x0:x1] = (region + 0.5).astype(np.uint8)
        return out

    def render_sequence(self, keypoints_seq: np.ndarray) -> list[np.ndarray]:
        """Frames for a pose sequence (T, 13, 2) in photo pixels."""
        seq = np.asarray(keypoints_seq, dtype=np.float64)
        if seq.ndim != 3:
            raise ValueError(f"keypoints_seq must have shape (T, 13, 2), got {seq.shape}")
        return [self.render(k) for k in seq]
