"""Metrics against hand-computed values; the bootstrap interval, DM test and MCS on known
processes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from evaluation.metrics import (
    coverage,
    diebold_mariano,
    explained_variance,
    knee,
    mae,
    model_confidence_set,
    mse,
    mse_interval,
    normalised,
    rmse_deg,
    skill,
)


def test_point_scores_by_hand() -> None:
    y = np.array([0.0, 1.0, 2.0, 3.0])
    yhat = np.array([0.5, 1.0, 1.0, 3.0])
    # errors 0.5, 0, -1, 0 -> squared 0.25, 0, 1, 0
    assert mse(y, yhat) == pytest.approx(1.25 / 4)
    assert mae(y, yhat) == pytest.approx(1.5 / 4)
    assert rmse_deg(y, yhat) == pytest.approx(math.degrees(math.sqrt(1.25 / 4)))
    assert normalised(0.08, 0.4, 2) == pytest.approx(0.5)
    assert normalised(0.08, 0.4, 1) == pytest.approx(0.2)
    assert mse(y, y) == 0.0 and mae(y, y) == 0.0


def test_skill() -> None:
    assert skill(0.5, 1.0) == pytest.approx(0.5)
    assert skill(1.0, 1.0) == 0.0  # persistence against itself
    assert skill(2.0, 1.0) == pytest.approx(-1.0)
    assert math.isnan(skill(1.0, 0.0))


def test_bad_inputs() -> None:
    with pytest.raises(ValueError, match="length"):
        mse([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="finite"):
        mae([np.nan], [1.0])
    with pytest.raises(ValueError, match="no samples"):
        mse([], [])


def test_coverage_of_a_gaussian_interval() -> None:
    rng = np.random.default_rng(0)
    y = rng.normal(0, 2.0, 20000)
    assert coverage(y, np.zeros_like(y), np.full_like(y, 4.0)) == pytest.approx(0.95, abs=0.01)
    assert coverage(y, np.zeros_like(y), np.full_like(y, 1.0)) < 0.7


def test_dm_statistic_by_hand() -> None:
    e1 = np.array([1.0, -2.0, 0.5, 1.5, -1.0, 0.2, 0.8, -0.3])
    e2 = np.array([0.5, -1.0, 0.5, 1.0, -1.5, 0.1, 0.2, -0.2])
    n = 8
    d = [a * a - b * b for a, b in zip(e1, e2)]
    dbar = sum(d) / n
    g0 = sum((x - dbar) ** 2 for x in d) / n
    g1 = sum((d[t] - dbar) * (d[t - 1] - dbar) for t in range(1, n)) / n
    # h = 1
    dm1 = dbar / math.sqrt(g0 / n) * math.sqrt((n + 1 - 2) / n)
    r1 = diebold_mariano(e1, e2, horizon=1)
    assert r1.statistic == pytest.approx(dm1)
    assert r1.mean_diff == pytest.approx(dbar)
    from scipy import stats

    assert r1.pvalue == pytest.approx(2 * stats.t.sf(abs(dm1), n - 1))
    # h = 2: lag-1 autocovariance enters, HLN factor changes
    dm2 = dbar / math.sqrt((g0 + 2 * g1) / n) * math.sqrt((n + 1 - 4 + 2 * 1 / n) / n)
    assert diebold_mariano(e1, e2, horizon=2).statistic == pytest.approx(dm2)


def test_dm_size_and_power() -> None:
    rng = np.random.default_rng(1)
    reject_null, reject_alt = 0, 0
    trials = 400
    for _ in range(trials):
        a, b = rng.normal(size=(2, 200))
        reject_null += diebold_mariano(a, b).pvalue < 0.05
        reject_alt += diebold_mariano(0.7 * a, b).pvalue < 0.05
    assert 0.02 < reject_null / trials < 0.09  # about the nominal 5 %
    assert reject_alt / trials > 0.9
    same = diebold_mariano(np.ones(10), np.ones(10))
    assert same.statistic == 0.0 and same.pvalue == 1.0


def test_block_bootstrap_interval_covers_the_true_mse_at_about_the_nominal_rate() -> None:
    # errors from an AR(1) with phi = 0.8 and unit innovations: true MSE = 1 / (1 - phi^2)
    rng = np.random.default_rng(2)
    phi, n, trials = 0.8, 600, 120
    true = 1.0 / (1.0 - phi**2)
    hits, iid_hits = 0, 0
    for k in range(trials):
        e = np.empty(n)
        e[0] = rng.normal() * math.sqrt(true)
        for t in range(1, n):
            e[t] = phi * e[t - 1] + rng.normal()
        lo, hi = mse_interval(np.zeros(n), e, reps=300, seed=k)
        hits += lo <= true <= hi
        lo1, hi1 = mse_interval(np.zeros(n), e, reps=300, seed=k, block=1)  # iid resampling
        iid_hits += lo1 <= true <= hi1
    assert 0.82 <= hits / trials <= 1.0
    assert iid_hits < hits  # ignoring the autocorrelation undercovers


def test_mcs_keeps_the_equals_and_drops_the_clearly_worse() -> None:
    rng = np.random.default_rng(3)
    base = rng.normal(size=500) ** 2
    losses = np.stack(
        [base, base + rng.normal(0, 0.01, 500), base + 1.0, 3 * base + 0.5], axis=1
    )  # (500, 4)
    r = model_confidence_set(losses, ["a", "a2", "worse", "worst"], reps=300, seed=0)
    assert set(r.included) == {"a", "a2"}
    assert set(r.excluded) == {"worse", "worst"}
    assert r.pvalues["worst"] < 0.05 and r.pvalues["a"] > 0.05


def test_explained_variance_and_knee() -> None:
    rng = np.random.default_rng(4)
    latent = rng.normal(size=(2000, 3)) * [3.0, 2.0, 1.5]
    x = latent @ rng.normal(size=(3, 8)) + rng.normal(0, 0.05, (2000, 8))
    f = explained_variance(x)
    assert f.shape == (8,) and f.sum() == pytest.approx(1.0)
    assert np.all(np.diff(f) <= 1e-15)
    assert knee(f) == 3 and f[:3].sum() > 0.99
    assert knee([0.5, 0.3, 0.15, 0.05]) == 3
    with pytest.raises(ValueError, match="constant"):
        explained_variance(np.ones((5, 2)))


def test_mcs_with_identical_models() -> None:
    rng = np.random.default_rng(5)
    base = rng.normal(size=300) ** 2
    L = np.stack([base, base, base + 2.0], axis=1)
    r = model_confidence_set(L, ["p", "p_copy", "bad"], reps=200)
    assert set(r.included) == {"p", "p_copy"} and r.excluded == ("bad",)
    assert r.pvalues["p"] == r.pvalues["p_copy"]
    same = model_confidence_set(np.stack([base, base], axis=1), ["a", "b"])
    assert same.included == ("a", "b")
