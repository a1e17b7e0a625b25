"""How far the arms fall when a held pose is let go, with and without restarting the dynamics,
and what each let-go mode does to the people in the project's photos.

`puba_render.animate.run_task` restarts the dynamics at rest from the pose reached when the
person is let go (`passive_from`). This measures why: the demo's "arms out, then let go"
scene (Reach holds the wrists 50 px out from the shoulders for 25 steps, then zero torque for
30 steps) with the restart, without it (the same learned-model episode continued with zero
torque), and the same release on MuJoCo physics (from the held pose at rest). Prints the mean
drop of the two wrists (px, image down) after the 30 passive steps.

Then each let-go mode (`puba_render.animator`: "arms", the default, relaxes the arms while the
trunk and neck keep their posture; "all" puts zero torque on every joint) from the photo's
pose of the built-in person, scikit-image's astronaut and its camera man, for 5 s on both
dynamics: the largest motion of the head (nose and crown), of the thorax and of the wrists
(shoulder widths, `puba_render.probes.shoulder_width`), the first step's largest keypoint
motion (photo px) and when the body came to rest (s; it is still from then on):

    python benchmarks/let_go_fall.py [--model-path P]
"""

from __future__ import annotations

import argparse

import numpy as np

from puba_agents.shipped import pretrained
from puba_env import ENV_IDS
from puba_env.envs.core import PubaCore, make_config
from puba_env.pool import WRISTS
from puba_env.skeleton import KEYPOINT_INDEX as K
from puba_render.animate import run_task
from puba_render.demo_person import rest_keypoints

HOLD, FALL = 25, 30


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model-path", default=None, metavar="FILE",
                    help="dynamics model file (default: the shipped one)")
    args = ap.parse_args()
    start = rest_keypoints()
    targets = np.stack([start[K["r_shoulder"]] + [-50.0, 0.0],
                        start[K["l_shoulder"]] + [50.0, 0.0]])
    wr = list(WRISTS)

    roll = run_task(start, "reach", targets, steps=HOLD + FALL, passive_from=HOLD,
                    model_path=args.model_path)
    held = roll.keypoints[HOLD]
    restart = float(np.mean(roll.keypoints[-1][wr, 1] - held[wr, 1]))

    policy = pretrained(ENV_IDS["reach"], method="distilled")  # the policy photos move with
    core = PubaCore(1, make_config("reach", model_path=args.model_path))
    core.reset([0], seeds=[0], options={"keypoints": start, "targets": targets})
    for _ in range(HOLD):
        action, _ = policy.predict(core.observations()[0], deterministic=True)
        core.step(action)
    held2 = core.x[0].copy()
    for _ in range(FALL):
        core.step(np.zeros(14))
    no_restart = float(np.mean(core.x[0][wr, 1] - held2[wr, 1]))

    sim = PubaCore(1, make_config("reach", dynamics="mujoco", passive=True))
    sim.reset([0], seeds=[0], options={"keypoints": held, "targets": targets})
    start_sim = sim.x[0].copy()
    for _ in range(FALL):
        sim.step(np.zeros(14))
    mujoco = float(np.mean(sim.x[0][wr, 1] - start_sim[wr, 1]))
    print(f"wrist drop over {FALL} passive steps after a {HOLD}-step hold (px): "
          f"learned with restart {restart:.1f}, learned without restart {no_restart:.1f}, "
          f"MuJoCo {mujoco:.1f}")
    let_go_modes(args.model_path)


def let_go_modes(model_path: str | None, seconds: int = 5) -> None:
    from photos import photos
    from puba_render import probes
    from puba_render.animator import Segment
    from puba_render.fit import fit_body
    fits = {name: fit_body(kp, conf) for name, (_, kp, conf) in photos().items()}
    print("\n| let go | mode | dynamics | head | thorax | wrists | first step | at rest from |"
          "\n|---|---|---|---|---|---|---|---|")
    for name, fit in fits.items():
        width = probes.shoulder_width(fit)
        for relax in ("arms", "all"):
            for dyn in ("joint", "mujoco"):
                kw = {"model_path": model_path} if dyn == "joint" and model_path else {}
                _, x = probes.run(fit, [Segment("passive", 50 * seconds, relax=relax)], None, dyn, **kw)
                moving = np.nonzero(np.any(x[1:] != x[:-1], axis=(1, 2)))[0]
                rest = f"{(moving[-1] + 1) / 50:.2f} s" if moving[-1] + 1 < len(x) - 1 else "not yet"
                cells = " | ".join(f"{probes.largest_motion(x, k) / width:.3f} S"
                                   for k in (probes.HEAD, (K["thorax"],), tuple(WRISTS)))
                print(f"| {name} | {relax} | {dyn} | {cells} | {probes.first_step(x):.2f} px | {rest} |")


if __name__ == "__main__":
    main()
