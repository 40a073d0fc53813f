"""The chapter 5 run spec: balance the simplified ballbot under one modelling paradigm.

Defaults are the thesis' section 5.2.2 where it gives a number (200 Hz simulator, 50 Hz velocity
policy, MLP [512, 256, 128], termination at 20 deg, on an action at its limit, or at 40 s in
training); the 120 s test episodes (section 5.3.1 reports a policy that balances "for about a
minute"), the reward weights, the initial perturbation and the PPO details it leaves open are ours
(docs/balance.md says why).

Stored specs are read through `upgrade_stored_balance` (`experiments.Experiment.upgrades`), which
keeps the runs stored before `MODEL_VERSION` 2 meaning what they ran.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

from ballbot_lab.core.errors import UserError, closest
from ballbot_lab.core.spec import MAX_EPISODE_S, MAX_EPISODES, SimSpec, check_count, check_steps, robots_bytes
from ballbot_lab.rl.spec import PPOSpec

PARADIGMS = ("planar", "sphere_rollers", "aniso_capsules", "ideal_omni", "planar_fixed")
BALANCE_CONTROLLERS = ("ppo", "lqr")
LQR_PARADIGMS = ("planar", "aniso_capsules", "ideal_omni", "planar_fixed")
"""The LQR is designed on the linearised trunk-fixed planar model (`planar_fixed`); it drives the
wheel models through the omniwheel kinematics and the thesis' hinge chain (`planar`) as if its
hinges were the trunk-fixed planes (the roller model's bouncing contacts are left out: the thesis
shows no controller for it)."""
C3_PARADIGMS = ("sphere_rollers", "aniso_capsules", "ideal_omni")
"""The three-wheel models, three-fold symmetric about the trunk's z axis (`balance/symmetry.py`)."""
SYMMETRIES = ("none", "c3")
"""`BalanceSpec.symmetry`: the trained policy as it is, or averaged over the three-fold symmetry."""
MODEL_VERSION = 2
"""The version of the chapter 5 models and defaults a spec means (`BalanceSpec.model_version`):
1, every spec stored before the field existed: `planar` was the trunk-fixed linear model (now
`planar_fixed`) and a test episode lasted 40 s; 2: `planar` is the thesis' hinge chain, test
episodes default to 120 s."""
OBS_DIM, ACT_DIM = 18, 3
"""The balance task's observation and action sizes (`balance/task.py`)."""
TRACE_WIDTH = 64
"""Values a test episode records per control step (`balance.task.run_balance_episodes`: qpos of
up to 26, tilt, velocities, gravity, ball position, actions, commands, reward and its terms),
rounded up."""


@dataclass(frozen=True)
class BalanceSimSpec(SimSpec):
    """200 Hz simulator, 50 Hz controller, 40 s training episodes (thesis section 5.2.2; the test
    episodes last `BalanceEvalSpec.duration_s`)."""

    sim_hz: float = 200.0
    control_hz: float = 50.0
    episode_s: float = 40.0


WARP_REFUSAL = "the chapter 5 models step on C MuJoCo's batch only (their task reads its bound arrays)"
WARP_REFUSAL_ANISO = (
    "the anisotropic-capsule wheels are a C collision function patched into MuJoCo's table "
    "(balance/aniso.py), which MuJoCo Warp never calls"
)
"""Why a balancing run refuses `sim.engine = "warp"`, per paradigm (docs/engines.md)."""


@dataclass(frozen=True)
class BalanceInit:
    """The perturbation an episode starts from: the trunk tilted (with the ball under it), uniformly
    drawn in [0, tilt_max_deg] towards a uniform heading, and a tilt rate in [0, rate_max_deg_s]."""

    tilt_max_deg: float = 3.0
    rate_max_deg_s: float = 5.0

    def validate(self, where: str) -> None:
        if not 0 <= self.tilt_max_deg < 20:
            raise UserError(f"{where}.tilt_max_deg must be in [0, 20), got {self.tilt_max_deg}")
        if self.rate_max_deg_s < 0:
            raise UserError(f"{where}.rate_max_deg_s must be >= 0, got {self.rate_max_deg_s}")


