"""The fast exact path: the Kalman and IMM recursions of ``kalman``/``imm`` on plain Python floats.

The same mathematics as ``filterpy.kalman.KalmanFilter`` and ``IMMEstimator`` (the reference,
``Backend.FILTERPY``), written for what this project filters: the shared state
``x = [ψ, ψ̇, ψ̈]`` (``_models``), an upper-triangular F with ``F[0, 0] = 1``, and scalar
measurements of ψ (``H = [1, 0, 0]`` for every stream). In CPython a small numpy call costs about
a microsecond, more than the arithmetic of a whole 3-state step, so the state is a tuple of nine
floats and every matrix product is written out on its non-zero entries:

    s = (x0, x1, x2, p00, p01, p02, p11, p12, p22)     # x and the upper triangle of P

Several streams (fusion) are applied as sequential scalar updates. For a diagonal R this is
exact: the state, the covariance, the normalised innovation squared and the log-likelihood equal
those of the joint update (the joint Gaussian factorises as p(z1) p(z2 | z1)); the 1-D innovation
has a closed-form inverse 1/S. The covariance update is Joseph's form, as filterpy's.

**A horizon in seconds** (``_models``, "A horizon in seconds"): ``Horizons`` turns τ (s) into
what ψ̂ and its variance need from a posterior, b and c with ψ̂ = b·x and var = b P bᵀ + c
(b the first row of F(f dt) F^k, c = (F(f dt) Q_k F(f dt)ᵀ)[0, 0] + Q(f dt)[0, 0] with
Q_k = Σ_{j<k} F^j Q F^jᵀ); F^k and Q_k are tabulated once per filter as ``forecast_row`` forms
them, so a whole number of frames gives exactly the lookahead's numbers. ``Chain`` gives the IMM's
M(u) (``_models.ChainPower``) as plain floats: M^u = Σ_l λ_l^u E_l from M's spectrum, or the
interpolation between whole powers. ``step`` and ``step1`` take such a plan for the frame's
forecast (None: the lookahead's, the arithmetic of before).

Nothing here checks its inputs: ``kalman`` and ``imm`` do, once, at construction.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from estimators._models import (
    ChainPower,
    MotionModel,
    chain_power,
    chain_spectrum,
    fraction_row,
    markov_power,
    split_horizon,
)

__all__ = [
    "Chain",
    "FastIMM",
    "FastKalman",
    "Horizons",
    "IMMHorizons",
    "pack_f",
    "pack_q",
    "pack_state",
    "robust_r",
    "unpack_state",
]

#: log(2π), for the Gaussian log-likelihood of an innovation.
LOG_2PI = math.log(2.0 * math.pi)
#: The smallest likelihood a mode may have relative to the most likely mode's (filterpy's floor,
#: applied to the ratio since the posteriors are formed in log space), so that a mode never dies.
LIKELIHOOD_FLOOR = sys.float_info.min
_NAN = float("nan")

State = tuple[float, float, float, float, float, float, float, float, float]
FRow = tuple[float, float, float, float, float]  # (f01, f02, f11, f12, f22)
QRow = tuple[float, float, float, float, float, float]  # (q00, q01, q02, q11, q12, q22)


# -- packing ------------------------------------------------------------------------------------
def pack_f(F: NDArray[np.float64]) -> FRow:
    """The free entries (f01, f02, f11, f12, f22) of an upper-triangular F with F[0, 0] = 1."""
    if F[0, 0] != 1.0 or F[1, 0] != 0.0 or F[2, 0] != 0.0 or F[2, 1] != 0.0:
        raise ValueError(f"the fast path needs an upper-triangular F with F[0, 0] = 1, got {F}")
    return (float(F[0, 1]), float(F[0, 2]), float(F[1, 1]), float(F[1, 2]), float(F[2, 2]))


def pack_q(Q: NDArray[np.float64]) -> QRow:
    """The upper triangle (q00, q01, q02, q11, q12, q22) of a symmetric 3 × 3 Q."""
    return (
        float(Q[0, 0]), float(Q[0, 1]), float(Q[0, 2]),
        float(Q[1, 1]), float(Q[1, 2]), float(Q[2, 2]),
    )  # fmt: skip


def pack_state(x: NDArray[np.float64], P: NDArray[np.float64]) -> State:
    """(x, P) with x of shape (3,) and P of shape (3, 3) as the nine-float state tuple."""
    x = np.asarray(x, dtype=np.float64).reshape(3)
    return (
        float(x[0]), float(x[1]), float(x[2]),
        float(P[0, 0]), float(P[0, 1]), float(P[0, 2]),
        float(P[1, 1]), float(P[1, 2]), float(P[2, 2]),
    )  # fmt: skip


def unpack_state(s: Sequence[float]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The state tuple as x, shape (3,), and the symmetric P, shape (3, 3)."""
    x0, x1, x2, p00, p01, p02, p11, p12, p22 = s
    x = np.array([x0, x1, x2])
    P = np.array([[p00, p01, p02], [p01, p11, p12], [p02, p12, p22]])
    return x, P


