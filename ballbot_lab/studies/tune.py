"""Hyperparameter search for the chapter 3 policies on Optuna: a tune file -> a study of trials, each
trial an ordinary `policy` run (docs/training.md, "Tuning").

```toml
name = "tune-ch3"                      # the study (and the sweep its trials' runs are stored under)
seeds = [0]                            # every trial trains each seed; its objective is their mean
objective = "validation/reduction"     # the only one: validation is chosen on, the test falls never

[base]                                 # the spec every trial starts from, as a sweep's [base]
arms = "along"
sim = { sim_hz = 200.0, control_hz = 12.5 }

[budget]
total_steps = 614400                   # ppo.total_steps of every trial

[search]                               # dotted spec fields: a range, or choices
"ppo.learning_rate" = { low = 1e-4, high = 3e-3, log = true }
"reward.variant" = { choices = ["baseline", "dense"] }

[sampler]                              # optional: TPE
seed = 0
startup_trials = 10                    # random trials before TPE models the rest

[pruner]                               # optional: median pruning on the validation curve
startup_trials = 5                     # completed trials before any trial is pruned
warmup_steps = 0                       # iterations (0-based curve steps) before a trial may be pruned
```

Trials are asked in batches of `jobs`, run through an executor (local or Ray) as the runs of one
sweep, and told their results read back from the store: the whole validation curve
(`train/validation/reduction`, one `report` per validated iteration) and the objective, the
validation score of the policy the run's test falls evaluate (`train/best/score`, or the last
validation with `eval.checkpoint = "last"`). Pruning is live: before the batch starts, each run's
training directory gets the study's completed trials and the pruner's settings (`rl.pruning`), and
after each validation the training asks Optuna's median pruner, as the study would, and stops where
told (`train/pruned_at`), then its test falls evaluate it as any run. The trial is told PRUNED at
that step (TPE ranks it below every completed trial).

The study lives beside the results database, never in its tables: Optuna's storage has its own
Alembic `alembic_version` table, which would collide with ours. For a SQLite file `results.sqlite`
it is the file `results.optuna.sqlite` beside it; for PostgreSQL, the schema `ballbot_optuna` of the
same database.
"""

from __future__ import annotations

import json
import math
import os
import re
import socket
import tomllib
import typing
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from sqlalchemy import inspect, text
from sqlalchemy.engine import make_url

from ballbot_lab.core.errors import UserError, closest
from ballbot_lab.core.spec import field_names, flat_fields
from ballbot_lab.dispatch import executors
from ballbot_lab.dispatch.core import process_alive
from ballbot_lab.dispatch.executors import ExecutorChoice
from ballbot_lab.dispatch.plan import tasks_to_run
from ballbot_lab.falls.policy_job import TRAIN_DIR
from ballbot_lab.falls.spec import PolicySpec
from ballbot_lab.falls.validation import KEY
from ballbot_lab.rl import pruning
from ballbot_lab.store import Store, make_engine, mask_url, normalize_url
from ballbot_lab.store import results as store_results
from ballbot_lab.store import runs as store_runs
from ballbot_lab.sweep import PlannedRun, Sweep, sweep_from_text

if TYPE_CHECKING:
    import optuna

OBJECTIVES = ("validation/reduction",)
"""What a study maximises: the validation reduction (percent) of the policy a run's test falls
evaluate. The test falls themselves are never an objective: choosing on them would bias the test."""
TOP_LEVEL_KEYS = ("name", "kind", "description", "seeds", "objective", "base", "budget", "search", "sampler", "pruner")
EXECUTORS = ("local", "ray")
"""Trials wait for their batch, so an executor that returns only when its runs end: not Slurm."""
PG_SCHEMA = "ballbot_optuna"
"""The PostgreSQL schema of the study tables (Optuna's own `alembic_version` among them)."""
CURVE = f"train/{KEY}"
BEST = "train/best/score"
PRUNED_AT = "train/pruned_at"
_NOT_SEARCHABLE = ("seed", "controller", "ppo.total_steps")
"""Fields a search may not vary: the seeds and the budget are the tune file's own; a reflex has no
validation."""
_NOT_SEARCHABLE_SECTIONS = ("validation.", "eval.")
"""Sections that define the objective (validation) or only the test after it (eval)."""


