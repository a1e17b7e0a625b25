"""``puba-animate``: animate a person in a photo (or the built-in demo person) and write a video.

    puba-animate PHOTO --keypoints FILE (--reach X,Y X,Y [--then X,Y X,Y ...] | --track FILE
                 | --passive [arms|all] | --motion FILE) [--seconds S] [--push SPEC]
                 [--overlay LIST] [--save-keypoints FILE] [-o FILE]
    puba-animate --demo [--out DIR]

The proxy body is fitted to the photo's keypoints (2D inverse kinematics; missing joints and
joints outside the frame are allowed), a policy drives the dynamics model from the fitted pose
towards the wrist targets (photo pixels: right wrist then left wrist; `--then` chains further
targets; a target the arm cannot reach becomes the nearest point it can, towards it), along
wrist trajectories (`--track`), or lets go (`--passive`), re-planning every 50 steps for as
long as asked. Targets at the wrists themselves hold the photo's pose: the person is still.
`--passive` (or `--passive arms`) relaxes the arms (zero torque on shoulders and elbows) while
the trunk and neck keep their posture, as a person lets the arms drop; `--passive all` puts
zero torque on every joint (a ragdoll: the trunk slumps onto its passive springs and the head
drops). Either way the released torques fade out over 0.2 s. The photo's own skeleton
follows the motion bone by bone and the photo is warped with it. Keypoint files: COCO-17 (a
list of 17 [x, y, score], or COCO's flat "keypoints"), OpenPose BODY_25 or puba-13; see
docs/animate.md. The video is clean unless `--overlay` asks for targets, trajectory, skeleton, push or
label drawings.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from puba_env.skeleton import KEYPOINT_INDEX, NUM_KEYPOINTS
from puba_render import draw, overlays
from puba_render.pose_io import PUBA_FORMAT, PoseFileError, load_pose
from puba_render.posture import RELAX_MODES
from puba_render.video import SUPPORTED_EXTENSIONS, write_video
from puba_env.envs.backend_factory import DYNAMICS

FPS = 50  # the dynamics' rate: one step per frame
MAX_SECONDS = 600.0
MAX_STEPS = int(MAX_SECONDS * FPS)
MAX_PHOTO_SIDE = 2048
TRAIL_FRAMES = 2 * FPS  # the red wrist trails show the last 2 seconds


class InputError(ValueError):
    """A bad command-line argument or input file; reported with exit code 2."""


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


def load_photo_motion(path: Path, size: tuple[int, int]) -> np.ndarray | None:
    """The photo-space trajectory (T, 13, 2) of a --save-keypoints JSON file (a puba-13 file
    with "trajectory"), or None for a canonical motion file."""
    if path.suffix.lower() != ".json":
        return None
    data = json.loads(path.read_text())
    if not (isinstance(data, dict) and data.get("format") == PUBA_FORMAT and "trajectory" in data):
        return None
    seq = np.asarray(data["trajectory"], np.float64)
    if seq.ndim != 3 or seq.shape[1:] != (NUM_KEYPOINTS, 2) or len(seq) < 1 or not np.all(np.isfinite(seq)):
        raise ValueError(f"{path}: a keypoint trajectory has finite shape (T, {NUM_KEYPOINTS}, 2), got {seq.shape}")
    got = data.get("image_size")
    if got is not None and tuple(int(v) for v in got) != tuple(size):
        raise ValueError(f"{path}: the trajectory is of a {got[0]}x{got[1]} photo, this one is "
                         f"{size[0]}x{size[1]}")
    return seq


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="puba-animate", allow_abbrev=False, description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("photo", nargs="?", type=Path, metavar="PHOTO",
                   help="photo of the person (any format OpenCV reads)")
    src = p.add_argument_group("input person")
    src.add_argument("--demo", action="store_true",
                     help="animate the built-in illustrated person in four scenes (reach, track, "
                          "push, let go) and write them to --out DIR")
    src.add_argument("--demo-size", type=int, default=256, help="demo image size in px (default 256)")
    src.add_argument("--keypoints", type=Path, help="keypoint JSON: COCO-17, OpenPose BODY_25 or puba-13")
    src.add_argument("--person", type=int, default=0, help="which person in a multi-person keypoint file")
    src.add_argument("--detect", action="store_true", help="detect keypoints with mediapipe (the detect extra)")
    src.add_argument("--min-confidence", type=float, default=0.3,
                     help="joints scored below this count as missing and are filled from the "
                          "fitted body (default 0.3)")
    src.add_argument("--mask", type=Path, metavar="PNG",
                     help="a person mask of the photo's size (white, > 127, is the person) to use "
                          "instead of the automatic segmentation")
    src.add_argument("--save-keypoints", type=Path,
                     help="also write the keypoints as puba-13 JSON: the photo's (filled) and the "
                          "animated photo-space trajectory (T x 13 x 2) under 'trajectory'")
    mot = p.add_argument_group("motion")
    mot.add_argument("--reach", nargs=2, metavar="X,Y", help="wrist targets in photo pixels: right, left")
    mot.add_argument("--then", nargs=2, metavar="X,Y", action="append", default=[],
                     help="further wrist targets reached in turn after --reach; repeatable")
    mot.add_argument("--track", type=Path, help="wrist trajectories (T, 2, 2) in photo pixels: .npy or .json "
                     "(a studio take's file also holds its segments, pushes, dynamics and the "
                     "photo's keypoints, and replays exactly)")
    mot.add_argument("--passive", nargs="?", const="arms", default=None, choices=RELAX_MODES,
                     help="let go: 'arms' (the default) relaxes the arms while the trunk and "
                          "neck keep their posture; 'all' puts zero torque on every joint")
    mot.add_argument("--motion", type=Path, help="replay a canonical keypoint sequence (T, 13, 2): .npy, .npz or .json; "
                     "or the photo-space trajectory a --save-keypoints file (or the studio) wrote, "
                     "drawn as it is")
    mot.add_argument("--push", action="append", default=[], metavar="SPEC",
                     help='a push: "joint=waist_lateral,start=20,end=30,torque=150" (N·m, steps); repeatable')
    mot.add_argument("--policy", default=None,
                     help="a saved policy path, or a shipped one: pretrained:distilled (the "
                          "default, our students), pretrained (the paper's PPO)")
    mot.add_argument("--trust-pickle", action="store_true",
                     help="allow an SB3 zip as --policy (unpickling can run code: only for "
                          "files you trust)")
    mot.add_argument("--dynamics", choices=DYNAMICS, default=None,
                     help="the world the person moves in: 'learned' (the paper's 2D model), "
                          "'joint' (the joint-space learned world) or 'mujoco' (physics); "
                          "default: the one a studio take's --track file names, else the "
                          "animator's default")
    mot.add_argument("--model-path", type=Path, metavar="FILE",
                     help="dynamics model file, as the envs' model_path (default: the shipped "
                          "one of --dynamics)")
    length = mot.add_mutually_exclusive_group()
    length.add_argument("--seconds", type=float, help="length of the animation in seconds (default 1; "
                        "with --then, for each target)")
    length.add_argument("--steps", type=int, help="length in steps, 50 per second")
    out = p.add_argument_group("output")
    out.add_argument("-o", "--out", type=Path, default=None,
                     help=".mp4, .gif, .webm or .avi (default puba_animation.mp4); with --demo a "
                          "directory (default puba_demo)")
    out.add_argument("--fps", type=float, default=50.0,
                     help="video frames per second (default 50: real time; 25 plays at half speed)")
    out.add_argument("--overlay", default="",
                     help=f"comma-separated drawings on the video: {', '.join(overlays.NAMES)} or all "
                          "(default: none, a clean video)")
    out.add_argument("--contact-sheet", type=Path, metavar="PNG",
                     help="also write a PNG of 6 frames spread over the video, each labelled "
                          "with its time, at most 256 px tall")
    out.add_argument("--side-by-side", action="store_true", help="photo next to the canonical skeleton")
    out.add_argument("--skeleton-only", action="store_true", help="draw the canonical skeleton only")
    out.add_argument("--no-smooth", action="store_true", help="skip the window-11 moving average")
    return p


# -- input checks, all before any work -------------------------------------------------------

def _point(text: str, what: str) -> np.ndarray:
    try:
        xy = np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise InputError(f"{what} {text!r}: expected X,Y in pixels") from None
    if xy.shape != (2,) or not np.all(np.isfinite(xy)):
        raise InputError(f"{what} {text!r}: expected two finite numbers X,Y")
    return xy


def _check_output(path: Path, exts: tuple[str, ...], what: str) -> None:
    if path.suffix.lower() not in exts:
        raise InputError(f"{what} {path}: unsupported format {path.suffix or '(none)'}; use "
                         f"{', '.join(exts)}")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"{what} {path}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{what} {path}: directory {parent} is not writable")
    if path.is_dir():
        raise InputError(f"{what} {path}: is a directory")


def _steps(args: argparse.Namespace) -> int:
    if args.steps is not None:
        steps = args.steps
        what = f"--steps {args.steps}"
    else:
        sec = 1.0 if args.seconds is None else args.seconds
        if not np.isfinite(sec) or sec <= 0:
            raise InputError(f"--seconds must be positive, got {args.seconds}")
        steps = int(round(sec * FPS))
        what = f"--seconds {sec:g}"
    if steps < 1:
        raise InputError(f"{what}: the animation needs at least one step")
    if steps > MAX_STEPS:
        raise InputError(f"{what}: at most {MAX_SECONDS:g} s ({MAX_STEPS} steps) per target")
    return steps


def check_arguments(args: argparse.Namespace) -> None:
    """Everything that can be checked without loading anything."""
    if not np.isfinite(args.fps) or not 1 <= args.fps <= 240:
        raise InputError(f"--fps must lie between 1 and 240, got {args.fps:g}")
    if not 0 <= args.min_confidence <= 1:
        raise InputError(f"--min-confidence must lie in [0, 1], got {args.min_confidence}")
    try:
        overlays.parse(args.overlay)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    if args.demo:
        if not 64 <= args.demo_size <= MAX_PHOTO_SIDE:
            raise InputError(f"--demo-size must lie between 64 and {MAX_PHOTO_SIDE}, got {args.demo_size}")
        out = args.out if args.out is not None else Path("puba_demo")
        if out.exists() and not out.is_dir():
            raise InputError(f"--out {out}: with --demo, --out is a directory")
        parent = out if out.exists() else (out.parent if str(out.parent) else Path("."))
        if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
            raise InputError(f"--out {out}: {parent} is not a writable directory")
    else:
        _check_output(args.out if args.out is not None else Path("puba_animation.mp4"),
                      SUPPORTED_EXTENSIONS, "--out")
        chosen = [bool(args.reach), args.track is not None, args.passive is not None,
                  args.motion is not None]
        if sum(chosen) != 1:
            raise InputError("choose one of --reach X,Y X,Y, --track FILE, --passive or --motion FILE")
        if args.then and not args.reach:
            raise InputError("--then chains targets after --reach X,Y X,Y")
        if args.push and args.motion is not None:
            raise InputError("--push needs a policy-driven motion (--reach, --track or --passive)")
    if args.save_keypoints is not None:
        _check_output(args.save_keypoints, (".json",), "--save-keypoints")
    if args.contact_sheet is not None:
        if args.demo:
            raise InputError("--contact-sheet is for one video, not --demo")
        _check_output(args.contact_sheet, (".png",), "--contact-sheet")
    _steps(args)
    if args.push:
        from puba_render.animate import parse_push
        for spec in args.push:
            parse_push(spec)


def load_person(args: argparse.Namespace) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(photo, keypoints with NaN rows for missing joints, confidence), the photo at most
    MAX_PHOTO_SIDE px on its long side (larger photos are scaled down, with a message)."""
    photo_path = args.photo
    if args.demo:
        if photo_path or args.keypoints or args.detect:
            raise InputError("--demo cannot be combined with a photo, --keypoints or --detect")
        from puba_render.demo_person import demo_person
        photo, kp = demo_person(args.demo_size)
        return photo, kp, np.ones(NUM_KEYPOINTS)
    if photo_path is None:
        raise InputError("give a PHOTO with --keypoints (or --detect), or use --demo")
    if args.keypoints is not None and args.detect:
        raise InputError("use either --keypoints or --detect, not both")
    if args.keypoints is None and not args.detect:
        # A studio take's --track file, and a --save-keypoints file, carry the photo's keypoints.
        carried = _keypoints_file(getattr(args, "track", None)) or _keypoints_file(getattr(args, "motion", None))
        if carried is None:
            raise InputError(f"{photo_path}: no keypoints; give --keypoints FILE.json or --detect")
        args.keypoints = carried
    photo = load_photo(photo_path)
    size = (photo.shape[1], photo.shape[0])
    if args.keypoints is not None:
        kp, conf = load_pose(args.keypoints, image_size=size, person=args.person)
    else:
        from puba_render.detect import detect_pose
        kp, conf = detect_pose(photo)
    long_side = max(size)
    if long_side > MAX_PHOTO_SIDE:
        k = MAX_PHOTO_SIDE / long_side
        new = (max(1, round(size[0] * k)), max(1, round(size[1] * k)))
        print(f"puba-animate: the photo is {size[0]}x{size[1]}; animating it scaled down to "
              f"{new[0]}x{new[1]} (at most {MAX_PHOTO_SIDE} px on the long side)", file=sys.stderr)
        photo = cv2.resize(photo, new, interpolation=cv2.INTER_AREA)
        kp = kp * np.array([new[0] / size[0], new[1] / size[1]])
    return photo, kp, conf


