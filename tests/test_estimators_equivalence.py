"""The fast backend equals the filterpy reference on every output of every filter predictor:
forecasts, forecast variances, NIS, log-likelihoods and mode probabilities, on hypothesis-drawn
series with NaN gaps and random noise levels, and on long runs.

Tolerance: |fast − filterpy| <= 1e-9 absolute on forecasts (rad) and mode probabilities, and
<= 1e-9 (1 + |filterpy|) on the variances, NIS and log-likelihoods (they reach 10^2 … 10^4 at the
start of a session, where the prior is wide, and an absolute 1e-9 there would ask for 1e-13).

Two streams: both backends apply them one at a time (filterpy's ``update_sequential`` in the
reference), exact for a diagonal R. That this equals the joint two-row update is checked against
filterpy's joint ``KalmanFilter.update`` where S is well conditioned, and against an 80-bit joint
update after a long gap, where S = [[P00 + r1, P00], [P00, P00 + r2]] has a condition number
~10^6 and filterpy's joint inverse loses digits (~5e-9).

Both backends take F, Q and M from ``estimators._models``, so their agreement says nothing about
those matrices: the joint-update references here build F and Q themselves from each model's
generator, and tests/test_filter_references.py checks the matrices, the m-step forecasts and the
IMM against references of their own.
"""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from hypothesis import given, settings
from hypothesis import strategies as st
from test_filter_references import ref_F, ref_Q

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
    Series,
)

DT = 1.0 / 30.0
TOL = 1e-9
#: The process-noise intensity of each model that the tests scale (units in estimators._models).
Q_UNIT = {MotionModel.HOLD: 9e-6, MotionModel.CV: 25.0, MotionModel.CA: 1.0}


# F and Q of the references come from each model's continuous-time statement, derived and
# checked in tests/test_filter_references.py, not from the functions under test.


def series(
    n: int,
    k: int,
    seed: int,
    p_missing: float,
    gap: int,
    dt: float = DT,
    sigma: float = 0.02,
    gap_at: int | None = None,
) -> Series:
    """A random ψ path (holds, drifts and turns within ±1.5 rad) seen by k streams with noise
    of about ``sigma`` rad (× 0.5 … 2 per stream), frames missing at random and a gap."""
    rng = np.random.default_rng(seed)
    acc = rng.normal(0.0, 20.0, n) * (rng.random(n) < 0.3)  # rad/s², bursts of turning
    vel = np.cumsum(acc) * dt
    if n >= 15:
        vel -= np.convolve(vel, np.ones(15) / 15, mode="same")  # keep it bounded
    psi = 1.5 * np.tanh(np.cumsum(vel) * dt)
    z = psi[:, None] + rng.normal(0.0, sigma, (n, k)) * rng.uniform(0.5, 2.0, k)
    z[rng.random((n, k)) < p_missing] = np.nan
    if gap and n > 2:
        start = int(rng.integers(0, n - 1)) if gap_at is None else gap_at
        z[start : start + gap] = np.nan
    return Series(t=np.arange(n) * dt, z=z, streams=("vis", "kin")[:k], psi=psi)


def make(kind: str, m: int, backend: Backend, q: float, r: float, p_stay: float, dt: float):
    if kind in ("KalmanCV", "KalmanCA", "KalmanHOLD", "KalmanFusionCV", "KalmanFusionCA"):
        model = MotionModel[kind.removeprefix("KalmanFusion").removeprefix("Kalman")]
        cfg = KalmanConfig(dt=dt, q=Q_UNIT[model] * q, r=r)
        cls = KalmanFusion if "Fusion" in kind else KalmanPredictor
        return cls(model, lookahead=m, backend=backend, config=cfg)
    cfg = IMMConfig(dt=dt, q=tuple(Q_UNIT[mode] * q for mode in IMMConfig().modes), r=r, p_stay=p_stay)
    cls = IMMFusion if kind == "IMMFusion" else IMMPredictor
    return cls(lookahead=m, backend=backend, config=cfg)


KINDS = [
    "KalmanCV", "KalmanCA", "KalmanHOLD", "KalmanFusionCV", "KalmanFusionCA", "IMM", "IMMFusion",
]  # fmt: skip