# -- the two steps of a Kalman filter -------------------------------------------------------------
def predict(s: State, f: FRow, q: QRow) -> State:
    """One prediction: x ← F x, P ← F P F' + Q (F upper triangular, F[0, 0] = 1)."""
    x0, x1, x2, p00, p01, p02, p11, p12, p22 = s
    f01, f02, f11, f12, f22 = f
    # x = Fx
    y0 = x0 + f01 * x1 + f02 * x2
    y1 = f11 * x1 + f12 * x2
    y2 = f22 * x2
    # A = FP (rows 0 and 1 in full; row 2 only where needed)
    a00 = p00 + f01 * p01 + f02 * p02
    a01 = p01 + f01 * p11 + f02 * p12
    a02 = p02 + f01 * p12 + f02 * p22
    a11 = f11 * p11 + f12 * p12
    a12 = f11 * p12 + f12 * p22
    # P = AF' + Q, upper triangle: (AF')_ab = Σ_c A_ac F_bc
    return (
        y0,
        y1,
        y2,
        a00 + f01 * a01 + f02 * a02 + q[0],
        f11 * a01 + f12 * a02 + q[1],
        f22 * a02 + q[2],
        f11 * a11 + f12 * a12 + q[3],
        f22 * a12 + q[4],
        f22 * (f22 * p22) + q[5],
    )


def update(s: State, z: float, r: float) -> tuple[State, float, float]:
    """One scalar measurement z of ψ with noise variance r (H = [1, 0, 0]).

    Returns
    -------
    s : State
        The posterior.
    y : float
        The innovation z − ψ̂ (rad).
    S : float
        Its variance (rad²).
    """
    x0, x1, x2, p00, p01, p02, p11, p12, p22 = s
    # y = z - Hx
    y = z - x0
    # S = HPH' + R
    S = p00 + r
    # K = PH' S^-1 (a 1-D innovation: S^-1 is 1/S, no matrix inverse)
    si = 1.0 / S
    k0 = p00 * si
    k1 = p01 * si
    k2 = p02 * si
    # P = (I-KH)P(I-KH)' + KRK' (Joseph's form, as filterpy: it stays symmetric positive
    # semi-definite under rounding, where P - KHP may not). B = (I-KH)P, B_ab = P_ab - K_a P_0b,
    # then P_ab = B_ab - B_a0 K_b + r K_a K_b.
    b00 = p00 - k0 * p00
    b10 = p01 - k1 * p00
    b20 = p02 - k2 * p00
    return (
        (
            # x = x + Ky
            x0 + k0 * y,
            x1 + k1 * y,
            x2 + k2 * y,
            b00 - b00 * k0 + r * k0 * k0,
            (p01 - k0 * p01) - b00 * k1 + r * k0 * k1,
            (p02 - k0 * p02) - b00 * k2 + r * k0 * k2,
            (p11 - k1 * p01) - b10 * k1 + r * k1 * k1,
            (p12 - k1 * p02) - b10 * k2 + r * k1 * k2,
            (p22 - k2 * p02) - b20 * k2 + r * k2 * k2,
        ),
        y,
        S,
    )


def robust_r(y: float, S: float, r: float, c: float) -> tuple[float, float]:
    """The measurement noise of a Huber-weighted update (one IRLS step) and its weight.

    With the normalised innovation u = |y| / √S (S = P00 + r) and Huber's weight
    w = ψ_c(u) / u = min(1, c / u), the measurement is applied with the noise r' that makes the
    innovation variance S' = P00 + r' equal to S / w:

        r' = r + S (u / c − 1)   (u > c; else r' = r, w = 1).

    The correction K' y = P H' y w / S = P H' sign(y) c / √S is then that of a measurement
    exactly c innovation standard deviations away (Huber's ψ_c on u); the covariance update is
    the Kalman update for r' (Joseph form), so P stays symmetric positive definite. y and S are
    those of the prior, which the update does not change, so one step is the fixed point.

    Returns
    -------
    r_used : float
        r' (rad²).
    w : float
        The weight, in (0, 1]; exactly 1.0 when the measurement is not discounted.
    """
    u = abs(y) / math.sqrt(S)
    if u > c:
        return r + S * (u / c - 1.0), c / u
    return r, 1.0


def _psi_forecast(s: State, a: tuple[float, float, float], qm: float) -> tuple[float, float]:
    """ψ̂ = a·x and its variance a P a' + q_m (a: first row of F^m)."""
    x0, x1, x2, p00, p01, p02, p11, p12, p22 = s
    a0, a1, a2 = a
    mean = a0 * x0 + a1 * x1 + a2 * x2
    var = a0 * (a0 * p00 + 2.0 * (a1 * p01 + a2 * p02)) + a1 * (a1 * p11 + 2.0 * a2 * p12) + a2 * a2 * p22 + qm
    return mean, var


# -- horizons in seconds ----------------------------------------------------------------------------
#: Whole frames of F^k and Q_k a ``Horizons`` keeps (34 s at 30 fps); a longer horizon forms them
#: by repeated squaring each time (log2 k products).
TABLE_FRAMES = 1024

Row = tuple[tuple[float, float, float], float]  # (b, c): ψ̂ = b·x, var = b P b' + c