@dataclass(frozen=True)
class Param:
    """One searched spec field: a range [low, high] (log-uniform with `log`) or `choices`."""

    name: str
    low: float | int | None = None
    high: float | int | None = None
    log: bool = False
    integer: bool = False
    choices: tuple[Any, ...] = ()

    def suggest(self, trial: optuna.Trial) -> Any:
        if self.choices:
            return trial.suggest_categorical(self.name, list(self.choices))
        assert self.low is not None and self.high is not None
        if self.integer:
            return trial.suggest_int(self.name, int(self.low), int(self.high), log=self.log)
        return trial.suggest_float(self.name, float(self.low), float(self.high), log=self.log)

    def extremes(self) -> list[Any]:
        """The values a probe spec tries: both ends of the range, or every choice."""
        return list(self.choices) if self.choices else [self.low, self.high]


@dataclass(frozen=True)
class TuneFile:
    """A validated tune file: what every trial runs and how the study searches."""

    name: str
    path: str
    text: str
    base: dict[str, Any]
    """Flat dotted spec overrides, as in a sweep's [base]."""
    total_steps: int
    search: tuple[Param, ...]
    seeds: tuple[int, ...]
    objective: str
    sampler_seed: int = 0
    sampler_startup: int = 10
    pruner_startup: int = 5
    pruner_warmup: int = 0

    def definition(self) -> dict[str, Any]:
        """What makes two studies the same study: a resumed one must match it."""
        return {
            "base": {k: _plain(v) for k, v in self.base.items()},
            "total_steps": self.total_steps,
            "search": [{k: _plain(v) for k, v in vars(p).items()} for p in self.search],
            "seeds": list(self.seeds),
            "objective": self.objective,
        }


@dataclass(frozen=True)
class TrialOutcome:
    """One trial as this call told it."""

    number: int
    state: str
    """complete, pruned or failed."""
    params: dict[str, Any]
    run_ids: tuple[str, ...]
    value: float | None = None
    """The objective (percent), also for a pruned trial (what it reached when it was stopped)."""
    pruned_at: int | None = None
    """The curve step (0-based iteration) at which the median pruner stopped it."""
    error: str | None = None


@dataclass(frozen=True)
class BestTrial:
    number: int
    value: float
    params: dict[str, Any]
    run_ids: tuple[str, ...]


@dataclass(frozen=True)
class StudyResult:
    name: str
    storage: str
    """Where the study lives (password masked)."""
    finished: int
    """Trials of the study finished (complete, pruned or failed), this call's included."""
    outcomes: list[TrialOutcome] = field(default_factory=list)
    recovered: int = 0
    """Trials left running by an interrupted call, failed and asked again."""
    best: BestTrial | None = None


# --------------------------------------------------------------------------- the tune file


