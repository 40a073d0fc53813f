"""The `eval_trace` file: save / load round-trips, a file written the way the job wrote it before
`balance/trace.py` existed still loads, and a missing array or a wrong shape is refused by name."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ballbot_lab.balance import trace
from ballbot_lab.balance.trace import KEYS, BalanceTrace
from ballbot_lab.core.errors import UserError

E, T, NQ = 2, 5, 7


def _trace() -> BalanceTrace:
    rng = np.random.default_rng(0)
    length = np.array([T - 1, 2])

    def nan_past(x):
        x = np.array(x, float)
        x[1, length[1] + 1 :] = np.nan
        return x

    return BalanceTrace(
        t=np.arange(T) * 0.02,
        tilt_deg=nan_past(rng.normal(0, 1, (E, T))),
        speed_xy=nan_past(rng.normal(0, 1, (E, T))),
        yaw_rate=nan_past(rng.normal(0, 1, (E, T))),
        actions=nan_past(rng.uniform(-1, 1, (E, T, 3))),
        commanded=nan_past(rng.normal(0, 1, (E, T, 3))),
        measured=nan_past(rng.normal(0, 1, (E, T, 3))),
        ball_xy=nan_past(rng.normal(0, 1, (E, T, 2))),
        gravity=nan_past(rng.normal(0, 1, (E, T, 3))),
        qpos=nan_past(rng.normal(0, 1, (E, T, NQ))),
        reward=nan_past(rng.normal(0, 1, (E, T))),
        length=length,
        ended=("time_out", "fell"),
        action_names=("wheel_0", "wheel_1", "wheel_2"),
        paradigm="sphere_rollers",
        control_dt=0.02,
    )


def _assert_equal(a: BalanceTrace, b: BalanceTrace) -> None:
    for k in KEYS:
        x, y = getattr(a, k), getattr(b, k)
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y)
        else:
            assert x == y, k


def test_save_load_round_trip(tmp_path):
    original = _trace()
    trace.save(tmp_path / "eval_trace.npz", original)
    loaded = trace.load(tmp_path / "eval_trace.npz")
    _assert_equal(loaded, original)
    assert loaded.episodes == E and isinstance(loaded.control_dt, float) and isinstance(loaded.paradigm, str)


def test_a_file_in_the_jobs_earlier_layout_loads(tmp_path):
    """The keys and dtypes the balance job (then jobs/balance.py) wrote with np.savez_compressed before this module."""
    tr = _trace()
    path = tmp_path / "old.npz"
    np.savez_compressed(
        path,
        **{k: getattr(tr, k) for k in KEYS if k not in ("ended", "action_names", "paradigm", "control_dt")},
        ended=np.array(tr.ended),
        action_names=np.array(tr.action_names),
        paradigm=np.array(tr.paradigm),
        control_dt=tr.control_dt,
    )
    _assert_equal(trace.load(path), tr)


def test_missing_arrays_and_wrong_shapes_are_named(tmp_path):
    tr = _trace()
    path = tmp_path / "t.npz"
    data = {k: np.asarray(getattr(tr, k)) for k in KEYS if k not in ("qpos", "ended")}
    np.savez(path, **data)
    with pytest.raises(UserError, match=r"lacks qpos, ended"):
        trace.load(path)
    trace.save(path, dataclasses.replace(tr, measured=tr.measured[:, :, :2], ended=("fell",)))
    with pytest.raises(UserError, match=r"measured \(2, 5, 2\) \(expected \(2, 5, 3\)\), ended"):
        trace.load(path)
