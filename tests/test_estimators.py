"""The classical predictors of ψ: what the contract (tests/test_check_predictor.py) does not
check — fitted forecasts better than nothing, the trace — then Persistence, the Kalman
predictors (NIS in its χ² bounds, a forecast that leaves the state alone) and the IMM (filterpy's
transition convention, identical modes = one Kalman filter, 10^5 stable steps, hold vs move).

The fast backend's equality with filterpy is in test_estimators_equivalence.py.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from filterpy.kalman import IMMEstimator, KalmanFilter
from scipy.stats import chi2

from estimators import (
    Backend,
    FilterTrace,
    IMMConfig,
    IMMFusion,
    IMMPredictor,
    KalmanConfig,
    KalmanFusion,
    KalmanPredictor,
    MotionModel,
    NotFittedError,
    Persistence,
    Series,
)
from estimators._models import forecast_row, process_noise, transition_matrix
from evaluation.dataset import Session

DT = 1.0 / 30.0


# -- data ---------------------------------------------------------------------------------------
def move_and_hold(
    n: int, seed: int, noise: float = 0.01, p_missing: float = 0.05
) -> tuple[Session, np.ndarray, np.ndarray]:
    """A session of holds and smooth (minimum-jerk) turns in the dataset format.

    Returns the session (t, psi, psi_vis with NaN where the marker is 'lost'), a second stream
    psi_kin (N,), and a label per frame (0 = hold, 1 = move).
    """
    rng = np.random.default_rng(seed)
    psi = np.empty(n)
    label = np.empty(n, dtype=np.int64)
    i, cur, moving = 0, 0.0, False
    while i < n:
        length = int(rng.integers(30, 60)) if moving else int(rng.integers(30, 70))
        j = min(n, i + length)
        if moving:
            target = float(np.clip(cur + rng.choice([-1, 1]) * rng.uniform(0.4, 0.9), -1.4, 1.4))
            u = np.arange(1, length + 1) / length
            seg = cur + (target - cur) * (10 * u**3 - 15 * u**4 + 6 * u**5)
            psi[i:j] = seg[: j - i]
            cur = target
        else:
            psi[i:j] = cur
        label[i:j] = int(moving)
        i, moving = j, not moving
    vis = psi + rng.normal(0.0, noise, n)
    vis[rng.random(n) < p_missing] = np.nan
    kin = psi + rng.normal(0.0, 2 * noise, n)
    kin[rng.random(n) < p_missing] = np.nan
    t = np.arange(n) * DT
    return Session(t=t, psi=psi, psi_vis=vis, name=f"mh{seed}", object="cuboid"), kin, label


def vis_series(s: Session) -> Series:
    return Series(t=s.t, z=s.psi_vis, streams=("vis",), psi=s.psi, name=s.name, object=s.object)


def both_series(s: Session, kin: np.ndarray) -> Series:
    z = np.stack([s.psi_vis, kin], axis=1)  # (N, 2)
    return Series(t=s.t, z=z, streams=("vis", "kin"), psi=s.psi, name=s.name, object=s.object)


FACTORIES = {
    "Persistence": lambda m, b: Persistence(lookahead=m),
    "KalmanCV": lambda m, b: KalmanPredictor(MotionModel.CV, lookahead=m, backend=b),
    "KalmanCA": lambda m, b: KalmanPredictor(MotionModel.CA, lookahead=m, backend=b),
    "IMM": lambda m, b: IMMPredictor(lookahead=m, backend=b),
    "KalmanFusionCV": lambda m, b: KalmanFusion(MotionModel.CV, lookahead=m, backend=b),
    "IMMFusion": lambda m, b: IMMFusion(lookahead=m, backend=b),
}
CASES = [
    (name, backend)
    for name in FACTORIES
    for backend in ([Backend.FAST] if name == "Persistence" else [Backend.FAST, Backend.FILTERPY])
]


def series_for(pred: object, s: Session, kin: np.ndarray) -> Series:
    two = pred.n_streams == 2  # type: ignore[attr-defined]
    return both_series(s, kin) if two else vis_series(s)


# -- what the contract does not check ---------------------------------------------------------
# The interface's promises (predict_series == the step loop, reset, NaN, refusals, save / load,
# working before fit) are checked over every model of the registry, on both backends, by
# tests/test_check_predictor.py; here what is particular to the filters.
@pytest.mark.parametrize(("name", "backend"), CASES, ids=[f"{n}-{b.value}" for n, b in CASES])
def test_fitted_filters_beat_the_variance_and_trace_what_they_predict(name: str, backend: Backend) -> None:
    """Default names, fit on dataset-format sessions, a forecast better than nothing, and the
    trace (forecast, forecast variance) equal to predict_series."""
    train = [move_and_hold(400, seed) for seed in (1, 2)]
    test_s, test_kin, _ = move_and_hold(150 if backend is Backend.FILTERPY else 600, 3)
    pred = FACTORIES[name](3, backend)
    assert pred.lookahead == 3 and pred.name == name
    series = series_for(pred, test_s, test_kin)
    pred.fit([series_for(pred, s, k) for s, k, _ in train])
    out = pred.predict_series(series)

    z = series.z if pred.n_streams == 2 else series.z[:, 0]
    first = int(np.flatnonzero(np.isfinite(z if z.ndim == 1 else z[:, 0]))[0])
    assert np.all(np.isfinite(out[first:]))
    target = series.psi[3:]
    mse = np.nanmean((out[:-3] - target)[20:] ** 2)
    assert mse < np.nanvar(target), (name, mse)

    if pred.gives_variance:
        assert pred.forecast == out[-1]
        assert pred.forecast_variance > 0
        tr = pred.trace(series)  # type: ignore[attr-defined]
        assert isinstance(tr, FilterTrace)
        np.testing.assert_array_equal(tr.forecast, out)
        assert np.all(tr.forecast_variance > 0)


@pytest.mark.parametrize("name", list(FACTORIES))
def test_lookahead_is_checked(name: str) -> None:
    for bad in (-1, 1.5, True, "2"):
        with pytest.raises(ValueError, match="lookahead"):
            FACTORIES[name](bad, Backend.FAST)


def test_enum_arguments_fail_loudly_with_the_options() -> None:
    with pytest.raises(ValueError, match=r"MotionModel\.CV"):
        KalmanPredictor(model="constant-velocity")
    with pytest.raises(ValueError, match=r"Backend\.FAST"):
        IMMPredictor(backend="numba")
    assert KalmanPredictor(model="ca", backend="filterpy").backend is Backend.FILTERPY


def test_configs_are_validated() -> None:
    with pytest.raises(ValueError, match="dt"):
        KalmanConfig(dt=0.0)
    with pytest.raises(ValueError, match="p0"):
        KalmanConfig(p0=(1.0, 1.0))
    with pytest.raises(ValueError, match="rows must sum to 1"):
        IMMConfig(transition=((0.9, 0.05, 0.05), (0.1, 0.8, 0.2), (0.05, 0.05, 0.9)))
    with pytest.raises(ValueError, match="> 0"):
        IMMConfig(transition=((1.0, 0.0, 0.0), (0.1, 0.8, 0.1), (0.05, 0.05, 0.9)))
    with pytest.raises(ValueError, match="p_stay"):
        IMMConfig(p_stay=1.0)
    with pytest.raises(ValueError, match="2 modes"):
        IMMConfig(modes=(MotionModel.CV,))


def test_fit_needs_training_data_and_two_frames() -> None:
    with pytest.raises(ValueError, match="at least one training series"):
        KalmanPredictor().fit([])
    one = Series(t=np.array([0.0]), z=np.array([0.1]), psi=np.array([0.1]))
    with pytest.raises(ValueError, match="frame period"):
        KalmanPredictor().fit([one])


def test_fit_learns_the_noise_of_each_stream() -> None:
    """R per stream from the reference (vis σ = 0.01, kin σ = 0.02), on training data only."""
    train = [move_and_hold(1500, seed) for seed in (4, 5)]
    pred = KalmanFusion().fit([both_series(s, k) for s, k, _ in train])
    assert pred.r_.shape == (2,)
    np.testing.assert_allclose(np.sqrt(pred.r_), [0.01, 0.02], rtol=0.05)
    assert pred.dt_ == pytest.approx(DT)
    assert 0 < pred.q_ < math.inf


# -- Persistence ----------------------------------------------------------------------------------
def test_persistence_with_m0_returns_its_input() -> None:
    z = np.random.default_rng(0).normal(size=50)
    s = Series(t=np.arange(50) * DT, z=z)
    np.testing.assert_array_equal(Persistence(lookahead=0).predict_series(s), z)


def test_persistence_holds_the_last_finite_observation() -> None:
    z = np.array([np.nan, np.nan, 1.0, np.nan, 2.0, np.nan, np.nan])
    s = Series(t=np.arange(7) * DT, z=z)
    want = np.array([np.nan, np.nan, 1.0, 1.0, 2.0, 2.0, 2.0])
    for m in (0, 1, 5):
        np.testing.assert_array_equal(Persistence(lookahead=m).predict_series(s), want)
    p = Persistence()
    assert [p.step(v) for v in z][-1] == 2.0
    p.reset()
    assert math.isnan(p.step(np.nan))


# -- Kalman -------------------------------------------------------------------------------------
def simulate_linear_gaussian(
    model: MotionModel, q: float, r: list[float], p0: tuple[float, float, float], n: int, seed: int
) -> np.ndarray:
    """Observations (n, k) of the filter's own model: x[-1] ~ N(0, P0), x ← Fx + w, z = ψ + v."""
    rng = np.random.default_rng(seed)
    F = transition_matrix(model, DT)
    # discrete white noise, by hand: w = G a with a ~ N(0, q) (BLK 2001, §6.3)
    G = np.array([DT**2 / 2, DT, 1.0 if model is MotionModel.CA else 0.0])
    np.testing.assert_allclose(np.outer(G, G) * q, process_noise(model, DT, q), rtol=1e-14)
    x = rng.normal(size=3) * np.sqrt(p0)
    z = np.empty((n, len(r)))
    for i in range(n):
        x = F @ x + G * rng.normal() * math.sqrt(q)
        z[i] = x[0] + rng.normal(size=len(r)) * np.sqrt(r)
    return z


