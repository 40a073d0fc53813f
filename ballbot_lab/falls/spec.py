"""Chapter 3's run specs: a free fall of one arm configuration, and a policy (train + test falls)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, ClassVar

from ballbot_lab.core.errors import UserError, closest
from ballbot_lab.core.spec import MAX_EPISODES, SimSpec, check_count, check_steps, robots_bytes
from ballbot_lab.humanoid.spec import (
    ARM_CONFIGURATIONS,
    TRACE_BODIES,
    FallInit,
    GroundRule,
    PhysicsSpec,
    validate_sections,
)
from ballbot_lab.rl.spec import PPOSpec

TRAIN_CONFIGURATIONS = ARM_CONFIGURATIONS + ("mixed",)
"""`mixed`: one of the four drawn at every episode start (thesis section 3.2)."""
REWARD_VARIANTS = ("baseline", "momentum", "mean", "dense")
CONTROLLERS = ("ppo", "reflex")
FALLS_AT_ONCE = 64
"""Free falls the free-fall job steps together (`freefall_job.BATCH_SIMS`)."""
EPISODE_ROW_BYTES = 8 * 1024
"""Memory of one stored episode row while the run's results are collected (its per-body maxima)."""
OBS_DIM, ACT_DIM = 52, 14
"""The fall task's observation and action sizes (`falls/task.py`)."""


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
    physics: PhysicsSpec = field(default_factory=PhysicsSpec)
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
        check_count(f"{where}.episodes", self.episodes, MAX_EPISODES, "falls per run", "split them into seeds")
        if self.seed < 0:
            raise UserError(f"{where}.seed must be >= 0, got {self.seed}")
        validate_sections(self, where)
        check_steps(where, self.episodes * self.physics.max_steps(self.sim), "episodes x steps per episode")

    def memory_bytes(self) -> tuple[int, str]:
        """Memory of the job: the falls stepped together, each with its per-step F_z trace."""
        at_once, steps = min(self.episodes, FALLS_AT_ONCE), self.physics.max_steps(self.sim)
        need = robots_bytes(at_once, steps, TRACE_BODIES) + self.episodes * EPISODE_ROW_BYTES
        return need, f"{at_once} falls at once with {steps}-step force traces"

    def normalized(self) -> FreeFallSpec:
        """A free fall moves no target, so the nominal rates change nothing: they are reset to their
        defaults and the run id depends only on the physics, the start and the episode length."""
        return dataclasses.replace(self, sim=SimSpec(episode_s=self.sim.episode_s, engine=self.sim.engine))


@dataclass(frozen=True)
class RewardSpec:
    """The chapter 3 rewards (eqs. 3.1-3.10) with the weights of Tables 3.2-3.4.

    Every term is multiplied by `scale`, the same for all variants: the thesis' raw squared-newton
    end rewards (about 1e5 at a 2 kN impact) are far too large for a critic (docs/rewards.md).
    """

    variant: str = "baseline"
    """baseline (r_m every step, r_eb + r_ej at the end), momentum (+ r_em), mean (end terms use the
    mean of the top_k largest S_c and S_y), dense (running maxima every step, no r_m)."""
    w_b: float = -0.005
    """Body contact force weight (Tables 3.2-3.4)."""
    w_j: float = -0.05
    """Joint yank weight."""
    w_m: float = -0.00005
    """Momentum change weight (Table 3.3; momentum variant only)."""
    w_v: float = -0.005
    """Mid-episode joint velocity weight (eq. 3.1)."""
    scale: float = 1e-5
    """Factor applied to every term of every variant."""
    top_k: int = 5
    """Values averaged by the mean variant (the thesis' k = 5)."""

    def validate(self, where: str) -> None:
        if self.variant not in REWARD_VARIANTS:
            raise UserError(
                f"{where}.variant = {self.variant!r}: choose one of {', '.join(REWARD_VARIANTS)}"
                f"{closest(self.variant, REWARD_VARIANTS)}"
            )
        if not self.scale > 0:
            raise UserError(f"{where}.scale must be > 0, got {self.scale}")
        if self.top_k != 5:
            raise UserError(f"{where}.top_k: only the thesis' k = 5 is implemented, got {self.top_k}")


@dataclass(frozen=True)
class ActionSpec:
    """Velocity-based arm control (thesis Fig. 3.2): an action in [-1, 1] per arm joint is a joint
    velocity in units of `max_joint_velocity`, integrated into the position target over one control
    step and applied in equal increments at every simulator step, within the joint limits."""

    max_joint_velocity: float = 4.0
    """rad/s at action 1. With 1 rad/s a fall (about 0.65 s) leaves too little motion to matter."""

    def validate(self, where: str) -> None:
        if not self.max_joint_velocity > 0:
            raise UserError(f"{where}.max_joint_velocity must be > 0, got {self.max_joint_velocity}")


