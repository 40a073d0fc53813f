"""A training its study may stop early: Optuna's median pruner asked after each validation.

`tune` writes `prune.json` into a trial's training directory before its run starts: the pruner's
settings and the validation curves of the study's completed trials. The training (`rl.train`)
reads it and, after each validation, reports the score to a trial of an in-memory study holding
those completed trials and asks Optuna's `MedianPruner` whether to stop. The completed trials are
the only ones the median pruner judges by, and none completes while the batch trains, so the
worker's answer is the one the coordinator's study would give: the decision is Optuna's, only the
data travels, and the worker needs no access to the study's storage (a file in the run directory
reaches a Ray worker as the run's other files do).

```json
{"format": 1, "startup_trials": 5, "warmup_steps": 19,
 "completed": [{"value": 64.5, "curve": {"9": 41.2, "19": 55.0, "29": 60.1, "39": 62.3, "49": 64.5}}]}
```

Curve steps are 0-based iterations (the step of `train/validation/reduction`). A NaN score (every
validation fall flagged) is not reported, as `tune` leaves NaN points out of a trial's curve.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ballbot_lab.core.errors import UserError

RULE = "prune.json"


@dataclass(frozen=True)
class PruneRule:
    """The median pruner's settings and the completed trials' (objective, curve {step: value})."""

    startup_trials: int
    warmup_steps: int
    completed: tuple[tuple[float, Mapping[int, float]], ...] = ()

    def to_json(self) -> dict[str, Any]:
        return {
            "format": 1,
            "startup_trials": self.startup_trials,
            "warmup_steps": self.warmup_steps,
            "completed": [
                {"value": value, "curve": {str(step): v for step, v in sorted(curve.items())}}
                for value, curve in self.completed
            ],
        }


def write_rule(rule: PruneRule, train_dir: Path) -> None:
    """`rule` into `train_dir` (created), replacing an earlier trial's; atomically."""
    train_dir.mkdir(parents=True, exist_ok=True)
    tmp = train_dir / (RULE + ".tmp")
    tmp.write_text(json.dumps(rule.to_json(), separators=(",", ":")))
    os.replace(tmp, train_dir / RULE)


def read_rule(train_dir: Path) -> PruneRule | None:
    """The rule in `train_dir`, None without one; UserError for a file that is not one."""
    path = train_dir / RULE
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
        completed = tuple(
            (float(t["value"]), {int(step): float(v) for step, v in t["curve"].items()}) for t in data["completed"]
        )
        rule = PruneRule(int(data["startup_trials"]), int(data["warmup_steps"]), completed)
    except (OSError, UnicodeDecodeError, ValueError, TypeError, KeyError, AttributeError) as exc:
        raise UserError(f"{path} is not a pruning rule ({type(exc).__name__}: {exc}): delete it") from None
    if data.get("format") != 1 or rule.startup_trials < 0 or rule.warmup_steps < 0:
        raise UserError(f"{path} is not a pruning rule of this version: delete it")
    return rule


class Pruner:
    """Asks Optuna's median pruner, with `rule`'s completed trials, after each validation."""

    def __init__(self, rule: PruneRule):
        import optuna

        optuna.logging.set_verbosity(optuna.logging.WARNING)
        pruner = optuna.pruners.MedianPruner(n_startup_trials=rule.startup_trials, n_warmup_steps=rule.warmup_steps)
        self._study = optuna.create_study(direction="maximize", pruner=pruner)
        self._study.add_trials(
            [
                optuna.trial.create_trial(
                    state=optuna.trial.TrialState.COMPLETE, value=value, intermediate_values=dict(curve)
                )
                for value, curve in rule.completed
            ]
        )
        self._trial = self._study.ask()

    def should_stop(self, step: int, score: float) -> bool:
        """Report `score` at curve step `step`; True where the median pruner would stop the trial."""
        if not math.isfinite(score):
            return False
        self._trial.report(score, step)
        return self._trial.should_prune()


def rule_from(startup_trials: int, warmup_steps: int, trials: Sequence[Any]) -> PruneRule:
    """The rule for a study's next trials: its COMPLETE trials (Optuna `FrozenTrial`s) with their
    values and intermediate values, the only ones the median pruner judges by."""
    import optuna

    done = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE and t.value is not None]
    return PruneRule(startup_trials, warmup_steps, tuple((float(t.value), dict(t.intermediate_values)) for t in done))
