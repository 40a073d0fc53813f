"""The C pass of the damage accounting (`humanoid/_fold.c`) against its definition, and the one
accounting on numpy against the same code on torch (what the warp engine's device runs).

`damage.body_sums` is the whole-array code the C pass replaced (one pass per reduction over the
(n, K, nbody, 3) records; the torch path runs it): on random chunks with invalid steps, bodies off
the mask and non-contiguous views of a simulator record, the sums agree to rounding (added in
another order) and the maxima and their bodies exactly. The rest of the accounting, on the pass's
results, is tested by hand here and in test_rewards.py.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from array_api_compat import torch as torch_xp

from ballbot_lab.core.arrays import host, numpy_xp
from ballbot_lab.humanoid import _fold  # type: ignore[attr-defined]
from ballbot_lab.humanoid.damage import _STATS, DamageAccumulator, body_sums

NBODY, NJOINT, GRAVITY = 7, 4, np.array([0.0, 0.0, -9.81])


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


def test_c_pass_equals_the_numpy_reductions_on_strided_records():
    rng = np.random.default_rng(3)
    mask = np.array([True, True, False, True, True, True, False])
    mass2 = np.where(mask, rng.uniform(0.5, 5.0, NBODY) ** 2, 0.0)
    for n, k in ((8, 5), (3, 32), (1, 1)):
        force, acc, _, valid = _chunk(rng, n, k)
        assert not force.flags.c_contiguous or n * k == 1  # views of the record, as the simulator's
        got = [np.empty((n, k)) for _ in range(3)] + [
            np.empty((n, k), np.int64),
            np.empty((n, k)),
            np.empty((n, NBODY)),
        ]
        _fold.body_sums(force, acc, GRAVITY, mask, mass2, valid, *got)
        want = body_sums(numpy_xp, force, acc, GRAVITY, mask, mass2, valid)
        names = ("norm2", "sc", "fz", "body", "sm")
        for name, g, w in zip(names, got[:5], want[:5], strict=True):
            exact = name in ("fz", "body")  # a maximum of read values and its body: the same chosen
            np.testing.assert_allclose(g, w, rtol=0.0 if exact else 1e-13, atol=0.0, err_msg=name)
        # invalid steps give 0 in the numpy accounting, no step in the C pass (-inf); the accumulator
        # takes the maximum with its running maxima, which start at 0 (`DamageAccumulator.update`)
        np.testing.assert_array_equal(np.maximum(got[5], 0.0), np.maximum(want[5], 0.0))
        assert (~valid).any() or n == 1


def test_the_accumulator_on_torch_keeps_the_statistics_of_the_numpy_accumulator():
    """The same chunks folded by the C pass on numpy and by `body_sums` and the array-API code on
    torch (float64 here, so that only the order of additions differs): equal to rounding, and the
    bodies, steps and impact steps exactly."""
    rng = np.random.default_rng(5)
    mask = np.array([True, True, False, True, True, True, False])
    mass = rng.uniform(0.5, 5.0, NBODY)
    n, k = 6, 8
    accs = [
        DamageAccumulator(n, mask, mass, 0.0025, trace_steps=3 * k),
        DamageAccumulator(n, mask, mass, 0.0025, trace_steps=3 * k, xp=torch_xp, device="cpu", dtype=torch.float64),
    ]
    ids, sub = np.arange(n), np.array([0, 2, 3, 5])
    steps = np.zeros(n, np.int64)
    for chunk_ids in (ids, sub, ids):
        force, acc, joint, valid = _chunk(rng, len(chunk_ids), k)
        sums = []
        for a in accs:
            args = (chunk_ids, steps[chunk_ids], force, joint, acc, valid)
            if a.xp is torch_xp:
                args = tuple(torch.as_tensor(np.ascontiguousarray(x)) for x in args)
            sums.append(a.update(*args, gravity=GRAVITY))
        for name in sums[0]:
            np.testing.assert_allclose(host(sums[1][name]), sums[0][name], rtol=1e-12, atol=1e-9, err_msg=name)
        steps[chunk_ids] += valid.sum(axis=1)
    want, got = accs[0], accs[1].on_host()
    assert isinstance(accs[1].max_fz, torch.Tensor) and isinstance(got.max_fz, np.ndarray)
    for name in (*_STATS, "impact_step", "trace"):
        exact = name in ("max_fz", "max_fz_body", "max_fz_step", "body_max_fz", "impact_step", "trace")
        np.testing.assert_allclose(getattr(got, name), getattr(want, name), rtol=0 if exact else 1e-12, err_msg=name)
    assert want.max_fz.max() > 0 and (want.impact_step >= 0).any()
    accs[1].reset(torch.as_tensor([1, 4]))
    assert (accs[1].on_host().max_fz[[1, 4]] == 0).all() and (accs[1].on_host().impact_step[[1, 4]] == -1).all()


def test_the_accumulator_over_chunks_keeps_the_peak_its_body_and_step():
    mask = np.array([True, True, False])
    a = DamageAccumulator(2, mask, np.ones(3), dt=0.01)
    force = np.zeros((2, 4, 3, 3))
    force[0, 2, 1, 2] = -500.0  # robot 0: 500 N up on body 1 at step 2 of the first chunk
    force[1, 1, 2, 2] = -900.0  # robot 1: only the unmasked body
    a.update(
        np.array([0, 1]), np.array([0, 0]), force, np.zeros((2, 4, 2)), np.zeros((2, 4, 3, 3)), np.ones((2, 4), bool)
    )
    force[:] = 0.0
    force[0, 0, 0, 2] = -300.0
    a.update(
        np.array([0, 1]), np.array([4, 4]), force, np.zeros((2, 4, 2)), np.zeros((2, 4, 3, 3)), np.ones((2, 4), bool)
    )
    assert a.max_fz.tolist() == [500.0, 0.0] and a.max_fz_body[0] == 1 and a.max_fz_step[0] == 2
    assert a.body_max_fz.tolist() == [[300.0, 500.0, 0.0], [0.0, 0.0, 900.0]]
    assert a.impact_step.tolist() == [2, -1] and a.max_norm[0] == 500.0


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