def load_tune(path: str | Path) -> TuneFile:
    """Read and validate a tune file; every error names the file, the key and its line."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"tune file {path} does not exist")
    source = path.read_text()
    try:
        data = tomllib.loads(source)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{path}: not valid TOML: {exc}") from None
    try:
        return _parse(data, path, source)
    except UserError as exc:
        raise UserError(f"{path}: {exc}{_line_hint(source, str(exc))}") from None


def _parse(data: dict[str, Any], path: Path, source: str) -> TuneFile:
    for key in data:
        if key not in TOP_LEVEL_KEYS:
            raise UserError(
                f"unknown key {key!r}{closest(key, TOP_LEVEL_KEYS)}; valid keys: {', '.join(TOP_LEVEL_KEYS)}"
            )
    kind = data.get("kind", "policy")
    if kind != "policy":
        raise UserError(
            f'kind = {kind!r}: tune searches chapter 3 policies (kind = "policy"), whose validation it maximises'
        )
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not name.strip():
        raise UserError(f"name must be a non-empty string, got {name!r}")
    objective = data.get("objective")
    if objective is None:
        raise UserError(f'missing objective: write objective = "{OBJECTIVES[0]}"')
    if objective not in OBJECTIVES:
        raise UserError(
            f"objective = {objective!r} is not an objective; choose one of {', '.join(OBJECTIVES)}"
            f"{closest(str(objective), OBJECTIVES)}"
        )
    if "base" not in data:
        raise UserError("missing [base]: the spec every trial starts from (as a sweep's [base])")
    base = flat_fields(_table(data, "base"))
    budget = _table(data, "budget")
    _known(budget, "budget", ("total_steps",))
    total_steps = budget.get("total_steps")
    if total_steps is None:
        raise UserError("missing [budget] total_steps: the ppo.total_steps every trial trains")
    if not _is_int(total_steps) or total_steps < 1:
        raise UserError(f"budget.total_steps must be a positive integer, got {total_steps!r}")
    if "ppo.total_steps" in base:
        raise UserError("base.ppo.total_steps: a trial's budget is [budget] total_steps; remove it from [base]")
    search = _search(_table(data, "search"), base)
    sampler = _table(data, "sampler")
    _known(sampler, "sampler", ("seed", "startup_trials"))
    pruner = _table(data, "pruner")
    _known(pruner, "pruner", ("startup_trials", "warmup_steps"))
    tune = TuneFile(
        name=name,
        path=str(path),
        text=source,
        base=base,
        total_steps=total_steps,
        search=search,
        seeds=_seeds(data.get("seeds", [0])),
        objective=objective,
        sampler_seed=_count(sampler, "sampler", "seed", 0),
        sampler_startup=_count(sampler, "sampler", "startup_trials", 10),
        pruner_startup=_count(pruner, "pruner", "startup_trials", 5),
        pruner_warmup=_count(pruner, "pruner", "warmup_steps", 0),
    )
    _probe(tune)
    return tune


def _probe(tune: TuneFile) -> None:
    """Expand specs at the ends of every range (and every choice) as a sweep would, so that a value
    a spec refuses stops the command now; the base must train a policy with a validation."""
    if tune.base.get("controller", "ppo") != "ppo":
        raise UserError(f'base.controller = {tune.base["controller"]!r}: tune trains policies (controller = "ppo")')
    if tune.base.get("validation.every") == 0:
        raise UserError("base.validation.every = 0: the objective is the validation; set validation.every > 0")
    width = max(len(p.extremes()) for p in tune.search)
    for i in range(width):
        case = {p.name: p.extremes()[min(i, len(p.extremes()) - 1)] for p in tune.search}
        try:
            trial_sweep(tune, [case])
        except UserError as exc:
            # "run (field=value, ...).key: problem" -> the problem first, so that its key finds its line
            found = re.match(r"run \((.*?)\)\.(.*)", str(exc), re.S)
            if found is None:
                raise
            raise UserError(f"{found.group(2)} (for a trial at {found.group(1)})") from None


def _search(table: dict[str, Any], base: dict[str, Any]) -> tuple[Param, ...]:
    if not table:
        raise UserError(
            'missing [search]: name at least one field, e.g. "ppo.learning_rate" = { low = 1e-4, high = 3e-3 }'
        )
    valid = field_names(PolicySpec)
    params = []
    for name, value in _ranges(table, valid).items():
        if name in _NOT_SEARCHABLE or name.startswith(_NOT_SEARCHABLE_SECTIONS):
            raise UserError(
                f"search.{name} cannot be searched (seeds, budget, controller, validation and eval are fixed)"
            )
        if name in base:
            raise UserError(f"{name} is both in [base] and in [search]: keep one")
        params.append(_param(name, value))
    return tuple(params)


def _ranges(table: dict[str, Any], valid: list[str], prefix: str = "") -> dict[str, Any]:
    """[search] -> {dotted field: its range table}; a field may be written quoted or as nested tables."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        dotted = prefix + key
        if dotted in valid:
            out[dotted] = value
        elif isinstance(value, dict) and any(v.startswith(dotted + ".") for v in valid):
            out.update(_ranges(value, valid, dotted + "."))
        else:
            raise UserError(f"unknown key search.{dotted}{closest(dotted, valid)}")
    return out