@pytest.mark.parametrize(
    ("model", "streams"), [(MotionModel.CV, 1), (MotionModel.CA, 1), (MotionModel.CV, 2)]
)
def test_nis_lies_in_its_chi2_bounds(model: MotionModel, streams: int) -> None:
    """On data of its own linear-Gaussian model, Σ NIS ~ χ²(number of measurements)."""
    q = 30.0 if model is MotionModel.CV else 2.0
    r = [4e-4, 1e-3][:streams]
    p0 = (0.25, 1.0, 4.0)
    n = 3000
    z = simulate_linear_gaussian(model, q, r, p0, n, seed=11 + streams)
    s = Series(t=np.arange(n) * DT, z=z, streams=("vis", "kin")[:streams])

    def total_nis(q_f: float, r_f: float) -> float:
        cfg = KalmanConfig(dt=DT, q=q_f, r=tuple(v * r_f for v in r), p0=p0)
        cls = KalmanFusion if streams == 2 else KalmanPredictor
        return float(cls(model, lookahead=2, config=cfg).trace(s).nis.sum())

    dof = n * streams
    lo, hi = chi2.ppf(0.001, dof), chi2.ppf(0.999, dof)
    assert lo < total_nis(q, 1.0) < hi
    # the test can fail: a filter that trusts its measurements 10x too much is outside, and
    # one that distrusts them 10x is outside on the other side
    assert total_nis(q, 0.1) > hi
    assert total_nis(q, 10.0) < lo


