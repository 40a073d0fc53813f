"""The `eval_trace` file: every control step of a balance run's test episodes, one .npz.

Written by the balance job (`balance/job.py`), read by the chapter 5 figures (`report/balance.py`)
and `render`. Arrays (E test episodes, T control steps; entries past an episode's end are NaN):

    t (T,) s, tilt_deg / speed_xy (m/s) / yaw_rate (rad/s) (E, T), actions (E, T, 3) in [-1, 1],
    commanded / measured (E, T, 3) actuator velocities in rad/s, ball_xy (E, T, 2), gravity (E, T, 3),
    qpos (E, T, nq), reward (E, T), length (E,) control steps taken, ended (E,) str,
    action_names (3,), paradigm, control_dt

`save` and `load` are the only code that knows these keys.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ballbot_lab.core.errors import UserError

if TYPE_CHECKING:
    from ballbot_lab.balance.task import BalanceTraces

TRACE_ARTIFACT = "eval_trace"
"""The artifact holding a run's trace file (`eval_trace.npz` in its run directory)."""


@dataclass(frozen=True)
class BalanceTrace:
    """The test episodes of one run (artifact `eval_trace`): E episodes, T control steps.

    State arrays at index j hold the state j control steps in; `actions`, `commanded` and `reward`
    at j belong to the step taken from state j. Entries of an episode past its `length` are NaN."""

    t: np.ndarray
    """(T,) seconds at each control step."""
    tilt_deg: np.ndarray
    """(E, T) trunk tilt from upright, degrees."""
    speed_xy: np.ndarray
    """(E, T) trunk horizontal speed, m/s."""
    yaw_rate: np.ndarray
    """(E, T) trunk angular velocity about the vertical, rad/s."""
    actions: np.ndarray
    """(E, T, 3) policy actions in [-1, 1]."""
    commanded: np.ndarray
    """(E, T, 3) commanded actuator velocities, rad/s."""
    measured: np.ndarray
    """(E, T, 3) measured actuator velocities, rad/s."""
    ball_xy: np.ndarray
    """(E, T, 2) ball position, m."""
    gravity: np.ndarray
    """(E, T, 3) gravity projected into the trunk frame."""
    qpos: np.ndarray
    """(E, T, nq) joint positions (what `render` replays)."""
    reward: np.ndarray
    """(E, T) reward of each step."""
    length: np.ndarray
    """(E,) control steps taken per episode."""
    ended: tuple[str, ...]
    """(E,) how each episode ended: time_out, fell, saturated or flagged."""
    action_names: tuple[str, ...]
    """(3,) the actuators the actions drive."""
    paradigm: str
    control_dt: float
    """Seconds per control step."""

    @property
    def episodes(self) -> int:
        return int(self.tilt_deg.shape[0])

    @classmethod
    def of(
        cls, traces: BalanceTraces, *, action_names: tuple[str, ...], paradigm: str, control_dt: float
    ) -> BalanceTrace:
        """The stored part of `run_balance_episodes`' traces (its per-term rewards are not kept)."""
        return cls(
            t=traces.t,
            tilt_deg=traces.tilt_deg,
            speed_xy=traces.speed_xy,
            yaw_rate=traces.yaw_rate,
            actions=traces.actions,
            commanded=traces.commanded,
            measured=traces.measured,
            ball_xy=traces.ball_xy,
            gravity=traces.gravity,
            qpos=traces.qpos,
            reward=traces.reward,
            length=traces.length,
            ended=tuple(traces.ended),
            action_names=tuple(action_names),
            paradigm=paradigm,
            control_dt=float(control_dt),
        )


KEYS = tuple(f.name for f in fields(BalanceTrace))
"""The arrays of a trace file, one per field."""


def save(path: str | Path, trace: BalanceTrace) -> None:
    """Write `trace` to `path` (.npz, compressed)."""
    np.savez_compressed(
        path,
        **{k: getattr(trace, k) for k in KEYS if k not in ("ended", "action_names", "paradigm", "control_dt")},
        ended=np.array(trace.ended),
        action_names=np.array(trace.action_names),
        paradigm=np.array(trace.paradigm),
        control_dt=np.float64(trace.control_dt),
    )


def load(path: str | Path) -> BalanceTrace:
    """Read a trace file; a missing array or a shape that does not fit is a UserError naming the file."""
    with np.load(path, allow_pickle=False) as data:
        missing = [k for k in KEYS if k not in data]
        if missing:
            raise UserError(f"trace file {path} lacks {', '.join(missing)}")
        trace = BalanceTrace(
            t=np.asarray(data["t"], float),
            tilt_deg=np.atleast_2d(np.asarray(data["tilt_deg"], float)),
            speed_xy=np.atleast_2d(np.asarray(data["speed_xy"], float)),
            yaw_rate=np.atleast_2d(np.asarray(data["yaw_rate"], float)),
            actions=np.asarray(data["actions"], float),
            commanded=np.asarray(data["commanded"], float),
            measured=np.asarray(data["measured"], float),
            ball_xy=np.asarray(data["ball_xy"], float),
            gravity=np.asarray(data["gravity"], float),
            qpos=np.asarray(data["qpos"], float),
            reward=np.atleast_2d(np.asarray(data["reward"], float)),
            length=np.atleast_1d(np.asarray(data["length"], int)),
            ended=tuple(str(n) for n in np.atleast_1d(data["ended"])),
            action_names=tuple(str(n) for n in data["action_names"]),
            paradigm=str(data["paradigm"]),
            control_dt=float(data["control_dt"]),
        )
    e, t = trace.tilt_deg.shape
    shapes = {
        "t": (trace.t.shape, (t,)),
        "speed_xy": (trace.speed_xy.shape, (e, t)),
        "yaw_rate": (trace.yaw_rate.shape, (e, t)),
        "actions": (trace.actions.shape, (e, t, 3)),
        "commanded": (trace.commanded.shape, (e, t, 3)),
        "measured": (trace.measured.shape, (e, t, 3)),
        "ball_xy": (trace.ball_xy.shape, (e, t, 2)),
        "gravity": (trace.gravity.shape, (e, t, 3)),
        "qpos": (trace.qpos.shape[:2], (e, t)),
        "reward": (trace.reward.shape, (e, t)),
        "length": (trace.length.shape, (e,)),
        "ended": ((len(trace.ended),), (e,)),
        "action_names": ((len(trace.action_names),), (3,)),
    }
    wrong = [f"{k} {got} (expected {want})" for k, (got, want) in shapes.items() if got != want]
    if wrong:
        raise UserError(f"trace file {path}: {', '.join(wrong)}")
    return trace