def _keypoints_file(path: Path | None) -> Path | None:
    """``path`` when it is a JSON file in the puba-13 format (it holds the photo's keypoints)."""
    if path is None or path.suffix.lower() != ".json" or not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return path if isinstance(data, dict) and data.get("format") == PUBA_FORMAT else None


def load_track(path: Path, steps: int | None = None) -> np.ndarray:
    """Wrist trajectories (T, 2, 2) in photo pixels from .npy or .json."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such trajectory file")
    if path.suffix.lower() == ".npy":
        arr = np.load(path)
    elif path.suffix.lower() == ".json":
        data = json.loads(path.read_text())
        arr = data["trajectory"] if isinstance(data, dict) else data
    else:
        raise ValueError(f"{path}: trajectories are .npy or .json")
    arr = np.asarray(arr, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (2, 2) or len(arr) < 2:
        raise ValueError(f"{path}: a trajectory has shape (T, 2, 2) (step, right/left wrist, x/y), "
                         f"got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{path}: the trajectory contains NaN or infinite values")
    if steps is not None and len(arr) not in (steps, steps + 1):
        raise ValueError(f"{path}: {len(arr)} points per wrist, expected {steps} (the length "
                         f"asked for) or {steps + 1}")
    return arr


def load_take(path: Path):
    """The studio take in a --track JSON file (`puba_render.take.Take`), or None."""
    if path.suffix.lower() != ".json":
        return None
    from puba_render.take import read_take
    load_track(path)  # the trajectory's own checks first
    return read_take(json.loads(path.read_text()), str(path))


def _check_inside(points: np.ndarray, size: tuple[int, int], what: str) -> None:
    pts = np.asarray(points).reshape(-1, 2)
    if np.any(pts < 0) or np.any(pts[:, 0] >= size[0]) or np.any(pts[:, 1] >= size[1]):
        raise InputError(f"{what} lie outside the {size[0]}x{size[1]} photo")


# -- frames --------------------------------------------------------------------------------

def _plan(args, photo_size, steps):
    from puba_render.animator import Segment
    if args.reach:
        targets = [np.stack([_point(p, "--reach") for p in args.reach])]
        targets += [np.stack([_point(p, "--then") for p in pair]) for pair in args.then]
        for t in targets:
            _check_inside(t, photo_size, "--reach/--then targets")
        return [Segment("reach", steps, t, label="reach" if i == 0 else f"reach {i + 1}")
                for i, t in enumerate(targets)]
    if args.track is not None:
        take = load_take(args.track)
        if take is not None:
            _check_inside(take.trajectory, photo_size, f"{args.track}: trajectory points")
            return take.plan()
        tr = load_track(args.track, None if args.seconds is None and args.steps is None else steps)
        _check_inside(tr, photo_size, f"{args.track}: trajectory points")
        n = len(tr) - 1 if args.seconds is None and args.steps is None else steps
        return [Segment("track", n, tr, label="track")]
    return [Segment("passive", steps, None, label="passive", relax=args.passive)]


def trajectory_json(photo_kp: np.ndarray, trajectory: np.ndarray, size: tuple[int, int]) -> dict:
    """puba-13 JSON: the photo's keypoints (loadable as input) plus every frame's keypoints
    (T, 13, 2) photo px under "trajectory" (what --save-keypoints writes)."""
    from puba_env.skeleton import KEYPOINT_NAMES
    return {"format": PUBA_FORMAT, "names": list(KEYPOINT_NAMES),
            "image_size": [int(size[0]), int(size[1])],
            "keypoints": np.round(photo_kp, 3).tolist(), "fps": FPS,
            "trajectory": np.round(np.asarray(trajectory), 3).tolist()}


def _save_trajectory(path: Path, photo_kp, trajectory, size) -> None:
    """Write `trajectory_json` to ``path`` (atomically)."""
    data = trajectory_json(photo_kp, trajectory, size)
    tmp = path.with_name(f".{path.name}.part")
    try:
        tmp.write_text(json.dumps(data) + "\n", encoding="utf-8")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


SHEET_FRAMES = 6


def _sheet_picks(total: int) -> set[int]:
    return {int(round(i * (total - 1) / (SHEET_FRAMES - 1))) for i in range(SHEET_FRAMES)}


def write_contact_sheet(path: Path, frames: list[tuple[int, np.ndarray]], fps: float) -> Path:
    """A PNG row of frames, each scaled to at most 256 px tall and labelled with its time."""
    cells = []
    for index, img in frames:
        k = min(1.0, 256.0 / img.shape[0])
        cell = cv2.resize(img, (max(1, round(img.shape[1] * k)), max(1, round(img.shape[0] * k))),
                          interpolation=cv2.INTER_AREA) if k < 1 else img.copy()
        draw.draw_text(cell, f"{index / fps:.2f} s", (4, 4), inplace=True)
        cells.append(cell)
    sheet = draw.grid(cells, len(cells), pad=2, background=(255, 255, 255))
    tmp = path.with_name(f".{path.name}.part.png")
    try:
        if not cv2.imwrite(str(tmp), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_PNG_COMPRESSION, 9]):
            raise OSError(f"{path}: cannot write the contact sheet")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def _decorator(args, names: list[str], to_canonical=None) -> overlays.Overlays:
    return overlays.Overlays(names, skeleton_only=args.skeleton_only, side_by_side=args.side_by_side,
                             to_canonical=to_canonical, trail_frames=TRAIL_FRAMES)


def _animate(animator, args, out: Path, names: list[str]) -> tuple[Path, int, np.ndarray]:
    decorate = _decorator(args, names, animator.to_canonical_targets)
    keypoints: list[np.ndarray] = []
    picks = _sheet_picks(animator.total_steps + 1)
    sheet: list[tuple[int, np.ndarray]] = []

    def frames():
        for f in animator.frames():
            keypoints.append(f.photo_keypoints)
            img = decorate(f)
            if f.index in picks:
                sheet.append((f.index, img))
            yield img

    path = write_video(frames(), out, fps=args.fps)
    if getattr(args, "contact_sheet", None) is not None:
        write_contact_sheet(args.contact_sheet, sheet, FPS)
        print(f"wrote {args.contact_sheet}")
    return path, len(keypoints), np.asarray(keypoints)


def load_mask(path: Path, size: tuple[int, int]) -> np.ndarray:
    """A person mask (H, W) bool from an image file: white (> 127) is the person."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such mask file")
    m = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if m is None:
        raise ValueError(f"{path}: not an image OpenCV can read")
    if (m.shape[1], m.shape[0]) != size and m.shape[1] > size[0] and \
            abs(m.shape[1] / m.shape[0] - size[0] / size[1]) < 0.005 * size[0] / size[1]:
        # The photo was scaled down to MAX_PHOTO_SIDE: its mask goes with it.
        m = cv2.resize(m, size, interpolation=cv2.INTER_AREA)
    if (m.shape[1], m.shape[0]) != size:
        raise ValueError(f"{path}: the mask is {m.shape[1]}x{m.shape[0]} px, the photo {size[0]}x{size[1]}: "
                         "they must be the same size")
    if not (m > 127).any():
        raise ValueError(f"{path}: the mask has no person (no pixel above 127)")
    return m > 127


