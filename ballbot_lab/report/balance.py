"""Chapter 5 results out of the database: the `balance` table and what Figures 5.5-5.19 plot.

`balance_results` reads one row per finished `balance` run (its spec as the current code reads it,
`experiments.stored_spec`, so a run stored as "planar" before the thesis' hinge chain counts as the
`planar_fixed` it ran; its `eval/` scalars and its training time); `balance_table` lays them out,
one row per (paradigm, controller). `latest_run`, `load_trace` and `reward_curve` give the figures
(`ch5_figures.py`) the stored test trace and training curve of one run. Nothing here uses a sweep's
memory: every number is read back from the store and the files its artifacts name.

The thesis prints no balancing table. With `paper`, the outcomes it states per model in section 5.3
follow our rows (`THESIS_OUTCOMES`, transcribed by hand and checked against the thesis text by the
tests).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from sqlalchemy.orm import Session

from ballbot_lab.balance import trace
from ballbot_lab.balance.metrics import SPEED_AFTER_S
from ballbot_lab.balance.spec import (
    LQR_PARADIGMS,
    PARADIGMS,
    BalanceEvalSpec,
    BalanceSpec,
)
from ballbot_lab.balance.trace import TRACE_ARTIFACT, BalanceTrace
from ballbot_lab.core.errors import UserError, closest
from ballbot_lab.experiments import stored_spec
from ballbot_lab.report.settings import flat_specs, one_training, settings_labels
from ballbot_lab.store import results as store_results
from ballbot_lab.store import runs as store_runs
from ballbot_lab.store.files import RunFiles, default_files

BALANCE_SWEEP = "sweeps/ch5-quick.toml"
TABLE_ID = "balance"
CONTROLLER_LABELS = {"ppo": "PPO", "lqr": "LQR (planar design)"}
ROWS = (*((p, "ppo") for p in PARADIGMS), *((p, "lqr") for p in LQR_PARADIGMS))
"""(paradigm, controller) of every table row, in order: the PPO rows, then the LQR baselines."""

SCALARS = (
    "balanced_s",
    "survived",
    "fell",
    "saturated",
    "flagged",
    "max_tilt_deg",
    "rms_tilt_deg",
    "drift_m",
    "speed_mps",
    "smoothness",
    "first_10deg_s",
    "episodes",
)
"""The per-run `eval/<name>` metrics (step 0) the table reads."""
RESULT_COLUMNS = (
    "run_id",
    "paradigm",
    "controller",
    "seed",
    "duration_s",
    "settle_s",
    *SCALARS,
    "train_wall_s",
    "finished",
    "training",
)
"""The columns of `balance_results`; `first_10deg_s` is NaN where the tilt never reached 10 deg;
`training` names the spec fields by which the run's training differs from other runs of its
paradigm and controller (`report.settings`; empty where they agree)."""

_NOT_TRAINING = ("seed", "ppo.save_interval", "eval.episodes")
"""Spec fields that do not make a run a different training: the seed (a table row's runs are its
seeds), how often it saved checkpoints and how many test episodes it ran."""
_TRAINING_COLUMNS = ("training", "seed", "finished")
"""The columns `settings.one_training` reads of a row's runs."""
_LEARNING = ("ppo.", "reward.")
"""Spec sections the LQR (designed, not trained) never reads."""

# Column keys of the table, and their headers (the max-tilt header names the runs' settle_s). Units in
# parentheses: the terminal renderer (rich) would read "[s]" as markup and drop it.
COLUMNS = (
    "paradigm",
    "controller",
    "runs",
    "balanced",
    "ended",
    "first_10",
    "max_tilt",
    "rms_tilt",
    "drift",
    "speed",
    "smoothness",
    "training",
)
HEADERS = {
    "paradigm": "Paradigm",
    "controller": "Controller",
    "runs": "Runs (seeds)",
    "balanced": "Balanced (s)",
    "ended": "Ended by (time-out / fell / saturated)",
    "first_10": "First 10 deg (s)",
    "max_tilt": "Max tilt after {settle} s (deg)",
    "rms_tilt": "RMS tilt (deg)",
    "drift": "Drift (m)",
    "speed": f"Speed after {SPEED_AFTER_S:g} s (m/s)",
    "smoothness": "Smoothness",
    "training": "Training (min)",
}


