"""Kalman predictors of ψ: constant-velocity, constant-acceleration and damped models, m frames ahead.

A linear Kalman filter over the state [ψ, ψ̇, ψ̈] (``_models``: HOLD, CV, CA, DAMPED) with the
discrete white-noise process models of Bar-Shalom, Li & Kirubarajan (2001, §6.3) (DAMPED: the
same noise through a velocity that relaxes with time constant τ), and a direct measurement of ψ
(H = [1, 0, 0]) per
stream. Each frame n: predict (x = Fx, P = FPF' + Q), then update with the finite observations
(Joseph-form covariance update; a NaN observation means predict only), then forecast ψ m frames
ahead without touching the filter: ψ̂[n + m] = (F^m x)[0] with variance
(F^m P F^m' + Σ_{k<m} F^k Q F^k')[0, 0].

``Backend.FILTERPY`` runs ``filterpy.kalman.KalmanFilter`` on the model's own dimension (1, 2 or
3) and forecasts with the plain ``filterpy.kalman.predict`` function applied m times to copies;
``Backend.FAST`` (the default) runs the same mathematics on plain floats (``_fast``). The two agree
to 1e-9 on every output (tests/test_estimators_equivalence.py).

``fit`` learns R of each stream from its error against the reference ψ of the training series
(searched with q instead where the reference is the stream itself) and the process-noise
intensity q by maximum likelihood of the innovations (``_fitting``); a DAMPED filter learns its
τ with q, by the same likelihood. With ``fit_objective="forecast"`` q (and τ) are then chosen
again by the m-step forecast error on the validation series; ``fit_info`` says what was done.

**Coasting through a dropout** (DAMPED against CV). Through k missing frames a Kalman filter
only predicts, so its forecast follows its model from the last estimate (ψ, ψ̇): CV's moves on
at the last speed, (k + m) dt ψ̇ away after k frames, while DAMPED's stops,
ψ + τ (1 − e^{−(k+m) dt/τ}) ψ̇, never farther than τ |ψ̇|. Measured
(``python benchmarks/bench_estimators.py --coast``): fitted on 4 move-and-hold sessions, m = 3
at 30 fps, a turn at 1 rad/s cut off by a dropout; mean |ψ̂ − ψ_last| (rad) at the k-th missing
frame over 20 noise draws (KalmanDamped0: the damped filter on its defaults, τ = 0.3 s):

==============  ======  =====  =====  =====  =====  =====  ======  =======
filter          τ (s)   k=1    k=5    k=10   k=30   k=90   k=300   τ |ψ̇|
==============  ======  =====  =====  =====  =====  =====  ======  =======
KalmanCV        –       0.134  0.266  0.432  1.095  3.085  10.050  –
KalmanCA        –       0.134  0.265  0.429  1.073  2.902  15.175  –
KalmanDamped    1.27    0.117  0.223  0.341  0.686  1.081  1.184   1.27
KalmanDamped0   0.30    0.089  0.148  0.193  0.246  0.253  0.253   0.30
IMM             –       0.126  0.246  0.385  0.852  1.652  2.200   –
IMMDamped       1.21    0.107  0.200  0.294  0.510  0.642  0.650   1.21
==============  ======  =====  =====  =====  =====  =====  ======  =======

CV and CA run away linearly (CA's fitted q keeps its ψ̈ small, so it starts as CV and then
curves off); the damped filter settles below τ |ψ̇| (the estimated ψ̇ lags the true 1 rad/s a
little). The fitted τ is long (1.27 s) because these sessions' minimum-jerk turns last 1 … 2.3 s:
the likelihood learns how long a speed persists in the training data, not how soon a hand
stops, so where a dropout usually means a stop, the unfitted default τ = 0.3 s coasts far
less. Both IMMs stop eventually, since their modes' velocities are mixed
with the hold mode's 0 each frame; the damped IMM (hold / damped) far sooner, below τ |ψ̇|.

Inputs (``estimators.interface``): NaN is a missing observation (predict only); ±inf, |z| >
``MAX_ABS_OBSERVATION`` (1e6 rad) and non-numbers are refused by ``step``, ``predict_series`` and
``fit`` (``ValueError`` / ``TypeError``) before the filter sees them, so the state is unchanged.
Every accepted input gives finite outputs: the covariance is propagated in Joseph's form on the
upper triangle only (symmetric by construction in the fast backend, positive definite on the
model's own block), and over a gap of any practical length the variance grows polynomially
(HOLD ∝ n, CV ∝ n³, CA ∝ n⁵ frames, DAMPED ∝ n), far below overflow. ``fit`` on a constant training series
or one with a ±π jump returns finite parameters rather than raising: on a constant series q goes
to the lower edge of its search range (and R to ``_fitting.R_FLOOR`` if the stream equals its
reference exactly); a ±π jump inflates q, since the likelihood must explain it, which makes the
filter noisier: unwrap angles before training.
"""

from __future__ import annotations

import math
import sys
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from filterpy.kalman import KalmanFilter
from filterpy.kalman import predict as kf_predict
from numpy.typing import ArrayLike, NDArray

from estimators._common import EngineForecasts, FilterTrace, SavedAsFilterFile, check_lookahead
from estimators._fast import FastKalman, Horizons, pack_f, pack_q, pack_state, unpack_state
from estimators._fitting import (
    FORECAST_EVALS,
    FORECAST_FRAMES,
    ROBUST_RANGE,
    FitWarning,
    count_forecast_pairs,
    data_fingerprint,
    fit_chunks,
    forecast_blocks,
    forecast_mse,
    has_observations,
    minimize_log,
    near_edge,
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
    TAU_MAX,
    TAU_MIN_FRAMES,
    Backend,
    FitObjective,
    MotionModel,
    check_tau,
    coerce_enum,
    forecast_row,
    fraction_step,
    process_noise,
    split_horizon,
    transition_matrix,
)
from estimators.interface import BasePredictor, Series, check_horizons

