"""Sweep files: TOML -> a validated list of run specs.

```toml
name = "freefall"            # optional, defaults to the file name
kind = "freefall"            # the job every run of the sweep performs
seeds = [0, 1, 2]            # or a count: seeds = 3 means 0, 1, 2

[base]                       # overrides applied to every run
episodes = 10

[grid]                       # cartesian product of every list
arms = ["along", "left_bent", "right_bent", "both_bent"]
sim.sim_hz = [50.0, 200.0]

[[cases]]                    # explicit combinations (crossed with the grid when both are given)
sim = { sim_hz = 200.0, control_hz = 25.0 }
```
Runs = grid x cases x seeds, each resolved onto the spec defaults and validated before anything runs.
A sweep expanding to more than `core.spec.MAX_RUNS` runs is refused unless `allow_large`; two equal
[[cases]] are refused, and runs that resolve to the same spec are kept once, with a note.
"""

from __future__ import annotations

import itertools
import math
import re
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ballbot_lab.core.errors import UserError, closest
from ballbot_lab.core.spec import MAX_RUNS, check_memory, field_names, physical_memory, run_id
from ballbot_lab.experiments import SPEC_KINDS, SWEEP_KINDS, spec_from_dict

TOP_LEVEL_KEYS = ("name", "kind", "seeds", "base", "grid", "cases", "description")
RUN_KEYS = ("base", "grid", "cases", "seeds")
"""The keys that define runs: a sweep file with none of them is refused (no runs defined)."""
MAX_NAME = 100
"""Longest sweep name, characters (it is stored, listed and typed in `--sweep NAME`)."""
MAX_FILE_BYTES = 16 * 1024 * 1024
"""Largest sweep or spec file read; the thesis' sweeps are a few KiB."""
ProgressCallback = Callable[[int, int], None]
"""`on_progress(expanded, total)`, called while a sweep expands."""


@dataclass(frozen=True)
class PlannedRun:
    """One run of a sweep: its id, its position in the sweep and its resolved spec."""

    id: str
    position: int
    spec: Any
    factors: tuple[str, ...] = ()
    """The dotted spec fields its [grid] combination and its [[cases]] entry set (what `--dry-run`
    shows even where the value is the default)."""


@dataclass(frozen=True)
class Sweep:
    name: str
    kind: str
    path: str
    text: str
    runs: tuple[PlannedRun, ...]
    notes: tuple[str, ...] = ()
    """What the expansion merged (runs resolving to one spec), to print as warnings."""


def load_sweep(
    path: str | Path,
    *,
    allow_large: bool = False,
    check_memory: bool = True,
    on_progress: ProgressCallback | None = None,
    engine: str | None = None,
) -> Sweep:
    """Read, expand and validate a sweep file; every error names the file, the key and its line.

    More than MAX_RUNS runs are refused unless `allow_large`. `check_memory`: refuse a run whose
    memory estimate does not fit this machine (off where the runs execute elsewhere). `engine`
    (`--engine`): every run's `sim.engine`, whatever the file says."""
    path = Path(path)
    text, data = _read_toml(path, "sweep file")
    try:
        if engine is not None:
            with_engine(data, engine)
        return _expand(data, path, text, allow_large=allow_large, memory=check_memory, on_progress=on_progress)
    except UserError as exc:
        raise UserError(f"{path}: {exc}{_line_hint(text, str(exc))}") from None


def sweep_from_text(text: str, label: str) -> Sweep:
    """A sweep a command generates (e.g. `physics convergence`): TOML text, labelled `label` where a
    file path would be; the same expansion and validation as a file's."""
    data = tomllib.loads(text)
    return _expand(data, Path(label), text)


def _read_toml(path: Path, what: str) -> tuple[str, dict[str, Any]]:
    """The text and data of a TOML file; a missing, unreadable, binary or malformed one is a UserError."""
    if path.is_dir():
        raise UserError(f"{what} {path} is a directory, not a TOML file")
    if not path.exists():
        raise UserError(f"{what} {path} does not exist")
    if not path.is_file():
        raise UserError(f"{what} {path} is not a regular file")
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise UserError(f"{what} {path} is {size / 2**20:.0f} MiB, above the limit of 16 MiB for a TOML file")
        raw = path.read_bytes()
    except OSError as exc:
        raise UserError(f"{what} {path} cannot be read: {exc.strerror}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UserError(
            f"{what} {path} is not a UTF-8 text file (byte {raw[exc.start]:#04x} at offset {exc.start}); "
            "TOML files are UTF-8 text"
        ) from None
    try:
        return text, tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{path}: not valid TOML: {exc}") from None