class Horizons:
    """The forecast of ψ over a horizon τ (s) for one motion model: the plan (b, c) of ``row``.

    Parameters
    ----------
    model : MotionModel
    F, Q : ndarray, shape (3, 3)
        The model's transition and process noise over one frame.
    dt : float
        Frame period (s).
    q : float
        The model's noise intensity (for the fractional step, ``_models.fraction_row``).
    tau : float or None
        DAMPED's time constant (s).

    Nothing is computed before the first horizon is asked for (the fit builds many filters).
    """

    __slots__ = ("F", "Q", "dt", "fk", "last", "model", "q", "qk", "tail", "tau")

    def __init__(
        self,
        model: MotionModel,
        F: NDArray[np.float64],
        Q: NDArray[np.float64],
        dt: float,
        q: float,
        tau: float | None = None,
    ) -> None:
        self.model, self.F, self.Q, self.dt, self.q, self.tau = model, F, Q, float(dt), float(q), tau
        self.fk: list[tuple[float, ...]] = []  # F^k: (f00, f01, f02, f11, f12, f22)
        self.qk: list[QRow] = []  # Q_k = Σ_{j<k} F^j Q F^j', upper triangle
        self.tail: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None  # the last F^k, Q_k
        self.last: tuple[float, Row] | None = None  # the last τ asked for and its plan

    def _powers(self, k: int) -> tuple[tuple[float, ...], QRow]:
        """F^k and Q_k as packed floats: from the table (extended as ``forecast_row`` iterates,
        so the numbers are its own), or by repeated squaring beyond ``TABLE_FRAMES``."""
        if k < len(self.fk):
            return self.fk[k], self.qk[k]
        F, Q = self.F, self.Q
        if k >= TABLE_FRAMES:
            # (F^a, Q_a) then (F^b, Q_b): F^(a+b) = F^b F^a, Q_(a+b) = F^b Q_a F^b' + Q_b
            Fk, Qk = np.eye(3), np.zeros((3, 3))
            Fb, Qb = F, Q
            n = k
            while n:
                if n & 1:
                    Fk, Qk = Fb @ Fk, Fb @ Qk @ Fb.T + Qb
                Fb, Qb = Fb @ Fb, Fb @ Qb @ Fb.T + Qb
                n >>= 1
            return _pack_fk(Fk), pack_q(Qk)
        if not self.fk:
            self.tail = np.eye(3), np.zeros((3, 3))
            self.fk.append(_pack_fk(self.tail[0]))
            self.qk.append(pack_q(self.tail[1]))
        # from the last matrices themselves (a rounded F Q F' is not exactly symmetric, so its
        # packed upper triangle would not continue forecast_row's sequence)
        assert self.tail is not None
        Fk, Qm = self.tail
        while len(self.fk) <= k:
            # Q_{k+1} = F Q_k F' + Q, F^{k+1} = F F^k (as forecast_row)
            Qm = F @ Qm @ F.T + Q
            Fk = F @ Fk
            self.fk.append(_pack_fk(Fk))
            self.qk.append(pack_q(Qm))
        self.tail = Fk, Qm
        return self.fk[k], self.qk[k]

    def row(self, k: int, f: float) -> Row:
        """(b, c) for k whole frames and a fraction f ∈ [0, 1) of one (``_models.split_horizon``).

        f = 0: the first row of F^k and Q_k[0, 0], the numbers of ``forecast_row(F, Q, k)``.
        Else, with (1, a1, a2) the first row of F(f dt) and q_f its Q[0, 0]: b = (1, a1, a2) F^k,
        c = (1, a1, a2) Q_k (1, a1, a2)' + q_f.
        """
        if k < len(self.fk):
            fk, qk = self.fk[k], self.qk[k]
        else:
            fk, qk = self._powers(k)
        f00, f01, f02, f11, f12, f22 = fk
        if f == 0.0:
            return (f00, f01, f02), qk[0]
        _, a1, a2, qf = fraction_row(self.model, self.dt, f, self.q, self.tau)
        q00, q01, q02, q11, q12, q22 = qk
        b = (f00, f01 + a1 * f11, f02 + a1 * f12 + a2 * f22)
        c = q00 + 2.0 * (a1 * q01 + a2 * q02 + a1 * a2 * q12) + a1 * a1 * q11 + a2 * a2 * q22 + qf
        return b, c

    def at(self, tau: float) -> Row:
        """(b, c) for a horizon of τ seconds (the last τ's plan is kept: a constant horizon costs
        one comparison)."""
        last = self.last
        if last is not None and last[0] == tau:
            return last[1]
        out = self.row(*split_horizon(tau, self.dt))
        self.last = (tau, out)
        return out


def _pack_fk(F: NDArray[np.float64]) -> tuple[float, ...]:
    return (float(F[0, 0]), float(F[0, 1]), float(F[0, 2]), float(F[1, 1]), float(F[1, 2]), float(F[2, 2]))


Matrix = tuple[tuple[float, ...], ...]


