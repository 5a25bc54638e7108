"""Motion models of ψ shared by the Kalman and IMM predictors: the enums, F and Q, m-step forecasts.

Every model lives in one 3-D state ``x = [ψ, ψ̇, ψ̈]`` (rad, rad/s, rad/s²), so that the modes of
an IMM can be mixed (Bar-Shalom, Li & Kirubarajan, *Estimation with Applications to Tracking and
Navigation*, 2001, §11.6). A model that does not use a derivative has a zero row and column for
it in F and Q, so that derivative is exactly 0 after every prediction:

========  ===================================  ================================================
model     transition over one frame (dt)       process noise
========  ===================================  ================================================
HOLD      ψ ← ψ; ψ̇, ψ̈ ← 0                      ``q`` on ψ only: a random walk, rad² per frame
CV        ψ ← ψ + dt ψ̇; ψ̇ ← ψ̇; ψ̈ ← 0            piecewise-constant acceleration of variance
                                               ``q`` in (rad/s²)² (BLK 2001, eq. 6.3.2-4)
CA        ψ ← ψ + dt ψ̇ + dt²/2 ψ̈; ψ̇ ← ψ̇ + dt ψ̈   acceleration increment per frame of variance
                                               ``q`` in (rad/s²)² (BLK 2001, eq. 6.3.3-4)
DAMPED    ψ ← ψ + τ(1 − e) ψ̇; ψ̇ ← e ψ̇; ψ̈ ← 0     piecewise-constant acceleration of variance
          (e = exp(−dt/τ), τ in s)             ``q`` in (rad/s²)², as CV, damped (below)
========  ===================================  ================================================

CV and CA build Q with filterpy's ``Q_discrete_white_noise``; DAMPED with the closed form below.
F is upper triangular with ``F[0, 0] = 1`` for all four, which the fast path (``_fast``) uses.

**The damped model** (a velocity that relaxes to 0, the Ornstein–Uhlenbeck velocity of Singer's
manoeuvre model, BLK 2001 §8.2.3, on ψ̇ instead of ψ̈): on [ψ, ψ̇],

    d/dt [ψ, ψ̇] = A [ψ, ψ̇] + [0, 1] w,   A = [[0, 1], [0, −1/τ]]   (i.e. dψ̇/dt = −ψ̇/τ + w),

with τ (s) the time constant of the velocity and w the acceleration the operator applies. Its
transition over one frame is the exponential of the generator, with x = dt/τ and e = e^{−x}:

    F = expm(A dt) = [[1, τ(1 − e)],
                      [0, e       ]]

and, as for CV, w is held constant over each frame with variance q (BLK 2001 §6.3.2), so that
Q = q Γ Γᵀ with Γ the state's response to one unit of w over the frame:

    Γ = ∫₀^dt expm(A σ) [0, 1]ᵀ dσ = [τ² (x − 1 + e), τ (1 − e)]ᵀ
    Q = q [[τ⁴ (x − 1 + e)²,           τ³ (x − 1 + e)(1 − e)],
           [τ³ (x − 1 + e)(1 − e),     τ² (1 − e)²          ]]

(``x − 1 + e`` by its series below x = 0.1, where the difference loses digits). The m-step
forecast is F^m = expm(A m dt): ψ̂[n + m] = ψ + τ (1 − e^{−m dt/τ}) ψ̇, which converges to
ψ + τ ψ̇ as m grows: through a dropout the forecast travels at most τ |ψ̇| from the last
estimate, where CV travels m dt |ψ̇| without bound. The stationary speed spread is
σ_v² = q Γ₁² / (1 − e²) ≈ q dt τ / 2. The limits are the other models: τ → ∞ gives e → 1,
τ(1 − e) → dt and Γ → [dt²/2, dt], CV's F and Q, up to terms of relative order dt/τ (3e-8 at τ = 10⁶ s); τ → 0
gives F → diag(1, 0) and Q → 0, a HOLD whose ψ is frozen.

A continuous white noise w of intensity q_c instead (Q = ∫₀^dt expm(Aσ) Γ q_c Γᵀ expm(Aᵀσ) dσ,
i.e. q_c τ³ (x − 2(1 − e) + (1 − e²)/2), q_c τ² (1 − e)² / 2, q_c τ (1 − e²) / 2) would tend
to the continuous white-noise acceleration model (q_c dt³/3, …), not to this project's CV;
the piecewise-constant form keeps τ → ∞ equal to CV and q in CV's units, so that the modes of
an IMM compare and the CV default is a sensible start of the fit.

**A horizon in seconds** (``forecast_at(tau)``, ``step(z, horizon=tau)``). τ ≥ 0 is split into k
whole frames and a fraction f ∈ [0, 1) of one (``split_horizon``; within ``HORIZON_SNAP`` of a
whole number it is that number, f = 0). The mean is (F(τ) x)[0]: all four models are semigroups,
F(a) F(b) = F(a + b) on the model's block (CV, CA: the exponential of a nilpotent generator;
DAMPED: τ_d(1 − e^{−a/τ_d}) + e^{−a/τ_d} τ_d(1 − e^{−b/τ_d}) = τ_d(1 − e^{−(a+b)/τ_d}); HOLD: ψ
stays), so F(f dt) F^k = F(τ). The variance is that of k whole frames exactly as the m-step
forecast's, F^k P F^kᵀ + Σ_{j<k} F^j Q F^jᵀ, then one step of f dt with F(f dt) and the noise of
that shorter step (``fraction_step``), which is 0 at f = 0 and Q at f = 1: at τ = m dt it is the
m-step variance, and it is continuous in τ. The noise of the shorter step follows each model's
statement: HOLD's random walk of ψ and CA's random walk of ψ̈ (an increment per frame) add f q
(a random walk's variance grows with time); CV's and DAMPED's acceleration, held over the step,
has variance q over the shorter step too, so their Q(h) = q Γ(h) Γ(h)ᵀ (``process_noise`` at h).
(CA's Q at h alone would keep q on ψ̈ as h → 0, a jump in the state's covariance at f = 0.)
The IMM's chain over u = τ/dt frames is M(u) (``ChainPower``, ``markov_fraction``).
"""

