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

from ballbot_lab.calibration_file import default_init, default_physics
from ballbot_lab.core.errors import UserError, closest

ARM_CONFIGURATIONS = ("along", "left_bent", "right_bent", "both_bent")
TRAIN_CONFIGURATIONS = ARM_CONFIGURATIONS + ("mixed",)
"""`mixed`: one of the four drawn at every episode start (thesis section 3.2)."""
REWARD_VARIANTS = ("baseline", "momentum", "mean", "dense")
CONTROLLERS = ("ppo", "reflex")


MAX_RATE_HZ = 20_000.0
"""Largest simulator, physics or controller rate accepted (a 50 us step; beyond it nothing runs)."""
MAX_EPISODE_S = 3600.0
"""Longest episode accepted, seconds."""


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

    def validate(self, where: str) -> None:
        for name in ("sim_hz", "control_hz"):
            value = getattr(self, name)
            if not 0 < value <= MAX_RATE_HZ:
                raise UserError(f"{where}.{name} must be in (0, {MAX_RATE_HZ:g}] Hz, got {value}")
        ratio = self.sim_hz / self.control_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise UserError(
                f"{where}.control_hz = {self.control_hz} does not divide {where}.sim_hz = {self.sim_hz}: "
                "the controller must run every whole number of simulator steps"
            )
        if not 0 < self.episode_s <= MAX_EPISODE_S:
            raise UserError(f"{where}.episode_s must be in (0, {MAX_EPISODE_S:g}] s, got {self.episode_s}")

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
        if not 0 < self.hz <= MAX_RATE_HZ:
            raise UserError(f"{where}.hz must be in (0, {MAX_RATE_HZ:g}] Hz, got {self.hz}")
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
        if self.seed < 0:
            raise UserError(f"{where}.seed must be >= 0, got {self.seed}")
        self.sim.validate(f"{where}.sim")
        self.physics.validate(f"{where}.physics", self.sim)
        self.init.validate(f"{where}.init")
        self.ground.validate(f"{where}.ground")

    def normalized(self) -> FreeFallSpec:
        """A free fall moves no target, so the nominal rates change nothing: they are reset to their
        defaults and the run id depends only on the physics, the start and the episode length."""
        return dataclasses.replace(self, sim=SimSpec(episode_s=self.sim.episode_s))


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


@dataclass(frozen=True)
class PPOSpec:
    """PPO on rsl-rl's OnPolicyRunner; defaults are the thesis' Table 3.1."""

    num_envs: int = 8192
    """Robots simulated in parallel."""
    horizon: int = 32
    """Control steps per environment per update (rsl-rl num_steps_per_env)."""
    minibatch_size: int = 131072
    """Samples per mini-batch; num_envs * horizon must be a multiple of it."""
    epochs: int = 4
    """Passes over each batch (num_learning_epochs)."""
    kl_target: float = 0.016
    """Desired KL of the adaptive learning-rate schedule."""
    hidden: tuple[int, ...] = (256, 128, 64)
    """Hidden units of the actor and the critic MLPs."""
    activation: str = "elu"
    total_steps: int = 786_000_000
    """Environment (control) steps over the whole training."""
    learning_rate: float = 1e-3
    gamma: float = 0.99
    lam: float = 0.95
    clip: float = 0.2
    entropy_coef: float = 0.005
    init_noise_std: float = 1.0
    save_interval: int = 50
    """Iterations between checkpoints (an interrupted training resumes from the last)."""

    @property
    def iterations(self) -> int:
        return max(1, math.ceil(self.total_steps / (self.num_envs * self.horizon)))

    @property
    def num_mini_batches(self) -> int:
        return (self.num_envs * self.horizon) // self.minibatch_size

    def validate(self, where: str) -> None:
        for name in ("num_envs", "horizon", "minibatch_size", "epochs", "total_steps", "save_interval"):
            if getattr(self, name) < 1:
                raise UserError(f"{where}.{name} must be at least 1, got {getattr(self, name)}")
        if (self.num_envs * self.horizon) % self.minibatch_size:
            raise UserError(
                f"{where}: num_envs * horizon = {self.num_envs * self.horizon} is not a multiple of "
                f"minibatch_size = {self.minibatch_size}"
            )
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise UserError(f"{where}.hidden must list positive layer sizes, got {self.hidden}")
        if self.activation not in ("elu", "relu", "tanh"):
            raise UserError(f"{where}.activation = {self.activation!r}: choose elu, relu or tanh")


