"""Frames per second of photo animation after set-up, against the targets (100 at 256x256,
40 at 512x512).

Animates the built-in demo person through a 50-frame motion that moves both arms, the torso
and the head (so every frame pays for the trunk, arm and head layers),
and, if scikit-image is installed, its real photographs `camera()` and `astronaut()`
(512x512, keypoints from tests/data) through the same motion. Prints the median over several runs next to the
target. Usage:

    python benchmarks/bench_photo_animation.py [--sizes 256 512] [--runs 7] [--threads N]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import cv2
import numpy as np

from puba_render.demo_person import demo_motion, demo_person
from puba_render.photo import PhotoAnimator

TARGETS = {256: 100.0, 512: 40.0}


def frames_per_second(animator: PhotoAnimator, seq: np.ndarray, runs: int) -> list[float]:
    animator.render(seq[1])  # warm-up: first calls allocate
    rates = []
    for _ in range(runs):
        t0 = time.perf_counter()
        for k in seq:
            animator.render(k)
        rates.append(len(seq) / (time.perf_counter() - t0))
    return rates


def real_photo(name: str):
    """(photo, fitted keypoints, shown joints) of a scikit-image photo, or None without it."""
    try:
        from skimage import data
    except ImportError:
        return None
    from puba_render.fit import fit_body
    from puba_render.pose_io import parse_pose
    path = Path(__file__).resolve().parents[1] / "tests" / "data" / f"{name}_coco17.json"
    kp, conf = parse_pose(json.loads(path.read_text()))
    fit = fit_body(kp, conf)
    img = getattr(data, name)()
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    return img, fit.photo_keypoints, fit.given


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[256, 512],
                        help="demo image sizes in px (default 256 512)")
    parser.add_argument("--runs", type=int, default=7, help="runs of 50 frames; the median is printed (default 7)")
    parser.add_argument("--threads", type=int, default=None, help="cv2.setNumThreads (default: OpenCV's)")
    args = parser.parse_args(argv)
    if args.threads is not None:
        cv2.setNumThreads(args.threads)

    cases = []
    for size in args.sizes:
        photo, rest = demo_person(size)
        cases.append((f"demo person {size}x{size}", size, photo, rest, None))
    for name in ("camera", "astronaut"):
        real = real_photo(name)
        if real is not None:
            cases.append((f"{name} 512x512 (real photo)", 512, *real))
    print(f"{'case':34s} {'set-up':>8s} {'frames/s':>9s} {'ms/frame':>9s} {'target':>7s} {'ratio':>6s}")
    for name, size, photo, rest, shown in cases:
        t0 = time.perf_counter()
        animator = PhotoAnimator(photo, rest, textured=shown)
        setup = time.perf_counter() - t0
        rates = frames_per_second(animator, demo_motion(rest, 50), args.runs)
        med = statistics.median(rates)
        target = TARGETS.get(size)
        ratio = f"{med / target:6.2f}" if target else "     -"
        print(f"{name:34s} {setup * 1e3:6.1f}ms {med:9.0f} {1e3 / med:9.2f} "
              f"{target or 0:7.0f} {ratio}  (min {min(rates):.0f}, max {max(rates):.0f})")
    print(f"median of {args.runs} runs of 50 frames; OpenCV threads {cv2.getNumThreads()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
