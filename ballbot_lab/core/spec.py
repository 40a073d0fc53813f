"""Run specs: one frozen, typed object per run, holding every default; this module holds what every kind
shares: the codec (build and validate from nested data, canonical JSON, run id) and the thesis' rates.

A spec is validated once, where it enters (a TOML sweep file or CLI flags), serialised verbatim into
the database and hashed into the run id. Sweep files only override fields; see `sweep.py`. Each
kind's spec class lives in its chapter's package; `experiments.py` maps kind names to them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import types
import typing
from dataclasses import dataclass
from typing import Any, ClassVar

from ballbot_lab.core.errors import UserError, closest

MIN_RATE_HZ = 1.0
"""Slowest simulator, physics or controller rate accepted (a 1 s step). The thesis' slowest controller
runs at 12.5 Hz; below 1 Hz a 5 s fall sees fewer than 5 control steps. It also keeps every ratio of
two rates finite."""
MAX_RATE_HZ = 20_000.0
"""Largest simulator, physics or controller rate accepted (a 50 us step; beyond it nothing runs)."""
MAX_EPISODE_S = 3600.0
"""Longest episode accepted, seconds."""

# Sizes a run may ask for (docs/fall.md, docs/training.md, docs/balance.md). Every kind's `validate`
# checks its counts against them, and the edges that start runs (sweep and spec files, `freefall`,
# `cluster`, `evaluate`) compare the spec's memory estimate with this machine's memory.
MAX_EPISODES = 100_000
"""Most episodes one run (or one pose) may ask for: free falls, test falls, test episodes. Each is a
stored row or a robot simulated at once; the thesis tests 10 to 100."""
MAX_ENVS = 1 << 20
"""Most robots one training steps together (ppo.num_envs): 1,048,576, 128 times the thesis' 8192."""
MAX_SIM_STEPS = 10**12
"""Most physics steps one run may take, training and evaluation together: about 12 days at 10^6
steps/s. The thesis' largest run (chapter 4: 5200 x 4096 x 24 control steps of 32 physics steps)
takes 1.6e10."""
MAX_RUNS = 100_000
"""Most runs a sweep expands to without `--allow-large` (expanding 10^5 takes about 25 s)."""
ROBOT_BYTES = 256 * 1024
"""Memory of one simulated robot (its MjData in a batch, chunk buffers, task state): 160 KiB measured
for the humanoid after a fall, rounded up; the balance models need less."""
ENGINES = ("mujoco", "warp")
"""`sim.engine`: C MuJoCo's `mujoco.batch` (the reference) or MuJoCo Warp (`engines/`)."""
MEMORY_SHARE = 0.9
"""A run whose memory estimate exceeds this share of the machine's physical memory is refused."""


@dataclass(frozen=True)
class SimSpec:
    """The thesis' simulator and controller rates: how an action reaches the actuators.

    For the humanoid (chapters 3-4) `sim_hz` is the thesis' *nominal* simulator rate: the rate at
    which the position target moves, in equal increments between control steps (thesis Fig. 3.2).
    The physics is stepped at `PhysicsSpec.hz`, one rate for every row of a table (docs/fall.md);
    the chapter 5 balance models still step MuJoCo at `sim_hz` (`balance/spec.py`).
    """

    sim_hz: float = 50.0
    """Nominal simulator rate in Hz (the thesis uses 50 and 200): the position target moves once per
    1 / sim_hz. Chapter 5: also the MuJoCo step."""
    control_hz: float = 50.0
    """Controller rate in Hz; must divide sim_hz (50/50, 25/200, 12.5/200 in the thesis)."""
    episode_s: float = 5.0
    """Longest episode in seconds (thesis Table 3.1: 5 s)."""
    engine: str = "mujoco"
    """Ours: what steps the physics. "mujoco": C MuJoCo's `mujoco.batch`, float64 on the CPU, the
    reference; "warp": MuJoCo Warp, float32, on a CUDA GPU or Warp's CPU device (`engines/`; the
    `gpu` extra). A different engine is a different run (float32 trajectories part from float64 ones
    after the first impacts)."""

    LEGACY: ClassVar[dict[str, Any]] = {"engine": "mujoco"}
    """Runs stored before engines were selectable ran on `mujoco.batch` (`LEGACY` below)."""

    def validate(self, where: str) -> None:
        if self.engine not in ENGINES:
            choices = " or ".join(map(repr, ENGINES))
            raise UserError(f"{where}.engine = {self.engine!r}: choose {choices}{closest(self.engine, ENGINES)}")
        for name in ("sim_hz", "control_hz"):
            check_rate(f"{where}.{name}", getattr(self, name))
        ratio = self.sim_hz / self.control_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise UserError(
                f"{where}.control_hz = {self.control_hz} does not divide {where}.sim_hz = {self.sim_hz}: "
                "the controller must run every whole number of simulator steps"
            )
        if not 0 < self.episode_s <= MAX_EPISODE_S:
            raise UserError(f"{where}.episode_s must be in (0, {MAX_EPISODE_S:g}] s, got {self.episode_s:g}")
        if self.episode_s * self.control_hz < 1 - 1e-9:
            raise UserError(
                f"{where}.episode_s = {self.episode_s:g} s is shorter than one control step "
                f"(1 / control_hz = {1 / self.control_hz:g} s)"
            )

    @property
    def timestep(self) -> float:
        return 1.0 / self.sim_hz

    @property
    def decimation(self) -> int:
        """Simulator steps per control step."""
        return round(self.sim_hz / self.control_hz)

    @property
    def max_steps(self) -> int:
        return math.ceil(self.episode_s * self.sim_hz - 1e-9)