__all__ = ["Backend", "KalmanConfig", "KalmanPredictor", "MotionModel", "SequentialKalmanFilter"]

_NAN = float("nan")
_LN10 = math.log(10.0)


@dataclass(frozen=True)
class KalmanConfig:
    """Settings of a Kalman predictor: its defaults before ``fit`` and how ``fit`` searches.

    Parameters
    ----------
    dt : float
        Frame period in s used until ``fit`` measures it on the training series (a 30 fps
        camera, as in the reference set-up).
    q : float or None
        Process-noise intensity before ``fit`` (units in ``estimators._models``); None takes the
        model's ``DEFAULT_Q`` (rotations of about 1 rad/s at 30 fps).
    r : float or tuple of float
        Measurement-noise variance before ``fit``, rad², for every stream or one per stream:
        (0.02 rad)², the order of an ArUco angle's error.
    p0 : tuple of 3 floats
        Prior variances of ψ, ψ̇, ψ̈ at the start of a session (rad², (rad/s)², (rad/s²)²):
        wide, so the first observations set the state (1 rad, 2 rad/s, 10 rad/s² standard
        deviations).
    fit_r_from_reference : bool
        Whether ``fit`` takes R from the training error against the reference ψ (True), or
        searches it by maximum likelihood together with q (False; also where a series has no
        reference).
    max_fit_frames : int
        At most this many training frames enter the likelihood (a fast filter step costs a few
        µs, so 6000 frames keep one evaluation near 20 ms).
    search_decades : float
        The likelihood search spans the starting value × 10^(± this) for every noise level.
    tau : float
        Time constant (s) of the DAMPED model's velocity before ``fit``, and where its search
        starts (``_models.DEFAULT_TAU``: the 0.3 s in which a hand ends a rotation); ``fit``
        searches it between ``TAU_MIN_FRAMES`` frames and ``TAU_MAX`` s. Unused by the other
        models.
    robust : float or None
        None (default): the Gaussian update. A number c > 0: the robust (Huber) update, which
        discounts an observation whose normalised innovation |y| / √S exceeds c by inflating its
        noise so that it weighs w = c √S / |y| (``_fast.robust_r``); 3.0 keeps 99.7 % of
        Gaussian innovations at full weight while an error of several degrees (tens of σ of a
        marker's usual noise) moves ψ by at most 3 √S. ``fit`` then maximises the likelihood of
        the robust filter, and R from the reference is a robust scale (``_fitting.reference_r``).
        The default name gets ``Robust`` appended.
    fit_objective : FitObjective or str
        What ``fit`` chooses q (and τ) by (``_models.FitObjective``): ``"likelihood"`` (default),
        the maximum likelihood of the one-step innovations on the training series;
        ``"forecast"``, then the m-step forecast MSE on the validation series (the training
        series where there is none) at the lookahead the filter has when ``fit`` is called.
    resolution : float or None
        The sensor's quantisation step (rad): R searched by ``fit`` (a self-referenced stream's,
        or with ``fit_r_from_reference=False``) stays above resolution² / 12. None: the step
        found in the training readings, if any (``_fitting.resolution_floor``).
    """

    dt: float = 1.0 / 30.0
    q: float | None = None
    r: float | tuple[float, ...] = 4e-4
    p0: tuple[float, float, float] = (1.0, 4.0, 100.0)
    fit_r_from_reference: bool = True
    max_fit_frames: int = 6000
    search_decades: float = 4.0
    tau: float = DEFAULT_TAU
    robust: float | None = None
    fit_objective: FitObjective = FitObjective.LIKELIHOOD
    resolution: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "fit_objective", coerce_enum(self.fit_objective, FitObjective, "KalmanConfig: fit_objective")
        )
        if self.resolution is not None:
            _check_positive("KalmanConfig: resolution", self.resolution)
        _check_positive("dt", self.dt)
        if self.robust is not None:
            _check_positive("KalmanConfig: robust", self.robust)
        check_tau(self.tau, "KalmanConfig: tau")
        if self.q is not None:
            _check_positive("q", self.q)
        for v in _as_tuple(self.r):
            _check_positive("r", v)
        if len(self.p0) != DIM_X:
            raise ValueError(f"KalmanConfig: p0 needs {DIM_X} variances (ψ, ψ̇, ψ̈), got {self.p0}")
        for v in self.p0:
            _check_positive("p0", v)
        if int(self.max_fit_frames) < 1:
            raise ValueError(f"KalmanConfig: max_fit_frames must be >= 1, got {self.max_fit_frames}")
        _check_positive("search_decades", self.search_decades)


def _as_tuple(value: float | tuple[float, ...]) -> tuple[float, ...]:
    return tuple(value) if isinstance(value, (tuple, list)) else (value,)


def stream_r(r: float | tuple[float, ...], k: int, name: str) -> list[float]:
    """R of each of k streams from a config's ``r`` (one value for all, or one per stream).

    Raises
    ------
    ValueError
        If a tuple does not have k values.
    """
    values = _as_tuple(r)
    if len(values) == 1:
        return [float(values[0])] * k
    if len(values) != k:
        raise ValueError(f"{name}: config r has {len(values)} values for {k} stream(s)")
    return [float(v) for v in values]


