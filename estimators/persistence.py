"""Persistence: ψ̂[n + m] is the latest finite observation at or before frame n.

The floor every predictor is measured against (the ``skill`` of a result row is 1 − MSE / MSE of
persistence). It ignores m, and a horizon in seconds likewise (``takes_horizon``:
``step(z, horizon)``, ``predict_series(series, horizons)`` and ``forecast_at(tau)`` give the same
value): the object is predicted to stay where it was last seen. Before the
first finite observation of a session it returns NaN (there is nothing to persist): the one
classical predictor whose output may be NaN, and only then.

Like the filters it refuses ±inf, |z| > ``MAX_ABS_OBSERVATION`` and non-numbers
(``ValueError`` / ``TypeError``, ``estimators.interface``) without changing its state. It saves
as a filter file (``save`` / ``load``, ``estimators._filter_file``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from estimators._common import SavedAsFilterFile, check_lookahead
from estimators.interface import BasePredictor, Series

__all__ = ["Persistence"]

_NAN = float("nan")


class Persistence(SavedAsFilterFile, BasePredictor):
    """ψ̂[n + m] = the latest finite observation at or before n (NaN before any).

    Parameters
    ----------
    lookahead : int
        m, frames ahead (>= 0); the prediction does not depend on it.
    name : str
        Default ``"Persistence"``.

    Attributes
    ----------
    last : float
        The latest finite observation (rad), NaN before any in this session.

    Raises
    ------
    ValueError
        From ``step``, ``predict_series`` and ``fit``: an observation that is ±inf or beyond
        ±``MAX_ABS_OBSERVATION`` rad; ``last`` is left as it was.
    TypeError
        From ``step``: an observation that is not a real number (a str, None, a bool).
    """

    n_streams = 1
    requires_fit = False
    handles_missing = True
    gives_variance = False
    checks_observations = True
    takes_horizon = True  # the last observation, whatever the horizon

    def __init__(self, lookahead: int = 1, name: str = "Persistence") -> None:
        self.name = name
        self.lookahead = check_lookahead(lookahead, name)
        self.last = _NAN

    def _reset(self) -> None:
        self.last = _NAN

    def _step(self, z: float | ArrayLike) -> float:
        z = float(z)  # type: ignore[arg-type]  # (step has checked it: NaN or finite)
        if z == z:  # not NaN
            self.last = z
        return self.last

    def _step_at(self, z: float | ArrayLike, tau: float) -> float:
        return self._step(z)  # the object stays where it was last seen, however far ahead

    def _forecast_at(self, tau: float) -> float:
        return self.last

    def _predict_series_at(self, series: Series, tau: NDArray[np.float64]) -> NDArray[np.float64]:
        return self._predict_series(series)

    def _predict_series(self, series: Series) -> NDArray[np.float64]:
        # forward fill: index of the latest non-NaN frame at or before each n (-1 before any)
        z = series.z[:, 0]
        n = np.arange(len(z))
        idx = np.maximum.accumulate(np.where(np.isnan(z), -1, n))  # NaN = missing, as in _step
        out = np.where(idx >= 0, z[np.maximum(idx, 0)], np.nan)
        self.last = float(out[-1]) if len(out) else _NAN
        return out
