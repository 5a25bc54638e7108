"""Exact values of every score and statistic in ``evaluation.metrics``, at their boundaries.

What this file proves, each value derived here and not read from the code under test:

* point scores, skill and coverage against hand arithmetic on non-zero targets, any input shape
  and integer dtypes (scored in float64, no integer overflow), with the z quantiles taken from
  the normal table (1.959964, 0.674490);
* the block length of the bootstrap is the Politis–White estimate (``arch``'s
  ``optimal_block_length``, called here), rounded up, at least 1 and at most n // 3, and
  n // 3 where the series is too short (< 11 samples) for the estimate;
* the MSE interval is the percentile interval of ``arch``'s moving-block bootstrap with those
  blocks, reproducible from its seed; with one block it is the point, with blocks of 1 it is the
  normal-theory interval mean ± z·sd/√n (central limit theorem);
* the Diebold–Mariano statistic for absolute loss and at horizon 3 by hand, its refusals at
  2h samples, and the degenerate (zero-variance) cases;
* the Model Confidence Set equals ``arch.bootstrap.MCS`` run here with the documented choices,
  and the trivial set of identical models;
* explained variance against hand-built orthogonal components and the covariance eigenvalues,
  and the knee at its edges.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from arch.bootstrap import MCS, MovingBlockBootstrap, optimal_block_length

from evaluation.metrics import (
    _block_length,
    coverage,
    diebold_mariano,
    explained_variance,
    knee,
    mae,
    model_confidence_set,
    mse,
    mse_interval,
    normalised,
    skill,
)

Z975 = 1.959964  # Φ⁻¹(0.975), from the normal table
Z75 = 0.674490  # Φ⁻¹(0.75)


def pw_length(x: np.ndarray) -> float:
    """Politis–White circular-bootstrap block length, straight from ``arch``."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return float(optimal_block_length(x)["circular"].iloc[0])


def ar1(rng: np.random.Generator, n: int, phi: float) -> np.ndarray:
    e = np.empty(n)
    e[0] = rng.normal() / math.sqrt(1 - phi**2)
    for t in range(1, n):
        e[t] = phi * e[t - 1] + rng.normal()
    return e


# -- point scores -------------------------------------------------------------------------------
def test_point_scores_on_non_zero_targets_of_mixed_shapes() -> None:
    y = np.array([[1.0], [2.0], [4.0]])  # a column, (3, 1)
    yhat = np.array([1.5, 1.0, 4.0])  # flat, (3,): errors 0.5, -1, 0
    assert mse(y, yhat) == pytest.approx(1.25 / 3)
    assert mae(y, yhat) == pytest.approx(1.5 / 3)
    assert mse(yhat, y) == pytest.approx(1.25 / 3)  # and the other way round
    assert mse(y.T, yhat.reshape(3, 1)) == pytest.approx(1.25 / 3)


def test_integer_inputs_are_scored_in_float64() -> None:
    y = np.array([100, -100], dtype=np.int8)
    yhat = np.array([-100, 100], dtype=np.int8)
    assert mse(y, yhat) == 40000.0  # 200², which int8 arithmetic would wrap
    assert mae(y, yhat) == 200.0
    e1 = np.array([100, -90, 80, -70, 60, 50], dtype=np.int8)
    e2 = np.array([10, 20, -30, 40, -50, 5], dtype=np.int8)
    d = e1.astype(float) ** 2 - e2.astype(float) ** 2
    r = diebold_mariano(e1, e2)
    assert r.mean_diff == pytest.approx(d.mean())
    assert r.statistic == pytest.approx(diebold_mariano(e1.astype(float), e2.astype(float)).statistic)


def test_skill_and_normalised_by_hand() -> None:
    assert skill(0.5, 2.0) == pytest.approx(0.75)
    assert skill(3.0, 2.0) == pytest.approx(-0.5)
    assert math.isnan(skill(1.0, -1.0))
    assert normalised(0.5, 2.0, 1) == pytest.approx(0.25)
    for bad in (0.0, -1.0):
        with pytest.raises(ValueError, match="positive"):
            normalised(1.0, bad, 2)


