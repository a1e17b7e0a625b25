"""The canonical perspective camera that turns the proxy agent's 3D landmarks into pixels.

Every 2D state in PUBA lives in the pixel frame of this camera: the dataset, the dynamics model,
the envs and the renderer. It looks at the fixed pelvis from the front, and its field of view is
chosen so that every pose inside the joint ranges stays inside the image (tested).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Camera:
    """A pinhole camera on the -y side of the agent, looking along +y, z up.

    Pixel coordinates: u grows to the right, v grows downwards, (0, 0) is the top-left corner of
    the top-left pixel. MuJoCo's convention is used (camera looks along its -z axis), so the
    same camera can be declared in the MJCF file for rendering.
    """

    width: int = 256
    height: int = 256
    position: tuple[float, float, float] = (0.0, -4.0, 1.3)
    fovy_deg: float = 31.0

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")
        if not 0.0 < self.fovy_deg < 180.0:
            raise ValueError(f"fovy_deg must lie in (0, 180), got {self.fovy_deg}")

    @property
    def focal_px(self) -> float:
        """Focal length in pixels (square pixels), f = (H/2) / tan(fovy/2)."""
        return 0.5 * self.height / np.tan(np.radians(self.fovy_deg) / 2.0)

    @property
    def rotation(self) -> np.ndarray:
        """World-from-camera rotation; its columns are the camera's x, y, z axes in world."""
        return np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """World points (..., 3) to camera coordinates p_c = R^T (p - c)."""
        return (np.asarray(points, dtype=np.float64) - np.asarray(self.position)) @ self.rotation

    def project(self, points: np.ndarray) -> np.ndarray:
        """World points (..., 3) in metres to pixels (..., 2)."""
        pc = self.to_camera(points)
        depth = -pc[..., 2]
        if np.any(depth <= 1e-6):
            raise ValueError("a point lies behind or on the camera plane; cannot project it")
        f = self.focal_px
        u = 0.5 * self.width + f * pc[..., 0] / depth
        v = 0.5 * self.height - f * pc[..., 1] / depth
        return np.stack([u, v], axis=-1)

    def depth(self, points: np.ndarray) -> np.ndarray:
        """Distance along the optical axis of world points (..., 3), in metres."""
        return -self.to_camera(points)[..., 2]

    def project_jacobian(self, points: np.ndarray) -> np.ndarray:
        """d(u, v)/d(world point) for points (..., 3), shape (..., 2, 3)."""
        pc = self.to_camera(points)
        depth = -pc[..., 2]
        f = self.focal_px
        jc = np.zeros(pc.shape[:-1] + (2, 3))
        jc[..., 0, 0] = f / depth
        jc[..., 0, 2] = f * pc[..., 0] / depth**2
        jc[..., 1, 1] = -f / depth
        jc[..., 1, 2] = -f * pc[..., 1] / depth**2
        # p_c = R^T (p - c), so d p_c / d p = R^T.
        return jc @ self.rotation.T

    def unproject(self, pixels: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) at the given depths (...) back to world points (..., 3)."""
        pixels = np.asarray(pixels, dtype=np.float64)
        depth = np.asarray(depth, dtype=np.float64)
        f = self.focal_px
        xc = (pixels[..., 0] - 0.5 * self.width) * depth / f
        yc = -(pixels[..., 1] - 0.5 * self.height) * depth / f
        pc = np.stack([xc, yc, -depth], axis=-1)
        return pc @ self.rotation.T + np.asarray(self.position)
