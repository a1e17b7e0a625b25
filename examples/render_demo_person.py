"""Animate the built-in illustrated person with a scripted wave and write MP4 and GIF videos.

No policy and no download needed: this shows the renderer alone (smoothing, photo animation,
overlays, video writing). Run: python examples/render_demo_person.py [output_dir]
"""

import sys
from pathlib import Path

from puba_env.skeleton import R_WRIST
from puba_render import PoseMapping, render_rollout, write_video
from puba_render.demo_person import demo_motion, demo_person, rest_keypoints

out_dir = Path(sys.argv[1] if len(sys.argv) > 1 else ".")
out_dir.mkdir(parents=True, exist_ok=True)

photo, photo_kp = demo_person(384)                       # image + its 13 keypoints (pixels)
mapping = PoseMapping.fit(photo_kp, rest_keypoints())   # photo <-> canonical 256x256 space
start = mapping.to_canonical(photo_kp)
motion = demo_motion(start, steps=100)                   # canonical (T, 13, 2); a policy's rollout goes here

frames = render_rollout(
    motion,
    targets=motion[:, [R_WRIST]],                        # a moving target: drawn as a green path
    achieved=[R_WRIST],                                  # the wrist's own path, red
    pushes=[{"start": 30, "stop": 40, "point": 4, "vector": (25.0, 0.0), "label": "push"}],
    photo=photo, photo_keypoints=photo_kp, mapping=mapping, side_by_side=True,
)
print("wrote", write_video(frames, out_dir / "demo_person.mp4", fps=50))
print("wrote", write_video(frames[::2], out_dir / "demo_person.gif", fps=25))