@dataclass(frozen=True)
class EvalSpec:
    """Test episodes of a trained (or scripted) controller and of the free fall on the same seeds."""

    episodes: int = 100
    """Test falls per test configuration, each paired with the free fall from the same start. The
    thesis tests 10; 100 make a reduction's 95 % interval a few points wide (`eval.episodes = 10`
    for the thesis' count)."""
    test_arms: tuple[str, ...] = ()
    """Test configurations; empty: the training one, or all four for a `mixed` policy."""
    seed: int = 1_000_000
    """Seed of the test falls, apart from the training seeds."""

    def validate(self, where: str) -> None:
        if self.episodes < 1:
            raise UserError(f"{where}.episodes must be at least 1, got {self.episodes}")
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
    ppo: PPOSpec = field(default_factory=PPOSpec)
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
        self.sim.validate(f"{where}.sim")
        self.physics.validate(f"{where}.physics", self.sim)
        self.init.validate(f"{where}.init")
        self.ground.validate(f"{where}.ground")
        self.reward.validate(f"{where}.reward")
        self.action.validate(f"{where}.action")
        self.ppo.validate(f"{where}.ppo")
        self.eval.validate(f"{where}.eval")

    def normalized(self) -> PolicySpec:
        """The scripted reflex neither trains nor uses a reward: its ppo and reward sections are
        reset to their defaults, so that its run id depends only on what changes its results."""
        if self.controller == "reflex":
            return dataclasses.replace(self, ppo=PPOSpec(), reward=RewardSpec())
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


@dataclass(frozen=True)
class PoseDatasetSpec:
    """The chapter 4 pose dataset (thesis section 4.3.3): free falls from every grid pose of the arms
    (`cluster.poses`), no policy, summarised per pose into the features K-means clusters."""

    kind: ClassVar[str] = "pose_dataset"

    episodes_per_pose: int = 20
    """Free falls per pose (thesis: 20)."""
    seed: int = 0
    """Seed of the fall initiation; episode e of pose p uses the stream (seed, p, e)."""
    count_ball: bool = False
    """Count the ball's floor contact (see FreeFallSpec)."""
    poses: tuple[int, ...] = ()
    """Grid pose ids to simulate; empty: all 625. A subset is for tests and quick looks."""
    sim: SimSpec = field(default_factory=lambda: SimSpec(sim_hz=200.0, control_hz=200.0))
    """The chapter 4 simulator runs at 200 Hz (nominal: a free fall moves no target)."""
    physics: PhysicsSpec = field(default_factory=PhysicsSpec)
    init: FallInit = field(default_factory=FallInit)
    ground: GroundRule = field(default_factory=GroundRule)

    def validate(self, where: str = "spec") -> None:
        if self.episodes_per_pose < 1:
            raise UserError(f"{where}.episodes_per_pose must be at least 1, got {self.episodes_per_pose}")
        if self.seed < 0:
            raise UserError(f"{where}.seed must be >= 0, got {self.seed}")
        bad = [p for p in self.poses if not 0 <= p < 625]  # 5^4 grid poses, cluster.poses.N_POSES
        if bad:
            raise UserError(f"{where}.poses: {bad[0]} is not a grid pose id; ids are 0..624")
        if len(set(self.poses)) != len(self.poses):
            raise UserError(f"{where}.poses lists a pose twice")
        self.sim.validate(f"{where}.sim")
        self.physics.validate(f"{where}.physics", self.sim)
        self.init.validate(f"{where}.init")
        self.ground.validate(f"{where}.ground")

    def normalized(self) -> PoseDatasetSpec:
        """Poses in id order, so that the same set gives the same run id."""
        return dataclasses.replace(self, poses=tuple(sorted(self.poses)))


CH4_METHODS = ("multi", "cluster_obs", "single", "curriculum")
"""The rows of Table 4.4: multi-policy, single policy with / without the cluster id, curriculum."""
CH4_EPISODE_ITERATIONS = 5200
"""The thesis' training length of the single, cluster-id and curriculum policies ("5200 episodes",
section 4.3.4), read as PPO iterations: with 4 stages of at most 1200 the curriculum could not
reach 5200 fall episodes per robot otherwise, and 5.4 days match thousands of updates."""
CH4_MEMBER_ITERATIONS = 300
"""The thesis' training length of each multi-policy member and of the cluster-size study (300)."""


