"""Forecasts for a horizon in seconds (``forecast_at``, ``forecast_variance_at``,
``step(z, horizon)``, ``predict_series(series, horizons)``) of every filter, on both backends.

The expected values come from references derived here from each model's statement, not from the
code under test (F and Q from the continuous-time generators of tests/test_filter_references.py
and tests/test_damped.py, the chain's fractional power from its closed form or its generator):

* τ = m dt (m = 0 … 6): the m-step forecast and its variance of a filter with lookahead m, bit
  for bit, and k = m predictions of the reference matrices;
* fractional τ = (k + f) dt: ψ̂ = (expm(A τ) x)[0] and the variance of k reference predictions
  followed by one step of f dt with that step's own noise (HOLD and CA: f q, a random walk of ψ
  or ψ̈; CV and DAMPED: q Γ(f dt) Γ(f dt)ᵀ, the acceleration held over the shorter step); for a
  CV filter also the closed form written out by hand, ψ + τ ψ̇ and its variance;
* the IMM: c̄(τ) = μ M(τ/dt) with M(u) = Π + λ^u (I − Π) for a stay matrix, expm(u G) for a
  matrix made from a generator G, and (1 − f) M^k + f M^{k+1} where M has no generator (the
  fallback), each mode's mixed condition carried τ as above;
* fast and filterpy backends agree to 1e-9 at fractional τ (tests/test_estimators_equivalence.py's
  tolerance); the forecast and its variance are continuous in τ (within and across frames); a
  Kalman CV's variance does not decrease with τ; F(a) F(b) = F(a + b);
* ``predict_series(series, horizons)`` equals the ``step`` loop with the same horizons, bit for
  bit, and horizons = m dt equal no horizons; bad horizons are refused without touching the
  state.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm, fractional_matrix_power
from test_damped import ref_matrices, turns
from test_filter_references import kf_predict, ref_matrix_power

from estimators import (
    Backend,
    BasePredictor,
    IMMConfig,
    IMMFusion,
    IMMPredictor,
    KalmanConfig,
    KalmanFusion,
    KalmanPredictor,
    MotionModel,
    Persistence,
    Series,
)
from estimators._fast import Chain
from estimators._models import (
    ChainPower,
    chain_power,
    fraction_row,
    fraction_step,
    markov_fraction,
    process_noise,
    transition_matrix,
)
from estimators.interface import MAX_HORIZON

DT = 1.0 / 30.0
TOL = 1e-9
H, CV, CA, D = MotionModel.HOLD, MotionModel.CV, MotionModel.CA, MotionModel.DAMPED
Q = {H: 9e-6, CV: 25.0, CA: 1.0, D: 200.0}
TAU_D = 0.3  # the DAMPED model's time constant (s)

#: a generator with complex eigenvalues (a chain that drifts hold → move → accelerate → hold)
G_CYCLE = np.array([[-0.3, 0.25, 0.05], [0.05, -0.3, 0.25], [0.25, 0.05, -0.3]])
#: a user's chain that cycles so strongly that it has no generator (logm has a negative rate)
M_NO_GENERATOR = np.array([[0.5, 0.49, 0.01], [0.01, 0.5, 0.49], [0.49, 0.01, 0.5]])


def stay(n: int, p: float) -> np.ndarray:
    M = np.full((n, n), (1.0 - p) / (n - 1))
    np.fill_diagonal(M, p)
    return M


# -- the references --------------------------------------------------------------------------------
def split(tau: float, dt: float) -> tuple[int, float]:
    """τ/dt = k + f; within 1e-9 of a whole number it is that number (the documented rule)."""
    u = tau / dt
    if abs(u - round(u)) <= 1e-9:
        return round(u), 0.0
    return math.floor(u), u - math.floor(u)


def ref_fraction(mode: MotionModel, dt: float, f: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    """F and Q of a step of f dt from the models' statements (F from the generator over f dt):
    HOLD a random walk of ψ, q per frame (f q); CA a random walk of ψ̈ (f q, carried by the
    step); CV and DAMPED an acceleration of variance q held over the step."""
    F, Qh = ref_matrices(mode, f * dt, q, TAU_D)
    if mode is H:
        return F, f * ref_matrices(H, dt, q, TAU_D)[1]
    if mode is CA:
        return F, f * Qh
    return F, Qh


def ref_propagate(x, P, mode: MotionModel, dt: float, tau: float, q: float) -> tuple[float, float]:
    """ψ̂ and its variance τ seconds on: k predictions of the reference F, Q, then the fraction."""
    k, f = split(tau, dt)
    F, Qm = ref_matrices(mode, dt, q, TAU_D)
    for _ in range(k):
        x, P = kf_predict(x, P, F, Qm)
    if f:
        x, P = kf_predict(x, P, *ref_fraction(mode, dt, f, q))
    return float(x[0]), float(P[0, 0])


def ref_chain(M: np.ndarray, u: float, how: str) -> np.ndarray:
    """M(u) by a route of its own: the stay matrix's closed form, expm(u G), or the interpolation."""
    n = M.shape[0]
    if how == "stay":
        # M = Π + λ (I − Π), Π = 11ᵀ/n, λ = (n p − 1)/(n − 1): M^u = Π + λ^u (I − Π)
        lam = (n * M[0, 0] - 1.0) / (n - 1)
        Pi = np.full((n, n), 1.0 / n)
        return Pi + lam**u * (np.eye(n) - Pi)
    if how == "generator":
        return expm(u * G_CYCLE)
    k, f = split(u, 1.0)
    return (1.0 - f) * ref_matrix_power(M, k) + f * ref_matrix_power(M, k + 1)