def _expand(
    data: dict[str, Any],
    path: Path,
    text: str,
    *,
    allow_large: bool = False,
    memory: bool = True,
    on_progress: ProgressCallback | None = None,
) -> Sweep:
    kind, name = _kind_and_name(data, path)
    valid = field_names(SPEC_KINDS[kind])
    base = _flatten(_table(data, "base"), "base", valid)
    grid = _flatten(_table(data, "grid"), "grid", valid)
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise UserError(f"grid.{key} must be a non-empty list of values, got {values!r}")
    cases = _cases(data, valid)
    seeds = _seeds(data.get("seeds"))
    if seeds is not None and ("seed" in base or "seed" in grid or any("seed" in c for c in cases)):
        raise UserError("seed is set both by 'seeds' and inside base/grid/cases: keep one")
    total = math.prod(len(v) for v in grid.values()) * len(cases) * len(seeds or [None])
    if total > MAX_RUNS and not allow_large:
        raise UserError(
            f"the sweep expands to {total} runs, above the limit of {MAX_RUNS} runs; pass --allow-large "
            "to expand it anyway (about 4000 runs a second)"
        )
    runs, merged = _planned_runs(kind, base, grid, cases, seeds, total, memory, on_progress)
    notes = (
        (
            f"{merged} of the {total} combinations resolve to a run listed already (they differ only in "
            "settings that change nothing for that run, such as a free fall's nominal sim rates or a "
            "scripted reflex's training seed): kept once",
        )
        if merged
        else ()
    )
    return Sweep(name=name, kind=kind, path=str(path), text=text, runs=tuple(runs), notes=notes)


def _kind_and_name(data: dict[str, Any], path: Path) -> tuple[str, str]:
    """The sweep's kind and name, its top-level keys checked; at least one key must define runs."""
    for key in data:
        if key not in TOP_LEVEL_KEYS:
            raise UserError(
                f"unknown key {key!r}{closest(key, TOP_LEVEL_KEYS)}; valid keys: {', '.join(TOP_LEVEL_KEYS)}"
            )
    kind = data.get("kind", "freefall")
    if not isinstance(kind, str) or kind not in SWEEP_KINDS:
        raise UserError(
            f"kind = {kind!r} is not a kind a sweep runs; choose one of {', '.join(SWEEP_KINDS)}"
            f"{closest(str(kind), SWEEP_KINDS)}"
        )
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not name.strip() or not name.isprintable():
        shown = repr(name) if len(repr(name)) <= 60 else repr(name)[:57] + "..."
        raise UserError(f"name must be a non-empty string of printable characters, got {shown}")
    if len(name) > MAX_NAME:
        raise UserError(f"name is {len(name)} characters long, above the limit of {MAX_NAME}")
    if not any(key in data for key in RUN_KEYS):
        raise UserError("no runs defined: give [base], [grid], [[cases]] or seeds")
    return kind, name


def _cases(data: dict[str, Any], valid: list[str]) -> list[dict[str, Any]]:
    """The [[cases]] tables, flattened ([{}] without any); two equal ones are refused."""
    cases_raw = data.get("cases", [])
    if not isinstance(cases_raw, list) or not all(isinstance(c, dict) for c in cases_raw):
        raise UserError("cases must be an array of tables: write each case as [[cases]]")
    cases = [_flatten(c, f"cases[{i}]", valid) for i, c in enumerate(cases_raw)] or [{}]
    for i, case in enumerate(cases):
        if case in cases[:i]:
            raise UserError(f"cases[{i}] repeats cases[{cases.index(case)}]: each [[cases]] entry must differ")
    return cases


def _planned_runs(
    kind: str,
    base: dict[str, Any],
    grid: dict[str, list[Any]],
    cases: list[dict[str, Any]],
    seeds: Sequence[int] | None,
    total: int,
    memory: bool,
    on_progress: ProgressCallback | None,
) -> tuple[list[PlannedRun], int]:
    """Every (grid combination, case, seed) as a validated spec, in order; runs that resolve to a spec
    listed already are counted (returned second), not listed twice."""
    available = physical_memory() if memory else None
    runs: list[PlannedRun] = []
    seen: set[str] = set()
    merged = 0
    keys = list(grid)
    combos = (dict(zip(keys, values, strict=True)) for values in itertools.product(*(grid[k] for k in keys)))
    for done, (combo, case, seed) in enumerate(
        itertools.product(combos, cases, seeds if seeds is not None else [None]), start=1
    ):
        overrides = {**base, **combo, **case}
        if seed is not None:
            overrides["seed"] = seed
        where = _describe(combo, case)
        spec = spec_from_dict(kind, _nest(overrides), where=where)
        if available:
            check_memory(spec, where, available)
        rid = run_id(spec)
        if rid in seen:
            merged += 1
        else:
            seen.add(rid)
            runs.append(PlannedRun(rid, len(runs), spec, factors=tuple({**combo, **case})))
        if on_progress is not None and (done % 1000 == 0 or done == total):
            on_progress(done, total)
    return runs, merged


