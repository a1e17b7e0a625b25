"""Where a training run keeps its files: the VecNormalize statistics beside a model zip.

Shared by the trainer, the evaluation and the exporter, which read each other's runs.
"""

from __future__ import annotations

import re
from pathlib import Path


def vecnormalize_for(checkpoint: Path) -> Path:
    """The VecNormalize file saved next to a model zip by this trainer or CheckpointCallback."""
    m = re.fullmatch(r"(.*)_(\d+)_steps\.zip", checkpoint.name)
    candidates = []
    if m:
        candidates.append(checkpoint.with_name(f"{m.group(1)}_vecnormalize_{m.group(2)}_steps.pkl"))
    candidates.append(checkpoint.with_name("vecnormalize.pkl"))
    candidates.append(checkpoint.with_suffix("").with_name(checkpoint.stem + "_vecnormalize.pkl"))
    for c in candidates:
        if c.exists():
            return c
    raise FileNotFoundError(f"no VecNormalize statistics next to {checkpoint} (looked for "
                            f"{', '.join(c.name for c in candidates)})")
