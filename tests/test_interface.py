"""The predictor interface: Series validation and the BasePredictor checks."""

from __future__ import annotations

import numpy as np
import pytest

from estimators import BasePredictor, NotFittedError, Predictor, Series, Stream


class LastValue(BasePredictor):
    """A minimal predictor for exercising the base class: returns the last observation."""

    name = "last"
    requires_fit = True

    def _reset(self) -> None:
        self._last = np.nan

    def _step(self, z):
        self._last = z
        return z


def test_series_shapes_and_columns() -> None:
    s = Series(t=np.arange(4.0), z=np.arange(4.0), streams=(Stream.VIS,))
    assert s.z.shape == (4, 1) and s.streams == ("vis",) and len(s) == 4 and s.dt == 1.0
    two = Series(np.arange(3.0), np.ones((3, 2)), ("vis", "kin"), psi=np.zeros(3))
    np.testing.assert_array_equal(two.column("kin"), np.ones(3))
    assert two.select("kin").streams == ("kin",)
    with pytest.raises(KeyError, match="fk"):
        two.column(Stream.FK)
    with pytest.raises(ValueError, match="columns"):
        Series(np.arange(3.0), np.ones((3, 2)), ("vis",))
    with pytest.raises(ValueError, match="shape"):
        Series(np.arange(3.0), np.ones(4))
    with pytest.raises(ValueError, match="psi"):
        Series(np.arange(3.0), np.ones(3), psi=np.ones(2))


def test_base_predictor_checks() -> None:
    p = LastValue()
    s = Series(np.arange(5.0), np.arange(5.0))
    assert isinstance(p, Predictor)
    with pytest.raises(NotFittedError, match="fit"):
        p.predict_series(s)
    with pytest.raises(ValueError, match="at least one"):
        p.fit([])
    p.fit([s])
    np.testing.assert_array_equal(p.predict_series(s), np.arange(5.0))
    with pytest.raises(ValueError, match="stream"):
        p.predict_series(Series(np.arange(2.0), np.ones((2, 2)), ("vis", "kin")))
    with pytest.raises(TypeError, match="Series"):
        p.fit([np.arange(3.0)])