def test_kalman_forecast_is_the_m_step_prediction_and_leaves_the_state_alone() -> None:
    """ψ̂[n+m] = what m predict-only steps from a copy give; the filter itself is unchanged."""
    s, _, _ = move_and_hold(200, 6, p_missing=0.2)
    z = s.psi_vis
    for backend in Backend:
        m = 4
        ahead = KalmanPredictor(MotionModel.CA, lookahead=m, backend=backend)
        now = KalmanPredictor(MotionModel.CA, lookahead=0, backend=backend)
        for i, v in enumerate(z):
            got = ahead.step(v)
            now.step(v)
            # reading the forecast and its variance changes nothing
            x, P = ahead.x, ahead.P
            var = ahead.forecast_variance
            assert ahead.forecast == got and ahead.forecast_variance == var
            np.testing.assert_array_equal(ahead.x, x)
            np.testing.assert_array_equal(ahead.P, P)
            # the two filters share their state: the forecast did not disturb it
            np.testing.assert_allclose(ahead.x, now.x, rtol=0, atol=1e-12)
            np.testing.assert_allclose(ahead.P, now.P, rtol=0, atol=1e-12)
            if i % 20 == 0:
                coast = copy.deepcopy(now)
                for _ in range(m):
                    coast.step(np.nan)
                assert got == pytest.approx(coast.forecast, abs=1e-12)
                assert var == pytest.approx(coast.forecast_variance, rel=1e-12)