@dataclass(frozen=True)
class Ch4SimSpec(SimSpec):
    """SimSpec with the chapter 4 defaults (Table 4.1): 200 Hz simulator, 12.5 Hz controller, 5 s.
    Its own class, so that a sweep overriding one field keeps these defaults for the others."""

    sim_hz: float = 200.0
    control_hz: float = 12.5
    episode_s: float = 5.0


@dataclass(frozen=True)
class Ch4PPOSpec(PPOSpec):
    """PPOSpec with the Table 4.1 defaults: 4096 envs, 24 steps per update, mini-batch 16384, KL
    8e-3, MLP [512, 256, 128] ELU; total_steps = 5200 iterations (CH4_EPISODE_ITERATIONS) of 4096 x
    24 steps per policy (a multi-policy sweep sets 300 iterations, CH4_MEMBER_ITERATIONS, per member).
    The other fields keep Table 3.1's values (the thesis gives no others)."""

    num_envs: int = 4096
    horizon: int = 24
    minibatch_size: int = 16384
    kl_target: float = 8e-3
    hidden: tuple[int, ...] = (512, 256, 128)
    activation: str = "elu"
    total_steps: int = CH4_EPISODE_ITERATIONS * 4096 * 24


@dataclass(frozen=True)
class Ch4PolicySpec:
    """A chapter 4 method (thesis sections 4.3.3-4.4): train on many initial arm poses, then test on
    every grid pose in scope, `eval_episodes` falls each, against the free fall from the same states.

    Training poses per method: `multi` one policy per cluster, each from grid poses of its cluster plus
    noise inside the joint intervals; `cluster_obs` uniformly random shoulder/elbow poses with the
    pose's cluster (one-hot of k) appended to the observation; `single` the same without it;
    `curriculum` joint 1 randomised, then 1-2, 1-3, 1-4 (`envs/ch4_task.py`).
    """

    kind: ClassVar[str] = "ch4_policy"

    method: str = "multi"
    """multi, cluster_obs, single or curriculum (Table 4.4 rows)."""
    clustering: str = "k12"
    """Name of a stored clustering (`ballbot-lab cluster --k 12` stores k12)."""
    clusters: tuple[int, ...] = ()
    """Cluster labels to train and test on; empty: all (or `top_clusters`)."""
    top_clusters: int = 0
    """Instead of `clusters`: the this many clusters of highest contact force (the centroids'
    force_p95 feature), picked from the stored clustering when the run starts (Table 4.3's
    cluster-size study)."""
    seed: int = 0
    """Seed of training (torch and the falls)."""
    count_ball: bool = False
    """Count the ball's floor contact in rewards and metrics (see FreeFallSpec)."""
    sim: Ch4SimSpec = field(default_factory=Ch4SimSpec)
    """Table 4.1: 12.5 Hz controller, 200 Hz simulator, 5 s episodes."""
    physics: PhysicsSpec = field(default_factory=PhysicsSpec)
    init: FallInit = field(default_factory=FallInit)
    ground: GroundRule = field(default_factory=GroundRule)
    reward: RewardSpec = field(default_factory=RewardSpec)
    """Table 4.2: w_eb = -0.005, w_ej = -0.05, w_m (our w_v, the joint-velocity term) = -0.005."""
    action: ActionSpec = field(default_factory=ActionSpec)
    ppo: Ch4PPOSpec = field(default_factory=Ch4PPOSpec)
    """Table 4.1 (see Ch4PPOSpec)."""
    eval_episodes: int = 20
    """Test falls per grid pose (thesis: 20)."""
    eval_seed: int = 1_000_000
    """Seed of the test falls: episode e of every pose draws its tilt from (eval_seed, e)."""
    curriculum_threshold: float = -0.022
    """Stage advance when the mean end reward r_eb of the last `ppo.num_envs` finished episodes
    reaches this (>=). The thesis advances at "r_eb <= 2200", a damage magnitude: we read it as
    |w_b| max S_c = 2200 (weighted, as the end reward of order 10^2 it describes), i.e. max S_c =
    4.4e5 N^2 (about 660 N); our r_eb = scale * w_b * max S_c, so -1e-5 * 2200 = -0.022."""
    curriculum_max_episodes: int = 1200
    """...or when a stage has run this many episodes per robot (finished episodes / num_envs)."""

    def validate(self, where: str = "spec") -> None:
        if self.method not in CH4_METHODS:
            raise UserError(
                f"{where}.method = {self.method!r}: choose one of {', '.join(CH4_METHODS)}"
                f"{closest(self.method, CH4_METHODS)}"
            )
        if not self.clustering.strip():
            raise UserError(f'{where}.clustering must name a stored clustering, e.g. "k12"')
        if any(c < 0 for c in self.clusters):
            raise UserError(f"{where}.clusters: labels are >= 0, got {min(self.clusters)}")
        if len(set(self.clusters)) != len(self.clusters):
            raise UserError(f"{where}.clusters lists a cluster twice")
        if self.top_clusters < 0:
            raise UserError(f"{where}.top_clusters must be >= 0, got {self.top_clusters}")
        if self.top_clusters and self.clusters:
            raise UserError(f"{where}: give clusters or top_clusters, not both")
        if self.seed < 0:
            raise UserError(f"{where}.seed must be >= 0, got {self.seed}")
        if self.eval_episodes < 1:
            raise UserError(f"{where}.eval_episodes must be at least 1, got {self.eval_episodes}")
        if self.curriculum_max_episodes < 1:
            raise UserError(f"{where}.curriculum_max_episodes must be at least 1, got {self.curriculum_max_episodes}")
        self.sim.validate(f"{where}.sim")
        self.physics.validate(f"{where}.physics", self.sim)
        self.init.validate(f"{where}.init")
        self.ground.validate(f"{where}.ground")
        self.reward.validate(f"{where}.reward")
        self.action.validate(f"{where}.action")
        self.ppo.validate(f"{where}.ppo")

    def normalized(self) -> Ch4PolicySpec:
        """Clusters in label order, so that the same set gives the same run id."""
        return dataclasses.replace(self, clusters=tuple(sorted(self.clusters)))

    @property
    def arms(self) -> str:
        """`FallTask` asks for a configuration name; chapter 4 poses are drawn by `Ch4FallTask`."""
        return "along"

    @property
    def controller(self) -> str:
        """Every chapter 4 method is a PPO policy (the run listings ask)."""
        return "ppo"


