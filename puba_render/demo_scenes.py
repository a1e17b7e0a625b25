"""The four scenes of ``puba-animate --demo``, defined relative to the person's own pose.

Reach (one hand up and out, the other to the chest), track (both hands along mirrored half
circles), push (the person holds still while the waist is pushed sideways, then comes
back) and let go (arms held out, then they relax and drop). Distances are in pixels of a
256-px picture and scale with the photo.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from puba_env.envs.core import Push
from puba_env.skeleton import KEYPOINT_INDEX as K
from puba_render.animator import Segment

FPS = 50
#: The push: a lateral waist bend (N·m) from step 20 to 30 while the person holds still: it
#: moves the thorax about 31 px of a 256-px picture against the posture hold (the paper's
#: 150 N·m, 16 px), and 1 s later the person is back.
PUSH_TORQUE = -300.0
PUSH_START, PUSH_END = 20, 30


@dataclass
class Scene:
    name: str
    plan: list[Segment]
    pushes: list[Push] = field(default_factory=list)


def demo_scenes(photo_keypoints: np.ndarray, width: int, steps: int) -> list[Scene]:
    """The scenes for a person with keypoints (13, 2) in a photo ``width`` px wide; each lasts
    ``steps`` steps, the push scene at least until one second after its push."""
    pk = np.asarray(photo_keypoints, np.float64)
    u = width / 256.0
    wr, wl = pk[K["r_wrist"]], pk[K["l_wrist"]]
    arc = np.pi * np.linspace(0.0, 1.0, steps + 1)[:, None]
    track = np.stack([wr + u * np.hstack([-30 * np.sin(arc), -17.5 * (1 - np.cos(arc))]),
                      wl + u * np.hstack([30 * np.sin(arc), -17.5 * (1 - np.cos(arc))])], axis=1)
    # The raised hand's target sits 30 px above the shoulder: 40 px up, the Reach policy
    # first shipped with v6 held unstably on MuJoCo itself (starts 0.02 rad apart ended
    # 15-50 px from it), so a demo there showed that instability and not the animation.
    reach = np.stack([pk[K["r_shoulder"]] + u * np.array([-35.0, -30.0]),
                      pk[K["thorax"]] + u * np.array([18.0, 12.0])])
    sideways = np.stack([pk[K["r_shoulder"]] + u * np.array([-50.0, 0.0]),
                         pk[K["l_shoulder"]] + u * np.array([50.0, 0.0])])
    push = Push({"waist_lateral": PUSH_TORQUE}, PUSH_START, PUSH_END)
    return [
        Scene("reach", [Segment("reach", steps, reach, "reach")]),
        Scene("track", [Segment("track", steps, track, "track")]),
        Scene("push", [Segment("reach", max(steps, PUSH_END + FPS), np.stack([wr, wl]),
                               f"push at t={PUSH_START}-{PUSH_END}, recover")], [push]),
        Scene("passive", [Segment("reach", max(1, steps // 2), sideways, "arms out"),
                          Segment("passive", max(1, steps - steps // 2), None, "let go")]),
    ]
