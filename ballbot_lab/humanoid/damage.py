"""Per-episode damage statistics, updated chunk by chunk (no per-contact Python loop): the
reductions over bodies in one C pass (`_fold.body_sums`), the rest in numpy.

The quantities follow the thesis' chapter 3 (eqs. 3.3-3.7):
- contact force on body b at simulator step t, cf_b(t), from the floor (world frame, newtons);
- S_c(t) = sum_b ||cf_b(t)||^2, the overall contact force;
- joint yank S_y(t) = sum_i (df_i(t) - df_i(t-1))^2 over the 14 actuated joints, df_i the joint's
  actuator torque (zero at an episode's first step, which has no previous value);
- momentum change S_m(t) = sum_b ||m_b a_b(t)||^2.
Bodies outside `damage_mask` (by default the ball, which carries the weight) are left out of every
sum and maximum, but their per-body maximum F_z is still kept.
"""

from __future__ import annotations

import numpy as np

try:
    from ballbot_lab.humanoid import _fold  # type: ignore[attr-defined]
except ImportError as err:  # a checkout whose extensions were never compiled
    raise ImportError(
        f"the compiled module ballbot_lab.humanoid._fold is missing ({err}); reinstall the package with a "
        "C compiler: pip install -e ."
    ) from err

TOP_K = 5
"""Values kept for the thesis' mean-based reward (mean of the five largest, eq. 3.7)."""
IMPACT_FORCE_N = 1.0
"""A damage body touching the floor with more than this counts as the first impact."""


