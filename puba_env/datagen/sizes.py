"""How large a `puba-data generate` run may be, checked before it starts.

Without bounds a mistyped `--frames` (say 10**12) has the generator plan tens of millions of
shards and fill memory before it writes one; a run that cannot fit on its disk fails hours
in. The caps and the estimate here refuse both up front, with a message saying why.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from puba_env.dataset import DatasetError, shard_paths

#: Most procedural frames one dataset may ask for; larger sets are several datasets joined
#: with `puba-data link`.
MAX_FRAMES = 100_000_000
#: Most frames per shard: a shard is built in memory before it is written.
MAX_FRAMES_PER_SHARD = 1_000_000
#: Bytes of one written frame: qpos, qvel and action (14 float64 each), keypoints and dx (13 x 2
#: float32 each), the episode id (int64), source, family and split (uint8 each).
FRAME_BYTES = 3 * 14 * 8 + 2 * 13 * 2 * 4 + 8 + 3
#: Frames written per frame asked for: shards end on whole episodes (0.93 measured over 292
#: shards of 20,000 frames, 515 bytes a frame asked for; 1.38 on two shards of 1,000).
WRITTEN_PER_FRAME = 1.1


def check_counts(frames: int, frames_per_shard: int) -> None:
    """Raise `ValueError` for a frame count or shard size over the caps."""
    if frames > MAX_FRAMES:
        raise ValueError(f"frames must be at most {MAX_FRAMES:,} (about "
                         f"{_gb(estimate_bytes(MAX_FRAMES))} on disk), got {frames:,}; make "
                         f"several datasets with other seeds and join them with "
                         f"`puba-data link --data DIR... --out DIR`")
    if frames_per_shard > MAX_FRAMES_PER_SHARD:
        raise ValueError(f"frames_per_shard must be at most {MAX_FRAMES_PER_SHARD:,} (each "
                         f"shard is built in memory), got {frames_per_shard:,}")


def estimate_bytes(frames: int) -> int:
    """About how many bytes the shards of `frames` procedural frames take on disk."""
    return int(frames * WRITTEN_PER_FRAME * FRAME_BYTES)


def check_disk_space(out: str | Path, frames: int, frames_per_shard: int) -> None:
    """Raise `DatasetError` when the shards still to be written into `out` (those a resumed
    run already holds count as written) would not fit in the free space of its disk."""
    out = Path(out)
    todo = max(0, -(-frames // frames_per_shard) - len(shard_paths(out))) if frames else 0
    need = estimate_bytes(min(frames, todo * frames_per_shard))
    probe = out
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    free = shutil.disk_usage(probe).free
    if need > free:
        raise DatasetError(f"{out}: {frames:,} frames need about {_gb(need)} and the disk "
                           f"holding {probe} has {_gb(free)} free; free some space, choose "
                           f"another --out or ask for fewer --frames")


def _gb(n: int) -> str:
    return f"{n / 1e9:.1f} GB" if n >= 1e8 else f"{n / 1e6:.1f} MB"