from __future__ import annotations

import enum
import math
import warnings
from typing import TypeVar

import numpy as np
from filterpy.common import Q_discrete_white_noise
from numpy.typing import NDArray
from scipy.linalg import expm, fractional_matrix_power, logm

__all__ = [
    "DEFAULT_Q",
    "DEFAULT_TAU",
    "DIM_X",
    "HORIZON_SNAP",
    "TAU_MAX",
    "TAU_MIN_FRAMES",
    "Backend",
    "ChainPower",
    "FitObjective",
    "MotionModel",
    "chain_power",
    "chain_spectrum",
    "check_tau",
    "check_transition",
    "coerce_enum",
    "damped_gamma",
    "forecast_row",
    "fraction_row",
    "fraction_step",
    "markov_fraction",
    "markov_power",
    "process_noise",
    "split_horizon",
    "transition_matrix",
]

#: Dimension of the shared state [ψ, ψ̇, ψ̈].
DIM_X = 3


class MotionModel(str, enum.Enum):
    """A motion model of ψ (see the module docstring for F and Q)."""

    HOLD = "hold"  # near-constant position: the operator holds the object still
    CV = "cv"  # constant velocity: a steady rotation
    CA = "ca"  # constant acceleration: starting or stopping a rotation
    DAMPED = "damped"  # damped velocity (time constant τ): a rotation that runs down and stops

    @property
    def dim(self) -> int:
        """How many entries of [ψ, ψ̇, ψ̈] the model uses (1, 2 or 3)."""
        return {MotionModel.HOLD: 1, MotionModel.CV: 2, MotionModel.CA: 3, MotionModel.DAMPED: 2}[self]


class Backend(str, enum.Enum):
    """Which implementation of the same filter mathematics runs.

    ``FAST``: plain Python floats on the explicit entries of the small fixed state (``_fast``),
    the default. ``FILTERPY``: ``filterpy.kalman.KalmanFilter`` / ``IMMEstimator``, the reference
    the tests compare the fast path against (equal to 1e-9 on every output).
    """

    FAST = "fast"
    FILTERPY = "filterpy"


class FitObjective(str, enum.Enum):
    """What ``fit`` chooses a filter's parameters by (``estimators._fitting``).

    ``LIKELIHOOD``: the maximum likelihood of the one-step innovations on the training series,
    whatever lookahead the filter forecasts at (the default). ``FORECAST``: the mean squared
    error of the filter's m-step forecast ψ̂[n + m] against the reference ψ[n + m] (or the
    stream's own later measurement where there is no reference) on the validation series, at
    the filter's lookahead m when ``fit`` is called: the quantity an evaluation scores. The
    search starts from the likelihood's optimum, which also gives R.
    """

    LIKELIHOOD = "likelihood"
    FORECAST = "forecast"