class DamageAccumulator:
    """Running per-simulation maxima over an episode, fed with chunks of simulator steps."""

    def __init__(
        self, nsim: int, damage_mask: np.ndarray, body_mass: np.ndarray, dt: float, trace_steps: int | None = None
    ):
        self.nsim, self.nbody, self.dt = nsim, len(damage_mask), dt
        self.mask = np.ascontiguousarray(damage_mask, bool)
        if not self.mask.any():
            raise ValueError("damage_mask counts no body")
        self.mass2 = np.ascontiguousarray(np.where(self.mask, np.asarray(body_mass, float) ** 2, 0.0))
        self.trace = np.zeros((nsim, trace_steps, self.nbody)) if trace_steps else None
        self.reset(np.arange(nsim))

    def reset(self, ids: np.ndarray) -> None:
        """Start new episodes in simulations `ids`."""
        if not hasattr(self, "max_norm"):
            n, nb = self.nsim, self.nbody
            self.max_norm = np.zeros(n)
            self.max_fz = np.zeros(n)
            self.max_fz_body = np.zeros(n, int)
            self.max_fz_step = np.zeros(n, int)
            self.body_max_fz = np.zeros((n, nb))
            self.max_sc = np.zeros(n)
            self.max_sy = np.zeros(n)
            self.max_sm = np.zeros(n)
            self.top_sc = np.zeros((n, TOP_K))
            self.top_sy = np.zeros((n, TOP_K))
            self.impact_step = np.full(n, -1)
            self.prev_df = np.zeros((n, 0))
            self.has_prev = np.zeros(n, bool)
        for arr in (
            self.max_norm,
            self.max_fz,
            self.max_fz_body,
            self.max_fz_step,
            self.body_max_fz,
            self.max_sc,
            self.max_sy,
            self.max_sm,
            self.top_sc,
            self.top_sy,
        ):
            arr[ids] = 0
        self.impact_step[ids] = -1
        self.has_prev[ids] = False
        if self.trace is not None:
            self.trace[ids] = 0.0

    def trace_of(self, sim: int, steps: int) -> np.ndarray:
        """A copy of simulation `sim`'s floor F_z per body over its first `steps` physics steps,
        (steps, nbody); only for an accumulator made with `trace_steps`."""
        if self.trace is None:
            raise ValueError("this DamageAccumulator records no trace: make it with trace_steps")
        return self.trace[sim, :steps].copy()

    def update(
        self,
        ids: np.ndarray,
        step0: np.ndarray,
        sensed_force: np.ndarray,
        joint_force: np.ndarray,
        acc: np.ndarray,
        valid: np.ndarray,
        gravity: np.ndarray | None = None,
    ) -> dict[str, np.ndarray]:
        """Fold in one chunk: for simulations `ids` (n,), records of K steps starting at `step0` (n,).

        sensed_force, acc: (n, K, nbody, 3) minus the world-frame floor force on each body (as the
        contact sensor reports it) and the acceleration of its centre of mass, `gravity` (3,) added
        to it (an accelerometer's reading plus gravity, without a copy: arrays may be strided views
        of the simulator's records); joint_force: (n, K, njoint); valid: (n, K) which records belong
        to the episode. Returns the per-step sums S_c, S_y, S_m, each (n, K), for rewards that need
        them.
        """
        n, k = valid.shape
        step_norm2, sc, step_fz, sm = (np.empty((n, k)) for _ in range(4))
        step_body = np.empty((n, k), np.int64)
        body_fz = np.empty((n, self.nbody))
        _fold.body_sums(
            sensed_force,
            acc,
            np.zeros(3) if gravity is None else np.asarray(gravity, float),
            self.mask,
            self.mass2,
            np.asarray(valid, bool),
            step_norm2,
            sc,
            step_fz,
            step_body,
            sm,
            body_fz,
        )
        self.max_norm[ids] = np.maximum(self.max_norm[ids], np.sqrt(step_norm2.max(axis=1)))

        best = step_fz.argmax(axis=1)
        rows = np.arange(n)
        best_fz = step_fz[rows, best]
        better = best_fz > self.max_fz[ids]
        upd = ids[better]
        self.max_fz[upd] = best_fz[better]
        self.max_fz_step[upd] = step0[better] + best[better]
        self.max_fz_body[upd] = step_body[rows, best][better]
        self.body_max_fz[ids] = np.maximum(self.body_max_fz[ids], body_fz)

        touching = step_norm2 > IMPACT_FORCE_N**2  # zero on invalid steps
        new_impact = touching.any(axis=1) & (self.impact_step[ids] < 0)
        if new_impact.any():
            self.impact_step[ids[new_impact]] = step0[new_impact] + touching[new_impact].argmax(axis=1)

        sy = self._yank(ids, joint_force, valid)
        self.max_sc[ids] = np.maximum(self.max_sc[ids], sc.max(axis=1))
        self.max_sy[ids] = np.maximum(self.max_sy[ids], sy.max(axis=1))
        self.max_sm[ids] = np.maximum(self.max_sm[ids], sm.max(axis=1))
        self.top_sc[ids] = _top_k(np.concatenate([self.top_sc[ids], sc], axis=1))
        self.top_sy[ids] = _top_k(np.concatenate([self.top_sy[ids], sy], axis=1))

        if self.trace is not None:
            cols = step0[:, None] + np.arange(k)[None, :]
            keep = valid & (cols < self.trace.shape[1])
            sims = np.broadcast_to(ids[:, None], cols.shape)
            self.trace[sims[keep], cols[keep]] = -sensed_force[..., 2][keep]
        return {"sc": sc, "sy": sy, "sm": sm}

    def _yank(self, ids: np.ndarray, joint_force: np.ndarray, valid: np.ndarray) -> np.ndarray:
        if self.prev_df.shape[1] != joint_force.shape[2]:
            self.prev_df = np.zeros((self.nsim, joint_force.shape[2]))
        prev = np.where(self.has_prev[ids, None], self.prev_df[ids], joint_force[:, 0])
        series = np.concatenate([prev[:, None], joint_force], axis=1)
        sy = (np.diff(series, axis=1) ** 2).sum(axis=2)
        sy = np.where(valid, sy, 0.0)
        last = np.where(valid.any(axis=1), valid.shape[1] - 1 - valid[:, ::-1].argmax(axis=1), 0)
        self.prev_df[ids] = joint_force[np.arange(len(ids)), last]
        self.has_prev[ids] |= valid.any(axis=1)
        return sy


def _top_k(values: np.ndarray) -> np.ndarray:
    """The TOP_K largest of each row, in descending order."""
    part = -np.partition(-values, TOP_K - 1, axis=1)[:, :TOP_K]
    return -np.sort(-part, axis=1)
