"""The studio's push let go, on the learned model and on MuJoCo (`puba_render.studio.push_probe`):

    python benchmarks/studio_push.py [--model-path P]

prints the thorax's peak offset while pushed and its offsets 0.5 / 1 / 2 s after the release
(photo px of the built-in 512-px person), and whether each panel comes back as the studio
test asks.
"""

from __future__ import annotations

import argparse
import time

import puba_agents
from puba_render.studio.push_probe import push_and_let_go, recovers
from puba_render.studio.session import FPS


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model-path", default=None, help="dynamics checkpoint (default: shipped)")
    args = ap.parse_args()
    t0 = time.perf_counter()
    res = push_and_let_go(puba_agents.pretrained("Puba-Reach-v0"), args.model_path)
    print("| panel | peak while pushed | 0.5 s after | 1 s after | 2 s after | comes back |")
    print("|---|---|---|---|---|---|")
    at = [int(s * FPS) - 1 for s in (0.5, 1.0, 2.0)]  # the step ending each time
    for d in ("learned", "mujoco"):
        peak, after = res[d]
        cells = " | ".join(f"{after[i]:.1f} px" for i in at)
        print(f"| {d} | {peak:.1f} px | {cells} | {'yes' if recovers(peak, after) else 'no'} |")
    print(f"\n({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