def assert_same(fast: FilterTrace, ref: FilterTrace) -> None:
    np.testing.assert_allclose(fast.forecast, ref.forecast, rtol=0, atol=TOL)
    for name in ("forecast_variance", "nis", "log_likelihood"):
        a, b = getattr(fast, name), getattr(ref, name)
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=name)
        np.testing.assert_allclose(a, b, rtol=TOL, atol=TOL, err_msg=name)
    if ref.mode_probabilities is not None:
        assert fast.mode_probabilities is not None
        np.testing.assert_allclose(
            fast.mode_probabilities, ref.mode_probabilities, rtol=0, atol=TOL
        )


def run_both(kind: str, s: Series, **kw) -> tuple[FilterTrace, FilterTrace]:
    fast = make(kind, backend=Backend.FAST, **kw)
    ref = make(kind, backend=Backend.FILTERPY, **kw)
    tf, tr = fast.trace(s), ref.trace(s)
    # the state after the series agrees too
    np.testing.assert_allclose(fast.x, ref.x, rtol=TOL, atol=TOL)
    np.testing.assert_allclose(fast.P, ref.P, rtol=TOL, atol=TOL)
    return tf, tr


@pytest.mark.parametrize("kind", KINDS)
@settings(max_examples=10, deadline=None)
@given(
    n=st.integers(1, 120),
    seed=st.integers(0, 2**31 - 1),
    p_missing=st.sampled_from([0.0, 0.3, 0.9]),
    gap=st.integers(0, 40),
    m=st.integers(0, 6),
    # q scales the default process noise. Down to 1e-3 of it, with r <= 1e-4, a mode's likelihood
    # underflows in linear space; both backends compute the mode posteriors in log space (the
    # filterpy reference recomputes them after filterpy's update), so they still agree to 1e-9.
    q=st.floats(1e-3, 1e3),
    r=st.floats(1e-5, 1e-1),
    p_stay=st.floats(0.5, 0.995),
    dt=st.sampled_from([DT, 0.01, 0.1]),
)
def test_fast_equals_filterpy(
    kind: str, n: int, seed: int, p_missing: float, gap: int, m: int, q: float, r: float,
    p_stay: float, dt: float,
) -> None:  # fmt: skip
    k = 2 if "Fusion" in kind else 1
    s = series(n, k, seed, p_missing, gap, dt, sigma=float(np.sqrt(r)))
    tf, tr = run_both(kind, s, m=m, q=q, r=r, p_stay=p_stay, dt=dt)
    assert_same(tf, tr)


@pytest.mark.parametrize("kind", KINDS)
def test_fast_equals_filterpy_on_a_long_run(kind: str) -> None:
    """5000 frames (about 3 minutes at 30 fps) with 20 % missing and a 100-frame gap."""
    k = 2 if "Fusion" in kind else 1
    s = series(5000, k, seed=2024, p_missing=0.2, gap=100)
    tf, tr = run_both(kind, s, m=3, q=1.0, r=4e-4, p_stay=0.95, dt=DT)
    assert_same(tf, tr)
    if tr.mode_probabilities is not None:
        # the modes really switch on this series, so the probabilities are exercised
        assert tr.mode_probabilities.max(axis=0).min() > 0.5


def _q(model: MotionModel) -> float:
    return Q_UNIT[model]


def _extended_precision_kalman(
    model: MotionModel, s: Series, q: float, r: float, m: int
) -> tuple[np.ndarray, np.ndarray]:
    """Filtered ψ and ψ̂[n+m] of a Kalman filter with the joint update, in 80-bit long double."""
    L = np.longdouble
    F = ref_F(model, DT).astype(L)
    Q = ref_Q(model, DT, q).astype(L)
    x = np.zeros(3, dtype=L)
    P = np.diag(np.asarray(KalmanConfig().p0, dtype=L))
    Fm = np.linalg.matrix_power(F.astype(np.float64), m).astype(L)
    now = np.empty(len(s), dtype=L)
    ahead = np.empty(len(s), dtype=L)
    eye = np.eye(3, dtype=L)
    for n, row in enumerate(s.z):
        x = F @ x
        P = F @ P @ F.T + Q
        ok = np.isfinite(row)
        if ok.any():
            H = np.zeros((int(ok.sum()), 3), dtype=L)
            H[:, 0] = 1
            R = np.eye(int(ok.sum()), dtype=L) * L(r)
            S = H @ P @ H.T + R
            if S.shape == (2, 2):  # the 2 x 2 inverse written out, in long double
                det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
                Si = np.array([[S[1, 1], -S[0, 1]], [-S[1, 0], S[0, 0]]], dtype=L) / det
            else:
                Si = 1 / S
            K = P @ H.T @ Si
            x = x + K @ (row[ok].astype(L) - H @ x)
            P = (eye - K @ H) @ P @ (eye - K @ H).T + K @ R @ K.T
        now[n] = x[0]
        ahead[n] = (Fm @ x)[0]
    return now, ahead