def check_rate(where: str, value: float) -> None:
    """A simulator, physics or controller rate must lie in [MIN_RATE_HZ, MAX_RATE_HZ]."""
    if not MIN_RATE_HZ <= value <= MAX_RATE_HZ:
        raise UserError(f"{where} must be in [{MIN_RATE_HZ:g}, {MAX_RATE_HZ:g}] Hz, got {value:g}")


def check_count(where: str, value: int, limit: int, unit: str, hint: str) -> None:
    """A count a run asks for (`where` = `value`) must be at most `limit` `unit`; `hint` says what to
    do instead."""
    if value > limit:
        raise UserError(f"{where} = {_number(value)} is above the limit of {_number(limit)} {unit}; {hint}")


def check_steps(where: str, steps: float, what: str) -> None:
    """The physics steps a run takes (`what`: how they add up) must be at most MAX_SIM_STEPS."""
    if steps > MAX_SIM_STEPS:
        raise UserError(
            f"{where}: {what} = {steps:.3g} physics steps, above the limit of {MAX_SIM_STEPS:.3g} "
            "per run (about 12 days at 10^6 steps/s); shorten it or split it into runs"
        )


def robots_bytes(robots: int, trace_steps: int = 0, trace_width: int = 0) -> int:
    """Memory of `robots` simulated together, each recording a float64 trace of `trace_steps` x
    `trace_width` values."""
    return robots * (ROBOT_BYTES + 8 * trace_steps * trace_width)