@dataclass(frozen=True)
class BalanceRewardSpec:
    """The five terms of thesis eqs. 5.1-5.5, per control step:
    r_o = -w_o (g_x^2 + g_y^2) + c, r_a = w_a sum a^2, r_l = w_l sum (a(t-1) - a(t))^2,
    r_vl = exp(-sum (c_l - v_l)^2 / sigma_l), r_va = exp(-(c_a - v_a)^2 / sigma_a)
    (the thesis prints the exponents without their minus sign; tracking rewards peak at zero error).
    a is the policy action in [-1, 1]; v_l the trunk's horizontal velocity (m/s), v_a its yaw rate
    (rad/s), both in the world frame; the commands c are zero (balancing in place).
    Ours, beside the thesis' five: r_v = w_v |c_l - v_l|^2, a speed penalty whose slope does not
    vanish at large speeds as r_vl's does (`w_v`; 0, off, in runs stored before it existed)."""

    LEGACY: ClassVar[dict[str, Any]] = {"w_v": 0.0}
    """Fields added after runs were stored, at the value those runs had (`core.spec.LEGACY`)."""

    w_o: float = 5.0
    c: float = 1.0
    """With w_o = 5, r_o stays positive up to the 20 deg termination (5 sin^2 20 deg = 0.58)."""
    w_a: float = -0.01
    w_l: float = -0.1
    sigma_l: float = 0.05
    """(m/s)^2: 0.2 m/s of drift halves r_vl. With 0.25 a planar policy learnt to balance while
    rolling away (0.5 m/s still paid 0.37), sped up until its action hit the limit, and fell."""
    sigma_a: float = 0.25
    w_v: float = 0.0
    """Ours, per (m/s)^2 (<= 0): r_v = w_v |c_l - v_l|^2 (docs/balance.md, "Balancing in place")."""

    def validate(self, where: str) -> None:
        if not self.w_o > 0:
            raise UserError(f"{where}.w_o must be > 0 (eq. 5.1), got {self.w_o}")
        if self.w_a > 0 or self.w_l > 0:
            raise UserError(f"{where}: w_a and w_l are penalties (<= 0, eqs. 5.2-5.3), got {self.w_a}, {self.w_l}")
        if self.w_v > 0:
            raise UserError(f"{where}.w_v is a speed penalty (<= 0), got {self.w_v}")
        if not (self.sigma_l > 0 and self.sigma_a > 0):
            raise UserError(f"{where}: sigma_l and sigma_a must be > 0, got {self.sigma_l}, {self.sigma_a}")


@dataclass(frozen=True)
class BalancePPOSpec(PPOSpec):
    """PPO for balancing: MLP [512, 256, 128] ELU, symmetric actor-critic (thesis section 5.2.2);
    2048 robots x 24 steps x 1000 iterations (the planar model's 2048 environments and 1000
    "episodes", read as iterations). Mini-batches of a quarter of the batch; an initial action
    std of 0.3 (a std of 1 would hit the action-limit termination at almost every step); a fixed
    learning rate of 3e-4 (the adaptive schedule, as the action std shrank, ran at 1e-5 to 1e-4 and
    the capsule policies regressed after reaching 40 s episodes; docs/balance.md)."""

    num_envs: int = 2048
    horizon: int = 24
    minibatch_size: int = 12288
    kl_target: float = 0.01
    hidden: tuple[int, ...] = (512, 256, 128)
    activation: str = "elu"
    total_steps: int = 1000 * 2048 * 24
    entropy_coef: float = 0.002
    init_noise_std: float = 0.3
    save_interval: int = 50
    learning_rate: float = 3e-4
    schedule: str = "fixed"
    LEGACY: ClassVar[dict[str, Any]] = {"bf16": False}
    """As `PPOSpec.LEGACY` but the schedule: a balance spec has always stored its own."""