class Chain:
    """The IMM's mode chain over u = k + f frames, M(u) (``_models.ChainPower``), as plain floats.

    M^k is ``_models.markov_power``'s (so a whole number of frames gives the lookahead's numbers);
    FRACTIONAL M(u) = Σ_l λ_l^u E_l (``_models.chain_spectrum``; principal powers, complex
    eigenvalues included; an entry below 0 by rounding is set to 0), with the projectors of equal
    eigenvalues summed and those of λ = 1 a constant (the stay matrix: M(u) = E_1 + λ^u (I − E_1),
    9 products); INTERPOLATED (1 − f) M^k + f M^{k+1}. Which one, and M's spectrum, are found
    when a fraction is first asked for.
    """

    __slots__ = ("M", "const", "fractional", "groups", "n", "powers")

    def __init__(self, M: NDArray[np.float64]) -> None:
        self.M = np.asarray(M, dtype=np.float64)
        self.n = self.M.shape[0]
        self.powers: dict[int, Matrix] = {}
        self.fractional: bool | None = None  # decided on the first fraction
        self.const: list[float] | list[complex] = []  # Σ of the projectors of λ = 1, flattened
        self.groups: list[tuple[Any, list[Any]]] = []  # (λ, Σ of its projectors, flattened)

    def power(self, k: int) -> Matrix:
        """M^k (``markov_power``), cached."""
        out = self.powers.get(k)
        if out is None:
            out = tuple(tuple(float(v) for v in row) for row in markov_power(self.M, k))
            if k <= TABLE_FRAMES:
                self.powers[k] = out
        return out

    def _decide(self) -> None:
        self.fractional = chain_power(self.M) is ChainPower.FRACTIONAL
        if not self.fractional:
            return
        lam, E = chain_spectrum(self.M)
        conv = complex if np.iscomplexobj(lam) or np.iscomplexobj(E) else float
        n = self.n
        const = np.zeros(n * n, dtype=E.dtype)
        groups: list[tuple[Any, Any]] = []
        for v, El in zip(lam, E):
            flat = El.reshape(-1)
            if abs(v - 1.0) <= 1e-12:
                const = const + flat
                continue
            for g, (w, acc) in enumerate(groups):
                if abs(v - w) <= 1e-12 * max(1.0, abs(w)):
                    groups[g] = (w, acc + flat)
                    break
            else:
                groups.append((v, flat))
        self.const = [conv(c) for c in const]
        self.groups = [(conv(w), [conv(e) for e in acc]) for w, acc in groups]

    def at(self, k: int, f: float) -> Matrix:
        """M(k + f), f ∈ [0, 1)."""
        if f == 0.0:
            return self.power(k)
        if self.fractional is None:
            self._decide()
        if not self.fractional:
            lo, hi = self.power(k), self.power(k + 1)
            g = 1.0 - f
            return tuple(tuple(g * a + f * b for a, b in zip(ra, rb)) for ra, rb in zip(lo, hi))
        u = k + f
        flat = self.const
        for lam, E in self.groups:
            p = lam**u  # principal power (complex ** float for a complex λ)
            flat = [a + p * e for a, e in zip(flat, E)]
        if flat and isinstance(flat[0], complex):
            flat = [v.real for v in flat]
        flat = [v if v > 0.0 else 0.0 for v in flat]
        n = self.n
        return tuple(tuple(flat[i * n : i * n + n]) for i in range(n))


Ahead = tuple[Matrix, tuple[tuple[float, float, float], ...], tuple[float, ...]]  # (M(u), b_j, c_j)


class IMMHorizons:
    """An IMM's plan for a horizon τ (s): M(τ/dt) (``Chain``) and each mode's (b_j, c_j)
    (``Horizons``), as ``FastIMM`` takes them for the lookahead (``Mm``, ``a``, ``qm``)."""

    __slots__ = ("chain", "dt", "last", "modes")

    def __init__(self, dt: float, chain: Chain, modes: Sequence[Horizons]) -> None:
        self.dt, self.chain, self.modes = float(dt), chain, tuple(modes)
        self.last: tuple[float, Ahead] | None = None

    def at(self, tau: float) -> Ahead:
        """The plan for τ seconds (the last τ's is kept)."""
        last = self.last
        if last is not None and last[0] == tau:
            return last[1]
        k, f = split_horizon(tau, self.dt)
        bs = []
        cs = []
        for h in self.modes:
            b, c = h.row(k, f)
            bs.append(b)
            cs.append(c)
        out = (self.chain.at(k, f), tuple(bs), tuple(cs))
        self.last = (tau, out)
        return out