@dataclass(frozen=True)
class ThesisOutcome:
    """What the thesis states about one model's balancing (it prints no table)."""

    section: str
    summary: str
    """Our one-line digest; every number in it is in the section's text."""
    quotes: tuple[str, ...]
    """Verbatim phrases of the section (its LaTeX degrees written as deg), the digest's evidence."""
    cells: dict[str, str] = field(default_factory=dict)
    """Table column key (`COLUMNS`) -> what the thesis says there; the other cells show "-"."""


THESIS_OUTCOMES: dict[str, ThesisOutcome | None] = {
    "planar": ThesisOutcome(
        "5.3.1",
        "balances about a minute, oscillating (yaw especially); training about 20 min",
        (
            "the system can maintain balance for about a minute, it does not reach a stable equilibrium",
            "an even more marked oscillation in the yaw velocity",
            "The total training time was approximately 20 minutes",
        ),
        {"balanced": "about a minute", "ended": "fell", "training": "about 20"},
    ),
    "sphere_rollers": ThesisOutcome(
        "5.3.2",
        "reaches 10 deg after 0.6 s; saturates a motor; about 3 h of training",
        (
            "the agent is unable to maintain balance for more than half a second",
            "the robot reaches the limit angle of 10 deg after only 0.6 s",
            "the network outputs the maximum allowed velocity on one motor",
            "requiring a total training time of approximately 3 hours",
        ),
        {"balanced": "< half a second", "ended": "saturated (a motor)", "first_10": "0.6", "training": "about 3 h"},
    ),
    "aniso_capsules": ThesisOutcome(
        "5.3.3",
        "asymptotically stable, tilt never reaches 10 deg, smooth actions; 94 min of training",
        (
            "the balance is asymptotically stable",
            "the tilt angle never reaches the threshold of 10 deg",
            "in this framework, the control actions are smoother",
            "time was 94 minutes",
        ),
        {"first_10": "never", "max_tilt": "under 10", "smoothness": "smooth", "training": "94"},
    ),
    "ideal_omni": None,
    "planar_fixed": None,
}
"""Per paradigm, the outcome the thesis reports (None: ours, not in the thesis)."""


# --------------------------------------------------------------------------- data access


def balance_runs(
    s: Session, sweep: str | None = None, *, paradigm: str | None = None, controller: str | None = None
) -> list[store_runs.RunRecord]:
    """Finished `balance` runs (of `sweep`, if given), optionally of one paradigm and controller (as
    `stored_spec` reads the run's spec)."""
    runs = store_runs.list_runs(s, sweep=sweep, status="done", kind=BalanceSpec.kind)
    return [
        r
        for r, spec in ((r, _spec(r)) for r in runs)
        if (paradigm is None or spec.paradigm == paradigm) and (controller is None or spec.controller == controller)
    ]


def _spec(record: store_runs.RunRecord) -> BalanceSpec:
    """A stored run's spec as the current code reads it (`balance.spec.upgrade_stored_balance`)."""
    return stored_spec(BalanceSpec.kind, record.spec["spec"])