@dataclass(frozen=True)
class BalanceEvalSpec:
    """The test episodes of a trained (or LQR) controller: seeded, `duration_s` long unless it falls."""

    episodes: int = 1
    """Test episodes (thesis: one test episode per model)."""
    seed: int = 1_000_000
    duration_s: float = 120.0
    """Seconds. Longer than the training episodes (`sim.episode_s`, the thesis' 40 s): the thesis'
    planar policy "can maintain balance for about a minute" and then falls (section 5.3.1), which a
    40 s test cannot show. Specs stored before `MODEL_VERSION` 2 ran 40 s."""
    settle_s: float = 5.0
    """Max and RMS tilt are taken after this transient."""
    symmetry: str = "none"
    """Ours: "c3" tests the trained policy averaged over the wheel models' three-fold symmetry
    (`balance.symmetry.symmetrised`), which removes a steady drive the MLP learns along a
    trunk-fixed direction (docs/balance.md, "Balancing in place"); "none", as trained. The training
    is the same either way."""
    LEGACY: ClassVar[dict[str, Any]] = {"symmetry": "none"}
    """Fields added after runs were stored, at the value those runs had (`core.spec.LEGACY`)."""

    def validate(self, where: str) -> None:
        if self.symmetry not in SYMMETRIES:
            raise UserError(
                f"{where}.symmetry = {self.symmetry!r}: choose one of {', '.join(SYMMETRIES)}"
                f"{closest(self.symmetry, SYMMETRIES)}"
            )
        if self.episodes < 1:
            raise UserError(f"{where}.episodes must be at least 1, got {self.episodes}")
        check_count(f"{where}.episodes", self.episodes, MAX_EPISODES, "test episodes", "the thesis tests 1")
        if not 0 < self.duration_s <= MAX_EPISODE_S:
            raise UserError(f"{where}.duration_s must be in (0, {MAX_EPISODE_S:g}] s, got {self.duration_s:g}")
        if not 0 <= self.settle_s < self.duration_s:
            raise UserError(
                f"{where}: need duration_s > 0 and 0 <= settle_s < duration_s, got {self.duration_s}, {self.settle_s}"
            )