# -- Kalman filter --------------------------------------------------------------------------------
class FastKalman:
    """A Kalman filter over [ψ, ψ̇, ψ̈] with k scalar streams, and its m-step forecast.

    Parameters
    ----------
    f : FRow
        Free entries of F (``pack_f``).
    q : QRow
        Upper triangle of Q (``pack_q``).
    r : sequence of float, length k
        Measurement-noise variance of each stream (rad²).
    s0 : State
        The prior at frame −1 (``reset`` returns to it).
    a : tuple of 3 floats
        First row of F^m (``_models.forecast_row``).
    qm : float
        Process-noise variance added to ψ over the m steps.
    c : float or None
        Threshold of the robust (Huber) update on the normalised innovation |y| / √S
        (``robust_r``); None (default) is the Gaussian update.
    horizons : Horizons or None
        The model's forecasts for a horizon in seconds (``horizon``); None: only the lookahead.

    Attributes
    ----------
    s : State
        The posterior after the last step (the prior ``s0`` after ``reset``).
    forecast, forecast_variance : float
        ψ̂ (rad) and its variance (rad²) after the last step: m frames ahead, or the horizon of
        the plan that step was given.
    nis : float
        Normalised innovation squared y' S^-1 y of the last step (NaN if nothing was observed).
    log_likelihood : float
        log N(y; 0, S) of the last step's measurements (NaN if nothing was observed). With
        ``c``, S is the innovation variance of the update made (S' = P00 + r').
    weight : float
        The smallest Huber weight w of the last step's measurements: 1.0 for a full-weight
        update (always without ``c``), < 1 where one was discounted, NaN if nothing was observed.
    """

    __slots__ = (
        "a", "c", "f", "forecast", "forecast_variance", "horizons", "log_likelihood", "nis", "q",
        "qm", "r", "rs", "s", "s0", "weight",
    )  # fmt: skip

    def __init__(
        self,
        f: FRow,
        q: QRow,
        r: Sequence[float],
        s0: State,
        a: tuple[float, float, float],
        qm: float,
        c: float | None = None,
        horizons: Horizons | None = None,
    ) -> None:
        self.horizons = horizons
        self.c = None if c is None else float(c)
        self.f = f
        self.q = q
        self.r = tuple(float(v) for v in r)
        self.rs = self.r[0]  # the one stream's R, for the single-stream fast branch
        self.s0 = s0
        self.a = a
        self.qm = qm
        self.reset()

    def reset(self) -> None:
        """Return to the prior ``s0``; forget the outputs."""
        self.s = self.s0
        self.forecast, self.forecast_variance = _psi_forecast(self.s0, self.a, self.qm)
        self.nis = _NAN
        self.log_likelihood = _NAN
        self.weight = _NAN

    def horizon(self, tau: float) -> Row:
        """The plan (b, c) of a forecast τ seconds ahead (for ``step1``, ``step``, ``forecast_at``)."""
        if self.horizons is None:
            raise RuntimeError("this filter was built without its model's horizons (only its lookahead)")
        return self.horizons.at(tau)

    def forecast_at(self, plan: Row) -> tuple[float, float]:
        """ψ̂ and its variance (rad, rad²) for ``plan`` from the posterior; changes nothing."""
        return _psi_forecast(self.s, plan[0], plan[1])

    def step1(self, z: float, plan: Row | None = None) -> float:
        """Predict, update with the one stream's z (NaN = predict only); return ψ̂[n + m], or ψ̂
        for the horizon of ``plan`` (``horizon``)."""
        s = predict(self.s, self.f, self.q)
        if z == z:  # not NaN: finite (the predictors refuse ±inf before it gets here)
            if self.c is None:
                s, y, S = update(s, z, self.rs)
                self.weight = 1.0
            else:
                # r' from the prior's innovation (robust_r), then the Kalman update with r'
                r, self.weight = robust_r(z - s[0], s[3] + self.rs, self.rs, self.c)
                s, y, S = update(s, z, r)
            nis = y * y / S
            self.nis = nis
            self.log_likelihood = -0.5 * (LOG_2PI + math.log(S) + nis)
        else:
            self.nis = _NAN
            self.log_likelihood = _NAN
            self.weight = _NAN
        self.s = s
        if plan is None:
            mean, self.forecast_variance = _psi_forecast(s, self.a, self.qm)
        else:
            mean, self.forecast_variance = _psi_forecast(s, plan[0], plan[1])
        self.forecast = mean
        return mean

    def step(self, zs: Sequence[float], plan: Row | None = None) -> float:
        """Predict, update with each finite stream in turn; return ψ̂[n + m] (or for ``plan``'s
        horizon, as ``step1``).

        ``zs`` holds one value per stream (NaN = that stream is missing at this frame).
        """
        s = predict(self.s, self.f, self.q)
        nis = 0.0
        ll = 0.0
        seen = False
        c = self.c
        weight = 1.0
        for z, r in zip(zs, self.r):
            if z == z:
                if c is not None:  # each stream's scalar update weighted on its own innovation
                    r, w = robust_r(z - s[0], s[3] + r, r, c)
                    weight = min(weight, w)
                s, y, S = update(s, z, r)
                e = y * y / S
                nis += e
                ll -= 0.5 * (LOG_2PI + math.log(S) + e)
                seen = True
        self.s = s
        self.nis = nis if seen else _NAN
        self.log_likelihood = ll if seen else _NAN
        self.weight = weight if seen else _NAN
        if plan is None:
            mean, self.forecast_variance = _psi_forecast(s, self.a, self.qm)
        else:
            mean, self.forecast_variance = _psi_forecast(s, plan[0], plan[1])
        self.forecast = mean
        return mean

    def forecasts(self, zs: NDArray[np.float64]) -> NDArray[np.float64]:
        """ψ̂[n + m] after each row of ``zs`` (N, k), from the prior (the filter is reset first):
        the objective of the forecast fit (``_fitting.forecast_mse``)."""
        self.reset()
        if len(self.r) == 1:
            step1 = self.step1
            return np.array([step1(z) for z in zs[:, 0].tolist()], dtype=np.float64)
        step = self.step
        return np.array([step(row) for row in zs.tolist()], dtype=np.float64)

    def negative_log_likelihood(self, zs: NDArray[np.float64]) -> float:
        """−Σ log N(y; 0, S) over a whole series from the prior; the state is left at its end.

        ``zs`` has shape (N, k) (NaN = missing). The objective of the maximum-likelihood fit.
        """
        f, q, r, c = self.f, self.q, self.r, self.c
        s = self.s0
        total = 0.0
        for row in zs.tolist():
            s = predict(s, f, q)
            for z, rk in zip(row, r):
                if z == z:
                    if c is not None:
                        rk = robust_r(z - s[0], s[3] + rk, rk, c)[0]
                    s, y, S = update(s, z, rk)
                    total += 0.5 * (LOG_2PI + math.log(S) + y * y / S)
        self.s = s
        return total


