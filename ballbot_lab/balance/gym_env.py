"""`BallbotBalance-v0`: one simplified ballbot balancing, as a gymnasium environment.

`import ballbot_lab` registers the id (`ballbot_lab.GYM_ENVS`), so

    import gymnasium
    import ballbot_lab  # noqa: F401
    env = gymnasium.make("BallbotBalance-v0", paradigm="planar")

or, without the import, `gymnasium.make("ballbot_lab.balance.gym_env:BallbotBalance-v0")`.
The env is a one-robot view of `BalanceTask`, the task the rsl-rl training runs in batch (the
reset / step skeleton is `rl/gym_base.py`'s, shared with `BallbotFall-v0`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ballbot_lab.balance.spec import BalanceInit, BalanceSimSpec, BalanceSpec
from ballbot_lab.balance.task import ACT_DIM, OBS_DIM, TERMS, BalanceStep, BalanceTask
from ballbot_lab.rl.gym_base import SingleRobotEnv

ENV_ID = "BallbotBalance-v0"


class BallbotBalanceEnv(SingleRobotEnv):
    r"""
    ## Description
    A 30 kg ballbot simplified to a cylinder trunk (1 m, r 0.17 m) on a 0.115 m ball (thesis
    chapter 5, Fig. 5.1) starts a few degrees from its unstable upright equilibrium; the agent
    commands velocities to keep it upright on the spot. Five modelling paradigms of the drive
    (`paradigm`, `balance/model.py`): `planar` (the thesis' three virtual actuators, a chain of
    roll, pitch and yaw hinges between the trunk and the ball, whose frames turn with the ball),
    `sphere_rollers` (omniwheel hubs with ten fixed spherical rollers, ball arresters),
    `aniso_capsules` (omniwheels as capsules with anisotropic friction), `ideal_omni` (exact
    omniwheel kinematics) and `planar_fixed` (the virtual actuators about trunk-fixed axes).
    Simulated with MuJoCo at 200 Hz, controlled at 50 Hz.

    ## Action Space
    `Box(-1, 1, (3,), float32)`: velocity commands in units of the actuators' limit
    (`BalanceModel.action_limit`: 13 rad/s for planar, 25 rad/s for the wheels), held for one
    control step. `planar`: desired rates of the roll, pitch and yaw hinges; `planar_fixed`:
    desired ball rates relative to the trunk about trunk x, y, z; wheel paradigms: the three wheel
    speeds. Values outside [-1, 1] are clipped.

    ## Observation Space
    `Box(-inf, inf, (18,), float64)`:

    | Num   | Observation                                                     | Unit    |
    |-------|-----------------------------------------------------------------|---------|
    | 0-2   | projected gravity (-z_world in the trunk frame; (0, 0, -1) upright) |     |
    | 3-5   | actuator velocities / action limit                              |         |
    | 6-8   | trunk centre-of-mass velocity, trunk frame                      | m/s     |
    | 9-11  | trunk angular velocity, trunk frame                             | rad/s   |
    | 12-14 | commands vx, vy, yaw rate (zero: balancing)                     | m/s, rad/s |
    | 15-17 | previous action (clipped; zeros after a reset)                  |         |

    ## Rewards
    The sum of the terms per step, each in `info` under its name (thesis eqs. 5.1-5.5, with
    the tracking exponents negative, and our speed penalty `r_v` = w_v |v_xy|^2, zero at the
    default w_v = 0; weights in `BalanceRewardSpec`):
    `r_o` = -5 (g_x^2 + g_y^2) + 1 (upright), `r_a` = -0.01 sum a^2 (effort),
    `r_l` = -0.1 sum (a(t-1) - a(t))^2 (smoothness), `r_vl` = exp(-|v_xy|^2 / 0.05) (standing still),
    `r_va` = exp(-yaw_rate^2 / 0.25) (not turning). `info` also holds `tilt_deg`, `fell`,
    `saturated` and `flagged`.

    ## Starting State
    The settled upright rest pose, rotated as a whole about the ball centre by a tilt uniform in
    [0, `tilt_max_deg`] towards a uniform heading, rotating further at a rate uniform in
    [0, `rate_max_deg_s`] (rolling without slip), drawn from the env's `np_random`.

    ## Episode End
    ### Termination
    The tilt reaches 20 deg (`fell`); any |action| reaches 1 (`saturated`: the thesis ends an
    episode on an action at its maximum magnitude; that action is still applied for its step);
    the simulation turns non-finite or MuJoCo warns (`flagged`; the step's reward terms are zero).
    ### Truncation
    At `episode_s` (default 40 s, thesis section 5.2.2, the training episodes' length), 2000 steps
    at 50 Hz. A run's test episodes last `BalanceEvalSpec.duration_s` (120 s).

    ## Arguments
    | Parameter        | Type      | Default            | Description |
    |------------------|-----------|--------------------|-------------|
    | `paradigm`       | **str**   | `"aniso_capsules"` | one of `balance.model.PARADIGMS` (above) |
    | `episode_s`      | **float** | `40.0`             | time limit of an episode, seconds (training's) |
    | `tilt_max_deg`   | **float** | `3.0`              | largest initial tilt, degrees |
    | `rate_max_deg_s` | **float** | `5.0`              | largest initial tilt rate, deg/s |

    Invalid values raise `ballbot_lab.core.errors.UserError`. Everything else keeps the defaults of
    `BalanceSpec` (ballbot_lab/balance/spec.py).

    ## Version History
    * v0: Initial version (ballbot-lab): the chapter 5 balancing task. Since `BalanceSpec`
      model_version 2, `paradigm="planar"` is the thesis' hinge chain; the trunk-fixed model it
      named before is `paradigm="planar_fixed"`.
    """

    env_id = ENV_ID
    obs_dim = OBS_DIM
    act_dim = ACT_DIM
    terms = TERMS
    task: BalanceTask

    def __init__(
        self,
        paradigm: str = "aniso_capsules",
        episode_s: float = 40.0,
        tilt_max_deg: float = 3.0,
        rate_max_deg_s: float = 5.0,
        render_mode: str | None = None,
    ):
        super().__init__(render_mode)
        self.balance_spec = BalanceSpec(
            paradigm=paradigm,
            sim=BalanceSimSpec(episode_s=float(episode_s)),
            init=BalanceInit(float(tilt_max_deg), float(rate_max_deg_s)),
        )
        self.balance_spec.validate("BallbotBalanceEnv")
        self.task = BalanceTask(self.balance_spec, 1, nthread=1)

    def _start_episode(self) -> dict[str, Any]:
        self.task.reset_to(np.array([0]), [self.task.draw_state(self.np_random)])
        return {"tilt_deg": float(self.task.physics.tilt_deg()[0])}

    def _step_info(self, result: BalanceStep) -> dict[str, Any]:
        return {
            "tilt_deg": float(self.task.physics.tilt_deg()[0]),
            "fell": bool(result.fell[0]),
            "saturated": bool(result.saturated[0]),
            "flagged": bool(result.flagged[0]),
        }
