"""The C pass of the damage accounting (`humanoid/_fold.c`) against its definition, and the one
accounting on numpy against the same code on torch (what the warp engine's device runs).

`damage.body_sums` is the whole-array code the C pass replaced (one pass per reduction over the
(n, K, nbody, 3) records; the torch path runs it): on random chunks with invalid steps, bodies off
the mask and non-contiguous views of a simulator record, the sums agree to rounding (added in
another order) and the maxima and their bodies exactly. The rest of the accounting, on the pass's
results, is tested by hand here and in test_rewards.py.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch
from array_api_compat import torch as torch_xp

from ballbot_lab.core.arrays import host, numpy_xp
from ballbot_lab.humanoid import _fold  # type: ignore[attr-defined]
from ballbot_lab.humanoid.damage import _STATS, DamageAccumulator, body_sums
from ballbot_lab.humanoid.engine import Chunk, fold_chunk, run_length
from ballbot_lab.humanoid.spec import GroundRule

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


def _fold_by_definition(fm, acc, ids, step0, rec, settled, settle_needed, ground, max_steps):
    """`engine.fold_chunk` as first written: every record's finiteness in a numpy pass of its own,
    the finite prefix cut before the ground rule is applied to it."""
    n, k = rec["sensordata"].shape[:2]
    sens = rec["sensordata"]
    joint_force = rec["actuator_force"][:, :, fm.arm_actuator_ids]
    finite = np.isfinite(sens).all(axis=2) & np.isfinite(joint_force).all(axis=2)
    cols = np.arange(k)[None, :]
    valid = np.logical_and.accumulate(finite, axis=1) & (step0[:, None] + cols < max_steps)
    speed2 = np.sum(sens[:, :, fm.trunk_vel_slice] ** 2, axis=2)
    still = (sens[:, :, fm.trunk_pos_slice.start + 2] < ground.trunk_height_m) & (speed2 < ground.max_speed_mps**2)
    run = run_length(still, settled[ids])
    settled[ids] = run[:, -1]
    reached = (run >= settle_needed) & valid
    landed = reached.any(axis=1)
    valid &= ~landed[:, None] | (cols <= reached.argmax(axis=1)[:, None])
    force = sens[:, :, fm.force_slice].reshape(n, k, fm.nbody, 3)
    sensed_acc = sens[:, :, fm.acc_slice].reshape(n, k, fm.nbody, 3)
    sums = acc.update(ids, step0, force, joint_force, sensed_acc, valid, gravity=fm.gravity)
    return valid, landed, finite.all(axis=1), sums


def test_the_fold_checks_finiteness_in_its_pass_as_the_numpy_definition_did():
    """NaN and infinity before, at and after a landing, in a force, in a column the sums never read
    and in a joint torque, steps past `max_steps`, runs of 'lying still' carried in: the C pass's
    own finiteness check (numpy, split over threads, and torch's whole-array code) gives the steps,
    landings, flags, sums and statistics of the separate numpy pass."""
    n, k, need = 16, 12, 3
    nb = NBODY
    fm = SimpleNamespace(
        nbody=nb,
        force_slice=slice(1, 1 + 3 * nb),
        acc_slice=slice(1 + 3 * nb, 1 + 6 * nb),
        trunk_pos_slice=slice(1 + 6 * nb, 4 + 6 * nb),
        trunk_vel_slice=slice(4 + 6 * nb, 7 + 6 * nb),
        arm_actuator_ids=np.array([0, 2, 3, 5]),
        gravity=GRAVITY,
    )
    ground = GroundRule(trunk_height_m=0.45, max_speed_mps=0.15)
    rng = np.random.default_rng(11)
    mask = np.array([True, True, False, True, True, True, False])
    mass = rng.uniform(0.5, 5.0, nb)
    sens = rng.normal(size=(n, k, 8 + 6 * nb)) * 300.0
    sens[:, :, fm.trunk_pos_slice.start + 2] = np.where(rng.random((n, k)) < 0.7, 0.2, 0.8)
    sens[:, :, fm.trunk_vel_slice] = rng.normal(size=(n, k, 3)) * 0.03
    torques = rng.normal(size=(n, k, 6)) * 50.0
    bad = {0: (3, 1), 1: (0, 1), 2: (k - 1, 1), 3: (5, 2 + 6 * nb), 4: (6, None), 5: (2, 1), 6: (9, 5)}
    for i, (t, col) in bad.items():
        if col is None:
            torques[i, t, 2] = np.inf  # an arm joint's torque
        else:
            sens[i, t, col] = np.nan if i % 2 else -np.inf
    sens[7, 0, fm.trunk_pos_slice.start + 2] = np.nan  # the ground rule's own input
    torques[8, 4, 1] = np.nan  # an actuator the accounting does not read
    rec = {"sensordata": sens, "actuator_force": torques}
    ids = np.arange(n)
    step0 = np.where(np.arange(n) % 5 == 4, 95, 0)
    carry = rng.integers(0, need, n)

    def accumulator(threads=1, xp=numpy_xp):
        return DamageAccumulator(n, mask, mass, 0.0025, xp=xp, device="cpu" if xp is torch_xp else None,
                                 dtype=torch.float64 if xp is torch_xp else None, threads=threads)  # fmt: skip

    want_acc = accumulator()
    want_settled = carry.copy()
    want = _fold_by_definition(fm, want_acc, ids, step0, rec, want_settled, need, ground, 100)
    valid, landed, finite, sums = want
    assert landed.any() and (~landed).any() and (~finite).sum() == len(bad) + 1
    assert valid[~finite].any() and (~valid[finite]).any()  # a finite prefix counts; landings cut
    for threads in (1, 3):
        got_acc, got_settled = accumulator(threads), carry.copy()
        with pytest.MonkeyPatch.context() as mp:  # split even these 16 simulations over the threads
            mp.setattr("ballbot_lab.humanoid.damage._ROWS_PER_THREAD", 4)
            got = fold_chunk(fm, got_acc, ids, step0, rec, got_settled, need, ground, 100)
        _same_fold(got, want, got_acc, want_acc)
        np.testing.assert_array_equal(got_settled, want_settled)
    t = lambda x: torch.as_tensor(np.ascontiguousarray(x))  # noqa: E731
    torch_acc, torch_settled = accumulator(xp=torch_xp), t(carry)
    got = fold_chunk(fm, torch_acc, t(ids), t(step0), {f: t(a) for f, a in rec.items()}, torch_settled, need,
                     ground, 100)  # fmt: skip
    got = Chunk(*(host(x) for x in (got.valid, got.landed, got.finite)), {f: host(v) for f, v in got.sums.items()})
    _same_fold(got, want, torch_acc.on_host(), want_acc)
    np.testing.assert_array_equal(host(torch_settled), want_settled)


def _same_fold(got, want, got_acc, want_acc):
    valid, landed, finite, sums = want
    np.testing.assert_array_equal(got.valid, valid)
    np.testing.assert_array_equal(got.landed, landed)
    np.testing.assert_array_equal(got.finite, finite)
    assert set(got.sums) == {"sc", "sy", "sm"}
    for name in got.sums:
        np.testing.assert_allclose(got.sums[name], sums[name], rtol=1e-12, atol=0.0, err_msg=name)
    for name in (*_STATS, "impact_step"):
        np.testing.assert_allclose(getattr(got_acc, name), getattr(want_acc, name), rtol=1e-12, err_msg=name)