def _mask(args, photo: np.ndarray) -> np.ndarray | None:
    """The user's --mask for ``photo``, or None."""
    if getattr(args, "mask", None) is None:
        return None
    return load_mask(args.mask, (photo.shape[1], photo.shape[0]))


def _renderer(args, photo: np.ndarray, fit, conf: np.ndarray | None):
    """The photo's renderer for the fitted body, with the user's --mask if given."""
    from puba_render.photo import PhotoAnimator
    return PhotoAnimator.for_fit(photo, fit, conf, _mask(args, photo))


def _demo(args, photo, kp, conf, names) -> int:
    from puba_render.animator import Animator
    from puba_render.demo_scenes import PUSH_END, PUSH_START, demo_scenes
    from puba_render.fit import fit_body
    out_dir = args.out if args.out is not None else Path("puba_demo")
    out_dir.mkdir(parents=True, exist_ok=True)
    fit = fit_body(kp, conf, args.min_confidence)
    renderer = _renderer(args, photo, fit, conf)
    K = KEYPOINT_INDEX
    for scene in demo_scenes(fit.photo_keypoints, photo.shape[1], _steps(args)):
        anim = Animator(photo, kp, scene.plan, fit=fit, renderer=renderer, pushes=scene.pushes,
                        model_path=args.model_path, policy=args.policy,
                        smooth=not args.no_smooth, trust_pickle=args.trust_pickle)
        path, n, traj = _animate(anim, args, out_dir / f"{scene.name}.mp4", names)
        anim.close()
        first = scene.plan[0]
        note = ""
        if scene.pushes:
            thorax = traj[:, K["thorax"]]
            disp = np.linalg.norm(thorax - thorax[PUSH_START], axis=1)
            after = min(len(disp) - 1, PUSH_END + FPS)
            note = (f"; thorax pushed {disp[PUSH_START:after].max():.1f} px, "
                    f"{disp[after]:.1f} px from its place 1 s after the push")
        elif first.kind == "reach":
            err = np.linalg.norm(traj[:, [K["r_wrist"], K["l_wrist"]]] - first.targets, axis=2).mean(1)
            note = (f"; wrist error {err[0]:.1f} px at start, "
                    f"{err[min(len(err) - 1, first.steps)]:.1f} px at the end")
        print(f"{scene.name:8s} {path}  ({n} frames{note})")
    print(f"demo videos in {out_dir.resolve()}")
    return 0


