"""The chapter 5 balancing task on `mujoco.batch.Batch`: N simplified ballbots, velocity control.

The models come from `balance/model.py` (one per paradigm) and the physics accessors (tilt,
heading, velocities in the world or trunk frame, actuator velocities), actuation and stepping from
`balance/physics.py`; this module holds the task logic over them: observations, actions, rewards,
terminations, resets and episode bookkeeping (dm_control's split of `Physics` from `Task`). The
rsl-rl `VecEnv` (`balance/vecenv.py`), the gymnasium env (`balance/gym_env.py`) and the test
episodes (`run_balance_episodes`) are thin layers over it.

Observation (18, float64; thesis section 5.2.2):

| index | quantity                                                   | unit           |
|-------|------------------------------------------------------------|----------------|
| 0-2   | projected gravity, the unit vector -z_world in the trunk frame | (0, 0, -1) upright |
| 3-5   | actuator velocities (action order) / `physics.action_limit` | O(1)           |
| 6-8   | trunk centre-of-mass velocity, trunk frame                 | m/s            |
| 9-11  | trunk angular velocity, trunk frame                        | rad/s          |
| 12-14 | commands: vx, vy (world), yaw rate (zero: balancing)       | m/s, rad/s     |
| 15-17 | previous action (clipped; zeros after a reset)             |                |

Action (3): clipped to [-1, 1]; ctrl = a * `physics.action_limit` (rad/s) on the paradigm's three
velocity actuators, held for the `decimation` simulator steps of a control step.

Episode end, decided after the control step (so every action is applied for its whole step and the
step's reward is that of a real transition):
- saturated (terminal): some |a_j| >= `spec.saturation`. The thesis ends an episode "if the network
  outputs an action at the maximum allowed magnitude"; the action is still applied for its step, so
  saturating earns one step's reward and then nothing;
- fell (terminal): the tilt (angle between trunk z and world z) reached `spec.max_tilt_deg`;
- flagged (terminal): non-finite state, a MuJoCo warning or error; its reward terms are zero;
- time_out (truncation): `sim.episode_s` reached with none of the above.
Exactly one of these is set for a finished robot, in the order flagged, saturated, fell, time_out.

Reward (per control step, `BalanceRewardSpec`): the sum of `TERMS`, computed at the state reached,
with the step's action a and the previous one (zeros after a reset):
r_o = -w_o (g_x^2 + g_y^2) + c, r_a = w_a sum a^2, r_l = w_l sum (a_prev - a)^2,
r_vl = exp(-|c_l - v_l|^2 / sigma_l) (v_l the trunk centre of mass's horizontal velocity),
r_va = exp(-(c_a - v_a)^2 / sigma_a) (v_a the trunk's yaw rate, world z), and ours,
r_v = w_v |c_l - v_l|^2 (zero at the default w_v = 0).

Reset (`BalancePhysics.tilted_state`): the settled rest pose rotated rigidly about the ball centre (the
ball stays where it lies on the floor, the wheels keep their contacts with it), moving as a rigid
rotation about the ball's lowest point (rolling, no slip anywhere).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ballbot_lab.balance.metrics import ENDINGS
from ballbot_lab.balance.physics import BalancePhysics
from ballbot_lab.balance.spec import BalanceSpec
from ballbot_lab.core.arrays import numpy_xp

OBS_DIM = 18
ACT_DIM = 3
TERMS = ("r_o", "r_a", "r_l", "r_vl", "r_va", "r_v")
OBS_SLICES = {
    "gravity": slice(0, 3),
    "actuator_velocity": slice(3, 6),
    "trunk_velocity": slice(6, 9),
    "trunk_angular_velocity": slice(9, 12),
    "commands": slice(12, 15),
    "prev_action": slice(15, 18),
}
"""Where each quantity sits in the observation (see the module docstring)."""


@dataclass(frozen=True)
class BalanceStep:
    """One control step of the robots `ids` (all of them unless `step` was given ids)."""

    ids: np.ndarray
    obs: np.ndarray
    reward: np.ndarray
    terms: dict[str, np.ndarray]
    done: np.ndarray
    time_out: np.ndarray
    """Truncation at `sim.episode_s`; the others are terminal (mutually exclusive, see the module)."""
    fell: np.ndarray
    saturated: np.ndarray
    flagged: np.ndarray

    def ended(self) -> list[str | None]:
        """Per robot, how its episode ended with this step (`metrics.ENDINGS`), or None."""
        flags = (self.time_out, self.fell, self.saturated, self.flagged)
        return [next((e for e, f in zip(ENDINGS, flags) if f[i]), None) for i in range(len(self.ids))]


def reward_terms(
    spec: BalanceSpec,
    gravity: np.ndarray,
    action: np.ndarray,
    prev_action: np.ndarray,
    v_xy: np.ndarray,
    yaw_rate: np.ndarray,
    commands: np.ndarray,
) -> dict[str, np.ndarray]:
    """The five terms (thesis eqs. 5.1-5.5, exponents negative) and our speed penalty r_v for n
    robots; arrays (n, ...)."""
    r = spec.reward
    speed_error = np.sum((commands[:, :2] - v_xy) ** 2, axis=1)
    return {
        "r_o": -r.w_o * (gravity[:, 0] ** 2 + gravity[:, 1] ** 2) + r.c,
        "r_a": r.w_a * np.sum(action**2, axis=1),
        "r_l": r.w_l * np.sum((prev_action - action) ** 2, axis=1),
        "r_vl": np.exp(-speed_error / r.sigma_l),
        "r_va": np.exp(-((commands[:, 2] - yaw_rate) ** 2) / r.sigma_a),
        "r_v": r.w_v * speed_error,
    }


class BalanceTask:
    """`num_envs` ballbots of `spec.paradigm` balancing under a controller, on one `Batch`.

    The task logic over `physics` (a `BalancePhysics`, which owns the model, the batch and every
    physical accessor): observations, actions, rewards, episode ends and resets, and the episode
    bookkeeping (`control_steps`, `prev_action`, `commands`, the reset pose's `ball_start` and
    `yaw_start`, and `flag_reason`, why a flagged robot was flagged).

    Construction starts every robot's first episode (drawn from the task's rng). Robots are
    stepped by `step` (all, or the subset `ids`) and restarted by `reset` (drawn from the task's
    rng) or `reset_to` (given states); a finished robot keeps its last state until the caller
    resets it, as in `falls.task.FallTask`.
    """

    xp = numpy_xp
    """Its arrays are numpy's, on the host (C MuJoCo only)."""
    device = "cpu"

    def __init__(self, spec: BalanceSpec, num_envs: int, *, nthread: int = 0, seed: int | None = None):
        spec.validate("spec")
        self.spec, self.n = spec, num_envs
        self.physics = BalancePhysics(spec.paradigm, num_envs, timestep=spec.sim.timestep, nthread=nthread)
        self.decimation = spec.sim.decimation
        self.control_dt = 1.0 / spec.sim.control_hz
        self.max_control_steps = -(-spec.sim.max_steps // self.decimation)
        self.rng = np.random.default_rng(spec.seed if seed is None else seed)
        self.commands = np.zeros((num_envs, 3))
        """Per robot: desired vx, vy (world, m/s) and yaw rate (rad/s); zero for balancing."""
        self.prev_action = np.zeros((num_envs, ACT_DIM))
        self.control_steps = np.zeros(num_envs, int)
        self.ball_start = np.zeros((num_envs, 2))
        """Ball centre (x, y) at each robot's reset: the point it balances on."""
        self.yaw_start = np.zeros(num_envs)
        """Trunk heading at each robot's reset (rad)."""
        self.flag_reason: list[str | None] = [None] * num_envs
        self.reset()

    # ------------------------------------------------------------------ resets
    def draw_state(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(qpos, qvel) of a new episode drawn from `spec.init` (`BalancePhysics.tilted_state` of a
        tilt U[0, tilt_max_deg], a heading U[0, 360) deg and a rate U[0, rate_max_deg_s], in that
        order)."""
        init = self.spec.init
        tilt = rng.uniform(0.0, init.tilt_max_deg)
        heading = rng.uniform(0.0, 360.0)
        rate = rng.uniform(0.0, init.rate_max_deg_s)
        return self.physics.tilted_state(tilt, heading, rate)

    def reset(self, idx: np.ndarray | None = None) -> None:
        """Start new episodes for the robots `idx` (all by default), drawn from the task's rng."""
        idx = np.arange(self.n) if idx is None else np.asarray(idx)
        self.reset_to(idx, [self.draw_state(self.rng) for _ in idx])

    def reset_to(self, idx: np.ndarray, states: list[tuple[np.ndarray, np.ndarray]]) -> None:
        """Start new episodes for the robots `idx` from `states`, one (qpos, qvel) each."""
        idx = np.asarray(idx, dtype=int)
        if len(idx) != len(states):
            raise ValueError(f"reset_to: {len(idx)} robots but {len(states)} states")
        if not len(idx):
            return
        self.physics.set_state(idx, states)
        for i in idx:
            self.flag_reason[i] = None
        self.prev_action[idx] = 0.0
        self.control_steps[idx] = 0
        self.ball_start[idx] = self.physics.ball_position(idx)[:, :2]
        self.yaw_start[idx] = self.physics.yaw(idx)

    # ------------------------------------------------------------------ observation
    def observe(self, ids: np.ndarray | None = None) -> np.ndarray:
        """(n, 18) observations (layout in the module docstring)."""
        ids = self._all(ids)
        physics = self.physics
        omega_trunk, v_trunk = physics.trunk_velocity_local(ids)
        return np.concatenate(
            [
                physics.gravity(ids),
                physics.actuator_velocity(ids) / physics.action_limit,
                v_trunk,
                omega_trunk,
                self.commands[ids],
                self.prev_action[ids],
            ],
            axis=1,
        )

    def probe(self, ids: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """What the evaluation traces at each control step: `tilt_deg` (n,), `speed_xy` (n,) m/s
        (trunk centre of mass, world), `yaw_rate` (n,) rad/s (trunk, world z), `commanded` (n, 3)
        rad/s (the ctrl being held), `measured` (n, 3) rad/s (actuator velocities), `ball_xy`
        (n, 2), `gravity` (n, 3) (projected, trunk frame)."""
        ids = self._all(ids)
        physics = self.physics
        omega, v = physics.trunk_velocity(ids)
        return {
            "tilt_deg": physics.tilt_deg(ids),
            "speed_xy": np.hypot(v[:, 0], v[:, 1]),
            "yaw_rate": omega[:, 2],
            "commanded": physics.commanded(ids),
            "measured": physics.actuator_velocity(ids),
            "ball_xy": physics.ball_position(ids)[:, :2],
            "gravity": physics.gravity(ids),
        }

    # ------------------------------------------------------------------ step
    def step(self, actions: np.ndarray, ids: np.ndarray | None = None) -> BalanceStep:
        """Apply one control step of `actions` (len(ids), 3) to the robots `ids` (all by default)."""
        ids = self._all(ids)
        action = np.clip(np.nan_to_num(np.asarray(actions, float).reshape(len(ids), ACT_DIM)), -1.0, 1.0)
        self.physics.apply(action * self.physics.action_limit, ids)
        failed = self.physics.step(self.decimation, ids)
        self.control_steps[ids] += 1
        flagged = np.array([reason is not None for reason in failed], bool)
        for i in np.flatnonzero(flagged):
            self.flag_reason[ids[i]] = failed[i]
        saturated, fell, time_out = self._endings(action, flagged, ids)
        terms = self._reward_terms(action, flagged, ids)
        self.prev_action[ids] = action
        reward = sum((terms[name] for name in TERMS), np.zeros(len(ids)))
        done = flagged | saturated | fell | time_out
        return BalanceStep(
            ids, np.nan_to_num(self.observe(ids)), reward, terms, done, time_out, fell, saturated, flagged
        )

    def _endings(
        self, action: np.ndarray, flagged: np.ndarray, ids: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(saturated, fell, time_out) of the robots `ids` after their step with `action`: at most
        one per robot, none for a flagged one, in that order of precedence (the module docstring)."""
        spec = self.spec
        saturated = (np.abs(action) >= spec.saturation).any(axis=1) & ~flagged
        tilt = np.nan_to_num(self.physics.tilt_deg(ids), nan=180.0)
        fell = (tilt >= spec.max_tilt_deg) & ~flagged & ~saturated
        time_out = (self.control_steps[ids] >= self.max_control_steps) & ~flagged & ~saturated & ~fell
        return saturated, fell, time_out

    def _reward_terms(self, action: np.ndarray, flagged: np.ndarray, ids: np.ndarray) -> dict[str, np.ndarray]:
        """`reward_terms` at the state the robots `ids` reached with `action` (before `prev_action`
        moves on), NaN read as zero and every term zero for a flagged robot."""
        omega, v = self.physics.trunk_velocity(ids)
        terms = reward_terms(
            self.spec,
            self.physics.gravity(ids),
            action,
            self.prev_action[ids],
            v[:, :2],
            omega[:, 2],
            self.commands[ids],
        )
        return {name: np.where(flagged, 0.0, np.nan_to_num(terms[name])) for name in TERMS}

    def _all(self, ids: np.ndarray | None) -> np.ndarray:
        return np.arange(self.n) if ids is None else np.asarray(ids, dtype=int)


# ---------------------------------------------------------------------- test episodes
@dataclass(frozen=True)
class BalanceTraces:
    """E test episodes at every control step, T = max_control_steps + 1.

    State arrays at index j hold the state at `t[j]` = j control steps (j = 0 before any action),
    for j = 0 .. length. `actions[:, j]`, `commanded[:, j]`, `reward[:, j]` and `terms[name][:, j]`
    belong to the step taken from state j (j = 0 .. length - 1), so `commanded - measured` at j
    compares the new command with the velocity it starts from (the thesis' one-step delay).
    Everything past an episode's end is NaN.
    """

    t: np.ndarray
    tilt_deg: np.ndarray
    speed_xy: np.ndarray
    yaw_rate: np.ndarray
    commanded: np.ndarray
    measured: np.ndarray
    ball_xy: np.ndarray
    gravity: np.ndarray
    qpos: np.ndarray
    """(E, T, nq)."""
    actions: np.ndarray
    """(E, T, 3) clipped actions in [-1, 1]."""
    reward: np.ndarray
    terms: dict[str, np.ndarray]
    length: np.ndarray
    """(E,) control steps taken."""
    ended: tuple[str, ...]
    """Per episode: time_out, fell, saturated or flagged (time_out also when `max_control_steps`
    stopped it before the task's own limit)."""


STATE_TRACES = ("tilt_deg", "speed_xy", "yaw_rate", "measured", "ball_xy", "gravity")


class _TraceRecorder:
    """The arrays of `BalanceTraces` for `episodes` episodes of up to `steps` control steps of
    `task`, NaN until recorded."""

    def __init__(self, task: BalanceTask, episodes: int, steps: int):
        self.task = task
        shape = (episodes, steps + 1)
        first = task.probe(np.arange(episodes))
        self.traces = {k: np.full(shape + first[k].shape[1:], np.nan) for k in (*STATE_TRACES, "commanded")}
        self.qpos = np.full(shape + (task.physics.model.nq,), np.nan)
        self.actions = np.full(shape + (ACT_DIM,), np.nan)
        self.reward = np.full(shape, np.nan)
        self.terms = {name: np.full(shape, np.nan) for name in TERMS}
        self.length = np.zeros(episodes, int)
        self.ended: list[str] = ["time_out"] * episodes

    def state(self, j: int, rows: np.ndarray) -> None:
        """The state of the robots `rows` after j control steps."""
        values = self.task.probe(rows)
        for k in STATE_TRACES:
            self.traces[k][rows, j] = values[k]
        self.qpos[rows, j] = self.task.physics.qpos(rows)

    def step(self, j: int, result: BalanceStep) -> None:
        """Control step j of the robots `result.ids`, just taken: its command, action and reward."""
        rows = result.ids
        self.traces["commanded"][rows, j] = self.task.probe(rows)["commanded"]
        self.actions[rows, j] = self.task.prev_action[rows]
        self.reward[rows, j] = result.reward
        for name in TERMS:
            self.terms[name][rows, j] = result.terms[name]
        self.length[rows] += 1
        for i, how in zip(rows, result.ended()):
            if how is not None:
                self.ended[i] = how

    def result(self, t: np.ndarray) -> BalanceTraces:
        """The traces recorded, at times `t`."""
        return BalanceTraces(
            t=t,
            qpos=self.qpos,
            actions=self.actions,
            reward=self.reward,
            terms=self.terms,
            length=self.length,
            ended=tuple(self.ended),
            **self.traces,
        )


def run_balance_episodes(
    task: BalanceTask,
    states: list[tuple[np.ndarray, np.ndarray]],
    controller: Callable[[np.ndarray], np.ndarray],
    max_control_steps: int,
) -> BalanceTraces:
    """Reset robot i of `task` to `states[i]` (len(states) <= task.n) and step the robots with
    `controller` (obs of every robot (task.n, 18) -> actions (task.n, 3)) until each episode ends
    or `max_control_steps` steps; no auto-reset."""
    e = len(states)
    if e > task.n:
        raise ValueError(f"run_balance_episodes: {e} states for a task of {task.n} robots")
    ids = np.arange(e)
    task.reset_to(ids, states)
    steps = min(max_control_steps, task.max_control_steps)
    recorder = _TraceRecorder(task, e, steps)
    recorder.state(0, ids)
    active = ids
    for j in range(steps):
        if not len(active):
            break
        result = task.step(np.asarray(controller(task.observe()), float)[active], active)
        recorder.step(j, result)
        recorder.state(j + 1, active)
        active = active[~result.done]
    return recorder.result(np.arange(steps + 1) * task.control_dt)
