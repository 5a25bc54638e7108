"""Small pieces the classical predictors share: the lookahead check and the per-frame trace."""

from __future__ import annotations

import numbers
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["FilterTrace", "check_lookahead"]


def check_lookahead(lookahead: object, name: str) -> int:
    """``lookahead`` as an int m >= 0 (frames).

    Raises
    ------
    ValueError
        If it is not a non-negative integer.
    """
    if isinstance(lookahead, bool) or not isinstance(lookahead, numbers.Integral) or lookahead < 0:
        raise ValueError(f"{name}: lookahead must be an integer >= 0 (frames), got {lookahead!r}")
    return int(lookahead)


@dataclass(frozen=True)
class FilterTrace:
    """What a filter gave at every frame of one series (``KalmanPredictor.trace`` etc.).

    Attributes
    ----------
    forecast : ndarray, shape (N,)
        ψ̂[n + m] in rad (what ``predict_series`` returns).
    forecast_variance : ndarray, shape (N,)
        Its variance in rad².
    nis : ndarray, shape (N,)
        Normalised innovation squared y' S⁻¹ y of frame n (NaN where nothing was observed, and
        for the IMM, whose innovation is a mixture).
    log_likelihood : ndarray, shape (N,)
        Log-likelihood of frame n's measurements given the past (NaN where nothing was observed).
    mode_probabilities : ndarray, shape (N, r), or None
        IMM only: P(mode j at frame n | observations up to n), rows sum to 1.
    """

    forecast: NDArray[np.float64]
    forecast_variance: NDArray[np.float64]
    nis: NDArray[np.float64]
    log_likelihood: NDArray[np.float64]
    mode_probabilities: NDArray[np.float64] | None = None