OBS_FRAMES = ("world", "base")


@dataclass(frozen=True)
class ObservationSpec:
    """The frame of the root's linear velocity in the observation. The thesis (section 4.3.1, its
    chapter 4 policies; chapter 3 does not say): "The root orientation and velocities are aligned
    with those of the robot's base". `world` (ours, and what every run stored before this field had):
    the linear velocity in the world frame, as MuJoCo's free joint gives it; `base`: rotated into the
    trunk's frame (the thesis' reading). In both the angular velocity is the trunk frame's (MuJoCo's
    free joint) and the orientation the trunk's quaternion in the world."""

    frame: str = "world"

    def validate(self, where: str) -> None:
        if self.frame not in OBS_FRAMES:
            raise UserError(f"{where}.frame = {self.frame!r}: choose one of {', '.join(OBS_FRAMES)}")


CHECKPOINTS = ("best", "last")


@dataclass(frozen=True)
class ValidationSpec:
    """Validation during training (ours; the thesis evaluates the last policy only): every `every`
    PPO iterations and after the last, the deterministic policy falls from `falls` fixed starts
    (seeded from `seed`, apart from the training and the test falls) and the paired reduction of
    the mean max F_z against the free fall from the same starts is stored as a curve
    (`train/validation/reduction`, percent). The best-scoring policy is exported beside the last."""

    every: int = 10
    """Iterations between validations; 0: none. At 10, 32 falls cost about 2 % of the training's
    time at 12.5 Hz control and 512 robots x 24 steps, about 7 % at 50 Hz (docs/training.md)."""
    falls: int = 32
    """Validation falls, spread evenly over the test configurations."""
    seed: int = 2_000_000
    """Seed of the validation falls: fall i draws its start from (seed, i)."""

    def validate(self, where: str) -> None:
        if self.every < 0:
            raise UserError(f"{where}.every must be >= 0 (0: no validation), got {self.every}")
        if self.falls < 1:
            raise UserError(f"{where}.falls must be at least 1, got {self.falls}")
        check_count(f"{where}.falls", self.falls, MAX_EPISODES, "validation falls", "the default is 32")
        if self.seed < 0:
            raise UserError(f"{where}.seed must be >= 0, got {self.seed}")


@dataclass(frozen=True)
class EvalSpec:
    """Test episodes of a trained (or scripted) controller and of the free fall on the same seeds."""

    LEGACY: ClassVar[dict[str, Any]] = {"checkpoint": "last"}
    """Runs stored before the choice existed evaluated their last policy (`core.spec.LEGACY`)."""

    episodes: int = 100
    """Test falls per test configuration, each paired with the free fall from the same start. The
    thesis tests 10; 100 make a reduction's 95 % interval a few points wide (`eval.episodes = 10`
    for the thesis' count)."""
    test_arms: tuple[str, ...] = ()
    """Test configurations; empty: the training one, or all four for a `mixed` policy."""
    seed: int = 1_000_000
    """Seed of the test falls, apart from the training seeds."""
    checkpoint: str = "best"
    """Which trained policy the test falls evaluate: "best", the best-validated one (the validation
    falls are disjoint from the test falls, so the test stays unbiased), or "last", the policy after
    the last iteration (the thesis'; and what runs stored before validation existed evaluated)."""

    def validate(self, where: str) -> None:
        if self.checkpoint not in CHECKPOINTS:
            raise UserError(
                f"{where}.checkpoint = {self.checkpoint!r}: choose one of {', '.join(CHECKPOINTS)}"
                f"{closest(self.checkpoint, CHECKPOINTS)}"
            )
        if self.episodes < 1:
            raise UserError(f"{where}.episodes must be at least 1, got {self.episodes}")
        check_count(f"{where}.episodes", self.episodes, MAX_EPISODES, "test falls", "the thesis tests 10")
        for arms in self.test_arms:
            if arms not in ARM_CONFIGURATIONS:
                raise UserError(
                    f"{where}.test_arms: {arms!r} is not an arm configuration; choose from "
                    f"{', '.join(ARM_CONFIGURATIONS)}{closest(arms, ARM_CONFIGURATIONS)}"
                )