def _check_positive(what: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (0 < float(value) < math.inf):
        raise ValueError(f"{what} must be a finite number > 0, got {value!r}")


# -- the reference backend ----------------------------------------------------------------------
class SequentialKalmanFilter(KalmanFilter):
    """``filterpy.kalman.KalmanFilter`` whose ``update`` takes the finite streams one at a time.

    Each finite entry of z is applied with filterpy's own ``update_sequential`` (a scalar
    innovation, K = PH'/S, Joseph form), skipping NaN entries; the log-likelihood and NIS of the
    frame are the sums of the scalar innovations' (for a diagonal R they equal the joint ones).
    A joint update would invert S = [[P00 + r1, P00], [P00, P00 + r2]], whose condition number
    P00 / r reaches 10^6 after a gap, and lose digits to rounding (5e-9 on ψ̂ in the tests, far
    above the 1e-9 the fast path is held to); this reference does not.
    ``IMMEstimator`` drives it like any ``KalmanFilter`` (it reads ``likelihood``).

    With ``robust`` = c (a number), each stream's R_i is replaced for that update by
    R_i' = R_i + S_i (u / c − 1) where u = |y_i| / √S_i > c (the robust update of
    ``_fast.robust_r``, written out here apart from it); S_i, the NIS and the log-likelihood are
    then those of the update made, and ``weight`` is the smallest c / u of the frame (1.0 if
    none was discounted, NaN if nothing was observed).
    """

    def __init__(self, dim_x: int, dim_z: int, robust: float | None = None) -> None:
        super().__init__(dim_x=dim_x, dim_z=dim_z)
        self.nis = _NAN
        self._seq_log_likelihood = _NAN
        self.robust = robust
        self.weight = _NAN

    def update(self, z, R=None, H=None):
        if z is None:
            self.nis = _NAN
            self._seq_log_likelihood = _NAN
            self.weight = _NAN
            return super().update(None)
        z = np.asarray(z, dtype=np.float64).reshape(self.dim_z)
        R = self.R if R is None else R
        H = self.H if H is None else H
        nis = 0.0
        ll = 0.0
        weight = 1.0
        for i in np.flatnonzero(np.isfinite(z)):
            H_i = H[i : i + 1]  # (1, dim_x)
            R_i = R[i : i + 1, i : i + 1]  # (1, 1)
            # S_i = H_i P H_i' + R_i, the variance of the innovation update_sequential forms
            S_i = float((H_i @ self.P @ H_i.T + R_i)[0, 0])
            if self.robust is not None:
                # Huber: u = |y_i| / √S_i; beyond c, R_i' = R_i + S_i (u / c − 1), S_i' = S_i / w
                u = abs(float(z[i] - (H_i @ self.x)[0, 0])) / math.sqrt(S_i)
                if u > self.robust:
                    R_i = R_i + S_i * (u / self.robust - 1.0)
                    weight = min(weight, self.robust / u)
                    S_i = float((H_i @ self.P @ H_i.T + R_i)[0, 0])
            self.update_sequential(int(i), z[i], R_i, H_i)
            y_i = float(self.y[i, 0])
            nis += y_i * y_i / S_i
            # log N(y_i; 0, S_i), written out (scipy's logpdf costs ~50 µs a call)
            ll -= 0.5 * (math.log(2.0 * math.pi * S_i) + y_i * y_i / S_i)
        self.nis = nis
        self._seq_log_likelihood = ll
        self.weight = weight
        return None

    @property
    def log_likelihood(self) -> float:
        return self._seq_log_likelihood

    @property
    def likelihood(self) -> float:
        # as KalmanFilter.likelihood: floored so that an IMM mode never gets probability 0
        value = math.exp(self._seq_log_likelihood)
        return value if value > 0.0 else sys.float_info.min


class _FilterpyKalman:
    """``filterpy.kalman.KalmanFilter`` on the model's own dimension d, with the m-step forecast.

    One stream: ``KalmanFilter.update``. Several: ``SequentialKalmanFilter`` (filterpy's
    ``update_sequential`` per finite stream). Same interface as ``_fast.FastKalman`` (``reset``,
    ``step``, ``step1``, ``forecast``, ``forecast_variance``, ``nis``, ``log_likelihood``,
    ``weight``, ``state``). With ``robust`` (c), ``SequentialKalmanFilter`` for any k: it sets
    R per update.

    A horizon of τ seconds (``horizon``): k predictions with F, Q as for the lookahead, then one
    with ``_models.fraction_step``'s F(f dt), Q(f dt) (the model's ``dt``, ``q``, ``tau``), on
    copies with filterpy's functional ``predict``.
    """

    def __init__(
        self,
        model: MotionModel,
        F: NDArray[np.float64],
        Q: NDArray[np.float64],
        r: Sequence[float],
        p0: Sequence[float],
        m: int,
        robust: float | None = None,
        dt: float | None = None,
        q: float | None = None,
        tau: float | None = None,
    ) -> None:
        d = model.dim
        k = len(r)
        self.model, self.dt, self.q, self.tau = model, dt, q, tau
        self.d, self.k, self.m = d, k, m
        self.F = F[:d, :d].copy()  # (d, d)
        self.Q = Q[:d, :d].copy()  # (d, d)
        self.H = np.zeros((k, d))  # (k, d): every stream measures ψ
        self.H[:, 0] = 1.0
        self.R = np.diag(np.asarray(r, dtype=np.float64))  # (k, k)
        self.P0 = np.diag(np.asarray(p0, dtype=np.float64)[:d])  # (d, d)
        if robust is not None:
            self.kf = SequentialKalmanFilter(dim_x=d, dim_z=k, robust=robust)
        elif k == 1:
            self.kf = KalmanFilter(dim_x=d, dim_z=k)
        else:
            self.kf = SequentialKalmanFilter(dim_x=d, dim_z=k)
        self.kf.F, self.kf.Q, self.kf.H, self.kf.R = self.F, self.Q, self.H, self.R
        self.reset()

    def reset(self) -> None:
        self.kf.x = np.zeros((self.d, 1))
        self.kf.P = self.P0.copy()
        self.nis = _NAN
        self.log_likelihood = _NAN
        self.weight = _NAN
        self._forecast()

    def step1(self, z: float, plan: tuple | None = None) -> float:
        return self.step((z,), plan)

    def horizon(self, tau: float) -> tuple[int, tuple[NDArray[np.float64], NDArray[np.float64]] | None]:
        """(k, (F(f dt), Q(f dt)) on the model's block, or None where f = 0) for τ seconds."""
        if self.dt is None or self.q is None:
            raise RuntimeError("this filter was built without dt and q (only its lookahead)")
        k, f = split_horizon(tau, self.dt)
        if f == 0.0:
            return k, None
        F, Q = fraction_step(self.model, self.dt, f, self.q, self.tau)
        d = self.d
        return k, (F[:d, :d].copy(), Q[:d, :d].copy())

    def forecast_at(self, plan: tuple) -> tuple[float, float]:
        """ψ̂ and its variance for ``plan`` (``horizon``); the filter is untouched."""
        return self._ahead(*plan)

    def step(self, zs: Sequence[float], plan: tuple | None = None) -> float:
        kf = self.kf
        z = np.asarray(zs, dtype=np.float64).reshape(self.k)
        ok = np.isfinite(z)
        kf.predict()
        if not ok.any():
            kf.update(None)  # filterpy's missing-measurement branch: the posterior is the prior
            self.nis = _NAN
            self.log_likelihood = _NAN
            self.weight = _NAN
        elif isinstance(kf, SequentialKalmanFilter):
            kf.update(z)  # the finite streams, one at a time (robust: each with its own R')
            self.nis = kf.nis
            self.log_likelihood = kf.log_likelihood
            self.weight = kf.weight
        else:
            kf.update(z.reshape(1, 1))
            self.nis = float((kf.y.T @ kf.SI @ kf.y)[0, 0])
            self.log_likelihood = None  # read from kf when asked (scipy's logpdf is slow)
            self.weight = 1.0
        return self._forecast(plan)

    @property
    def log_likelihood(self) -> float:
        """log N(y; 0, S) of the last step (filterpy computes it lazily, so do we)."""
        if self._log_likelihood is None:
            self._log_likelihood = float(self.kf.log_likelihood)
        return self._log_likelihood

    @log_likelihood.setter
    def log_likelihood(self, value: float | None) -> None:
        self._log_likelihood = value

    def _ahead(
        self, k: int, frac: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
    ) -> tuple[float, float]:
        # k predictions on copies (the functional predict returns new arrays; kf is untouched),
        # then the fractional step's
        x, P = self.kf.x, self.kf.P
        for _ in range(k):
            x, P = kf_predict(x, P, self.F, self.Q)
        if frac is not None:
            x, P = kf_predict(x, P, frac[0], frac[1])
        return float(x[0, 0]), float(P[0, 0])

    def _forecast(self, plan: tuple | None = None) -> float:
        self.forecast, self.forecast_variance = self._ahead(self.m) if plan is None else self._ahead(*plan)
        return self.forecast

    def state(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        x = np.zeros(DIM_X)
        P = np.zeros((DIM_X, DIM_X))
        x[: self.d] = self.kf.x[:, 0]
        P[: self.d, : self.d] = self.kf.P
        return x, P


def _fast_state(engine: FastKalman) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    return unpack_state(engine.s)


def make_kalman_engine(
    model: MotionModel,
    dt: float,
    q: float,
    r: Sequence[float],
    p0: Sequence[float],
    m: int,
    backend: Backend,
    tau: float | None = None,
    robust: float | None = None,
) -> FastKalman | _FilterpyKalman:
    """A Kalman filter of ``model`` with frame period dt (s), intensity q, per-stream R (rad²),
    prior variances p0 and lookahead m, on ``backend``; ``tau`` (s) is the DAMPED model's,
    ``robust`` the threshold c of the Huber update (None: Gaussian)."""
    F = transition_matrix(model, dt, tau)
    Q = process_noise(model, dt, q, tau)
    if backend is Backend.FILTERPY:
        return _FilterpyKalman(model, F, Q, r, p0, m, robust, dt, q, tau)
    a, qm = forecast_row(F, Q, m)
    s0 = pack_state(np.zeros(DIM_X), np.diag(np.asarray(p0, dtype=np.float64)))
    horizons = Horizons(model, F, Q, dt, q, tau)
    a3 = (float(a[0]), float(a[1]), float(a[2]))
    return FastKalman(pack_f(F), pack_q(Q), r, s0, a3, qm, robust, horizons)


def tau_bounds(dt: float) -> tuple[float, float]:
    """The range (s) ``fit`` searches a DAMPED model's τ in: ``TAU_MIN_FRAMES`` frames … ``TAU_MAX``."""
    return TAU_MIN_FRAMES * dt, max(TAU_MAX, TAU_MIN_FRAMES * dt)


class NoiseFit(NamedTuple):
    """What ``fit_kalman_noise`` found (see there)."""

    q: float
    r: list[float]
    nll: float
    tau: float | None
    at_bound: tuple[str, ...]


def fit_kalman_noise(
    model: MotionModel,
    train: Sequence[Series],
    dt: float,
    q0: float,
    r0: Sequence[float],
    free_r: Sequence[int],
    p0: Sequence[float],
    max_frames: int,
    decades: float,
    tau0: float | None = None,
    robust: float | None = None,
    r_floor: Sequence[float] | None = None,
) -> NoiseFit:
    """Maximum-likelihood q (and R of the streams in ``free_r``, and a DAMPED model's τ) of a
    Kalman filter of ``model``.

    Minimises −Σ log N(y_n; 0, S_n) of the one-step innovations over the training frames
    (``fit_chunks``), in log-parameters, on the fast backend. q and R span their start
    × 10^(± ``decades``), R never below ``r_floor`` (one value per stream in ``free_r``); τ
    (DAMPED, starting at ``tau0``) spans ``tau_bounds(dt)``. With ``robust`` (c), the
    likelihood is the robust filter's (each S that of the update it made).

    Returns
    -------
    NoiseFit
        ``q``; ``r`` of every stream (those not in ``free_r`` as given in ``r0``); ``nll``, the
        negative log-likelihood per observed frame at the optimum (NaN with no observation);
        ``tau``, the DAMPED model's time constant (s; ``tau0`` where nothing was observed, None
        for the other models); ``at_bound``, the parameters that ended on an edge of their
        search (``"q"``, ``"tau"``, ``"r[c]"``).
    """
    chunks = fit_chunks(train, max_frames)
    r = [float(v) for v in r0]
    damped = model is MotionModel.DAMPED
    if damped:
        lo, hi = tau_bounds(dt)
        tau0 = min(max(check_tau(tau0, "fit: tau"), lo), hi)
        log_lo, log_hi = math.log(lo), math.log(hi)
    else:
        tau0 = None
    if not has_observations(chunks):
        warnings.warn(
            f"Kalman {model.name}: no finite observation in the training series; keeping the default noise levels",
            stacklevel=3,
        )
        return NoiseFit(q0, r, _NAN, tau0, ())
    n_obs = int(sum(np.isfinite(c).any(axis=1).sum() for c in chunks))
    # θ = [log q, (log τ,) log R of each free stream]
    n_tau = 1 if damped else 0

    def unpack(theta: NDArray[np.float64]) -> tuple[float, list[float], float | None]:
        rr = list(r)
        for c, t in zip(free_r, theta[1 + n_tau :]):
            rr[c] = math.exp(t)
        # τ kept inside its range (the box of the search around log τ0 is wider than it)
        tau = math.exp(min(max(float(theta[1]), log_lo), log_hi)) if damped else None
        return math.exp(theta[0]), rr, tau

    def nll(theta: NDArray[np.float64]) -> float:
        q, rr, tau = unpack(theta)
        engine = make_kalman_engine(model, dt, q, rr, p0, 0, Backend.FAST, tau, robust)
        assert isinstance(engine, FastKalman)
        return sum(engine.negative_log_likelihood(c) for c in chunks)

    start = [math.log(q0)]
    half = [decades * _LN10]
    names = ["q"]
    if damped:
        start.append(math.log(tau0))
        half.append(max(math.log(tau0) - log_lo, log_hi - math.log(tau0)))
        names.append("tau")
    floors = list(r_floor) if r_floor is not None else [None] * len(free_r)
    if len(floors) != len(free_r):
        raise ValueError(f"r_floor has {len(floors)} values for {len(free_r)} free stream(s)")
    start += [math.log(max(r[c], f if f is not None else 0.0)) for c, f in zip(free_r, floors)]
    half += [decades * _LN10] * len(free_r)
    names += [f"r[{c}]" for c in free_r]
    lower = [None] * (1 + n_tau) + [None if f is None else math.log(f) for f in floors]
    found = minimize_log(nll, start, half, xatol=0.05, max_evals=200, lower=lower)
    theta = found.theta
    at = list(found.at_bound)
    if damped:  # on τ's own range, not the wider box of the search
        at[1] = near_edge(float(theta[1]), log_lo, log_hi)
    q, r, tau = unpack(theta)
    return NoiseFit(q, r, nll(theta) / n_obs, tau, tuple(n for n, b in zip(names, at) if b))


class ForecastFit(NamedTuple):
    """What ``forecast_search`` found (see there)."""

    theta: NDArray[np.float64]
    accepted: bool
    check_start: float
    check_best: float
    at_bound: tuple[str, ...]


def forecast_search(
    make: Callable[[NDArray[np.float64]], Any],
    blocks: Sequence[tuple[NDArray[np.float64], NDArray[np.float64]]],
    m: int,
    params: Sequence[tuple[str, float, float | None, float | None]],
    half_q: float,
) -> ForecastFit:
    """Minimise the m-step forecast MSE over log-parameters θ (``minimize_log``,
    ``FORECAST_EVALS`` evaluations) on half the blocks, and keep the optimum only if it also
    forecasts the other half better than the start (the likelihood's parameters).

    ``make(θ)`` builds the fast engine. ``params`` holds (name, start, low, high) of each
    log-parameter: a parameter with edges is searched between them, one without (None, None)
    over start ± ``half_q``. The search runs on the even-numbered blocks and is checked on the
    odd-numbered ones (with a single block, on it alone): a handful of parameters chosen on a
    few thousand frames can fit the noise of those frames, which the held-out half shows.

    Returns
    -------
    ForecastFit
        ``theta`` (the optimum if ``accepted``, else the start), the held-out MSE of the start
        and of the optimum (rad²), and the parameters of an accepted optimum on an edge.
    """
    search = list(blocks[0::2])
    check = list(blocks[1::2]) or search

    def mse(theta: NDArray[np.float64], on: Sequence[tuple[NDArray[np.float64], NDArray[np.float64]]]) -> float:
        return forecast_mse(make(theta).forecasts, on, m)

    start = np.array([p[1] for p in params], dtype=np.float64)
    half = [half_q if p[2] is None else max(p[1] - p[2], p[3] - p[1]) for p in params]  # type: ignore[operator]
    found = minimize_log(
        lambda th: mse(th, search),
        start,
        half,
        0.05,
        FORECAST_EVALS,
        lower=[p[2] for p in params],
        upper=[p[3] for p in params],
    )
    before, after = mse(start, check), mse(found.theta, check)
    if after < before:
        at = tuple(p[0] for p, b in zip(params, found.at_bound) if b)
        return ForecastFit(found.theta, True, before, after, at)
    return ForecastFit(start, False, before, after, ())


def choose_forecast_data(
    train: Sequence[Series], val: Sequence[Series] | None, m: int, max_frames: int
) -> tuple[list[tuple[NDArray[np.float64], NDArray[np.float64]]], str]:
    """The blocks the forecast objective scores on and where they come from: the validation and
    the training series together (``"validation+training"``; ``"training"`` without validation
    series), if they hold at least ``MIN_FORECAST_PAIRS`` scorable frames at m, else none
    (``"none"``).

    The validation series come first, and the blocks are spread over all series
    (``forecast_blocks``). The validation part alone is not enough: in a split in time it is a
    short stretch of each session, and on the project's own world an IMM tuned on it alone (vis
    stream, m = 1) reached a validation MSE of 5.0e-5 rad² and 2.0e-3 on the sessions' other
    frames, where the likelihood's parameters gave 7.3e-4 and 1.7e-3: a handful of parameters
    chosen on a few seconds of each session overfit them.
    """
    pooled = [*(val or []), *train]
    blocks = forecast_blocks(pooled, max_frames)
    if count_forecast_pairs(blocks, m) >= MIN_FORECAST_PAIRS:
        return blocks, "validation+training" if val else "training"
    return [], "none"


def forecast_data_or_warn(
    name: str, train: Sequence[Series], val: Sequence[Series] | None, m: int, info: dict[str, Any]
) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """``choose_forecast_data``'s blocks, with where they come from in ``info["forecast_data"]``
    and a ``FitWarning`` where there are none (the likelihood's parameters are kept)."""
    blocks, where = choose_forecast_data(train, val, m, FORECAST_FRAMES)
    info["forecast_data"] = where
    if not blocks:
        warnings.warn(
            f"{name}: too few frames with a target {m} frames on for the forecast objective;"
            " keeping the likelihood's parameters",
            FitWarning,
            stacklevel=4,
        )
    return blocks


def forecast_summary(found: ForecastFit) -> dict[str, Any]:
    """The forecast stage's entries of ``fit_info``."""
    return {
        "objective": FitObjective.FORECAST.value,
        "forecast_accepted": found.accepted,
        "forecast_mse": found.check_best if found.accepted else found.check_start,
        "forecast_mse_likelihood": found.check_start,
    }


#: The forecast objective needs at least this many frames with a finite target m frames on.
MIN_FORECAST_PAIRS = 50


class KalmanPredictor(SavedAsFilterFile, EngineForecasts, BasePredictor):
    """ψ̂[n + m] from a Kalman filter with a constant-velocity, constant-acceleration or damped model.

    Parameters
    ----------
    model : MotionModel
        ``MotionModel.CV`` (default), ``MotionModel.CA``, ``MotionModel.HOLD`` (a random walk) or
        ``MotionModel.DAMPED`` (a velocity that relaxes to 0 with time constant τ: a forecast
        that stops, within τ |ψ̇| of the estimate, however far ahead).
    lookahead : int
        m, frames ahead (>= 0; m = 0 gives the filtered ψ at frame n).
    backend : Backend
        ``Backend.FAST`` (default) or ``Backend.FILTERPY`` (the reference); same outputs.
    config : KalmanConfig, optional
        Defaults before ``fit`` and settings of the fit.
    name : str, optional
        Default ``"Kalman" + model.name`` (``KalmanCV``, ``KalmanCA``, ``KalmanDAMPED``), with
        ``Robust`` appended where ``config.robust`` is set (``KalmanDAMPEDRobust``).

    Attributes
    ----------
    dt_ : float
        Frame period (s) measured on the training series (after ``fit``).
    q_ : float
        Process-noise intensity found by maximum likelihood (after ``fit``).
    tau_ : float
        DAMPED only: the velocity's time constant (s) found by maximum likelihood with q.
    r_ : ndarray, shape (k,)
        Measurement-noise variance of each stream, rad² (after ``fit``).
    nll_ : float
        Negative log-likelihood per observed training frame at the fitted parameters.
    forecast : float
        ψ̂[n + m] (rad) after the last ``step`` (from the prior after ``reset``); after
        ``step(z, horizon=τ)``, ψ̂ τ seconds after frame n.
    forecast_variance : float
        Its variance (rad²).
    nis : float
        Normalised innovation squared of the last step (NaN if nothing was observed); its mean
        over a session is 1 × (number of streams observed) for a well-tuned filter.
    log_likelihood : float
        Log-likelihood of the last step's observations (NaN if none).
    weight : float
        The robust update's smallest weight at the last step (``config.robust``): 1.0 for a
        full-weight update (always for the Gaussian filter), < 1 where an observation was
        discounted, NaN if nothing was observed.
    x, P : ndarray, shapes (3,), (3, 3)
        Posterior state [ψ, ψ̇, ψ̈] (rad, rad/s, rad/s²) and covariance after the last step
        (zeros in the derivatives the model does not use).
    F, Q, R : ndarray, shapes (3, 3), (3, 3), (k, k)
        The transition, process-noise and measurement-noise matrices in use.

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
    Before ``fit`` the filter runs on the defaults of ``config`` (``requires_fit`` is False).
    ``step`` changes the filter state; the forecast is computed from copies and never changes
    it. Before the first finite observation the forecast is the prior's (ψ̂ = 0 with a variance
    of about ``p0[0]``): every output is finite from the first frame on.

    **Any horizon** (``takes_horizon``): ``forecast_at(τ)``, ``forecast_variance_at(τ)``,
    ``step(z, horizon=τ)``, ``predict_series(series, horizons)`` and ``trace(series, horizons)``
    forecast τ seconds ahead. With τ/dt = k + f (k whole frames, f ∈ [0, 1);
    ``_models.split_horizon``): ψ̂ = (F(f dt) F^k x)[0] = (F(τ) x)[0] (the models are semigroups),
    and the variance is the k-step one, F^k P F^kᵀ + Σ_{j<k} F^j Q F^jᵀ, carried through one more
    step of f dt with that step's own noise (``_models.fraction_step``: 0 at f = 0, Q at f = 1).
    At τ = m dt this is the m-step forecast exactly (bit for bit on both backends), and it is
    continuous in τ.
    """

    n_streams = 1
    requires_fit = False
    handles_missing = True
    gives_variance = True
    checks_observations = True
    takes_horizon = True

    def __init__(
        self,
        model: MotionModel | str = MotionModel.CV,
        lookahead: int = 1,
        backend: Backend | str = Backend.FAST,
        config: KalmanConfig | None = None,
        name: str | None = None,
    ) -> None:
        self.model = coerce_enum(model, MotionModel, f"{type(self).__name__}: model")
        self.backend = coerce_enum(backend, Backend, f"{type(self).__name__}: backend")
        self.config = config if config is not None else KalmanConfig()
        if not isinstance(self.config, KalmanConfig):
            raise TypeError(f"config must be a KalmanConfig, got {type(self.config).__name__}")
        self.name = name if name is not None else self._default_name()
        self._m = check_lookahead(lookahead, self.name)
        cfg = self.config
        self._dt = cfg.dt
        self._q = cfg.q if cfg.q is not None else DEFAULT_Q[self.model]
        self._tau = cfg.tau if self.model is MotionModel.DAMPED else None
        self._c = cfg.robust
        self._r = stream_r(cfg.r, self.n_streams, self.name)
        self._build()

    def _default_name(self) -> str:
        return f"Kalman{self.model.name}" + ("Robust" if self.config.robust is not None else "")

    # -- parameters in use ------------------------------------------------------------------
    @property
    def lookahead(self) -> int:  # type: ignore[override]
        """m, frames ahead. Setting it keeps the fitted noise levels and resets the filter."""
        return self._m

    @lookahead.setter
    def lookahead(self, value: int) -> None:
        self._m = check_lookahead(value, self.name)
        self._build()

    def _build(self) -> None:
        self._engine = make_kalman_engine(
            self.model, self._dt, self._q, self._r, self.config.p0, self._m, self.backend, self._tau,
            self._c,
        )  # fmt: skip

    @property
    def dt(self) -> float:
        """The frame period (s) the filter runs on: ``dt_`` after ``fit``, ``config.dt`` before."""
        return float(self._dt)

    @property
    def tau(self) -> float | None:
        """The DAMPED model's time constant (s) in use: ``tau_`` after ``fit``, ``config.tau``
        before; None for the other models."""
        return self._tau

    @property
    def F(self) -> NDArray[np.float64]:
        return transition_matrix(self.model, self._dt, self._tau)

    @property
    def Q(self) -> NDArray[np.float64]:
        return process_noise(self.model, self._dt, self._q, self._tau)

    @property
    def R(self) -> NDArray[np.float64]:
        return np.diag(np.asarray(self._r, dtype=np.float64))

    # -- state ------------------------------------------------------------------------------
    @property
    def forecast(self) -> float:
        return float(self._engine.forecast)

    @property
    def forecast_variance(self) -> float:
        return float(self._engine.forecast_variance)

    @property
    def nis(self) -> float:
        return float(self._engine.nis)

    @property
    def log_likelihood(self) -> float:
        return float(self._engine.log_likelihood)

    @property
    def weight(self) -> float:
        return float(self._engine.weight)

    @property
    def x(self) -> NDArray[np.float64]:
        return self._state()[0]

    @property
    def P(self) -> NDArray[np.float64]:
        return self._state()[1]

    def _state(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        if isinstance(self._engine, FastKalman):
            return _fast_state(self._engine)
        return self._engine.state()

    # -- the algorithm ----------------------------------------------------------------------
    def _fit(self, train: list[Series], val: list[Series] | None) -> None:
        # 1. the likelihood stage (reused at another lookahead on the same training data)
        cfg = self.config
        key = data_fingerprint(train, cfg, self.model, type(self).__name__)
        cached = getattr(self, "_likelihood_fit", None)
        if cached is not None and cached[0] == key:
            dt, ml, own = cached[1]
        else:
            dt = training_dt(train, self.name)
            robust = cfg.robust is not None
            ref = reference_r(train, robust) if cfg.fit_r_from_reference else [None] * self.n_streams
            own = self_referenced(train) if cfg.fit_r_from_reference else [False] * self.n_streams
            r0 = [v if v is not None else d for v, d in zip(ref, stream_r(cfg.r, len(ref), self.name))]
            free = [c for c, v in enumerate(ref) if v is None]
            floors = [resolution_floor(train, c, cfg.resolution) for c in free]
            q0 = cfg.q if cfg.q is not None else DEFAULT_Q[self.model]
            ml = fit_kalman_noise(
                self.model, train, dt, q0, r0, free, cfg.p0, cfg.max_fit_frames, cfg.search_decades, cfg.tau,
                cfg.robust, floors,
            )  # fmt: skip
            self._likelihood_fit = (key, (dt, ml, own))
        q, tau, c, at_bound = ml.q, ml.tau, cfg.robust, list(ml.at_bound)
        info: dict[str, Any] = {
            "objective": FitObjective.LIKELIHOOD.value,
            "lookahead": self._m,
            "self_referenced": list(own),
            "likelihood": {"q": ml.q, "tau": ml.tau, "r": list(ml.r), "nll": ml.nll, "at_bound": list(ml.at_bound)},
        }
        # 2. the forecast stage: q (and τ) again by the m-step error, R kept
        if cfg.fit_objective is FitObjective.FORECAST:
            blocks = forecast_data_or_warn(self.name, train, val, self._m, info)
            if blocks:
                q, tau, c, found = self._fit_forecast(blocks, dt, ml.r, q, tau)
                info.update(forecast_summary(found))
                if found.accepted:
                    at_bound = [n for n in at_bound if n.startswith("r[")] + list(found.at_bound)
        info["at_bound"] = at_bound
        self._set_fitted(dt_=dt, q_=q, r_=ml.r, nll_=ml.nll, tau_=tau, robust_=c)
        self._fit_info = info
        warn_at_bound(self.name, at_bound)

    def _fit_forecast(
        self,
        blocks: list[tuple[NDArray[np.float64], NDArray[np.float64]]],
        dt: float,
        r: list[float],
        q: float,
        tau: float | None,
    ) -> tuple[float, float | None, float | None, ForecastFit]:
        """The forecast stage of ``_fit``: log q (log τ, log c) by the m-step forecast MSE, R
        kept; q, τ, c (the likelihood's where the search's optimum is not kept) and the search."""
        cfg = self.config
        m = self._m
        params: list[tuple[str, float, float | None, float | None]] = [("q", math.log(q), None, None)]
        if tau is not None:
            lo, hi = tau_bounds(dt)
            params.append(("tau", math.log(tau), math.log(lo), math.log(hi)))
        if cfg.robust is not None:
            params.append(("robust", math.log(cfg.robust), math.log(ROBUST_RANGE[0]), math.log(ROBUST_RANGE[1])))  # type: ignore[arg-type]
        i_tau = 1 if tau is not None else None
        i_c = len(params) - 1 if cfg.robust is not None else None

        def unpack(theta: NDArray[np.float64]) -> tuple[float, float | None, float | None]:
            return (
                math.exp(theta[0]),
                math.exp(theta[i_tau]) if i_tau is not None else None,
                math.exp(theta[i_c]) if i_c is not None else None,
            )

        def make(theta: NDArray[np.float64]) -> FastKalman:
            qq, t, c = unpack(theta)
            e = make_kalman_engine(self.model, dt, qq, r, cfg.p0, m, Backend.FAST, t, c)
            assert isinstance(e, FastKalman)
            return e

        found = forecast_search(make, blocks, m, params, cfg.search_decades * _LN10)
        if not found.accepted:  # the likelihood's parameters, exactly
            return q, tau, cfg.robust, found
        qq, t, c = unpack(found.theta)
        return qq, t, c, found

    @property
    def fit_info(self) -> dict[str, Any] | None:
        """How the last ``fit`` in this process chose the parameters (None before one, and for a
        filter loaded from a file): ``objective`` (``"likelihood"`` or ``"forecast"``),
        ``lookahead`` (m at fit time), ``self_referenced`` (per stream: R searched, not taken
        from the reference), ``likelihood`` (that stage's q, τ, R, nll and bounds), with the
        forecast objective ``forecast_data`` (``"validation"``, ``"training"`` or ``"none"``)
        and ``forecast_mse`` (rad²), and ``at_bound``: the parameters in use that ended on an
        edge of their search (a ``FitBoundWarning`` names them too)."""
        return getattr(self, "_fit_info", None)

    def _set_fitted(
        self,
        *,
        dt_: float,
        q_: float,
        r_: Sequence[float],
        nll_: float,
        tau_: float | None = None,
        robust_: float | None = None,
    ) -> None:
        """Take the fitted parameters (from ``_fit``, or from a saved file) and rebuild the filter.

        ``tau_`` is given for a DAMPED model (and only for it: ``ValueError`` otherwise).
        ``robust_`` is the robust update's threshold c in use where ``config.robust`` is set
        (None: the configured c; the forecast objective fits it); ignored otherwise.
        """
        if (tau_ is not None) != (self.model is MotionModel.DAMPED):
            raise ValueError(f"{self.name}: tau_ is fitted for a DAMPED model only (model {self.model.name})")
        self.dt_, self.q_, self.r_, self.nll_ = dt_, q_, np.asarray(r_), nll_
        self._dt, self._q, self._r = dt_, q_, list(r_)
        if tau_ is not None:
            self.tau_ = self._tau = check_tau(tau_, f"{self.name}: tau_")
        if self.config.robust is not None:
            c = self.config.robust if robust_ is None else robust_
            _check_positive(f"{self.name}: robust_", c)
            self.robust_ = self._c = float(c)
        self._build()

    def _reset(self) -> None:
        self._engine.reset()

    def _step(self, z: float | ArrayLike) -> float:
        # step has checked z (checks_observations): a float, NaN or finite within the bound
        return self._engine.step1(float(z))  # type: ignore[arg-type]

    def _step_at(self, z: float | ArrayLike, tau: float) -> float:
        # z as in _step (a tuple of floats for a fusion filter); τ checked by step
        engine = self._engine
        if self.n_streams == 1:
            return engine.step1(float(z), engine.horizon(tau))  # type: ignore[arg-type]
        return engine.step(z, engine.horizon(tau))  # type: ignore[arg-type]

    def _rows(self, series: Series) -> list:
        # Python floats, as step() converts them, so the loop below equals a loop of step()
        return series.z[:, 0].tolist() if self.n_streams == 1 else series.z.tolist()

    def _predict_series(self, series: Series) -> NDArray[np.float64]:
        engine = self._engine
        engine.reset()
        step = engine.step1 if self.n_streams == 1 else engine.step
        return np.array([step(z) for z in self._rows(series)], dtype=np.float64)

    def _predict_series_at(self, series: Series, tau: NDArray[np.float64]) -> NDArray[np.float64]:
        engine = self._engine
        engine.reset()
        step = engine.step1 if self.n_streams == 1 else engine.step
        plans = self._plans(tau, len(series))
        return np.array([step(z, p) for z, p in zip(self._rows(series), plans)], dtype=np.float64)

    def trace(self, series: Series, horizons: ArrayLike | None = None) -> FilterTrace:
        """Reset, run over ``series`` and return every frame's outputs (``FilterTrace``), the
        robust update's weights included (1.0 where an observation had full weight).

        The forecasts equal ``predict_series(series, horizons)`` (``horizons``: one τ per frame,
        s; None: the lookahead), and the variances are theirs; the state is left after the last
        frame.
        """
        self._check_fitted()
        self._check_series(series)
        tau = None if horizons is None else check_horizons(horizons, len(series), self.name)
        engine = self._engine
        engine.reset()
        step = engine.step1 if self.n_streams == 1 else engine.step
        n = len(series)
        out = np.empty((5, n))
        plans = self._plans(tau, n)
        for i, z in enumerate(self._rows(series)):
            out[0, i] = step(z, plans[i])
            out[1, i] = engine.forecast_variance
            out[2, i] = engine.nis
            out[3, i] = engine.log_likelihood
            out[4, i] = engine.weight
        return FilterTrace(out[0], out[1], out[2], out[3], weight=out[4])

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(model={self.model.name}, lookahead={self._m},"
            f" backend={self.backend.name}, robust={self.config.robust!r}, name={self.name!r})"
        )