def _param(name: str, value: Any) -> Param:
    where = f"search.{name}"
    if not isinstance(value, dict):
        raise UserError(f"{where} must be a table: {{ low = ..., high = ... }} or {{ choices = [...] }}, got {value!r}")
    kind = _field_type(name)
    if "choices" in value:
        _known(value, where, ("choices",))
        choices = value["choices"]
        if not isinstance(choices, list) or not choices:
            raise UserError(f"{where}.choices must be a non-empty list, got {choices!r}")
        if not all(isinstance(c, bool | int | float | str) for c in choices):
            raise UserError(f"{where}.choices: only numbers, strings and booleans can be choices, got {choices!r}")
        if len(set(map(repr, choices))) != len(choices):
            raise UserError(f"{where}.choices = {choices} repeats a choice")
        return Param(name, choices=tuple(choices))
    _known(value, where, ("low", "high", "log"))
    if "low" not in value or "high" not in value:
        raise UserError(f"{where} needs low and high (or choices)")
    low, high, log = value["low"], value["high"], value.get("log", False)
    if not isinstance(log, bool):
        raise UserError(f"{where}.log must be true or false, got {log!r}")
    if kind is int:
        if not (_is_int(low) and _is_int(high)):
            raise UserError(
                f"{where}: {name} is an integer field: low and high must be integers, got {low!r}, {high!r}"
            )
    elif kind is float:
        if not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in (low, high)):
            raise UserError(f"{where}: low and high must be finite numbers, got {low!r}, {high!r}")
        low, high = float(low), float(high)
    else:
        raise UserError(f"{where}: {name} is not a number; search it with choices = [...]")
    if not low < high:
        raise UserError(f"{where}: low = {low!r} must be below high = {high!r}")
    if log and low <= 0:
        raise UserError(f"{where}: a log range needs low > 0, got low = {low!r}")
    return Param(name, low=low, high=high, log=log, integer=kind is int)


def _field_type(dotted: str) -> Any:
    cls: Any = PolicySpec
    for part in dotted.split("."):
        cls = typing.get_type_hints(cls)[part]
    return cls


def _table(data: dict[str, Any], key: str) -> dict[str, Any]:
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise UserError(f"{key} must be a table ([{key}]), got {value!r}")
    return value


def _known(table: dict[str, Any], where: str, keys: Sequence[str]) -> None:
    for key in table:
        if key not in keys:
            raise UserError(f"unknown key {where}.{key}{closest(key, keys)}; valid keys: {', '.join(keys)}")


def _count(table: dict[str, Any], where: str, key: str, default: int) -> int:
    value = table.get(key, default)
    if not _is_int(value) or value < 0:
        raise UserError(f"{where}.{key} must be an integer >= 0, got {value!r}")
    return int(value)


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _seeds(value: Any) -> tuple[int, ...]:
    if _is_int(value):
        if value < 1:
            raise UserError(f"seeds = {value}: need at least one seed")
        return tuple(range(value))
    if isinstance(value, list) and value and all(_is_int(s) and s >= 0 for s in value):
        if len(set(value)) != len(value):
            raise UserError(f"seeds = {value} repeats a seed")
        return tuple(value)
    raise UserError(f"seeds must be a count or a non-empty list of integers >= 0, got {value!r}")


def _line_hint(source: str, message: str) -> str:
    """' (line N)' for the first key the message names that is set on a line of the file (bare,
    quoted or dotted, or inside an inline table); a key under a table ("pruner.startup_trials") is
    looked for in that table first."""
    lines = source.splitlines()
    for key in re.findall(r"[A-Za-z_][\w.]*", message):
        leaf = key.split(".")[-1]
        if len(leaf) < 3:
            continue
        table = key.partition(".")[0]
        header = next((i for i, line in enumerate(lines) if line.strip().startswith(f"[{table}]")), None)
        spans = [(0, len(lines))]
        if "." in key and header is not None:
            end = next((i for i in range(header + 1, len(lines)) if lines[i].lstrip().startswith("[")), len(lines))
            spans.insert(0, (header + 1, end))
        for start, stop in spans:
            for number in range(start, stop):
                line = lines[number]
                if re.match(rf'\s*"?([\w.]*\.)?{re.escape(leaf)}"?\s*=', line) or re.search(
                    rf"[{{,]\s*{re.escape(leaf)}\s*=", line
                ):
                    return f" (line {number + 1})"
    return ""


