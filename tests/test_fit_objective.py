"""How the filters choose their parameters: the forecast objective, self-referenced streams, fits
on a bound, the fitted robust threshold, and the runner's ``fit_objective``.

Every expected value is computed here apart from the code under test: MSEs from
``predict_series`` with plain numpy, R from its definition, the resolution floor from the
quantisation step the test itself applied.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from estimators import IMMConfig, IMMPredictor, KalmanConfig, KalmanPredictor, MotionModel, Series
from estimators._fitting import R_FLOOR, ROBUST_RANGE, FitBoundWarning, forecast_blocks, self_referenced
from estimators.saving import load_predictor
from evaluation.diagnostics import diagnose

DT = 1.0 / 30.0


def damped_walk(n: int, seed: int, noise: float = 0.01, tau: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """ψ whose speed relaxes with time constant tau under random pushes, and ψ + noise."""
    rng = np.random.default_rng(seed)
    v = 0.0
    psi = np.empty(n)
    x = 0.0
    e = math.exp(-DT / tau)
    for i in range(n):
        v = e * v + rng.normal(0.0, 0.6)
        x += DT * v
        psi[i] = x
    return psi, psi + rng.normal(0.0, noise, n)


def series(psi: np.ndarray, z: np.ndarray, name: str) -> Series:
    return Series(np.arange(len(psi)) * DT, z[:, None], ("vis",), psi=psi, name=name)


def mse_at(pred, ss: list[Series], m: int) -> float:
    """m-step forecast MSE against ψ[n + m] over every frame, from predict_series."""
    err = np.concatenate([pred.predict_series(s)[: len(s) - m] - s.psi[m:] for s in ss])
    return float(np.mean(err[np.isfinite(err)] ** 2))


@pytest.fixture(scope="module")
def walk():
    train = [series(*damped_walk(1500, seed), f"train{seed}") for seed in range(3)]
    val = [series(*damped_walk(1500, 10 + seed), f"val{seed}") for seed in range(2)]
    return train, val


# -- the forecast objective ---------------------------------------------------------------------
@pytest.mark.parametrize("m", [6, 10])
def test_the_forecast_objective_lowers_the_m_step_error_where_the_likelihood_aims_elsewhere(walk, m) -> None:
    """A CV filter on a damped motion: the one-step likelihood's q is not the m-step optimum."""
    train, val = walk
    like = KalmanPredictor(MotionModel.CV, lookahead=m).fit(train, val)
    fore = KalmanPredictor(MotionModel.CV, lookahead=m, config=KalmanConfig(fit_objective="forecast")).fit(train, val)
    assert fore.fit_info["objective"] == "forecast" and like.fit_info["objective"] == "likelihood"
    assert fore.fit_info["forecast_data"] == "validation+training"
    assert fore.q_ != like.q_
    assert mse_at(fore, val, m) < 0.99 * mse_at(like, val, m)
    # R is kept from the reference: the forecast cannot set the noise scale
    assert fore.r_[0] == like.r_[0]


def test_the_imm_forecast_objective_lowers_the_m_step_error(walk) -> None:
    train, val = walk
    m = 8
    like = IMMPredictor(lookahead=m).fit(train, val)
    fore = IMMPredictor(lookahead=m, config=IMMConfig(fit_objective="forecast")).fit(train, val)
    assert mse_at(fore, val, m) < mse_at(like, val, m)
    assert fore.fit_info["likelihood"]["q"] == pytest.approx(list(like.q_))


def test_a_refit_at_another_lookahead_reuses_the_likelihood_stage_of_the_same_data(walk) -> None:
    train, val = walk
    pred = KalmanPredictor(MotionModel.DAMPED, lookahead=2, config=KalmanConfig(fit_objective="forecast"))
    pred.fit(train, val)
    first = pred.fit_info["likelihood"]
    key = pred._likelihood_fit[0]
    pred.lookahead = 9
    pred.fit(train, val)
    assert pred._likelihood_fit[0] == key and pred.fit_info["likelihood"] == first
    assert pred.fit_info["lookahead"] == 9
    # other training data: a new likelihood stage
    pred.fit(train[:2], val)
    assert pred._likelihood_fit[0] != key