def test_kalman_forecast_matches_the_closed_form() -> None:
    """ψ̂ = (F^m x)[0] and var = (F^m P F^m' + Σ F^k Q F^k')[0, 0], by numpy."""
    pred = KalmanPredictor(MotionModel.CA, lookahead=5)
    for v in np.sin(np.arange(40) * DT):
        pred.step(v)
    F, Q = pred.F, pred.Q
    Fm = np.linalg.matrix_power(F, 5)
    Qm = sum(np.linalg.matrix_power(F, k) @ Q @ np.linalg.matrix_power(F, k).T for k in range(5))
    assert pred.forecast == pytest.approx((Fm @ pred.x)[0], abs=1e-12)
    assert pred.forecast_variance == pytest.approx((Fm @ pred.P @ Fm.T + Qm)[0, 0], rel=1e-12)
    a, qm = forecast_row(F, Q, 5)
    np.testing.assert_allclose(a, Fm[0], rtol=1e-14)


def test_kalman_covariance_stays_psd_over_1e5_steps() -> None:
    rng = np.random.default_rng(7)
    n = 100_000
    z = np.cumsum(rng.normal(0, 0.01, n))
    z[rng.random(n) < 0.3] = np.nan
    z[50_000:50_500] = np.nan  # a long gap
    pred = KalmanPredictor(MotionModel.CA, lookahead=3)
    states = []
    for v in z.tolist():
        pred.step(v)
        states.append(pred._engine.s)
    S = np.asarray(states)  # (n, 9): x, then the upper triangle of P
    assert np.all(np.isfinite(S))
    P = S[:, [3, 4, 5, 4, 6, 7, 5, 7, 8]].reshape(n, 3, 3)
    eig = np.linalg.eigvalsh(P)
    assert np.all(eig >= -1e-12 * np.abs(eig).max(axis=1, keepdims=True))
    assert pred.forecast_variance > 0


# -- IMM ----------------------------------------------------------------------------------------
def test_filterpy_imm_uses_m_ij_as_p_i_to_j() -> None:
    """filterpy's IMMEstimator docstring says M[i, j] = P(j → i); its code does μ' = μ M, i.e.
    M[i, j] = P(i → j) with rows summing to 1 — the convention this project asserts."""
    M = np.array([[0.9, 0.1], [0.0, 1.0]])  # row-stochastic; its transpose is not
    filters = []
    for _ in range(2):  # identical filters: equal likelihoods, so μ moves by the chain alone
        kf = KalmanFilter(dim_x=1, dim_z=1)
        kf.x = np.zeros((1, 1))
        filters.append(kf)
    imm = IMMEstimator(filters, [1.0, 0.0], M)
    imm.predict()
    imm.update(np.array([[0.3]]))
    np.testing.assert_allclose(imm.mu, np.array([1.0, 0.0]) @ M, atol=1e-12)  # P(i → j)
    assert not np.allclose(imm.mu, M @ np.array([1.0, 0.0]))  # not the docstring's P(j → i)

    # and ours agrees: the same chain through IMMPredictor's mode probabilities
    cfg = IMMConfig(
        modes=(MotionModel.CV, MotionModel.CV),
        transition=((0.9, 0.1), (0.2, 0.8)),
        mu0=(0.999999, 0.000001),
    )
    for backend in Backend:
        pred = IMMPredictor(backend=backend, config=cfg)
        pred.step(0.3)
        np.testing.assert_allclose(
            pred.mode_probabilities, np.array([0.999999, 0.000001]) @ np.array(cfg.transition),
            atol=1e-9,
        )