# -- coverage -----------------------------------------------------------------------------------
def test_coverage_by_hand_with_non_zero_predictions() -> None:
    y = np.array([1.0, 2.0, 3.0, 4.0])
    yhat = np.array([1.5, 2.7, 2.0, 6.0])  # |errors| 0.5, 0.7, 1.0, 2.0
    v = np.ones(4)
    assert coverage(y, yhat, v) == 0.75  # 2.0 > 1.959964
    assert coverage(y, yhat, v, level=0.5) == 0.25  # only 0.5 <= 0.674490
    assert coverage(y, yhat, 4.0 * v, level=0.5) == 0.75  # 2·0.674490 = 1.35
    assert coverage(y, yhat, v.reshape(4, 1)) == 0.75  # any shape of the targets' length


def test_coverage_boundary_and_zero_variance() -> None:
    # a perfect prediction with no variance is inside its (degenerate) interval
    assert coverage([1.0, -2.0], [1.0, -2.0], [0.0, 0.0]) == 1.0
    assert coverage([1.0, -2.0], [1.0, -1.5], [0.0, 0.0]) == 0.5


@pytest.mark.parametrize(
    "variance", [[1.0, np.nan, 1.0], [1.0, -0.1, 1.0], [1.0, 1.0], [1.0, np.inf, 1.0]]
)
def test_coverage_refuses_bad_variances(variance) -> None:
    with pytest.raises(ValueError, match="variance"):
        coverage([0.0, 1.0, 2.0], [0.0, 1.0, 2.0], variance)


# -- block length -------------------------------------------------------------------------------
def test_block_length_is_the_politis_white_estimate_rounded_up() -> None:
    e = ar1(np.random.default_rng(10), 500, 0.7) ** 2
    b = pw_length(e)
    assert 1 < b < 500 // 3
    assert _block_length(e) == math.ceil(b)
    trend = np.arange(30.0)  # estimate 7.6: 8, below the cap of 10
    assert _block_length(trend) == math.ceil(pw_length(trend)) == 8


def test_block_length_is_at_least_1_and_at_most_a_third() -> None:
    noise = np.random.default_rng(5).normal(size=300)
    assert pw_length(noise) < 1  # white noise: an estimate below one frame
    assert _block_length(noise) == 1
    trend = np.arange(11.0)  # estimate 3.2 -> 4, above 11 // 3
    assert pw_length(trend) > 3
    assert _block_length(trend) == 3
    assert _block_length(np.full(200, 0.3)) == 1  # constant: no dependence to keep


