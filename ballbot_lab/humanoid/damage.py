"""Per-episode damage statistics, updated chunk by chunk (no per-contact Python loop), written once
for numpy and torch (`core/arrays.py`): the reductions over bodies (`body_sums`) in one C pass
(`_fold.body_sums`) on numpy, as whole-array torch operations on the warp engine's device, the rest
in the array API on either.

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

import copy
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from ballbot_lab.core.arrays import host, is_numpy, numpy_xp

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

_STATS = (
    "max_norm",
    "max_fz",
    "max_fz_body",
    "max_fz_step",
    "body_max_fz",
    "max_sc",
    "max_sy",
    "max_sm",
    "top_sc",
    "top_sy",
)
"""The per-episode statistics, zero at an episode's start."""
_ROWS_PER_THREAD = 64
"""Fewer simulations than this per thread and the C pass runs in the calling thread alone."""


def body_sums(xp: Any, force: Any, acc: Any, gravity: Any, mask: Any, mass2: Any, valid: Any) -> tuple[Any, ...]:
    """The reductions over bodies of one chunk, the definition `_fold.body_sums` computes in one C
    pass: for records (n, K, nbody, 3) of minus the floor force `force` and the acceleration `acc`
    (plus `gravity`), invalid steps zeroed, per step the largest and the summed ||F||^2 over the
    masked bodies, the largest F_z and its (first) body, S_m = sum_b mass2_b ||a_b + g||^2, and per
    body the largest F_z over the steps, (n, nbody) (what a zeroed step gives where none is valid)."""
    v4 = valid[:, :, None, None]
    force = xp.where(v4, force, 0.0)
    acc = xp.where(v4, acc + gravity, 0.0)
    fz = -force[..., 2]
    norm2 = xp.where(mask, xp.sum(force * force, axis=3), 0.0)
    masked_fz = xp.where(mask, fz, -float("inf"))
    sm = xp.sum(xp.sum(acc * acc, axis=3) * mass2, axis=2)
    return (
        xp.max(norm2, axis=2),
        xp.sum(norm2, axis=2),
        xp.max(masked_fz, axis=2),
        xp.argmax(masked_fz, axis=2),
        sm,
        xp.max(fz, axis=1),
    )