def training_spec(spec: Ch4PolicySpec) -> Ch4PolicySpec:
    """The spec a training is keyed by: evaluation settings reset, so changing them resumes it."""
    defaults = Ch4PolicySpec()
    return dataclasses.replace(spec, eval_episodes=defaults.eval_episodes, eval_seed=defaults.eval_seed)


def spec_to_dict(spec: Any) -> dict[str, Any]:
    """The spec as plain JSON-able data (nested dicts), every field included."""
    return dataclasses.asdict(spec)


def canonical_json(spec: Any) -> str:
    """Key-sorted, whitespace-free JSON of the kind and every field: what the run id hashes."""
    return json.dumps({"kind": spec.kind, "spec": spec_to_dict(spec)}, sort_keys=True, separators=(",", ":"))


def run_id(spec: Any) -> str:
    """16 hex digits of the SHA-256 of the canonical spec: same resolved spec, same id."""
    return hashlib.sha256(canonical_json(spec).encode()).hexdigest()[:16]


HUMANOID_KINDS = (FreeFallSpec.kind, PolicySpec.kind, PoseDatasetSpec.kind, Ch4PolicySpec.kind)
"""The kinds that step the humanoid and so carry a `physics` section."""


def upgraded(kind: str, data: dict[str, Any]) -> dict[str, Any]:
    """A stored spec as the current code reads it. Specs stored before the physics section existed
    were stepped at their simulator rate with MuJoCo's default contact (`LEGACY_CONTACT`), whose time
    constant MuJoCo raised to 2 timesteps where it was shorter: they get that physics, stated, instead
    of today's defaults. (Stored specs hold every field, so `sim` is there.)"""
    if kind not in HUMANOID_KINDS or "physics" in data or "sim" not in data:
        return data
    hz = float(data["sim"]["sim_hz"])
    contact = dict(LEGACY_CONTACT, contact_timeconst=max(LEGACY_CONTACT["contact_timeconst"], 2.0 / hz))
    return {**data, "physics": {"hz": hz, **contact}}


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