# --------------------------------------------------------------------------- trials as a sweep


def trial_sweep(tune: TuneFile, cases: Sequence[dict[str, Any]], name: str | None = None) -> Sweep:
    """The runs of trials with these sampled values (one [[cases]] entry each, x the seeds): a sweep
    over the tune file's base and budget, expanded and validated as a sweep file would be."""
    return sweep_from_text(sweep_text(tune, cases, name or tune.name), f"<tune {tune.path}>")


def sweep_text(tune: TuneFile, cases: Sequence[dict[str, Any]], name: str, header: str = "") -> str:
    """A sweep file (TOML) of the trials `cases`: `ballbot-lab sweep` accepts it."""
    lines = [header.rstrip()] if header else []
    lines += [f"name = {_toml(name)}", 'kind = "policy"', f"seeds = {_toml(list(tune.seeds))}", "", "[base]"]
    lines += [f"{k} = {_toml(v)}" for k, v in {**tune.base, "ppo.total_steps": tune.total_steps}.items()]
    # a trial asked again (after an interruption) has the values of one before it: one case, one run
    unique = {json.dumps(case, sort_keys=True): case for case in cases}
    for case in unique.values():
        lines += ["", "[[cases]]"] + [f"{k} = {_toml(v)}" for k, v in case.items()]
    return "\n".join(lines) + "\n"


def best_toml(tune: TuneFile, best: BestTrial) -> str:
    """The best trial as a sweep file of one case (its sampled values), seeds from the tune file:
    its runs are the trial's runs (same run ids), so `ballbot-lab sweep` finds them done; raise
    `seeds` or `ppo.total_steps` in it to train the choice further."""
    header = (
        f"# The best trial of the study {tune.name!r} ({tune.path}): trial {best.number}, objective "
        f"{tune.objective} = {best.value:.4g} %\n# (mean over seeds {list(tune.seeds)}); runs "
        f"{', '.join(best.run_ids)}. Written by `ballbot-lab tune`."
    )
    case = {p.name: best.params[p.name] for p in tune.search}
    return sweep_text(tune, [case], f"{tune.name}-best", header)


