"""Write the docs' contact sheet: a real photo reaching, being pushed and letting go.

    python benchmarks/photo_sheet.py [--out docs/astronaut_reach_push_letgo.png]

scikit-image's astronaut (a chest-up portrait with hand-placed keypoints, tests/data) raises
her right hand for 1.2 s, is pushed sideways at the waist (the paper's 150 N·m for 0.2 s)
while she holds, then lets go (arms relaxed, trunk and neck kept) for 1.2 s, on the shipped
dynamics and Reach policy. Eight frames go in one row, each labelled with its time.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from puba_render.animate import parse_push
from puba_render.animator import Animator, Segment
from puba_render.cli import write_contact_sheet
from puba_render.pose_io import parse_pose

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "astronaut_reach_push_letgo.png",
                    help="the PNG to write")
    args = ap.parse_args(argv)
    from skimage import data

    photo = data.astronaut()
    kp, conf = parse_pose(json.loads((ROOT / "tests" / "data" / "astronaut_coco17.json").read_text()))
    reach = Segment("reach", 60, np.array([[90.0, 300.0], [347.0, 500.0]]), "reach")
    hold = Segment("reach", 60, np.array([[90.0, 300.0], [347.0, 500.0]]), "pushed")
    let_go = Segment("passive", 60, None, "let go")
    push = parse_push("joint=waist_lateral,start=70,end=80,torque=-150")
    anim = Animator(photo, kp, [reach, hold, let_go], confidence=conf, pushes=[push])
    picks = set(np.linspace(0, anim.total_steps, 8).round().astype(int).tolist())
    frames = [(f.index, f.image) for f in tqdm(anim.frames(), total=anim.total_steps + 1, desc="frames")
              if f.index in picks]
    anim.close()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_contact_sheet(args.out, frames, 50.0)
    print("wrote", args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
