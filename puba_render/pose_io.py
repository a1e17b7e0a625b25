"""Reading and writing the 2D pose of a photo: the default input of photo animation.

A pose detector is optional (see `puba_render.detect`), so the normal way to give PUBA a
person is a keypoint file next to the photo. Accepted JSON layouts:

* COCO-17: a list of 17 ``[x, y]`` or ``[x, y, score]``; the COCO ``"keypoints"`` flat list of
  51 numbers (``x, y, v`` with v = 0 meaning "not labelled"), on its own, inside an object, or
  in a COCO annotation file (``"annotations"``, one person chosen by ``person``);
* OpenPose BODY_25: ``{"people": [{"pose_keypoints_2d": [75 numbers]}]}``;
* PUBA's own: ``{"format": "puba-13", "names": [...], "keypoints": [[x, y], ...]}`` (13 points,
  in any order when ``names`` is given), written by `save_keypoints`.

All are converted to the 13 keypoints of `puba_env.skeleton` in photo pixels. Every problem is
reported as a `PoseFileError` naming the file and the reason.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from puba_env.skeleton import COCO17_INDEX, KEYPOINT_INDEX, KEYPOINT_NAMES, NUM_KEYPOINTS, from_coco17

PUBA_FORMAT = "puba-13"

COCO17_NAMES: tuple[str, ...] = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hip", "right_hip",
    "left_knee", "right_knee", "left_ankle", "right_ankle",
)

#: BODY_25 index of each COCO-17 joint (BODY_25: 0 Nose, 1 Neck, 2-4 right arm, 5-7 left arm,
#: 8 MidHip, 9 RHip, 12 LHip, 15 REye, 16 LEye, 17 REar, 18 LEar).
BODY25_TO_COCO17: tuple[int, ...] = (0, 16, 15, 18, 17, 5, 2, 6, 3, 7, 4, 12, 9, 13, 10, 14, 11)
BODY25_NECK = 1
BODY25_MIDHIP = 8

# COCO joints our 13 keypoints need; eyes and ears only help to place the head top.
_REQUIRED_COCO = (5, 6, 7, 8, 9, 10, 11, 12)
_FACE_COCO = (1, 2, 3, 4)


class PoseFileError(ValueError):
    """A keypoint file that cannot be used; the message names the file and the reason."""

    def __init__(self, path: str | os.PathLike, reason: str) -> None:
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{path}: {reason}")


def _num_list(values: Any, path: Path, what: str) -> np.ndarray:
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise PoseFileError(path, f"{what} must contain only numbers") from None
    return arr


def _coco_from_array(arr: np.ndarray, path: Path, what: str) -> tuple[np.ndarray, np.ndarray]:
    """(17, 2) points and (17,) presence scores from a flat 51-list or a (17, 2|3) array."""
    if arr.ndim == 1:
        if arr.size != 51:
            raise PoseFileError(path, f"{what}: a flat COCO keypoint list has 51 numbers, got {arr.size}")
        arr = arr.reshape(17, 3)
    if arr.ndim != 2 or arr.shape[0] != 17 or arr.shape[1] not in (2, 3):
        raise PoseFileError(path, f"{what}: expected 17 COCO keypoints of [x, y(, score)], got shape {arr.shape}")
    score = arr[:, 2] if arr.shape[1] == 3 else np.ones(17)
    return arr[:, :2], score


def _coco_to_ours(xy: np.ndarray, score: np.ndarray, path: Path, min_score: float) -> np.ndarray:
    present = score > min_score
    missing = [COCO17_NAMES[i] for i in _REQUIRED_COCO if not present[i]]
    face = [i for i in _FACE_COCO if present[i]]
    if not present[0] and not face:
        missing.append("nose (or any eye/ear)")
    if missing:
        raise PoseFileError(path, f"missing keypoints (score <= {min_score}): {', '.join(missing)}")
    _check_finite_coco(xy, present, path)
    xy = xy.copy()
    # from_coco17 places the head top above the mean of the four eyes and ears; a missing one is
    # replaced by the mean of those present (so the mean is theirs), or by the nose.
    face_centre = xy[face].mean(axis=0) if face else xy[0]
    for i in _FACE_COCO:
        if not present[i]:
            xy[i] = face_centre
    if not present[0]:
        xy[0] = face_centre
    return from_coco17(xy)


def _coco_to_ours_partial(xy: np.ndarray, score: np.ndarray, min_score: float, path: Path
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Our 13 keypoints (NaN where COCO lacks what they are made of) and a confidence each;
    NaN or infinite values of a joint the file gives are refused."""
    _check_scores(score, COCO17_NAMES, path)
    present = score > min_score
    _check_finite_coco(xy, present, path)
    out = np.full((NUM_KEYPOINTS, 2), np.nan)
    conf = np.zeros(NUM_KEYPOINTS)
    for ours, coco in enumerate(COCO17_INDEX):
        if coco >= 0 and present[coco]:
            out[ours], conf[ours] = xy[coco], score[coco]
    K = KEYPOINT_INDEX

    def mid(a: int, b: int, ours: str) -> None:
        if present[a] and present[b]:
            out[K[ours]] = 0.5 * (xy[a] + xy[b])
            conf[K[ours]] = min(score[a], score[b])

    mid(11, 12, "hip")
    mid(5, 6, "thorax")
    if conf[K["hip"]] > 0 and conf[K["thorax"]] > 0:
        out[K["spine"]] = 0.5 * (out[K["hip"]] + out[K["thorax"]])
        conf[K["spine"]] = min(conf[K["hip"]], conf[K["thorax"]])
    face = [i for i in _FACE_COCO if present[i]]
    if (face or present[0]) and conf[K["thorax"]] > 0:
        centre = xy[face].mean(axis=0) if face else xy[0]
        # As from_coco17: above the face centre along the torso axis; without hips, straight up
        # by the typical face-centre-to-head-top distance relative to the shoulder width.
        if conf[K["hip"]] > 0:
            up = out[K["thorax"]] - out[K["hip"]]
            out[K["head"]] = centre + 0.18 * up
        else:
            # Without hips, "up" is thorax to face; the face centre sits about 150 mm above the
            # thorax and 88 mm below the head top (Human3.6M proportions).
            out[K["head"]] = centre + 0.6 * (centre - out[K["thorax"]])
        conf[K["head"]] = max(score[i] for i in (face or [0]))
    conf = np.where(np.all(np.isfinite(out), axis=1), conf, 0.0)
    return out, np.clip(conf, 0.0, 1.0)


