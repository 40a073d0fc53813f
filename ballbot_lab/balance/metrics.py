"""What a balancing test episode is judged by (thesis section 5.3, made into numbers).

Per episode, from its traces at the control rate: how long it balanced (until it fell, saturated an
actuator or reached the test duration), the first time the tilt reached 10 deg (the thesis' "allowable
tilt" line), max and RMS tilt after the first `settle_s` seconds (the whole episode when it ended
earlier), the ball's horizontal drift from its start, the trunk's mean horizontal speed after the
first `SPEED_AFTER_S` seconds (whether it balances in place; absent for an episode that ended
before), and the action smoothness: the mean over control steps of sum_j (a_j(t) - a_j(t-1))^2,
actions in [-1, 1] (the quantity eq. 5.3 penalises).
"""

from __future__ import annotations

import numpy as np

ALLOWABLE_TILT_DEG = 10.0
"""The thesis' allowable tilt: `first_10deg_s` is when the tilt first reached it, the tilt figures
draw it dashed (an episode ends at `max_tilt_deg`, 20 deg)."""
ENDINGS = ("time_out", "fell", "saturated", "flagged")
SPEED_AFTER_S = 10.0
"""`speed_mps` is the mean over the control steps from this time on (ours: issue 15's target, mean
speed after 10 s <= 0.05 m/s, is measured so)."""


def episode_metrics(
    t: np.ndarray,
    tilt_deg: np.ndarray,
    ball_xy: np.ndarray,
    actions: np.ndarray,
    length: int,
    control_dt: float,
    settle_s: float,
    speed_xy: np.ndarray | None = None,
) -> dict[str, float]:
    """One episode's numbers; arrays hold its control steps 0 .. length (NaN beyond); `speed_xy`: the
    trunk's horizontal speed, m/s (without it, no `speed_mps`)."""
    n = length + 1  # states recorded: before the first action and after each of `length` steps
    tilt = tilt_deg[:n]
    after = tilt[t[:n] >= settle_s - 1e-9]
    window = after if len(after) else tilt
    reached = np.flatnonzero(tilt >= ALLOWABLE_TILT_DEG)
    a = actions[:length]
    out = {
        "balanced_s": length * control_dt,
        "max_tilt_deg": float(np.nanmax(window)),
        "rms_tilt_deg": float(np.sqrt(np.nanmean(window**2))),
        "drift_m": float(np.linalg.norm(ball_xy[n - 1] - ball_xy[0])),
        "smoothness": float(np.mean(np.sum(np.diff(a, axis=0) ** 2, axis=1))) if len(a) > 1 else 0.0,
    }
    if len(reached):
        out["first_10deg_s"] = float(t[reached[0]])
    late = t[:n] >= SPEED_AFTER_S - 1e-9
    if speed_xy is not None and late.any():
        out["speed_mps"] = float(np.mean(speed_xy[:n][late]))
    return out


def summary_rows(
    per_episode: list[dict[str, float]], ended: list[str], duration_s: float
) -> list[tuple[str, int, float]]:
    """Metric rows of a test: `eval/<name>` means over the episodes (first_10deg_s over those that
    reached 10 deg), the fractions `eval/survived`, `eval/fell`, `eval/saturated`, `eval/flagged`,
    and per episode `eval/episode_<name>` (step = episode)."""
    rows: list[tuple[str, int, float]] = [("eval/episodes", 0, float(len(per_episode)))]
    names = ("balanced_s", "max_tilt_deg", "rms_tilt_deg", "drift_m", "speed_mps", "smoothness", "first_10deg_s")
    for name in names:
        values = [m[name] for m in per_episode if name in m]
        if values:
            rows.append((f"eval/{name}", 0, float(np.mean(values))))
        rows += [(f"eval/episode_{name}", i, float(m[name])) for i, m in enumerate(per_episode) if name in m]
    survived = [e == "time_out" and m["balanced_s"] >= duration_s - 1e-9 for e, m in zip(ended, per_episode)]
    rows.append(("eval/survived", 0, float(np.mean(survived))))
    for ending in ENDINGS[1:]:
        rows.append((f"eval/{ending}", 0, float(np.mean([e == ending for e in ended]))))
    return rows
