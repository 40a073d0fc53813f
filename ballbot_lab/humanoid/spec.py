"""The humanoid's physics and fall start (chapters 3 and 4): the sections every humanoid spec shares."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from ballbot_lab.core.errors import UserError
from ballbot_lab.core.spec import SimSpec, check_rate
from ballbot_lab.humanoid.calibration_file import default_init, default_physics

ARM_CONFIGURATIONS = ("along", "left_bent", "right_bent", "both_bent")
TRACE_BODIES = 31
"""Bodies of the humanoid model (MjModel.nbody, the world included): the width of a per-step force
trace, for the memory estimates (a test checks it against the model)."""


PHYSICS_HZ = 400.0
"""The humanoid's physics rate: the lowest rate at which the mean and p95 peak F_z of 30 free falls
change by <= 5 % when the timestep is halved, for every contact time constant from 0.01 s to 0.02 s
(`ballbot-lab physics convergence`, docs/fall.md)."""
LEGACY_CONTACT = {"contact_timeconst": 0.02, "contact_dampratio": 1.0}
"""MuJoCo's default solref, which every run before the physics section existed was simulated with."""


@dataclass(frozen=True)
class PhysicsSpec:
    """The physics a humanoid run is measured on: the MuJoCo step and the floor contact's softness.

    Every row of a chapter 3 table must share it (the report refuses to mix). The contact defaults
    come from the shipped calibration (`ballbot_lab/assets/calibration.toml`, fitted by `ballbot-lab
    calibrate --to thesis`); they set every robot geom's `solref` = (timeconst, dampratio), so each
    robot-floor contact has them (docs/model.md).
    """

    hz: float = PHYSICS_HZ
    """Physics rate in Hz, the MuJoCo timestep being 1 / hz; a whole multiple of `sim.sim_hz`."""
    contact_timeconst: float = field(default_factory=default_physics("contact_timeconst"))
    """Contact time constant, seconds (solref[0]): the peak force scales about like its inverse.
    Must be >= 2 / hz, below which MuJoCo would silently clamp it."""
    contact_dampratio: float = field(default_factory=default_physics("contact_dampratio"))
    """Contact damping ratio (solref[1]); 1 is critical damping."""

    def validate(self, where: str, sim: SimSpec | None = None) -> None:
        check_rate(f"{where}.hz", self.hz)
        if sim is not None:
            ratio = self.hz / sim.sim_hz
            if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
                raise UserError(
                    f"{where}.hz = {self.hz:g} is not a whole multiple of sim.sim_hz = {sim.sim_hz:g}: "
                    "the physics must take whole steps between two moves of the target"
                )
        if not 0 < self.contact_timeconst <= 1.0:
            raise UserError(f"{where}.contact_timeconst must be in (0, 1] s, got {self.contact_timeconst}")
        if self.contact_timeconst < 2.0 / self.hz * (1 - 1e-9):
            raise UserError(
                f"{where}.contact_timeconst = {self.contact_timeconst:g} s is below 2 timesteps "
                f"({2.0 / self.hz:g} s at hz = {self.hz:g}), where MuJoCo clamps it; raise hz or the "
                "time constant"
            )
        if not 0 < self.contact_dampratio <= 10.0:
            raise UserError(f"{where}.contact_dampratio must be in (0, 10], got {self.contact_dampratio}")

    @property
    def timestep(self) -> float:
        return 1.0 / self.hz

    def hold(self, sim: SimSpec) -> int:
        """Physics steps per move of the target (per nominal simulator step)."""
        return round(self.hz / sim.sim_hz)

    def steps_per_control(self, sim: SimSpec) -> int:
        """Physics steps per control step."""
        return self.hold(sim) * sim.decimation

    def max_steps(self, sim: SimSpec) -> int:
        """Physics steps of the longest episode."""
        return math.ceil(sim.episode_s * self.hz - 1e-9)


