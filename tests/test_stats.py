"""Bootstrap intervals of the chapter 3 metrics and reductions (ballbot_lab.report.stats): constant
samples, a policy equal to the free fall, a known shift, several training seeds, too few falls."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from ballbot_lab.humanoid.metrics import METRICS, five_metrics, reduction
from ballbot_lab.report.stats import mean_interval, metric_intervals, paired_intervals, seed_intervals


def _falls(n: int = 60, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Free-fall max ||F|| and max F_z of `n` falls that vary (newtons)."""
    rng = np.random.default_rng(seed)
    fz = rng.uniform(4000.0, 9000.0, n)
    return 1.1 * fz, fz


@pytest.fixture(autouse=True)
def no_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no BCa-style degenerate warnings, no division by zero
        yield


def test_a_constant_sample_gives_that_constant():
    free, policy = np.full(20, 8000.0), np.full(20, 6000.0)
    for result in (
        paired_intervals(free, free, policy, policy),
        seed_intervals(free, free, np.stack([policy] * 3), np.stack([policy] * 3)),
    ):
        for m in METRICS:
            assert (result[m].value.value, result[m].value.lo, result[m].value.hi) == (6000.0,) * 3
            assert (result[m].reduction.value, result[m].reduction.lo, result[m].reduction.hi) == (25.0,) * 3


def test_a_policy_equal_to_the_free_fall_reduces_nothing():
    norm, fz = _falls()
    result = paired_intervals(norm, fz, norm, fz)
    for m in METRICS:
        red, value = result[m].reduction, result[m].value
        assert red.value == 0.0 and red.lo <= 0.0 <= red.hi
        assert value.hi - value.lo > 0  # the falls vary, so the metric's interval has a width
        assert (red.n_falls, red.n_seeds) == (len(fz), 1)
    # the same forces on other falls: no reduction on average, but the pairing is lost: width > 0
    order = np.random.default_rng(1).permutation(len(fz))
    shuffled = paired_intervals(norm, fz, norm[order], fz[order])["mean_max_fz"].reduction
    assert shuffled.value == pytest.approx(0.0, abs=1e-9) and shuffled.lo < 0.0 < shuffled.hi


def test_a_known_shift_lies_inside_the_interval():
    norm, fz = _falls(100)
    rng = np.random.default_rng(2)
    policy = 0.7 * fz + rng.normal(0.0, 300.0, len(fz))  # 30 % less on average, with noise
    result = paired_intervals(norm, fz, 1.1 * policy, policy)
    red = result["mean_max_fz"].reduction
    assert red.lo < 30.0 < red.hi and red.hi - red.lo < 5.0
    assert red.value == pytest.approx(reduction(fz.mean(), policy.mean()))
    expected = five_metrics(1.1 * policy, policy)
    for m in METRICS:
        v = result[m].value
        assert v.value == pytest.approx(expected[m]) and v.lo <= v.hi


def test_two_seeds_report_their_mean_and_an_interval_covering_both():
    norm, fz = _falls(40)
    policies = np.stack([0.5 * fz, 0.8 * fz])  # 50 % and 20 % less: seeds disagree
    result = seed_intervals(norm, fz, 1.1 * policies, policies)
    red = result["mean_max_fz"].reduction
    assert red.value == pytest.approx(35.0)
    assert red.lo <= 20.0 and red.hi >= 50.0  # resampling the seeds reaches either one alone
    assert (red.n_falls, red.n_seeds) == (40, 2)
    value = result["mean_max_fz"].value
    assert value.value == pytest.approx(0.65 * fz.mean()) and value.lo < value.value < value.hi


def test_metric_intervals_takes_one_or_several_seeds():
    norm, fz = _falls(30)
    one = metric_intervals(norm, fz, (0.7 * norm)[None], (0.7 * fz)[None])
    assert one == paired_intervals(norm, fz, 0.7 * norm, 0.7 * fz)
    several = metric_intervals(norm, fz, np.stack([0.7 * norm] * 2), np.stack([0.7 * fz] * 2))
    assert several["p95_max_fz"].reduction.value == pytest.approx(30.0)
    assert several["p95_max_fz"].reduction.n_seeds == 2
    assert metric_intervals(norm, fz, (0.7 * norm)[None], (0.7 * fz)[None], seed=5) != one  # other draws


def test_the_same_input_gives_the_same_interval():
    norm, fz = _falls(30)
    policies = np.stack([0.6 * fz, 0.7 * fz, 0.9 * fz])
    assert seed_intervals(norm, fz, policies, policies) == seed_intervals(norm, fz, policies, policies)


def test_one_fall_or_a_zero_free_fall_gives_no_interval():
    single = paired_intervals([8000.0], [7000.0], [4000.0], [3500.0])["mean_max_fz"]
    assert single.reduction.value == 50.0 and np.isnan(single.reduction.lo) and np.isnan(single.reduction.hi)
    zero = np.zeros(10)
    policy = np.linspace(100.0, 200.0, 10)
    for result in (
        paired_intervals(zero, zero, policy, policy),
        seed_intervals(zero, zero, np.stack([policy] * 2), np.stack([policy] * 2)),
    ):
        red = result["mean_max_fz"].reduction
        assert np.isnan(red.value) and np.isnan(red.lo) and np.isnan(red.hi)
        assert result["mean_max_fz"].value.value == pytest.approx(150.0)


def test_mean_interval_over_seeds_and_items():
    constant = mean_interval(np.full((3, 20), 0.25))
    assert (constant.value, constant.lo, constant.hi, constant.n_falls, constant.n_seeds) == (0.25, 0.25, 0.25, 20, 3)
    assert np.isnan(mean_interval([0.5]).lo) and mean_interval([0.5]).value == 0.5
    rng = np.random.default_rng(1)
    items = rng.normal(0.1, 0.2, size=200)
    one = mean_interval(items)  # one seed: the percentile bootstrap of a mean, about +-1.96 standard errors
    half = 1.96 * items.std() / np.sqrt(len(items))
    assert one.value == pytest.approx(items.mean()) and one.lo < one.value < one.hi
    assert (one.hi - one.lo) / 2 == pytest.approx(half, rel=0.15)
    shifted = mean_interval(np.stack([items, items + 0.2]))  # two seeds apart: the seeds' spread widens it
    assert shifted.value == pytest.approx(items.mean() + 0.1) and shifted.hi - shifted.lo > 2 * (one.hi - one.lo)
