"""Chapter 3 results out of the database: the frames the table and figure builders take.

Per (method, training configuration, test configuration), on one physics (`experiments.physics_id`): the
latest finished policy run of each training seed; each of its test falls paired with the free fall
from the same start (the same step of `eval/<test>/episode_*` and `free/<test>/episode_*`); the five
metrics and reductions averaged over seeds with their 95 % bootstrap intervals (`stats`).
"""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Sequence

import numpy as np
import pandas as pd
from sqlalchemy.orm import Session

from ballbot_lab.core.spec import spec_to_dict
from ballbot_lab.experiments import describe_physics, physics_id, stored_spec
from ballbot_lab.falls.spec import PolicySpec
from ballbot_lab.humanoid.metrics import METRICS, metric_arrays
from ballbot_lab.report.ch3 import RESULT_COLUMNS, table_train_test
from ballbot_lab.report.settings import flat_specs, one_training, settings_labels
from ballbot_lab.report.stats import metric_intervals
from ballbot_lab.store import results as store_results
from ballbot_lab.store import runs as store_runs
from ballbot_lab.store.files import RunFiles, default_files

_NOT_TRAINING = ("seed", "ppo.save_interval", "eval.episodes", "eval.test_arms")
"""Spec fields that do not make a run a different training: the seed (averaged over), how often it
saved checkpoints, how many test falls it ran (falls are paired by index) and on which configurations."""

_LEARNING = ("ppo.", "validation.", "reward.")
"""Spec sections that a controller which does not learn (the scripted reflex) never reads."""

_FALL_KEYS = (
    "free/{}/episode_max_force_norm",
    "free/{}/episode_max_fz",
    "eval/{}/episode_max_force_norm",
    "eval/{}/episode_max_fz",
)
"""The per-fall metric keys of one test configuration, in the argument order of `stats`."""


def policy_runs(s: Session, sweep: str | None) -> list[store_runs.RunRecord]:
    return store_runs.list_runs(s, sweep=sweep, status="done", kind="policy")


def method_of(record: store_runs.RunRecord) -> str:
    return stored_spec("policy", record.spec["spec"]).method


def _physics_of(record: store_runs.RunRecord) -> str:
    """The run's physics id (`experiments.physics_id`): runs of one id have the same free falls."""
    return physics_id(record.kind, record.spec["spec"])


def ch3_results(
    s: Session, train: str, test: str, sweep: str | None = None, *, physics: str | None = None
) -> tuple[pd.DataFrame, list[str]]:
    """One row per method trained on `train` and tested on `test` (columns `ch3.RESULT_COLUMNS`),
    and notes for the report.

    Only runs of one physics count: `physics`, or where None that of the most recently finished
    run trained on `train`; a note says how many runs of other physics were left out. Per method,
    the latest run of each training seed; a fall counts where it was measured for the policy and the
    free fall alike and in every seed. Values and reductions are means over seeds (`seeds`) of the
    per-seed five metrics over `falls` falls; `<metric>_lo`/`_hi` and `red_<metric>_lo`/`_hi` bound
    their 95 % bootstrap intervals; `free_<metric>` is the mean over seeds of the free fall's metrics,
    `free_episodes` its falls, `episodes` = falls x seeds."""
    return _results(s, [(train, test)], sweep, physics)


def ch3_results_of_tables(
    s: Session, table_ids: Sequence[str], sweep: str | None = None, *, physics: str | None = None
) -> tuple[pd.DataFrame, list[str]]:
    """`ch3_results` of several tables ("3.5" ... "3.12") in one frame, on one physics: `physics`,
    or that of the most recently finished run trained on any of their training configurations."""
    return _results(s, [table_train_test(t) for t in table_ids], sweep, physics)


def _choose_physics(runs: Sequence[store_runs.RunRecord], physics: str | None) -> tuple[str | None, list[str]]:
    """The physics id to report (`physics`; else the default specs' physics where runs of it exist,
    else the most recently finished run's) and notes naming it and the runs of other physics left out."""
    if not runs:
        return physics, []
    counts = Counter(_physics_of(r) for r in runs)
    default = physics_id(PolicySpec.kind, spec_to_dict(PolicySpec()))
    if physics is None and default in counts:
        chosen, why = default, " (the default specs')"
    elif physics is None:
        latest = max(runs, key=lambda r: r.finished)
        chosen, why = _physics_of(latest), " (that of the most recently finished run)"
    elif physics in counts:
        chosen, why = physics, ""
    else:
        stored = ", ".join(f"{p} ({n} runs)" for p, n in sorted(counts.items()))
        return physics, [f"No policy run of physics {physics} matches; stored: {stored}."]
    sample = next(r for r in runs if _physics_of(r) == chosen)
    notes = [f"Physics {chosen}{why}: {describe_physics(sample.kind, sample.spec['spec'])}."]
    others = {p: n for p, n in sorted(counts.items()) if p != chosen}
    if others:
        left = ", ".join(f"{p} ({n})" for p, n in others.items())
        notes.append(f"Left out: {sum(others.values())} runs of other physics ({left}); pick one with --physics.")
    return chosen, notes