#: Process-noise intensity q of each model until ``fit`` learns one (units as in the module
#: docstring), chosen for in-hand rotations of about 1 rad/s at 30 fps:
#: HOLD: ψ wanders by about 3 mrad per frame while held (q = (3e-3)² rad²);
#: CV: the acceleration is about 5 rad/s² (q = 25 (rad/s²)²);
#: CA: the acceleration changes by about 1 rad/s² per frame (q = 1 (rad/s²)²);
#: DAMPED: a stationary speed spread σ_v = √(q Γ₁² / (1 − e²)) ≈ √(q dt τ / 2) of 1.0 rad/s
#: at the default τ = 0.3 s (q = 200 (rad/s²)²: the operator's push must keep up the speed
#: that the damping takes away, so it is larger than CV's).
DEFAULT_Q: dict[MotionModel, float] = {
    MotionModel.HOLD: 9e-6,
    MotionModel.CV: 25.0,
    MotionModel.CA: 1.0,
    MotionModel.DAMPED: 200.0,
}

#: Time constant τ (s) of the DAMPED model's velocity until ``fit`` learns one: 0.3 s, the
#: deceleration of a hand ending a wrist rotation (a minimum-jerk turn of 1 … 2 s sheds most of
#: its speed in its last 0.3 … 0.5 s), so a forecast through a dropout travels at most 0.3 s
#: worth of the last speed (0.3 rad at 1 rad/s) instead of CV's m dt |ψ̇|.
DEFAULT_TAU = 0.3
#: The range ``fit`` searches τ in: from 2 frames (below, the velocity is gone within a frame
#: and the model is a HOLD in all but name) to 5 s (beyond, it is a CV over any forecast horizon
#: of interest: e^{−m dt/τ} > 0.98 for a 100 ms lookahead).
TAU_MIN_FRAMES = 2.0
TAU_MAX = 5.0

_E = TypeVar("_E", bound=enum.Enum)


def coerce_enum(value: object, kind: type[_E], what: str) -> _E:
    """``value`` as a member of the enum ``kind`` (a member or its value).

    Raises
    ------
    ValueError
        If ``value`` is neither; the message lists the valid options.
    """
    if isinstance(value, kind):
        return value
    try:
        return kind(value)
    except ValueError:
        options = ", ".join(f"{kind.__name__}.{m.name} ({m.value!r})" for m in kind)
        raise ValueError(f"{what} must be one of {options}; got {value!r}") from None


def check_tau(tau: object, what: str = "tau") -> float:
    """τ as a float, checked: a finite number > 0 (s).

    Raises
    ------
    ValueError
        If it is not.
    """
    if isinstance(tau, bool) or not isinstance(tau, (int, float)) or not (0.0 < float(tau) < math.inf):
        raise ValueError(f"{what} must be a finite number > 0 (s), got {tau!r}")
    return float(tau)


def _x_minus_1_plus_exp(x: float) -> float:
    """x − 1 + e^{−x} for x > 0, without the cancellation of the difference at small x.

    Below x = 0.1 the Taylor series Σ_{k>=2} (−x)^k / k! (to k = 14: the next term is below
    1e-17 of the sum); above, the difference directly (it loses at most 2e-14 of its value).
    """
    if x >= 0.1:
        return x + math.expm1(-x)
    total = 0.0
    term = x * x / 2.0  # (−x)^2 / 2!
    for k in range(3, 16):
        total += term
        term *= -x / k
    return total


def damped_gamma(dt: float, tau: float) -> tuple[float, float]:
    """Γ = ∫₀^dt expm(A σ) [0, 1]ᵀ dσ of the DAMPED model: the response of [ψ, ψ̇] to a unit
    acceleration held over one frame (module docstring), (s², s).

    Parameters
    ----------
    dt : float
        Frame period in s.
    tau : float
        Time constant of the velocity in s.
    """
    x = dt / tau
    return tau * tau * _x_minus_1_plus_exp(x), -tau * math.expm1(-x)