def _check_finite_coco(xy: np.ndarray, present: np.ndarray, path: Path) -> None:
    """Refuse NaN or infinite coordinates of the COCO joints the file marks as present: a
    joint is missing by its score (0), not by a number that is not one."""
    bad = [COCO17_NAMES[i] for i in range(17) if present[i] and not np.all(np.isfinite(xy[i]))]
    if bad:
        raise PoseFileError(path, f"keypoints with NaN or infinite values: {', '.join(bad)}")


def _check_scores(score: np.ndarray, names: Sequence[str], path: Path) -> None:
    bad = [names[i] for i in range(len(score)) if not np.isfinite(score[i])]
    if bad:
        raise PoseFileError(path, f"NaN or infinite scores: {', '.join(bad)}")


def _from_body25(values: Any, path: Path, min_score: float) -> np.ndarray:
    arr = _num_list(values, path, "pose_keypoints_2d")
    if arr.ndim != 1 or arr.size != 75:
        raise PoseFileError(
            path, f"pose_keypoints_2d must be the BODY_25 flat list of 75 numbers, got {arr.size}"
            + (" (54 numbers is the COCO-18 model, which is not supported)" if arr.size == 54 else "")
        )
    b = arr.reshape(25, 3)
    _check_body25_extras(b, path, min_score)
    coco = b[list(BODY25_TO_COCO17)]
    _check_scores(coco[:, 2], COCO17_NAMES, path)
    ours = _coco_to_ours(coco[:, :2], coco[:, 2], path, min_score)
    # BODY_25 has a mid-hip and a neck of its own; they beat the midpoints COCO forces on us.
    hip, thorax = KEYPOINT_INDEX["hip"], KEYPOINT_INDEX["thorax"]
    if b[BODY25_MIDHIP, 2] > min_score:
        ours[hip] = b[BODY25_MIDHIP, :2]
    if b[BODY25_NECK, 2] > min_score:
        ours[thorax] = b[BODY25_NECK, :2]
    ours[KEYPOINT_INDEX["spine"]] = 0.5 * (ours[hip] + ours[thorax])
    return ours