def _results(
    s: Session, pairs: Sequence[tuple[str, str]], sweep: str | None, physics: str | None
) -> tuple[pd.DataFrame, list[str]]:
    """Result rows of the (train, test) `pairs` on one physics, and the report's notes."""
    trains = {train for train, _ in pairs}
    runs = [r for r in policy_runs(s, sweep) if r.spec["spec"]["arms"] in trains]
    chosen, notes = _choose_physics(runs, physics)
    runs = [r for r in runs if _physics_of(r) == chosen]
    ids = [r.id for r in runs]
    evals, frees = store_results.metrics_of_runs(s, ids, "eval/"), store_results.metrics_of_runs(s, ids, "free/")
    metrics = {rid: evals[rid] + frees[rid] for rid in ids}
    rows = []
    for train, test in pairs:
        found, more = _method_rows([r for r in runs if r.spec["spec"]["arms"] == train], metrics, train, test, chosen)
        rows += found
        notes += more
    return pd.DataFrame(rows, columns=list(RESULT_COLUMNS)), notes


def _method_rows(
    runs: list[store_runs.RunRecord],
    metrics: dict[str, list[tuple[str, int, float]]],
    train: str,
    test: str,
    physics: str | None,
) -> tuple[list[dict], list[str]]:
    """Result rows of (train, test) from runs of one physics, and notes on what was left out."""
    by_method, notes = _trainings_by_method(runs, train, test)
    latest: dict[str, dict[int, store_runs.RunRecord]] = defaultdict(dict)
    superseded = 0
    rows: list[dict] = []
    for method, counted in by_method.items():
        for r in sorted(counted, key=lambda r: r.finished):
            seeds = latest[method]
            superseded += r.spec["spec"]["seed"] in seeds
            seeds[r.spec["spec"]["seed"]] = r  # later runs replace earlier ones
    if superseded:
        notes.append(
            f"{train} -> {test}: {superseded} older runs of an already measured (method, seed) "
            "left out; the latest run of each counts."
        )
    for method, by_seed in latest.items():
        if len(by_seed) > 1 and not _learns(next(iter(by_seed.values()))):
            first = min(by_seed)
            notes.append(
                f"{method} ({train} -> {test}): does not learn, so its runs of seeds "
                f"{', '.join(str(k) for k in sorted(by_seed) if k != first)} repeat seed {first}'s "
                "controller on the same test falls; counted once."
            )
            by_seed = {first: by_seed[first]}
        falls = {seed: f for seed, r in sorted(by_seed.items()) if (f := _paired_falls(metrics[r.id], test))}
        if not falls:
            continue
        common = sorted(set.intersection(*(set(f) for f in falls.values())))
        dropped = sum(len(f) for f in falls.values()) - len(common) * len(falls)
        if dropped:
            notes.append(
                f"{method} ({train} -> {test}): {dropped} falls not measured in all {len(falls)} "
                f"seeds (flagged or not evaluated) left out; {len(common)} falls per seed counted."
            )
        if common:
            rows.append(_row(method, train, test, physics, np.array([[f[i] for i in common] for f in falls.values()])))
    return rows, notes


def _learns(record: store_runs.RunRecord) -> bool:
    """Whether the run trained its controller (the scripted reflex does not: its training seed
    changes nothing it measures, `PolicySpec.normalized`)."""
    return stored_spec("policy", record.spec["spec"]).controller == "ppo"


def _trainings_by_method(
    runs: list[store_runs.RunRecord], train: str, test: str
) -> tuple[dict[str, list[store_runs.RunRecord]], list[str]]:
    """Per method, its runs of one training (`_one_training`), and the notes on the runs left out."""
    by_method: dict[str, list[store_runs.RunRecord]] = defaultdict(list)
    for r in runs:
        by_method[method_of(r)].append(r)
    counted, notes = {}, []
    for method, method_runs in by_method.items():
        counted[method], note = _one_training(method_runs, f"{method} ({train} -> {test})")
        notes += note
    return counted, notes


def _one_training(runs: list[store_runs.RunRecord], where: str) -> tuple[list[store_runs.RunRecord], list[str]]:
    """Of one method's runs, those of one training (`settings.one_training`; `_NOT_TRAINING` and,
    for a controller that does not learn, the `_LEARNING` sections aside) and the note."""
    specs = {r.id: stored_spec("policy", r.spec["spec"]) for r in runs}
    flat = flat_specs(specs)
    unused = {k for rid, f in flat.items() if specs[rid].controller != "ppo" for k in f if k.startswith(_LEARNING)}
    labels = settings_labels(flat, {*_NOT_TRAINING, *unused})
    ids, notes = one_training(
        labels, {rid: spec.seed for rid, spec in specs.items()}, {r.id: r.finished for r in runs}, where
    )
    return [r for r in runs if r.id in set(ids)], notes


