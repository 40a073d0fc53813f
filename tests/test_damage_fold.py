"""The C pass of the damage accounting (`humanoid/_fold.c`) against its definition in numpy.

`reference_update` is the whole-array numpy accounting the C pass replaced (one pass per
reduction over the (n, K, nbody, 3) records): on random chunks with invalid steps, bodies off the
mask, non-contiguous views of a simulator record and several chunks in a row, every statistic
of `DamageAccumulator` and every per-step sum agree to rounding (the sums are added in another
order), and the maxima, argmax bodies and steps exactly.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from ballbot_lab.humanoid import _fold  # type: ignore[attr-defined]
from ballbot_lab.humanoid.damage import IMPACT_FORCE_N, DamageAccumulator, _top_k

NBODY, NJOINT, GRAVITY = 7, 4, np.array([0.0, 0.0, -9.81])
STATE = (
    *("max_norm", "max_fz", "max_fz_body", "max_fz_step", "body_max_fz", "max_sc", "max_sy", "max_sm"),
    *("top_sc", "top_sy", "impact_step", "prev_df", "has_prev"),
)


def reference_update(a: DamageAccumulator, ids, step0, sensed_force, joint_force, acc, valid) -> dict:
    """The numpy accounting as it stood before the C pass; `acc` includes gravity."""
    n, k = valid.shape
    sensed_force = np.where(valid[:, :, None, None], sensed_force, 0.0)
    acc = np.where(valid[:, :, None, None], acc, 0.0)
    fz = -sensed_force[..., 2]
    dmg_norm2 = np.einsum("nkbj,nkbj->nkb", sensed_force, sensed_force)
    dmg_norm2[..., ~a.mask] = 0.0
    step_norm2 = dmg_norm2.max(axis=2)
    a.max_norm[ids] = np.maximum(a.max_norm[ids], np.sqrt(step_norm2.max(axis=1)))
    dmg_fz = fz.copy()
    dmg_fz[..., ~a.mask] = -np.inf
    step_body = dmg_fz.argmax(axis=2)
    step_fz = np.take_along_axis(dmg_fz, step_body[..., None], axis=2)[..., 0]
    best = step_fz.argmax(axis=1)
    rows = np.arange(n)
    best_fz = step_fz[rows, best]
    better = best_fz > a.max_fz[ids]
    upd = ids[better]
    a.max_fz[upd] = best_fz[better]
    a.max_fz_step[upd] = step0[better] + best[better]
    a.max_fz_body[upd] = step_body[rows, best][better]
    a.body_max_fz[ids] = np.maximum(a.body_max_fz[ids], fz.max(axis=1))
    touching = (step_norm2 > IMPACT_FORCE_N**2) & valid
    new_impact = touching.any(axis=1) & (a.impact_step[ids] < 0)
    a.impact_step[ids[new_impact]] = step0[new_impact] + touching[new_impact].argmax(axis=1)
    sc = dmg_norm2.sum(axis=2)
    sm = np.einsum("nkbj,nkbj,b->nk", acc, acc, a.mass2)
    sy = a._yank(ids, joint_force, valid)
    a.max_sc[ids] = np.maximum(a.max_sc[ids], sc.max(axis=1))
    a.max_sy[ids] = np.maximum(a.max_sy[ids], sy.max(axis=1))
    a.max_sm[ids] = np.maximum(a.max_sm[ids], sm.max(axis=1))
    a.top_sc[ids] = _top_k(np.concatenate([a.top_sc[ids], sc], axis=1))
    a.top_sy[ids] = _top_k(np.concatenate([a.top_sy[ids], sy], axis=1))
    return {"sc": sc, "sy": sy, "sm": sm}


def _chunk(rng: np.random.Generator, n: int, k: int):
    """A simulator-like record (n, K, columns) whose force and acceleration are strided views, with
    bodies out of contact (zero force) and steps cut off at a random length per simulation."""
    record = rng.normal(size=(n, k, 2 + 6 * NBODY)) * 300.0
    force = record[:, :, 1 : 1 + 3 * NBODY].reshape(n, k, NBODY, 3)
    force[rng.random((n, k, NBODY)) < 0.5] = 0.0
    acc = record[:, :, 1 + 3 * NBODY : 1 + 6 * NBODY].reshape(n, k, NBODY, 3)
    joint = rng.normal(size=(n, k, NJOINT)) * 50.0
    valid = np.arange(k)[None, :] < rng.integers(0, k + 1, size=n)[:, None]
    return force, acc, joint, valid


@pytest.mark.parametrize("trace", [None, 40])
def test_c_pass_equals_the_numpy_accounting_over_several_chunks(trace):
    rng = np.random.default_rng(3)
    mask = np.array([True, True, False, True, True, True, False])
    mass = rng.uniform(0.5, 5.0, NBODY)
    fast = DamageAccumulator(12, mask, mass, dt=0.0025, trace_steps=trace)
    slow = copy.deepcopy(fast)
    step = np.zeros(12, int)
    for chunk in range(6):
        ids = np.sort(rng.choice(12, size=8, replace=False))
        force, acc, joint, valid = _chunk(rng, len(ids), 5)
        if chunk == 4:
            fast.reset(ids[:3]), slow.reset(ids[:3])
        got = fast.update(ids, step[ids], force, joint, acc, valid, gravity=GRAVITY)
        want = reference_update(slow, ids, step[ids], force, joint, acc + GRAVITY, valid)
        step[ids] += valid.sum(axis=1)
        for name in ("sc", "sy", "sm"):
            np.testing.assert_allclose(got[name], want[name], rtol=1e-13, atol=0.0, err_msg=name)
    for name in STATE:
        exact = name in ("max_fz", "max_fz_body", "max_fz_step", "body_max_fz", "impact_step", "has_prev")
        np.testing.assert_allclose(getattr(fast, name), getattr(slow, name), rtol=0.0 if exact else 1e-13, err_msg=name)
    assert (fast.impact_step >= 0).any() and (fast.max_fz_step > 0).any()
    if trace:
        assert np.abs(fast.trace).sum() > 0


def test_an_invalid_step_reads_as_a_zero_record():
    mask = np.array([False, True, True])
    force = np.full((1, 2, 3, 3), np.nan)  # what a blown-up step leaves, never read
    force[0, 0] = [[0.0, 0.0, -50.0], [3.0, 4.0, -12.0], [0.0, 0.0, 5.0]]
    acc = np.ones((1, 2, 3, 3))
    outs = [np.empty((1, 2)) for _ in range(3)] + [np.empty((1, 2), np.int64), np.empty((1, 2)), np.empty((1, 3))]
    _fold.body_sums(force, acc, GRAVITY, mask, np.array([0.0, 4.0, 9.0]), np.array([[True, False]]), *outs)
    norm2, sc, fz, body, sm, body_max = outs
    assert norm2.tolist() == [[13.0**2, 0.0]] and sc.tolist() == [[13.0**2 + 5.0**2, 0.0]]
    assert fz.tolist() == [[12.0, 0.0]] and body.tolist() == [[1, 1]]  # the first masked body where invalid
    assert sm[0, 0] == pytest.approx((4.0 + 9.0) * (1 + 1 + (1 - 9.81) ** 2)) and sm[0, 1] == 0.0
    assert body_max.tolist() == [[50.0, 12.0, -5.0]]  # every body, on the valid step only


def test_wrong_shapes_and_types_are_refused():
    outs = [np.empty((1, 2)) for _ in range(3)] + [np.empty((1, 2), np.int64), np.empty((1, 2)), np.empty((1, 3))]
    records = np.zeros((1, 2, 3, 3))
    args = (records, records, GRAVITY, np.ones(3, bool), np.ones(3), np.ones((1, 2), bool))
    with pytest.raises(ValueError, match="shapes"):
        _fold.body_sums(*args[:3], np.ones(4, bool), *args[4:], *outs)
    with pytest.raises(ValueError, match="valid must be a 2-d array of format '\\?'"):
        _fold.body_sums(*args[:5], np.ones((1, 2)), *outs)
    with pytest.raises(ValueError, match="mask"):
        DamageAccumulator(2, np.zeros(3, bool), np.ones(3), dt=0.01)