def test_forecast_blocks_cover_every_part_of_the_sessions_not_only_their_starts() -> None:
    psi = np.arange(5000, dtype=float)
    s = [series(psi, psi.copy(), "a")]
    blocks = forecast_blocks(s, 2000)
    starts = [int(t[0]) for _, t in blocks]
    assert len(blocks) == 10 and starts[0] == 0 and starts[-1] == 5000 - 200
    assert all(len(t) == 200 for _, t in blocks)
    assert np.all(np.diff(starts) > 200)  # spread over the session, not adjacent


def test_forecast_mse_scores_after_each_blocks_settling_frames_and_skips_gaps() -> None:
    """A forecast of 0 against a target of 1 in the first 20 frames and 0 later: MSE 0; a NaN
    target is left out; m shifts the target by m frames."""
    from estimators._fitting import FORECAST_BURN_IN, forecast_mse

    target = np.zeros(200)
    target[:FORECAST_BURN_IN] = 1.0
    target[100] = np.nan
    zeros = lambda zs: np.zeros(len(zs))  # noqa: E731
    assert forecast_mse(zeros, [(np.zeros((200, 1)), target)], 0) == 0.0
    target[150] = 2.0  # one scored error of 2 among the 200 - 20 - 1 (NaN) scored frames at m = 0
    assert forecast_mse(zeros, [(np.zeros((200, 1)), target)], 0) == pytest.approx(4.0 / 179)
    # at m = 5 the forecast at n meets target[n + 5]: the error at 150 is scored from n = 145
    assert forecast_mse(zeros, [(np.zeros((200, 1)), target)], 5) == pytest.approx(4.0 / (195 - 20 - 1))


def test_without_a_reference_the_forecast_target_is_the_streams_own_later_reading() -> None:
    z = np.array([[1.0, 3.0], [np.nan, 4.0], [np.nan, np.nan]])
    s = Series(np.arange(3) * DT, z, ("vis", "kin"), psi=None, name="x")
    ((zs, target),) = forecast_blocks([s], 2000)
    assert target[:2].tolist() == [2.0, 4.0] and np.isnan(target[2])


# -- self-referenced streams and the resolution floor -------------------------------------------
def test_a_stream_that_is_its_own_reference_gets_r_from_the_likelihood_not_zero() -> None:
    """An IMU-like recording: the only ψ there is is the sensor's own reading."""
    psi, z = damped_walk(3000, 3, noise=0.004)
    s = series(z, z, "imu")
    assert self_referenced([s]) == [True]
    pred = KalmanPredictor(MotionModel.CV).fit([s])
    assert pred.fit_info["self_referenced"] == [True]
    assert pred.r_[0] > 1e3 * R_FLOOR  # searched, not the closed form's 0
    # an independent sensor keeps R = mean((z - ψ)²)
    s2 = series(psi, z, "marker")
    assert self_referenced([s2]) == [False]
    pred2 = KalmanPredictor(MotionModel.CV).fit([s2])
    assert pred2.r_[0] == pytest.approx(float(np.mean((z - psi) ** 2)), rel=1e-12)


def test_a_quantised_self_referenced_sensor_keeps_r_above_its_rounding_variance() -> None:
    step = 0.002
    _, z = damped_walk(3000, 4, noise=0.0)
    zq = np.round(z / step) * step
    s = series(zq, zq, "encoder")
    pred = KalmanPredictor(MotionModel.CV).fit([s])
    assert pred.r_[0] >= step**2 / 12 * (1 - 1e-9)
    given = KalmanPredictor(MotionModel.CV, config=KalmanConfig(resolution=0.05)).fit([s])
    assert given.r_[0] >= 0.05**2 / 12 * (1 - 1e-9)


# -- a fit on the edge of its search is reported ------------------------------------------------
def test_a_fit_that_lands_on_a_bound_is_reported_and_warned() -> None:
    psi = np.zeros(900)
    z = psi + np.random.default_rng(0).normal(0, 0.01, 900)
    with pytest.warns(FitBoundWarning, match="q"):
        pred = KalmanPredictor(MotionModel.CV).fit([series(psi, z, "still")])
    assert "q" in pred.fit_info["at_bound"]
    with warnings.catch_warnings():
        warnings.simplefilter("error", FitBoundWarning)
        ok = KalmanPredictor(MotionModel.CV).fit([series(*damped_walk(1500, 5), "moving")])
    assert ok.fit_info["at_bound"] == []


