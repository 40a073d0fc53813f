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
"""

from __future__ import annotations

import itertools
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ballbot_lab.core.errors import UserError, closest
from ballbot_lab.core.spec import field_names, run_id
from ballbot_lab.experiments import SPEC_KINDS, SWEEP_KINDS, spec_from_dict

TOP_LEVEL_KEYS = ("name", "kind", "seeds", "base", "grid", "cases", "description")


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


def load_sweep(path: str | Path) -> Sweep:
    """Read, expand and validate a sweep file; every error names the file, the key and its line."""
    path = Path(path)
    text, data = _read_toml(path, "sweep file")
    try:
        return _expand(data, path, text)
    except UserError as exc:
        raise UserError(f"{path}: {exc}{_line_hint(text, str(exc))}") from None


def sweep_from_text(text: str, label: str) -> Sweep:
    """A sweep a command generates (e.g. `physics convergence`): TOML text, labelled `label` where a
    file path would be; the same expansion and validation as a file's."""
    data = tomllib.loads(text)
    return _expand(data, Path(label), text)


def _read_toml(path: Path, what: str) -> tuple[str, dict[str, Any]]:
    if not path.is_file():
        raise UserError(f"{what} {path} does not exist")
    text = path.read_text()
    try:
        return text, tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{path}: not valid TOML: {exc}") from None


def _expand(data: dict[str, Any], path: Path, text: str) -> Sweep:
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
    if not isinstance(name, str) or not name.strip():
        raise UserError(f"name must be a non-empty string, got {name!r}")
    valid = field_names(SPEC_KINDS[kind])

    base = _flatten(_table(data, "base"), "base", valid)
    grid = _flatten(_table(data, "grid"), "grid", valid)
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise UserError(f"grid.{key} must be a non-empty list of values, got {values!r}")
    cases_raw = data.get("cases", [])
    if not isinstance(cases_raw, list) or not all(isinstance(c, dict) for c in cases_raw):
        raise UserError("cases must be an array of tables: write each case as [[cases]]")
    cases = [_flatten(c, f"cases[{i}]", valid) for i, c in enumerate(cases_raw)] or [{}]
    seeds = _seeds(data.get("seeds"))
    if seeds is not None and ("seed" in base or "seed" in grid or any("seed" in c for c in cases)):
        raise UserError("seed is set both by 'seeds' and inside base/grid/cases: keep one")

    keys = list(grid)
    combos = [dict(zip(keys, values)) for values in itertools.product(*(grid[k] for k in keys))]
    runs: list[PlannedRun] = []
    seen: set[str] = set()
    for combo, case in itertools.product(combos, cases):
        for seed in seeds if seeds is not None else [None]:
            overrides = {**base, **combo, **case}
            if seed is not None:
                overrides["seed"] = seed
            where = _describe(combo, case)
            spec = spec_from_dict(kind, _nest(overrides), where=where)
            rid = run_id(spec)
            if rid not in seen:
                seen.add(rid)
                runs.append(PlannedRun(rid, len(runs), spec, factors=tuple({**combo, **case})))
    return Sweep(name=name, kind=kind, path=str(path), text=text, runs=tuple(runs))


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
        if isinstance(value, dict) and any(v.startswith(dotted + ".") for v in valid):
            flat.update(_flatten(value, where, valid, dotted + "."))
        elif dotted in valid:
            flat[dotted] = value
        else:
            raise UserError(f"unknown key {where}.{dotted}{closest(dotted, valid)}")
    return flat


def _nest(flat: dict[str, Any]) -> dict[str, Any]:
    nested: dict[str, Any] = {}
    for dotted, value in flat.items():
        *parents, leaf = dotted.split(".")
        node = nested
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return nested


def _seeds(value: Any) -> list[int] | None:
    if value is None:
        return None
    if isinstance(value, bool):
        raise UserError(f"seeds must be a count or a list of integers, got {value!r}")
    if isinstance(value, int):
        if value < 1:
            raise UserError(f"seeds = {value}: need at least one seed")
        return list(range(value))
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


def load_spec_file(path: str | Path, kind: str | tuple[str, ...]) -> Any:
    """One run's spec from a TOML file of its fields (nested tables for sim, ppo, ...). `kind`: the
    kind a file without a `kind` key has, or the kinds this command runs (the first the default)."""
    path = Path(path)
    text, data = _read_toml(path, "spec file")
    kinds = (kind,) if isinstance(kind, str) else kind
    try:
        stated = data.pop("kind", kinds[0])
        if stated not in kinds:
            raise UserError(f"kind = {stated!r}, but this command runs {' or '.join(map(repr, kinds))} specs")
        return spec_from_dict(stated, data, where="spec")
    except UserError as exc:
        raise UserError(f"{path}: {exc}{_line_hint(text, str(exc))}") from None