def ref_imm(pred: IMMPredictor, tau: float, modes, qs, M: np.ndarray, how: str) -> tuple[float, float, np.ndarray]:
    """The IMM's forecast τ seconds on from its mode posteriors, with one interaction over τ."""
    mu, xs, Ps = pred.mode_probabilities, pred.mode_x, pred.mode_P
    Mu = ref_chain(M, tau / pred.dt, how)
    # c̄_j = Σ_i μ_i M(u)_ij;  ω_ij = M(u)_ij μ_i / c̄_j
    cm = mu @ Mu
    means, variances = np.zeros(len(modes)), np.zeros(len(modes))
    for j, (mode, q) in enumerate(zip(modes, qs)):
        w = Mu[:, j] * mu / cm[j]
        x0 = w @ xs
        d = xs - x0
        P0 = np.einsum("i,ijk->jk", w, Ps) + np.einsum("i,ij,ik->jk", w, d, d)
        means[j], variances[j] = ref_propagate(x0, P0, mode, pred.dt, tau, q)
    mean = float(cm @ means)
    return mean, float(cm @ (variances + (means - mean) ** 2)), cm


# -- the filters -----------------------------------------------------------------------------------
MODES3 = (H, CV, CA)
IMMS = {
    # name: (modes, transition or p_stay, how the reference forms M(u))
    "IMM": (MODES3, 0.95, "stay"),
    "IMMDamped": ((H, D), 0.9, "stay"),
    "IMMLowStay": (MODES3, 0.2, "interpolated"),  # p_stay < 1/3: an eigenvalue < 0, the fallback
    "IMMGenerator": (MODES3, expm(G_CYCLE), "generator"),  # complex eigenvalues, a generator
    "IMMNoGenerator": (MODES3, M_NO_GENERATOR, "interpolated"),  # a user's M without one
    "IMMFusion": (MODES3, 0.95, "stay"),
}
KALMANS = {"KalmanCV": CV, "KalmanCA": CA, "KalmanDAMPED": D, "KalmanHOLD": H, "KalmanFusionCV": CV}
KINDS = [*KALMANS, *IMMS, "KalmanRobustCV"]


def imm_matrix(kind: str) -> np.ndarray:
    modes, M, _ = IMMS[kind]
    return stay(len(modes), M) if isinstance(M, float) else np.asarray(M)


