"""Motion models of ψ shared by the Kalman and IMM predictors: the enums, F and Q, m-step forecasts.

Every model lives in one 3-D state ``x = [ψ, ψ̇, ψ̈]`` (rad, rad/s, rad/s²), so that the modes of
an IMM can be mixed (Bar-Shalom, Li & Kirubarajan, *Estimation with Applications to Tracking and
Navigation*, 2001, §11.6). A model that does not use a derivative has a zero row and column for
it in F and Q, so that derivative is exactly 0 after every prediction:

========  ===================================  ================================================
model     transition over one frame (dt)       process noise (``Q_discrete_white_noise``)
========  ===================================  ================================================
HOLD      ψ ← ψ; ψ̇, ψ̈ ← 0                      ``q`` on ψ only: a random walk, rad² per frame
CV        ψ ← ψ + dt ψ̇; ψ̇ ← ψ̇; ψ̈ ← 0            piecewise-constant acceleration of variance
                                               ``q`` in (rad/s²)² (BLK 2001, eq. 6.3.2-4)
CA        ψ ← ψ + dt ψ̇ + dt²/2 ψ̈; ψ̇ ← ψ̇ + dt ψ̈   acceleration increment per frame of variance
                                               ``q`` in (rad/s²)² (BLK 2001, eq. 6.3.3-4)
========  ===================================  ================================================

F is upper triangular with ``F[0, 0] = 1`` for all three, which the fast path (``_fast``) uses.
"""

from __future__ import annotations

import enum
from typing import TypeVar

import numpy as np
from filterpy.common import Q_discrete_white_noise
from numpy.typing import NDArray

__all__ = [
    "DEFAULT_Q",
    "DIM_X",
    "Backend",
    "MotionModel",
    "check_transition",
    "coerce_enum",
    "forecast_row",
    "markov_power",
    "process_noise",
    "transition_matrix",
]

#: Dimension of the shared state [ψ, ψ̇, ψ̈].
DIM_X = 3


class MotionModel(str, enum.Enum):
    """A motion model of ψ (see the module docstring for F and Q)."""

    HOLD = "hold"  # near-constant position: the operator holds the object still
    CV = "cv"  # constant velocity: a steady rotation
    CA = "ca"  # constant acceleration: starting or stopping a rotation

    @property
    def dim(self) -> int:
        """How many entries of [ψ, ψ̇, ψ̈] the model uses (1, 2 or 3)."""
        return {MotionModel.HOLD: 1, MotionModel.CV: 2, MotionModel.CA: 3}[self]


class Backend(str, enum.Enum):
    """Which implementation of the same filter mathematics runs.

    ``FAST``: plain Python floats on the explicit entries of the small fixed state (``_fast``),
    the default. ``FILTERPY``: ``filterpy.kalman.KalmanFilter`` / ``IMMEstimator``, the reference
    the tests compare the fast path against (equal to 1e-9 on every output).
    """

    FAST = "fast"
    FILTERPY = "filterpy"


#: Process-noise intensity q of each model until ``fit`` learns one (units as in the module
#: docstring), chosen for in-hand rotations of about 1 rad/s at 30 fps:
#: HOLD: ψ wanders by about 3 mrad per frame while held (q = (3e-3)² rad²);
#: CV: the acceleration is about 5 rad/s² (q = 25 (rad/s²)²);
#: CA: the acceleration changes by about 1 rad/s² per frame (q = 1 (rad/s²)²).
DEFAULT_Q: dict[MotionModel, float] = {
    MotionModel.HOLD: 9e-6,
    MotionModel.CV: 25.0,
    MotionModel.CA: 1.0,
}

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


def transition_matrix(model: MotionModel, dt: float) -> NDArray[np.float64]:
    """The state transition matrix F of ``model`` over one frame, shape (3, 3).

    Parameters
    ----------
    model : MotionModel
    dt : float
        Frame period in s.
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
    return F


def process_noise(model: MotionModel, dt: float, q: float) -> NDArray[np.float64]:
    """The process-noise covariance Q of ``model`` over one frame, shape (3, 3).

    Parameters
    ----------
    model : MotionModel
    dt : float
        Frame period in s.
    q : float
        Noise intensity (units in the module docstring), > 0.
    """
    Q = np.zeros((DIM_X, DIM_X))
    if model is MotionModel.HOLD:
        Q[0, 0] = q
    else:
        d = model.dim
        # discrete white noise: Q = q G G' with G = [dt²/2, dt] (CV) or [dt²/2, dt, 1] (CA)
        Q[:d, :d] = Q_discrete_white_noise(dim=d, dt=dt, var=q)
    return Q


def forecast_row(
    F: NDArray[np.float64], Q: NDArray[np.float64], m: int
) -> tuple[NDArray[np.float64], float]:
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
        raise ValueError(
            f"{what}: rows must sum to 1 (M[i, j] = P(mode i -> mode j)); row sums {rows.tolist()}"
        )
