"""Run specs: one frozen, typed object per run, holding every default.

A spec is validated once, where it enters (a TOML sweep file or CLI flags), serialised verbatim into
the database and hashed into the run id. Sweep files only override fields; see `sweep.py`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import types
import typing
from dataclasses import dataclass, field
from typing import Any, ClassVar

from ballbot_lab.errors import UserError, closest

ARM_CONFIGURATIONS = ("along", "left_bent", "right_bent", "both_bent")


@dataclass(frozen=True)
class SimSpec:
    """Simulator settings shared by every job that steps the humanoid."""

    sim_hz: float = 50.0
    """Simulator rate in Hz: the MuJoCo timestep is 1 / sim_hz (the thesis uses 50 and 200)."""
    control_hz: float = 50.0
    """Controller rate in Hz; must divide sim_hz (50/50, 25/200, 12.5/200 in the thesis)."""
    episode_s: float = 5.0
    """Longest episode in seconds (thesis Table 3.1: 5 s)."""

    def validate(self, where: str) -> None:
        if not self.sim_hz > 0:
            raise UserError(f"{where}.sim_hz must be > 0, got {self.sim_hz}")
        if not self.control_hz > 0:
            raise UserError(f"{where}.control_hz must be > 0, got {self.control_hz}")
        ratio = self.sim_hz / self.control_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise UserError(
                f"{where}.control_hz = {self.control_hz} does not divide {where}.sim_hz = {self.sim_hz}: "
                "the controller must run every whole number of simulator steps"
            )
        if not self.episode_s > 0:
            raise UserError(f"{where}.episode_s must be > 0, got {self.episode_s}")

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


@dataclass(frozen=True)
class FallInit:
    """How a fall starts. MuJoCo is deterministic, so the push is ours (docs/fall.md).

    The trunk starts tilted by an angle drawn uniformly in [tilt_min_deg, tilt_max_deg] about a
    horizontal axis whose heading is drawn uniformly in [heading_min_deg, heading_max_deg], and
    rotating in the direction of the tilt at a rate drawn uniformly in [0, tilt_rate_max_dps].
    """

    tilt_min_deg: float = 2.0
    """Smallest initial trunk tilt from vertical, degrees."""
    tilt_max_deg: float = 5.0
    """Largest initial trunk tilt from vertical, degrees."""
    heading_min_deg: float = 0.0
    """Direction of the fall, degrees about z from the robot's forward (+x) axis: lower bound."""
    heading_max_deg: float = 360.0
    """Upper bound of the fall direction, degrees."""
    tilt_rate_max_dps: float = 10.0
    """Largest initial tilt rate, degrees per second, in the direction of the tilt."""

    def validate(self, where: str) -> None:
        if not 0 <= self.tilt_min_deg <= self.tilt_max_deg < 90:
            raise UserError(
                f"{where}: need 0 <= tilt_min_deg <= tilt_max_deg < 90, "
                f"got {self.tilt_min_deg}, {self.tilt_max_deg}"
            )
        if not self.heading_min_deg <= self.heading_max_deg:
            raise UserError(f"{where}: heading_min_deg must be <= heading_max_deg")
        if self.tilt_rate_max_dps < 0:
            raise UserError(f"{where}.tilt_rate_max_dps must be >= 0, got {self.tilt_rate_max_dps}")


@dataclass(frozen=True)
class GroundRule:
    """When a fallen robot counts as lying on the ground (the episode then ends early)."""

    trunk_height_m: float = 0.45
    """The upper trunk's centre of mass must be below this height (upright it is about 0.7 m)."""
    max_speed_mps: float = 0.15
    """...and move slower than this..."""
    settle_s: float = 0.2
    """...for this long without a break."""

    def validate(self, where: str) -> None:
        for name in ("trunk_height_m", "max_speed_mps"):
            if not getattr(self, name) > 0:
                raise UserError(f"{where}.{name} must be > 0, got {getattr(self, name)}")
        if self.settle_s < 0:
            raise UserError(f"{where}.settle_s must be >= 0, got {self.settle_s}")


@dataclass(frozen=True)
class FreeFallSpec:
    """A free fall: the robot falls with its arms held in one pose and no policy; the baseline of
    every chapter 3 table ("Free Fall" rows) and the raw data of the chapter 4 pose dataset."""

    kind: ClassVar[str] = "freefall"

    arms: str = "along"
    """Arm configuration held during the fall: along, left_bent, right_bent, both_bent."""
    episodes: int = 10
    """Number of falls (the thesis tests 10 per setting)."""
    seed: int = 0
    """Seed of the fall initiation; episode i uses the stream (seed, i)."""
    count_ball: bool = False
    """Count the ball's floor contact in the damage metrics. Off: the ball carries the robot's
    weight at all times (about 300 N) and is the wheel, not a body part (docs/model.md)."""
    sim: SimSpec = field(default_factory=SimSpec)
    init: FallInit = field(default_factory=FallInit)
    ground: GroundRule = field(default_factory=GroundRule)

    def validate(self, where: str = "spec") -> None:
        if self.arms not in ARM_CONFIGURATIONS:
            raise UserError(
                f"{where}.arms = {self.arms!r} is not an arm configuration; choose one of "
                f"{', '.join(ARM_CONFIGURATIONS)}{closest(self.arms, ARM_CONFIGURATIONS)}"
            )
        if self.episodes < 1:
            raise UserError(f"{where}.episodes must be at least 1, got {self.episodes}")
        if self.seed < 0:
            raise UserError(f"{where}.seed must be >= 0, got {self.seed}")
        self.sim.validate(f"{where}.sim")
        self.init.validate(f"{where}.init")
        self.ground.validate(f"{where}.ground")


SPEC_KINDS: dict[str, type] = {FreeFallSpec.kind: FreeFallSpec}


def spec_to_dict(spec: Any) -> dict[str, Any]:
    """The spec as plain JSON-able data (nested dicts), every field included."""
    return dataclasses.asdict(spec)


def canonical_json(spec: Any) -> str:
    """Key-sorted, whitespace-free JSON of the kind and every field: what the run id hashes."""
    return json.dumps({"kind": spec.kind, "spec": spec_to_dict(spec)}, sort_keys=True, separators=(",", ":"))


def run_id(spec: Any) -> str:
    """16 hex digits of the SHA-256 of the canonical spec: same resolved spec, same id."""
    return hashlib.sha256(canonical_json(spec).encode()).hexdigest()[:16]


def spec_from_dict(kind: str, data: dict[str, Any], where: str = "spec") -> Any:
    """Build and validate a spec of `kind` from (possibly partial) nested data.

    Unknown keys name the closest valid one; wrong types name the key and the expected type.
    """
    if kind not in SPEC_KINDS:
        raise UserError(f"unknown run kind {kind!r}; choose one of {', '.join(SPEC_KINDS)}{closest(kind, SPEC_KINDS)}")
    spec = _build(SPEC_KINDS[kind], data, where)
    spec.validate(where)
    return spec


def spec_from_json(text: str) -> Any:
    """Inverse of `canonical_json`: the spec stored with a run."""
    payload = json.loads(text)
    return spec_from_dict(payload["kind"], payload["spec"])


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
        if dataclasses.is_dataclass(expected):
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
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "a list",
            dict: "a table"}.get(type(value), type(value).__name__)
