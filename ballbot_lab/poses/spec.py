"""Chapter 4's run specs: the free-fall dataset of the pose grid, and a policy per cluster / method."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, ClassVar

from ballbot_lab.core.errors import UserError, closest
from ballbot_lab.core.spec import MAX_EPISODES, SimSpec, check_count, check_steps, robots_bytes
from ballbot_lab.falls.spec import ACT_DIM, OBS_DIM, ActionSpec, ObservationSpec, RewardSpec
from ballbot_lab.humanoid.spec import FallInit, GroundRule, PhysicsSpec, validate_sections
from ballbot_lab.poses.grid import check_grid
from ballbot_lab.rl.spec import PPOSpec

LEGACY_GRID = "ends"
"""The grid of the datasets and runs stored before the grid had a name (`poses/grid.py`)."""


def stored_grid(data: dict[str, Any]) -> str:
    """The grid of a stored pose-dataset or ch4_policy spec (its "spec" part): specs stored before
    the field existed were built on the legacy grid."""
    return str(data.get("grid", LEGACY_GRID))


N_POSES = 625
"""Grid poses (5^4, `poses.grid.N_POSES`)."""
POSES_AT_ONCE = 25
"""Poses whose falls the dataset build steps together (`poses.dataset.CHUNK_POSES`)."""
TEST_FALLS_AT_ONCE = 256
"""Test falls a chapter 4 evaluation steps together (`poses.job.EVAL_BATCH`)."""


@dataclass(frozen=True)
class PoseDatasetSpec:
    """The chapter 4 pose dataset (thesis section 4.3.3): free falls from every grid pose of the arms
    (`cluster.poses`), no policy, summarised per pose into the features K-means clusters."""

    kind: ClassVar[str] = "pose_dataset"
    LEGACY: ClassVar[dict[str, Any]] = {"grid": LEGACY_GRID}
    """Fields added after datasets were stored, at the value those had (`core.spec.canonical_json`
    leaves them out there, so an old dataset keeps its id)."""

    grid: str = "centres"
    """The pose grid (`poses/grid.py`): "centres", each joint's range cut into 5 equal intervals
    represented by their centres (our reading of the thesis' "5 equally spaced intervals"), or
    "ends", 5 equally spaced values with both range ends (the legacy reading)."""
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
        check_grid(self.grid, f"{where}.grid")
        if self.episodes_per_pose < 1:
            raise UserError(f"{where}.episodes_per_pose must be at least 1, got {self.episodes_per_pose}")
        check_count(
            f"{where}.episodes_per_pose", self.episodes_per_pose, MAX_EPISODES, "falls per pose", "the thesis uses 20"
        )
        if self.seed < 0:
            raise UserError(f"{where}.seed must be >= 0, got {self.seed}")
        bad = [p for p in self.poses if not 0 <= p < 625]  # 5^4 grid poses, cluster.poses.N_POSES
        if bad:
            raise UserError(f"{where}.poses: {bad[0]} is not a grid pose id; ids are 0..624")
        if len(set(self.poses)) != len(self.poses):
            raise UserError(f"{where}.poses lists a pose twice")
        validate_sections(self, where)
        falls = (len(self.poses) or N_POSES) * self.episodes_per_pose
        check_steps(where, falls * self.physics.max_steps(self.sim), "poses x episodes_per_pose x steps per fall")

    def memory_bytes(self) -> tuple[int, str]:
        """Memory of one chunk of poses, all their falls stepped together."""
        robots = min(len(self.poses) or N_POSES, POSES_AT_ONCE) * self.episodes_per_pose
        return robots_bytes(robots), f"{robots} falls at once"

    def normalized(self) -> PoseDatasetSpec:
        """Poses in id order, so that the same set gives the same run id."""
        return dataclasses.replace(self, poses=tuple(sorted(self.poses)))


CH4_METHODS = ("multi", "cluster_obs", "single", "curriculum")
"""The rows of Table 4.4: multi-policy, single policy with / without the cluster id, curriculum."""
CH4_EPISODE_ITERATIONS = 5200
"""The thesis' training length of the single, cluster-id and curriculum policies ("5200 episodes",
section 4.3.4). Every training count of chapter 4 (this 5200, the members' 300, the curriculum's 1200
per scenario) is read in one unit, PPO iterations (one rollout of `horizon` control steps of every
robot, then one update): a PPO training's length is set in iterations before it starts (a count of
finished falls is known only afterwards); the 1200 per stage must be in the unit of the 5200 they
are part of (3 capped stages x 1200 = 3600 leave the last stage at least 1600 of 5200); and chapter
5's "episodes" are read the same way (docs/balance.md)."""
CH4_MEMBER_ITERATIONS = 300
"""The thesis' training length of each multi-policy member and of the cluster-size study (300)."""
CH4_STAGE_ITERATIONS = 1200
"""The thesis' cap on a curriculum stage ("1200 episodes per scenario"), in PPO iterations."""
CURRICULUM_CAP_UNITS = ("iterations", "robot_episodes")
"""What `curriculum_max_episodes` counts: PPO iterations (our reading), or finished episodes per
robot (the legacy reading, of curriculum runs stored before the unit had a name)."""
THRESHOLD_UNITS = ("N2", "reward")
"""What `curriculum_threshold` is in: the maximum S_c in N^2 (physical), or the scaled end reward
r_eb (the legacy unit, of runs stored before the unit had a name)."""