# -- interacting multiple model -------------------------------------------------------------------
class FastIMM:
    """An IMM over r modes sharing the state [ψ, ψ̇, ψ̈], with k scalar streams.

    One step is filterpy's ``IMMEstimator.predict`` then ``update``: mix the mode posteriors
    with ω_ij = M_ij μ_i / c̄_j (c̄ = μ M, the predicted mode probabilities), predict each mode
    from its mixed initial condition, update it, and set μ_j ∝ c̄_j L_j, formed in log space
    (L_j / max_k L_k = exp(log L_j − max_k log L_k), floored at ``LIKELIHOOD_FLOOR``): the
    likelihoods themselves underflow for every mode once an innovation passes about 38 σ
    (log L < −745), where linear space would return μ = c̄ and drop the measurement. With no
    finite stream the step only predicts and μ = c̄.

    Parameters
    ----------
    fs, qs : sequence of FRow, QRow, length r
        Each mode's F and Q (``pack_f``, ``pack_q``).
    M : ndarray, shape (r, r)
        Mode transition matrix, ``M[i, j]`` = P(mode i → mode j), rows sum to 1, all > 0.
    Mm : ndarray, shape (r, r)
        M^m.
    r : sequence of float, length k
        Measurement-noise variance of each stream (rad²).
    s0 : State
        The prior of every mode at frame −1.
    mu0 : sequence of float, length r
        Mode probabilities at frame −1 (sum to 1).
    a : sequence of 3-tuples, length r
        Each mode's first row of F^m.
    qm : sequence of float, length r
        Each mode's process-noise variance on ψ over the m steps.
    dims : sequence of int, length r, optional
        The size d of the leading block of [ψ, ψ̇, ψ̈] each mode's F and Q live in
        (``MotionModel.dim``: HOLD 1, CV 2, CA 3; F and Q must be 0 outside it, checked).
        Default 3 for every mode.
    c : float or None
        Threshold of the robust (Huber) update (``robust_r``), applied in every mode to its own
        innovation; the mode's likelihood is then N(y_j; 0, S'_j) of the update it made. None
        (default): the Gaussian update.
    horizons : IMMHorizons or None
        The forecasts for a horizon in seconds (``horizon``); None: only the lookahead.

    Attributes
    ----------
    states : list of State, length r
        The mode-conditioned posteriors after the last step.
    mu : list of float, length r
        The mode probabilities after the last step.
    forecast : float
        ψ̂[n + m] after the last step, or ψ̂ for the horizon of the plan it was given (the
        variance and the mode probabilities of that forecast are computed on demand:
        ``forecast_variance()``, ``forecast_mode_probabilities()``).
    ahead : tuple
        The plan (M(u), b_j, c_j) of the last step's forecast: (Mm, a, qm) for the lookahead.
    log_likelihood : float
        log Σ_j c̄_j N(y_j; 0, S_j) of the last step's measurements (NaN if none).
    weight : float
        The smallest Huber weight any mode gave any of the last step's measurements: 1.0 where
        none was discounted (always without ``c``), NaN where nothing was observed.
    """

    __slots__ = (
        "M", "Mm", "a", "ahead", "ahead0", "c", "dims", "forecast", "fs", "horizons",
        "log_likelihood", "mu", "mu0", "n", "qm", "qs", "r", "s0", "states", "weight",
    )  # fmt: skip

    def __init__(
        self,
        fs: Sequence[FRow],
        qs: Sequence[QRow],
        M: NDArray[np.float64],
        Mm: NDArray[np.float64],
        r: Sequence[float],
        s0: State,
        mu0: Sequence[float],
        a: Sequence[tuple[float, float, float]],
        qm: Sequence[float],
        dims: Sequence[int] | None = None,
        c: float | None = None,
        horizons: IMMHorizons | None = None,
    ) -> None:
        self.horizons = horizons
        self.c = None if c is None else float(c)
        self.n = len(fs)
        self.dims = tuple(dims) if dims is not None else (3,) * len(fs)
        for d, f, q in zip(self.dims, fs, qs):
            # F and Q must live in their leading d x d block (see _filter)
            f_out = {1: f, 2: (f[1], f[3], f[4]), 3: ()}[d]
            q_out = {1: q[1:], 2: (q[2], q[4], q[5]), 3: ()}[d]
            if any(v != 0.0 for v in (*f_out, *q_out)):
                raise ValueError(f"a mode of dimension {d} needs F and Q zero outside {d} x {d}")
        self.fs = tuple(fs)
        self.qs = tuple(qs)
        self.M = tuple(tuple(float(v) for v in row) for row in np.asarray(M))
        self.Mm = tuple(tuple(float(v) for v in row) for row in np.asarray(Mm))
        self.r = tuple(float(v) for v in r)
        self.s0 = s0
        total = float(sum(mu0))
        self.mu0 = [float(v) / total for v in mu0]
        self.a = tuple(tuple(float(v) for v in aj) for aj in a)
        self.qm = tuple(float(v) for v in qm)
        self.ahead0: Ahead = (self.Mm, self.a, self.qm)  # the lookahead's plan
        self.reset()

    def reset(self) -> None:
        """Every mode back to the prior ``s0``, μ back to ``mu0``; forget the outputs."""
        self.states = [self.s0] * self.n
        self.mu = list(self.mu0)
        self.log_likelihood = _NAN
        self.weight = _NAN
        self.ahead = self.ahead0
        self.forecast = self._forecast_mean(self.ahead0)

    def horizon(self, tau: float) -> Ahead:
        """The plan (M(u), b_j, c_j) of a forecast τ seconds ahead (u = τ/dt frames), for
        ``step`` and the ``*_at`` forecasts."""
        if self.horizons is None:
            raise RuntimeError("this IMM was built without its modes' horizons (only its lookahead)")
        return self.horizons.at(tau)

    def _filter(self, zs: Sequence[float]) -> float:
        """One IMM cycle on the measurements ``zs`` (NaN = missing); returns the log-likelihood."""
        n = self.n
        rng = range(n)
        mu = self.mu
        M = self.M
        states = self.states
        dims = self.dims
        # the finite measurements of this frame, with their R
        obs = [(z, r) for z, r in zip(zs, self.r) if z == z]
        c = self.c
        weight = 1.0
        # c̄_j = Σ_i μ_i M_ij: mode probabilities predicted one frame on
        # (explicit loops: in CPython 3.11 a comprehension costs more than the arithmetic)
        cbar = [0.0] * n
        for i in rng:
            mi = mu[i]
            Mi = M[i]
            for j in rng:
                cbar[j] += mi * Mi[j]
        new = []
        lls = []
        w = [0.0] * n
        for j in rng:
            cj = cbar[j]
            # ω_ij = M_ij μ_i / c̄_j: probability that the mode was i, given it is j now
            for i in rng:
                w[i] = M[i][j] * mu[i] / cj
            # x0_j = Σ_i ω_ij x_i;  P0_j = Σ_i ω_ij (P_i + (x_i - x0_j)(x_i - x0_j)').
            # A mode whose F and Q live in their leading d × d block (d = dims[j]; HOLD: 1,
            # CV: 2) reads only that block of its mixed condition and keeps the rest at exactly
            # 0, so only that block is formed, predicted and updated: the arithmetic filterpy
            # does on the full matrices, less its products with exact zeros.
            ll = 0.0
            d = dims[j]
            if d == 1:
                m0 = c00 = 0.0
                for i in rng:
                    m0 += states[i][0] * w[i]
                for i in rng:
                    si = states[i]
                    d0 = si[0] - m0
                    c00 += w[i] * (d0 * d0 + si[3])
                # predict: ψ ← ψ; P00 ← P00 + q00
                p00 = c00 + self.qs[j][0]
                for z, r in obs:
                    # the scalar update of ``update`` on the one live entry
                    y = z - m0
                    S = p00 + r
                    if c is not None:  # the mode's own Huber weight (robust_r)
                        r, wt = robust_r(y, S, r, c)
                        weight = min(weight, wt)
                        S = p00 + r
                    k0 = p00 * (1.0 / S)
                    m0 = m0 + k0 * y
                    b00 = p00 - k0 * p00
                    p00 = b00 - b00 * k0 + r * k0 * k0
                    ll -= 0.5 * (LOG_2PI + math.log(S) + y * y / S)
                new.append((m0, 0.0, 0.0, p00, 0.0, 0.0, 0.0, 0.0, 0.0))
            elif d == 2:
                m0 = m1 = c00 = c01 = c11 = 0.0
                for i in rng:
                    wi = w[i]
                    si = states[i]
                    m0 += si[0] * wi
                    m1 += si[1] * wi
                for i in rng:
                    wi = w[i]
                    x0, x1, _, p00, p01, _, p11, _, _ = states[i]
                    d0 = x0 - m0
                    d1 = x1 - m1
                    c00 += wi * (d0 * d0 + p00)
                    c01 += wi * (d0 * d1 + p01)
                    c11 += wi * (d1 * d1 + p11)
                # predict on the 2 x 2 block (``predict`` with f02 = f12 = f22 = 0)
                f01, _, f11, _, _ = self.fs[j]
                q00, q01, _, q11, _, _ = self.qs[j]
                x0 = m0 + f01 * m1
                x1 = f11 * m1
                a01 = c01 + f01 * c11
                p00 = (c00 + f01 * c01) + f01 * a01 + q00
                p01 = f11 * a01 + q01
                p11 = f11 * (f11 * c11) + q11
                for z, r in obs:
                    # ``update`` on the 2 x 2 block (Joseph form)
                    y = z - x0
                    S = p00 + r
                    if c is not None:  # the mode's own Huber weight (robust_r)
                        r, wt = robust_r(y, S, r, c)
                        weight = min(weight, wt)
                        S = p00 + r
                    si = 1.0 / S
                    k0 = p00 * si
                    k1 = p01 * si
                    x0 = x0 + k0 * y
                    x1 = x1 + k1 * y
                    b00 = p00 - k0 * p00
                    b10 = p01 - k1 * p00
                    p00, p01, p11 = (
                        b00 - b00 * k0 + r * k0 * k0,
                        (p01 - k0 * p01) - b00 * k1 + r * k0 * k1,
                        (p11 - k1 * p01) - b10 * k1 + r * k1 * k1,
                    )
                    ll -= 0.5 * (LOG_2PI + math.log(S) + y * y / S)
                new.append((x0, x1, 0.0, p00, p01, 0.0, p11, 0.0, 0.0))
            else:
                m0 = m1 = m2 = c00 = c01 = c02 = c11 = c12 = c22 = 0.0
                for i in rng:
                    wi = w[i]
                    si = states[i]
                    m0 += si[0] * wi
                    m1 += si[1] * wi
                    m2 += si[2] * wi
                for i in rng:
                    wi = w[i]
                    x0, x1, x2, p00, p01, p02, p11, p12, p22 = states[i]
                    d0 = x0 - m0
                    d1 = x1 - m1
                    d2 = x2 - m2
                    c00 += wi * (d0 * d0 + p00)
                    c01 += wi * (d0 * d1 + p01)
                    c02 += wi * (d0 * d2 + p02)
                    c11 += wi * (d1 * d1 + p11)
                    c12 += wi * (d1 * d2 + p12)
                    c22 += wi * (d2 * d2 + p22)
                s = predict((m0, m1, m2, c00, c01, c02, c11, c12, c22), self.fs[j], self.qs[j])
                for z, r in obs:
                    if c is not None:  # the mode's own Huber weight (robust_r)
                        r, wt = robust_r(z - s[0], s[3] + r, r, c)
                        weight = min(weight, wt)
                    s, y, S = update(s, z, r)
                    ll -= 0.5 * (LOG_2PI + math.log(S) + y * y / S)
                new.append(s)
            lls.append(ll)
        self.states = new
        if not obs:
            # nothing measured: the mode probabilities are the predicted ones
            self.mu = cbar
            self.weight = _NAN
            return _NAN
        self.weight = weight
        # μ_j = c̄_j L_j / Σ_k c̄_k L_k in log space: with λ = max_k log L_k, L_j e^-λ = e^(log L_j
        # − λ) is 1 for the best mode, so the sum never underflows (L_j alone does, for every mode,
        # at a 38 σ innovation); a ratio below float_info.min is floored, so no mode dies
        top = max(lls)
        post = [0.0] * n
        total = 0.0
        for j in rng:
            L = math.exp(lls[j] - top)
            if L < LIKELIHOOD_FLOOR:
                L = LIKELIHOOD_FLOOR
            p = cbar[j] * L
            post[j] = p
            total += p
        for j in rng:
            post[j] /= total
        self.mu = post
        # log Σ_j c̄_j L_j = λ + log Σ_j c̄_j L_j e^-λ (log-sum-exp; the floors add < 1e-300)
        return top + math.log(total)

    def _forecast_mean(self, ahead: Ahead) -> float:
        """ψ̂[n + m] = Σ_j c̄ᵐ_j a_j·x0ᵐ_j = Σ_j Σ_i Mᵐ_ij μ_i a_j·x_i (Mᵐ, a_j of ``ahead``)."""
        Mm, a = ahead[0], ahead[1]
        mu = self.mu
        states = self.states
        rng = range(self.n)
        out = 0.0
        for j in rng:
            a0, a1, a2 = a[j]
            for i in rng:
                s = states[i]
                out += Mm[i][j] * mu[i] * (a0 * s[0] + a1 * s[1] + a2 * s[2])
        return out

    def step(self, zs: Sequence[float], ahead: Ahead | None = None) -> float:
        """One IMM cycle on ``zs`` (one value per stream, NaN = missing); return ψ̂[n + m], or ψ̂
        for the horizon of ``ahead`` (``horizon``)."""
        self.log_likelihood = self._filter(zs)
        if ahead is None:
            ahead = self.ahead0
        self.ahead = ahead
        out = self._forecast_mean(ahead)
        self.forecast = out
        return out

    def forecast_at(self, ahead: Ahead) -> tuple[float, float, list[float]]:
        """ψ̂, its variance and the predicted mode probabilities for ``ahead`` from the
        posterior; changes nothing."""
        return self._forecast_mean(ahead), self._variance(ahead), self._cbar(ahead)

    def forecasts(self, zs: NDArray[np.float64]) -> NDArray[np.float64]:
        """ψ̂[n + m] after each row of ``zs`` (N, k), from the prior (the filter is reset first)."""
        self.reset()
        step = self.step
        return np.array([step(row) for row in zs.tolist()], dtype=np.float64)

    def negative_log_likelihood(self, zs: NDArray[np.float64]) -> float:
        """−Σ_n log Σ_j c̄_j L_j over a whole series from the prior (the ML objective).

        ``zs`` has shape (N, k). The state is left at the end of the series.
        """
        self.reset()
        total = 0.0
        for row in zs.tolist():
            ll = self._filter(row)
            if ll == ll:
                total -= ll
        return total

    def forecast_mode_probabilities(self) -> list[float]:
        """c̄ᵐ = μ Mᵐ: the mode probabilities predicted m frames on (or over the horizon of the
        last step's plan)."""
        return self._cbar(self.ahead)

    def _cbar(self, ahead: Ahead) -> list[float]:
        Mm = ahead[0]
        mu = self.mu
        rng = range(self.n)
        return [sum([mu[i] * Mm[i][j] for i in rng]) for j in rng]

    def forecast_variance(self) -> float:
        """Variance (rad²) of the last step's forecast (``_variance`` of its plan)."""
        return self._variance(self.ahead)

    def _variance(self, ahead: Ahead) -> float:
        """Variance (rad²) of ψ̂[n + m] under the mixture of the modes' m-step forecasts.

        Mode j starts from its m-step mixed initial condition (ω^m_ij = M^m_ij μ_i / c̄ᵐ_j) and is
        propagated m frames by its own model:
        var_j = Σ_i ω^m_ij (a_j P_i a_j' + (a_j·x_i − ψ̂_j)²) + q_m,j, and
        var = Σ_j c̄ᵐ_j (var_j + (ψ̂_j − ψ̂)²). For a horizon, Mᵐ, a_j and q_m,j are those of
        ``ahead`` (M(u), b_j, c_j).
        """
        Mm, a, qm = ahead
        mu = self.mu
        states = self.states
        rng = range(self.n)
        cm = self._cbar(ahead)
        means = []
        variances = []
        for j in rng:
            if cm[j] == 0.0:  # a mode predicted impossible (μ underflow with m = 0): no weight
                means.append(0.0)
                variances.append(0.0)
                continue
            a0, a1, a2 = a[j]
            w = [Mm[i][j] * mu[i] / cm[j] for i in rng]
            proj = []
            spread = []
            for i in rng:
                x0, x1, x2, p00, p01, p02, p11, p12, p22 = states[i]
                proj.append(a0 * x0 + a1 * x1 + a2 * x2)
                spread.append(
                    a0 * (a0 * p00 + 2.0 * (a1 * p01 + a2 * p02)) + a1 * (a1 * p11 + 2.0 * a2 * p12) + a2 * a2 * p22
                )
            mj = sum([w[i] * proj[i] for i in rng])
            vj = sum([w[i] * (spread[i] + (proj[i] - mj) ** 2) for i in rng]) + qm[j]
            means.append(mj)
            variances.append(vj)
        mean = sum([cm[j] * means[j] for j in rng])
        return sum([cm[j] * (variances[j] + (means[j] - mean) ** 2) for j in rng])

    def combined(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The IMM's combined posterior x = Σ μ_j x_j, P = Σ μ_j (P_j + d_j d_j'), (3,), (3, 3)."""
        xs, Ps = zip(*(unpack_state(s) for s in self.states))
        mu = np.asarray(self.mu)
        x = np.zeros(3)
        for mj, xj in zip(mu, xs):
            x += xj * mj
        P = np.zeros((3, 3))
        for mj, xj, Pj in zip(mu, xs, Ps):
            d = xj - x
            P += mj * (np.outer(d, d) + Pj)
        return x, P
