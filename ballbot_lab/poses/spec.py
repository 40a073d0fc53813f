"""Chapter 4's run specs: the free-fall dataset of the pose grid, and a policy per cluster / method."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import ClassVar

from ballbot_lab.core.errors import UserError, closest
from ballbot_lab.core.spec import MAX_EPISODES, SimSpec, check_count, check_steps, robots_bytes
from ballbot_lab.falls.spec import ACT_DIM, OBS_DIM, ActionSpec, RewardSpec
from ballbot_lab.humanoid.spec import FallInit, GroundRule, PhysicsSpec
from ballbot_lab.rl.spec import PPOSpec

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
        self.sim.validate(f"{where}.sim")
        self.physics.validate(f"{where}.physics", self.sim)
        self.init.validate(f"{where}.init")
        self.ground.validate(f"{where}.ground")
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
        check_count(
            f"{where}.eval_episodes", self.eval_episodes, MAX_EPISODES, "test falls per pose", "the thesis uses 20"
        )
        if self.curriculum_max_episodes < 1:
            raise UserError(f"{where}.curriculum_max_episodes must be at least 1, got {self.curriculum_max_episodes}")
        self.sim.validate(f"{where}.sim")
        self.physics.validate(f"{where}.physics", self.sim)
        self.init.validate(f"{where}.init")
        self.ground.validate(f"{where}.ground")
        self.reward.validate(f"{where}.reward")
        self.action.validate(f"{where}.action")
        self.ppo.validate(f"{where}.ppo")
        training = self.ppo.total_steps * self.physics.steps_per_control(self.sim)
        testing = 2 * N_POSES * self.eval_episodes * self.physics.max_steps(self.sim)
        check_steps(where, training + testing, "ppo.total_steps x physics steps per control step + test falls")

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
