"""`BallbotFall-v0`: one falling humanoid ballbot as a gymnasium environment.

`import ballbot_lab` registers the id (`ballbot_lab.GYM_ENVS`), so

    import gymnasium
    import ballbot_lab  # noqa: F401
    env = gymnasium.make("BallbotFall-v0", arms="left_bent")

or, without the import, `gymnasium.make("ballbot_lab.falls.gym_env:BallbotFall-v0")`.
The env is a one-robot view of `FallTask`, the same task the rsl-rl training runs in batch (the
reset / step skeleton is `rl/gym_base.py`'s, shared with `BallbotBalance-v0`).
"""

from __future__ import annotations

from typing import Any

from ballbot_lab.core.spec import SimSpec
from ballbot_lab.falls.rewards import TERMS
from ballbot_lab.falls.spec import PolicySpec, RewardSpec
from ballbot_lab.falls.task import ACT_DIM, OBS_DIM, FallTask, StepResult
from ballbot_lab.rl.gym_base import SingleRobotEnv

ENV_ID = "BallbotFall-v0"


class BallbotFallEnv(SingleRobotEnv):
    r"""
    ## Description
    A 30 kg, 1.15 m humanoid ballbot starts tilted by a few degrees from its unstable upright
    equilibrium and falls (thesis chapter 3, docs/fall.md). The agent moves the two 7-DOF arms
    during the fall; the goal is a small peak contact force between the floor and the body (and a
    small joint yank), as in the thesis' damage-minimisation task. The ball, neck and ears are not
    controlled. Simulated with MuJoCo (`ballbot_lab/assets/ballbot_humanoid.xml`).

    ## Action Space
    `Box(-1, 1, (14,), float32)`: a velocity command per arm joint in units of 4 rad/s
    (`ActionSpec.max_joint_velocity`), integrated into the joint's position target over one control
    step and applied in equal increments at every simulator step, the target kept within the joint
    limits (thesis Fig. 3.2). Values outside [-1, 1] are clipped. Order: `left_` then `right_`
    `shoulder_sagittal`, `shoulder_frontal`, `shoulder_transversal`, `elbow`, `wrist_1`,
    `wrist_2`, `wrist_3` (`sim.constants.ARM_JOINTS`).

    ## Observation Space
    `Box(-inf, inf, (52,), float64)`:

    | Num   | Observation                                          | Unit    |
    |-------|------------------------------------------------------|---------|
    | 0-13  | arm joint positions (action order)                   | rad     |
    | 14-27 | arm joint velocities                                 | rad/s   |
    | 28-31 | trunk orientation, quaternion w x y z (world)        |         |
    | 32-34 | trunk linear velocity (world frame)                  | m/s     |
    | 35-37 | trunk angular velocity (trunk frame)                 | rad/s   |
    | 38-51 | previous action (clipped; zeros after a reset)       |         |

    ## Rewards
    The reward is the sum of four terms, each in `info` under its name; all are multiplied by
    `RewardSpec.scale` = 1e-5 (docs/training.md). With `reward_variant`:

    - `"baseline"`: `r_m` = w_v ||qdot|| every step (arm joint speed, w_v = -0.005);
      at the episode's end `r_eb` = w_b max_t S_c (w_b = -0.005, S_c = sum over body parts of the
      squared floor contact force, N^2) and `r_ej` = w_j max_t S_y (w_j = -0.05, S_y the joint
      yank, the squared change of the arm actuator torques between simulator steps); `r_em` = 0.
    - `"momentum"`: as baseline, plus `r_em` = w_m max_t S_m at the end (w_m = -5e-5, S_m the
      squared change of momentum of the body parts).
    - `"mean"`: as baseline with the maxima replaced by the mean of the 5 largest values.
    - `"dense"`: every step, `r_eb` and `r_ej` of the running maxima so far; no `r_m`.

    Maxima are taken over every physics step (`physics.hz`, 400 Hz by default). The ball's contact
    is not counted (it carries the robot's weight at all times). `info` also holds `max_fz` (the
    episode's largest floor F_z on a counted body so far, N), `max_force_norm` (N) and `flagged`.

    ## Starting State
    The arms hold the `arms` configuration; the whole robot is rotated about the ball's centre by a
    tilt and towards a heading drawn uniformly from the ranges of the shipped calibration
    (`FallInit` defaults, docs/fall.md), with a tilt rate uniform in [0, 10] deg/s in the direction
    of the tilt, drawn from the env's `np_random` (`reset(seed=...)`). `arms="mixed"` draws one of
    the four configurations per episode.

    ## Episode End
    ### Termination
    The robot lies on the ground: its upper trunk's centre of mass is below 0.45 m and slower than
    0.15 m/s for 0.2 s (`GroundRule`). Also when the simulation turns non-finite or MuJoCo warns
    (`info["flagged"]` is then True and the step's reward terms are zero).
    ### Truncation
    At `episode_s` (default 5 s, thesis Table 3.1), that is 250 steps at a 50 Hz controller.

    ## Arguments
    | Parameter        | Type      | Default      | Description |
    |------------------|-----------|--------------|-------------|
    | `arms`           | **str**   | `"along"`    | `along`, `left_bent`, `right_bent`, `both_bent` or `mixed` |
    | `reward_variant` | **str**   | `"baseline"` | `baseline`, `momentum`, `mean` or `dense` (see Rewards) |
    | `sim_hz`         | **float** | `50.0`       | the thesis' nominal simulator rate (below) |
    | `control_hz`     | **float** | `50.0`       | control rate; must divide `sim_hz` |
    | `episode_s`      | **float** | `5.0`        | time limit of an episode, seconds |

    The position target moves sim_hz / control_hz times per `step`; the physics runs at
    `PolicySpec().physics.hz` whatever the rates.

    Invalid values raise `ballbot_lab.core.errors.UserError`. Everything else keeps the defaults of
    `PolicySpec` (ballbot_lab/falls/spec.py).

    ## Version History
    * v0: Initial version (ballbot-lab): the chapter 3 fall task with its four reward variants. Since
      ballbot-lab 0.2 the physics runs at one rate (400 Hz) with the calibrated contact, whatever
      `sim_hz`; before, MuJoCo stepped at `sim_hz` with its default contact.
    """

    env_id = ENV_ID
    obs_dim = OBS_DIM
    act_dim = ACT_DIM
    terms = TERMS
    task: FallTask

    def __init__(
        self,
        arms: str = "along",
        reward_variant: str = "baseline",
        sim_hz: float = 50.0,
        control_hz: float = 50.0,
        episode_s: float = 5.0,
        render_mode: str | None = None,
    ):
        super().__init__(render_mode)
        self.policy_spec = PolicySpec(
            arms=arms,
            sim=SimSpec(sim_hz=float(sim_hz), control_hz=float(control_hz), episode_s=float(episode_s)),
            reward=RewardSpec(variant=reward_variant),
        )
        self.policy_spec.validate("BallbotFallEnv")
        self.task = FallTask(self.policy_spec, 1, nthread=1)

    def _start_episode(self) -> dict[str, Any]:
        self.task.reset(states=[self.task.draw_state(self.np_random, self.policy_spec.arms)])
        return {"arms": self.task.episode_arms[0]}

    def _step_info(self, result: StepResult) -> dict[str, Any]:
        return {
            "max_fz": float(self.task.acc.max_fz[0]),
            "max_force_norm": float(self.task.acc.max_norm[0]),
            "flagged": bool(result.flagged[0]),
        }
