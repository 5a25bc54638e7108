"""Scoring at the delay each frame has: every model across a link's time-varying delay.

The fixed-lookahead evaluation (``evaluation.runner``) scores ψ̂[n + m] against ψ[n + m] for a
few m. Over a real cellular link each frame n meets its own delay D_n (``evaluation.delay``):
here every model forecasts ψ(t_n + D_n) and is scored against ``delayed_targets`` on the one
common sample set of ``scored_mask_delay`` (docs/architecture.md, "Scoring rule"; docs/delay.md).

How each model meets a frame's delay:

* a predictor that ``takes_horizon`` (the filters, persistence, the multi-horizon encoder)
  forecasts D_n itself (``predict_series(series, horizons)``); where its parameters were fitted
  per lookahead (the ``forecast`` objective), the fit at the lookahead nearest D_n is used;
* a fixed-m predictor (the paper's encoder, the stacking ensembles) is used at the lookahead m
  it was trained for that is nearest D_n · fps (``models.multihorizon.nearest_trained``); the
  section lists those m, and a spike far beyond them is scored like any other frame — the
  price of a model that cannot look further.

With a constant trace whose delay is a whole number m of frames every number here equals the
fixed-lookahead row at m (the same targets, mask and predictions).

The frames are binned by the delay distribution's quantiles (the trace's, or the model's):
D ≤ p50, p50 < D ≤ p90, p90 < D ≤ p99, D > p99 (the spikes). Per model and bin: MSE with its
block-bootstrap interval, RMSE and MAE in degrees, the share of frames whose error exceeds a
threshold, and for predictors with a forecast variance the coverage of the 95 % interval and
the ratio of the predicted to the actual spread; per bin the ranking and the model confidence
set. Nothing here renders (``evaluation.report``) or warns (``evaluation.diagnostics``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from estimators.interface import Series
from evaluation import metrics
from evaluation.delay import RTTModel, RTTTrace, TraceError, delays_for_session, read_rtt_trace
from evaluation.scoring import delayed_targets, scored_mask_delay

__all__ = [
    "BIN_LABELS",
    "MIN_BIN_FRAMES",
    "DelaySource",
    "load_delay_source",
    "lookahead_of",
    "score_at_delays",
]

#: The delay bins, by the delay distribution's quantiles.
BIN_LABELS = ("≤ p50", "p50–p90", "p90–p99", "> p99")
#: A bin with fewer scored frames gets no model confidence set (and the diagnostics warn).
MIN_BIN_FRAMES = 30
#: Samples drawn from a model to fix its quantiles when it has no closed form for a share.
_MODEL_QUANTILES = (0.5, 0.9, 0.95, 0.99)


def lookahead_of(delay_ms: float, fps: float) -> int:
    """m = ⌈D · fps⌉ (at least 1): the lookahead the fixed-delay evaluation gives a delay."""
    return max(1, math.ceil(delay_ms / 1000.0 * fps - 1e-9))


@dataclass(frozen=True, eq=False)
class DelaySource:
    """Where a run's per-frame delays come from: a measured trace or a model, and how it is used.

    Attributes
    ----------
    source : RTTTrace or RTTModel
    share : float
        The part of the RTT the prediction covers (``RunConfig.rtt_share``).
    align : str
        ``cycle`` or ``wallclock`` (``delays_for_session``).
    file : str or None
        The trace's path.
    fitted : RTTModel or None
        The model fitted to the trace (None for a model, or where the fit failed).
    """

    source: RTTTrace | RTTModel
    share: float = 1.0
    align: str = "cycle"
    file: str | None = None
    fitted: RTTModel | None = None

    @property
    def kind(self) -> str:
        return "model" if isinstance(self.source, RTTModel) else "trace"

    def quantiles_ms(self) -> dict[str, float]:
        """p50, p90, p95, p99 of the delay D = share × RTT, ms (the trace's samples, or the model's
        distribution)."""
        q = np.array(_MODEL_QUANTILES)
        if isinstance(self.source, RTTModel):
            v = self.source.quantile(q)
        else:
            v = np.percentile(self.source.rtt_ms, 100.0 * q)
        return {f"p{round(100 * p)}": float(self.share * x) for p, x in zip(q, v)}

    def has_mass(self, lo_ms: float, hi_ms: float, first: bool = False) -> bool:
        """Whether the delay distribution puts any value in (lo, hi] ([0, hi] for the first bin):
        a bin without is empty by construction (a constant trace's upper bins), not for want of
        test data."""
        if isinstance(self.source, RTTModel):
            return hi_ms > lo_ms  # a continuous distribution
        d = self.share * self.source.rtt_ms
        return bool(np.any((d <= hi_ms) & ((d > lo_ms) | first)))

    def describe(self) -> dict[str, Any]:
        """The ``source`` entry of the results' ``delay_trace`` section."""
        summary = None
        if isinstance(self.source, RTTTrace):
            s = self.source.summary()
            summary = {k: getattr(s, k) for k in s.__dataclass_fields__}
        return {
            "kind": self.kind,
            "file": self.file,
            "model": self.source.describe() if isinstance(self.source, RTTModel) else None,
            "fitted": self.fitted.describe() if self.fitted is not None else None,
            "summary": summary,
        }

    def delays(self, series: Series, seed: int, index: int) -> NDArray[np.float64]:
        """D_n (s) for every frame of one test part; ``index`` numbers the run's test parts."""
        start = series.meta.get("start_time") if isinstance(series.meta, Mapping) else None
        return delays_for_session(
            self.source,
            series.t,
            seed=seed,
            session_index=index,
            share=self.share,
            start_time=float(start) if isinstance(start, (int, float)) else None,
            mode=self.align,
        )


def load_delay_source(config: Any) -> DelaySource | None:
    """The run's ``DelaySource`` from its ``RunConfig`` (``rtt_trace`` or ``rtt_model``); None
    without either. A trace that cannot be used raises its one-line ``TraceError``."""
    if getattr(config, "rtt_trace", None):
        trace = read_rtt_trace(config.rtt_trace, time_column=config.rtt_time_column, rtt_column=config.rtt_column)
        if config.rtt_align == "wallclock" and not trace.absolute:
            raise TraceError(
                trace.source or str(config.rtt_trace),
                None,
                "wall-clock alignment needs a time column of absolute (Unix) times; this trace has"
                + (" relative times only" if trace.t is not None else " no time column"),
            )
        try:
            fitted: RTTModel | None = RTTModel.fit(trace)
        except (ValueError, FloatingPointError, RuntimeError):  # e.g. a constant trace has no spread to fit
            fitted = None
        return DelaySource(trace, config.rtt_share, config.rtt_align, str(config.rtt_trace), fitted)
    if getattr(config, "rtt_model", None):
        if config.rtt_align == "wallclock":
            raise ValueError("--rtt-align wallclock needs a measured trace with Unix times; a model has no clock")
        return DelaySource(RTTModel.from_string(config.rtt_model), config.rtt_share, config.rtt_align)
    return None


def _bin_of(d_ms: NDArray[np.float64], q: Mapping[str, float]) -> NDArray[np.int64]:
    """0 … 3: D ≤ p50, ≤ p90, ≤ p99, above."""
    edges = np.array([q["p50"], q["p90"], q["p99"]])
    return np.searchsorted(edges, d_ms, side="left").astype(np.int64)


def _forecast(
    preds: Mapping[int, Any], series: Series, tau: NDArray[np.float64], fps: float
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None, NDArray[np.int64]]:
    """One model's ψ̂(t_n + D_n) for every frame, its variance (or None), and the m used per
    frame, from its fits at the lookaheads ``preds`` (m → fitted predictor)."""
    from models.multihorizon import nearest_trained

    ms = sorted(preds)
    used = np.asarray(nearest_trained(tau, fps, ms), dtype=np.int64).reshape(-1)
    yhat = np.full(len(series), np.nan)
    var: NDArray[np.float64] | None = None
    for m in np.unique(used):
        pred, at = preds[int(m)], used == m
        if getattr(pred, "takes_horizon", False):
            if getattr(pred, "gives_variance", False) and hasattr(pred, "trace"):
                tr = pred.trace(series, tau)
                y, v = tr.forecast, tr.forecast_variance
            else:
                y, v = pred.predict_series(series, tau), None
        else:
            y, v = pred.predict_series(series), None
        yhat[at] = y[at]
        if v is not None:
            if var is None:
                var = np.full(len(series), np.nan)
            var[at] = v[at]
        pred.reset()
    return yhat, var, used


def _stats(e, v, seg, threshold_rad, reps, seed) -> dict[str, Any]:
    """One model's numbers on a set of scored frames (errors e, variances v or None)."""
    n = int(e.size)
    if n == 0:
        return {}
    z = np.zeros_like(e)
    mse = float(np.mean(e**2))
    lo, hi = metrics.mse_interval(z, e, reps=reps, seed=seed, segments=seg) if n >= 2 else (math.nan, math.nan)
    cov = ratio = math.nan
    if v is not None and np.all(np.isfinite(v)) and np.all(v >= 0):
        cov = metrics.coverage(z, e, v)
        ratio = float(math.sqrt(np.mean(v)) / math.sqrt(mse)) if mse > 0 else math.nan
    return {
        "n": n,
        "mse": mse,
        "mse_lo": float(lo),
        "mse_hi": float(hi),
        "rmse_deg": math.degrees(math.sqrt(mse)),
        "mae_deg": math.degrees(float(np.mean(np.abs(e)))),
        "over_threshold": float(np.mean(np.abs(e) > threshold_rad)),
        "coverage95": float(cov),
        "sd_ratio": ratio,
        "segments": int(np.unique(seg).size),
    }


def score_at_delays(
    src: DelaySource,
    tests: Sequence[Sequence[Series]],
    used: Sequence[str],
    window: int,
    models: Sequence[tuple[Any, Sequence[Mapping[int, Any]]]],
    *,
    fps: float,
    seed: int,
    reps: int,
    mcs_size: float,
    threshold_deg: float,
    trained: Sequence[int],
    fixed_best: Mapping[int, tuple[str, float]],
) -> dict[str, Any]:
    """The ``delay_trace`` section of the results.

    Parameters
    ----------
    src : DelaySource
    tests : sequence of sequence of Series
        Each fold's test parts (every stream of the run).
    used : sequence of str
        The stream columns of the run (the common sample set needs every one seen).
    window : int
        W, the scoring rule's window.
    models : sequence of (ModelSpec, per-fold {m: fitted predictor})
        Each model with its fits, fold by fold, at every lookahead it was fitted for.
    fps, seed, reps, mcs_size, threshold_deg :
        The frame rate; the run's seed, bootstrap replications and MCS size; the error
        threshold (degrees) of ``over_threshold``.
    trained : sequence of int
        The lookaheads the fixed-m networks were trained at.
    fixed_best : mapping
        m → (best model key, its RMSE in degrees) of the fixed-lookahead evaluation, for the
        verdict at the distribution's p50 and p95.
    """
    q = src.quantiles_ms()
    # the delays and the common sample set of every test part
    parts: list[dict[str, Any]] = []
    index = 0
    for f, fold in enumerate(tests):
        for i, s in enumerate(fold):
            tau = src.delays(s, seed, index)
            index += 1
            mask = scored_mask_delay(s.psi, s.select(*used).z, window, s.t, tau)
            parts.append(
                {
                    "fold": f,
                    "i": i,
                    "series": s,
                    "tau": tau,
                    "mask": mask,
                    "target": delayed_targets(s.t, s.psi, tau),
                    "label": f * 100_000 + i,
                }
            )
    d_ms = np.concatenate([p["tau"][p["mask"]] for p in parts]) * 1000.0
    bins = _bin_of(d_ms, q)
    seg = np.concatenate([np.full(int(p["mask"].sum()), p["label"], dtype=np.int64) for p in parts])
    threshold_rad = math.radians(threshold_deg)

    rows: list[dict[str, Any]] = []
    errs: dict[str, NDArray[np.float64]] = {}
    skipped: list[dict[str, str]] = []
    for spec, fits in models:
        e_all, v_all, clamped = [], [], 0
        has_var = True
        for p in parts:
            preds = fits[p["fold"]]
            series = p["series"].select(*spec.inputs)
            yhat, var, _ = _forecast(preds, series, p["tau"], fps)
            mk = p["mask"]
            e_all.append((yhat - p["target"])[mk])
            if var is None:
                has_var = False
            else:
                v_all.append(var[mk])
            for pred in preds.values():
                if hasattr(pred, "beyond_range"):
                    clamped += int(np.sum(pred.beyond_range(p["tau"])[mk]))
                    break
        e = np.concatenate(e_all)
        if e.size == 0:  # no frame's target lies inside its session (delays longer than the test parts)
            skipped.append({"model": spec.key, "reason": "no scored frame: every delay reaches past its session's end"})
            continue
        if not np.all(np.isfinite(e)):
            skipped.append(
                {"model": spec.key, "reason": f"non-finite forecasts on {int(np.sum(~np.isfinite(e)))} scored frames"}
            )
            continue
        v = np.concatenate(v_all) if has_var and v_all else None
        some = fits[-1]
        first = some[min(some)]
        mh = getattr(first, "max_lookahead", None) if hasattr(first, "beyond_range") else None
        takes = bool(getattr(first, "takes_horizon", False))
        overall = _stats(e, v, seg, threshold_rad, reps, seed)
        per_bin = []
        for b in range(len(BIN_LABELS)):
            at = bins == b
            st = _stats(e[at], None if v is None else v[at], seg[at], threshold_rad, reps, seed)
            per_bin.append(st or None)
        lo_b, hi_b = per_bin[0], per_bin[-1]
        errs[spec.key] = e
        beyond = None  # frames whose delay lies beyond what the model was trained for
        if mh is not None:
            beyond = clamped
        elif not takes:
            beyond = int(np.sum(d_ms / 1000.0 * fps > max(some) + 0.5))
        rows.append(
            {
                "model": spec.name,
                "stream": spec.stream,
                "family": spec.family.value,
                "how": "horizon" if takes else "nearest",
                "trained": None if takes else sorted(some),
                "max_lookahead": int(mh) if mh is not None else None,
                "clamped": clamped if mh is not None else None,
                "beyond_trained": beyond,
                "overall": overall,
                "bins": per_bin,
                "spike_cost_deg": (hi_b["rmse_deg"] - lo_b["rmse_deg"]) if lo_b and hi_b else math.nan,
            }
        )
    rows.sort(key=lambda r: r["overall"]["mse"])
    keys = [f"{r['model']}/{r['stream']}" for r in rows]
    ranking = {"overall": keys, "bins": []}
    mcs = {"overall": _mcs(errs, keys, None, seg, mcs_size, reps, seed), "bins": []}
    best_bins: list[str | None] = []
    for b in range(len(BIN_LABELS)):
        ok = [r for r in rows if r["bins"][b]]
        order = sorted(ok, key=lambda r: r["bins"][b]["mse"])
        ranking["bins"].append([f"{r['model']}/{r['stream']}" for r in order])
        best_bins.append(ranking["bins"][-1][0] if order else None)
        mcs["bins"].append(_mcs(errs, keys, bins == b, seg, mcs_size, reps, seed))
    fixed = []
    for name in ("p50", "p95"):
        m = lookahead_of(q[name], fps)
        best, rmse = fixed_best.get(m, (None, math.nan))
        fixed.append({"quantile": name, "delay_ms": q[name], "lookahead": m, "best": best, "rmse_deg": rmse})
    edges = [0.0, q["p50"], q["p90"], q["p99"], math.inf]
    return {
        "source": src.describe(),
        "share": src.share,
        "align": src.align,
        "fps": fps,
        "threshold_deg": threshold_deg,
        "quantiles_ms": q,
        "bins": [
            _bin(lab, edges[b], edges[b + 1], bins == b, seg)
            | {"possible": src.has_mass(edges[b], edges[b + 1], b == 0)}
            for b, lab in enumerate(BIN_LABELS)
        ],
        "frames": int(d_ms.size),
        "delay_ms_scored": _spread(d_ms),
        "trained_lookaheads": sorted(int(m) for m in trained),
        "models": rows,
        "ranking": ranking,
        "mcs": mcs,
        "verdict": {"overall": keys[0] if keys else None, "bins": best_bins, "fixed_m": fixed},
        "skipped": skipped,
    }


def _bin(label: str, lo: float, hi: float, at: NDArray[np.bool_], seg: NDArray[np.int64]) -> dict[str, Any]:
    return {"label": label, "lo_ms": lo, "hi_ms": hi, "n": int(np.sum(at)), "segments": int(np.unique(seg[at]).size)}


def _spread(d_ms: NDArray[np.float64]) -> dict[str, float]:
    if d_ms.size == 0:
        return {"min": math.nan, "median": math.nan, "p95": math.nan, "max": math.nan}
    return {
        "min": float(d_ms.min()),
        "median": float(np.median(d_ms)),
        "p95": float(np.percentile(d_ms, 95)),
        "max": float(d_ms.max()),
    }


def _mcs(errs, keys, at, seg, size, reps, seed) -> list[str] | None:
    """The model confidence set on the frames ``at`` (all where None); None with fewer than
    ``MIN_BIN_FRAMES`` frames or fewer than two models."""
    if len(keys) < 2:
        return list(keys) or None
    sel = slice(None) if at is None else at
    L = np.stack([errs[k][sel] ** 2 for k in keys], axis=1)
    if L.shape[0] < MIN_BIN_FRAMES:
        return None
    res = metrics.model_confidence_set(L, list(keys), size=size, reps=reps, seed=seed, segments=seg[sel])
    return list(res.included)
