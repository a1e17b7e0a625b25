"""Human3.6M 3D poses (the common `data_3d_h36m.npz`) to PUBA keypoint clips.

The paper trains on Human3.6M upper-body motion from a few action classes. The widely used
preprocessed file stores `positions_3d` as a pickled dict {subject: {action: (N, 32, 3)}} in
metres, z up, at 50 FPS. This module reads it, keeps the chosen subjects and action classes,
reduces the 32 raw joints to the standard 17 and those to our 13 keypoints.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from puba_env.mocap.clip import MocapClip, MocapError
from puba_env.skeleton import from_h36m17

#: Frame rate of the Human3.6M 3D poses.
H36M_FPS: float = 50.0

#: The 17 standard joints among the 32 raw ones (the 15 static or duplicate joints dropped:
#: toes, sites, the second pelvis, the clavicles and the hand/finger joints).
H36M32_TO_17: tuple[int, ...] = (0, 1, 2, 3, 6, 7, 8, 12, 13, 14, 15, 17, 18, 19, 25, 26, 27)

#: The action classes the paper uses: upper-body motion while standing.
DEFAULT_ACTIONS: tuple[str, ...] = ("Directions", "Discussion", "Greeting", "Posing",
                                    "TakingPhoto")

# Subjects disagree on some class names ("Photo" vs "TakingPhoto" for S1).
_ALIASES = {"photo": "TakingPhoto", "takingphoto": "TakingPhoto",
            "walkdog": "WalkDog", "walkingdog": "WalkDog",
            "walktogether": "WalkTogether", "walkingtogether": "WalkTogether"}


def action_class(action: str) -> str:
    """Class of a Human3.6M action name: its first word, aliases unified
    ("Directions 1" -> "Directions", "Photo 1" -> "TakingPhoto")."""
    words = str(action).split()
    first = words[0] if words else str(action)
    return _ALIASES.get(first.lower(), first)


def _subject_key(name: str) -> tuple[int, str]:
    m = re.search(r"\d+", name)
    return (int(m.group()) if m else -1, name)


def _clip_positions(arr: object, where: str) -> np.ndarray:
    try:
        a = np.asarray(arr, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MocapError(f"{where}: not a numeric array: {exc}") from exc
    if a.ndim != 3 or a.shape[1] not in (32, 17) or a.shape[2] != 3:
        raise MocapError(f"{where}: expected (N, 32, 3) or (N, 17, 3) joints, got {a.shape}")
    if a.shape[0] == 0:
        raise MocapError(f"{where}: zero frames")
    if not np.all(np.isfinite(a)):
        raise MocapError(f"{where}: NaN or infinite positions")
    if a.shape[1] == 32:
        a = a[:, H36M32_TO_17]
    return from_h36m17(a)


def load_h36m_npz(path: str | Path, subjects: Iterable[str] | None = None,
                  actions: Iterable[str] | None = DEFAULT_ACTIONS) -> list[MocapClip]:
    """Clips of the chosen subjects (None: all) and action classes (None: all).

    `positions_3d` may be the usual {subject: {action: (N, 32 or 17, 3)}} dict or a single
    (N, 32 or 17, 3) array (one clip named after the file, kept whatever `actions` says).
    Clips are ordered by subject number, then action name; names are "S1_Directions_1".
    """
    path = Path(path)
    fname = str(path)
    try:
        archive = np.load(path, allow_pickle=True)
    except Exception as exc:  # numpy raises OSError, ValueError, pickle errors, ...
        raise MocapError(f"{fname}: cannot read: {exc}") from exc
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise MocapError(f"{fname}: not an .npz archive")
    with archive:
        if "positions_3d" not in archive.files:
            raise MocapError(f"{fname}: positions_3d missing (arrays: "
                             f"{', '.join(archive.files) or 'none'})")
        try:
            data = archive["positions_3d"]
        except Exception as exc:
            raise MocapError(f"{fname}: cannot read positions_3d: {exc}") from exc
    if data.dtype == object and data.shape == ():
        data = data.item()

    if isinstance(data, np.ndarray) and data.dtype != object:
        return [MocapClip(name=path.stem, fps=H36M_FPS,
                          positions=_clip_positions(data, f"{fname}: positions_3d"),
                          source=fname, action=None)]
    if not isinstance(data, Mapping):
        raise MocapError(f"{fname}: positions_3d must be a dict {{subject: {{action: array}}}} "
                         f"or an array, got {type(data).__name__}")

    if subjects is None:
        chosen = sorted((str(s) for s in data), key=_subject_key)
    else:
        chosen = [str(s) for s in subjects]
        missing = [s for s in chosen if s not in data]
        if missing:
            raise MocapError(f"{fname}: subjects {', '.join(missing)} not in file (has "
                             f"{', '.join(sorted(map(str, data), key=_subject_key))})")
    wanted = None if actions is None else {action_class(a).lower() for a in actions}

    clips = []
    for subject in chosen:
        per_action = data[subject]
        if not isinstance(per_action, Mapping):
            raise MocapError(f"{fname}: positions_3d[{subject!r}] must be a dict of actions, "
                             f"got {type(per_action).__name__}")
        for action in sorted(per_action, key=str):
            cls = action_class(action)
            if wanted is not None and cls.lower() not in wanted:
                continue
            where = f"{fname}: {subject}/{action}"
            clips.append(MocapClip(
                name=f"{subject}_{action}".replace(" ", "_"), fps=H36M_FPS,
                positions=_clip_positions(per_action[action], where), source=fname,
                action=cls))
    return clips
