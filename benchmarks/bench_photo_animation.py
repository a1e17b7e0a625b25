"""Frames per second of photo animation after set-up (target: at least 100 at 256x256).

Animates the built-in demo person through a 50-frame motion that moves both arms, the torso
and the head (so every frame pays for the torso warp as well as the four bone cut-outs), and
prints the median over several runs. Usage:

    python benchmarks/bench_photo_animation.py [--size 256] [--runs 7] [--threads N]
"""

from __future__ import annotations

import argparse
import statistics
import time

import cv2

from puba_render.demo_person import demo_motion, demo_person
from puba_render.photo import PhotoAnimator


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--runs", type=int, default=7)
    parser.add_argument("--threads", type=int, default=None, help="cv2.setNumThreads (default: OpenCV's)")
    args = parser.parse_args(argv)
    if args.threads is not None:
        cv2.setNumThreads(args.threads)

    photo, rest = demo_person(args.size)
    t0 = time.perf_counter()
    animator = PhotoAnimator(photo, rest)
    setup = time.perf_counter() - t0
    seq = demo_motion(rest, 50)
    animator.render(seq[1])  # warm-up: first calls allocate
    rates = []
    for _ in range(args.runs):
        t0 = time.perf_counter()
        for k in seq:
            animator.render(k)
        rates.append(len(seq) / (time.perf_counter() - t0))
    med = statistics.median(rates)
    print(f"photo animation {args.size}x{args.size}: set-up {setup * 1e3:.1f} ms, "
          f"{med:.0f} frames/s median over {args.runs} runs of {len(seq)} frames "
          f"({1e3 / med:.2f} ms/frame; min {min(rates):.0f}, max {max(rates):.0f}; "
          f"OpenCV threads {cv2.getNumThreads()})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
