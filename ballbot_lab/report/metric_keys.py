"""Every metric key the jobs store (table `metrics`: run, key, step, value), with its unit and what
`step` counts for it; `docs/metrics.md` prints this list (a test checks they agree) and `export`
writes the unit beside each row.

A pattern's `<placeholder>` stands for one path segment: `<test>` an arm configuration, `<metric>`
one of the five chapter 3 metrics, `<p>` a grid pose, `<c>` a cluster, `<term>` / `<name>` a reward
term or loss name. A chapter 4 multi-policy run stores each cluster's training under
`train/cluster_<c>/...` with the keys of `train/...`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from ballbot_lab.humanoid.metrics import METRICS
from ballbot_lab.humanoid.spec import ARM_CONFIGURATIONS


@dataclass(frozen=True)
class MetricKey:
    """One stored key (or family of keys): its unit, what its step counts and what it measures."""

    pattern: str
    unit: str
    """"1" for a pure number (a reward, a loss), "fraction" for a share in [0, 1], "count" for a
    number of things counted (falls, episodes, poses)."""
    step: str
    meaning: str
    kinds: str
    """The run kinds that write it."""

    def doc_row(self) -> str:
        """Its row of the tables in docs/metrics.md."""
        cells = (f"`{self.pattern}`", self.unit, self.step, self.meaning, self.kinds)
        return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"


_ITER = "iteration (0-based)"
_FALL = "test fall i (its start drawn from (eval.seed, i))"
_EPISODE = "episode (its start drawn from (seed, episode))"
_ALL_HUMANOID = "freefall, policy, ch4_policy"
_TRAINED = "policy, ch4_policy, balance"

METRIC_KEYS: tuple[MetricKey, ...] = (
    # every run
    MetricKey("sim_steps", "steps", "0", "physics steps the job counted (0 where it does not count them)", "all"),
    # chapter 3 free falls
    MetricKey("episodes", "count", "0", "free falls run", "freefall"),
    MetricKey("flagged_episodes", "count", "0", "falls flagged (NaN, MuJoCo warning), not in the metrics", "freefall"),
    MetricKey("<metric>", "N", "0", "the five chapter 3 metrics over the unflagged falls (above)", "freefall"),
    # rsl-rl training (rl/train.py)
    MetricKey("train/reward/mean", "1", _ITER, "reward per robot and control step, mean over the iteration", _TRAINED),
    MetricKey("train/reward/<term>", "1", _ITER, "one weighted reward term per robot and control step", _TRAINED),
    MetricKey("train/episode/return", "1", _ITER, "mean return of the episodes that ended in the iteration", _TRAINED),
    MetricKey("train/episode/length", "control steps", _ITER, "their mean length", _TRAINED),
    MetricKey("train/episode/count", "count", _ITER, "episodes that ended in the iteration", _TRAINED),
    MetricKey(
        "train/episode/max_fz",
        "N",
        _ITER,
        "their mean largest floor F_z (unflagged)",
        "policy, ch4_policy",
    ),
    MetricKey("train/episode/flagged", "count", _ITER, "of them, flagged (NaN or MuJoCo warning)", _TRAINED),
    MetricKey("train/episode/time_outs", "count", _ITER, "of them, ended by the time limit", _TRAINED),
    MetricKey("train/episode/fell", "count", _ITER, "of them, ended by a tilt past max_tilt_deg", "balance"),
    MetricKey("train/episode/saturated", "count", _ITER, "of them, ended by an action at its limit", "balance"),
    MetricKey("train/time/collection_s", "s", _ITER, "wall time of the rollout (simulation and policy)", _TRAINED),
    MetricKey("train/time/learning_s", "s", _ITER, "wall time of the PPO update", _TRAINED),
    MetricKey("train/learning_rate", "1", _ITER, "the PPO update's learning rate", _TRAINED),
    MetricKey("train/loss/<name>", "1", _ITER, "rsl-rl's losses: value, surrogate, entropy", _TRAINED),
    MetricKey("train/policy/action_std", "1", _ITER, "mean standard deviation of the policy's actions", _TRAINED),
    MetricKey(
        "train/validation/reduction",
        "%",
        _ITER + ", the validated ones",
        "paired reduction of the mean max F_z on the fixed validation falls (docs/training.md)",
        "policy",
    ),
    MetricKey(
        "train/validation/t_delta_m",
        "%",
        _ITER + ", the measured ones",
        "learning curve: mean Delta-M of one fall per pose in scope from the curve's starts (docs/ch4.md)",
        "ch4_policy",
    ),
    MetricKey(
        "train/time/validation_s",
        "s",
        _ITER + ", the validated ones",
        "wall time of that validation",
        "policy, ch4_policy",
    ),
    MetricKey("train/iterations", "iterations", "0", "PPO iterations trained, across resumed sessions", _TRAINED),
    MetricKey("train/wall_s", "s", "0", "training wall time, across resumed sessions", _TRAINED),
    MetricKey("train/sim_s", "s", "0", "of it, rollout collection", "policy, balance"),
    MetricKey("train/learn_s", "s", "0", "of it, PPO updates", "policy, balance"),
    MetricKey("train/best/iterations", "iterations", "0", "iterations done by the best-validated policy", "policy"),
    MetricKey("train/best/score", "%", "0", "its train/validation/reduction", "policy"),
    MetricKey(
        "train/pruned_at",
        "iteration",
        "0",
        "a tune trial's run only, when stopped: the curve step (0-based iteration) its pruner stopped it at",
        "policy",
    ),
    # chapter 3 policies: test falls and the free falls from the same starts (falls/policy_job.py)
    MetricKey("eval/<test>/episodes", "count", "0", "unflagged test falls of the policy", "policy"),
    MetricKey("eval/<test>/flagged", "count", "0", "flagged test falls of the policy", "policy"),
    MetricKey("eval/<test>/episode_max_fz", "N", _FALL, "the fall's largest floor F_z on a counted body", "policy"),
    MetricKey("eval/<test>/episode_max_force_norm", "N", _FALL, "the fall's largest floor ||F||", "policy"),
    MetricKey("eval/<test>/episode_max_fz_body", "body id", _FALL, "the MuJoCo body of that max F_z", "policy"),
    MetricKey("eval/<test>/episode_max_fz_time", "s", _FALL, "its time from the start of the fall", "policy"),
    MetricKey(
        "eval/<test>/saturation",
        "fraction",
        "0",
        "share of the policy's action components with |a| >= 1 before clipping, over the unflagged falls",
        "policy",
    ),
    MetricKey("eval/<test>/saturation_joint", "fraction", "arm joint (0-13)", "the same per arm joint", "policy"),
    MetricKey("eval/<test>/<metric>", "N", "0", "the five metrics over the policy's unflagged test falls", "policy"),
    MetricKey("free/<test>/episodes", "count", "0", "unflagged free falls from the same starts", "policy"),
    MetricKey("free/<test>/flagged", "count", "0", "flagged free falls", "policy"),
    MetricKey("free/<test>/episode_max_fz", "N", _FALL, "the free fall's largest floor F_z", "policy"),
    MetricKey("free/<test>/episode_max_force_norm", "N", _FALL, "the free fall's largest floor ||F||", "policy"),
    MetricKey("free/<test>/episode_max_fz_body", "body id", _FALL, "the body of the free fall's max F_z", "policy"),
    MetricKey("free/<test>/episode_max_fz_time", "s", _FALL, "its time from the start of the fall", "policy"),
    MetricKey("free/<test>/<metric>", "N", "0", "the five metrics over the unflagged free falls", "policy"),
    MetricKey("reduction/<test>/<metric>", "%", "0", "P = (free - policy) / free x 100 of the metric", "policy"),
    MetricKey("eval/wall_s", "s", "0", "wall time of the evaluation", "policy, ch4_policy, balance"),
    # chapter 4 (poses/job.py)
    MetricKey("curriculum/advance", "count", "stage left (1-3)", "training episodes that stage ran", "ch4_policy"),
    MetricKey(
        "curriculum/by_threshold",
        "1",
        "stage left (1-3)",
        "1: advanced by the threshold, 0: by the cap",
        "ch4_policy",
    ),
    MetricKey("curriculum/final_stage", "stage", "0", "the stage training ended in", "ch4_policy"),
    MetricKey("policy/cluster_<c>", "cluster", "0", "a policy of cluster c was trained (value c)", "ch4_policy"),
    MetricKey("pose/<p>/cluster", "cluster", "0", "the pose's cluster", "ch4_policy"),
    MetricKey("pose/<p>/flagged", "count", "0", "its test falls flagged for the policy or the free fall", "ch4_policy"),
    MetricKey("pose/<p>/mcf", "N", "0", "Mcf: mean over its test falls of the largest floor F_z, policy", "ch4_policy"),
    MetricKey("pose/<p>/free_mcf", "N", "0", "the same for the free falls from the same starts", "ch4_policy"),
    MetricKey("pose/<p>/delta", "fraction", "0", "Delta-M = (free - policy) / free (eq. 4.7)", "ch4_policy"),
    MetricKey("pose/<p>/success", "1", "0", "1 if the policy's Mcf is below the free fall's", "ch4_policy"),
    MetricKey(
        "curve/t_delta_m",
        "%",
        _ITER + ", the measured ones",
        "the method's learning curve: its trainings' train/validation/t_delta_m, weighted by their poses",
        "ch4_policy",
    ),
    MetricKey(
        "curve/env_steps",
        "count",
        _ITER + ", the measured ones",
        "environment steps of the whole method by then (a multi-policy: all members)",
        "ch4_policy",
    ),
    MetricKey("summary/poses", "count", "0", "poses tested", "ch4_policy"),
    MetricKey("summary/successes", "count", "0", "of them, successes", "ch4_policy"),
    MetricKey("summary/t_delta_m", "fraction", "0", "T-Delta-M: mean Delta-M over the poses", "ch4_policy"),
    MetricKey("summary/ts", "fraction", "0", "TS: fraction of poses that succeed", "ch4_policy"),
    MetricKey("summary/s_delta_m", "fraction", "0", "mean Delta-M of the successes", "ch4_policy"),
    MetricKey("summary/s_delta_std", "fraction", "0", "its population standard deviation", "ch4_policy"),
    MetricKey("summary/f_delta_m", "fraction", "0", "mean Delta-M of the failures", "ch4_policy"),
    MetricKey("summary/f_delta_std", "fraction", "0", "its population standard deviation", "ch4_policy"),
    # chapter 5 (balance/metrics.py)
    MetricKey("eval/episodes", "count", "0", "test episodes", "balance"),
    MetricKey("eval/balanced_s", "s", "0", "time until the episode ended or the test duration, mean", "balance"),
    MetricKey("eval/episode_balanced_s", "s", "test episode e", "the same, of episode e", "balance"),
    MetricKey("eval/max_tilt_deg", "deg", "0", "largest tilt after eval.settle_s, mean over episodes", "balance"),
    MetricKey("eval/episode_max_tilt_deg", "deg", "test episode e", "the same, of episode e", "balance"),
    MetricKey("eval/rms_tilt_deg", "deg", "0", "RMS tilt after eval.settle_s, mean over episodes", "balance"),
    MetricKey("eval/episode_rms_tilt_deg", "deg", "test episode e", "the same, of episode e", "balance"),
    MetricKey("eval/drift_m", "m", "0", "the ball's horizontal distance from its start at the end, mean", "balance"),
    MetricKey("eval/episode_drift_m", "m", "test episode e", "the same, of episode e", "balance"),
    MetricKey(
        "eval/speed_mps", "m/s", "0", "the trunk's mean horizontal speed after 10 s, mean over episodes", "balance"
    ),
    MetricKey(
        "eval/episode_speed_mps", "m/s", "test episode e", "the same, of episode e (absent: ended before)", "balance"
    ),
    MetricKey("eval/smoothness", "1", "0", "mean over control steps of sum_j (a_j(t) - a_j(t-1))^2, mean", "balance"),
    MetricKey("eval/episode_smoothness", "1", "test episode e", "the same, of episode e", "balance"),
    MetricKey("eval/first_10deg_s", "s", "0", "first time the tilt reached 10 deg, mean", "balance"),
    MetricKey("eval/episode_first_10deg_s", "s", "test episode e", "the same, of episode e (absent: never)", "balance"),
    MetricKey("eval/survived", "fraction", "0", "episodes that lasted the whole test", "balance"),
    MetricKey("eval/fell", "fraction", "0", "episodes ended by the tilt limit", "balance"),
    MetricKey("eval/saturated", "fraction", "0", "episodes ended by an action at its limit", "balance"),
    MetricKey("eval/flagged", "fraction", "0", "episodes flagged (NaN or MuJoCo warning)", "balance"),
)

EPISODE_KEYS: tuple[MetricKey, ...] = (
    MetricKey("episode/max_fz", "N", _EPISODE, "largest floor F_z on a counted body", "freefall"),
    MetricKey("episode/max_force_norm", "N", _EPISODE, "largest floor ||F|| on a counted body", "freefall"),
    MetricKey("episode/max_fz_time", "s", _EPISODE, "when it happened", "freefall"),
    MetricKey("episode/max_fz_body_id", "body id", _EPISODE, "the MuJoCo body id of the body of impact", "freefall"),
    MetricKey(
        "episode/impact_time", "s", _EPISODE, "when a counted body first carried > 1 N (absent: never)", "freefall"
    ),
    MetricKey("episode/max_joint_yank", "N^2 m^2", _EPISODE, "max_t S_y, per simulator step", "freefall"),
    MetricKey("episode/max_momentum_change", "N^2", _EPISODE, "max_t S_m", "freefall"),
    MetricKey("episode/ball_max_fz", "N", _EPISODE, "the ball's own largest floor F_z", "freefall"),
    MetricKey("episode/duration", "s", _EPISODE, "the episode's length", "freefall"),
    MetricKey("episode/on_ground", "1", _EPISODE, "1 if it ended lying on the ground, 0 at the time limit", "freefall"),
)
"""The keys `export` gives the columns of a free-fall run's unflagged episodes (table
`freefall_episodes`, one row per episode), which are not in `metrics`."""

_PLACEHOLDERS = {
    "test": "|".join(ARM_CONFIGURATIONS),
    "metric": "|".join(METRICS),
    "p": r"\d+",
    "c": r"\d+",
    "term": "[^/]+",
    "name": "[^/]+",
}
_CLUSTER_SCOPE = re.compile(r"^train/cluster_\d+/")


def _regex(pattern: str) -> re.Pattern[str]:
    parts = re.split(r"<(\w+)>", pattern)  # odd parts: placeholder names
    return re.compile("".join(f"(?:{_PLACEHOLDERS[p]})" if i % 2 else re.escape(p) for i, p in enumerate(parts)) + "$")


_COMPILED = tuple((_regex(k.pattern), k) for k in (*METRIC_KEYS, *EPISODE_KEYS))


def describe_key(key: str) -> MetricKey | None:
    """The documented entry of a stored key, or None for a key this list does not know."""
    key = _CLUSTER_SCOPE.sub("train/", key)
    return next((entry for regex, entry in _COMPILED if regex.match(key)), None)


def unit_of(key: str) -> str:
    """The unit of a stored key ("" for an unknown key)."""
    entry = describe_key(key)
    return entry.unit if entry else ""
