"""Small pieces the classical predictors share: the lookahead check, the per-frame trace, and
saving to / loading from a filter file.

The filter file's writer and reader live in ``estimators._filter_file``, which imports every
filter class; every filter class imports this module, so an import of ``_filter_file`` here
would close an import loop. ``SavedAsFilterFile`` calls them through a table that
``_filter_file`` fills when it is imported (:func:`register_filter_file`); the package imports
it once the filters exist.
"""

from __future__ import annotations

import numbers
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

try:  # Python >= 3.11
    from typing import Self
except ImportError:  # pragma: no cover - Python 3.10
    from typing_extensions import Self

__all__ = [
    "EngineForecasts", "FilterTrace", "SavedAsFilterFile", "check_lookahead", "forecast_plans", "register_filter_file",
]  # fmt: skip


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


def forecast_plans(horizon: Callable[[float], Any], tau: NDArray[np.float64] | None, n: int) -> list[Any]:
    """Each frame's forecast plan for the horizons ``tau`` (s), made by ``horizon`` once per
    distinct value (a run's delays repeat); None for all ``n`` frames without horizons (the
    lookahead's own plan)."""
    if tau is None:
        return [None] * n
    plans: dict[float, Any] = {}
    out = []
    for t in tau.tolist():
        plan = plans.get(t)
        if plan is None:
            plan = plans[t] = horizon(t)
        out.append(plan)
    return out


class EngineForecasts:
    """The horizon hooks of a filter whose ``_engine`` (fast or filterpy) makes a forecast plan
    for a horizon (``horizon(tau)``) and forecasts by it (``forecast_at(plan)`` → mean, variance):
    the Kalman and the IMM predictors share them."""

    _engine: Any

    def _forecast_at(self, tau: float) -> float:
        engine = self._engine
        return engine.forecast_at(engine.horizon(tau))[0]

    def _forecast_variance_at(self, tau: float) -> float:
        engine = self._engine
        return engine.forecast_at(engine.horizon(tau))[1]

    def _plans(self, tau: NDArray[np.float64] | None, n: int) -> list[Any]:
        return forecast_plans(self._engine.horizon, tau, n)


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
    weight : ndarray, shape (N,), or None
        The robust update's weight of frame n's observations (``KalmanConfig.robust``,
        ``IMMConfig.robust``; the smallest over streams and IMM modes): 1.0 at full weight
        (always for a Gaussian filter), < 1 where an observation was discounted, NaN where
        nothing was observed. None from a predictor without one.
    """

    forecast: NDArray[np.float64]
    forecast_variance: NDArray[np.float64]
    nis: NDArray[np.float64]
    log_likelihood: NDArray[np.float64]
    mode_probabilities: NDArray[np.float64] | None = None
    weight: NDArray[np.float64] | None = None


#: ``estimators._filter_file``'s ``save_filter`` and ``load_filter``, which it registers when
#: imported (``register_filter_file``); ``SavedAsFilterFile`` calls them through this table.
_FILTER_FILE: dict[str, Callable[..., Any]] = {}


def register_filter_file(save: Callable[..., Path], load: Callable[..., Any]) -> None:
    """Make ``SavedAsFilterFile.save`` / ``load`` call ``save(pred, path)`` and
    ``load(path, expect=cls)``."""
    _FILTER_FILE.update(save=save, load=load)


class SavedAsFilterFile:
    """``save`` / ``load`` of a classical predictor as one JSON file (``estimators._filter_file``:
    format ``teleop-intent-filter/1``, its config and fitted ``_`` attributes)."""

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the predictor (fitted or not) as one JSON file; ``.json`` is added to a name
        without it. Returns the file, which ``load`` and ``estimators.load_predictor`` open.

        The per-session state is not saved: a loaded predictor starts as after ``reset()``.
        """
        return _FILTER_FILE["save"](self, path)  # type: ignore[no-any-return]

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Self:
        """Read a file written by ``save``; it must hold this class (or a subclass).

        Raises
        ------
        ValueError
            For any fault in the file: a missing or extra key, a wrong type, a non-finite or
            wrong-shape array, an unknown class, another format tag (naming the file and the key).
        """
        return _FILTER_FILE["load"](path, expect=cls)  # type: ignore[no-any-return]