def make(kind: str, backend: Backend, m: int = 3, dt: float = DT):
    if kind in KALMANS or kind == "KalmanRobustCV":
        model = KALMANS.get(kind, CV)
        cfg = KalmanConfig(dt=dt, q=Q[model], tau=TAU_D, robust=3.0 if "Robust" in kind else None)
        cls = KalmanFusion if "Fusion" in kind else KalmanPredictor
        return cls(model, lookahead=m, backend=backend, config=cfg)
    modes, M, _ = IMMS[kind]
    chain = {"p_stay": M} if isinstance(M, float) else {"transition": tuple(map(tuple, M))}
    cfg = IMMConfig(modes=modes, q=tuple(Q[mode] for mode in modes), dt=dt, tau=TAU_D, **chain)
    cls = IMMFusion if "Fusion" in kind else IMMPredictor
    return cls(lookahead=m, backend=backend, config=cfg)


def data(kind: str, n: int = 60, seed: int = 3, dt: float = DT) -> Series:
    k = 2 if "Fusion" in kind else 1
    return turns(seed, n, k, dt, 0.02, 0.2, 12, 0.03)


def step_rows(s: Series) -> list:
    return s.z[:, 0].tolist() if s.n_streams == 1 else [list(row) for row in s.z]


# == τ = m dt is the m-step forecast =================================================================
@pytest.mark.parametrize("dt", [DT, 0.1])
@pytest.mark.parametrize("backend", list(Backend))
@pytest.mark.parametrize("kind", KINDS)
def test_whole_frames_give_the_m_step_forecast(kind: str, backend: Backend, dt: float) -> None:
    s = data(kind, n=30, dt=dt)
    pred = make(kind, backend, m=3, dt=dt)
    ahead = {m: make(kind, backend, m=m, dt=dt) for m in range(7)}
    fps = round(1.0 / dt)
    for n, z in enumerate(step_rows(s)):
        pred.step(z)
        for m, other in ahead.items():
            other.step(z)
            # bit for bit, however τ = m dt is formed: at 10 fps 3 / 10 is 2.9999999999999996
            # frames and 3 × 0.1 is 3.0000000000000004, a sum of m dt's differs again
            for tau in (m * dt, m / fps, sum([dt] * m)):
                got, var = pred.forecast_at(tau), pred.forecast_variance_at(tau)
                assert got == other.forecast, (kind, n, m, tau)
                assert var == other.forecast_variance, (kind, n, m, tau)


@pytest.mark.parametrize("backend", list(Backend))
@pytest.mark.parametrize("model", [H, CV, CA, D])
def test_kalman_whole_frames_equal_filterpy_predictions(model: MotionModel, backend: Backend) -> None:
    # the posterior carried m frames by filterpy's own predict with the generator's F and Q
    from filterpy.kalman import predict as filterpy_predict

    s = data("KalmanCV", n=30, seed=5)
    pred = make(f"Kalman{model.name}", backend)
    F, Qm = ref_matrices(model, DT, Q[model], TAU_D)
    for z in step_rows(s):
        pred.step(z)
        x, P = pred.x, pred.P
        for m in range(7):
            assert pred.forecast_at(m * DT) == pytest.approx(float(x[0]), abs=TOL)
            assert pred.forecast_variance_at(m * DT) == pytest.approx(float(P[0, 0]), rel=TOL, abs=TOL)
            x, P = filterpy_predict(x, P, F, Qm)


# == fractional horizons against the references =======================================================
TAUS = [0.0, 0.4 * DT, DT, 1.5 * DT, 2.25 * DT, 0.1, 0.137, 5.9 * DT, 0.5, 1.7]


@pytest.mark.parametrize("backend", list(Backend))
@pytest.mark.parametrize("kind", [*KALMANS, "KalmanRobustCV"])
def test_kalman_forecast_at_equals_the_reference(kind: str, backend: Backend) -> None:
    model = KALMANS.get(kind, CV)
    pred = make(kind, backend)
    s = data(kind, n=50, seed=7)
    for n, z in enumerate(step_rows(s)):
        pred.step(z)
        if n % 7:
            continue
        x, P = pred.x, pred.P
        for tau in TAUS:
            mean, var = ref_propagate(x, P, model, DT, tau, Q[model])
            # the mean is also (expm(A τ) x)[0] over the whole horizon (the semigroup)
            assert mean == pytest.approx(float((ref_matrices(model, tau, 1.0, TAU_D)[0] @ x)[0]), abs=1e-12)
            assert pred.forecast_at(tau) == pytest.approx(mean, abs=TOL), (kind, n, tau)
            assert pred.forecast_variance_at(tau) == pytest.approx(var, rel=TOL, abs=TOL), (kind, n, tau)