def transition_matrix(model: MotionModel, dt: float, tau: float | None = None) -> NDArray[np.float64]:
    """The state transition matrix F of ``model`` over one frame, shape (3, 3).

    Parameters
    ----------
    model : MotionModel
    dt : float
        Frame period in s.
    tau : float, optional
        Time constant (s) of the DAMPED model's velocity; needed by DAMPED, unused by the others.

    Raises
    ------
    ValueError
        If ``model`` is DAMPED and ``tau`` is missing or not a finite number > 0.
    """
    F = np.zeros((DIM_X, DIM_X))
    F[0, 0] = 1.0
    if model is MotionModel.CV:
        F[0, 1] = dt
        F[1, 1] = 1.0
    elif model is MotionModel.CA:
        F[0, 1] = dt
        F[0, 2] = 0.5 * dt * dt
        F[1, 1] = 1.0
        F[1, 2] = dt
        F[2, 2] = 1.0
    elif model is MotionModel.DAMPED:
        tau = check_tau(tau, "DAMPED: tau")
        x = dt / tau
        # F = expm([[0, 1], [0, -1/τ]] dt) = [[1, τ(1 − e^{−x})], [0, e^{−x}]]
        F[0, 1] = -tau * math.expm1(-x)
        F[1, 1] = math.exp(-x)
    return F


def process_noise(model: MotionModel, dt: float, q: float, tau: float | None = None) -> NDArray[np.float64]:
    """The process-noise covariance Q of ``model`` over one frame, shape (3, 3).

    Parameters
    ----------
    model : MotionModel
    dt : float
        Frame period in s.
    q : float
        Noise intensity (units in the module docstring), > 0.
    tau : float, optional
        Time constant (s) of the DAMPED model's velocity; needed by DAMPED, unused by the others.

    Raises
    ------
    ValueError
        If ``model`` is DAMPED and ``tau`` is missing or not a finite number > 0.
    """
    Q = np.zeros((DIM_X, DIM_X))
    if model is MotionModel.HOLD:
        Q[0, 0] = q
    elif model is MotionModel.DAMPED:
        g0, g1 = damped_gamma(dt, check_tau(tau, "DAMPED: tau"))
        # Q = q Γ Γ', Γ = [τ²(x − 1 + e^{−x}), τ(1 − e^{−x})]
        Q[0, 0] = q * g0 * g0
        Q[0, 1] = Q[1, 0] = q * g0 * g1
        Q[1, 1] = q * g1 * g1
    else:
        d = model.dim
        # discrete white noise: Q = q G G' with G = [dt²/2, dt] (CV) or [dt²/2, dt, 1] (CA)
        Q[:d, :d] = Q_discrete_white_noise(dim=d, dt=dt, var=q)
    return Q


def forecast_row(F: NDArray[np.float64], Q: NDArray[np.float64], m: int) -> tuple[NDArray[np.float64], float]:
    """What an m-step forecast of ψ needs: the first row of F^m and the added variance.

    The m-step prediction of the state is ``x_m = F^m x`` with covariance
    ``P_m = F^m P F^m' + Σ_{k<m} F^k Q F^k'``; of ψ = x[0] only the first row ``a`` of F^m and
    ``q_m = (Σ_{k<m} F^k Q F^k')[0, 0]`` are needed: ψ̂ = a·x, var = a P a' + q_m.

    Returns
    -------
    a : ndarray, shape (3,)
        First row of F^m.
    q_m : float
        Variance (rad²) added to ψ by the process noise over the m steps.
    """
    Fk = np.eye(F.shape[0])
    Qm = np.zeros_like(Q)
    for _ in range(m):
        # Q_{k+1} = F Q_k F' + Q
        Qm = F @ Qm @ F.T + Q
        Fk = F @ Fk
    return Fk[0].copy(), float(Qm[0, 0])


def markov_power(M: NDArray[np.float64], m: int) -> NDArray[np.float64]:
    """M^m, the m-step transition matrix of the mode chain (``M[i, j]`` = P(i → j))."""
    return np.linalg.matrix_power(np.asarray(M, dtype=np.float64), m)


