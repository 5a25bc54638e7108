"""``evaluation.timing.time_predictor``: how many steps it times, over which sessions."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from estimators import BasePredictor
from estimators.interface import Series
from evaluation.timing import MAX_PASSES, time_predictor


class Counter(BasePredictor):
    """Persistence that counts its resets, steps and the series it predicts."""

    def __init__(self) -> None:
        self.lookahead, self.name = 1, "Counter"
        self.resets = self.steps = 0
        self.series_seen: list[int] = []
        self._last = np.nan

    def _reset(self) -> None:
        self.resets += 1
        self._last = np.nan

    def _step(self, z) -> float:
        self.steps += 1
        self._last = float(z)
        return self._last

    def _predict_series(self, series: Series) -> np.ndarray:
        self.series_seen.append(len(series))
        return super()._predict_series(series)


def series(n: int) -> Series:
    t = np.arange(n) / 30.0
    return Series(t=t, z=np.sin(t)[:, None], streams=("vis",), psi=np.sin(t))


def ticking(step_ns: int):
    """A clock that advances ``step_ns`` per reading: every timed step then takes step_ns."""
    c = itertools.count(0, step_ns)
    return lambda: next(c)


def test_short_sessions_are_replayed_in_turn_until_the_steps_are_timed():
    p = Counter()
    out = time_predictor(p, [series(30), series(40)], max_steps=100, warmup=50, clock=ticking(1000))
    # 150 steps: 30 + 40 + 30 + 40 + 10, a reset before each session's replay
    assert out.steps == 100
    assert p.steps == 150 + 40  # and the 40 steps of predict_series on the longest session
    assert p.series_seen[-1] == 40
    assert out.step_us_p50 == pytest.approx(1.0) and out.step_us_p99 == pytest.approx(1.0)


def test_one_long_session_is_stepped_once_from_its_start():
    p = Counter()
    out = time_predictor(p, series(500), max_steps=200, warmup=50, clock=ticking(2000))
    assert out.steps == 200 and out.step_us_p50 == pytest.approx(2.0)
    assert p.steps == 250 + 500


def test_replays_stop_after_max_passes():
    p = Counter()
    out = time_predictor(p, [series(5)], max_steps=1000, warmup=10, clock=ticking(1000))
    assert out.steps == MAX_PASSES * 5 - 10


def test_no_series_is_refused():
    with pytest.raises(ValueError, match="at least one series"):
        time_predictor(Counter(), [])