@dataclass(frozen=True)
class BalanceSpec:
    """A chapter 5 run: train a balancing policy (or design an LQR) on one paradigm, then test it."""

    kind: ClassVar[str] = "balance"

    paradigm: str = "aniso_capsules"
    """planar, sphere_rollers, aniso_capsules (thesis), ideal_omni or planar_fixed (ours)."""
    controller: str = "ppo"
    """ppo (trained) or lqr (designed on the linearised planar_fixed model, no training)."""
    seed: int = 0
    sim: BalanceSimSpec = field(default_factory=BalanceSimSpec)
    init: BalanceInit = field(default_factory=BalanceInit)
    reward: BalanceRewardSpec = field(default_factory=BalanceRewardSpec)
    saturation: float = 1.0
    """An episode ends when |action| reaches this on any actuator (a in [-1, 1] after clipping;
    thesis: "an action at the maximum allowed magnitude")."""
    max_tilt_deg: float = 20.0
    ppo: BalancePPOSpec = field(default_factory=BalancePPOSpec)
    eval: BalanceEvalSpec = field(default_factory=BalanceEvalSpec)
    model_version: int = MODEL_VERSION
    """Which models and defaults the spec means (`MODEL_VERSION`); set by the code, not by sweeps.
    Its absence from a stored spec marks one stored before version 2 (`upgrade_stored_balance`), so
    it must never get a `LEGACY` value (which `canonical_json` would leave out)."""

    def validate(self, where: str = "spec") -> None:
        if self.model_version != MODEL_VERSION:
            raise UserError(
                f"{where}.model_version = {self.model_version}: this code runs version {MODEL_VERSION} of the "
                "chapter 5 models; leave model_version out (stored runs of older versions are upgraded on reading)"
            )
        if self.paradigm not in PARADIGMS:
            raise UserError(
                f"{where}.paradigm = {self.paradigm!r}: choose one of {', '.join(PARADIGMS)}"
                f"{closest(self.paradigm, PARADIGMS)}"
            )
        if self.controller not in BALANCE_CONTROLLERS:
            raise UserError(
                f"{where}.controller = {self.controller!r}: choose one of "
                f"{', '.join(BALANCE_CONTROLLERS)}{closest(self.controller, BALANCE_CONTROLLERS)}"
            )
        if self.controller == "lqr" and self.paradigm not in LQR_PARADIGMS:
            raise UserError(f"{where}: the LQR baseline runs on {', '.join(LQR_PARADIGMS)}, not {self.paradigm}")
        if self.eval.symmetry == "c3" and (self.paradigm not in C3_PARADIGMS or self.controller != "ppo"):
            raise UserError(
                f'{where}.eval.symmetry = "c3" averages a trained policy over the three wheels of '
                f"{', '.join(C3_PARADIGMS)}; {self.paradigm} with controller {self.controller} has no such policy"
            )
        if self.seed < 0:
            raise UserError(f"{where}.seed must be >= 0, got {self.seed}")
        if not 0 < self.saturation <= 1:
            raise UserError(f"{where}.saturation must be in (0, 1], got {self.saturation}")
        if not 0 < self.max_tilt_deg < 90:
            raise UserError(f"{where}.max_tilt_deg must be in (0, 90), got {self.max_tilt_deg}")
        self.sim.validate(f"{where}.sim")
        if self.sim.engine != "mujoco":
            reason = WARP_REFUSAL_ANISO if self.paradigm == "aniso_capsules" else WARP_REFUSAL
            raise UserError(f'{where}.sim.engine = {self.sim.engine!r}: {reason}; use sim.engine = "mujoco"')
        self.init.validate(f"{where}.init")
        self.reward.validate(f"{where}.reward")
        self.ppo.validate(f"{where}.ppo")
        self.eval.validate(f"{where}.eval")
        training = self.ppo.total_steps * self.sim.decimation if self.controller == "ppo" else 0
        testing = self.eval.episodes * self.eval.duration_s * self.sim.sim_hz
        check_steps(where, training + testing, "ppo.total_steps x simulator steps per control step + test episodes")

    def memory_bytes(self) -> tuple[int, str]:
        """Memory of training or of the test episodes (all at once, each recording every control
        step), whichever is larger."""
        steps = math.ceil(self.eval.duration_s * self.sim.control_hz) + 1
        testing = robots_bytes(self.eval.episodes, steps, TRACE_WIDTH)
        training = self.ppo.memory_bytes(OBS_DIM, ACT_DIM) if self.controller == "ppo" else 0
        if training > testing:
            return training, f"{self.ppo.num_envs} training robots x {self.ppo.horizon} steps"
        return testing, f"{self.eval.episodes} test episodes of {steps} recorded steps"

    def normalized(self) -> BalanceSpec:
        """An LQR run has no training: its ppo and reward sections are reset to the defaults so that
        they do not change its id."""
        if self.controller != "lqr":
            return self
        import dataclasses

        return dataclasses.replace(self, ppo=BalancePPOSpec(), reward=BalanceRewardSpec())


def upgrade_stored_balance(data: dict[str, Any]) -> dict[str, Any]:
    """A stored balance spec as the current code reads it (an `experiments.Experiment` upgrade).

    `model_version` has no `core.spec.LEGACY` value, so every spec stored since version 2
    (`MODEL_VERSION`) holds it; one without it was stored before, when `paradigm = "planar"` was
    the trunk-fixed model and a test episode lasted 40 s. It reads as what it ran: "planar" becomes
    "planar_fixed", a missing `eval.duration_s` becomes 40 (a stored one is kept), and
    `model_version` is set to today's, since the result names today's models. A spec with
    `model_version` is returned unchanged.
    """
    if "model_version" in data:
        return data
    upgraded = {**data, "eval": {"duration_s": 40.0, **data.get("eval", {})}, "model_version": MODEL_VERSION}
    if data.get("paradigm") == "planar":
        upgraded["paradigm"] = "planar_fixed"
    return upgraded
