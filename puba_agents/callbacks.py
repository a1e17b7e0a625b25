"""Training callbacks that SB3 does not ship in a form PUBA can use.

* `TqdmProgressCallback`: SB3's own `progress_bar=True` needs `rich`, which PUBA does not
  depend on; tqdm is already a dependency.
* `TaskErrorEvalCallback`: SB3's `EvalCallback` records returns and `is_success` only, and
  keeps the model of the highest return; the number PUBA's users care about is the wrist
  error in pixels, so this also collects the final-step `task_error_px` of each evaluation
  episode (logged and saved beside `evaluations.npz`) and keeps the model of the lowest
  mean error. The return also counts the upright, control and alive terms, and on MuJoCo
  physics the Track policy of the highest return (at 200k of 1.5M steps) tracked worse
  than the last one.
* `SaveVecNormalizeCallback`: `EvalCallback` saves `best_model.zip` but not the observation
  statistics that model needs; use it as `callback_on_new_best`.
* `ValueWarmupCallback`: a policy taught by imitation (`puba-distill`) comes with an untrained
  value function, and PPO's first updates on its advantages can undo what it learned;
  this trains the critic alone for a while first.
* `FrozenRunningMeanStd`: observation statistics that no longer update. A fine-tuned policy's
  layers were fitted to its statistics; PPO's `VecNormalize` would move them (by half a
  standard deviation on some inputs within 1M steps), and a frozen actor then sees other
  inputs than it learned on.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.running_mean_std import RunningMeanStd


class TqdmProgressCallback(BaseCallback):
    """A tqdm bar over environment steps."""

    def __init__(self, total: int | None = None) -> None:
        super().__init__()
        self.total = total
        self._bar = None
        self._last = 0

    def _on_training_start(self) -> None:
        from tqdm.auto import tqdm
        total = self.total if self.total is not None else self.locals["total_timesteps"]
        self._last = self.model.num_timesteps
        self._bar = tqdm(total=int(total), initial=0, unit="step", dynamic_ncols=True,
                         mininterval=1.0)

    def _on_step(self) -> bool:
        n = self.model.num_timesteps
        self._bar.update(n - self._last)
        self._last = n
        return True

    def _on_training_end(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


class SaveVecNormalizeCallback(BaseCallback):
    """Save the training env's VecNormalize statistics to `path` when called."""

    def __init__(self, path: str | Path) -> None:
        super().__init__()
        self.path = Path(path)

    def _on_step(self) -> bool:
        vn = self.model.get_vec_normalize_env()
        if vn is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            vn.save(str(self.path))
        return True


class TaskErrorEvalCallback(EvalCallback):
    """`EvalCallback` that also records each evaluation episode's final `task_error_px`.

    The errors go to the logger as `eval/task_error_px` and, when `log_path` is set, to
    `task_errors.npz` (timesteps, errors per episode) next to `evaluations.npz`.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._errors: list[float] = []
        self.evaluations_task_errors: list[list[float]] = []
        self.best_task_error = np.inf
        # The best model is chosen on the wrist error (`_on_step`): SB3's own choice on the
        # return, which saves only above this, never happens.
        self.best_mean_reward = np.inf

    def restore_history(self, upto_timesteps: int) -> None:
        """Continue the files of an earlier segment of the run (when resuming), keeping the
        evaluations made up to `upto_timesteps`."""
        if self.log_path is None:
            return
        ev = Path(self.log_path + ".npz")
        if ev.exists():
            d = np.load(ev)
            keep = d["timesteps"] <= upto_timesteps
            self.evaluations_timesteps = [int(t) for t in d["timesteps"][keep]]
            self.evaluations_results = [list(r) for r in d["results"][keep]]
            self.evaluations_length = [list(r) for r in d["ep_lengths"][keep]]
            if "successes" in d:
                self.evaluations_successes = [list(r) for r in d["successes"][keep]]
        te = Path(self.log_path).parent / "task_errors.npz"
        if te.exists():
            d = np.load(te)
            keep = d["timesteps"] <= upto_timesteps
            self.evaluations_task_errors = [[float(e)] for e in d["mean_errors"][keep]]
            if self.evaluations_task_errors:
                self.best_task_error = min(e[0] for e in self.evaluations_task_errors)

    def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        super()._log_success_callback(locals_, globals_)
        if locals_["done"]:
            err = locals_["info"].get("task_error_px")
            if err is not None:
                self._errors.append(float(err))

    def _on_step(self) -> bool:
        evaluating = self.eval_freq > 0 and self.n_calls % self.eval_freq == 0
        if evaluating:
            self._errors = []
        keep_going = super()._on_step()
        if evaluating and self._errors:
            self.evaluations_task_errors.append(list(self._errors))
            mean_error = float(np.mean(self._errors))
            self.logger.record("eval/task_error_px", mean_error)
            if mean_error < self.best_task_error:
                self.best_task_error = mean_error
                if self.best_model_save_path is not None:
                    self.model.save(str(Path(self.best_model_save_path) / "best_model"))
                if self.callback_on_new_best is not None:  # e.g. its VecNormalize statistics
                    self.callback_on_new_best.on_step()
            if self.verbose >= 1:
                print(f"Final wrist error: {mean_error:.2f} px")
            if self.log_path is not None:
                # Episode counts per evaluation are equal, but means keep the file rectangular
                # even if a user changes n_eval_episodes on resume.
                np.savez(Path(self.log_path).parent / "task_errors.npz",
                         timesteps=np.array(self.evaluations_timesteps[-len(
                             self.evaluations_task_errors):]),
                         mean_errors=np.array([np.mean(e) for e in
                                               self.evaluations_task_errors]))
        return keep_going


class ValueWarmupCallback(BaseCallback):
    """Keep the actor (its layers, action head and log-std) frozen in the updates on the first
    `steps` env steps of this training segment, so that only the value function learns."""

    def __init__(self, steps: int) -> None:
        super().__init__()
        self.steps = int(steps)
        self._until = 0
        self.frozen = False

    def _actor_parameters(self):
        pol = self.model.policy
        params = list(pol.mlp_extractor.policy_net.parameters()) + list(pol.action_net.parameters())
        if isinstance(getattr(pol, "log_std", None), torch.nn.Parameter):
            params.append(pol.log_std)
        if not pol.share_features_extractor:
            params += list(pol.pi_features_extractor.parameters())
        return params

    def _set(self, frozen: bool) -> None:
        for p in self._actor_parameters():
            p.requires_grad_(not frozen)
        self.frozen = frozen

    def _on_training_start(self) -> None:
        self._until = self.model.num_timesteps + self.steps
        if self.steps > 0:
            self._set(True)

    def _on_rollout_start(self) -> None:
        # Checked before a rollout, not per step: the update that follows the rollout ending
        # at `steps` is still the critic's alone.
        if self.frozen and self.model.num_timesteps >= self._until:
            self._set(False)

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        if self.frozen:
            self._set(False)


class FrozenRunningMeanStd(RunningMeanStd):
    """A `RunningMeanStd` whose `update` does nothing (for `VecNormalize.obs_rms`)."""

    @classmethod
    def of(cls, rms: RunningMeanStd) -> "FrozenRunningMeanStd":
        frozen = cls(shape=rms.mean.shape)
        frozen.mean, frozen.var, frozen.count = rms.mean.copy(), rms.var.copy(), rms.count
        return frozen

    def update(self, arr: np.ndarray) -> None:
        return None
