"""The studio's pushes, on the learned model and on MuJoCo (`puba_render.studio.push_probe`):

    python benchmarks/studio_push.py [--model-path P] [--quick]

prints, first, the browser test's push (the thorax of the built-in 512-px person dragged 80 px
for 0.8 s): the thorax's peak offset while pushed and its offsets 0.5 / 1 / 2 s after the
release (photo px), and whether each panel comes back as the studio test asks. Then the drag
mapping: the thorax and the head of the built-in person, scikit-image's astronaut and its
camera man dragged sideways by a quarter, a half and a whole shoulder width (S) for 0.8 s,
and the head dragged far off the photo: the pushed point's peak offset over the drag, how long
after the release it took to come back within 0.1 S and stay there, whether it stayed in the
photo, the neck's largest stretch, how far the wrists moved against their shoulders in the
trunk's frame (the arms' posture, S) and how far they were from their start 2 s after the
release (S). `--quick` drags half a shoulder width only.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import puba_agents
from puba_env import ENV_IDS
from puba_render.demo_person import demo_person
from puba_render.fit import fit_body
from puba_render.pose_io import parse_pose
from puba_render.probes import shoulder_width
from puba_render.studio.push_probe import drag, push_and_let_go, recovers
from puba_render.studio.session import FPS

DATA = Path(__file__).resolve().parents[1] / "tests" / "data"


def photos() -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray | None]]:
    """The project's own photos: name -> (RGB, keypoints (13, 2) photo px, confidence)."""
    import skimage.data
    img, kp = demo_person(512)
    out = {"demo": (img, kp, None)}
    kp, conf = parse_pose(json.loads((DATA / "astronaut_coco17.json").read_text()))
    out["astronaut"] = (skimage.data.astronaut(), kp, conf)
    kp, conf = parse_pose(json.loads((DATA / "camera_coco17.json").read_text()))
    out["camera"] = (np.repeat(skimage.data.camera()[..., None], 3, axis=2), kp, conf)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model-path", default=None, help="dynamics checkpoint (default: shipped)")
    ap.add_argument("--quick", action="store_true", help="drags of half a shoulder width only")
    args = ap.parse_args()
    t0 = time.perf_counter()
    policy = puba_agents.pretrained(ENV_IDS["reach"], method="distilled")  # the studio's
    res = push_and_let_go(policy, args.model_path)
    print("| panel | peak while pushed | 0.5 s after | 1 s after | 2 s after | comes back |")
    print("|---|---|---|---|---|---|")
    at = [int(s * FPS) - 1 for s in (0.5, 1.0, 2.0)]  # the step ending each time
    for d in res:  # the studio's world, then MuJoCo
        peak, after = res[d]
        cells = " | ".join(f"{after[i]:.1f} px" for i in at)
        print(f"| {d} | {peak:.1f} px | {cells} | {'yes' if recovers(peak, after) else 'no'} |")

    print("\n| photo | keypoint | drag | panel | peak / drag | back within 0.1 S after | in the "
          "photo | neck stretch | arms' posture | wrists at the end |\n|---|---|---|---|---|---|---|---|---|---|")
    shares = (0.5,) if args.quick else (0.25, 0.5, 1.0)
    for name, (img, kp, conf) in photos().items():
        width = shoulder_width(fit_body(kp, conf))
        for keypoint in ("thorax", "head"):
            drags = [(f"{share:g} S ({share * width:.0f} px)", [share * width, 0.0]) for share in shares]
            if keypoint == "head" and not args.quick:
                drags.append(("far off the photo", [-4.0 * img.shape[1], -2.0 * img.shape[0]]))
            for label, vec in drags:
                for d, r in drag(img, kp, policy, keypoint, vec, conf,
                                 model_path=args.model_path).items():
                    print(f"| {name} | {keypoint} | {label} | {d} | {r.ratio:.2f} | "
                          f"{r.back_s:.2f} s | {'yes' if r.in_frame else 'no'} | "
                          f"{r.neck_stretch:.2f} | {r.arm_shift:.2f} S | {r.wrists_end:.3f} S |")
    print(f"\n({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
