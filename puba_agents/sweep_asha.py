"""ASHA early stopping for `puba-sweep` that remembers which trials it stopped.

Tune's ASHA scheduler stops the trials that fall behind at each rung, but once a sweep is
interrupted Tune reports its running trials as ended too, so a trial's state does not tell
a stopped trial from an interrupted one. This scheduler writes the name of each trial it
stops to a file in the sweep's folder; the sweep's tables call exactly those "stopped
early", and every other trial without its final report is left for `--resume`.

Imported only when a sweep asks for ASHA (it imports Ray at once, for the base class).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from ray.tune.schedulers import ASHAScheduler, TrialScheduler

from puba_agents.sweep_trial import FINAL

STOPPED_FILE = "stopped_early.json"


def read_stopped(exp: str | Path) -> set[str]:
    """Names of the trials ASHA stopped in the sweep at `exp`."""
    path = Path(exp) / STOPPED_FILE
    return set(json.loads(path.read_text())) if path.exists() else set()


class RecordingASHA(ASHAScheduler):
    """`ASHAScheduler` that appends the trials it stops to `exp/stopped_early.json`."""

    def __init__(self, exp: str | Path, **kwargs) -> None:
        super().__init__(**kwargs)
        self.record_path = str(Path(exp) / STOPPED_FILE)

    def on_trial_result(self, tune_controller, trial, result):
        decision = super().on_trial_result(tune_controller, trial, result)
        # At the last report (which holds the scores) ASHA says STOP too, as the trial has
        # reached max_t: that one ended by itself.
        if decision == TrialScheduler.STOP and not result.get(FINAL):
            path = Path(self.record_path)
            names = read_stopped(path.parent) | {trial.config["trial"]["name"]}
            tmp = path.with_name(path.name + ".tmp")
            tmp.write_text(json.dumps(sorted(names)))
            os.replace(tmp, path)
        return decision
