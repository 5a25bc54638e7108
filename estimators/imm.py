"""An interacting-multiple-model (IMM) predictor of ψ: hold, move, accelerate.

Three Kalman filters over one shared state [ψ, ψ̇, ψ̈] (``_models``), one per way an operator
turns the object: HOLD (near-constant position), CV (a steady rotation), CA (starting or stopping
one). A Markov chain switches between them with ``M[i, j]`` = P(mode i at n−1 → mode j at n);
rows sum to 1 (asserted). This is the convention of filterpy's ``IMMEstimator`` *code*
(c̄ = μ M), whose docstring states the transpose; tests/test_estimators.py and
tests/test_filter_references.py (a plain IMM written apart from this one) pin it.

One frame n is the IMM cycle of Bar-Shalom, Li & Kirubarajan (2001, §11.6.6):

1. predicted mode probabilities c̄_j = Σ_i μ_i M_ij and mixing weights ω_ij = M_ij μ_i / c̄_j;
2. mixed initial condition of each mode, x0_j = Σ_i ω_ij x_i,
   P0_j = Σ_i ω_ij (P_i + (x_i − x0_j)(x_i − x0_j)');
3. each mode predicts from its x0_j, P0_j and updates with the finite observations (Joseph form);
4. μ_j ∝ c̄_j L_j with L_j the mode's measurement likelihood (NaN observation: μ = c̄), formed in
   log space as c̄_j exp(log L_j − max_k log L_k) in both backends: the likelihoods themselves
   underflow for every mode at a 38 σ innovation, and filterpy's linear-space μ then returns c̄.

The m-step forecast applies the same interaction once over m frames: the modes' predicted
probabilities c̄ᵐ = μ Mᵐ, mixing weights ωᵐ_ij = Mᵐ_ij μ_i / c̄ᵐ_j, each mode's mixed condition
propagated m frames by its own model, and ψ̂[n + m] = Σ_j c̄ᵐ_j ψ̂_j (the variance adds the spread
of the modes). For m = 1 this is exactly the IMM's own prediction of the next frame. It reads the
filter state and never changes it.

``mode_probabilities`` (μ after each step, hold/move/accelerate) is the interpretable "is the
operator moving?" signal of the report.

**The damped IMM.** ``IMMConfig(modes=DAMPED_MODES)`` (``IMMConfig.damped()``; default name
``IMMDamped``) puts hold and a damped velocity (``MotionModel.DAMPED``, time constant τ) in the
chain, and neither CV nor CA: a mode that keeps its speed (CV) or its acceleration (CA) carries
a forecast on through a dropout after the hand has stopped. Through a dropout μ relaxes to the
chain's stationary mix and the velocity, mixed each frame with the hold mode's 0 and decaying
in the damped mode, dies out, so the forecast stops. A third, CV mode was tried first: on the
stress world (``WorldConfig.scenario("stress")``, full size, seed 0) hold / damped / CV had
skill −0.79, −0.28, +0.07 over persistence at m = 1, 3, 6, hold / damped +0.23, +0.32, +0.36; on
a real IMU recording (docs/classical-predictors.md) +0.54 / +0.50 / +0.49 against +0.85 / +0.77 / +0.61. ``fit``
gives the damped mode the q and τ of a single damped Kalman filter (one τ for every damped mode,
``tau_``).

Inputs are checked as in ``kalman`` (``estimators.interface``): NaN coasts, ±inf, |z| >
``MAX_ABS_OBSERVATION`` and non-numbers are refused before the filter sees them. Every accepted
input gives finite outputs and mode probabilities that sum to 1.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from filterpy.kalman import IMMEstimator, KalmanFilter
from filterpy.kalman import predict as kf_predict
from numpy.typing import ArrayLike, NDArray
from scipy.special import expit, logit

from estimators._common import EngineForecasts, FilterTrace, SavedAsFilterFile, check_lookahead
from estimators._fast import (
    LIKELIHOOD_FLOOR,
    Chain,
    FastIMM,
    Horizons,
    IMMHorizons,
    pack_f,
    pack_q,
    pack_state,
    unpack_state,
)
from estimators._fitting import (
    ROBUST_RANGE,
    data_fingerprint,
    fit_chunks,
    has_observations,
    minimize_log,
    reference_r,
    resolution_floor,
    self_referenced,
    training_dt,
    warn_at_bound,
)
from estimators._models import (
    DEFAULT_Q,
    DEFAULT_TAU,
    DIM_X,
    Backend,
    ChainPower,
    FitObjective,
    MotionModel,
    chain_power,
    check_tau,
    check_transition,
    coerce_enum,
    forecast_row,
    fraction_step,
    markov_fraction,
    markov_power,
    process_noise,
    split_horizon,
    transition_matrix,
)
from estimators.interface import BasePredictor, Series, check_horizons
from estimators.kalman import (
    ForecastFit,
    SequentialKalmanFilter,
    fit_kalman_noise,
    forecast_data_or_warn,
    forecast_search,
    forecast_summary,
    stream_r,
    tau_bounds,
)

__all__ = ["DAMPED_MODES", "IMMConfig", "IMMPredictor"]

_NAN = float("nan")
_LN10 = math.log(10.0)
_DEFAULT_MODES = (MotionModel.HOLD, MotionModel.CV, MotionModel.CA)
#: The modes of the damped IMM: hold, and a rotation that runs down (DAMPED).
DAMPED_MODES = (MotionModel.HOLD, MotionModel.DAMPED)


@dataclass(frozen=True)
class IMMConfig:
    """Settings of an IMM predictor: its modes, defaults before ``fit`` and the fit's budget.

    Parameters
    ----------
    modes : tuple of MotionModel
        The modes, in the order of ``mode_probabilities``: hold, move (CV), accelerate (CA);
        ``DAMPED_MODES`` (``IMMConfig.damped()``) for hold and damped move (DAMPED).
    q : tuple of float or None
        Process-noise intensity of each mode before ``fit``; None takes each model's
        ``DEFAULT_Q``.
    r : float or tuple of float
        Measurement-noise variance before ``fit``, rad², for every stream or one per stream
        ((0.02 rad)², an ArUco angle's error).
    p_stay : float
        Before ``fit``: M[i, i], the probability of staying in a mode from one frame to the next;
        the rest is shared equally by the other modes. 0.95 at 30 fps is a mean dwell of 20 frames
        (0.67 s), the order of an operator's hold or turn.
    transition : tuple of tuples or None
        A full transition matrix ``M[i, j]`` = P(i → j) (rows sum to 1, every entry > 0) that
        replaces ``p_stay``; ``fit`` then keeps it and learns only the noise levels.
    mu0 : tuple of float or None
        Mode probabilities at the start of a session; None is uniform.
    dt : float
        Frame period in s until ``fit`` measures it (a 30 fps camera).
    p0 : tuple of 3 floats
        Prior variances of ψ, ψ̇, ψ̈ at the start of a session (rad², (rad/s)², (rad/s²)²): wide.
    fit_r_from_reference : bool
        Whether ``fit`` takes R from the training error against the reference ψ (else R is
        searched by maximum likelihood with the single-model filters).
    max_fit_frames : int
        Training frames in the IMM's own likelihood (a fast IMM step costs about 20 µs, so 1200
        frames, 40 s at 30 fps, keep one evaluation near 25 ms and the fit near 1 s).
    single_fit_frames : int
        Training frames in the likelihood of the single-model filters that give the CV and CA
        modes their q (a fast Kalman step costs about 4 µs; 3000 frames are 100 s at 30 fps).
    search_decades : float
        The likelihood searches of the noise intensities span the start × 10^(± this).
    tau : float
        Time constant (s) of every DAMPED mode's velocity before ``fit`` and where the fit's
        search starts (``_models.DEFAULT_TAU``, 0.3 s); unused without a DAMPED mode.
    robust : float or None
        None (default): the Gaussian update. A number c > 0: every mode makes the robust
        (Huber) update of ``KalmanConfig.robust`` on its own innovation, and its likelihood is
        N(y_j; 0, S'_j) with the inflated S'_j of the update it made (module docstring); ``fit``
        uses that likelihood and a robust R. The default name gets ``Robust`` appended.
    fit_objective : FitObjective or str
        ``"likelihood"`` (default) or ``"forecast"``: after the likelihood, the q of every mode,
        the stay probability (unless ``transition`` is given) and τ are chosen again by the
        m-step forecast MSE on the validation series (``KalmanConfig.fit_objective``).
    resolution : float or None
        The sensor's quantisation step (rad), the floor of a searched R
        (``KalmanConfig.resolution``).
    """

    modes: tuple[MotionModel, ...] = _DEFAULT_MODES
    q: tuple[float, ...] | None = None
    r: float | tuple[float, ...] = 4e-4
    p_stay: float = 0.95
    transition: tuple[tuple[float, ...], ...] | None = None
    mu0: tuple[float, ...] | None = None
    dt: float = 1.0 / 30.0
    p0: tuple[float, float, float] = (1.0, 4.0, 100.0)
    fit_r_from_reference: bool = True
    max_fit_frames: int = 1200
    single_fit_frames: int = 3000
    search_decades: float = 3.0
    tau: float = DEFAULT_TAU
    robust: float | None = None
    fit_objective: FitObjective = FitObjective.LIKELIHOOD
    resolution: float | None = None

    @classmethod
    def damped(cls, **settings: object) -> IMMConfig:
        """The damped IMM's config: ``modes=DAMPED_MODES`` (hold, damped), other settings as given."""
        return cls(modes=DAMPED_MODES, **settings)  # type: ignore[arg-type]

    def __post_init__(self) -> None:
        modes = tuple(coerce_enum(m, MotionModel, "IMMConfig: modes") for m in self.modes)
        if len(modes) < 2:
            raise ValueError(f"IMMConfig: an IMM needs at least 2 modes, got {len(modes)}")
        object.__setattr__(self, "modes", modes)
        n = len(modes)
        if self.q is not None:
            if len(self.q) != n or not all(_positive(v) for v in self.q):
                raise ValueError(f"IMMConfig: q needs {n} finite values > 0, got {self.q}")
        r = self.r if isinstance(self.r, (tuple, list)) else (self.r,)
        if not r or not all(_positive(v) for v in r):
            raise ValueError(f"IMMConfig: r must hold finite numbers > 0, got {self.r!r}")
        if not (0.0 < float(self.p_stay) < 1.0):
            raise ValueError(f"IMMConfig: p_stay must lie in (0, 1), got {self.p_stay!r}")
        if self.transition is not None:
            M = np.asarray(self.transition, dtype=np.float64)
            if M.shape != (n, n):
                raise ValueError(f"IMMConfig: transition must be ({n}, {n}), got {M.shape}")
            check_transition(M, "IMMConfig: transition")
            if np.any(M <= 0):
                raise ValueError(
                    "IMMConfig: every entry of transition must be > 0 (a mode that cannot be"
                    f" reached gives a zero predicted probability and 0/0 mixing): {M.tolist()}"
                )
        if self.mu0 is not None:
            if len(self.mu0) != n or not all(_positive(v) for v in self.mu0):
                raise ValueError(f"IMMConfig: mu0 needs {n} values > 0, got {self.mu0}")
        if not _positive(self.dt):
            raise ValueError(f"IMMConfig: dt must be a finite number > 0 (s), got {self.dt!r}")
        if len(self.p0) != DIM_X or not all(_positive(v) for v in self.p0):
            raise ValueError(f"IMMConfig: p0 needs 3 variances > 0 (ψ, ψ̇, ψ̈), got {self.p0}")
        for what in ("max_fit_frames", "single_fit_frames"):
            if int(getattr(self, what)) < 1:
                raise ValueError(f"IMMConfig: {what} must be >= 1, got {getattr(self, what)}")
        if not _positive(self.search_decades):
            raise ValueError(f"IMMConfig: search_decades must be > 0, got {self.search_decades}")
        check_tau(self.tau, "IMMConfig: tau")
        if self.robust is not None and not _positive(self.robust):
            raise ValueError(f"IMMConfig: robust must be None or a finite number > 0, got {self.robust!r}")
        object.__setattr__(
            self, "fit_objective", coerce_enum(self.fit_objective, FitObjective, "IMMConfig: fit_objective")
        )
        if self.resolution is not None and not _positive(self.resolution):
            raise ValueError(f"IMMConfig: resolution must be None or a number > 0 (rad), got {self.resolution!r}")


def _positive(value: object) -> bool:
    return not isinstance(value, bool) and isinstance(value, (int, float)) and 0.0 < float(value) < math.inf


def stay_matrix(n: int, p_stay: float) -> NDArray[np.float64]:
    """The (n, n) transition matrix with ``p_stay`` on the diagonal, the rest shared equally."""
    M = np.full((n, n), (1.0 - p_stay) / (n - 1))
    np.fill_diagonal(M, p_stay)
    return M


# -- the reference backend ----------------------------------------------------------------------
class _FilterpyIMM:
    """``filterpy.kalman.IMMEstimator`` over ``KalmanFilter`` modes, with the m-step forecast.

    filterpy's ``IMMEstimator.update`` has no branch for a missing measurement (it would reuse
    the last likelihoods), so a frame with no finite observation predicts, lets every filter take
    its own ``update(None)`` branch, and sets μ = c̄ with filterpy's own mixing routine. With an
    observation, filterpy's ``update`` runs, then μ is formed again from the modes' own
    log-likelihoods in log space (as ``_fast.FastIMM``; filterpy's linear-space
    μ ∝ c̄ max(L, float_info.min) loses the measurement when every L underflows, at a 38 σ
    innovation), and filterpy's own routines mix and combine with it. With two
    streams the modes are ``kalman.SequentialKalmanFilter`` (filterpy's ``update_sequential`` on
    the finite streams), so a missing stream is skipped.

    A horizon of τ seconds (``horizon``; u = τ/dt = k + f frames): the chain's M(u) from
    ``_models.markov_fraction`` (scipy's ``fractional_matrix_power``, or the interpolation), and
    each mode's mixed condition carried k frames by its F, Q and one step by
    ``_models.fraction_step`` (the modes' ``q``, ``dt``, ``tau``), with filterpy's ``predict``.
    """

    def __init__(
        self,
        Fs: Sequence[NDArray[np.float64]],
        Qs: Sequence[NDArray[np.float64]],
        M: NDArray[np.float64],
        r: Sequence[float],
        p0: Sequence[float],
        mu0: Sequence[float],
        m: int,
        robust: float | None = None,
        modes: Sequence[MotionModel] | None = None,
        dt: float | None = None,
        q: Sequence[float] | None = None,
        tau: float | None = None,
    ) -> None:
        self.modes, self.dt, self.q, self.tau = modes, dt, q, tau
        self._chain: ChainPower | None = None  # found on the first fractional horizon
        self.robust = robust
        self.Fs = [np.array(F) for F in Fs]
        self.Qs = [np.array(Q) for Q in Qs]
        self.M = np.array(M, dtype=np.float64)
        self.Mm = markov_power(self.M, m)
        self.k = len(r)
        self.H = np.zeros((self.k, DIM_X))  # (k, 3): every stream measures ψ
        self.H[:, 0] = 1.0
        self.R = np.diag(np.asarray(r, dtype=np.float64))  # (k, k)
        self.P0 = np.diag(np.asarray(p0, dtype=np.float64))  # (3, 3)
        self.mu0 = np.asarray(mu0, dtype=np.float64)
        self.m = m
        self.reset()

    def reset(self) -> None:
        filters = []
        for F, Q in zip(self.Fs, self.Qs):
            if self.robust is not None:  # sets each mode's R per update (robust)
                kf = SequentialKalmanFilter(dim_x=DIM_X, dim_z=self.k, robust=self.robust)
            elif self.k == 1:
                kf = KalmanFilter(dim_x=DIM_X, dim_z=self.k)
            else:
                kf = SequentialKalmanFilter(dim_x=DIM_X, dim_z=self.k)
            kf.F, kf.Q, kf.H, kf.R = F, Q, self.H, self.R
            kf.x = np.zeros((DIM_X, 1))
            kf.P = self.P0.copy()
            filters.append(kf)
        self.imm = IMMEstimator(filters, self.mu0, self.M)
        self.log_likelihood = _NAN
        self.weight = _NAN
        self._forecast()

    def step1(self, z: float) -> float:
        return self.step((z,))

    def horizon(self, tau: float) -> tuple:
        """(M(u), k, [(F(f dt), Q(f dt)) per mode] or None where f = 0) for τ seconds."""
        if self.modes is None or self.dt is None or self.q is None:
            raise RuntimeError("this IMM was built without its modes, dt and q (only its lookahead)")
        k, f = split_horizon(tau, self.dt)
        if f == 0.0:
            return markov_power(self.M, k), k, None
        if self._chain is None:
            self._chain = chain_power(self.M)
        Mu = markov_fraction(self.M, k, f, self._chain)
        return Mu, k, [fraction_step(mode, self.dt, f, qj, self.tau) for mode, qj in zip(self.modes, self.q)]

    def forecast_at(self, ahead: tuple) -> tuple[float, float, list[float]]:
        """ψ̂, its variance and the predicted mode probabilities for ``ahead`` (``horizon``);
        the filters are untouched."""
        mean, var, cm = self._ahead(*ahead)
        return mean, var, [float(v) for v in cm]

    def step(self, zs: Sequence[float], ahead: tuple | None = None) -> float:
        imm = self.imm
        z = np.asarray(zs, dtype=np.float64).reshape(self.k)
        ok = np.isfinite(z)
        imm.predict()
        cbar = imm.cbar.copy()  # c̄ = μ M, used by update below
        if not ok.any():
            for f in imm.filters:
                f.update(None)
            imm.mu = cbar
            imm._compute_mixing_probabilities()  # filterpy's own ω and next c̄ from μ
            imm._compute_state_estimate()
            self.log_likelihood = _NAN
            self.weight = _NAN
        else:
            imm.update(z.reshape(-1, 1))  # (SequentialKalmanFilter skips a NaN stream)
            lls = np.array([f.log_likelihood for f in imm.filters])
            # μ_j ∝ c̄_j L_j in log space: L_j / max L = exp(log L_j − max log L), floored
            top = lls.max()
            post = cbar * np.maximum(np.exp(lls - top), LIKELIHOOD_FLOOR)
            total = post.sum()
            imm.mu = post / total
            imm._compute_mixing_probabilities()  # filterpy's own ω and next c̄ from μ
            imm._compute_state_estimate()
            imm.x_post, imm.P_post = imm.x.copy(), imm.P.copy()
            self.log_likelihood = float(top + np.log(total))  # log Σ_j c̄_j L_j
            self.weight = min(f.weight for f in imm.filters) if self.robust is not None else 1.0
        return self._forecast(ahead)

    def _ahead(
        self, Mm: NDArray[np.float64], k: int, fracs: Sequence[tuple[NDArray, NDArray]] | None
    ) -> tuple[float, float, NDArray[np.float64]]:
        """ψ̂, its variance and c̄ for the chain's Mm over the horizon, k whole frames and the
        fractional steps ``fracs`` (one (F, Q) per mode, or None)."""
        imm = self.imm
        mu = imm.mu
        cm = mu @ Mm  # c̄ᵐ_j = Σ_i μ_i Mᵐ_ij
        means, variances = [], []
        for j, (F, Q) in enumerate(zip(self.Fs, self.Qs)):
            if cm[j] == 0.0:  # a mode predicted impossible (μ underflow with m = 0): no weight
                means.append(0.0)
                variances.append(0.0)
                continue
            w = Mm[:, j] * mu / cm[j]  # ωᵐ_ij
            x = sum(wi * f.x for wi, f in zip(w, imm.filters))
            P = sum(wi * (np.outer(f.x - x, f.x - x) + f.P) for wi, f in zip(w, imm.filters))
            for _ in range(k):
                x, P = kf_predict(x, P, F, Q)
            if fracs is not None:
                x, P = kf_predict(x, P, fracs[j][0], fracs[j][1])
            means.append(float(x[0, 0]))
            variances.append(float(P[0, 0]))
        mean = float(np.dot(cm, means))
        return mean, float(np.dot(cm, np.asarray(variances) + (np.asarray(means) - mean) ** 2)), cm

    def _forecast(self, ahead: tuple | None = None) -> float:
        mean, self._forecast_variance, self._cm = (
            self._ahead(self.Mm, self.m, None) if ahead is None else self._ahead(*ahead)
        )
        self.forecast = mean
        return mean

    def forecast_variance(self) -> float:
        return self._forecast_variance

    def forecast_mode_probabilities(self) -> list[float]:
        return [float(v) for v in self._cm]

    @property
    def mu(self) -> list[float]:
        return [float(v) for v in self.imm.mu]

    def mode_states(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        xs = np.stack([f.x[:, 0] for f in self.imm.filters])  # (r, 3)
        Ps = np.stack([f.P for f in self.imm.filters])  # (r, 3, 3)
        return xs, Ps

    def combined(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return self.imm.x[:, 0].copy(), self.imm.P.copy()


def make_imm_engine(
    modes: Sequence[MotionModel],
    dt: float,
    q: Sequence[float],
    M: NDArray[np.float64],
    r: Sequence[float],
    p0: Sequence[float],
    mu0: Sequence[float],
    m: int,
    backend: Backend,
    tau: float | None = None,
    robust: float | None = None,
) -> FastIMM | _FilterpyIMM:
    """An IMM over ``modes`` (intensities q), transition M, per-stream R, lookahead m; ``tau``
    (s) is the time constant of every DAMPED mode, ``robust`` the threshold c of every mode's
    Huber update (None: Gaussian)."""
    check_transition(M, "IMM transition matrix")
    Fs = [transition_matrix(mode, dt, tau) for mode in modes]
    Qs = [process_noise(mode, dt, qj, tau) for mode, qj in zip(modes, q)]
    if backend is Backend.FILTERPY:
        return _FilterpyIMM(Fs, Qs, M, r, p0, mu0, m, robust, modes, dt, list(q), tau)
    rows = [forecast_row(F, Q, m) for F, Q in zip(Fs, Qs)]
    horizons = IMMHorizons(
        dt, Chain(M), [Horizons(mode, F, Q, dt, qj, tau) for mode, F, Q, qj in zip(modes, Fs, Qs, q)]
    )
    return FastIMM(
        [pack_f(F) for F in Fs],
        [pack_q(Q) for Q in Qs],
        M,
        markov_power(M, m),
        r,
        pack_state(np.zeros(DIM_X), np.diag(np.asarray(p0, dtype=np.float64))),
        mu0,
        [(float(a[0]), float(a[1]), float(a[2])) for a, _ in rows],
        [qm for _, qm in rows],
        [mode.dim for mode in modes],
        robust,
        horizons,
    )


# -- the predictor ------------------------------------------------------------------------------
class IMMPredictor(SavedAsFilterFile, EngineForecasts, BasePredictor):
    """ψ̂[n + m] from an IMM of hold / move / accelerate modes (or the damped IMM's hold / damped /
    move, ``IMMConfig.damped()``); gives the mode probabilities.

    Parameters
    ----------
    lookahead : int
        m, frames ahead (>= 0).
    backend : Backend
        ``Backend.FAST`` (default) or ``Backend.FILTERPY`` (the reference); same outputs.
    config : IMMConfig, optional
        Modes, defaults before ``fit`` and settings of the fit.
    name : str, optional
        Default ``"IMM"`` (``"IMMDamped"`` with a DAMPED mode), with ``Robust`` appended where
        ``config.robust`` is set (``IMMRobust``, ``IMMDampedRobust``).

    Attributes
    ----------
    modes : tuple of MotionModel
        The modes, in the order of every per-mode array.
    dt_ : float
        Frame period (s) measured on the training series (after ``fit``).
    r_ : ndarray, shape (k,)
        Measurement-noise variance of each stream, rad² (after ``fit``).
    q_ : ndarray, shape (r,)
        Each mode's process-noise intensity (after ``fit``).
    tau_ : float
        With a DAMPED mode only: its velocity's time constant (s), from the single damped fit.
    transition_matrix_ : ndarray, shape (r, r)
        ``M[i, j]`` = P(mode i → mode j) (after ``fit``).
    nll_ : float
        Negative log-likelihood per observed training frame at the fitted parameters.
    forecast : float
        ψ̂[n + m] (rad) after the last step (after ``step(z, horizon=τ)``: τ seconds after n).
    forecast_variance : float
        Its variance (rad²), computed when read (fast backend).
    mode_probabilities : ndarray, shape (r,)
        P(mode j at frame n | observations up to n) after the last step; sums to 1.
    forecast_mode_probabilities : ndarray, shape (r,)
        The mode probabilities predicted for frame n + m, μ Mᵐ (for the last step's horizon).
    log_likelihood : float
        log p(observations at n | past) = log Σ_j c̄_j L_j of the last step (NaN if none).
    weight : float
        The smallest robust weight any mode gave the last step's observations (1.0: none
        discounted, always without ``config.robust``; NaN if nothing was observed).
    x, P : ndarray, shapes (3,), (3, 3)
        The combined posterior Σ_j μ_j x_j and its covariance.
    mode_x, mode_P : ndarray, shapes (r, 3), (r, 3, 3)
        Each mode's posterior state and covariance.
    M : ndarray, shape (r, r)
        The transition matrix in use.

    Raises
    ------
    ValueError
        From ``step``, ``predict_series``, ``trace`` and ``fit``: an observation that is ±inf or
        beyond ±``MAX_ABS_OBSERVATION`` rad (fit: also such a reference ψ, or a non-finite time
        stamp); the filter state is left as it was.
    TypeError
        From ``step``: an observation that is not a real number (a str, None, a bool).

    Notes
    -----
    **Any horizon** (``takes_horizon``): ``forecast_at(τ)``, ``forecast_variance_at(τ)``,
    ``forecast_mode_probabilities_at(τ)``, ``step(z, horizon=τ)``,
    ``predict_series(series, horizons)`` and ``trace(series, horizons)`` forecast τ seconds
    ahead with the m-step forecast's one interaction over u = τ/dt frames: c̄(u) = μ M(u),
    ω_ij = M(u)_ij μ_i / c̄(u)_j, each mode's mixed condition carried τ by its own model as in
    ``KalmanPredictor`` (k frames, then one step of f dt with that step's noise) and mixed as
    for m. M(u) is the chain's fractional power M^u = expm(u log M) where M has a generator (the
    stay matrix with p_stay > 1/r; ``_models.ChainPower.FRACTIONAL``), else (p_stay <= 1/r, or a
    full matrix without one) the interpolation (1 − f) M^k + f M^{k+1} (``INTERPOLATED``): both
    are transition matrices, equal Mᵐ at τ = m dt (so the forecast is the m-step one, bit for
    bit) and continuous in τ.
    """

    n_streams = 1
    requires_fit = False
    handles_missing = True
    gives_variance = True
    checks_observations = True
    takes_horizon = True

    def __init__(
        self,
        lookahead: int = 1,
        backend: Backend | str = Backend.FAST,
        config: IMMConfig | None = None,
        name: str | None = None,
    ) -> None:
        self.backend = coerce_enum(backend, Backend, f"{type(self).__name__}: backend")
        self.config = config if config is not None else IMMConfig()
        if not isinstance(self.config, IMMConfig):
            raise TypeError(f"config must be an IMMConfig, got {type(self.config).__name__}")
        self.name = name if name is not None else self._default_name()
        self._m = check_lookahead(lookahead, self.name)
        cfg = self.config
        self.modes: tuple[MotionModel, ...] = cfg.modes
        n = len(self.modes)
        self._dt = cfg.dt
        self._q = list(cfg.q) if cfg.q is not None else [DEFAULT_Q[mode] for mode in self.modes]
        self._r = stream_r(cfg.r, self.n_streams, self.name)
        self._M = (
            np.asarray(cfg.transition, dtype=np.float64) if cfg.transition is not None else stay_matrix(n, cfg.p_stay)
        )
        self._mu0 = list(cfg.mu0) if cfg.mu0 is not None else [1.0 / n] * n
        self._tau = cfg.tau if self._damped else None
        self._c = cfg.robust
        self._build()

    @property
    def _damped(self) -> bool:
        return MotionModel.DAMPED in self.config.modes

    def _default_name(self) -> str:
        return ("IMMDamped" if self._damped else "IMM") + self._robust_suffix

    @property
    def _robust_suffix(self) -> str:
        return "Robust" if self.config.robust is not None else ""

    @property
    def lookahead(self) -> int:  # type: ignore[override]
        """m, frames ahead. Setting it keeps the fitted parameters and resets the filter."""
        return self._m

    @lookahead.setter
    def lookahead(self, value: int) -> None:
        self._m = check_lookahead(value, self.name)
        self._build()

    def _build(self) -> None:
        self._engine = make_imm_engine(
            self.modes, self._dt, self._q, self._M, self._r, self.config.p0, self._mu0,
            self._m, self.backend, self._tau, self._c,
        )  # fmt: skip

    # -- state ------------------------------------------------------------------------------
    @property
    def dt(self) -> float:
        """The frame period (s) the filter runs on: ``dt_`` after ``fit``, ``config.dt`` before."""
        return float(self._dt)

    @property
    def tau(self) -> float | None:
        """The DAMPED modes' time constant (s) in use (``tau_`` after ``fit``, ``config.tau``
        before); None without a DAMPED mode."""
        return self._tau

    @property
    def M(self) -> NDArray[np.float64]:
        return self._M.copy()

    @property
    def forecast(self) -> float:
        return float(self._engine.forecast)

    @property
    def forecast_variance(self) -> float:
        return float(self._engine.forecast_variance())

    @property
    def mode_probabilities(self) -> NDArray[np.float64]:
        return np.array(self._engine.mu, dtype=np.float64)

    @property
    def forecast_mode_probabilities(self) -> NDArray[np.float64]:
        return np.array(self._engine.forecast_mode_probabilities(), dtype=np.float64)

    @property
    def chain_power(self) -> ChainPower:
        """How M over a fraction of a frame is formed for ``forecast_at`` (``_models.ChainPower``):
        FRACTIONAL (M^u, M has a generator) or INTERPOLATED (between whole powers)."""
        return chain_power(self._M)

    def forecast_mode_probabilities_at(self, tau: float) -> NDArray[np.float64]:
        """c̄(τ) = μ M(τ/dt), the mode probabilities predicted τ seconds after the last frame,
        shape (r,); the state is not changed (``forecast_at``)."""
        self._check_fitted()
        tau = self._check_horizon(tau)
        engine = self._engine
        return np.array(engine.forecast_at(engine.horizon(tau))[2], dtype=np.float64)

    @property
    def log_likelihood(self) -> float:
        return float(self._engine.log_likelihood)

    @property
    def weight(self) -> float:
        return float(self._engine.weight)

    @property
    def x(self) -> NDArray[np.float64]:
        return self._engine.combined()[0]

    @property
    def P(self) -> NDArray[np.float64]:
        return self._engine.combined()[1]

    @property
    def mode_x(self) -> NDArray[np.float64]:
        return self._mode_states()[0]

    @property
    def mode_P(self) -> NDArray[np.float64]:
        return self._mode_states()[1]

    def _mode_states(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        engine = self._engine
        if isinstance(engine, FastIMM):
            xs, Ps = zip(*(unpack_state(s) for s in engine.states))
            return np.stack(xs), np.stack(Ps)  # (r, 3), (r, 3, 3)
        return engine.mode_states()

    # -- the algorithm ----------------------------------------------------------------------
    def _fit(self, train: list[Series], val: list[Series] | None) -> None:
        """Maximum likelihood of the innovations on ``train``, then (``fit_objective="forecast"``)
        the m-step forecast error on ``val``.

        1. R of each stream from its error against the reference ψ (``_fitting.reference_r``),
           or, for a self-referenced stream, searched with the first moving mode's q;
        2. q of each CV / CA / DAMPED mode: the maximum-likelihood q of a single Kalman filter of
           that model (cheap, and the IMM's search starts there); DAMPED also takes that
           filter's τ;
        3. q of the HOLD modes and the stay probability of M: maximum likelihood of the IMM's own
           innovations, log Σ_j c̄_j L_j, by bounded searches over log q and logit p_stay, in
           turn (on ``max_fit_frames`` frames). A ``config.transition`` is kept as given;
        4. with the forecast objective: log q of every mode, logit p_stay and log τ together, by
           Nelder-Mead from step 3's optimum on the m-step forecast MSE (R kept).

        Steps 1-3 do not depend on the lookahead and are reused when the same training data are
        fitted again at another m.
        """
        cfg = self.config
        key = data_fingerprint(train, cfg, type(self).__name__)
        cached = getattr(self, "_likelihood_fit", None)
        if cached is not None and cached[0] == key:
            dt, r, q, p_stay, tau, nll_, at_ml, own = cached[1]
        else:
            dt, r, q, p_stay, tau, nll_, at_ml, own = self._fit_likelihood(train)
            self._likelihood_fit = (key, (dt, r, q, p_stay, tau, nll_, at_ml, own))
        q = list(q)
        n = len(self.modes)
        info: dict[str, Any] = {
            "objective": FitObjective.LIKELIHOOD.value,
            "lookahead": self._m,
            "self_referenced": list(own),
            "likelihood": {
                "q": list(q),
                "tau": tau,
                "r": list(r),
                "p_stay": p_stay,
                "nll": nll_,
                "at_bound": list(at_ml),
            },
        }
        at_bound = list(at_ml)
        c = cfg.robust
        if cfg.fit_objective is FitObjective.FORECAST:
            blocks = forecast_data_or_warn(self.name, train, val, self._m, info)
            if blocks:
                q, p_stay, tau, c, found = self._fit_forecast(blocks, dt, r, q, p_stay, tau)
                info.update(forecast_summary(found))
                if found.accepted:
                    at_bound = [a for a in at_bound if a.startswith("r[")] + list(found.at_bound)
        info["at_bound"] = at_bound
        M = self._M if cfg.transition is not None else stay_matrix(n, p_stay)
        self._set_fitted(dt_=dt, r_=r, q_=q, transition_matrix_=M, nll_=nll_, tau_=tau, robust_=c)
        self._fit_info = info
        warn_at_bound(self.name, at_bound)

    @property
    def fit_info(self) -> dict[str, Any] | None:
        """How the last ``fit`` in this process chose the parameters (None before one, and for a
        filter loaded from a file): as ``KalmanPredictor.fit_info``; ``likelihood`` adds
        ``p_stay``, and the parameter names are ``q[j]`` (mode j), ``p_stay``, ``tau``, ``r[c]``."""
        return getattr(self, "_fit_info", None)

    def _fit_likelihood(
        self, train: list[Series]
    ) -> tuple[float, list[float], list[float], float, float | None, float, tuple[str, ...], list[bool]]:
        """Steps 1-3 of ``_fit``: dt, R, q, p_stay, τ, the nll per frame, the parameters on a
        bound and which streams are self-referenced."""
        cfg = self.config
        dt = training_dt(train, self.name)
        ref = reference_r(train, cfg.robust is not None) if cfg.fit_r_from_reference else [None] * self.n_streams
        own = self_referenced(train) if cfg.fit_r_from_reference else [False] * self.n_streams
        r = [v if v is not None else d for v, d in zip(ref, stream_r(cfg.r, len(ref), self.name))]
        free = [c for c, v in enumerate(ref) if v is None]
        floors = [resolution_floor(train, c, cfg.resolution) for c in free]
        q = list(cfg.q) if cfg.q is not None else [DEFAULT_Q[mode] for mode in self.modes]
        single: dict[MotionModel, float] = {}
        tau = cfg.tau if self._damped else None
        at: list[str] = []
        for j, mode in enumerate(self.modes):
            if mode is MotionModel.HOLD:
                continue
            if mode not in single:
                found = fit_kalman_noise(
                    mode,
                    train,
                    dt,
                    q[j],
                    r,
                    free,
                    cfg.p0,
                    cfg.single_fit_frames,
                    cfg.search_decades + 1.0,
                    cfg.tau,
                    cfg.robust,
                    floors,
                )
                single[mode] = found.q
                if mode is MotionModel.DAMPED:
                    tau = found.tau
                    at += ["tau"] if "tau" in found.at_bound else []
                if free:  # R searched with the first moving model; kept from then on
                    r, free, floors = found.r, [], []
                    at += [a for a in found.at_bound if a.startswith("r[")]
            q[j] = single[mode]
        n = len(self.modes)
        p_stay = cfg.p_stay
        chunks = fit_chunks(train, cfg.max_fit_frames)
        hold = [j for j, mode in enumerate(self.modes) if mode is MotionModel.HOLD]

        def nll(qq: Sequence[float], ps: float) -> float:
            M = self._M if cfg.transition is not None else stay_matrix(n, ps)
            engine = make_imm_engine(self.modes, dt, qq, M, r, cfg.p0, self._mu0, 0, Backend.FAST, tau, cfg.robust)
            assert isinstance(engine, FastIMM)
            return sum(engine.negative_log_likelihood(c) for c in chunks)

        if not has_observations(chunks):
            warnings.warn(
                f"{self.name}: no finite observation in the training series; keeping the default"
                " noise levels and transition matrix",
                stacklevel=4,
            )
        else:
            if hold:
                q_hold = q[hold[0]]

                def nll_hold(theta: NDArray[np.float64]) -> float:
                    qq = list(q)
                    for j in hold:
                        qq[j] = math.exp(theta[0])
                    return nll(qq, p_stay)

                found_h = minimize_log(nll_hold, [math.log(q_hold)], [cfg.search_decades * _LN10], 0.15, 40)
                for j in hold:
                    q[j] = math.exp(float(found_h.theta[0]))
                at += [f"q[{j}]" for j in hold] if found_h.at_bound[0] else []
            if cfg.transition is None:
                found_p = minimize_log(lambda th: nll(q, float(expit(th[0]))), [float(logit(p_stay))], [4.0], 0.15, 40)
                p_stay = float(expit(float(found_p.theta[0])))
                at += ["p_stay"] if found_p.at_bound[0] else []
        n_obs = int(sum(np.isfinite(c).any(axis=1).sum() for c in chunks))
        nll_ = nll(q, p_stay) / n_obs if n_obs else _NAN
        return dt, r, q, p_stay, tau, nll_, tuple(at), own

    def _fit_forecast(
        self,
        blocks: list[tuple[NDArray[np.float64], NDArray[np.float64]]],
        dt: float,
        r: list[float],
        q: list[float],
        p_stay: float,
        tau: float | None,
    ) -> tuple[list[float], float, float | None, float | None, ForecastFit]:
        """Step 4 of ``_fit``: q, p_stay, τ, c (the likelihood's where the search's optimum is
        not kept) and the search (``kalman.forecast_search``)."""
        cfg = self.config
        n = len(self.modes)
        m = self._m
        params: list[tuple[str, float, float | None, float | None]] = [
            (f"q[{j}]", math.log(v), None, None) for j, v in enumerate(q)
        ]
        idx: dict[str, int] = {}
        if cfg.transition is None:
            idx["p_stay"] = len(params)
            params.append(("p_stay", float(logit(p_stay)), float(logit(p_stay)) - 4.0, float(logit(p_stay)) + 4.0))
        if tau is not None:
            lo, hi = tau_bounds(dt)
            idx["tau"] = len(params)
            params.append(("tau", math.log(tau), math.log(lo), math.log(hi)))
        if cfg.robust is not None:
            idx["robust"] = len(params)
            params.append(("robust", math.log(cfg.robust), math.log(ROBUST_RANGE[0]), math.log(ROBUST_RANGE[1])))  # type: ignore[arg-type]

        def unpack(theta: NDArray[np.float64]) -> tuple[list[float], float, float | None, float | None]:
            qq = [math.exp(t) for t in theta[:n]]
            ps = float(expit(theta[idx["p_stay"]])) if "p_stay" in idx else p_stay
            t = math.exp(theta[idx["tau"]]) if "tau" in idx else None
            c = math.exp(theta[idx["robust"]]) if "robust" in idx else None
            return qq, ps, t, c

        def make(theta: NDArray[np.float64]) -> FastIMM:
            qq, ps, t, c = unpack(theta)
            M = self._M if cfg.transition is not None else stay_matrix(n, ps)
            e = make_imm_engine(self.modes, dt, qq, M, r, cfg.p0, self._mu0, m, Backend.FAST, t, c)
            assert isinstance(e, FastIMM)
            return e

        found = forecast_search(make, blocks, m, params, cfg.search_decades * _LN10)
        if not found.accepted:  # the likelihood's parameters, exactly
            return q, p_stay, tau, cfg.robust, found
        qq, ps, t, c = unpack(found.theta)
        return qq, ps, t, c, found

    def _set_fitted(
        self,
        *,
        dt_: float,
        r_: Sequence[float],
        q_: Sequence[float],
        transition_matrix_: NDArray[np.float64],
        nll_: float,
        tau_: float | None = None,
        robust_: float | None = None,
    ) -> None:
        """Take the fitted parameters (from ``_fit``, or from a saved file) and rebuild the filter.

        ``tau_`` is given where there is a DAMPED mode (and only there: ``ValueError`` otherwise).
        ``robust_`` is the robust update's threshold c where ``config.robust`` is set (None: the
        configured c); ignored otherwise.
        """
        if (tau_ is not None) != self._damped:
            raise ValueError(f"{self.name}: tau_ is fitted where a mode is DAMPED, and only there")
        if tau_ is not None:
            self.tau_ = self._tau = check_tau(tau_, f"{self.name}: tau_")
        if self.config.robust is not None:
            c = self.config.robust if robust_ is None else robust_
            if not _positive(c):
                raise ValueError(f"{self.name}: robust_ must be a finite number > 0, got {c!r}")
            self.robust_ = self._c = float(c)
        self.dt_ = dt_
        self.r_ = np.asarray(r_, dtype=np.float64)
        self.q_ = np.asarray(q_, dtype=np.float64)
        self.transition_matrix_ = transition_matrix_.copy()
        self.nll_ = nll_
        self._dt, self._r, self._q, self._M = dt_, list(r_), list(q_), transition_matrix_
        self._build()

    def _reset(self) -> None:
        self._engine.reset()

    def _step(self, z: float | ArrayLike) -> float:
        # step has checked z (checks_observations): a float, NaN or finite within the bound
        return self._engine.step((float(z),))  # type: ignore[arg-type]

    def _step_at(self, z: float | ArrayLike, tau: float) -> float:
        # z as in _step (a tuple of floats for a fusion filter); τ checked by step
        engine = self._engine
        zs = (float(z),) if self.n_streams == 1 else z  # type: ignore[arg-type]
        return engine.step(zs, engine.horizon(tau))  # type: ignore[arg-type]

    def _rows(self, series: Series) -> list:
        # one tuple of Python floats per frame, as step() builds it
        return [tuple(row) for row in series.z.tolist()]

    def _predict_series(self, series: Series) -> NDArray[np.float64]:
        engine = self._engine
        engine.reset()
        step = engine.step
        return np.array([step(z) for z in self._rows(series)], dtype=np.float64)

    def _predict_series_at(self, series: Series, tau: NDArray[np.float64]) -> NDArray[np.float64]:
        engine = self._engine
        engine.reset()
        step = engine.step
        plans = self._plans(tau, len(series))
        return np.array([step(z, p) for z, p in zip(self._rows(series), plans)], dtype=np.float64)

    def trace(self, series: Series, horizons: ArrayLike | None = None) -> FilterTrace:
        """Reset, run over ``series`` and return every frame's outputs, mode probabilities
        included (``FilterTrace``). The forecasts equal ``predict_series(series, horizons)``
        (``horizons``: one τ per frame, s; None: the lookahead), the variances are theirs."""
        self._check_fitted()
        self._check_series(series)
        tau = None if horizons is None else check_horizons(horizons, len(series), self.name)
        engine = self._engine
        engine.reset()
        n = len(series)
        out = np.empty((4, n))
        mus = np.empty((n, len(self.modes)))
        plans = self._plans(tau, n)
        for i, z in enumerate(self._rows(series)):
            out[0, i] = engine.step(z, plans[i])
            out[1, i] = engine.forecast_variance()
            out[2, i] = engine.log_likelihood
            out[3, i] = engine.weight
            mus[i] = engine.mu
        return FilterTrace(out[0], out[1], np.full(n, _NAN), out[2], mus, weight=out[3])

    def mode_probabilities_series(self, series: Series) -> NDArray[np.float64]:
        """Reset, run over ``series`` and return μ at every frame, shape (N, r) (rows sum to 1).

        Columns follow ``modes`` (hold, move, accelerate by default).
        """
        self._check_fitted()
        self._check_series(series)
        engine = self._engine
        engine.reset()
        mus = np.empty((len(series), len(self.modes)))
        for i, z in enumerate(self._rows(series)):
            engine.step(z)
            mus[i] = engine.mu
        return mus

    def __repr__(self) -> str:
        modes = ",".join(mode.name for mode in self.modes)
        return (
            f"{type(self).__name__}(modes={modes}, lookahead={self._m},"
            f" backend={self.backend.name}, robust={self.config.robust!r}, name={self.name!r})"
        )