def _check_body25_extras(b: np.ndarray, path: Path, min_score: float) -> None:
    """The BODY_25 neck and mid-hip, which COCO lacks: finite where given."""
    for j, name in ((BODY25_NECK, "Neck"), (BODY25_MIDHIP, "MidHip")):
        if not np.isfinite(b[j, 2]):
            raise PoseFileError(path, f"NaN or infinite scores: {name}")
        if b[j, 2] > min_score and not np.all(np.isfinite(b[j, :2])):
            raise PoseFileError(path, f"keypoints with NaN or infinite values: {name}")


def _puba_order(data: dict, path: Path) -> np.ndarray:
    """For each of our keypoints, its row in a puba-13 file (whose ``names`` may list them in
    another order)."""
    names = data.get("names")
    if names is None:
        return np.arange(NUM_KEYPOINTS)
    if not isinstance(names, list) or sorted(map(str, names)) != sorted(KEYPOINT_NAMES):
        raise PoseFileError(path, f"names must be the {NUM_KEYPOINTS} keypoint names {list(KEYPOINT_NAMES)}")
    order = np.empty(NUM_KEYPOINTS, int)
    for i, n in enumerate(names):
        order[KEYPOINT_INDEX[n]] = i
    return order


def _from_puba(data: dict, path: Path) -> np.ndarray:
    arr = _num_list(data.get("keypoints"), path, "keypoints")
    if arr.shape != (NUM_KEYPOINTS, 2):
        raise PoseFileError(path, f"a {PUBA_FORMAT} file holds {NUM_KEYPOINTS} [x, y] keypoints, got shape {arr.shape}")
    return arr[_puba_order(data, path)]


def _raw_pose(data: Any, path: Path, person: int) -> tuple[str, Any]:
    """The pose in a parsed JSON file, undigested: ("puba", (13, 2)), ("coco", (xy, score)) or
    ("body25", (25, 3))."""
    if isinstance(data, dict):
        if data.get("format") == PUBA_FORMAT:
            return "puba", data
        if "format" in data and data["format"] != PUBA_FORMAT:
            raise PoseFileError(path, f"unknown format {data['format']!r} (expected {PUBA_FORMAT!r})")
        if "people" in data:
            people = data["people"]
            if not isinstance(people, list) or not people:
                raise PoseFileError(path, "the OpenPose file lists no people")
            if not 0 <= person < len(people):
                raise PoseFileError(path, f"person {person} requested but the file lists {len(people)}")
            p = people[person]
            if not isinstance(p, dict) or "pose_keypoints_2d" not in p:
                raise PoseFileError(path, "an OpenPose person needs 'pose_keypoints_2d' (BODY_25)")
            arr = _num_list(p["pose_keypoints_2d"], path, "pose_keypoints_2d")
            if arr.ndim != 1 or arr.size != 75:
                raise PoseFileError(
                    path, f"pose_keypoints_2d must be the BODY_25 flat list of 75 numbers, got {arr.size}"
                    + (" (54 numbers is the COCO-18 model, which is not supported)" if arr.size == 54 else ""))
            return "body25", arr.reshape(25, 3)
        if "annotations" in data:
            anns = [a for a in data["annotations"] if isinstance(a, dict) and "keypoints" in a]
            if not anns:
                raise PoseFileError(path, "the COCO file has no annotation with 'keypoints'")
            if not 0 <= person < len(anns):
                raise PoseFileError(path, f"person {person} requested but the file has {len(anns)} annotations")
            data = anns[person]
        if "keypoints" in data:
            arr = _num_list(data["keypoints"], path, "keypoints")
            if arr.shape == (NUM_KEYPOINTS, 2):
                raise PoseFileError(path, f"13 keypoints without \"format\": \"{PUBA_FORMAT}\" are ambiguous; add it")
            return "coco", _coco_from_array(arr, path, "keypoints")
        raise PoseFileError(path, "no keypoints found (expected 'keypoints', 'people' or 'annotations')")
    if isinstance(data, list):
        arr = _num_list(data, path, "the keypoint list")
        return "coco", _coco_from_array(arr, path, "the keypoint list")
    raise PoseFileError(path, f"expected a JSON object or list, got {type(data).__name__}")