def _paired_falls(rows: list[tuple[str, int, float]], test: str) -> dict[int, tuple[float, ...]]:
    """Fall index -> (free max ||F||, free max F_z, policy max ||F||, policy max F_z), for the falls
    of `test` whose four values are all stored (a flagged episode is not)."""
    slot = {key.format(test): j for j, key in enumerate(_FALL_KEYS)}
    by_fall: dict[int, dict[int, float]] = defaultdict(dict)
    for key, step, value in rows:
        if key in slot:
            by_fall[step][slot[key]] = value
    return {i: tuple(v[j] for j in range(len(_FALL_KEYS))) for i, v in by_fall.items() if len(v) == len(_FALL_KEYS)}


def _row(method: str, train: str, test: str, physics: str | None, falls: np.ndarray) -> dict:
    """The result row of one method from its falls, shape (seeds, falls, 4) in `_FALL_KEYS` order."""
    free_norm, free_fz, policy_norm, policy_fz = np.moveaxis(falls, -1, 0)
    n_seeds, n_falls = policy_fz.shape
    intervals = metric_intervals(free_norm, free_fz, policy_norm, policy_fz)
    free = metric_arrays(free_norm, free_fz)
    row = {
        "method": method,
        "train": train,
        "test": test,
        "physics": physics,
        "seeds": n_seeds,
        "falls": n_falls,
        "episodes": n_seeds * n_falls,
        "free_episodes": n_falls,
    }
    for m in METRICS:
        value, red = intervals[m].value, intervals[m].reduction
        row.update(
            {
                m: value.value,
                f"{m}_lo": value.lo,
                f"{m}_hi": value.hi,
                f"red_{m}": red.value,
                f"red_{m}_lo": red.lo,
                f"red_{m}_hi": red.hi,
                f"free_{m}": float(free[m].mean()),
            }
        )
    return row


def ch3_traces(
    s: Session,
    train: str,
    test: str,
    sweep: str | None = None,
    *,
    physics: str | None = None,
    files: RunFiles | None = None,
) -> tuple[dict[str, tuple[np.ndarray, tuple[str, ...], float]], dict[str, int], list[str]]:
    """Per method, the worst test episode's per-body F_z trace (and the free fall's), read from the
    artifacts the database lists (under `files`' run root, default beside the database), from runs
    of one physics (chosen as by `ch3_results`); per method, how many test falls that is the worst
    of (the unflagged `eval/<test>/episode_max_fz` rows of its runs; for the free fall, the distinct
    starts (eval seed, fall) among theirs); and notes naming the physics and, where a method's runs
    were trained differently, the runs of the one training counted (as in `ch3_results`). A missing
    file, or one whose checksum differs from the stored one, is an error (`RunFiles.verified`)."""
    files = files or default_files(s)
    traces: dict[str, tuple[np.ndarray, tuple[str, ...], float]] = {}
    best: dict[str, float] = {}
    measured: dict[str, set[tuple[object, ...]]] = defaultdict(set)
    runs = [r for r in policy_runs(s, sweep) if r.spec["spec"]["arms"] == train]
    chosen, notes = _choose_physics(runs, physics)
    by_method, more = _trainings_by_method([r for r in runs if _physics_of(r) == chosen], train, test)
    notes += more
    for r in (r for counted in by_method.values() for r in counted):
        art = next((a for a in store_results.list_artifacts(s, r.id) if a.name == f"eval_traces/{test}"), None)
        if art is None:
            continue
        with np.load(files.verified(r, art)) as data:
            bodies, dt = tuple(str(b) for b in data["bodies"]), float(data["dt"])
            for label, key in ((method_of(r), "policy_fz"), ("Free Fall", "free_fz")):
                fz = data[key]
                peak = float(fz.max()) if fz.size else -np.inf
                if label not in best or peak > best[label]:  # the worst episode over pooled runs
                    best[label], traces[label] = peak, (fz, bodies, dt)
        eval_seed = stored_spec("policy", r.spec["spec"]).eval.seed
        for _, step, _ in store_results.get_metrics(s, r.id, f"eval/{test}/episode_max_fz"):
            measured[method_of(r)].add((r.id, step))
        for _, step, _ in store_results.get_metrics(s, r.id, f"free/{test}/episode_max_fz"):
            measured["Free Fall"].add((eval_seed, step))  # the same start in every run: one fall
    return traces, {label: len(falls) for label, falls in measured.items()}, notes