@pytest.mark.parametrize("model", list(MotionModel))
def test_imm_with_identical_modes_is_one_kalman_filter(model: MotionModel) -> None:
    s, _, _ = move_and_hold(300, 8, p_missing=0.25)
    series = vis_series(s)
    q = {MotionModel.HOLD: 1e-4, MotionModel.CV: 20.0, MotionModel.CA: 3.0, MotionModel.DAMPED: 200.0}[model]
    kf = KalmanPredictor(model, lookahead=3, backend=Backend.FILTERPY,
                         config=KalmanConfig(q=q, r=2e-4))  # fmt: skip
    ref = kf.trace(series)
    cfg = IMMConfig(
        modes=(model,) * 3,
        q=(q,) * 3,
        r=2e-4,
        transition=((0.8, 0.15, 0.05), (0.1, 0.6, 0.3), (0.3, 0.3, 0.4)),
        mu0=(0.5, 0.2, 0.3),
    )
    for backend in Backend:
        got = IMMPredictor(lookahead=3, backend=backend, config=cfg).trace(series)
        np.testing.assert_allclose(got.forecast, ref.forecast, rtol=0, atol=1e-9)
        np.testing.assert_allclose(got.forecast_variance, ref.forecast_variance, rtol=1e-9)
        np.testing.assert_allclose(got.log_likelihood, ref.log_likelihood, rtol=1e-9, atol=1e-9)


def test_imm_forecast_for_m1_is_its_own_next_prediction() -> None:
    """For m = 1 the forecast is the IMM's predict-only step (mixing, c̄), done on a copy."""
    s, _, _ = move_and_hold(150, 9, p_missing=0.2)
    for backend in Backend:
        ahead = IMMPredictor(lookahead=1, backend=backend)
        now = IMMPredictor(lookahead=0, backend=backend)
        for i, v in enumerate(s.psi_vis):
            got = ahead.step(v)
            now.step(v)
            mu = ahead.mode_probabilities
            var = ahead.forecast_variance
            np.testing.assert_array_equal(ahead.mode_probabilities, mu)  # reading changed nothing
            np.testing.assert_allclose(ahead.mode_x, now.mode_x, rtol=0, atol=1e-12)
            if i % 10 == 0:
                coast = copy.deepcopy(now)
                coast.step(np.nan)
                assert got == pytest.approx(coast.forecast, abs=1e-12)
                assert var == pytest.approx(coast.P[0, 0], rel=1e-10)
                np.testing.assert_allclose(
                    ahead.forecast_mode_probabilities, coast.mode_probabilities, atol=1e-14
                )