@pytest.mark.parametrize("n", range(3, 11))
def test_block_length_of_series_too_short_for_the_estimate(n: int) -> None:
    # n^(1/3) rounded up, at most n // 3 (at least 1): 1 for n < 6, 2 for 6..8, 3 for 9, 10
    want = min(math.ceil(n ** (1 / 3)), max(1, n // 3))
    assert want == {3: 1, 4: 1, 5: 1, 6: 2, 7: 2, 8: 2, 9: 3, 10: 3}[n]
    x = np.random.default_rng(n).normal(size=n)
    assert _block_length(x) == want


# -- MSE interval -------------------------------------------------------------------------------
def test_mse_interval_of_two_samples_is_the_point() -> None:
    lo, hi = mse_interval([1.0, 2.0], [2.0, 4.0])  # errors 1, 2: MSE 2.5
    assert lo == hi == 2.5


def test_mse_interval_of_three_samples_is_a_bootstrap() -> None:
    y = np.array([1.0, 2.0, 3.0])
    yhat = np.array([1.0, 3.0, 6.0])  # squared errors 0, 1, 9
    lo, hi = mse_interval(y, yhat, reps=200)
    assert 0.0 <= lo < hi <= 9.0


def test_mse_interval_equals_arch_moving_block_percentile_interval() -> None:
    rng = np.random.default_rng(11)
    y = rng.normal(1.0, 0.5, 400)
    yhat = y + ar1(rng, 400, 0.8)
    e2 = (yhat - y) ** 2
    block = math.ceil(pw_length(e2))
    assert 1 < block < 400 // 3
    bs = MovingBlockBootstrap(block, e2, seed=np.random.default_rng(7))
    want = bs.conf_int(np.mean, reps=150, method="percentile", size=0.9).ravel()
    got = mse_interval(y, yhat, level=0.9, reps=150, seed=7)
    np.testing.assert_allclose(got, want, rtol=1e-12)
    assert mse_interval(y, yhat, level=0.9, reps=150, seed=7) == got  # reproducible
    assert mse_interval(y, yhat, level=0.9, reps=150, seed=8) != got


def test_mse_interval_with_one_block_or_blocks_of_one() -> None:
    rng = np.random.default_rng(12)
    n = 4000
    e = rng.normal(size=n)
    m = float(np.mean(e**2))
    # one block of the whole series: every resample is the series itself
    lo, hi = mse_interval(np.zeros(n), e, block=n, reps=50)
    assert lo == pytest.approx(m) and hi == pytest.approx(m)
    # blocks of one on iid errors: the normal-theory interval of a mean
    half = Z975 * float(np.std(e**2)) / math.sqrt(n)
    lo, hi = mse_interval(np.zeros(n), e, block=1, reps=1000, seed=3)
    assert lo == pytest.approx(m - half, abs=0.15 * half)
    assert hi == pytest.approx(m + half, abs=0.15 * half)
    lo50, hi50 = mse_interval(np.zeros(n), e, block=1, reps=1000, seed=3, level=0.5)
    assert (hi50 - lo50) / (hi - lo) == pytest.approx(Z75 / Z975, rel=0.15)


# -- Diebold–Mariano ----------------------------------------------------------------------------
def dm_by_hand(e1, e2, h: int, p: int) -> float:
    n = len(e1)
    d = [abs(a) ** p - abs(b) ** p for a, b in zip(e1, e2)]
    dbar = sum(d) / n
    gam = [sum((d[t] - dbar) * (d[t - k] - dbar) for t in range(k, n)) / n for k in range(h)]
    lrv = gam[0] + 2 * sum(gam[1:])
    return dbar / math.sqrt(lrv / n) * math.sqrt((n + 1 - 2 * h + h * (h - 1) / n) / n)


E1 = [1.0, -2.0, 0.5, 1.5, -1.0, 0.2, 0.8, -0.3, 1.1, -0.7]
E2 = [0.5, -1.0, 0.5, 1.0, -1.5, 0.1, 0.2, -0.2, 0.4, -0.9]


def test_dm_default_is_the_one_step_squared_loss_test() -> None:
    r = diebold_mariano(E1, E2)
    assert r.statistic == pytest.approx(dm_by_hand(E1, E2, 1, 2))
    assert (r.n, r.horizon) == (10, 1)


@pytest.mark.parametrize(("h", "p"), [(1, 1), (3, 2), (3, 1), (4, 2)])
def test_dm_absolute_loss_and_longer_horizons_by_hand(h: int, p: int) -> None:
    r = diebold_mariano(E1, E2, horizon=h, power=p)
    assert r.statistic == pytest.approx(dm_by_hand(E1, E2, h, p))
    assert r.mean_diff == pytest.approx(np.mean(np.abs(E1) ** p - np.abs(E2) ** p))
    assert (r.n, r.horizon) == (10, h)
    from scipy import stats

    assert r.pvalue == pytest.approx(2 * stats.t.sf(abs(r.statistic), 9))


@pytest.mark.parametrize("h", [1, 2, 3])
def test_dm_needs_2h_plus_1_samples(h: int) -> None:
    n = 2 * h + 1
    rng = np.random.default_rng(h)
    a, b = rng.normal(size=(2, n))
    assert diebold_mariano(a, b, horizon=h).n == n
    with pytest.raises(ValueError, match="too few"):
        diebold_mariano(a[:-1], b[:-1], horizon=h)


def test_dm_refuses_horizon_0() -> None:
    with pytest.raises(ValueError, match="horizon"):
        diebold_mariano(E1, E2, horizon=0)


def test_dm_degenerate_pairs() -> None:
    two, one = np.full(6, 2.0), np.ones(6)
    worse = diebold_mariano(two, one, horizon=2)  # d = 4 - 1 = 3 at every sample, no variance
    assert worse.statistic == math.inf and worse.pvalue == 0.0
    assert (worse.mean_diff, worse.n, worse.horizon) == (3.0, 6, 2)
    better = diebold_mariano(one, two)
    assert better.statistic == -math.inf and better.pvalue == 0.0 and better.mean_diff == -3.0
    same = diebold_mariano(one, -one, horizon=2)  # equal losses
    assert (same.statistic, same.pvalue, same.mean_diff, same.n, same.horizon) == (0.0, 1.0, 0.0, 6, 2)


# -- Model Confidence Set -----------------------------------------------------------------------
def test_mcs_equals_arch_with_the_documented_choices() -> None:
    rng = np.random.default_rng(19)
    n = 300
    base = ar1(rng, n, 0.9) ** 2  # strongly dependent losses, weakly dependent differentials
    L = np.stack([base, base + 0.02 + 0.15 * ar1(rng, n, 0.3), base + 0.08 + 0.3 * rng.normal(size=n)], axis=1)
    names = ["a", "b", "c"]
    # the block length: Politis–White of the mean loss differential, rounded up, in [1, n // 3]
    block = min(max(1, math.ceil(pw_length(L.mean(axis=1) - L[:, 0]))), n // 3)
    assert block == 1  # that of the losses themselves (18) and arch's own default (17) differ
    ref = MCS(L, size=0.1, reps=150, block_size=block, method="R", bootstrap="stationary",
              seed=np.random.default_rng(4))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref.compute()
    want_p = {names[int(i)]: float(p) for i, p in ref.pvalues.iloc[:, 0].items()}
    want_in = {names[int(i)] for i in ref.included}
    r = model_confidence_set(L, names, size=0.1, reps=150, seed=4)
    assert r.pvalues == pytest.approx(want_p, rel=1e-12)
    assert set(r.included) == want_in and set(r.excluded) == set(names) - want_in
    assert r.size == 0.1
    assert want_in == {"a", "b"} and 0 < want_p["c"] < 0.1 < want_p["b"] < 1  # not a trivial case
    # a copy of a model shares its verdict; the others are unchanged
    r2 = model_confidence_set(np.column_stack([L, L[:, 1]]), [*names, "b2"], size=0.1, reps=150, seed=4)
    assert r2.pvalues == pytest.approx(want_p | {"b2": want_p["b"]}, rel=1e-12)


def test_mcs_of_identical_models_is_everything() -> None:
    x = np.random.default_rng(14).normal(size=(50, 1)) ** 2
    r = model_confidence_set(np.hstack([x, x]), ["a", "b"], size=0.2)
    assert r.included == ("a", "b") and r.excluded == ()
    assert r.pvalues == {"a": 1.0, "b": 1.0} and r.size == 0.2


@pytest.mark.parametrize("losses", [np.ones(10), np.ones((10, 3)), np.ones((2, 5, 2))])
def test_mcs_refuses_losses_of_the_wrong_shape(losses) -> None:
    with pytest.raises(ValueError, match="shape"):
        model_confidence_set(losses, ["a", "b"])


def test_mcs_refuses_non_finite_losses() -> None:
    L = np.ones((10, 2))
    L[3, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        model_confidence_set(L, ["a", "b"])


# -- explained variance and knee ----------------------------------------------------------------
def test_explained_variance_of_orthogonal_components_with_offsets() -> None:
    # centred columns (2, -2, 2, -2) and (1, 1, -1, -1) are orthogonal: variances 16 : 4
    x = np.array([[7.0, -2.0], [3.0, -2.0], [7.0, -4.0], [3.0, -4.0]])
    np.testing.assert_allclose(explained_variance(x), [0.8, 0.2])


def test_explained_variance_equals_the_covariance_eigenvalues() -> None:
    rng = np.random.default_rng(15)
    x = rng.normal(size=(200, 4)) @ rng.normal(size=(4, 4)) + [1.0, -2.0, 3.0, 0.5]
    eig = np.sort(np.linalg.eigvalsh(np.cov(x, rowvar=False)))[::-1]
    np.testing.assert_allclose(explained_variance(x), eig / eig.sum(), rtol=1e-10)


def test_explained_variance_edge_shapes() -> None:
    np.testing.assert_allclose(explained_variance([[0.0, 0.0], [1.0, 2.0]]), [1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(explained_variance([[1.0], [3.0], [2.0]]), [1.0])
    for bad in ([1.0, 2.0, 3.0], [[1.0, 2.0]], np.ones((3, 2, 2))):
        with pytest.raises(ValueError, match="shape"):
            explained_variance(bad)


def test_knee_edges() -> None:
    assert knee([0.7, 0.3]) == 1
    assert knee([0.9, 0.1, 0.0]) == 2  # a zero tail is the sharpest drop, not a division error
    assert knee([0.4, 0.35, 0.05, 0.04, 0.03]) == 2  # ratios 1.14, 7, 1.25, 1.33
    for bad in ([1.0], [[0.6, 0.4], [0.5, 0.5]]):
        with pytest.raises(ValueError, match="two components"):
            knee(bad)
