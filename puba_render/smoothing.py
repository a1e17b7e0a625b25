"""Temporal smoothing of synthesized keypoint sequences, as the paper does before rendering.

The paper applies "an average smoothing with window size 11" to the 50-step motions. A plain
moving average either lags (causal window) or pulls the ends towards the middle (zero padding,
or a full window that stops short of the ends). Here the window is centred and shrinks
symmetrically near the ends: frame i averages frames i-h_i .. i+h_i with
h_i = min(h, i, T-1-i). Therefore

* there is no lag: a symmetric average of a straight line is the line itself, so a linear ramp
  is reproduced exactly, and a constant stays constant;
* the first and last frames are kept exactly (their window is the frame itself), so the first
  rendered frame is still the input photo's pose, and a reached target is still reached;
* in the interior the window is the full width and i.i.d. noise variance drops by 1/window.

Reflect-padding about the end point (2 x_0 - x_k) keeps the same three properties but makes
the second frame depend mostly on the first, which amplifies end-frame noise; shrinking windows
were chosen because each output is a plain average of neighbours.
"""

from __future__ import annotations

import numpy as np

PAPER_WINDOW: int = 11


def moving_average(sequence: np.ndarray, window: int = PAPER_WINDOW) -> np.ndarray:
    """Centred moving average along axis 0 with symmetric windows shrinking at the ends.

    ``sequence`` has shape (T, ...) (e.g. (T, K, 2) keypoints); the result has the same shape
    and is float64. ``window`` must be a positive odd integer; 1 returns a copy.
    """
    x = np.asarray(sequence, dtype=np.float64)
    if x.ndim == 0:
        raise ValueError("sequence must have a time axis (shape (T, ...))")
    window = int(window)
    if window <= 0 or window % 2 == 0:
        raise ValueError(f"window must be a positive odd integer, got {window}")
    if not np.all(np.isfinite(x)):
        raise ValueError("sequence contains NaN or infinite values")
    T = x.shape[0]
    if T == 0 or window == 1:
        return x.copy()
    half = window // 2
    idx = np.arange(T)
    h = np.minimum(half, np.minimum(idx, T - 1 - idx))
    # Prefix sums give every window's sum in O(T). Subtracting the sequence mean first keeps
    # the prefix sums small, so pixel-sized values keep their last bits (ramps stay exact to
    # about 1e-12 px instead of 1e-10).
    mean = x.mean(axis=0)
    c = np.concatenate([np.zeros((1,) + x.shape[1:]), np.cumsum(x - mean, axis=0)])
    sums = c[idx + h + 1] - c[idx - h]
    shape = (T,) + (1,) * (x.ndim - 1)
    out = sums / (2 * h + 1).reshape(shape) + mean
    # The end frames are their own average; assign them to avoid any round-off at all.
    out[0] = x[0]
    out[-1] = x[-1]
    return out


def smooth_keypoints(
    keypoints: np.ndarray,
    window: int = PAPER_WINDOW,
    fixed: tuple[int, ...] | None = None,
) -> np.ndarray:
    """Smooth a keypoint sequence (T, K, 2); keypoints listed in ``fixed`` are left untouched."""
    kp = np.asarray(keypoints, dtype=np.float64)
    if kp.ndim != 3 or kp.shape[2] != 2:
        raise ValueError(f"keypoints must have shape (T, K, 2), got {kp.shape}")
    out = moving_average(kp, window)
    if fixed:
        out[:, list(fixed)] = kp[:, list(fixed)]
    return out