def test_imm_stays_psd_and_normalised_over_1e5_steps() -> None:
    """Fast backend, 10^5 frames of moves, holds and gaps: no NaN, every mode covariance PSD,
    mode probabilities sum to 1."""
    n = 100_000
    s, _, _ = move_and_hold(n, 10, p_missing=0.2)
    z = s.psi_vis.copy()
    z[40_000:40_300] = np.nan
    pred = IMMPredictor(lookahead=3)
    engine = pred._engine
    states: list = []
    mus: list = []
    out = np.empty(n)
    for i, v in enumerate(z.tolist()):
        out[i] = pred.step(v)
        states.extend(engine.states)
        mus.append(engine.mu)
    S = np.array(states).reshape(n, 3, 9)  # per mode: x, then the upper triangle of P
    mu = np.array(mus)  # (n, 3)
    assert np.all(np.isfinite(S)) and np.all(np.isfinite(mu)) and np.all(np.isfinite(out))
    np.testing.assert_allclose(mu.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    assert np.all(mu > 0)
    P = S[:, :, [3, 4, 5, 4, 6, 7, 5, 7, 8]].reshape(n * 3, 3, 3)
    eig = np.linalg.eigvalsh(P)
    assert np.all(eig >= -1e-12 * np.abs(eig).max(axis=1, keepdims=True))
    assert pred.forecast_variance > 0


def test_imm_filterpy_covariances_are_symmetric_psd() -> None:
    s, _, _ = move_and_hold(400, 12, p_missing=0.2)
    pred = IMMPredictor(lookahead=2, backend=Backend.FILTERPY)
    for v in s.psi_vis:
        pred.step(v)
        for P in (*pred.mode_P, pred.P):
            np.testing.assert_allclose(P, P.T, rtol=0, atol=1e-15 * max(1.0, np.abs(P).max()))
            assert np.linalg.eigvalsh(0.5 * (P + P.T)).min() >= -1e-12
        assert pred.mode_probabilities.sum() == pytest.approx(1.0, abs=1e-12)


@pytest.fixture(scope="module")
def fitted_imm() -> IMMPredictor:
    """An IMM fitted on two move-and-hold sessions (shared: a fit takes about a second)."""
    train = [move_and_hold(1500, seed) for seed in (13, 14)]
    return IMMPredictor(lookahead=3).fit([vis_series(s) for s, _, _ in train])


def test_imm_hold_probability_is_high_in_dwells_and_low_in_moves(fitted_imm: IMMPredictor) -> None:
    pred = fitted_imm
    s, _, label = move_and_hold(1500, 15, p_missing=0.0)
    mu = pred.mode_probabilities_series(vis_series(s))
    assert mu.shape == (1500, 3)
    np.testing.assert_allclose(mu.sum(axis=1), 1.0, atol=1e-12)
    hold = mu[:, pred.modes.index(MotionModel.HOLD)]
    # interiors only: the filter needs a few frames to notice a change of mode
    edges = np.flatnonzero(np.diff(label)) + 1
    inner = np.ones(1500, dtype=bool)
    for e in edges:
        inner[max(0, e - 3) : e + 12] = False
    inner[:30] = False
    dwell = hold[inner & (label == 0)]
    move = hold[inner & (label == 1)]
    assert dwell.mean() > 0.7, dwell.mean()
    assert move.mean() < 0.3, move.mean()


def test_imm_fit_learns_a_transition_matrix_and_beats_persistence(
    fitted_imm: IMMPredictor,
) -> None:
    pred = fitted_imm
    M = pred.transition_matrix_
    np.testing.assert_allclose(M.sum(axis=1), 1.0, atol=1e-12)
    assert np.all(np.diag(M) > 0.5)
    assert pred.q_.shape == (3,) and np.all(pred.q_ > 0)
    s, _, _ = move_and_hold(900, 18)
    series = vis_series(s)
    err_imm = pred.predict_series(series)[:-3] - s.psi[3:]
    err_per = Persistence(3).predict_series(series)[:-3] - s.psi[3:]
    assert np.nanmean(err_imm[30:] ** 2) < np.nanmean(err_per[30:] ** 2)


def test_requires_fit_is_honoured_by_subclasses() -> None:
    class NeedsFit(KalmanPredictor):
        requires_fit = True

    with pytest.raises(NotFittedError):
        NeedsFit().predict_series(Series(t=np.arange(3) * DT, z=np.zeros(3)))


def test_fit_searches_r_by_likelihood_without_a_reference() -> None:
    """No reference ψ in the training series: R and q by maximum likelihood together."""
    train = [move_and_hold(1500, seed) for seed in (4, 5)]
    pred = KalmanPredictor().fit([Series(t=s.t, z=s.psi_vis) for s, _, _ in train])
    assert math.sqrt(pred.r_[0]) == pytest.approx(0.01, rel=0.25)  # the noise it was given
    with_ref = KalmanPredictor().fit([vis_series(s) for s, _, _ in train])
    assert pred.q_ == pytest.approx(with_ref.q_, rel=0.5)