@pytest.mark.parametrize("backend", list(Backend))
def test_kalman_cv_by_hand(backend: Backend) -> None:
    # CV: ψ̂(τ) = ψ + τ ψ̇. The variance, written out: b P bᵀ with b = [1, τ], plus the noise of
    # each whole frame j = 1 … k, an acceleration of variance q held over it, which moves ψ by
    # dt²/2 + (τ − j dt) dt at τ, plus that of the last step of h = τ − k dt, (h²/2)².
    q = Q[CV]
    pred = make("KalmanCV", backend)
    for z in step_rows(data("KalmanCV", n=25, seed=11)):
        pred.step(z)
    x, P = pred.x, pred.P
    for tau in [0.01, 0.05, 0.1, 0.123, 0.2, 0.77]:
        k = math.floor(tau / DT)
        h = tau - k * DT
        b = np.array([1.0, tau, 0.0])
        var = b @ P @ b + q * sum((DT**2 / 2 + (tau - j * DT) * DT) ** 2 for j in range(1, k + 1)) + q * h**4 / 4
        assert pred.forecast_at(tau) == pytest.approx(x[0] + tau * x[1], abs=1e-12)
        assert pred.forecast_variance_at(tau) == pytest.approx(var, rel=1e-11)


@pytest.mark.parametrize("backend", list(Backend))
@pytest.mark.parametrize("kind", list(IMMS))
def test_imm_forecast_at_equals_the_reference(kind: str, backend: Backend) -> None:
    modes, _, how = IMMS[kind]
    M = imm_matrix(kind)
    pred = make(kind, backend)
    s = data(kind, n=45, seed=13)
    for n, z in enumerate(step_rows(s)):
        pred.step(z)
        if n % 11:
            continue
        for tau in TAUS:
            mean, var, cm = ref_imm(pred, tau, modes, [Q[mode] for mode in modes], M, how)
            assert pred.forecast_at(tau) == pytest.approx(mean, abs=TOL), (kind, n, tau)
            assert pred.forecast_variance_at(tau) == pytest.approx(var, rel=TOL, abs=TOL), (kind, n, tau)
            np.testing.assert_allclose(pred.forecast_mode_probabilities_at(tau), cm, rtol=0, atol=TOL)


@pytest.mark.parametrize("kind", KINDS)
def test_fast_and_filterpy_agree_at_fractional_horizons(kind: str) -> None:
    rng = np.random.default_rng(17)
    fast, ref = make(kind, Backend.FAST), make(kind, Backend.FILTERPY)
    s = data(kind, n=60, seed=19)
    taus = np.concatenate([rng.uniform(0.0, 0.3, 6), rng.uniform(0.3, 2.0, 2)])
    for n, z in enumerate(step_rows(s)):
        fast.step(z)
        ref.step(z)
        if n % 5:
            continue
        for tau in taus.tolist():
            assert fast.forecast_at(tau) == pytest.approx(ref.forecast_at(tau), abs=TOL), (kind, n, tau)
            v_fast, v_ref = fast.forecast_variance_at(tau), ref.forecast_variance_at(tau)
            assert v_fast == pytest.approx(v_ref, rel=TOL, abs=TOL), (kind, n, tau)
            if kind in IMMS:
                np.testing.assert_allclose(
                    fast.forecast_mode_probabilities_at(tau), ref.forecast_mode_probabilities_at(tau), atol=TOL
                )


# == continuity, monotone variance, the semigroup ======================================================
def close(a: float, b: float, rel: float = 1e-6) -> bool:
    return abs(a - b) <= rel * (1.0 + abs(b))