class DamageAccumulator:
    """Running per-simulation maxima over an episode, fed with chunks of simulator steps; its arrays
    live in `xp` on `device` in `dtype` (by default numpy float64; torch float32 tensors on the
    device for the warp engine)."""

    def __init__(
        self,
        nsim: int,
        damage_mask: np.ndarray,
        body_mass: np.ndarray,
        dt: float,
        trace_steps: int | None = None,
        *,
        xp: Any = numpy_xp,
        device: Any = None,
        dtype: Any = None,
        threads: int = 1,
    ):
        self.nsim, self.nbody, self.dt = nsim, len(damage_mask), dt
        self.xp, self.device = xp, device
        self.threads = max(1, threads)
        """Threads the C pass may split a chunk's simulations over (numpy only): where it runs while
        the simulator's threads wait (the training task's step), not beside them (the free falls'
        pipeline)."""
        self._pool: ThreadPoolExecutor | None = None
        mask = np.ascontiguousarray(damage_mask, bool)
        if not mask.any():
            raise ValueError("damage_mask counts no body")
        mass2 = np.ascontiguousarray(np.where(mask, np.asarray(body_mass, float) ** 2, 0.0))
        real = dtype if dtype is not None else xp.float64 if is_numpy(xp) else xp.float32
        if is_numpy(xp):
            self.mask, self.mass2 = mask, mass2
        else:
            self.mask = xp.asarray(mask, device=device)
            self.mass2 = xp.asarray(mass2, dtype=real, device=device)
        n, nb = nsim, self.nbody
        zeros = lambda *shape, dtype=real: xp.zeros(shape, dtype=dtype, device=device)  # noqa: E731
        self.max_norm, self.max_fz, self.max_sc, self.max_sy, self.max_sm = (zeros(n) for _ in range(5))
        self.max_fz_body, self.max_fz_step = zeros(n, dtype=xp.int64), zeros(n, dtype=xp.int64)
        self.body_max_fz = zeros(n, nb)
        self.top_sc, self.top_sy = zeros(n, TOP_K), zeros(n, TOP_K)
        self.impact_step = xp.full((n,), -1, dtype=xp.int64, device=device)
        self.prev_df = zeros(n, 0)
        self.has_prev = zeros(n, dtype=xp.bool)
        self.trace = zeros(nsim, trace_steps, nb) if trace_steps else None

    def reset(self, ids: Any) -> None:
        """Start new episodes in simulations `ids`."""
        for name in _STATS:
            getattr(self, name)[ids] = 0
        self.impact_step[ids] = -1
        self.has_prev[ids] = False
        if self.trace is not None:
            self.trace[ids] = 0.0

    def on_host(self) -> DamageAccumulator:
        """The statistics as numpy arrays: this accumulator itself on numpy, else a copy of it."""
        if is_numpy(self.xp):
            return self
        out = copy.copy(self)
        out.xp, out.device = numpy_xp, None
        for name in (*_STATS, "impact_step", "prev_df", "has_prev", "mask", "mass2", "trace"):
            value = getattr(self, name)
            setattr(out, name, None if value is None else host(value).copy())
        return out

    def trace_of(self, sim: int, steps: int) -> np.ndarray:
        """A copy of simulation `sim`'s floor F_z per body over its first `steps` physics steps,
        (steps, nbody); only for an accumulator made with `trace_steps`."""
        if self.trace is None:
            raise ValueError("this DamageAccumulator records no trace: make it with trace_steps")
        return host(self.trace[sim, :steps]).copy()

    def update(
        self,
        ids: Any,
        step0: Any,
        sensed_force: Any,
        joint_force: Any,
        acc: Any,
        valid: Any,
        gravity: np.ndarray | None = None,
        records: Any = None,
    ) -> dict[str, Any]:
        """Fold in one chunk: for simulations `ids` (n,), records of K steps starting at `step0` (n,).

        sensed_force, acc: (n, K, nbody, 3) minus the world-frame floor force on each body (as the
        contact sensor reports it) and the acceleration of its centre of mass, `gravity` (3,) added
        to it (an accelerometer's reading plus gravity, without a copy: arrays may be strided views
        of the simulator's records); joint_force: (n, K, njoint); valid: (n, K) which records belong
        to the episode. records: the whole (n, K, columns) record the forces and accelerations are
        views of; given, a step counts only if it is valid and it and every earlier step of the
        chunk are finite in `records` and `joint_force` (checked in the pass that reads them anyway,
        on numpy). Returns the per-step sums S_c, S_y, S_m, each (n, K), for rewards that need them,
        the steps that counted ("valid", (n, K)) and, with `records`, which steps were finite
        ("finite", (n, K)).
        """
        xp = self.xp
        n, k = valid.shape
        g = np.zeros(3) if gravity is None else np.asarray(gravity, float)
        finite = None
        if is_numpy(xp):
            step_norm2, sc, step_fz, sm = (np.empty((n, k)) for _ in range(4))
            step_body = np.empty((n, k), np.int64)
            body_fz = np.empty((n, self.nbody))
            valid = np.asarray(valid, bool)
            outs = [step_norm2, sc, step_fz, step_body, sm, body_fz]
            checked: tuple[Any, ...] = ()
            if records is not None:
                finite = np.empty((n, k), bool)
                checked = (records, joint_force, finite)
            self._c_pass((sensed_force, acc, valid, *outs, *checked), (g, self.mask, self.mass2))
            if finite is not None:
                valid = valid & np.logical_and.accumulate(finite, axis=1)
        else:
            if records is not None:
                finite = xp.isfinite(xp.sum(records, axis=2) + xp.sum(joint_force, axis=2))
                valid = valid & xp.astype(xp.cumulative_prod(xp.astype(finite, xp.int8), axis=1), xp.bool)
            gravity_t = xp.asarray(g, dtype=sensed_force.dtype, device=self.device)
            step_norm2, sc, step_fz, step_body, sm, body_fz = body_sums(
                xp, sensed_force, acc, gravity_t, self.mask, self.mass2, valid
            )
        self.max_norm[ids] = xp.maximum(self.max_norm[ids], xp.sqrt(xp.max(step_norm2, axis=1)))

        best = xp.argmax(step_fz, axis=1)
        rows = xp.arange(n, device=self.device)
        best_fz = step_fz[rows, best]
        better = best_fz > self.max_fz[ids]
        upd = ids[better]
        self.max_fz[upd] = best_fz[better]
        self.max_fz_step[upd] = step0[better] + best[better]
        self.max_fz_body[upd] = step_body[rows, best][better]
        self.body_max_fz[ids] = xp.maximum(self.body_max_fz[ids], body_fz)

        touching = step_norm2 > IMPACT_FORCE_N**2  # zero on invalid steps
        first = xp.argmax(xp.astype(touching, xp.int8), axis=1)
        impact = self.impact_step[ids]
        self.impact_step[ids] = xp.where(xp.any(touching, axis=1) & (impact < 0), step0 + first, impact)

        sy = self._yank(ids, joint_force, valid)
        self.max_sc[ids] = xp.maximum(self.max_sc[ids], xp.max(sc, axis=1))
        self.max_sy[ids] = xp.maximum(self.max_sy[ids], xp.max(sy, axis=1))
        self.max_sm[ids] = xp.maximum(self.max_sm[ids], xp.max(sm, axis=1))
        self.top_sc[ids] = _top_k(xp, xp.concat([self.top_sc[ids], sc], axis=1))
        self.top_sy[ids] = _top_k(xp, xp.concat([self.top_sy[ids], sy], axis=1))

        if self.trace is not None:
            cols = step0[:, None] + xp.arange(k, device=self.device)[None, :]
            keep = valid & (cols < self.trace.shape[1])
            sims = xp.broadcast_to(ids[:, None], cols.shape)
            self.trace[sims[keep], cols[keep]] = -sensed_force[..., 2][keep]
        out = {"sc": sc, "sy": sy, "sm": sm, "valid": valid}
        return out if finite is None else {**out, "finite": finite}

    def _c_pass(self, rows: tuple[Any, ...], shared: tuple[Any, ...]) -> None:
        """`_fold.body_sums` over the per-simulation arrays `rows` (force, acc, valid, the outputs,
        [records, joint, finite]) with the `shared` gravity, mask and mass2: in one call, or split by
        simulations over `threads` threads (the pass lets go of the GIL; each block writes its own
        rows of the outputs)."""
        force, acc, valid, *rest = rows
        n = valid.shape[0]
        blocks = min(self.threads, n // _ROWS_PER_THREAD)
        if blocks <= 1:
            _fold.body_sums(force, acc, *shared, valid, *rest)
            return
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="damage")
        edges = np.linspace(0, n, blocks + 1).astype(int)
        parts = [slice(a, b) for a, b in zip(edges[:-1], edges[1:])]
        blocks_args = [(force[p], acc[p], *shared, valid[p], *(x[p] for x in rest)) for p in parts]
        futures = [self._pool.submit(_fold.body_sums, *args) for args in blocks_args]
        for future in futures:
            future.result()

    def _yank(self, ids: Any, joint_force: Any, valid: Any) -> Any:
        xp = self.xp
        n, k, nj = joint_force.shape
        if self.prev_df.shape[1] != nj:
            self.prev_df = xp.zeros((self.nsim, nj), dtype=self.max_sc.dtype, device=self.device)
        prev = xp.where(self.has_prev[ids, None], self.prev_df[ids], joint_force[:, 0])
        series = xp.concat([prev[:, None], joint_force], axis=1)
        sy = xp.sum((series[:, 1:] - series[:, :-1]) ** 2, axis=2)
        sy = xp.where(valid, sy, 0.0)
        stepped = xp.any(valid, axis=1)
        last_valid = k - 1 - xp.argmax(xp.astype(xp.flip(valid, axis=1), xp.int8), axis=1)
        last = xp.where(stepped, last_valid, 0)
        self.prev_df[ids] = joint_force[xp.arange(n, device=self.device), last]
        self.has_prev[ids] = self.has_prev[ids] | stepped
        return sy


def _top_k(xp: Any, values: Any) -> Any:
    """The TOP_K largest of each row, in descending order."""
    return xp.sort(values, axis=1, descending=True)[:, :TOP_K]
