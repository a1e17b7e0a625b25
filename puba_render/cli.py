"""``puba-animate``: animate a person in a photo (or the built-in demo person) and write a video.

This module holds the command's input and output side: reading the photo and its keypoints
(file, optional detector, or the demo person), mapping them to the canonical pose space,
reading a keypoint motion, rendering it on the photo and writing MP4/GIF. Motions come from a
file (canonical 256x256 keypoints, shape (T, 13, 2), as .npy/.npz/.json) or, by default, from
a scripted wave; they are retargeted onto the photo's pose (scale and pelvis) first.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

from puba_env.skeleton import NUM_KEYPOINTS
from puba_render.demo_person import demo_motion, demo_person, rest_keypoints
from puba_render.mapping import PoseMapping, retarget
from puba_render.pose_io import PoseFileError, load_keypoints, save_keypoints
from puba_render.rollout_video import render_rollout
from puba_render.video import write_video


def load_photo(path: str | Path) -> np.ndarray:
    """An RGB uint8 photo from any file OpenCV reads; clear errors for missing or bad files."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such photo")
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"{path}: not an image OpenCV can read")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def load_motion(path: str | Path) -> np.ndarray:
    """A canonical keypoint sequence (T, 13, 2) from .npy, .npz (first array or 'keypoints') or
    .json (a list of frames, or {"keypoints": [...]})."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such motion file")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        seq = np.load(path)
    elif suffix == ".npz":
        with np.load(path) as z:
            seq = z["keypoints"] if "keypoints" in z.files else z[z.files[0]]
    elif suffix == ".json":
        data = json.loads(path.read_text())
        seq = np.asarray(data["keypoints"] if isinstance(data, dict) else data, dtype=np.float64)
    else:
        raise ValueError(f"{path}: motion files are .npy, .npz or .json")
    seq = np.asarray(seq, dtype=np.float64)
    if seq.ndim != 3 or seq.shape[1:] != (NUM_KEYPOINTS, 2) or len(seq) < 1:
        raise ValueError(f"{path}: a motion has shape (T, {NUM_KEYPOINTS}, 2), got {seq.shape}")
    if not np.all(np.isfinite(seq)):
        raise ValueError(f"{path}: the motion contains NaN or infinite values")
    return seq


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="puba-animate", description=__doc__.splitlines()[0])
    src = p.add_argument_group("input person")
    src.add_argument("--demo", action="store_true", help="use the built-in illustrated person")
    src.add_argument("--demo-size", type=int, default=256, help="demo image size in px (default 256)")
    src.add_argument("--photo", type=Path, help="photo of the person (any format OpenCV reads)")
    src.add_argument("--keypoints", type=Path, help="keypoint JSON: COCO-17, OpenPose BODY_25 or puba-13")
    src.add_argument("--person", type=int, default=0, help="which person in a multi-person keypoint file")
    src.add_argument("--detect", action="store_true", help="detect keypoints with mediapipe (optional install)")
    src.add_argument("--save-keypoints", type=Path, help="also write the photo's keypoints as puba-13 JSON")
    mot = p.add_argument_group("motion")
    mot.add_argument("--motion", type=Path, help="canonical keypoint sequence (T, 13, 2): .npy, .npz or .json")
    mot.add_argument("--steps", type=int, default=100, help="length of the scripted motion (default 100)")
    out = p.add_argument_group("output")
    out.add_argument("-o", "--out", type=Path, default=Path("puba_animation.mp4"), help=".mp4, .gif, .webm or .avi")
    out.add_argument("--fps", type=float, default=50.0, help="frames per second (the model runs at 50)")
    out.add_argument("--side-by-side", action="store_true", help="photo next to the skeleton")
    out.add_argument("--skeleton-only", action="store_true", help="draw the skeleton on the canonical image only")
    out.add_argument("--no-smooth", action="store_true", help="skip the window-11 moving average")
    return p


def load_person(args: argparse.Namespace) -> tuple[np.ndarray, np.ndarray]:
    """(photo, keypoints in photo pixels) from the parsed arguments."""
    if args.demo:
        if args.photo or args.keypoints or args.detect:
            raise ValueError("--demo cannot be combined with --photo, --keypoints or --detect")
        return demo_person(args.demo_size)
    if args.photo is None:
        raise ValueError("give --photo with --keypoints (or --detect), or use --demo")
    photo = load_photo(args.photo)
    size = (photo.shape[1], photo.shape[0])
    if args.keypoints is not None and args.detect:
        raise ValueError("use either --keypoints or --detect, not both")
    if args.keypoints is not None:
        return photo, load_keypoints(args.keypoints, image_size=size, person=args.person)
    if args.detect:
        from puba_render.detect import detect_keypoints

        return photo, detect_keypoints(photo)
    raise ValueError(f"{args.photo}: no keypoints; give --keypoints FILE.json or --detect")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        photo, kp = load_person(args)
        if args.save_keypoints is not None:
            save_keypoints(args.save_keypoints, kp, image_size=(photo.shape[1], photo.shape[0]))
        rest = rest_keypoints()
        mapping = PoseMapping.fit(kp, rest)
        start = mapping.to_canonical(kp)
        if args.motion is not None:
            seq = retarget(load_motion(args.motion), start)
            seq = seq + (start - seq[0])  # begin exactly in the photo's pose
        else:
            seq = demo_motion(start, args.steps)
        if args.skeleton_only:
            frames = render_rollout(seq, achieved=True, smooth=not args.no_smooth)
        else:
            frames = render_rollout(
                seq, achieved=None, photo=photo, photo_keypoints=kp, mapping=mapping,
                side_by_side=args.side_by_side, smooth=not args.no_smooth,
            )
        written = write_video(frames, args.out, fps=args.fps)
    except (PoseFileError, ValueError, FileNotFoundError, ImportError) as e:
        print(f"puba-animate: error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {written} ({len(frames)} frames, {frames[0].shape[1]}x{frames[0].shape[0]}, {args.fps:g} fps)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