def balance_results(s: Session, sweep: str | None = None) -> pd.DataFrame:
    """One row per finished `balance` run (columns `RESULT_COLUMNS`), from its spec and metrics."""
    runs = balance_runs(s, sweep)
    trainings = _trainings(runs)
    ids = [r.id for r in runs]
    evals = store_results.metrics_of_runs(s, ids, prefix="eval/")
    walls = store_results.metrics_of_runs(s, ids, prefix="train/wall_s")
    rows = []
    for r in runs:
        spec = _spec(r)
        scalars = {
            key.removeprefix("eval/"): value
            for key, step, value in evals[r.id]
            if step == 0 and not key.startswith("eval/episode_")
        }
        wall = next((value for key, _, value in walls[r.id] if key == "train/wall_s"), None)
        row: dict[str, object] = {
            "run_id": r.id,
            "paradigm": spec.paradigm,
            "controller": spec.controller,
            "seed": spec.seed,
            "duration_s": spec.eval.duration_s,
            "settle_s": spec.eval.settle_s,
            **{k: scalars.get(k, np.nan) for k in SCALARS},
            "train_wall_s": np.nan if wall is None else wall,
            "finished": r.ended_at or r.created_at,
            "training": trainings[r.id],
        }
        if np.isnan(scalars.get("episodes", np.nan)):
            row["episodes"] = spec.eval.episodes
        rows.append(row)
    return pd.DataFrame(rows, columns=list(RESULT_COLUMNS))


def _trainings(runs: list[store_runs.RunRecord]) -> dict[str, str]:
    """Per run, `field=value, ...` of the fields that differ among the runs of its paradigm and
    controller (`_NOT_TRAINING`, and for the LQR the sections it does not read, aside)."""
    specs = {r.id: _spec(r) for r in runs}
    groups: dict[tuple[str, str], list[str]] = {}
    for rid, spec in specs.items():
        groups.setdefault((spec.paradigm, spec.controller), []).append(rid)
    labels = {}
    for (_, controller), rids in groups.items():
        flat = flat_specs({rid: specs[rid] for rid in rids})
        unused = [k for f in flat.values() for k in f if controller == "lqr" and k.startswith(_LEARNING)]
        labels.update(settings_labels(flat, {*_NOT_TRAINING, *unused}))
    return labels


def latest_run(s: Session, paradigm: str, controller: str, sweep: str | None = None) -> store_runs.RunRecord:
    """The most recently finished `balance` run of `paradigm` and `controller`; a UserError naming the
    sweep to run when there is none."""
    if paradigm not in PARADIGMS:
        raise UserError(
            f"unknown paradigm {paradigm!r}; choose one of {', '.join(PARADIGMS)}{closest(paradigm, PARADIGMS)}"
        )
    runs = balance_runs(s, sweep, paradigm=paradigm, controller=controller)
    if not runs:
        where = f" in sweep {sweep!r}" if sweep else ""
        raise UserError(
            f"no finished balance run of {paradigm} with {CONTROLLER_LABELS.get(controller, controller)}"
            f"{where}; run `ballbot-lab sweep {BALANCE_SWEEP}`"
        )
    return max(runs, key=lambda r: r.finished)


def load_trace(s: Session, record: store_runs.RunRecord, files: RunFiles | None = None) -> BalanceTrace:
    """The `eval_trace` artifact of a run, read from the file the database lists (under `files`' run
    root, default beside the database) once its checksum is the stored one (a missing or changed
    file is a UserError naming it, see `RunFiles.verified`)."""
    art = next((a for a in store_results.list_artifacts(s, record.id) if a.name == TRACE_ARTIFACT), None)
    if art is None:
        raise UserError(
            f"run {record.id} stored no {TRACE_ARTIFACT!r} artifact; run it again "
            f"(`ballbot-lab sweep <its sweep> --force`)"
        )
    return trace.load((files or default_files(s)).verified(record, art))


REWARD_KEYS = {"train/episode/return": "mean episode return", "train/reward/mean": "mean reward per step"}
"""Training curves the reward figure plots, the first one stored (label on its axis)."""