def _joint_filterpy(model: MotionModel, s: Series, q: float, r: float, m: int = 0) -> np.ndarray:
    """ψ̂[n+m] of filterpy's KalmanFilter with the joint two-row update (forecast by F^m)."""
    Fm = np.linalg.matrix_power(ref_F(model, DT), m)
    kf = KalmanFilter(dim_x=3, dim_z=2)
    kf.F = ref_F(model, DT)
    kf.Q = ref_Q(model, DT, q)
    kf.H = np.array([[1.0, 0, 0], [1.0, 0, 0]])
    kf.R = np.eye(2) * r
    kf.x = np.zeros((3, 1))
    kf.P = np.diag(KalmanConfig().p0)
    out = np.empty(len(s))
    for n, row in enumerate(s.z):
        kf.predict()
        ok = np.isfinite(row)
        if ok.all():
            kf.update(row.reshape(2, 1))
        elif ok.any():
            kf.update(row[ok].reshape(1, 1), R=kf.R[np.ix_(ok, ok)], H=kf.H[ok])
        out[n] = (Fm @ kf.x)[0, 0]
    return out


@pytest.mark.parametrize("model", [MotionModel.CV, MotionModel.CA])
def test_sequential_fusion_equals_the_joint_update(model: MotionModel) -> None:
    """Where S is well conditioned (gaps of at most 10 frames), filterpy's joint update."""
    s = series(3000, 2, seed=7, p_missing=0.2, gap=10)
    fast = make(f"KalmanFusion{model.name}", m=0, backend=Backend.FAST, q=1.0, r=4e-4,
                p_stay=0.95, dt=DT).predict_series(s)  # fmt: skip
    np.testing.assert_allclose(fast, _joint_filterpy(model, s, _q(model), 4e-4), rtol=0, atol=TOL)


def test_fusion_after_a_long_gap_matches_extended_precision() -> None:
    """After a 100-frame gap a CA filter has P00 ~ 10^2 rad² against R = 4e-4: the joint S has a
    condition number ~ 10^6. Both backends (sequential) stay within 1e-10 of an 80-bit joint
    update; filterpy's joint update in float64 is off by far more (3.6e-10 here, 5e-9 on other
    series)."""
    s = series(1500, 2, seed=2024, p_missing=0.2, gap=100, gap_at=700)
    kw = dict(m=3, q=1.0, r=4e-4, p_stay=0.95, dt=DT)
    _, exact = _extended_precision_kalman(MotionModel.CA, s, _q(MotionModel.CA), 4e-4, 3)
    worst = 0.0
    for backend in Backend:
        got = make("KalmanFusionCA", backend=backend, **kw).predict_series(s)
        worst = max(worst, float(np.max(np.abs(got - exact))))
    assert worst < 1e-10
    # why the reference is sequential: the joint float64 update is far less exact here
    joint = _joint_filterpy(MotionModel.CA, s, _q(MotionModel.CA), 4e-4, m=3)
    assert float(np.max(np.abs(joint - exact))) > 30 * worst


def test_fitted_predictors_agree_across_backends() -> None:
    """fit() learns the same parameters whatever the backend (it searches on the fast one)."""
    train = [series(400, 1, seed, 0.1, 30) for seed in (1, 2)]
    test = series(200, 1, 3, 0.1, 30)
    fast = IMMPredictor(lookahead=2).fit(train)
    ref = IMMPredictor(lookahead=2, backend=Backend.FILTERPY).fit(train)
    np.testing.assert_array_equal(fast.q_, ref.q_)
    np.testing.assert_array_equal(fast.transition_matrix_, ref.transition_matrix_)
    assert_same(fast.trace(test), ref.trace(test))


def test_a_mode_with_zero_predicted_probability_gets_no_weight() -> None:
    # m = 0: the forecast's mode probabilities are μ itself, and μ of the hold mode underflows to
    # 0 after a fast turn seen with a tiny r; the forecast must stay finite in both backends
    s = series(108, 2, 0, 0.0, 0, DT, sigma=float(np.sqrt(1e-5)))
    for backend in (Backend.FAST, Backend.FILTERPY):
        tr = make("IMMFusion", 0, backend, 0.001, 1e-5, 0.5, DT).trace(s)
        assert np.all(np.isfinite(tr.forecast)) and np.all(np.isfinite(tr.forecast_variance))
