"""Print how believable photo animation is: ghosts, background, sharpness, ground truth, seams,
speed.

    python benchmarks/photo_quality.py [--size 512] [--steps 100] [--sheet OUT.png]
        [--only ghost truth astronaut camera illustrated]

Every figure comes from a scripted 2 s reach (`puba_render.quality.reach_up_and_out`: the
right arm up and out, the left arm out, elbows bending) on the project's own photos:

* ghost: the illustrated person with its arms in one marker colour; marker pixels left
  outside the arms' new place (% of the arms' area) and how solid the arms' new place stays;
* ground truth: the illustrated person animated from its photo against `demo_person` redrawn
  at every animated pose, in the box around the person (PSNR, share of pixels off by > 40);
* background: scikit-image's astronaut and cameraman (and the illustrated person), the share
  of pixels more than half a shoulder width from every bone that change by > 8 grey levels,
  worst frame;
* sharpness: the moved forearm's Laplacian variance at the end over its value at the start;
* seams: mean colour difference against the clean plate in a 3 px band around the moved arm;
* speed: set-up (mask, plate, meshes) and ms per frame at the photo's size.

``--sheet`` writes a contact sheet of each photo's reach.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np

from photos import photos
from puba_env.skeleton import KEYPOINT_INDEX as K
from puba_render.demo_person import demo_person
from puba_render.fit import fit_body
from puba_render.photo import PhotoAnimator
from puba_render.quality import (MARKER, background_change, far_from_bones, ghost_and_solid,
                                 illustrated_ground_truth, marker, reach_sharpness, reach_up_and_out)



def real_photos() -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The real photos of `photos.photos`, with the fitted body's filled-in joints."""
    out = {}
    for name, (img, kp, conf) in photos().items():
        if name != "demo":
            fit = fit_body(kp, conf)
            out[name] = (img, fit.photo_keypoints, fit.given)
    return out


def ghost(size: int, steps: int) -> dict[str, float]:
    photo, kp = demo_person(size, arm_colour=MARKER)
    anim = PhotoAnimator(photo, kp)
    seq = reach_up_and_out(kp, steps)
    area = marker(photo).sum()
    left, solid = [], []
    for pose in seq[1:]:
        truth, _ = demo_person(size, pose * 256.0 / size, arm_colour=MARKER)
        gone, kept = ghost_and_solid(anim.render(pose), truth, area)
        left.append(gone)
        solid.append(kept)
    return {"ghost_left_pct": 100 * max(left), "arms_solid_pct": 100 * min(solid)}


def ground_truth(size: int, steps: int) -> dict[str, float]:
    p, off = illustrated_ground_truth(size, steps)
    return {"psnr_first_db": p[0], "psnr_worst_db": min(p), "off40_worst_pct": 100 * max(off)}


def per_photo(name: str, photo: np.ndarray, kp: np.ndarray, shown: np.ndarray, steps: int,
              sheet: list | None) -> dict[str, float]:
    t = time.perf_counter()
    anim = PhotoAnimator(photo, kp, textured=shown)
    setup = time.perf_counter() - t
    # Up and out as far as keeps a hand near the frame's edge inside the photo.
    seq = reach_up_and_out(kp, steps, raise_right=1.6, raise_left=1.0)
    t = time.perf_counter()
    frames = anim.render_sequence(seq)
    per_frame = (time.perf_counter() - t) / len(seq)
    worst_bg = max(background_change(f, photo, far_from_bones(kp, pose, photo.shape[:2]))
                   for f, pose in zip(frames, seq))
    side = "r" if shown[K["r_wrist"]] else "l"
    # At the end, or at the last frame the forearm was still (mostly) inside the photo.
    sharp = reach_sharpness(anim, seq, side, frames)
    # Seams: a 3 px band just outside the moved arm's new footprint, where no other layer is
    # drawn, against the clean plate (what should be seen there).
    alphas = anim.layer_alphas(seq[-1])
    arm = alphas[side] > 0.5
    band = (cv2.dilate(arm.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0) & ~arm
    band &= ~np.logical_or.reduce([a > 0.02 for a in alphas.values()])
    seam = float(np.abs(frames[-1].astype(np.int16) - anim.plate.astype(np.int16))[band].mean()) if band.any() else 0.0
    if sheet is not None:
        picks = np.linspace(0, len(frames) - 1, 4).round().astype(int)
        sheet.append(np.concatenate([cv2.resize(frames[i], (256, 256), interpolation=cv2.INTER_AREA) for i in picks], 1))
    return {f"{name}_setup_s": setup, f"{name}_ms_per_frame": 1e3 * per_frame,
            f"{name}_background_worst_pct": 100 * worst_bg, f"{name}_forearm_sharpness": sharp,
            f"{name}_seam_mean_levels": seam}


PARTS = ("ghost", "truth", "astronaut", "camera", "illustrated")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", type=int, default=512, help="the illustrated person's photo size, px")
    ap.add_argument("--steps", type=int, default=100, help="steps of the reach (50 a second)")
    ap.add_argument("--sheet", type=Path, help="write a contact sheet of every photo's reach to this PNG")
    ap.add_argument("--only", nargs="+", choices=PARTS, default=list(PARTS),
                    help="measure only these (default: all): the marker person's ghost, the illustrated "
                         "person's ground truth, and the per-photo figures of each photo")
    args = ap.parse_args(argv)
    figures: dict[str, float] = {}
    if "ghost" in args.only:
        figures.update(ghost(args.size, args.steps))
    if "truth" in args.only:
        figures.update(ground_truth(args.size, args.steps))
    sheet: list | None = [] if args.sheet else None
    wanted = [n for n in ("astronaut", "camera", "illustrated") if n in args.only]
    photos = real_photos() if {"astronaut", "camera"} & set(wanted) else {}
    img, kp = demo_person(args.size)
    photos["illustrated"] = (img, kp, np.ones(13, bool))
    for name in wanted:
        photo, kp, shown = photos[name]
        figures.update(per_photo(name, photo, kp, shown, args.steps, sheet))
    for k, v in figures.items():
        print(f"{k:36s} {v:9.3f}")
    if args.sheet and sheet:
        args.sheet.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(args.sheet), np.concatenate(sheet, 0)[..., ::-1])
        print("contact sheet:", args.sheet)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