def _table(data: dict[str, Any], key: str) -> dict[str, Any]:
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise UserError(f"{key} must be a table ([{key}]), got {value!r}")
    return value


def _flatten(table: dict[str, Any], where: str, valid: list[str], prefix: str = "") -> dict[str, Any]:
    """Nested TOML tables -> dotted spec paths, each checked against the spec's fields."""
    flat: dict[str, Any] = {}
    for key, value in table.items():
        dotted = prefix + key
        section = [v for v in valid if v.startswith(dotted + ".")]
        if isinstance(value, dict) and section:
            flat.update(_flatten(value, where, valid, dotted + "."))
        elif section:
            shown = ", ".join(v.removeprefix(dotted + ".") for v in section[:3])
            raise UserError(
                f"{where}.{dotted} must be a table of settings ({shown}, ...), got {_kind_of(value)} {value!r}"
            )
        elif dotted in valid:
            flat[dotted] = value
        else:
            raise UserError(f"unknown key {where}.{dotted}{closest(dotted, valid)}")
    return flat


def _kind_of(value: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "a list"}.get(
        type(value), type(value).__name__
    )


def _nest(flat: dict[str, Any]) -> dict[str, Any]:
    nested: dict[str, Any] = {}
    for dotted, value in flat.items():
        *parents, leaf = dotted.split(".")
        node = nested
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return nested


def _seeds(value: Any) -> Sequence[int] | None:
    if value is None:
        return None
    if isinstance(value, bool):
        raise UserError(f"seeds must be a count or a list of integers, got {value!r}")
    if isinstance(value, int):
        if value < 1:
            raise UserError(f"seeds = {value}: need at least one seed")
        return range(value)  # not a list: a huge count is refused by the run limit before it is expanded
    if isinstance(value, list) and value and all(isinstance(s, int) and not isinstance(s, bool) for s in value):
        if len(set(value)) != len(value):
            raise UserError(f"seeds = {value} repeats a seed")
        return list(value)
    raise UserError(f"seeds must be a count or a non-empty list of integers, got {value!r}")


def _describe(combo: dict[str, Any], case: dict[str, Any]) -> str:
    parts = [f"{k}={v!r}" for k, v in {**combo, **case}.items()]
    return f"run ({', '.join(parts)})" if parts else "run"


def _line_hint(text: str, message: str) -> str:
    """' (line N)' for the first key the message names that appears on a line of the file."""
    for key in re.findall(r"([A-Za-z_][\w.]*)", message):
        leaf = key.split(".")[-1]
        if len(leaf) < 3:
            continue
        for number, line in enumerate(text.splitlines(), start=1):
            if re.match(rf"\s*(\"?[\w.]*\.)?{re.escape(leaf)}\"?\s*=", line):
                return f" (line {number})"
    return ""


def load_spec_file(path: str | Path, kind: str | tuple[str, ...], engine: str | None = None) -> Any:
    """One run's spec from a TOML file of its fields (nested tables for sim, ppo, ...). `kind`: the
    kind a file without a `kind` key has, or the kinds this command runs (the first the default).
    `engine` (`--engine`): the run's `sim.engine`, whatever the file says."""
    path = Path(path)
    text, data = _read_toml(path, "spec file")
    kinds = (kind,) if isinstance(kind, str) else kind
    if not data:
        raise UserError(f"spec file {path} has no settings: give at least its kind (kind = {kinds[0]!r})")
    try:
        if engine is not None:
            _sim_table(data, "spec")["engine"] = engine
        stated = data.pop("kind", kinds[0])
        if stated not in kinds:
            raise UserError(f"kind = {stated!r}, but this command runs {' or '.join(map(repr, kinds))} specs")
        spec = spec_from_dict(stated, data, where="spec")
        check_memory(spec, "spec")
        return spec
    except UserError as exc:
        raise UserError(f"{path}: {exc}{_line_hint(text, str(exc))}") from None


def with_engine(data: dict[str, Any], engine: str) -> None:
    """Sweep data whose every run has `sim.engine = engine` (`--engine`): set in [base], and where a
    case or the grid names the engine, replaced."""
    _sim_table(data.setdefault("base", {}), "base")["engine"] = engine
    grid = data.get("grid")
    if isinstance(grid, dict) and isinstance(grid.get("sim"), dict) and "engine" in grid["sim"]:
        grid["sim"]["engine"] = [engine]
    cases = data.get("cases")
    for case in cases if isinstance(cases, list) else []:
        if isinstance(case, dict) and isinstance(case.get("sim"), dict) and "engine" in case["sim"]:
            case["sim"]["engine"] = engine


def _sim_table(table: Any, where: str) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise UserError(f"{where} must be a table")
    sim = table.setdefault("sim", {})
    if not isinstance(sim, dict):
        raise UserError(f"{where}.sim must be a table, got {type(sim).__name__}")
    return sim