def _toml(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        # repr is the shortest text that reads back as the same double: the run ids stay the same
        return (
            repr(value) if math.isfinite(value) else ("nan" if math.isnan(value) else ("inf" if value > 0 else "-inf"))
        )
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    raise UserError(f"cannot write {value!r} into a TOML file")


def _plain(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


# --------------------------------------------------------------------------- the study's storage


@dataclass(frozen=True)
class StudyStorage:
    """Where the study of a results database lives."""

    url: str
    """Optuna's storage URL."""
    shown: str
    engine_kwargs: dict[str, Any]
    schema: str | None = None
    """PostgreSQL: the schema of the study tables (created on first use)."""
    file: Path | None = None
    """SQLite: the study file."""


def study_storage(db_url: str) -> StudyStorage:
    """The study storage beside the results database `db_url` (any URL `--db` takes): a SQLite file
    beside a SQLite one, the schema `ballbot_optuna` of a PostgreSQL database. Either way Optuna's
    tables, its `alembic_version` among them, never meet ours."""
    url = make_url(normalize_url(db_url))
    backend = url.get_backend_name()
    if backend == "sqlite":
        if not url.database or url.database == ":memory:" or url.database.startswith("file:"):
            raise UserError("tune needs a database file or server: an in-memory SQLite database cannot hold a study")
        db = Path(url.database)
        file = db.with_name(f"{db.stem}.optuna{db.suffix or '.sqlite'}")
        optuna_url = url.set(database=str(file)).render_as_string(hide_password=False)
        return StudyStorage(optuna_url, str(file), {"connect_args": {"timeout": 30}}, file=file)
    if backend == "postgresql":
        kwargs = {"pool_pre_ping": True, "connect_args": {"options": f"-c search_path={PG_SCHEMA}"}}
        rendered = url.render_as_string(hide_password=False)
        return StudyStorage(rendered, f"{mask_url(rendered)} (schema {PG_SCHEMA})", kwargs, schema=PG_SCHEMA)
    raise UserError(
        f"tune keeps its study beside a SQLite or PostgreSQL database, not {backend} ({mask_url(str(url))})"
    )


def _exists(where: StudyStorage) -> bool:
    """Whether the storage was ever created (nothing is created to find out)."""
    if where.file is not None:
        return where.file.exists()
    engine = make_engine(where.url)
    try:
        with engine.connect() as connection:
            return where.schema in inspect(connection).get_schema_names()
    except Exception as exc:  # a server unreachable or refusing us: say which URL, as `open_db` does
        raise UserError(f"cannot open database {mask_url(where.url)}: {exc}") from None
    finally:
        engine.dispose()


def _rdb(where: StudyStorage) -> optuna.storages.RDBStorage:
    import optuna

    if where.schema is not None:
        engine = make_engine(where.url)
        try:
            with engine.begin() as connection:
                connection.execute(text(f'CREATE SCHEMA IF NOT EXISTS "{where.schema}"'))
        finally:
            engine.dispose()
    return optuna.storages.RDBStorage(where.url, engine_kwargs=where.engine_kwargs)


def check_study(tune: TuneFile, db_url: str, *, resume: bool) -> None:
    """Refuse (UserError, nothing written) a new study whose name is taken, a resumed one that does
    not exist or was started from another search, and one another process runs now."""
    where = study_storage(db_url)
    if not _exists(where):
        if resume:
            raise UserError(
                f"no study named {tune.name!r} to resume ({where.shown} does not exist): run without --resume"
            )
        return
    storage = _rdb(where)
    try:
        _check_against(tune, where, storage, resume)
    finally:
        storage.engine.dispose()


def _check_against(tune: TuneFile, where: StudyStorage, storage: Any, resume: bool) -> None:
    import optuna

    names = optuna.get_all_study_names(storage)
    if tune.name in names and not resume:
        raise UserError(
            f"a study named {tune.name!r} exists in {where.shown}: add --resume to continue it, or give the tune "
            "file another name"
        )
    if tune.name not in names:
        if resume:
            raise UserError(
                f"no study named {tune.name!r} in {where.shown} to resume{closest(tune.name, names)}: "
                "run without --resume"
            )
        return
    study = optuna.load_study(study_name=tune.name, storage=storage)
    stored = study.user_attrs.get("definition")
    ours = json.loads(json.dumps(tune.definition()))
    # None with no trial: a call that died right after creating the study; this one adopts it
    if stored != ours and not (stored is None and not study.trials):
        differ = [k for k in ours if stored is None or stored.get(k) != ours[k]]
        raise UserError(
            f"study {tune.name!r} was started from another tune file: its {', '.join(differ)} differ; "
            "give this one another name, or restore the study's"
        )
    coordinator = study.user_attrs.get("coordinator") or {}
    running = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,))
    pid = coordinator.get("pid")
    if running and coordinator.get("host") == socket.gethostname() and pid != os.getpid() and process_alive(pid):
        raise UserError(f"study {tune.name!r} is being run by process {pid} on this host: wait for it or stop it")


# --------------------------------------------------------------------------- the study