def physical_memory() -> int | None:
    """Bytes of physical memory of this machine (None where the OS does not say)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, OSError, ValueError):
        return None


def check_memory(spec: Any, where: str, available: int | None = None) -> None:
    """Refuse a spec whose memory estimate (`spec.memory_bytes()`: bytes and what needs them) is above
    MEMORY_SHARE of `available` (default: this machine's physical memory), before anything starts."""
    estimate = getattr(spec, "memory_bytes", None)
    have = available if available is not None else physical_memory()
    if estimate is None or not have:
        return
    need, what = estimate()
    if need > MEMORY_SHARE * have:
        raise UserError(
            f"{where}: {what} need about {_bytes(need)} of memory, more than {MEMORY_SHARE:.0%} of the "
            f"{_bytes(have)} this machine has; make it smaller"
        )


def _number(value: float) -> str:
    """An integer as written (up to 10^15), anything else in 3 significant digits."""
    return str(value) if isinstance(value, int) and abs(value) < 10**15 else f"{value:.3g}"


def _bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if n < 1024 or unit == "TiB":
            return f"{n:.3g} {unit}"
        n /= 1024
    raise AssertionError("unreachable")


def spec_to_dict(spec: Any) -> dict[str, Any]:
    """The spec as plain JSON-able data (nested dicts), every field included."""
    return dataclasses.asdict(spec)


def flat_fields(table: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested tables -> dotted keys: {"ppo": {"horizon": 24}} -> {"ppo.horizon": 24}."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        if isinstance(value, dict):
            out.update(flat_fields(value, f"{prefix}{key}."))
        else:
            out[prefix + key] = value
    return out


LEGACY = "LEGACY"
"""A spec class (or section class) may name, in a class attribute `LEGACY: ClassVar[dict]`, fields
added after runs were stored, each with the value (plain data) those runs had. `canonical_json`
leaves such a field out while it holds that value, so a spec stored before the field existed keeps
its run id; `with_legacy` fills it back when a stored spec is read, so it reads as what it ran."""


def canonical_json(spec: Any) -> str:
    """Key-sorted, whitespace-free JSON of the kind and every field (but fields at their `LEGACY`
    value, at any depth): what the run id hashes and the database stores."""
    return json.dumps({"kind": spec.kind, "spec": _identity(spec)}, sort_keys=True, separators=(",", ":"))


def _identity(spec: Any) -> dict[str, Any]:
    legacy: dict[str, Any] = getattr(type(spec), LEGACY, {})
    out: dict[str, Any] = {}
    for f in dataclasses.fields(spec):
        value = getattr(spec, f.name)
        section = dataclasses.is_dataclass(value) and not isinstance(value, type)
        data = _identity(value) if section else value
        plain = spec_to_dict(value) if section else value
        if f.name in legacy and json.loads(json.dumps(plain)) == legacy[f.name]:
            continue
        out[f.name] = data
    return out


def with_legacy(cls: type, data: dict[str, Any]) -> dict[str, Any]:
    """Stored spec data of class `cls` with every absent `LEGACY` field (at any depth) at its legacy
    value: what the runs stored before that field existed did (the inverse of `canonical_json`)."""
    out = {**getattr(cls, LEGACY, {}), **data}
    hints = typing.get_type_hints(cls)
    for name, value in out.items():
        section = hints.get(name)
        if isinstance(section, type) and dataclasses.is_dataclass(section) and isinstance(value, dict):
            out[name] = with_legacy(section, value)
    return out


def run_id(spec: Any) -> str:
    """16 hex digits of the SHA-256 of the canonical spec: same resolved spec, same id."""
    return hashlib.sha256(canonical_json(spec).encode()).hexdigest()[:16]


def build_spec(cls: type, data: dict[str, Any], where: str = "spec") -> Any:
    """Build and validate a spec of class `cls` from (possibly partial) nested data.

    Unknown keys name the closest valid one; wrong types name the key and the expected type.
    `kinds.spec_from_dict` is the same by kind name.
    """
    spec = _build(cls, data, where)
    spec.validate(where)
    return spec.normalized() if hasattr(spec, "normalized") else spec


def field_names(cls: type, prefix: str = "") -> list[str]:
    """Every settable field as a dotted path (sim.sim_hz, init.tilt_max_deg, ...)."""
    names = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            names += field_names(hints[f.name], f"{prefix}{f.name}.")
        else:
            names.append(prefix + f.name)
    return names


def _build(cls: type, data: Any, where: str) -> Any:
    if not isinstance(data, dict):
        raise UserError(f"{where} must be a table of settings, got {_type_name(data)} {data!r}")
    hints = typing.get_type_hints(cls)
    known = {f.name: f for f in dataclasses.fields(cls)}
    unknown = [k for k in data if k not in known]
    if unknown:
        key = unknown[0]
        raise UserError(f"unknown key {where}.{key}{closest(key, known)}; valid keys: {', '.join(known)}")
    values = {}
    for name, value in data.items():
        expected = hints[name]
        if isinstance(expected, type) and dataclasses.is_dataclass(expected):
            values[name] = _build(expected, value, f"{where}.{name}")
        else:
            values[name] = _coerce(value, expected, f"{where}.{name}")
    return cls(**values)


def _coerce(value: Any, expected: Any, where: str) -> Any:
    """Check a scalar against its declared type; ints are accepted for floats (50 means 50.0)."""
    if expected is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise UserError(f"{where} must be a number, got {_type_name(value)} {value!r}")
        if not math.isfinite(value):
            raise UserError(f"{where} must be finite, got {value!r}")
        return float(value)
    if expected is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise UserError(f"{where} must be an integer, got {_type_name(value)} {value!r}")
        return value
    if expected is bool:
        if not isinstance(value, bool):
            raise UserError(f"{where} must be true or false, got {_type_name(value)} {value!r}")
        return value
    if expected is str:
        if not isinstance(value, str):
            raise UserError(f"{where} must be a string, got {_type_name(value)} {value!r}")
        return value
    origin = typing.get_origin(expected)
    if origin is tuple:
        item = typing.get_args(expected)[0]
        if not isinstance(value, (list, tuple)):
            raise UserError(f"{where} must be a list, got {_type_name(value)} {value!r}")
        return tuple(_coerce(v, item, f"{where}[{i}]") for i, v in enumerate(value))
    if origin in (typing.Union, types.UnionType) and type(None) in typing.get_args(expected):
        if value is None:
            return None
        inner = next(a for a in typing.get_args(expected) if a is not type(None))
        return _coerce(value, inner, where)
    raise TypeError(f"spec field {where} has an unsupported type {expected!r}")


def _type_name(value: Any) -> str:
    return {
        bool: "a boolean",
        int: "an integer",
        float: "a number",
        str: "a string",
        list: "a list",
        dict: "a table",
    }.get(type(value), type(value).__name__)