def _one_torch_thread() -> None:
    """Shipped weights load and act without torch; a file without its torch-free mirror
    brings torch in, and then its small per-step networks run on one thread: with several,
    each call pays for waking them (2.4 ms per layer on a busy 2-core machine against 0.3 ms
    for all of a step on one thread)."""
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)
    else:  # read by torch when it is imported
        os.environ.setdefault("OMP_NUM_THREADS", "1")


def _on_sigterm(signum, frame):  # pragma: no cover - exercised in a subprocess test
    # Unwinds through the writers' clean-up (temporary files are removed), then exits.
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> int:
    if argv is not None:
        return _main(argv)
    # Run as the command: once everything is written, skip the interpreter's teardown of
    # torch, numba and MuJoCo, which takes 1-2 s on 2 cores and does nothing for the user.
    signal.signal(signal.SIGTERM, _on_sigterm)
    rc = _main(None)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)


def _main(argv: list[str] | None) -> int:
    args = build_parser().parse_args(argv)
    started = time.perf_counter()
    try:
        check_arguments(args)
        names = overlays.parse(args.overlay)
        _one_torch_thread()
        photo, kp, conf = load_person(args)
        size = (photo.shape[1], photo.shape[0])
        if args.demo:
            return _demo(args, photo, kp, conf, names)
        steps = _steps(args)
        out = args.out if args.out is not None else Path("puba_animation.mp4")
        from puba_render.animate import parse_push
        from puba_render.animator import Animator
        pushes = [parse_push(p) for p in args.push]
        if args.motion is not None:
            path, n, traj, photo_kp = _replay(args, photo, kp, conf, out, names)
        else:
            plan = _plan(args, size, steps)
            world: dict = {}
            take = load_take(args.track) if args.track is not None else None
            if take is not None:
                pushes += take.push_list()
                world = {"dynamics": take.dynamics, "seed": take.seed} if take.dynamics else {}
            if args.dynamics is not None:
                world["dynamics"] = args.dynamics
            from puba_render.fit import fit_body
            fit = fit_body(kp, conf, args.min_confidence)
            animator = Animator(photo, kp, plan, fit=fit, confidence=conf, mask=_mask(args, photo),
                                pushes=pushes, policy=args.policy, model_path=args.model_path,
                                smooth=not args.no_smooth, trust_pickle=args.trust_pickle, **world)
            path, n, traj = _animate(animator, args, out, names)
            animator.close()
            photo_kp = animator.fit.photo_keypoints
        if args.save_keypoints is not None:
            _save_trajectory(args.save_keypoints, photo_kp, traj, size)
    except (PoseFileError, ValueError, FileNotFoundError, ImportError, RuntimeError, OSError) as e:
        print(f"puba-animate: error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {path} ({n} frames, {args.fps:g} fps) in {time.perf_counter() - started:.1f} s")
    if args.save_keypoints is not None:
        print(f"wrote {args.save_keypoints} (keypoints and the {n} x 13 x 2 trajectory)")
    return 0


