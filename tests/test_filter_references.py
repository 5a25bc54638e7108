"""The filter mathematics against references derived here, independently of the code under test.

What this file proves, for both backends (``Backend.FAST`` and ``Backend.FILTERPY``, which share the
project's F, Q and mode chain, so their agreement alone cannot catch a wrong term in either):

1. ``transition_matrix`` is the matrix exponential of each motion model's continuous-time
   generator, ``process_noise`` is q Γ Γᵀ with Γ integrated from that generator, and
   ``forecast_row`` / ``markov_power`` are the m-step powers and noise sums they promise;
2. ``KalmanPredictor`` and ``IMMPredictor`` / ``IMMFusion`` give, frame by frame, the forecasts,
   forecast variances, NIS, log-likelihoods, mode probabilities and states of a plain-numpy
   Kalman filter and a plain-numpy IMM (Bar-Shalom, Li & Kirubarajan 2001, §11.6.6) written below;
3. ``KalmanFusion``'s NIS and log-likelihood are those of one joint Gaussian update of both
   streams (a 2-D innovation; 1-D where one stream is missing; none where both are).

How the references are derived (from the ``estimators._models`` docstring, not from its code):

* State [ψ, ψ̇, ψ̈]. A model of dimension d (HOLD 1, CV 2, CA 3) moves its leading d entries by
  the nilpotent shift generator A_d (dx/dt = A_d x: ψ' = ψ̇, ψ̇' = ψ̈) and resets the others to
  0, so F = blockdiag(expm(A_d dt), 0) (``scipy.linalg.expm``).
* Q = q Γ Γᵀ (BLK 2001 §6.3), Γ the response of the state to one frame's noise:
  HOLD: a random walk on ψ, Γ = e₀ (q in rad² per frame);
  CV: an acceleration held constant over the frame, Γ = ∫₀^dt expm(A₂ s) e₁ ds, integrated by
  ``scipy.integrate.quad_vec`` (and cross-checked with Van Loan's block exponential);
  CA: an increment of ψ̈ entering at the start of the frame and carried by the frame's own
  dynamics, Γ = expm(A₃ dt) e₂.
* The m-step forecast is m predictions x ← F x, P ← F P Fᵀ + Q; the mode chain's m-step
  transition is the product M·M·…·M, with M[i, j] = P(mode i → mode j), rows summing to 1.
* Updates are the textbook Kalman update with H rows [1, 0, 0] and a diagonal R, in float64 numpy
  matrices (``np.linalg.solve``, ``slogdet``), the joint update over all finite streams at once.

Tolerances: 1e-13 … 1e-12 on the closed-form matrices (exact polynomials of dt, evaluated by
expm's Padé approximant and by quadrature to a few ulp); 1e-9 on filter outputs, relative where
they are large (variances and log-likelihoods reach 10² … 10⁴ where the prior is wide). Rounding
differs only by the order of operations, so agreement is ~1e-13 in practice; 1e-9 leaves room for
the sequential-versus-joint update of two streams, whose S can have a condition number ~10⁴ here.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad_vec
from scipy.linalg import expm
from scipy.special import logsumexp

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
from estimators._models import forecast_row, markov_power, process_noise, transition_matrix

DTS = [1.0 / 30.0, 1.0 / 60.0, 0.1, 0.5]
MODELS = [MotionModel.HOLD, MotionModel.CV, MotionModel.CA]
# filter outputs: see the module docstring
TOL = 1e-9
DIM = {MotionModel.HOLD: 1, MotionModel.CV: 2, MotionModel.CA: 3}


# -- the independent derivation of F, Q and the mode chain -----------------------------------------
def generator(d: int) -> np.ndarray:
    """A_d, the (d, d) nilpotent shift: d/dt [ψ, ψ̇, ψ̈][:d] = A_d [ψ, ψ̇, ψ̈][:d]."""
    A = np.zeros((d, d))
    for i in range(d - 1):
        A[i, i + 1] = 1.0
    return A


def embed(block: np.ndarray) -> np.ndarray:
    """A (d, d) block as the leading block of a (3, 3) zero matrix (the reset derivatives)."""
    out = np.zeros((3, 3))
    d = block.shape[0]
    out[:d, :d] = block
    return out


@functools.cache
def _ref_f(model: MotionModel, dt: float) -> np.ndarray:
    # F = blockdiag(expm(A_d dt), 0)
    return embed(expm(generator(DIM[model]) * dt))


def ref_F(model: MotionModel, dt: float) -> np.ndarray:
    """F of ``model`` over dt (s) from the generator, shape (3, 3)."""
    return _ref_f(model, float(dt)).copy()


@functools.cache
def _ref_gamma(model: MotionModel, dt: float) -> np.ndarray:
    d = DIM[model]
    A = generator(d)
    if model is MotionModel.HOLD:
        # a random walk: the frame's noise is added to ψ itself
        g = np.array([1.0])
    elif model is MotionModel.CV:
        # Γ = ∫₀^dt expm(A s) b ds, b = e₁: a constant acceleration over the frame acting on [ψ, ψ̇]
        b = np.array([0.0, 1.0])
        g, _ = quad_vec(lambda s: expm(A * s) @ b, 0.0, dt, epsabs=0.0, epsrel=1e-14)
    else:
        # Γ = expm(A dt) b, b = e₂: the frame's increment of ψ̈, carried through the frame
        g = expm(A * dt) @ np.array([0.0, 0.0, 1.0])
    out = np.zeros(3)
    out[:d] = g
    return out


def ref_gamma(model: MotionModel, dt: float) -> np.ndarray:
    """Γ of ``model`` over dt, shape (3,) (zero outside the model's block)."""
    return _ref_gamma(model, float(dt)).copy()


def ref_Q(model: MotionModel, dt: float, q: float) -> np.ndarray:
    """Q = q Γ Γᵀ, shape (3, 3)."""
    g = ref_gamma(model, dt)
    return q * np.outer(g, g)


def ref_matrix_power(M: np.ndarray, m: int) -> np.ndarray:
    """M^m as the product M M … M (m factors; the identity for m = 0)."""
    out = np.eye(M.shape[0])
    for _ in range(m):
        out = out @ M
    return out


def ref_noise_sum(F: np.ndarray, Q: np.ndarray, m: int) -> np.ndarray:
    """Σ_{k=0}^{m-1} F^k Q F^kᵀ, the process noise accumulated over m predictions."""
    total = np.zeros_like(Q)
    for k in range(m):
        Fk = ref_matrix_power(F, k)
        total += Fk @ Q @ Fk.T
    return total


def stay_M(n: int, p_stay: float) -> np.ndarray:
    """IMMConfig.p_stay as a matrix: p_stay on the diagonal, the rest shared equally by the others."""
    M = np.full((n, n), (1.0 - p_stay) / (n - 1))
    M[np.diag_indices(n)] = p_stay
    return M


# -- plain numpy filters ---------------------------------------------------------------------------
def kf_predict(x: np.ndarray, P: np.ndarray, F: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # x = F x;  P = F P Fᵀ + Q
    return F @ x, F @ P @ F.T + Q


def kf_update(
    x: np.ndarray, P: np.ndarray, z: np.ndarray, r: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """The joint update with every finite entry of z (each measures ψ; noise variances r).

    Returns x, P, NIS and log-likelihood (NaN, NaN and x, P unchanged when nothing is finite).
    """
    ok = np.isfinite(z)
    if not ok.any():
        return x, P, np.nan, np.nan
    k = int(ok.sum())
    H = np.zeros((k, 3))  # (k, 3)
    H[:, 0] = 1.0
    R = np.diag(r[ok])  # (k, k)
    # ν = z − H x
    nu = z[ok] - H @ x
    # S = H P Hᵀ + R
    S = H @ P @ H.T + R
    # K = P Hᵀ S⁻¹
    K = np.linalg.solve(S, H @ P).T  # (3, k); S and P are symmetric
    x = x + K @ nu
    # P = (I − K H) P (I − K H)ᵀ + K R Kᵀ (Joseph: symmetric positive semi-definite under rounding)
    IKH = np.eye(3) - K @ H
    P = IKH @ P @ IKH.T + K @ R @ K.T
    # NIS = νᵀ S⁻¹ ν
    nis = float(nu @ np.linalg.solve(S, nu))
    # log N(ν; 0, S) = −½ (νᵀ S⁻¹ ν + log det(2π S))
    _, logdet = np.linalg.slogdet(2.0 * np.pi * S)
    return x, P, nis, -0.5 * (nis + logdet)


def kf_forecast(x: np.ndarray, P: np.ndarray, F: np.ndarray, Q: np.ndarray, m: int) -> tuple[float, float]:
    """ψ̂ m frames ahead and its variance: m predictions from (x, P)."""
    for _ in range(m):
        x, P = kf_predict(x, P, F, Q)
    return float(x[0]), float(P[0, 0])


def reference_kalman(
    model: MotionModel, z: np.ndarray, dt: float, q: float, r: np.ndarray, p0: np.ndarray, m: int
) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """Per-frame forecast, variance, NIS and log-likelihood of a plain Kalman filter over z (N, k);
    the last posterior x (3,), P (3, 3)."""
    F, Q = ref_F(model, dt), ref_Q(model, dt, q)
    x, P = np.zeros(3), np.diag(p0)
    out = {name: np.empty(len(z)) for name in ("forecast", "forecast_variance", "nis", "log_likelihood")}
    for n, row in enumerate(z):
        x, P = kf_predict(x, P, F, Q)
        x, P, out["nis"][n], out["log_likelihood"][n] = kf_update(x, P, row, r)
        out["forecast"][n], out["forecast_variance"][n] = kf_forecast(x, P, F, Q, m)
    return out, x, P


class ReferenceIMM:
    """The IMM cycle of Bar-Shalom, Li & Kirubarajan (2001, §11.6.6) in plain numpy.

    Parameters: Fs, Qs (r, 3, 3) each mode's model; M (r, r) with M[i, j] = P(i → j); R noise
    variances (k,); p0 (3,) prior variances of every mode; mu0 (r,); m the forecast lookahead.
    """

    def __init__(self, Fs, Qs, M, r, p0, mu0, m) -> None:
        self.Fs, self.Qs = [np.asarray(F) for F in Fs], [np.asarray(Q) for Q in Qs]
        self.M = np.asarray(M, dtype=np.float64)
        self.Mm = ref_matrix_power(self.M, m)
        self.r = np.asarray(r, dtype=np.float64)
        self.m = m
        n = len(self.Fs)
        self.xs = np.zeros((n, 3))  # (r, 3)
        self.Ps = np.repeat(np.diag(np.asarray(p0, dtype=np.float64))[None], n, axis=0)  # (r, 3, 3)
        self.mu = np.asarray(mu0, dtype=np.float64) / np.sum(mu0)
        self.log_likelihood = np.nan

    @staticmethod
    def _mix(w: np.ndarray, xs: np.ndarray, Ps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # x0 = Σ_i w_i x_i;  P0 = Σ_i w_i (P_i + (x_i − x0)(x_i − x0)ᵀ)
        x0 = w @ xs
        d = xs - x0  # (r, 3)
        P0 = np.einsum("i,ijk->jk", w, Ps) + np.einsum("i,ij,ik->jk", w, d, d)
        return x0, P0

    def step(self, z: np.ndarray) -> None:
        n = len(self.Fs)
        # c̄_j = Σ_i μ_i M_ij, the predicted mode probabilities
        cbar = self.mu @ self.M
        # ω_ij = M_ij μ_i / c̄_j, P(mode i at n−1 | mode j at n)
        omega = self.M * self.mu[:, None] / cbar[None, :]
        xs, Ps, lls = np.empty((n, 3)), np.empty((n, 3, 3)), np.empty(n)
        for j in range(n):
            x0, P0 = self._mix(omega[:, j], self.xs, self.Ps)
            x, P = kf_predict(x0, P0, self.Fs[j], self.Qs[j])
            xs[j], Ps[j], _, lls[j] = kf_update(x, P, z, self.r)
        self.xs, self.Ps = xs, Ps
        if not np.isfinite(z).any():
            # nothing observed: μ = c̄
            self.mu = cbar
            self.log_likelihood = np.nan
            return
        # μ_j = c̄_j L_j / Σ_k c̄_k L_k, in logs (L_j itself may underflow)
        log_post = np.log(cbar) + lls
        # log p(z | past) = log Σ_j c̄_j L_j
        self.log_likelihood = float(logsumexp(log_post))
        self.mu = np.exp(log_post - self.log_likelihood)

    def combined(self) -> tuple[np.ndarray, np.ndarray]:
        """x = Σ_j μ_j x_j, P = Σ_j μ_j (P_j + d_j d_jᵀ)."""
        return self._mix(self.mu, self.xs, self.Ps)

    def forecast(self) -> tuple[float, float, np.ndarray]:
        """ψ̂[n + m], its variance and c̄ᵐ (imm.py: one interaction over m frames with Mᵐ)."""
        # c̄ᵐ_j = Σ_i μ_i Mᵐ_ij
        cm = self.mu @ self.Mm
        means, variances = np.zeros(len(cm)), np.zeros(len(cm))
        for j in range(len(cm)):
            if cm[j] == 0.0:  # μ underflow: the mode has no weight
                continue
            # ωᵐ_ij = Mᵐ_ij μ_i / c̄ᵐ_j, then mode j's model over m frames
            x0, P0 = self._mix(self.Mm[:, j] * self.mu / cm[j], self.xs, self.Ps)
            means[j], variances[j] = kf_forecast(x0, P0, self.Fs[j], self.Qs[j], self.m)
        # ψ̂ = Σ_j c̄ᵐ_j ψ̂_j;  var = Σ_j c̄ᵐ_j (var_j + (ψ̂_j − ψ̂)²)
        mean = float(cm @ means)
        return mean, float(cm @ (variances + (means - mean) ** 2)), cm


# -- data ------------------------------------------------------------------------------------------
def random_series(
    seed: int, n: int, k: int, dt: float, sigma: float, p_missing: float, gap: int, one_missing: float = 0.0
) -> Series:
    """ψ holding, turning and accelerating within ±1.2 rad, seen by k streams with noise ~sigma
    (× 0.5 … 2 per stream); frames missing at random in every stream at once (p_missing), in one
    stream only (one_missing, k = 2) and in a gap of ``gap`` frames."""
    rng = np.random.default_rng(seed)
    vel = np.zeros(n)
    for i in range(1, n):
        # a damped rate with bursts of acceleration (rad/s², rad/s)
        kick = rng.normal(0.0, 15.0) if rng.random() < 0.2 else 0.0
        vel[i] = 0.97 * vel[i - 1] + kick * dt
    psi = 1.2 * np.tanh(np.cumsum(vel) * dt)
    z = psi[:, None] + rng.normal(0.0, sigma, (n, k)) * rng.uniform(0.5, 2.0, k)  # (N, k)
    z[rng.random(n) < p_missing] = np.nan
    if k == 2:
        one = rng.random(n) < one_missing
        z[one, rng.integers(0, 2, int(one.sum()))] = np.nan
    if gap and n > 2:
        start = int(rng.integers(0, n - 1))
        z[start : start + gap] = np.nan
    return Series(t=np.arange(n) * dt, z=z, streams=("vis", "kin")[:k], psi=psi)


def random_transition(rng: np.random.Generator, n: int) -> np.ndarray:
    """An asymmetric (n, n) transition matrix, rows summing to 1, every entry >= 0.01."""
    M = rng.uniform(0.05, 1.0, (n, n)) + np.diag(rng.uniform(2.0, 8.0, n))
    M /= M.sum(axis=1, keepdims=True)
    return M


def assert_close(got: np.ndarray, want: np.ndarray, what: str, rtol: float = TOL, atol: float = TOL) -> None:
    got, want = np.asarray(got, dtype=np.float64), np.asarray(want, dtype=np.float64)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want), err_msg=f"{what}: NaN pattern")
    np.testing.assert_allclose(got, want, rtol=rtol, atol=atol, err_msg=what)


# == 1. F, Q, the m-step forecast and the mode chain ================================================
def test_the_reference_reproduces_the_documented_table() -> None:
    """The derivation itself: expm of the generators gives the polynomials of the module table, and
    quad_vec's Γ equals Van Loan's block exponential expm([[A, b], [0, 0]] dt)[:d, d]."""
    dt = 0.1
    np.testing.assert_allclose(ref_F(MotionModel.HOLD, dt), np.diag([1.0, 0.0, 0.0]), rtol=0, atol=1e-15)
    want_cv = np.array([[1.0, dt, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(ref_F(MotionModel.CV, dt), want_cv, rtol=0, atol=1e-15)
    want_ca = np.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(ref_F(MotionModel.CA, dt), want_ca, rtol=0, atol=1e-15)
    A = generator(2)
    block = np.zeros((3, 3))
    block[:2, :2] = A
    block[1, 2] = 1.0  # b = e₁
    van_loan = expm(block * dt)[:2, 2]
    np.testing.assert_allclose(ref_gamma(MotionModel.CV, dt)[:2], van_loan, rtol=1e-13, atol=0)
    np.testing.assert_allclose(ref_gamma(MotionModel.CV, dt)[:2], [dt * dt / 2, dt], rtol=1e-13, atol=0)


@pytest.mark.parametrize("dt", DTS)
@pytest.mark.parametrize("model", MODELS)
def test_transition_matrix_is_the_exponential_of_the_generator(model: MotionModel, dt: float) -> None:
    F = transition_matrix(model, dt)
    want = ref_F(model, dt)
    # entries are 1, dt and dt²/2: expm's Padé approximant is exact to a few ulp of 1
    np.testing.assert_allclose(F, want, rtol=1e-13, atol=1e-15)
    # the unused derivatives are exactly 0 after a prediction
    np.testing.assert_array_equal(F == 0.0, want == 0.0)
    # the predictor reports the same F
    kp = KalmanPredictor(model, config=KalmanConfig(dt=dt, q=1.0))
    np.testing.assert_allclose(kp.F, want, rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("q", [1e-5, 1.0, 30.0])
@pytest.mark.parametrize("dt", DTS)
@pytest.mark.parametrize("model", MODELS)
def test_process_noise_is_q_gamma_gamma_transposed(model: MotionModel, dt: float, q: float) -> None:
    Q = process_noise(model, dt, q)
    want = ref_Q(model, dt, q)
    # q Γ Γᵀ with Γ from quadrature (relative 1e-14) or expm: 1e-12 relative, nothing below 1e-300
    np.testing.assert_allclose(Q, want, rtol=1e-12, atol=1e-300)
    np.testing.assert_array_equal(Q == 0.0, want == 0.0)
    np.testing.assert_array_equal(Q, Q.T)
    kp = KalmanPredictor(model, config=KalmanConfig(dt=dt, q=q))
    np.testing.assert_allclose(kp.Q, want, rtol=1e-12, atol=1e-300)


@pytest.mark.parametrize("m", [0, 1, 2, 5, 10])
@pytest.mark.parametrize("dt", DTS)
@pytest.mark.parametrize("model", MODELS)
def test_forecast_row_is_the_m_step_exponential_and_noise_sum(model: MotionModel, dt: float, m: int) -> None:
    q = 2.0
    # ψ̂ m frames ahead = first row of expm(A m dt) (the identity for m = 0; HOLD: ψ stays)
    if m == 0:
        want_a = np.array([1.0, 0.0, 0.0])
    else:
        want_a = embed(expm(generator(DIM[model]) * m * dt))[0]
    # q_m = (Σ_{k<m} F^k Q F^kᵀ)[0, 0]
    want_qm = ref_noise_sum(ref_F(model, dt), ref_Q(model, dt, q), m)[0, 0]
    # the m-step exponential equals the m-th power of the one-frame F (the reference's own check)
    np.testing.assert_allclose(ref_matrix_power(ref_F(model, dt), m)[0], want_a, rtol=1e-12, atol=1e-15)
    for F, Q in (
        (transition_matrix(model, dt), process_noise(model, dt, q)),  # the project's matrices
        (ref_F(model, dt), ref_Q(model, dt, q)),  # forecast_row alone
    ):
        a, qm = forecast_row(F, Q, m)
        # a: polynomials in m dt, up to (10 × 0.5)²/2 = 12.5; q_m up to ~10⁴: 1e-12 relative
        np.testing.assert_allclose(a, want_a, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(qm, want_qm, rtol=1e-12, atol=1e-300)


@pytest.mark.parametrize("m", [0, 1, 2, 5, 10])
def test_markov_power_is_the_m_step_chain(m: int) -> None:
    M = random_transition(np.random.default_rng(3), 3)
    Mm = markov_power(M, m)
    np.testing.assert_allclose(Mm, ref_matrix_power(M, m), rtol=1e-13, atol=1e-15)
    # rows of P(i → j in m frames) still sum to 1
    np.testing.assert_allclose(Mm.sum(axis=1), 1.0, rtol=0, atol=1e-13)


# == 2. Kalman and IMM predictors against plain numpy filters =======================================
def kalman_trace_against_reference(model, backend, s, dt, q, r, p0, m, cls) -> None:
    pred = cls(model, lookahead=m, backend=backend, config=KalmanConfig(dt=dt, q=q, r=tuple(r), p0=tuple(p0)))
    tr = pred.trace(s)
    want, x, P = reference_kalman(model, s.z, dt, q, np.asarray(r), np.asarray(p0), m)
    assert_close(tr.forecast, want["forecast"], "forecast")
    assert_close(tr.forecast_variance, want["forecast_variance"], "forecast variance")
    assert_close(tr.nis, want["nis"], "NIS")
    assert_close(tr.log_likelihood, want["log_likelihood"], "log-likelihood")
    assert_close(pred.x, x, "x")
    assert_close(pred.P, P, "P")


@pytest.mark.parametrize("backend", list(Backend))
@pytest.mark.parametrize("model", MODELS)
@settings(max_examples=12, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(1, 100),
    m=st.integers(0, 10),
    dt=st.sampled_from(DTS),
    log_q=st.floats(-2.0, 2.0),
    r=st.floats(1e-4, 1e-1),
    p0=st.tuples(st.floats(0.1, 10.0), st.floats(0.1, 10.0), st.floats(1.0, 300.0)),
    p_missing=st.sampled_from([0.0, 0.3, 0.8]),
    gap=st.integers(0, 30),
)
def test_kalman_predictor_equals_a_plain_kalman_filter(
    model: MotionModel, backend: Backend, seed: int, n: int, m: int, dt: float, log_q: float,
    r: float, p0: tuple[float, float, float], p_missing: float, gap: int,
) -> None:  # fmt: skip
    q = {MotionModel.HOLD: 1e-5, MotionModel.CV: 25.0, MotionModel.CA: 1.0}[model] * 10.0**log_q
    s = random_series(seed, n, 1, dt, float(np.sqrt(r)), p_missing, gap)
    kalman_trace_against_reference(model, backend, s, dt, q, [r], p0, m, KalmanPredictor)


MODE_SETS = [
    (MotionModel.HOLD, MotionModel.CV, MotionModel.CA),
    (MotionModel.CA, MotionModel.HOLD, MotionModel.CV),
    (MotionModel.HOLD, MotionModel.CV),
    (MotionModel.CV, MotionModel.CA),
    (MotionModel.CV, MotionModel.CV, MotionModel.HOLD),
]
BASE_Q = {MotionModel.HOLD: 1e-5, MotionModel.CV: 25.0, MotionModel.CA: 1.0}


def imm_against_reference(cfg: IMMConfig, M: np.ndarray, s: Series, m: int, backend: Backend) -> None:
    """Every per-frame output of IMMPredictor / IMMFusion (k = 1 / 2 streams) and its final state
    against ``ReferenceIMM`` built from the reference F and Q of the config's modes and M."""
    k = s.n_streams
    cls = IMMFusion if k == 2 else IMMPredictor
    pred = cls(lookahead=m, backend=backend, config=cfg)
    # the matrix the predictor runs with: the one given, or the one p_stay describes
    np.testing.assert_allclose(pred.M, M, rtol=0, atol=1e-15)
    tr = pred.trace(s)
    r = np.broadcast_to(np.asarray(cfg.r, dtype=np.float64), (k,))
    mu0 = cfg.mu0 if cfg.mu0 is not None else np.full(len(cfg.modes), 1.0 / len(cfg.modes))
    ref = ReferenceIMM(
        [ref_F(mode, cfg.dt) for mode in cfg.modes],
        [ref_Q(mode, cfg.dt, q) for mode, q in zip(cfg.modes, cfg.q)],
        M, r, cfg.p0, mu0, m,
    )  # fmt: skip
    n = len(s)
    want = {name: np.empty(n) for name in ("forecast", "forecast_variance", "log_likelihood")}
    mus = np.empty((n, len(cfg.modes)))
    for i, row in enumerate(s.z):
        ref.step(row)
        want["forecast"][i], want["forecast_variance"][i], cm = ref.forecast()
        want["log_likelihood"][i] = ref.log_likelihood
        mus[i] = ref.mu
    assert_close(tr.forecast, want["forecast"], "forecast")
    assert_close(tr.forecast_variance, want["forecast_variance"], "forecast variance")
    assert_close(tr.log_likelihood, want["log_likelihood"], "log-likelihood")
    # probabilities in [0, 1]: absolute
    assert_close(tr.mode_probabilities, mus, "mode probabilities", rtol=0)
    assert_close(pred.forecast_mode_probabilities, cm, "forecast mode probabilities", rtol=0)
    x, P = ref.combined()
    assert_close(pred.x, x, "combined x")
    assert_close(pred.P, P, "combined P")
    assert_close(pred.mode_x, ref.xs, "mode x")
    assert_close(pred.mode_P, ref.Ps, "mode P")


@pytest.mark.parametrize("k", [1, 2])
@pytest.mark.parametrize("backend", list(Backend))
@settings(max_examples=12, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    modes=st.sampled_from(MODE_SETS),
    n=st.integers(1, 90),
    m=st.integers(0, 10),
    dt=st.sampled_from(DTS[:3]),
    log_q=st.floats(-1.5, 1.5),
    r=st.floats(1e-4, 1e-2),
    p_missing=st.sampled_from([0.0, 0.3, 0.8]),
    gap=st.integers(0, 15),
)
def test_imm_equals_a_plain_imm(
    backend: Backend, k: int, seed: int, modes: tuple[MotionModel, ...], n: int, m: int, dt: float,
    log_q: float, r: float, p_missing: float, gap: int,
) -> None:  # fmt: skip
    """An asymmetric M (its transpose would give other μ), random μ0, q, R per stream and p0."""
    rng = np.random.default_rng(seed)
    M = random_transition(rng, len(modes))
    cfg = IMMConfig(
        modes=modes,
        q=tuple(BASE_Q[mode] * 10.0 ** (log_q + rng.uniform(-0.5, 0.5)) for mode in modes),
        r=tuple(r * rng.uniform(0.5, 2.0, k)),
        transition=tuple(tuple(row) for row in M),
        mu0=tuple(rng.dirichlet(np.ones(len(modes))) + 0.01),
        dt=dt,
        p0=(float(rng.uniform(0.1, 2.0)), float(rng.uniform(0.5, 5.0)), float(rng.uniform(5.0, 200.0))),
    )
    s = random_series(seed, n, k, dt, float(np.sqrt(r)), p_missing, gap, one_missing=0.2)
    imm_against_reference(cfg, M, s, m, backend)


@pytest.mark.parametrize("backend", list(Backend))
def test_imm_with_p_stay_on_a_long_series(backend: Backend) -> None:
    """400 frames with gaps and one missing stream: the modes switch, and p_stay builds M."""
    modes = (MotionModel.HOLD, MotionModel.CV, MotionModel.CA)
    cfg = IMMConfig(modes=modes, q=(9e-6, 25.0, 1.0), r=(4e-4, 1e-3), p_stay=0.9, dt=1.0 / 30.0)
    s = random_series(11, 400, 2, cfg.dt, 0.02, 0.1, 12, one_missing=0.2)
    imm_against_reference(cfg, stay_M(3, 0.9), s, 4, backend)
    mus = IMMFusion(lookahead=4, backend=backend, config=cfg).mode_probabilities_series(s)
    # the test exercises mode switching: each mode leads somewhere
    assert (np.bincount(mus.argmax(axis=1), minlength=3) > 0).all()


# == 3. Fusion: NIS and log-likelihood of the joint update ==========================================
@pytest.mark.parametrize("backend", list(Backend))
@pytest.mark.parametrize("model", [MotionModel.CV, MotionModel.CA])
@settings(max_examples=15, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(2, 100),
    m=st.integers(0, 6),
    log_q=st.floats(-1.5, 1.5),
    r1=st.floats(1e-4, 1e-2),
    r2=st.floats(1e-4, 1e-2),
    p_missing=st.sampled_from([0.0, 0.2]),
    one_missing=st.sampled_from([0.0, 0.3, 0.7]),
    gap=st.integers(0, 10),
)
def test_kalman_fusion_equals_the_joint_gaussian_update(
    model: MotionModel, backend: Backend, seed: int, n: int, m: int, log_q: float, r1: float, r2: float,
    p_missing: float, one_missing: float, gap: int,
) -> None:  # fmt: skip
    """Frames with both streams (2-D ν, S), one (1-D) and none (NaN NIS and log-likelihood)."""
    dt = 1.0 / 30.0
    q = BASE_Q[model] * 10.0**log_q
    s = random_series(seed, n, 2, dt, 0.02, p_missing, gap, one_missing=one_missing)
    kalman_trace_against_reference(model, backend, s, dt, q, [r1, r2], (1.0, 4.0, 100.0), m, KalmanFusion)


@pytest.mark.parametrize("backend", list(Backend))
def test_kalman_fusion_first_frame_by_hand(backend: Backend) -> None:
    """Frame 0 from the prior, written out: P⁻ = F P0 Fᵀ + Q, S = P⁻₀₀ 𝟙𝟙ᵀ + R, ν = z."""
    dt, q, r = 0.1, 2.0, np.array([1e-2, 4e-2])
    p0 = np.array([1.0, 4.0, 100.0])
    F, Q = ref_F(MotionModel.CA, dt), ref_Q(MotionModel.CA, dt, q)
    p = (F @ np.diag(p0) @ F.T + Q)[0, 0]
    z = np.array([0.3, -0.1])
    S = np.full((2, 2), p) + np.diag(r)
    nis = z @ np.linalg.inv(S) @ z
    ll = -0.5 * (nis + np.log(np.linalg.det(2 * np.pi * S)))
    rows = {"both": z, "vis": np.array([0.3, np.nan]), "none": np.array([np.nan, np.nan])}
    want = {
        "both": (nis, ll),
        "vis": (0.09 / (p + r[0]), -0.5 * (0.09 / (p + r[0]) + np.log(2 * np.pi * (p + r[0])))),
        "none": (np.nan, np.nan),
    }
    for name, row in rows.items():
        pred = KalmanFusion(MotionModel.CA, lookahead=0, backend=backend,
                            config=KalmanConfig(dt=dt, q=q, r=tuple(r), p0=tuple(p0)))  # fmt: skip
        tr: FilterTrace = pred.trace(Series(t=[0.0], z=row[None, :], streams=("vis", "kin")))
        assert_close([tr.nis[0], tr.log_likelihood[0]], want[name], name, rtol=1e-12, atol=1e-12)


# == 4. filterpy's own IMM, built here =============================================================
@pytest.mark.parametrize("backend", list(Backend))
def test_imm_equals_filterpy_imm_estimator_built_from_the_reference_matrices(backend: Backend) -> None:
    """filterpy's ``IMMEstimator`` over ``KalmanFilter`` modes whose F, Q and chain M are the
    reference ones of this file (none taken from the project): after every frame its mode
    probabilities and combined state equal the project's IMM. filterpy has no branch for a
    missing measurement, so the series has none (the plain IMM above covers gaps)."""
    from filterpy.kalman import IMMEstimator, KalmanFilter

    modes = (MotionModel.HOLD, MotionModel.CV, MotionModel.CA)
    q, r, p0, dt = (1e-5, 30.0, 2.0), 5e-4, (1.0, 4.0, 50.0), 1.0 / 30.0
    M = random_transition(np.random.default_rng(4), 3)  # asymmetric: its transpose gives other μ
    cfg = IMMConfig(modes=modes, q=q, r=r, transition=tuple(tuple(row) for row in M), dt=dt, p0=p0)
    s = random_series(5, 300, 1, dt, 0.02, 0.0, 0)
    filters = []
    for mode, qj in zip(modes, q):
        kf = KalmanFilter(dim_x=3, dim_z=1)
        kf.F, kf.Q = ref_F(mode, dt), ref_Q(mode, dt, qj)
        kf.H, kf.R = np.array([[1.0, 0.0, 0.0]]), np.array([[r]])
        kf.x, kf.P = np.zeros((3, 1)), np.diag(p0)
        filters.append(kf)
    imm = IMMEstimator(filters, np.full(3, 1.0 / 3.0), M)  # filterpy's code: c̄ = μ M, M[i, j] = P(i → j)
    pred = IMMPredictor(lookahead=1, backend=backend, config=cfg)
    pred.reset()
    for n, z in enumerate(s.z[:, 0]):
        imm.predict()
        imm.update(np.array([[z]]))
        pred.step(z)
        # 1e-9: the two differ in the order of floating-point operations only (1e-12 seen)
        np.testing.assert_allclose(pred.mode_probabilities, imm.mu, rtol=0, atol=1e-9, err_msg=f"frame {n}")
        np.testing.assert_allclose(pred.x, imm.x[:, 0], rtol=1e-9, atol=1e-9, err_msg=f"frame {n}")
        np.testing.assert_allclose(pred.P, imm.P, rtol=1e-9, atol=1e-9, err_msg=f"frame {n}")
