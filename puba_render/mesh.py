"""Triangle meshes over the photo's body parts, deformed by their bones and rasterised fast.

A layer's texture must follow its bones without smearing: a backward warp blended between
bones pulls the wrong bone's texture into a bent joint, and one smooth warp of the whole
photo drags the scene along. So each part gets a mesh (a regular grid of cells over the
part's pixels, each cell two triangles), its vertices are moved by the bones (linear blend
skinning, or any map of points), and the deformed mesh is rasterised: every output pixel
inside a triangle gets, by its barycentric coordinates, the rest-pose position it shows.
That gives `cv2.remap` maps for exactly the pixels the part covers in its new pose, and
nothing outside it.

The rasteriser is a numba loop (a few thousand triangles over a 512-px photo in about a
millisecond), written by hand because OpenCV draws triangles but does not interpolate
attributes across them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from puba_env.jit import njit


@dataclass(frozen=True)
class Mesh:
    """Vertices (V, 2) in rest-pose photo pixels and triangles (T, 3) of vertex indices."""

    rest: np.ndarray
    triangles: np.ndarray


def grid_mesh(region: np.ndarray, step: int, origin: tuple[int, int] = (0, 0)) -> Mesh:
    """A mesh of ``step``-px square cells (two triangles each) covering every pixel of
    ``region`` (H, W bool, its top-left pixel at ``origin`` in photo px)."""
    step = max(2, int(step))
    ys, xs = np.nonzero(region)
    if len(ys) == 0:
        return Mesh(np.zeros((0, 2)), np.zeros((0, 3), np.int32))
    xs, ys = xs + int(origin[0]), ys + int(origin[1])
    x0, y0 = int(xs.min()) - 1, int(ys.min()) - 1
    nx = (int(xs.max()) + 2 - x0) // step + 1
    ny = (int(ys.max()) + 2 - y0) // step + 1
    # A cell is kept when any region pixel falls in it.
    occ = np.zeros((ny, nx), bool)
    occ[(ys - y0) // step, (xs - x0) // step] = True
    # Vertices of kept cells only, numbered in grid order.
    used = np.zeros((ny + 1, nx + 1), bool)
    cy, cx = np.nonzero(occ)
    for dy in (0, 1):
        for dx in (0, 1):
            used[cy + dy, cx + dx] = True
    index = np.full(used.shape, -1, np.int64)
    vy, vx = np.nonzero(used)
    index[vy, vx] = np.arange(len(vy))
    rest = np.stack([x0 + vx * step, y0 + vy * step], axis=1).astype(np.float64)
    a, b = index[cy, cx], index[cy, cx + 1]
    c, d = index[cy + 1, cx], index[cy + 1, cx + 1]
    tri = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]).astype(np.int32)
    return Mesh(rest, tri)


@njit()
def _rasterise(tri, posed, src, x0, y0, map_x, map_y, cover):
    H, W = cover.shape
    eps = 1e-6
    for t in range(tri.shape[0]):
        i, j, k = tri[t, 0], tri[t, 1], tri[t, 2]
        ax, ay = posed[i, 0] - x0, posed[i, 1] - y0
        bx, by = posed[j, 0] - x0, posed[j, 1] - y0
        cx, cy = posed[k, 0] - x0, posed[k, 1] - y0
        den = (by - cy) * (ax - cx) + (cx - bx) * (ay - cy)
        if abs(den) < 1e-12:
            continue
        inv = 1.0 / den
        xmin = max(int(np.ceil(min(ax, bx, cx) - eps)), 0)
        xmax = min(int(np.floor(max(ax, bx, cx) + eps)), W - 1)
        ymin = max(int(np.ceil(min(ay, by, cy) - eps)), 0)
        ymax = min(int(np.floor(max(ay, by, cy) + eps)), H - 1)
        for py in range(ymin, ymax + 1):
            for px in range(xmin, xmax + 1):
                l1 = ((by - cy) * (px - cx) + (cx - bx) * (py - cy)) * inv
                l2 = ((cy - ay) * (px - cx) + (ax - cx) * (py - cy)) * inv
                l3 = 1.0 - l1 - l2
                if l1 >= -eps and l2 >= -eps and l3 >= -eps:
                    map_x[py, px] = l1 * src[i, 0] + l2 * src[j, 0] + l3 * src[k, 0]
                    map_y[py, px] = l1 * src[i, 1] + l2 * src[j, 1] + l3 * src[k, 1]
                    cover[py, px] = 1


def rasterise(mesh: Mesh, posed: np.ndarray, box: tuple[int, int, int, int],
              origin: tuple[float, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Maps for `cv2.remap` over ``box`` (x0, y0, x1, y1) of the output: where each pixel
    covered by the mesh in pose ``posed`` (V, 2) samples its texture, in texture pixels
    (rest position minus ``origin``); and which pixels are covered (uint8)."""
    x0, y0, x1, y1 = box
    h, w = y1 - y0, x1 - x0
    map_x = np.full((h, w), -1e4, np.float32)
    map_y = np.full((h, w), -1e4, np.float32)
    cover = np.zeros((h, w), np.uint8)
    if len(mesh.triangles) and h > 0 and w > 0:
        src = mesh.rest - np.asarray(origin, np.float64)
        _rasterise(mesh.triangles, np.ascontiguousarray(posed, np.float64), src,
                   float(x0), float(y0), map_x, map_y, cover)
    return map_x, map_y, cover


def stretch_ratios(mesh: Mesh, posed: np.ndarray) -> np.ndarray:
    """Each triangle's singular-value ratio (>= 1) of the map rest -> posed: 1 is a
    similarity, larger is a stretch in one direction more than the other."""
    r, p = mesh.rest[mesh.triangles], np.asarray(posed)[mesh.triangles]
    E = np.stack([r[:, 1] - r[:, 0], r[:, 2] - r[:, 0]], axis=2)  # (T, 2, 2) columns
    F = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]], axis=2)
    ok = np.abs(np.linalg.det(E)) > 1e-9
    A = np.full((len(E), 2, 2), np.nan)
    A[ok] = F[ok] @ np.linalg.inv(E[ok])
    s = np.linalg.svd(A[ok], compute_uv=False)
    out = np.full(len(E), np.nan)
    out[ok] = s[:, 0] / np.maximum(s[:, 1], 1e-12)
    return out
