"""A stacking ensemble inside the runner: its weights are fitted on the validation part, on
forecasts made at n against ψ[n + m], and the results and the report show them.

The expected weights are computed here by hand: the validation parts cut with the split's own
rule, the two bases' forecasts written out in numpy, least squares on the aligned pairs.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_runner import FAST, make_dataset

from estimators import BasePredictor
from evaluation.registry import Family, ModelSpec
from evaluation.report import write_report
from evaluation.runner import RunConfig, run_benchmark
from evaluation.splits import split_sessions
from models import StackingEnsemble


class Trend(BasePredictor):
    """ψ̂[n + m] = z_last + m (z_last − z_prev) over the last two finite observations; nothing to fit."""

    requires_fit = False
    handles_missing = True

    def __init__(self, lookahead: int) -> None:
        self.lookahead, self.name = lookahead, "Trend"

    def _reset(self) -> None:
        self.last, self.prev = np.nan, np.nan

    def _step(self, z) -> float:
        if np.isfinite(z):
            self.prev, self.last = self.last, float(z)
        if not np.isfinite(self.prev):
            return self.last
        return self.last + self.lookahead * (self.last - self.prev)


def trend_by_hand(z: np.ndarray, m: int) -> np.ndarray:
    out = np.full(z.shape, np.nan)
    last = prev = np.nan
    for n, v in enumerate(z):
        if np.isfinite(v):
            prev, last = last, v
        out[n] = last if not np.isfinite(prev) else last + m * (last - prev)
    return out


def persistence_by_hand(z: np.ndarray) -> np.ndarray:
    out = np.full(z.shape, np.nan)
    last = np.nan
    for n, v in enumerate(z):
        last = v if np.isfinite(v) else last
        out[n] = last
    return out


def _stack(m: int, ctx: dict) -> StackingEnsemble:
    bases = [(ctx["bases"]["Persistence/vis"], "vis"), (ctx["bases"]["Trend/vis"], "vis")]
    return StackingEnsemble(bases, fit_bases=False, name="Stack")


SPECS = [
    ModelSpec("Trend", "vis", ("vis",), Family.CLASSICAL, 2, lambda m, ctx: Trend(m)),
    ModelSpec("Stack", "vis", ("vis",), Family.LEARNED, 2, _stack, bases=("Persistence/vis", "Trend/vis")),
]


@pytest.fixture(scope="module")
def run():
    ds = make_dataset(seed=3)
    res = run_benchmark(ds, RunConfig(models=("Persistence", "Trend", "Stack"), **FAST), extra_specs=SPECS)
    return ds, res


def test_the_weights_are_least_squares_on_validation_forecasts_m_ahead(run) -> None:
    ds, res = run
    W, m_max = res.window, max(res.config["lookaheads_run"])
    split = split_sessions(list(ds.sessions), "time", window=W, lookahead=m_max)
    fitted = sorted(int(m) for m in res.sections["ensembles"])
    assert fitted == res.sections["learned_lookaheads"] == [1, 3]  # m = 1 and the delay's m
    for m in fitted:
        A, y = [], []
        for s in split.val:
            P = np.stack([persistence_by_hand(s.psi_vis), trend_by_hand(s.psi_vis, m)], axis=1)
            A.append(P[: len(s) - m])  # the forecast made at n ...
            y.append(s.psi[m:])  # ... is of ψ[n + m]
        A, y = np.concatenate(A), np.concatenate(y)
        ok = np.isfinite(y) & np.isfinite(A).all(axis=1)
        want, *_ = np.linalg.lstsq(A[ok], y[ok], rcond=None)
        got = res.sections["ensembles"][str(m)]["Stack/vis"]
        np.testing.assert_allclose(list(got["weights"].values()), want, rtol=1e-9, atol=1e-12)
        assert got["n_fit"] == int(ok.sum())


def test_the_report_shows_the_weights(run, tmp_path) -> None:
    _, res = run
    out = write_report(res, tmp_path / "r")
    md = (out / "report.md").read_text()
    w = res.sections["ensembles"]["1"]["Stack/vis"]["weights"]
    line = next(ln for ln in md.splitlines() if ln.startswith("- Stack/vis at m = 1:"))
    for v in w.values():
        assert f"{v:.3f}" in line
    assert "Stack/vis at m = 1" in (out / "index.html").read_text()