def test_fit_at_bound_becomes_a_report_warning() -> None:
    doc = {"filter_fits": {"KalmanCV/vis": {"1": {"at_bound": ["q"]}, "3": {"at_bound": ["q"]}}}}
    (w,) = [w for w in diagnose(doc) if w["code"] == "fit_at_bound"]
    assert w["subject"] == "KalmanCV/vis" and "q at m = 1, 3" in w["message"]
    clean = {"filter_fits": {"IMM/vis": {"1": {"at_bound": []}}}}
    assert not [w for w in diagnose(clean) if w["code"] == "fit_at_bound"]


# -- the robust threshold, fitted ---------------------------------------------------------------
def test_the_forecast_objective_fits_the_robust_threshold_and_a_saved_filter_keeps_it(walk, tmp_path) -> None:
    train, val = walk
    rng = np.random.default_rng(1)
    noisy = []
    for s in train:
        z = s.z.copy()
        hit = rng.random(len(z)) < 0.03
        z[hit, 0] += rng.choice([-1, 1], hit.sum()) * 0.15  # 15σ outliers
        noisy.append(Series(s.t, z, s.streams, psi=s.psi, name=s.name))
    cfg = KalmanConfig(robust=3.0, fit_objective="forecast")
    pred = KalmanPredictor(MotionModel.DAMPED, lookahead=3, config=cfg).fit(noisy, val)
    assert ROBUST_RANGE[0] <= pred.robust_ <= ROBUST_RANGE[1] and pred.robust_ != 3.0
    pred.save(tmp_path / "f")
    back = load_predictor(tmp_path / "f")
    assert back.robust_ == pred.robust_
    np.testing.assert_array_equal(back.predict_series(val[0]), pred.predict_series(val[0]))
    # the likelihood objective keeps the configured c
    like = KalmanPredictor(MotionModel.DAMPED, lookahead=3, config=KalmanConfig(robust=3.0)).fit(noisy, val)
    assert like.robust_ == 3.0


# -- the runner ---------------------------------------------------------------------------------
def test_the_runner_fits_by_forecast_at_every_lookahead_when_asked() -> None:
    from evaluation.runner import RunConfig, run_benchmark
    from tests.test_runner import FAST, make_dataset

    ds = make_dataset(n=900)
    cfg = dict(FAST, lookaheads=(1, 5))
    models = ("Persistence/vis", "KalmanCV/vis", "IMM/vis")
    res = run_benchmark(ds, RunConfig(models=models, fit_objective="forecast", **cfg))
    fits = res.sections["filter_fits"]
    assert set(fits) == {"KalmanCV/vis", "IMM/vis"}
    for by_m in fits.values():
        assert set(by_m) == {str(m) for m in res.config["lookaheads_run"]}
        assert all(f["objective"] == "forecast" for f in by_m.values())
    assert fits["KalmanCV/vis"]["1"]["forecast_mse"] != fits["KalmanCV/vis"]["5"]["forecast_mse"]
    base = run_benchmark(ds, RunConfig(models=models[:2], **cfg))
    assert all(f["objective"] == "likelihood" for f in base.sections["filter_fits"]["KalmanCV/vis"].values())
    with pytest.raises(ValueError, match="fit_objective"):
        RunConfig(fit_objective="hindsight")


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["evaluate", "data"], "forecast"),  # a user's recordings: fit for the horizon scored
        (["run"], "likelihood"),  # the demo within its budget
        (["evaluate", "data", "--fit-objective", "likelihood"], "likelihood"),
        (["run", "--fit-objective", "forecast"], "forecast"),
    ],
)
def test_each_command_has_its_fit_objective_and_the_option_wins(argv, expected) -> None:
    from evaluation.cli import _run_config, build_parser

    assert _run_config(build_parser().parse_args(argv)).fit_objective == expected