@dataclass(frozen=True)
class Ch4SimSpec(SimSpec):
    """SimSpec with the chapter 4 defaults: 12.5 Hz controller and 5 s episodes (Table 4.1), the
    200 Hz simulator (section 4.3.1's text; Table 4.1 does not list it). Its own class, so that a
    sweep overriding one field keeps these defaults for the others."""

    sim_hz: float = 200.0
    control_hz: float = 12.5
    episode_s: float = 5.0


@dataclass(frozen=True)
class Ch4PPOSpec(PPOSpec):
    """PPOSpec with the chapter 4 defaults. From Table 4.1: 4096 envs, 24 steps per update,
    mini-batch 16384, KL 8e-3. From section 4.3.1's text: MLP [512, 256, 128] ELU. From section
    4.3.4: total_steps = 5200 iterations (CH4_EPISODE_ITERATIONS, our reading of its "5200
    episodes") of 4096 x 24 steps per policy (a multi-policy sweep sets 300 iterations,
    CH4_MEMBER_ITERATIONS, per member). The thesis gives nothing else for chapter 4: `epochs` = 4
    is carried over from Table 3.1 (our choice), and learning_rate, gamma, lam, clip, entropy_coef,
    init_noise_std and save_interval are ours (`rl.spec.PPOSpec`; neither Table 3.1 nor 4.1 gives
    them)."""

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
    `curriculum` joint 1 randomised, then 1-2, 1-3, 1-4 (`poses/task.py`).
    """

    kind: ClassVar[str] = "ch4_policy"
    LEGACY: ClassVar[dict[str, Any]] = {
        "grid": LEGACY_GRID,
        "curriculum_cap_unit": "robot_episodes",
        "curriculum_threshold_unit": "reward",
        "observation": {"frame": "world"},
        "curve_every": 0,
        "curve_seed": 2_000_000,
    }
    """Fields added after runs were stored, at the value those runs had (`core.spec.canonical_json`
    leaves them out there, so an old run keeps its id and is read as what it ran)."""

    method: str = "multi"
    """multi, cluster_obs, single or curriculum (Table 4.4 rows)."""
    grid: str = "centres"
    """The pose grid (`poses/grid.py`, "centres" or the legacy "ends"): the poses the policies are
    trained and tested on. The clustering must come from a dataset of the same grid."""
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
    """12.5 Hz controller, 5 s episodes (Table 4.1), 200 Hz simulator (section 4.3.1)."""
    physics: PhysicsSpec = field(default_factory=PhysicsSpec)
    init: FallInit = field(default_factory=FallInit)
    ground: GroundRule = field(default_factory=GroundRule)
    reward: RewardSpec = field(default_factory=RewardSpec)
    """Table 4.2: w_eb = -0.005, w_ej = -0.05, w_m (our w_v, the joint-velocity term) = -0.005."""
    action: ActionSpec = field(default_factory=ActionSpec)
    observation: ObservationSpec = field(default_factory=ObservationSpec)
    """The thesis' chapter 4 says "aligned with those of the robot's base" (`base`); `world` is ours."""
    ppo: Ch4PPOSpec = field(default_factory=Ch4PPOSpec)
    """Table 4.1 and what the thesis leaves open (see Ch4PPOSpec)."""
    eval_episodes: int = 20
    """Test falls per grid pose (thesis: 20)."""
    eval_seed: int = 1_000_000
    """Seed of the test falls: episode e of every pose draws its tilt from (eval_seed, e)."""
    curve_every: int = 0
    """Learning curve (ours; the thesis reports the last policy only): every this many PPO iterations
    of a training, and after its last, the deterministic policy falls once from every grid pose it
    trains on (`poses/curve.py`) and the mean Delta-M against the free fall from the same starts is
    stored (percent; `curve/t_delta_m`, a multi-policy's members weighted by their poses). 0: none."""
    curve_seed: int = 2_000_000
    """Seed of the learning curve's falls: pose p draws its tilt from (curve_seed, p); must differ
    from `eval_seed`, so that the curve is not measured on the test falls."""
    curriculum_threshold: float = 4.4e5
    """A stage ends when the mean damage of a window of `ppo.num_envs` finished episodes is at most
    this (in `curriculum_threshold_unit`). The thesis advances at "r_eb <= 2200", a damage magnitude
    (eq. 4.4 defines r_eb = max S_c without its weight). We read 2200 as the weighted magnitude,
    |w_eb| max S_c, the scale of the end reward of order 10^2 the thesis describes: max S_c <=
    2200 / 0.005 = 4.4e5 N^2, about 660 N if one body carries the impact (docs/ch4.md gives the
    unweighted reading, 2200 N^2, and why not)."""
    curriculum_threshold_unit: str = "N2"
    """"N2": `curriculum_threshold` is a max S_c in N^2, turned into reward units through the spec's
    own reward (`threshold_reward`); "reward": it is the scaled r_eb itself (legacy: -0.022 was
    4.4e5 N^2 at scale 1e-5 and w_b -0.005)."""
    curriculum_max_episodes: int = CH4_STAGE_ITERATIONS
    """...or when the stage has run this many of the thesis' "episodes" (1200 per scenario), in
    `curriculum_cap_unit`. The last stage runs to the end of the training."""
    curriculum_cap_unit: str = "iterations"
    """What `curriculum_max_episodes` counts: "iterations", PPO iterations (the unit of every chapter
    4 training count, see CH4_EPISODE_ITERATIONS), or "robot_episodes", finished episodes divided
    by `ppo.num_envs` (the legacy reading)."""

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
        check_grid(self.grid, f"{where}.grid")
        if self.curve_every < 0:
            raise UserError(f"{where}.curve_every must be >= 0 (0: no learning curve), got {self.curve_every}")
        if self.curve_seed < 0:
            raise UserError(f"{where}.curve_seed must be >= 0, got {self.curve_seed}")
        if self.curve_every and self.curve_seed == self.eval_seed:
            raise UserError(
                f"{where}.curve_seed = eval_seed = {self.eval_seed}: the learning curve would be measured on the "
                "test falls; choose another seed"
            )
        check_count(
            f"{where}.eval_episodes", self.eval_episodes, MAX_EPISODES, "test falls per pose", "the thesis uses 20"
        )
        if self.curriculum_max_episodes < 1:
            raise UserError(f"{where}.curriculum_max_episodes must be at least 1, got {self.curriculum_max_episodes}")
        for name, choices in (
            ("curriculum_cap_unit", CURRICULUM_CAP_UNITS),
            ("curriculum_threshold_unit", THRESHOLD_UNITS),
        ):
            value = getattr(self, name)
            if value not in choices:
                raise UserError(
                    f"{where}.{name} = {value!r}: choose one of {', '.join(choices)}{closest(value, choices)}"
                )
        if self.curriculum_threshold_unit == "N2" and not self.curriculum_threshold > 0:
            raise UserError(
                f"{where}.curriculum_threshold is a max S_c in N^2: it must be > 0, got {self.curriculum_threshold}"
            )
        if self.method == "curriculum":
            if self.reward.variant not in ("baseline", "momentum"):
                raise UserError(
                    f"{where}.reward.variant = {self.reward.variant!r}: the curriculum threshold is on "
                    "r_eb = w_b max S_c, the end term of the baseline and momentum variants only"
                )
            if not self.reward.w_b < 0:
                raise UserError(f"{where}.reward.w_b must be < 0 for the curriculum threshold, got {self.reward.w_b}")
        validate_sections(self, where, "reward", "action", "observation", "ppo")
        training = self.ppo.total_steps * self.physics.steps_per_control(self.sim)
        testing = 2 * N_POSES * self.eval_episodes * self.physics.max_steps(self.sim)
        curve = N_POSES * (1 + self.curve_points) * self.physics.max_steps(self.sim) if self.curve_every else 0
        check_steps(
            where,
            training + testing + curve,
            "ppo.total_steps x physics steps per control step + test falls + learning-curve falls",
        )

    def memory_bytes(self) -> tuple[int, str]:
        """Memory of training (the cluster one-hot can make the observation 52 + 624 wide) or of
        the test falls stepped together, whichever is larger."""
        obs = OBS_DIM + (N_POSES - 1 if self.method == "cluster_obs" else 0)
        training = self.ppo.memory_bytes(obs, ACT_DIM)
        testing = robots_bytes(TEST_FALLS_AT_ONCE) + 2 * 8 * N_POSES * self.eval_episodes
        if training >= testing:
            return training, f"{self.ppo.num_envs} training robots x {self.ppo.horizon} steps"
        return testing, f"{self.eval_episodes} test falls per pose"

    def normalized(self) -> Ch4PolicySpec:
        """Clusters in label order, so that the same set gives the same run id."""
        return dataclasses.replace(self, clusters=tuple(sorted(self.clusters)))

    @property
    def curve_points(self) -> int:
        """Measurements of the learning curve per training (0 without one)."""
        if not self.curve_every:
            return 0
        iterations = self.ppo.iterations
        return iterations // self.curve_every + int(iterations % self.curve_every != 0)

    @property
    def threshold_sc(self) -> float:
        """The curriculum threshold as a max S_c, N^2."""
        if self.curriculum_threshold_unit == "N2":
            return self.curriculum_threshold
        return self.curriculum_threshold / (self.reward.scale * self.reward.w_b)

    @property
    def threshold_reward(self) -> float:
        """The curriculum threshold in the units of the task's r_eb term: scale x w_b x max S_c
        (negative; a window advances when its mean r_eb is at least this)."""
        if self.curriculum_threshold_unit == "reward":
            return self.curriculum_threshold
        return self.reward.scale * self.reward.w_b * self.curriculum_threshold

    @property
    def arms(self) -> str:
        """`FallTask` asks for a configuration name; chapter 4 poses are drawn by `Ch4FallTask`."""
        return "along"


def training_spec(spec: Ch4PolicySpec) -> Ch4PolicySpec:
    """The spec a training is keyed by: evaluation settings reset, so changing them resumes it."""
    defaults = Ch4PolicySpec()
    return dataclasses.replace(spec, eval_episodes=defaults.eval_episodes, eval_seed=defaults.eval_seed)