def reward_curve(s: Session, record: store_runs.RunRecord) -> tuple[np.ndarray, np.ndarray, str]:
    """(iterations, values, what) of a run's training curve: the mean return of the episodes that ended
    in each iteration, else the mean reward per step; a UserError when the run stored neither."""
    if _spec(record).controller != "ppo":
        raise UserError(f"run {record.id} is an LQR baseline: it has no training curve")
    for key, what in REWARD_KEYS.items():
        rows = store_results.get_metrics(s, record.id, key=key)
        if rows:
            return np.array([r[1] for r in rows], float), np.array([r[2] for r in rows], float), what
    raise UserError(f"run {record.id} stored no training curve ({', '.join(REWARD_KEYS)})")


# --------------------------------------------------------------------------- the table


def balance_table(
    results: pd.DataFrame, *, paper: bool, sweep_hint: str = BALANCE_SWEEP
) -> tuple[str, pd.DataFrame, list[str]]:
    """The balancing table from `results` (`balance_results`' columns): one row per `ROWS` entry, means
    over its runs (+- the population std where there are several). Rows without runs say so and a
    note names `sweep_hint`; with `paper` each thesis paradigm's PPO row is followed by the thesis'
    stated outcome."""
    absent = [c for c in RESULT_COLUMNS if c not in results.columns]
    if absent:
        raise ValueError(f"results lack the columns {', '.join(absent)}")
    settles = sorted({float(v) for v in results["settle_s"]}) or [BalanceEvalSpec.settle_s]
    headers = dict(
        HEADERS, max_tilt=HEADERS["max_tilt"].format(settle=f"{settles[0]:g}" if len(settles) == 1 else "settle_s")
    )
    records, missing, mixed = [], [], []
    for paradigm, controller in ROWS:
        group = results[(results["paradigm"] == paradigm) & (results["controller"] == controller)]
        group, note = _one_training(group, f"{paradigm} {CONTROLLER_LABELS[controller]}")
        mixed += note
        if group.empty:
            missing.append(f"{paradigm} {CONTROLLER_LABELS[controller]}")
            records.append(_empty_record(paradigm, controller))
        else:
            records.append(_record(paradigm, controller, group))
        if paper and controller == "ppo":
            records.append(_thesis_record(paradigm, THESIS_OUTCOMES[paradigm]))
    title = "Balancing the simplified ballbot per modelling paradigm (thesis section 5.3)"
    notes = [
        (
            "Means over the runs (+- population std over seeds where there are several). Balanced: time until "
            'the test episode ended, capped at its duration ("of"). Ended by: test episodes summed over the runs '
            "that reached the time-out / tilted past 20 deg / had an action at its limit. First 10 deg: when the "
            'tilt first reached 10 deg ("(k of n runs)" where it did in only some; "never" in none). Max and RMS '
            "tilt: after the first settle_s seconds (over the whole episode when it ended earlier). Drift: the "
            "ball's horizontal distance from its start at the episode end. "
            f"Speed after {SPEED_AFTER_S:g} s: the trunk's mean horizontal speed from then on "
            '("(k of n runs)" where the others ended before, or were stored before it was measured; "-" for none). '
            "Smoothness: mean squared action change "
            "per control step (actions in [-1, 1]). Training: PPO wall-clock minutes (the LQR is designed, not "
            "trained)."
        )
    ]
    flagged = int(np.nansum(np.round(results["flagged"].astype(float) * results["episodes"].astype(float))))
    if flagged:
        notes.append(
            f"{flagged} test episode{'' if flagged == 1 else 's'} ended flagged (NaN or MuJoCo warnings): "
            "in no Ended-by count."
        )
    notes += mixed
    if len(settles) > 1:
        notes.append(f"The runs use different settle_s ({', '.join(f'{v:g}' for v in settles)} s).")
    if missing:
        notes.append(f"No runs stored for {', '.join(missing)}: run `ballbot-lab sweep {sweep_hint}`.")
    if paper:
        notes.append(
            'Rows marked "(thesis ...)": the outcomes the thesis states in section 5.3 (it prints no '
            "balancing table; it shows one test episode per model):"
        )
        notes += [
            f"- {p} (section {o.section}): {o.summary}." if o else f"- {p}: ours, not in the thesis."
            for p, o in THESIS_OUTCOMES.items()
        ]
    frame = pd.DataFrame.from_records(records, columns=list(COLUMNS)).rename(columns=headers)
    return title, frame, notes