@pytest.mark.parametrize("backend", list(Backend))
@pytest.mark.parametrize("kind", KINDS)
def test_forecast_is_continuous_in_the_horizon(kind: str, backend: Backend) -> None:
    pred = make(kind, backend)
    s = data(kind, n=40, seed=23)
    eps = 1e-9  # s
    for n, z in enumerate(step_rows(s)):
        pred.step(z)
        if n % 13 != 5:
            continue
        for tau in [0.013, 1.5 * DT, 0.2, 0.61]:
            for g in (pred.forecast_at, pred.forecast_variance_at):
                assert close(g(tau + eps), g(tau)), (kind, n, tau, g.__name__)
        # across a whole frame: the left limit (k − 1 frames and a fraction → 1) and the right one
        # (k frames and a fraction → 0) both meet the k-frame value
        for k in (1, 2, 3, 6):
            for g in (pred.forecast_at, pred.forecast_variance_at):
                at = g(k * DT)
                assert close(g(k * DT - eps), at) and close(g(k * DT + eps), at), (kind, n, k, g.__name__)


@pytest.mark.parametrize("backend", list(Backend))
def test_kalman_cv_variance_never_decreases_with_the_horizon(backend: Backend) -> None:
    pred = make("KalmanCV", backend)
    grid = np.linspace(0.0, 0.6, 241)  # 4 points per frame at 30 fps, none on a frame
    for n, z in enumerate(step_rows(data("KalmanCV", n=40, seed=29))):
        pred.step(z)
        if n % 4:
            continue
        var = np.array([pred.forecast_variance_at(t) for t in grid.tolist()])
        assert np.all(np.diff(var) >= -1e-15 * var[1:]), n


@pytest.mark.parametrize("model", [H, CV, CA, D])
def test_transition_is_a_semigroup(model: MotionModel) -> None:
    rng = np.random.default_rng(31)
    d = model.dim
    for a, b in rng.uniform(0.0, 0.5, (20, 2)).tolist():
        Fa, Fb, Fab = (transition_matrix(model, t, TAU_D)[:d, :d] for t in (a, b, a + b))
        np.testing.assert_allclose(Fa @ Fb, Fab, rtol=0, atol=1e-14)
        # and it is the generator's exponential (the reference)
        np.testing.assert_allclose(Fab, ref_matrices(model, a + b, 1.0, TAU_D)[0][:d, :d], rtol=0, atol=1e-13)
    # the last, fractional step: F(f dt) F^k = F((k + f) dt); Q is 0 at f = 0 and Q at f = 1
    F = transition_matrix(model, DT, TAU_D)
    for k, f in [(0, 0.3), (2, 0.5), (5, 0.99)]:
        Ff, _ = fraction_step(model, DT, f, Q[model], TAU_D)
        np.testing.assert_allclose(
            (Ff @ np.linalg.matrix_power(F, k))[:d, :d],
            transition_matrix(model, (k + f) * DT, TAU_D)[:d, :d],
            rtol=0,
            atol=1e-14,
        )
    assert np.all(fraction_step(model, DT, 0.0, Q[model], TAU_D)[1] == 0.0)
    np.testing.assert_allclose(
        fraction_step(model, DT, 1.0, Q[model], TAU_D)[1], process_noise(model, DT, Q[model], TAU_D)
    )
    for f in (0.0, 0.25, 0.999, 1.0):  # the fast path's closed forms are the matrices' first row
        Ff, Qf = fraction_step(model, DT, f, Q[model], TAU_D)
        np.testing.assert_allclose(fraction_row(model, DT, f, Q[model], TAU_D), [*Ff[0], Qf[0, 0]], rtol=1e-14, atol=0)


# == the chain over a fraction of a frame ==============================================================
FRACTIONAL = [stay(2, 0.9), stay(3, 0.34), stay(3, 0.95), stay(4, 0.6), expm(G_CYCLE)]
NO_GENERATOR = [stay(3, 0.2), stay(2, 0.3), stay(3, 1.0 / 3.0), M_NO_GENERATOR]