def run_study(
    tune: TuneFile,
    store: Store,
    choice: ExecutorChoice,
    run_root: Path,
    *,
    trials: int,
    resume: bool = False,
    on_trial: Callable[[TrialOutcome], None] | None = None,
) -> StudyResult:
    """Run the study of `tune` until it has `trials` finished trials (complete, pruned or failed),
    `choice.jobs` (1) trials at a time; returns what this call told and the best trial so far.

    A new study needs `resume=False` and a free name, a resumed one `resume=True` and the same
    definition (`check_study`). Trials left running by an interrupted call are failed and asked
    again with the same values first: their runs resume from their checkpoints. Raises
    KeyboardInterrupt (runs in flight marked interrupted, their trials left running for a resume).
    """
    import optuna

    check_study(tune, store.url, resume=resume)
    if choice.name not in EXECUTORS:
        raise UserError(f"tune runs its trials with --executor {' or '.join(EXECUTORS)}, not {choice.name}")
    jobs = choice.jobs or 1
    where = study_storage(store.url)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = _rdb(where)
    try:
        if not resume:
            try:
                optuna.create_study(study_name=tune.name, storage=storage, direction="maximize")
            except optuna.exceptions.DuplicatedStudyError:
                raise UserError(f"a study named {tune.name!r} was created meanwhile in {where.shown}") from None
        study = _load(tune, storage, jobs)
        if "definition" not in study.user_attrs:
            study.set_user_attr("definition", tune.definition())
            study.set_user_attr("tune_file", tune.text)
        study.set_user_attr("coordinator", {"host": socket.gethostname(), "pid": os.getpid()})
        recovered = _recover(study)
        finished = len(_finished(study))
        outcomes: list[TrialOutcome] = []
        while finished < trials:
            batch = [study.ask() for _ in range(min(jobs, trials - finished))]
            for outcome in _run_batch(tune, study, batch, store, choice, run_root):
                outcomes.append(outcome)
                finished += 1
                if on_trial is not None:
                    on_trial(outcome)
        return StudyResult(tune.name, where.shown, finished, outcomes, recovered, _best(study))
    finally:
        storage.engine.dispose()


def _load(tune: TuneFile, storage: Any, jobs: int) -> optuna.Study:
    """The study with its TPE sampler and median pruner (neither is stored by Optuna). The sampler's
    seed depends on the trials already there, so a resumed study does not draw its first random
    trials again."""
    import optuna

    existing = len(optuna.load_study(study_name=tune.name, storage=storage).trials)
    seed = int(np.random.SeedSequence([tune.sampler_seed, existing]).generate_state(1)[0])
    sampler = optuna.samplers.TPESampler(
        seed=seed, multivariate=True, constant_liar=jobs > 1, n_startup_trials=tune.sampler_startup
    )
    pruner = optuna.pruners.MedianPruner(n_startup_trials=tune.pruner_startup, n_warmup_steps=tune.pruner_warmup)
    return optuna.load_study(study_name=tune.name, storage=storage, sampler=sampler, pruner=pruner)


def _recover(study: optuna.Study) -> int:
    """Trials a dead call left running: failed, and their values queued to be asked again."""
    import optuna

    running = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,))
    for t in running:
        study.tell(t.number, state=optuna.trial.TrialState.FAIL)
        study.enqueue_trial(t.params, user_attrs={"replaces": t.number})
    return len(running)


def _finished(study: optuna.Study) -> list[optuna.trial.FrozenTrial]:
    """Finished trials, those an interruption failed (and a later trial replaced) left out."""
    import optuna

    trials = study.get_trials(deepcopy=False)
    replaced = {t.user_attrs["replaces"] for t in trials if "replaces" in t.user_attrs}
    done = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED, optuna.trial.TrialState.FAIL)
    return [t for t in trials if t.state in done and t.number not in replaced]


def _run_batch(
    tune: TuneFile,
    study: optuna.Study,
    batch: list[optuna.Trial],
    store: Store,
    choice: ExecutorChoice,
    run_root: Path,
) -> list[TrialOutcome]:
    """Sample the batch, give its runs the pruning rule, run them as part of the study's sweep, tell
    each trial its results."""
    params = {t.number: {p.name: p.suggest(t) for p in tune.search} for t in batch}
    runs: dict[int, tuple[PlannedRun, ...]] = {}
    for t in batch:
        runs[t.number] = trial_sweep(tune, [params[t.number]]).runs
        t.set_user_attr("runs", [r.id for r in runs[t.number]])
    # The sweep holds every trial's runs so far: registering it keeps the earlier ones its members.
    everything = trial_sweep(tune, [t.params for t in study.get_trials(deepcopy=False) if t.params])
    ours = {r.id for rs in runs.values() for r in rs}
    tasks = [task for task in tasks_to_run(store, everything, run_root=run_root) if task.run_id in ours]
    # No trial completes while the batch trains: the completed ones now are those its pruner judges by.
    rule = pruning.rule_from(tune.pruner_startup, tune.pruner_warmup, study.get_trials(deepcopy=False))
    for task in tasks:
        pruning.write_rule(rule, run_root / task.run_id / TRAIN_DIR)
    executors.run(choice, store, tasks, run_root, progress=False, label=tune.name)
    return [_tell(study, t, params[t.number], runs[t.number], store) for t in batch]