def _one_training(group: pd.DataFrame, where: str) -> tuple[pd.DataFrame, list[str]]:
    """The runs of one table row of one training (`settings.one_training`) and the note."""
    labels, seeds, finished = ({str(r["run_id"]): r[c] for r in group.to_dict("records")} for c in _TRAINING_COLUMNS)
    ids, notes = one_training(labels, seeds, finished, where)
    return group[group["run_id"].isin(ids)], notes


def _record(paradigm: str, controller: str, group: pd.DataFrame) -> dict[str, str]:
    seeds = ", ".join(str(int(v)) for v in group["seed"])
    durations = "/".join(f"{v:g}" for v in sorted({float(v) for v in group["duration_s"]}))
    episodes = group["episodes"].astype(float)
    counts = [int(np.nansum(np.round(group[k].astype(float) * episodes))) for k in ("survived", "fell", "saturated")]
    reached = group["first_10deg_s"].dropna()
    first = "never" if reached.empty else _pm_of(reached, ".2f", len(group))
    training = "none (designed)" if controller == "lqr" else _pm(group["train_wall_s"].dropna() / 60.0, ".1f")
    return {
        "paradigm": paradigm,
        "controller": CONTROLLER_LABELS[controller],
        "runs": f"{len(group)} ({seeds})",
        "balanced": f"{_pm(group['balanced_s'], '.1f')} of {durations}",
        "ended": " / ".join(map(str, counts)),
        "first_10": first,
        "max_tilt": _pm(group["max_tilt_deg"], ".2f"),
        "rms_tilt": _pm(group["rms_tilt_deg"], ".2f"),
        "drift": _pm(group["drift_m"], ".3f"),
        "speed": _pm_of(group["speed_mps"], ".3f", len(group)),
        "smoothness": _pm(group["smoothness"], ".3g"),
        "training": training,
    }


def _empty_record(paradigm: str, controller: str) -> dict[str, str]:
    record = dict.fromkeys(COLUMNS, "-")
    record.update(paradigm=paradigm, controller=CONTROLLER_LABELS[controller], runs="no run stored")
    return record


def _thesis_record(paradigm: str, outcome: ThesisOutcome | None) -> dict[str, str]:
    record = dict.fromkeys(COLUMNS, "-")
    if outcome is None:
        record.update(paradigm=f"{paradigm} (thesis)", controller="PPO", runs="(ours: not in the thesis)")
        return record
    record.update(outcome.cells)
    record.update(paradigm=f"{paradigm} (thesis {outcome.section})", controller="PPO", runs="-")
    return record


def _pm_of(values: pd.Series, fmt: str, runs: int) -> str:
    """`_pm` of the runs that have a value, with "(k of n runs)" where only some of the row's n have one."""
    k = int(pd.to_numeric(values, errors="coerce").notna().sum())
    return _pm(values, fmt) + ("" if k in (0, runs) else f" ({k} of {runs} runs)")


def _pm(values: pd.Series, fmt: str) -> str:
    """ "m" for one value, "m +- std" (population) for several, "-" for none (NaN dropped)."""
    v = np.asarray(pd.to_numeric(values, errors="coerce"), float)
    v = v[~np.isnan(v)]
    if v.size == 0:
        return "-"
    mean = format(float(v.mean()), fmt)
    # equal values give a std of rounding noise (1e-22 next to 7e-7): print it as 0
    std = float(v.std()) if np.ptp(v) > 0 else 0.0
    return mean if v.size == 1 else f"{mean} +- {format(std, fmt)}"