def check_transition(M: NDArray[np.float64], what: str = "transition matrix") -> None:
    """Assert the convention ``M[i, j]`` = P(mode i → mode j): square, in [0, 1], rows sum to 1.

    Raises
    ------
    ValueError
        If M is not such a matrix.
    """
    M = np.asarray(M, dtype=np.float64)
    if M.ndim != 2 or M.shape[0] != M.shape[1]:
        raise ValueError(f"{what} must be square (r, r), got shape {M.shape}")
    if not np.all(np.isfinite(M)) or np.any(M < 0) or np.any(M > 1):
        raise ValueError(f"{what} must hold probabilities in [0, 1], got {M.tolist()}")
    rows = M.sum(axis=1)
    if not np.allclose(rows, 1.0, rtol=0, atol=1e-12):
        raise ValueError(f"{what}: rows must sum to 1 (M[i, j] = P(mode i -> mode j)); row sums {rows.tolist()}")


# -- forecasts for a horizon in seconds -----------------------------------------------------------
#: A horizon within this many frames of a whole number k of frames is k frames exactly
#: (``split_horizon``): τ = m dt formed in floats (3 × (1/30) / (1/30) = 3.0000000000000004)
#: then gives the m-step forecast bit for bit, and the forecast moves by a 1e-9 frame's worth.
HORIZON_SNAP = 1e-9


def split_horizon(tau: float, dt: float) -> tuple[int, float]:
    """A horizon τ >= 0 (s) as k whole frames of dt (s) and a fraction f ∈ [0, 1) of one.

    τ/dt within ``HORIZON_SNAP`` of a whole number k gives (k, 0.0); otherwise
    (⌊τ/dt⌋, τ/dt − ⌊τ/dt⌋). Nothing is checked: the predictors check τ first.
    """
    u = tau / dt
    k = round(u)
    if abs(u - k) <= HORIZON_SNAP:
        return int(k), 0.0
    k = math.floor(u)
    return int(k), u - k