def _tell(
    study: optuna.Study,
    trial: optuna.Trial,
    params: dict[str, Any],
    runs: Sequence[PlannedRun],
    store: Store,
) -> TrialOutcome:
    """Tell a trial its runs' results: failed if one did not finish or none has a finite score,
    else `tell_curve`."""
    import optuna

    ids = tuple(r.id for r in runs)
    with store.session() as s:
        records = [store_runs.get_run(s, i) for i in ids]
        metrics = store_results.metrics_of_runs(s, list(ids), prefix="train/")
    error = None
    for i, record in zip(ids, records):
        if record is None or record.status != "done":
            last = (record.error or "").strip().splitlines()[-1:] if record is not None else []
            error = f"run {i} {record.status if record else 'not stored'}" + (f": {last[0]}" if last else "")
            break
    curve, value = _curve_and_objective([metrics[i] for i in ids], [r.spec for r in runs])
    stopped = [int(v) for i in ids for key, _, v in metrics[i] if key == PRUNED_AT]
    if error is None and (value is None or not math.isfinite(value)):
        error = "no finite validation score (every validation fall flagged?)"
    if error is not None:
        trial.set_user_attr("error", error)
        study.tell(trial, state=optuna.trial.TrialState.FAIL)
        return TrialOutcome(trial.number, "failed", params, ids, error=error)
    assert value is not None
    pruned_at = tell_curve(study, trial, curve, value, stopped_at=min(stopped) if stopped else None)
    state = "complete" if pruned_at is None else "pruned"
    return TrialOutcome(trial.number, state, params, ids, value=value, pruned_at=pruned_at)


def tell_curve(
    study: optuna.Study,
    trial: optuna.Trial,
    curve: Sequence[tuple[int, float]],
    value: float,
    *,
    stopped_at: int | None = None,
) -> int | None:
    """Report a trial's validation curve to it step by step: at `stopped_at` (the step its pruner
    stopped one of its runs at), or where the study's pruner says so, the trial is told PRUNED (later
    points unreported, the step returned); else COMPLETE with `value`. The objective is kept as the
    trial's user attribute "objective" either way."""
    import optuna

    trial.set_user_attr("objective", value)
    for step, v in curve:
        if stopped_at is not None and step > stopped_at:
            break
        trial.report(v, step)
        if step == stopped_at or trial.should_prune():
            stopped_at = step
            break
    if stopped_at is None:
        study.tell(trial, value)
        return None
    trial.set_user_attr("pruned_at", stopped_at)
    study.tell(trial, state=optuna.trial.TrialState.PRUNED)
    return stopped_at


def _curve_and_objective(
    metrics: Sequence[list[tuple[str, int, float]]], specs: Sequence[PolicySpec]
) -> tuple[list[tuple[int, float]], float | None]:
    """The seeds' mean validation curve (steps all of them validated at, NaN points left out) and the
    mean objective: each run's best validation score, or its last one with eval.checkpoint "last"."""
    curves = [{step: v for key, step, v in rows if key == CURVE} for rows in metrics]
    steps = sorted(set.intersection(*(set(c) for c in curves))) if curves else []
    curve = [(step, float(np.mean([c[step] for c in curves]))) for step in steps]
    curve = [(step, v) for step, v in curve if math.isfinite(v)]
    values = []
    for rows, c, spec in zip(metrics, curves, specs):
        if spec.eval.checkpoint == "best":
            best = [v for key, _, v in rows if key == BEST]
            values.append(best[0] if best else math.nan)
        else:
            values.append(c[max(c)] if c else math.nan)
    return curve, (float(np.mean(values)) if values else None)


def _best(study: optuna.Study) -> BestTrial | None:
    try:
        t = study.best_trial
    except ValueError:  # no trial completed
        return None
    assert t.value is not None
    return BestTrial(t.number, float(t.value), dict(t.params), tuple(t.user_attrs.get("runs", ())))
