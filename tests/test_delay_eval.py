"""Scoring every model at the delay each frame meets (``evaluation.delay_eval``, issue 17).

The expected numbers are derived by hand: on a ramp ψ(t) = t (1 rad/s) observed without noise,
persistence forecasts ψ_n, so its error at delay D_n is exactly −D_n rad; a linear
extrapolation trained for m frames forecasts ψ_n + m·dt, so its error is m·dt − D_n. The trace
has four delay levels, one per bin, so every frame's bin is known from its delay alone.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from estimators import KalmanPredictor, MotionModel, Persistence
from estimators.interface import BasePredictor, Series
from evaluation.delay import RTTModel, RTTTrace, TraceError
from evaluation.delay_eval import BIN_LABELS, DelaySource, load_delay_source, lookahead_of, score_at_delays
from evaluation.registry import Family, ModelSpec
from evaluation.runner import RunConfig

FPS = 10.0
DT = 1.0 / FPS
LEVELS_MS = (100.0, 200.0, 300.0, 1000.0)  # one per bin: 50 %, 40 %, 9 %, 1 % of the samples


class LinearExtrapolation(BasePredictor):
    """ψ̂[n + m] = z_n + m·(z_n − z_{n−1}): a fixed-m predictor (no horizon in seconds)."""

    n_streams = 1
    requires_fit = False
    handles_missing = False

    def __init__(self, lookahead: int) -> None:
        self.name = f"Linear[m={lookahead}]"
        self.lookahead = lookahead
        self.prev = math.nan

    def _reset(self) -> None:
        self.prev = math.nan

    def _step(self, z):
        z = float(z)
        slope = 0.0 if self.prev != self.prev else z - self.prev
        self.prev = z
        return z + self.lookahead * slope

    def _predict_series(self, series: Series):
        self.reset()
        return np.array([self._step(v) for v in series.z[:, 0]])


def _trace() -> RTTTrace:
    """100 samples at 0.1 s: 50 of 100 ms, 40 of 200 ms, 9 of 300 ms, 1 of 1000 ms, interleaved."""
    rtt = np.array([LEVELS_MS[0]] * 50 + [LEVELS_MS[1]] * 40 + [LEVELS_MS[2]] * 9 + [LEVELS_MS[3]])
    rtt = np.random.default_rng(7).permutation(rtt)
    return RTTTrace(rtt, t=np.arange(rtt.size) * DT)


def _ramp(n: int = 400, name: str = "s0") -> Series:
    t = np.arange(n) * DT
    return Series(t, t.copy(), ("vis",), psi=t.copy(), name=name, object="cube")


def _spec(name: str) -> ModelSpec:
    return ModelSpec(name, "vis", ("vis",), Family.CLASSICAL, 1, lambda m, ctx: None)


def _score(models, tests, src, window=1, **kw):
    args = dict(fps=FPS, seed=3, reps=100, mcs_size=0.1, threshold_deg=10.0, trained=[1, 3], fixed_best={})
    args.update(kw)
    return score_at_delays(src, tests, ["vis"], window, models, **args)


def _bins_of(d_s: np.ndarray) -> np.ndarray:
    """The bin of each delay, from its level (the trace holds only these four)."""
    return np.searchsorted(np.array(LEVELS_MS), np.round(d_s * 1000.0))


def test_persistence_error_is_the_delay_in_every_bin() -> None:
    src = DelaySource(_trace())
    tests = [[_ramp(name="a"), _ramp(name="b")]]
    out = _score([(_spec("Persistence"), [{1: Persistence(1)}])], tests, src)
    # the expected per-frame delays: the ones the source gives each test part, scored where the
    # target t_n + D_n lies inside the session
    d = []
    for i, s in enumerate(tests[0]):
        tau = src.delays(s, 3, i)
        d.append(tau[s.t + tau <= s.t[-1] + 1e-12])
    d = np.concatenate(d)
    b = _bins_of(d)
    row = out["models"][0]
    assert row["how"] == "horizon" and row["trained"] is None
    assert row["overall"]["n"] == d.size == out["frames"]
    assert row["overall"]["rmse_deg"] == pytest.approx(math.degrees(math.sqrt(np.mean(d**2))), rel=1e-12)
    for k in range(4):
        st = row["bins"][k]
        assert out["bins"][k]["n"] == int(np.sum(b == k))
        if not np.any(b == k):
            assert st is None
            continue
        # every frame of a bin has the bin's delay: |error| = that delay, in rad
        assert st["rmse_deg"] == pytest.approx(math.degrees(LEVELS_MS[k] / 1000.0), rel=1e-9)
        assert st["mae_deg"] == pytest.approx(math.degrees(LEVELS_MS[k] / 1000.0), rel=1e-9)
        # 100 ms = 5.7 deg is under the 10-degree threshold, 200 ms = 11.5 deg over it
        assert st["over_threshold"] == (0.0 if k == 0 else 1.0)
        assert math.isnan(st["coverage95"])  # persistence gives no variance
    assert row["spike_cost_deg"] == pytest.approx(math.degrees(1.0) - math.degrees(0.1), rel=1e-9)
    assert [x["label"] for x in out["bins"]] == list(BIN_LABELS)


def test_bins_follow_the_trace_quantiles() -> None:
    q = DelaySource(_trace()).quantiles_ms()
    # numpy's linear percentiles of 50 x 100, 40 x 200, 9 x 300, 1 x 1000 ms (order statistics
    # 49/50, 89/90 and 98/99 of 100): 150, 210, 307 ms; p95 = 200 + 0.05 * 100 (stats 94/95)
    assert q == pytest.approx({"p50": 150.0, "p90": 210.0, "p95": 300.0, "p99": 307.0})
    half = DelaySource(_trace(), share=0.5).quantiles_ms()
    assert half == pytest.approx({k: v / 2 for k, v in q.items()})


def test_a_fixed_m_model_is_used_at_the_nearest_trained_m() -> None:
    src = DelaySource(_trace())
    s = _ramp()
    fits = [{1: LinearExtrapolation(1), 3: LinearExtrapolation(3)}]
    out = _score([(_spec("Linear"), fits)], [[s]], src, window=2)  # frame 0 has no slope yet: W = 2
    row = out["models"][0]
    assert row["how"] == "nearest" and row["trained"] == [1, 3]
    tau = src.delays(s, 3, 0)
    tau = tau[1:][(s.t + tau <= s.t[-1] + 1e-12)[1:]]
    # D = 0.1 s -> 1 frame -> m = 1 (error 0); 0.2 s -> 2 frames, a tie -> m = 1 (error 0.1 - 0.2);
    # 0.3 s -> m = 3 (error 0); 1.0 s -> 10 frames -> m = 3 (error 0.3 - 1.0)
    expect = {0: 0.0, 1: 0.1, 2: 0.0, 3: 0.7}
    for k, e in expect.items():
        st = row["bins"][k]
        if st is None:
            assert not np.any(_bins_of(tau) == k)
            continue
        assert st["rmse_deg"] == pytest.approx(math.degrees(e), abs=1e-9)


def test_the_filters_interval_coverage_equals_the_step_loop() -> None:
    """The coverage by bin comes from the forecast variance at each frame's own horizon: here
    recomputed frame by frame with ``step`` and ``forecast_at`` / ``forecast_variance_at``."""
    rng = np.random.default_rng(0)
    t = np.arange(600) * DT
    psi = np.sin(0.7 * t) + 0.3 * np.sin(2.1 * t)
    train = Series(t, psi + rng.normal(0, 0.02, t.size), ("vis",), psi=psi, name="train")
    test = Series(t, psi + rng.normal(0, 0.02, t.size), ("vis",), psi=psi, name="test")
    kf = KalmanPredictor(MotionModel.CV, lookahead=1)
    kf.fit([train])
    src = DelaySource(_trace())
    out = _score([(_spec("KalmanCV"), [{1: kf}])], [[test]], src)
    row = out["models"][0]
    tau = src.delays(test, 3, 0)
    kf.reset()
    yhat, var = np.empty(t.size), np.empty(t.size)
    for n in range(t.size):
        kf.step(test.z[n, 0])
        yhat[n] = kf.forecast_at(float(tau[n]))
        var[n] = kf.forecast_variance_at(float(tau[n]))
    from evaluation.scoring import delayed_targets

    target = delayed_targets(t, psi, tau)
    ok = np.isfinite(target)
    e = (yhat - target)[ok]
    inside = np.abs(e) <= 1.959963984540054 * np.sqrt(var[ok])
    b = _bins_of(tau[ok])
    assert row["overall"]["coverage95"] == pytest.approx(np.mean(inside), abs=1e-12)
    assert row["overall"]["mse"] == pytest.approx(np.mean(e**2), rel=1e-9)
    for k in range(4):
        if np.any(b == k):
            assert row["bins"][k]["coverage95"] == pytest.approx(np.mean(inside[b == k]), abs=1e-12)
            assert row["bins"][k]["sd_ratio"] == pytest.approx(
                math.sqrt(np.mean(var[ok][b == k])) / math.sqrt(np.mean(e[b == k] ** 2)), rel=1e-9
            )


def test_ranking_verdict_and_fixed_m_verdict() -> None:
    src = DelaySource(_trace())
    s = _ramp()
    models = [
        (_spec("Persistence"), [{1: Persistence(1)}]),
        (_spec("Linear"), [{1: LinearExtrapolation(1), 3: LinearExtrapolation(3)}]),
    ]
    out = _score(models, [[s]], src, window=2, fixed_best={3: ("Linear/vis", 1.5)})
    # the extrapolation is exact at 100 and 300 ms and off by 0.1 / 0.7 s at 200 / 1000 ms, while
    # persistence is off by the whole delay everywhere: the extrapolation wins overall
    assert out["ranking"]["overall"] == ["Linear/vis", "Persistence/vis"]
    assert out["verdict"]["overall"] == "Linear/vis"
    # p50 = 150 ms -> m = 2 (not scored at a fixed m here: no verdict), p95 = 300 ms -> m = 3
    fm = {e["quantile"]: e for e in out["verdict"]["fixed_m"]}
    assert fm["p50"]["lookahead"] == 2 and fm["p50"]["best"] is None
    assert fm["p95"]["lookahead"] == 3 and fm["p95"]["best"] == "Linear/vis" and fm["p95"]["rmse_deg"] == 1.5


def test_lookahead_of_a_delay() -> None:
    assert lookahead_of(100.0, 30.0) == 3  # 3.0000000000000004 frames: the rounding does not make it 4
    assert lookahead_of(76.25, 30.0) == 3
    assert lookahead_of(1.0, 30.0) == 1
    assert lookahead_of(101.0, 30.0) == 4


def test_load_delay_source(tmp_path) -> None:
    f = tmp_path / "link.csv"
    f.write_text("t,rtt_ms\n0,80\n0.5,95\n1.0,410\n1.5,82\n")
    src = load_delay_source(RunConfig(rtt_trace=str(f)))
    assert src.kind == "trace" and src.file == str(f) and len(src.source) == 4
    assert src.describe()["summary"]["median_ms"] == pytest.approx(88.5)
    m = load_delay_source(RunConfig(rtt_model="lognormal:median=80,sigma=0.3", rtt_share=0.5))
    assert m.kind == "model" and m.share == 0.5
    # half the model's median: the body is a log-normal (median 80, sigma 0.3) truncated at
    # 3 x median, so its median is exp(mu + sigma * Phi^-1(Phi(ln 3 / sigma) / 2))
    from scipy.stats import norm

    median = 80.0 * math.exp(0.3 * norm.ppf(norm.cdf(math.log(3.0) / 0.3) / 2))
    assert m.quantiles_ms()["p50"] == pytest.approx(median / 2, rel=1e-9)
    assert load_delay_source(RunConfig()) is None
    with pytest.raises(TraceError, match="absolute"):  # wall clock needs Unix times: said at once
        load_delay_source(RunConfig(rtt_trace=str(f), rtt_align="wallclock"))
    with pytest.raises(ValueError, match="model has no clock"):
        load_delay_source(RunConfig(rtt_model="lognormal:median=80,sigma=0.3", rtt_align="wallclock"))


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"rtt_trace": "a.csv", "rtt_model": "lognormal:median=80,sigma=0.3"}, "not both"),
        ({"rtt_share": 0.0}, "rtt_share"),
        ({"rtt_share": 1.5}, "rtt_share"),
        ({"rtt_align": "nearest"}, "rtt_align"),
        ({"error_threshold_deg": -1.0}, "error_threshold_deg"),
        ({"rtt_model": "gaussian:mean=3"}, "lognormal"),
        ({"rtt_column": "rtt"}, "rtt_trace"),
    ],
)
def test_run_config_refuses_bad_delay_settings(kw, match) -> None:
    with pytest.raises(ValueError, match=match):
        RunConfig(**kw)


def test_model_source_draws_a_fresh_series_per_session() -> None:
    src = DelaySource(RTTModel.from_string("lognormal:shift=40,median=80,sigma=0.3,p_spike=0.05,spike_median=400"))
    a, b = _ramp(name="a"), _ramp(name="b")
    da, db = src.delays(a, 0, 0), src.delays(b, 0, 1)
    assert not np.array_equal(da, db)
    assert np.array_equal(da, src.delays(a, 0, 0))  # the same seed and index: the same series
    assert replace(src, share=0.5).delays(a, 0, 0) == pytest.approx(da / 2)


def test_delays_longer_than_the_sessions_score_nothing_and_say_why() -> None:
    short = _ramp(n=5)  # 0.4 s long; every delay of the trace but 100-300 ms reaches past its end
    src = DelaySource(RTTTrace(np.full(10, 1000.0), t=np.arange(10) * DT))  # 1 s everywhere
    out = _score([(_spec("Persistence"), [{1: Persistence(1)}])], [[short]], src)
    assert out["frames"] == 0 and out["models"] == [] and out["verdict"]["overall"] is None
    assert out["skipped"] == [
        {"model": "Persistence/vis", "reason": "no scored frame: every delay reaches past its session's end"}
    ]


def test_a_bin_the_distribution_cannot_fill_is_marked_impossible() -> None:
    """A constant trace puts every delay at its p50: the upper bins are empty by construction
    (no warning about thin test data), unlike a bin a short test merely missed."""
    const = DelaySource(RTTTrace(np.full(10, 100.0), t=np.arange(10) * DT))
    out = _score([(_spec("Persistence"), [{1: Persistence(1)}])], [[_ramp()]], const)
    assert [b["possible"] for b in out["bins"]] == [True, False, False, False]
    four = _score([(_spec("Persistence"), [{1: Persistence(1)}])], [[_ramp()]], DelaySource(_trace()))
    assert [b["possible"] for b in four["bins"]] == [True, True, True, True]
    model = DelaySource(RTTModel.from_string("lognormal:median=80,sigma=0.3"))
    assert model.has_mass(80.0, 81.0) and not model.has_mass(80.0, 80.0)