def fraction_step(
    model: MotionModel, dt: float, f: float, q: float, tau: float | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """F and Q of a step of h = f dt (0 <= f <= 1) of ``model``, whose q is stated per frame of dt.

    The last step of a forecast over k + f frames (module docstring). F = F(h)
    (``transition_matrix`` at h). Q is 0 at f = 0 and ``process_noise(model, dt, q, tau)`` at
    f = 1: HOLD f q on ψ; CV and DAMPED q Γ(h) Γ(h)ᵀ (``process_noise`` at h); CA f q Γ(h) Γ(h)ᵀ
    with Γ(h) = [h²/2, h, 1] (f × ``process_noise`` at h).

    Returns
    -------
    F, Q : ndarray, shape (3, 3)
    """
    h = f * dt
    F = transition_matrix(model, h, tau)
    if model is MotionModel.HOLD:
        # a random walk of ψ: q rad² per frame, f q over the fraction
        Q = f * process_noise(model, dt, q)
    elif model is MotionModel.CA:
        # a random walk of ψ̈ (q per frame, f q over the fraction), carried by the step's dynamics
        Q = f * process_noise(model, h, q)
    else:
        # an acceleration of variance q held over the (shorter) step
        Q = process_noise(model, h, q, tau)
    return F, Q


def fraction_row(
    model: MotionModel, dt: float, f: float, q: float, tau: float | None = None
) -> tuple[float, float, float, float]:
    """What a forecast of ψ needs of ``fraction_step``, as plain floats for the fast path: the
    first row (1, a1, a2) of its F and its Q[0, 0] (rad²), written out per model."""
    h = f * dt
    if model is MotionModel.HOLD:
        return 1.0, 0.0, 0.0, f * q
    if model is MotionModel.CV:
        # F row 0 = [1, h, 0]; Q00 = q h⁴/4
        return 1.0, h, 0.0, 0.25 * q * (h * h) * (h * h)
    if model is MotionModel.CA:
        # F row 0 = [1, h, h²/2]; Q00 = f q h⁴/4
        return 1.0, h, 0.5 * h * h, 0.25 * f * q * (h * h) * (h * h)
    tau = check_tau(tau, "DAMPED: tau")
    g0, _ = damped_gamma(h, tau)
    # F row 0 = [1, τ(1 − e^{−h/τ}), 0]; Q00 = q Γ0(h)²
    return 1.0, -tau * math.expm1(-h / tau), 0.0, q * g0 * g0


class ChainPower(str, enum.Enum):
    """How the IMM's mode chain over u = k + f frames (k whole, f ∈ [0, 1)), M(u), is formed.

    ``FRACTIONAL``: M(u) = M^u = expm(u G), the principal fractional power, where M = expm(G)
    for a generator G (real, every off-diagonal entry >= 0, rows summing to 0: a continuous-time
    Markov chain whose transition over one frame is M). M(u) is then a transition matrix for
    every u >= 0, and M^u = expm(G u) is the same matrix whichever way it is computed. The stay
    matrix with p_stay > 1/r (r modes) is one: G = log(λ) (I − 11ᵀ/r), λ = (r p_stay − 1)/(r − 1).
    ``INTERPOLATED``: M has no such generator (an eigenvalue <= 0, as for p_stay <= 1/r; a
    principal logarithm that is complex or has a negative off-diagonal entry, as for a chain that
    cycles through its modes; or a defective M). Some M^u (0 < f < 1) then has negative or
    complex entries, and M(u) = (1 − f) M^k + f M^{k+1} instead: a transition matrix between
    those of the two whole frames around u.

    Both are M^k at whole frames and continuous in u (``chain_power`` decides,
    ``markov_fraction`` forms it).
    """

    FRACTIONAL = "fractional"
    INTERPOLATED = "interpolated"


def _eigen(M: NDArray[np.float64]) -> tuple[NDArray, NDArray, NDArray]:
    """Eigenvalues, right eigenvectors (columns) and their inverse (rows) of M."""
    if np.array_equal(M, M.T):  # the stay matrix: orthonormal eigenvectors
        lam, V = np.linalg.eigh(M)
        return lam, V, V.T
    lam, V = np.linalg.eig(M)
    return lam, V, np.linalg.inv(V)


def chain_power(M: NDArray[np.float64]) -> ChainPower:
    """Whether the mode chain M (``M[i, j]`` = P(i → j)) has a generator (``ChainPower``).

    FRACTIONAL where the principal matrix logarithm G = logm(M) is real (imaginary parts below
    1e-12), its off-diagonal entries are >= −1e-12, expm(G) gives M back (to 1e-10) and M is
    diagonalisable with well-conditioned eigenvectors (condition number below 1e8, which the
    fast path's M^u = Σ_l λ_l^u E_l needs); INTERPOLATED otherwise.
    """
    M = np.asarray(M, dtype=np.float64)
    lam, V, _ = _eigen(M)
    if np.any(np.abs(lam) == 0.0) or np.linalg.cond(V) > 1e8:
        return ChainPower.INTERPOLATED
    with warnings.catch_warnings():  # scipy warns where logm is inaccurate; checked below
        warnings.simplefilter("ignore")
        G = logm(M)
    if not np.all(np.isfinite(G)) or np.max(np.abs(np.imag(G))) > 1e-12:
        return ChainPower.INTERPOLATED
    G = np.real(G)
    off = G[~np.eye(M.shape[0], dtype=bool)]
    if off.size and off.min() < -1e-12:
        return ChainPower.INTERPOLATED
    if not np.allclose(expm(G), M, rtol=0, atol=1e-10):
        return ChainPower.INTERPOLATED
    return ChainPower.FRACTIONAL


def chain_spectrum(M: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
    """M = Σ_l λ_l E_l (eigenvalues λ_l, projectors E_l = v_l w_lᵀ), so that M^u = Σ_l λ_l^u E_l
    for a ``ChainPower.FRACTIONAL`` M (principal powers; complex where M has complex eigenvalues).

    Returns
    -------
    lam : ndarray, shape (r,)
    E : ndarray, shape (r, r, r)
        ``E[l]`` = the projector of λ_l.
    """
    lam, V, W = _eigen(np.asarray(M, dtype=np.float64))
    E = np.einsum("il,lj->lij", V, W)  # (r, r, r): E[l] = outer(V[:, l], W[l])
    return lam, E


def markov_fraction(M: NDArray[np.float64], k: int, f: float, kind: ChainPower) -> NDArray[np.float64]:
    """M(k + f), the mode chain's transition over k whole frames and a fraction f ∈ [0, 1) of one
    (``ChainPower``): ``markov_power(M, k)`` at f = 0; else scipy's principal
    ``fractional_matrix_power`` (FRACTIONAL; entries below 0 by rounding set to 0), or
    (1 − f) M^k + f M^{k+1} (INTERPOLATED). Shape (r, r)."""
    if f == 0.0:
        return markov_power(M, k)
    if kind is ChainPower.FRACTIONAL:
        return np.maximum(np.real(fractional_matrix_power(np.asarray(M, dtype=np.float64), k + f)), 0.0)
    return (1.0 - f) * markov_power(M, k) + f * markov_power(M, k + 1)