def parse_pose(data: Any, path: str | os.PathLike = "<data>", person: int = 0,
               min_score: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(keypoints (13, 2) with NaN rows for missing joints, confidence (13,) in [0, 1]) from
    parsed JSON in any accepted layout. Joints with a score <= ``min_score`` count as missing;
    puba-13 files may write ``null`` for a missing joint and hold a ``"confidence"`` list."""
    path = Path(path)
    kind, raw = _raw_pose(data, path, person)
    if kind == "puba":
        rows = raw.get("keypoints")
        null = np.zeros(NUM_KEYPOINTS, bool)
        if isinstance(rows, list):
            null = np.array([r is None for r in rows])
            rows = [[np.nan, np.nan] if r is None else r for r in rows]
        kp = _from_puba({**raw, "keypoints": rows}, path)  # (checks the shape and names)
        order = _puba_order(raw, path)
        null = null[order]
        # A missing joint is written null; NaN or Infinity (which Python's JSON reads) is a
        # broken file, not a missing joint.
        broken = [KEYPOINT_NAMES[i] for i in range(NUM_KEYPOINTS)
                  if not null[i] and not np.all(np.isfinite(kp[i]))]
        if broken:
            raise PoseFileError(path, f"keypoints with NaN or infinite values: {', '.join(broken)} "
                                "(write null for a missing joint)")
        conf = _num_list(raw.get("confidence", np.ones(NUM_KEYPOINTS)), path, "confidence")
        if conf.shape != (NUM_KEYPOINTS,):
            raise PoseFileError(path, f"confidence must list {NUM_KEYPOINTS} numbers")
        conf = conf[order]
        _check_scores(conf, KEYPOINT_NAMES, path)
        bad = null | (conf <= min_score)
        kp[bad] = np.nan
        return kp, np.where(bad, 0.0, np.clip(conf, 0.0, 1.0))
    if kind == "body25":
        b = raw
        _check_body25_extras(b, path, min_score)
        coco = b[list(BODY25_TO_COCO17)]
        kp, conf = _coco_to_ours_partial(coco[:, :2], coco[:, 2], min_score, path)
        hip, thorax, spine = KEYPOINT_INDEX["hip"], KEYPOINT_INDEX["thorax"], KEYPOINT_INDEX["spine"]
        for i, j in ((hip, BODY25_MIDHIP), (thorax, BODY25_NECK)):
            if b[j, 2] > min_score:
                kp[i], conf[i] = b[j, :2], min(1.0, b[j, 2])
        if conf[hip] > 0 and conf[thorax] > 0:
            kp[spine], conf[spine] = 0.5 * (kp[hip] + kp[thorax]), min(conf[hip], conf[thorax])
        return kp, conf
    xy, score = raw
    _check_scores(score, COCO17_NAMES, path)  # (before the clip below turns inf into 1)
    # COCO visibility flags (0 unlabelled, 1 labelled but hidden, 2 visible) read as scores.
    return _coco_to_ours_partial(xy, np.minimum(score, 1.0), min_score, path)


def parse_keypoints(data: Any, path: str | os.PathLike = "<data>", person: int = 0, min_score: float = 0.0) -> np.ndarray:
    """Keypoints (13, 2) from already-parsed JSON ``data`` in any accepted layout; every joint
    must be there (`parse_pose` is the variant that allows missing ones)."""
    path = Path(path)
    kind, raw = _raw_pose(data, path, person)
    if kind == "puba":
        return _from_puba(raw, path)
    if kind == "body25":
        return _from_body25(raw.reshape(-1), path, min_score)
    xy, score = raw
    _check_scores(score, COCO17_NAMES, path)
    return _coco_to_ours(xy, score, path, min_score)


def check_keypoints(
    keypoints: np.ndarray,
    image_size: tuple[int, int] | None = None,
    path: str | os.PathLike = "<keypoints>",
) -> np.ndarray:
    """Validate (13, 2) keypoints: finite, and inside ``image_size`` = (width, height) if given."""
    kp = np.asarray(keypoints, dtype=np.float64)
    if kp.shape != (NUM_KEYPOINTS, 2):
        raise PoseFileError(path, f"expected {NUM_KEYPOINTS} keypoints of shape (13, 2), got {kp.shape}")
    bad = [KEYPOINT_NAMES[i] for i in range(NUM_KEYPOINTS) if not np.all(np.isfinite(kp[i]))]
    if bad:
        raise PoseFileError(path, f"keypoints with NaN or infinite values: {', '.join(bad)}")
    if image_size is not None:
        w, h = image_size
        outside = [
            f"{KEYPOINT_NAMES[i]} ({kp[i, 0]:.1f}, {kp[i, 1]:.1f})"
            for i in range(NUM_KEYPOINTS)
            if not (0 <= kp[i, 0] <= w and 0 <= kp[i, 1] <= h)
        ]
        if outside:
            raise PoseFileError(path, f"keypoints outside the {w}x{h} image: {', '.join(outside)}")
    return kp


def load_pose(
    path: str | os.PathLike,
    image_size: tuple[int, int] | None = None,
    person: int = 0,
    min_score: float = 0.0,
    margin: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """(keypoints (13, 2), NaN rows where missing; confidence (13,)) from a JSON file.

    Unlike `load_keypoints`, joints may be missing (score <= ``min_score``, unlabelled or
    null) and may lie outside the photo (a portrait cropped above the hips), up to ``margin``
    times the image size beyond its edges; further out is refused as a likely mistake.
    """
    path = Path(path)
    data = _read_json(path)
    kp, conf = parse_pose(data, path, person=person, min_score=min_score)
    if image_size is not None:
        w, h = image_size
        far = [f"{KEYPOINT_NAMES[i]} ({kp[i, 0]:.1f}, {kp[i, 1]:.1f})" for i in range(NUM_KEYPOINTS)
               if np.all(np.isfinite(kp[i])) and not (-margin * w <= kp[i, 0] <= (1 + margin) * w
                                                      and -margin * h <= kp[i, 1] <= (1 + margin) * h)]
        if far:
            raise PoseFileError(path, f"keypoints far outside the {w}x{h} image: {', '.join(far)}")
    if not np.any(conf > 0):
        raise PoseFileError(path, "no usable keypoints")
    return kp, conf


def _read_json(path: Path) -> Any:
    if not path.is_file():
        raise PoseFileError(path, "no such keypoint file")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise PoseFileError(path, f"cannot read the file ({e})") from None
    try:
        # Python's json accepts NaN and Infinity; they are rejected below with a clear reason.
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise PoseFileError(path, f"not valid JSON ({e.msg} at line {e.lineno}, column {e.colno})") from None


def load_keypoints(
    path: str | os.PathLike,
    image_size: tuple[int, int] | None = None,
    person: int = 0,
    min_score: float = 0.0,
) -> np.ndarray:
    """Keypoints (13, 2) in photo pixels from a JSON file (see the module docstring).

    ``image_size`` = (width, height) rejects points outside the photo; ``person`` picks one
    person in multi-person files; points with a score <= ``min_score`` count as missing.
    """
    path = Path(path)
    kp = parse_keypoints(_read_json(path), path, person=person, min_score=min_score)
    return check_keypoints(kp, image_size, path)


def save_keypoints(
    path: str | os.PathLike,
    keypoints: np.ndarray,
    image_size: tuple[int, int] | None = None,
) -> Path:
    """Write (13, 2) keypoints in the puba-13 format; ``image_size`` = (width, height) is recorded."""
    path = Path(path)
    kp = check_keypoints(keypoints, image_size, path)
    data: dict[str, Any] = {
        "format": PUBA_FORMAT,
        "names": list(KEYPOINT_NAMES),
        "keypoints": [[round(float(x), 4), round(float(y), 4)] for x, y in kp],
    }
    if image_size is not None:
        data["image_size"] = [int(image_size[0]), int(image_size[1])]
    tmp = path.with_name(f".{path.name}.part")
    try:
        tmp.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def keypoints_to_coco17(keypoints: np.ndarray) -> list[list[float]]:
    """The COCO-17 joints our keypoints hold directly, as [x, y, v] rows (v = 0 where COCO has a
    joint we do not: eyes, ears, legs); handy for writing test fixtures."""
    kp = np.asarray(keypoints, dtype=np.float64)
    rows = [[0.0, 0.0, 0.0] for _ in range(17)]
    pairs: Sequence[tuple[int, str]] = (
        (0, "nose"), (5, "l_shoulder"), (6, "r_shoulder"), (7, "l_elbow"), (8, "r_elbow"),
        (9, "l_wrist"), (10, "r_wrist"), (11, "l_hip"), (12, "r_hip"),
    )
    for c, name in pairs:
        x, y = kp[KEYPOINT_INDEX[name]]
        rows[c] = [float(x), float(y), 2.0]
    return rows


__all__ = [
    "PoseFileError", "load_keypoints", "load_pose", "parse_pose", "save_keypoints", "parse_keypoints", "check_keypoints",
    "keypoints_to_coco17", "COCO17_NAMES", "BODY25_TO_COCO17", "PUBA_FORMAT",
]