@dataclass(frozen=True)
class FallInit:
    """How a fall starts. MuJoCo is deterministic, so the push is ours (docs/fall.md).

    The trunk starts tilted by an angle drawn uniformly in [tilt_min_deg, tilt_max_deg] about a
    horizontal axis whose heading is drawn uniformly in [heading_min_deg, heading_max_deg], and
    rotating in the direction of the tilt at a rate drawn uniformly in [0, tilt_rate_max_dps].
    The tilt and heading defaults come from the shipped calibration (docs/fall.md).
    """

    tilt_min_deg: float = field(default_factory=default_init("tilt_min_deg"))
    """Smallest initial trunk tilt from vertical, degrees."""
    tilt_max_deg: float = field(default_factory=default_init("tilt_max_deg"))
    """Largest initial trunk tilt from vertical, degrees."""
    heading_min_deg: float = field(default_factory=default_init("heading_min_deg"))
    """Direction of the fall, degrees about z from the robot's forward (+x) axis, towards its left
    (+y): lower bound. 0 falls forward, 90 to the robot's left, 270 to its right."""
    heading_max_deg: float = field(default_factory=default_init("heading_max_deg"))
    """Upper bound of the fall direction, degrees."""
    tilt_rate_max_dps: float = 10.0
    """Largest initial tilt rate, degrees per second, in the direction of the tilt."""
    bent_shoulder_deg: float = field(default_factory=default_init("bent_shoulder_deg"))
    """Shoulder sagittal angle of a bent arm (left_bent, right_bent, both_bent), degrees; negative
    raises the upper arm forward. The thesis does not give its bent pose."""
    bent_elbow_deg: float = field(default_factory=default_init("bent_elbow_deg"))
    """Elbow angle of a bent arm, degrees (0 straight, 90 forearm forward)."""

    def validate(self, where: str) -> None:
        if not 0 <= self.tilt_min_deg <= self.tilt_max_deg < 90:
            raise UserError(
                f"{where}: need 0 <= tilt_min_deg <= tilt_max_deg < 90, got {self.tilt_min_deg}, {self.tilt_max_deg}"
            )
        if not -720 <= self.heading_min_deg <= self.heading_max_deg <= 720:
            raise UserError(
                f"{where}: need -720 <= heading_min_deg <= heading_max_deg <= 720, "
                f"got {self.heading_min_deg}, {self.heading_max_deg}"
            )
        if not -180 <= self.bent_shoulder_deg <= 90:
            raise UserError(
                f"{where}.bent_shoulder_deg must be within the joint's range [-180, 90], got {self.bent_shoulder_deg}"
            )
        if not 0 <= self.bent_elbow_deg <= 143:
            raise UserError(
                f"{where}.bent_elbow_deg must be within the joint's range [0, 143], got {self.bent_elbow_deg}"
            )
        if not 0 <= self.tilt_rate_max_dps <= 3600:
            raise UserError(f"{where}.tilt_rate_max_dps must be in [0, 3600], got {self.tilt_rate_max_dps}")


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


def validate_sections(spec: Any, where: str, *sections: str) -> None:
    """Validate a humanoid spec's shared sections (sim, physics against its sim, init, ground), then
    each of `sections` (e.g. "reward", "action", "ppo") by its own `validate`."""
    spec.sim.validate(f"{where}.sim")
    spec.physics.validate(f"{where}.physics", spec.sim)
    spec.init.validate(f"{where}.init")
    spec.ground.validate(f"{where}.ground")
    for name in sections:
        getattr(spec, name).validate(f"{where}.{name}")


def with_stored_physics(data: dict[str, Any]) -> dict[str, Any]:
    """A stored humanoid spec as the current code reads it. Specs stored before the physics section
    existed were stepped at their simulator rate with MuJoCo's default contact (`LEGACY_CONTACT`),
    whose time constant MuJoCo raised to 2 timesteps where it was shorter: they get that physics,
    stated, instead of today's defaults. (Stored specs hold every field, so `sim` is there.)"""
    if "physics" in data or "sim" not in data:
        return data
    hz = float(data["sim"]["sim_hz"])
    contact = dict(LEGACY_CONTACT, contact_timeconst=max(LEGACY_CONTACT["contact_timeconst"], 2.0 / hz))
    return {**data, "physics": {"hz": hz, **contact}}