@pytest.mark.parametrize("M", FRACTIONAL, ids=lambda M: f"{M.shape[0]}x{M[0, 0]:.3f}")
def test_fractional_chain_is_a_transition_matrix(M: np.ndarray) -> None:
    assert chain_power(M) is ChainPower.FRACTIONAL
    how = "generator" if M is FRACTIONAL[-1] else "stay"
    fast = Chain(M)
    for u in [0.0, 1e-6, 0.25, 0.5, 0.999, 1.0, 1.5, 3.7, 20.2]:
        k, f = split(u, 1.0)
        want = ref_chain(M, u, how)
        for got in (np.array(fast.at(k, f)), markov_fraction(M, k, f, ChainPower.FRACTIONAL)):
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
            assert np.all(got >= 0.0)
            np.testing.assert_allclose(got.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    # a whole number of frames is M^k itself, exactly
    for k in range(7):
        np.testing.assert_array_equal(np.array(fast.at(k, 0.0)), np.linalg.matrix_power(M, k))


@pytest.mark.parametrize("M", NO_GENERATOR, ids=lambda M: f"{M.shape[0]}x{M[0, 0]:.3f}")
def test_a_chain_without_a_generator_interpolates_between_whole_frames(M: np.ndarray) -> None:
    assert chain_power(M) is ChainPower.INTERPOLATED
    # the fractional power is no transition matrix here: a negative or a complex entry
    half = fractional_matrix_power(M, 0.5) if np.linalg.eigvals(M).real.min() > 0 else None
    if half is not None:
        assert np.abs(np.imag(half)).max() > 1e-6 or np.real(half).min() < -1e-6
    fast = Chain(M)
    for u in [0.25, 0.5, 0.999, 1.5, 3.7]:
        k, f = split(u, 1.0)
        want = (1.0 - f) * ref_matrix_power(M, k) + f * ref_matrix_power(M, k + 1)
        for got in (np.array(fast.at(k, f)), markov_fraction(M, k, f, ChainPower.INTERPOLATED)):
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-14)
            assert np.all(got >= 0.0)
            np.testing.assert_allclose(got.sum(axis=1), 1.0, rtol=0, atol=1e-12)


@pytest.mark.parametrize("kind", ["IMMLowStay", "IMMNoGenerator", "IMM"])
def test_imm_says_how_it_forms_the_fractional_chain(kind: str) -> None:
    want = ChainPower.FRACTIONAL if kind == "IMM" else ChainPower.INTERPOLATED
    assert make(kind, Backend.FAST).chain_power is want


# == step(z, horizon) and predict_series(series, horizons) =========================================
@pytest.mark.parametrize("backend", list(Backend))
@pytest.mark.parametrize("kind", KINDS)
def test_predict_series_with_horizons_equals_the_step_loop(kind: str, backend: Backend) -> None:
    rng = np.random.default_rng(37)
    s = data(kind, n=50, seed=41)
    horizons = rng.uniform(0.0, 0.4, len(s))
    horizons[::7] = 0.1  # a repeated value, a whole number of frames
    horizons[3::9] = 0.0
    pred = make(kind, backend)
    want = pred.predict_series(s, horizons)
    x, P = pred.x, pred.P
    pred.reset()
    got, variances = [], []
    for z, h in zip(step_rows(s), horizons.tolist()):
        got.append(pred.step(z, horizon=h))
        assert got[-1] == pred.forecast
        variances.append(pred.forecast_variance)
    np.testing.assert_array_equal(got, want)  # bit for bit
    tr = pred.trace(s, horizons)
    np.testing.assert_array_equal(tr.forecast, want)
    np.testing.assert_array_equal(tr.forecast_variance, variances)
    # the horizon changes the forecast, never the filter: the state is that of a run without
    plain = make(kind, backend)
    plain.predict_series(s)
    np.testing.assert_array_equal(plain.x, x)
    np.testing.assert_array_equal(plain.P, P)


@pytest.mark.parametrize("backend", list(Backend))
@pytest.mark.parametrize("kind", KINDS)
def test_horizons_of_the_lookahead_change_nothing(kind: str, backend: Backend) -> None:
    s = data(kind, n=40, seed=43)
    for m in (0, 3):
        pred = make(kind, backend, m=m)
        want = pred.predict_series(s)
        np.testing.assert_array_equal(pred.predict_series(s, np.full(len(s), m * DT)), want)
        np.testing.assert_array_equal(pred.predict_series(s, horizons=None), want)


