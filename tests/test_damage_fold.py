"""The C pass of the damage accounting (`humanoid/_fold.c`) against its definition in numpy.

`reference_body_sums` is the whole-array numpy code the C pass replaced (one pass per reduction
over the (n, K, nbody, 3) records): on random chunks with invalid steps, bodies off the mask and
non-contiguous views of a simulator record, the sums agree to rounding (added in another order)
and the maxima and their bodies exactly. The rest of the accounting, on the pass's results, is
tested by hand here and in test_rewards.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from ballbot_lab.humanoid import _fold  # type: ignore[attr-defined]
from ballbot_lab.humanoid.damage import DamageAccumulator

NBODY, NJOINT, GRAVITY = 7, 4, np.array([0.0, 0.0, -9.81])


def reference_body_sums(force, acc, gravity, mask, mass2, valid) -> tuple[np.ndarray, ...]:
    """The reductions over bodies as the numpy accounting computed them before the C pass, one
    whole-array pass each, on the records with invalid steps zeroed: (norm2, sc, fz, body, sm,
    body_max), `body_max` the maximum over steps of every body's F_z (invalid steps give 0)."""
    force = np.where(valid[:, :, None, None], force, 0.0)
    acc = np.where(valid[:, :, None, None], acc + gravity, 0.0)
    fz = -force[..., 2]
    norm2 = np.einsum("nkbj,nkbj->nkb", force, force)
    norm2[..., ~mask] = 0.0
    masked_fz = fz.copy()
    masked_fz[..., ~mask] = -np.inf
    body = masked_fz.argmax(axis=2)
    step_fz = np.take_along_axis(masked_fz, body[..., None], axis=2)[..., 0]
    sm = np.einsum("nkbj,nkbj,b->nk", acc, acc, mass2)
    return norm2.max(axis=2), norm2.sum(axis=2), step_fz, body, sm, fz.max(axis=1)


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
        want = reference_body_sums(force, acc, GRAVITY, mask, mass2, valid)
        names = ("norm2", "sc", "fz", "body", "sm")
        for name, g, w in zip(names, got[:5], want[:5], strict=True):
            exact = name in ("fz", "body")  # a maximum of read values and its body: the same chosen
            np.testing.assert_allclose(g, w, rtol=0.0 if exact else 1e-13, atol=0.0, err_msg=name)
        # invalid steps give 0 in the numpy accounting, no step in the C pass (-inf); the accumulator
        # takes the maximum with its running maxima, which start at 0 (`DamageAccumulator.update`)
        np.testing.assert_array_equal(np.maximum(got[5], 0.0), np.maximum(want[5], 0.0))
        assert (~valid).any() or n == 1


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