@dataclass(frozen=True)
class PolicySpec:
    """A chapter 3 method: train a controller on one arm configuration, then evaluate it.

    `controller = "reflex"` is our scripted baseline (no training): both shoulders swing forward at
    full speed from the first step, the obvious hand-made move a learnt policy has to beat.
    """

    kind: ClassVar[str] = "policy"
    LEGACY: ClassVar[dict[str, Any]] = {
        "validation": {"every": 0, "falls": 32, "seed": 2_000_000},
        "observation": {"frame": "world"},
    }
    """Runs stored before validation existed trained without one, before the observation frame was a
    choice in the world frame (`core.spec.LEGACY`)."""

    arms: str = "along"
    """Training configuration: along, left_bent, right_bent, both_bent or mixed."""
    controller: str = "ppo"
    """ppo (trained) or reflex (scripted)."""
    seed: int = 0
    """Seed of training (torch and the falls)."""
    count_ball: bool = False
    """Count the ball's floor contact in rewards and metrics (see FreeFallSpec)."""
    reflex_shoulder: float = -1.57
    """Shoulder sagittal target of the scripted reflex, rad (negative swings the arm forward)."""
    sim: SimSpec = field(default_factory=SimSpec)
    physics: PhysicsSpec = field(default_factory=PhysicsSpec)
    init: FallInit = field(default_factory=FallInit)
    ground: GroundRule = field(default_factory=GroundRule)
    reward: RewardSpec = field(default_factory=RewardSpec)
    action: ActionSpec = field(default_factory=ActionSpec)
    observation: ObservationSpec = field(default_factory=ObservationSpec)
    ppo: PPOSpec = field(default_factory=PPOSpec)
    validation: ValidationSpec = field(default_factory=ValidationSpec)
    eval: EvalSpec = field(default_factory=EvalSpec)

    def validate(self, where: str = "spec") -> None:
        if self.arms not in TRAIN_CONFIGURATIONS:
            raise UserError(
                f"{where}.arms = {self.arms!r}: choose one of {', '.join(TRAIN_CONFIGURATIONS)}"
                f"{closest(self.arms, TRAIN_CONFIGURATIONS)}"
            )
        if self.controller not in CONTROLLERS:
            raise UserError(f"{where}.controller = {self.controller!r}: choose one of {', '.join(CONTROLLERS)}")
        if self.seed < 0:
            raise UserError(f"{where}.seed must be >= 0, got {self.seed}")
        validate_sections(self, where, "reward", "action", "observation", "ppo", "validation", "eval")
        if self.controller == "ppo" and self.eval.checkpoint == "best" and self.validation.every == 0:
            raise UserError(
                f'{where}.eval.checkpoint = "best" needs a validation: set validation.every > 0, '
                'or eval.checkpoint = "last"'
            )
        per_control = self.physics.steps_per_control(self.sim)
        training = self.ppo.total_steps * per_control if self.controller == "ppo" else 0
        testing = 2 * len(self.test_arms) * self.eval.episodes * self.physics.max_steps(self.sim)
        check_steps(where, training + testing, "ppo.total_steps x physics steps per control step + test falls")

    def memory_bytes(self) -> tuple[int, str]:
        """Memory of the larger of the two stages: training, and the test falls of one configuration
        (the policy's and the free falls', each robot with its per-step F_z trace)."""
        steps = self.physics.max_steps(self.sim)
        testing = robots_bytes(2 * self.eval.episodes, steps, TRACE_BODIES)
        training = self.ppo.memory_bytes(OBS_DIM, ACT_DIM) if self.controller == "ppo" else 0
        if training > testing:
            return training, f"{self.ppo.num_envs} training robots x {self.ppo.horizon} steps"
        return testing, f"{self.eval.episodes} test falls (and their free falls) with {steps}-step force traces"

    def normalized(self) -> PolicySpec:
        """The scripted reflex neither trains nor uses a reward: its training seed, its ppo, reward
        and validation sections and its checkpoint choice are reset to their defaults, so that its
        run id depends only on what changes its results (its test falls draw from `eval.seed`: a
        sweep's `seeds` give one reflex run, not copies of it)."""
        if self.controller == "reflex":
            return dataclasses.replace(
                self,
                seed=0,
                ppo=PPOSpec(),
                reward=RewardSpec(),
                validation=ValidationSpec(),
                eval=dataclasses.replace(self.eval, checkpoint=EvalSpec().checkpoint),
            )
        return self

    @property
    def test_arms(self) -> tuple[str, ...]:
        if self.eval.test_arms:
            return self.eval.test_arms
        return ARM_CONFIGURATIONS if self.arms == "mixed" else (self.arms,)

    @property
    def method(self) -> str:
        """The row of Tables 3.5-3.12 this run fills."""
        if self.controller == "reflex":
            return "Scripted reflex"
        if self.reward.variant == "baseline" and self.sim.control_hz != self.sim.sim_hz:
            return f"Policy {self.sim.control_hz:g} Hz"
        return {"baseline": "Baseline", "momentum": "Momentum-Based", "mean": "Mean-Based", "dense": "Dense"}[
            self.reward.variant
        ]
