"""Wrist targets the body cannot reach (`puba_render.reach`: each becomes the nearest point
the arm can reach, towards it), from the photo's pose of the built-in person, scikit-image's
astronaut and its camera man, on both dynamics:

    python benchmarks/reach_anywhere.py

For targets at the photo's top corners, its bottom corners, its left and right edges at
shoulder height, and straight above each shoulder at the top edge, 2 s each: per arm (right /
left) how far the photo's arm points off the target at the end (degrees between the
shoulder-to-wrist and shoulder-to-target directions), how far the proxy body's wrist ended
from the reachable point it went for (canonical px; its shoulders are 35 px apart) and how
much closer to the asked target the photo's wrist came (shoulder widths).
"""

from __future__ import annotations

import time

import numpy as np

from puba_agents.shipped import pretrained
from puba_env import ENV_IDS
from puba_env.skeleton import KEYPOINT_INDEX as K
from photos import photos
from puba_render import probes
from puba_render.fit import fit_body

WRISTS = [K["r_wrist"], K["l_wrist"]]


def main() -> None:
    t0 = time.perf_counter()
    policy = pretrained(ENV_IDS["reach"], method="distilled")  # the policy photos move with
    fits = {name: fit_body(kp, conf) for name, (_, kp, conf) in photos().items()}
    print("| photo | targets | dynamics | arm off the target (deg) | proxy wrist to its reachable "
          "point | closer to the target by |\n|---|---|---|---|---|---|")
    for name, fit in fits.items():
        pk, width = fit.photo_keypoints, probes.shoulder_width(fit)
        sh_y = pk[[K["r_shoulder"], K["l_shoulder"]], 1].mean()
        sets = {"top corners": [[0, 0], [511, 0]], "bottom corners": [[0, 511], [511, 511]],
                "edges at shoulder height": [[0, sh_y], [511, sh_y]],
                "straight up": [[pk[K["r_shoulder"], 0], 0], [pk[K["l_shoulder"], 0], 0]]}
        for label, asked in sets.items():
            asked = np.asarray(asked, np.float64)
            for dyn in ("joint", "mujoco"):
                traj, _, miss = probes.reach(fit, asked, policy, dyn)
                off = probes.pointing_error_deg(traj, asked)
                gain = (np.linalg.norm(traj[0, WRISTS] - asked, axis=1)
                        - np.linalg.norm(traj[-1, WRISTS] - asked, axis=1)) / width
                print(f"| {name} | {label} | {dyn} | {off[0]:.0f} / {off[1]:.0f} | "
                      f"{miss[0]:.1f} / {miss[1]:.1f} px | {gain[0]:.2f} / {gain[1]:.2f} S |")
    print(f"\n({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