def _replay(args, photo, kp, conf, out, names):
    """--motion: a canonical sequence replayed on the fitted body, no dynamics."""
    from puba_render.animator import Frame, Segment
    from puba_render.fit import fit_body
    from puba_render.mapping import retarget
    from puba_render.smoothing import PAPER_WINDOW, smooth_keypoints
    from puba_render.transfer import BoneTransfer
    from puba_env.skeleton import FIXED_KEYPOINTS
    fit = fit_body(kp, conf, args.min_confidence)
    photo_seq = load_photo_motion(args.motion, (photo.shape[1], photo.shape[0]))
    if photo_seq is not None:
        # Photo-space keypoints (an animation already made): drawn as they are.
        renderer = _renderer(args, photo, fit, conf)
        seg = Segment("passive", max(1, len(photo_seq) - 1), None, label="motion")
        decorate = _decorator(args, names)

        def drawn():
            for i, pk in enumerate(photo_seq):
                yield decorate(Frame(i, renderer.render(pk), pk, fit.canonical, seg))

        path = write_video(drawn(), out, fps=args.fps)
        return path, len(photo_seq), photo_seq, fit.photo_keypoints
    seq = retarget(load_motion(args.motion), fit.canonical)
    seq = seq + (fit.canonical - seq[0])  # begin exactly in the fitted pose
    if not args.no_smooth and len(seq) > 2:
        seq = smooth_keypoints(seq, PAPER_WINDOW, fixed=FIXED_KEYPOINTS)
    transfer = BoneTransfer(fit.photo_keypoints, fit.canonical)
    renderer = _renderer(args, photo, fit, conf)
    seg = Segment("passive", max(1, len(seq) - 1), None, label="motion")
    traj = [transfer(c) for c in seq]
    decorate = _decorator(args, names)

    def frames():
        for i, (c, pk) in enumerate(zip(seq, traj)):
            yield decorate(Frame(i, renderer.render(pk), pk, c, seg))

    path = write_video(frames(), out, fps=args.fps)
    return path, len(seq), np.asarray(traj), fit.photo_keypoints


if __name__ == "__main__":
    raise SystemExit(main())