def test_persistence_ignores_the_horizon() -> None:
    s = data("KalmanCV", n=40, seed=47)
    pred = Persistence(lookahead=3)
    want = pred.predict_series(s)
    np.testing.assert_array_equal(pred.predict_series(s, np.linspace(0.0, 2.0, len(s))), want)
    pred.reset()
    for z, w in zip(step_rows(s), want.tolist()):
        got = pred.step(z, horizon=0.37)
        assert got == w or (math.isnan(got) and math.isnan(w))
        assert pred.forecast_at(1.3) == got or math.isnan(got)
    with pytest.raises(NotImplementedError, match="variance"):
        pred.forecast_variance_at(0.1)


# == bad horizons ===================================================================================
BAD = [-0.01, -1e-300, math.nan, math.inf, -math.inf, MAX_HORIZON * 1.01, 1e308]


def same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


@pytest.mark.parametrize("kind", [*KINDS, "Persistence"])
def test_bad_horizons_are_refused_and_leave_the_state(kind: str) -> None:
    pred = Persistence(3) if kind == "Persistence" else make(kind, Backend.FAST)
    twin = Persistence(3) if kind == "Persistence" else make(kind, Backend.FAST)
    s = data(kind, n=20, seed=53)
    rows = step_rows(s)
    for z in rows:
        for bad in BAD:
            with pytest.raises(ValueError, match=pred.name):
                pred.step(z, horizon=bad)
            with pytest.raises(ValueError, match=pred.name):
                pred.forecast_at(bad)
        for bad in ("0.1", True, [0.1, 0.2], b"x"):
            with pytest.raises(TypeError, match=pred.name):
                pred.step(z, horizon=bad)
        # the refused calls left nothing behind: the answers are the twin's
        assert same(pred.step(z, horizon=0.05), twin.step(z, horizon=0.05))
        assert same(pred.forecast_at(0.2), twin.forecast_at(0.2))
    n = len(s)
    for bad in [np.full(n - 1, 0.1), np.full(n + 1, 0.1), np.full((n, 1), 0.1), np.full(n, 0.1)[0], "abc"]:
        with pytest.raises(ValueError, match=rf"{pred.name}: horizons must"):
            pred.predict_series(s, bad)
    for value in BAD:
        horizons = np.full(n, 0.1)
        horizons[n // 2] = value
        with pytest.raises(ValueError, match=rf"{pred.name}: horizons\[{n // 2}\]"):
            pred.predict_series(s, horizons)


def test_a_predictor_without_horizons_says_so() -> None:
    class Fixed(BasePredictor):
        name = "Fixed"

        def _reset(self) -> None:
            pass

        def _step(self, z):
            return 0.0

    pred = Fixed()
    s = data("KalmanCV", n=5)
    assert pred.step(0.1) == 0.0 and pred.predict_series(s).shape == (5,)
    for call in (lambda: pred.step(0.1, horizon=0.1), lambda: pred.predict_series(s, np.zeros(5)),
                 lambda: pred.forecast_at(0.1), lambda: pred.forecast_variance_at(0.1)):  # fmt: skip
        with pytest.raises(NotImplementedError, match="Fixed.*takes_horizon"):
            call()


def test_a_long_horizon_stays_finite_and_matches_the_table() -> None:
    # beyond the fast path's table (1024 frames) F^k and Q_k come from repeated squaring
    fast, ref = make("KalmanCA", Backend.FAST), make("KalmanCA", Backend.FILTERPY)
    for z in step_rows(data("KalmanCV", n=20, seed=59)):
        fast.step(z)
        ref.step(z)
    for tau in (1023.5 * DT, 1024 * DT, 1500.25 * DT, 40.0):
        assert fast.forecast_at(tau) == pytest.approx(ref.forecast_at(tau), rel=1e-9, abs=TOL)
        assert fast.forecast_variance_at(tau) == pytest.approx(ref.forecast_variance_at(tau), rel=1e-9)
    assert math.isfinite(fast.forecast_variance_at(MAX_HORIZON))
