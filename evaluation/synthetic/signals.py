"""Small signal generators the world is built from: minimum-jerk moves, Ornstein–Uhlenbeck
noise and first-order lags, all exact in discrete time and vectorised (``scipy.signal.lfilter``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.signal import lfilter

__all__ = ["first_order_lag", "min_jerk", "ou_process"]


def min_jerk(tau: ArrayLike) -> NDArray[np.float64]:
    """The minimum-jerk profile s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ on τ ∈ [0, 1] (τ clipped to it).

    s(0) = 0, s(1) = 1, with zero velocity and acceleration at both ends (Flash & Hogan, 1985).
    """
    t = np.clip(np.asarray(tau, dtype=np.float64), 0.0, 1.0)
    return t**3 * (10.0 + t * (-15.0 + 6.0 * t))


def ou_process(
    n: int, dt: float, tau: ArrayLike, std: ArrayLike, rng: np.random.Generator
) -> NDArray[np.float64]:
    """Stationary Ornstein–Uhlenbeck noise, exact discretisation.

    x[k] = a·x[k−1] + std·√(1 − a²)·ε[k],  a = exp(−dt/τ),  x[0] ~ N(0, std²).

    Parameters
    ----------
    n : int
        Samples.
    dt : float
        Sample period, s.
    tau, std : float or array_like, shape (c,)
        Time constant(s) in s and stationary standard deviation(s), one per channel.
    rng : numpy.random.Generator

    Returns
    -------
    ndarray, shape (n, c)
        (n, 1) when ``tau`` and ``std`` are scalars.
    """
    tau = np.atleast_1d(np.asarray(tau, dtype=np.float64))
    std = np.atleast_1d(np.asarray(std, dtype=np.float64))
    tau, std = np.broadcast_arrays(tau, std)
    out = np.empty((n, tau.size))
    eps = rng.standard_normal((n, tau.size))  # (n, c)
    x0 = rng.standard_normal(tau.size)  # (c,) stationary start
    for j in range(tau.size):
        a = float(np.exp(-dt / tau[j]))
        b = std[j] * np.sqrt(1.0 - a * a)
        # y[k] = a y[k-1] + b eps[k]; the initial state a·x[-1] makes y stationary from k = 0
        out[:, j] = lfilter([b], [1.0, -a], eps[:, j], zi=[a * std[j] * x0[j]])[0]
    return out


def first_order_lag(u: ArrayLike, dt: float, tau: ArrayLike) -> NDArray[np.float64]:
    """Output of a first-order lag τ·ẏ = u − y driven by u, starting at rest at u[0].

    Exact for u held constant over each sample (zero-order hold):
    y[k] = y[k−1] + (1 − a)(u[k] − y[k−1]),  a = exp(−dt/τ).

    Parameters
    ----------
    u : array_like, shape (n,) or (n, c)
    dt : float
        Sample period, s.
    tau : float or array_like, shape (c,)
        Time constant(s), s.

    Returns
    -------
    ndarray, same shape as ``u``
    """
    u = np.asarray(u, dtype=np.float64)
    one = u.ndim == 1
    u2 = u[:, None] if one else u  # (n, c)
    tau = np.broadcast_to(np.asarray(tau, dtype=np.float64), (u2.shape[1],))
    out = np.empty_like(u2)
    for j in range(u2.shape[1]):
        a = float(np.exp(-dt / tau[j]))
        out[:, j] = lfilter([1.0 - a], [1.0, -a], u2[:, j], zi=[a * u2[0, j]])[0]
    return out[:, 0] if one else out
