"""What the filters learn from training series: the frame period, R from the reference, and
the searches over log-parameters that choose the rest.

**R from the reference.** The measurement noise R of a stream is estimated in closed form from
the reference ψ that a training ``Series`` carries: R = mean((z − ψ)²) over the frames where
both are finite (the error variance the filter should expect, bias included). Where the
reference is (nearly) the stream itself — a single sensor whose own reading is the only ψ
there is, such as an IMU's orientation, or an encoder — that estimate is 0 (or close to it) and
says nothing about the sensor's noise: the likelihood would then put every mismatch into q. Such
a stream is *self-referenced* (``self_referenced``): the mean square of z − ψ is below
``SELF_REFERENCE_RATIO`` of half the mean square frame-to-frame change of z, or most frames have
z = ψ exactly. Its R is not taken from the reference but searched with q by the likelihood,
never below a floor from the sensor's resolution (``resolution_floor``: Δ²/12, the variance of
rounding to a quantisation step Δ found in the readings or given as ``resolution``).

**The objective** (``FitObjective``). ``LIKELIHOOD``: the process noise (and any free R, a
DAMPED model's τ, an IMM's stay probability) by maximum likelihood of the filter's one-step
innovations, −Σ log N(y_n; 0, S_n), searched over the logarithm of each parameter with
``scipy.optimize``, on training series only. ``FORECAST``: from that optimum, q (τ; the IMM's
q of every mode and its stay probability) is searched again to minimise the mean squared error
of the m-step forecast against ψ[n + m] on the validation series (``forecast_mse``), R kept.
The forecast alone cannot set the scale of the noise (the forecast depends on q / R only), which
is why R comes from the reference or the likelihood.

**Bounds.** Every search is a box (``minimize_log``). A parameter that ends within
``BOUND_TOLERANCE`` of an edge of its box is reported (``LogSearch.at_bound``; the predictors'
``fit_info["at_bound"]`` and a ``FitBoundWarning``): the optimum may lie beyond, and the number
is the edge of the search, not an estimate.
"""

from __future__ import annotations

import hashlib
import math
import warnings
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize, minimize_scalar

from estimators.interface import Series

__all__ = [
    "FitBoundWarning",
    "FitWarning",
    "LogSearch",
    "fit_chunks",
    "forecast_blocks",
    "forecast_mse",
    "minimize_log",
    "reference_r",
    "resolution_floor",
    "self_referenced",
    "training_dt",
]

#: The smallest R a fit may return (rad²): a stream that equals its reference would otherwise
#: give R = 0 and a singular innovation.
R_FLOOR = 1e-12
#: Shortest piece of a session that the likelihood is computed on (frames): shorter pieces would
#: be dominated by the start-up of the filter from its wide prior.
MIN_CHUNK = 300
#: A stream whose mean square error against the reference is below this share of half its mean
#: square frame-to-frame change is self-referenced: the reference explains it a hundred times
#: better in RMS than the stream's own change from one frame to the next, which no independent
#: sensor does (a marker at 30 fps: about 0.5; a 100 Hz IMU against its own angle: 0).
SELF_REFERENCE_RATIO = 1e-4
#: ... or when at least this share of its frames equal the reference exactly.
SELF_REFERENCE_EXACT = 0.5
#: A search's parameter within this distance (in log units, about 5 %) of an edge of its box is
#: reported as on that bound.
BOUND_TOLERANCE = 0.05
#: Evaluations of the forecast objective a fit may spend (a Nelder-Mead search over 2 … 5
#: log-parameters from the likelihood's optimum; one evaluation runs the filter over at most
#: ``max_fit_frames`` validation frames).
FORECAST_EVALS = 60
#: Frames of one block of the forecast objective, and the frames at its start that are not
#: scored (the filter settles from its wide prior within a few frames).
FORECAST_BLOCK = 200
FORECAST_BURN_IN = 20
MIN_FORECAST_SCORED = 20
#: Frames the forecast objective runs the filter over (in blocks), at most: half to search,
#: half to check (``kalman.forecast_search``). Fewer let a few events (a long dropout, a burst
#: of outliers) decide the parameters: on the stress world with 2000 frames the fitted IMMs
#: ranged from skill −0.46 to +0.39 over m = 1, 3, 6; with 8000 from +0.24 to +0.42 (every
#: IMM at or above its likelihood fit). One evaluation costs ~0.1 s for an IMM (8000 steps of
#: ~15 µs), so an IMM's forecast stage takes ~6 s per lookahead.
FORECAST_FRAMES = 8000
#: The range the forecast objective searches the robust update's threshold c in: from 1
#: (every innovation beyond one standard deviation discounted) to 30 (a Gaussian update for all
#: but gross errors); it starts at the configured c.
ROBUST_RANGE = (1.0, 30.0)


class FitWarning(UserWarning):
    """Something ``fit`` could not do as asked (it says what it did instead)."""


class FitBoundWarning(FitWarning):
    """A fitted parameter ended on an edge of its search: the number is the edge, not an estimate."""


class LogSearch(NamedTuple):
    """What ``minimize_log`` found: the best θ, and for each parameter whether it is on a bound."""

    theta: NDArray[np.float64]
    at_bound: tuple[bool, ...]


def training_dt(train: Sequence[Series], name: str) -> float:
    """The frame period (s) of the training series: the median over series of their median.

    Warns (``UserWarning``) if the series' frame periods differ by more than 1 %: the filters
    assume one fixed period.

    Raises
    ------
    ValueError
        If no series has two frames.
    """
    dts = np.array([s.dt for s in train if len(s) >= 2 and s.dt > 0])
    if dts.size == 0:
        raise ValueError(f"{name}: no training series has two frames to measure the frame period")
    dt = float(np.median(dts))
    if np.any(np.abs(dts - dt) > 0.01 * dt):
        warnings.warn(
            f"{name}: the training series have different frame periods"
            f" ({dts.min():.6g}-{dts.max():.6g} s); the filter uses their median {dt:.6g} s",
            stacklevel=3,
        )
    return dt


def reference_r(train: Sequence[Series], robust: bool = False) -> list[float | None]:
    """R of each stream from its error against the reference: mean((z − ψ)²), rad².

    With ``robust``, (1.4826 median |z − ψ|)² instead: the variance of the Gaussian core of the
    errors (1.4826 = 1 / Φ⁻¹(3/4) makes it the variance for Gaussian errors), which occasional
    errors of several degrees do not inflate, as they inflate the mean square; the robust update
    (``KalmanConfig.robust``) takes the tail.

    Returns
    -------
    list of (float or None), one per column
        None for a column with no frame where both it and the reference are finite, and for a
        self-referenced column (``self_referenced``): its R is searched by the fit instead.
    """
    k = train[0].n_streams
    sums = np.zeros(k)
    counts = np.zeros(k, dtype=np.int64)
    errors: list[list[NDArray[np.float64]]] = [[] for _ in range(k)]
    for s in train:
        if s.psi is None:
            continue
        err = s.z - s.psi[:, None]  # (N, k)
        ok = np.isfinite(err)
        sums += np.square(np.where(ok, err, 0.0)).sum(axis=0)
        counts += ok.sum(axis=0)
        if robust:
            for c in range(k):
                errors[c].append(np.abs(err[ok[:, c], c]))
    own = self_referenced(train)
    if robust:
        return [
            max(float((1.4826 * np.median(np.concatenate(errors[c]))) ** 2), R_FLOOR)
            if counts[c] and not own[c]
            else None
            for c in range(k)
        ]
    return [max(float(sums[c] / counts[c]), R_FLOOR) if counts[c] and not own[c] else None for c in range(k)]


def self_referenced(train: Sequence[Series]) -> list[bool]:
    """Whether each column's reference is (nearly) the column itself (module docstring).

    True where mean((z − ψ)²) < ``SELF_REFERENCE_RATIO`` · mean((z[n+1] − z[n])²) / 2, or where
    at least ``SELF_REFERENCE_EXACT`` of the frames with both finite have z = ψ exactly; False
    for a column without such frames (nothing to judge) or that never changes.
    """
    k = train[0].n_streams
    err2 = np.zeros(k)
    diff2 = np.zeros(k)
    exact = np.zeros(k)
    n_err = np.zeros(k)
    n_diff = np.zeros(k)
    for s in train:
        if s.psi is None:
            continue
        err = s.z - s.psi[:, None]
        ok = np.isfinite(err)
        err2 += np.square(np.where(ok, err, 0.0)).sum(axis=0)
        exact += (ok & (err == 0.0)).sum(axis=0)
        n_err += ok.sum(axis=0)
        d = np.diff(s.z, axis=0)
        okd = np.isfinite(d)
        diff2 += np.square(np.where(okd, d, 0.0)).sum(axis=0)
        n_diff += okd.sum(axis=0)
    out = []
    for c in range(k):
        if n_err[c] == 0 or n_diff[c] == 0 or diff2[c] == 0.0:
            out.append(False)
            continue
        ratio = (err2[c] / n_err[c]) / (0.5 * diff2[c] / n_diff[c])
        out.append(bool(ratio < SELF_REFERENCE_RATIO or exact[c] >= SELF_REFERENCE_EXACT * n_err[c]))
    return out


def resolution_floor(train: Sequence[Series], column: int, resolution: float | None = None) -> float:
    """The smallest R (rad²) a search may give column ``column``: Δ²/12, the variance of rounding
    to the sensor's quantisation step Δ, and never below ``R_FLOOR``.

    Δ is ``resolution`` where given (rad); else the step found in the training readings: the
    smallest gap between distinct values, if at least 99 % of all gaps are whole multiples of it
    (to 1 %), as for an encoder's counts or an IMU's fixed-point angles. Readings without such a
    step (continuous values, or fewer than 10 distinct ones) give ``R_FLOOR``.
    """
    if resolution is None:
        values = np.unique(np.concatenate([s.z[:, column][np.isfinite(s.z[:, column])] for s in train]))
        gaps = np.diff(values)
        if gaps.size >= 9:
            step = float(gaps.min())
            ratio = gaps / step
            if step > 0.0 and np.mean(np.abs(ratio - np.round(ratio)) <= 0.01) >= 0.99:
                resolution = step
    if resolution is None:
        return R_FLOOR
    return max(float(resolution) ** 2 / 12.0, R_FLOOR)


def fit_chunks(train: Sequence[Series], max_frames: int) -> list[NDArray[np.float64]]:
    """Observation blocks (n_i, k) to compute the likelihood on, at most ``max_frames`` in all.

    Every training series contributes its leading part (at least ``MIN_CHUNK`` frames where it
    has them), in order, so that all sessions are represented when the budget allows.
    """
    per = max(MIN_CHUNK, math.ceil(max_frames / len(train)))
    out = []
    left = max_frames
    for s in train:
        if left <= 0:
            break
        n = min(len(s), per, left)
        out.append(np.ascontiguousarray(s.z[:n]))
        left -= n
    return out


def has_observations(chunks: Sequence[NDArray[np.float64]]) -> bool:
    """Whether any block holds a finite observation."""
    return any(bool(np.isfinite(c).any()) for c in chunks)


def minimize_log(
    fun: Callable[[NDArray[np.float64]], float],
    start: Sequence[float],
    half_width: Sequence[float],
    xatol: float,
    max_evals: int,
    lower: Sequence[float | None] | None = None,
    upper: Sequence[float | None] | None = None,
) -> LogSearch:
    """Minimise ``fun`` over log-parameters θ in the box start ± half_width.

    ``lower`` raises the low edge of a parameter's box where it is not None (R's floor from the
    sensor's resolution, say), ``upper`` lowers the high edge; a start outside is moved in. One parameter: bounded
    Brent search (``minimize_scalar``). Several: Nelder-Mead from ``start`` (out-of-box values
    are clipped before ``fun`` sees them, so the search stays bounded).

    Returns
    -------
    LogSearch
        The best θ found, and for each parameter whether it lies within ``BOUND_TOLERANCE`` of
        an edge of its box.
    """
    start = np.asarray(start, dtype=np.float64)
    half = np.asarray(half_width, dtype=np.float64)
    lo, hi = start - half, start + half
    if lower is not None:
        for i, v in enumerate(lower):
            if v is not None:
                lo[i] = max(lo[i], float(v))
                hi[i] = max(hi[i], lo[i])
    if upper is not None:
        for i, v in enumerate(upper):
            if v is not None:
                hi[i] = min(hi[i], float(v))
                lo[i] = min(lo[i], hi[i])
    start = np.clip(start, lo, hi)
    if start.size == 1:
        res = minimize_scalar(
            lambda t: fun(np.array([t])),
            bounds=(float(lo[0]), float(hi[0])),
            method="bounded",
            options={"xatol": xatol, "maxiter": max_evals},
        )
        theta = np.array([float(res.x)])
    else:

        def boxed(theta: NDArray[np.float64]) -> float:
            return fun(np.clip(theta, lo, hi))

        res = minimize(
            boxed,
            start,
            method="Nelder-Mead",
            options={"xatol": xatol, "fatol": 1e-3, "maxfev": max_evals},
        )
        theta = np.clip(np.asarray(res.x, dtype=np.float64), lo, hi)
    at = tuple(near_edge(float(t), float(a), float(b)) for t, a, b in zip(theta, lo, hi))
    return LogSearch(theta, at)


def near_edge(t: float, lo: float, hi: float) -> bool:
    """Whether log-parameter t lies within ``BOUND_TOLERANCE`` of lo or hi."""
    return t - lo <= BOUND_TOLERANCE or hi - t <= BOUND_TOLERANCE


def forecast_blocks(series: Sequence[Series], max_frames: int) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """(observations (n, k), target (n,)) blocks of ``series`` for the forecast objective, at
    most ``max_frames`` frames in all.

    Blocks of ``FORECAST_BLOCK`` frames start at evenly spaced positions over all the frames of
    all the series (a series shorter than a block is one block; never more blocks than the
    frames fill, so short data are used once, not overlapped), so that a session's start,
    usually a hold, weighs no more than its moves; ``forecast_mse`` leaves out each block's
    first ``FORECAST_BURN_IN`` frames, in which the filter settles from its prior. The target is
    the reference ψ where the series has one; otherwise the mean of the finite streams at each
    frame (the sensor's own later reading), NaN where none is.
    """
    lengths = np.array([len(s) for s in series])
    total = int(lengths.sum())
    n_blocks = max(1, min(max_frames // FORECAST_BLOCK, math.ceil(total / FORECAST_BLOCK)))  # no overlap
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    out = []
    seen: set[tuple[int, int]] = set()
    for pos in np.linspace(0, max(total - 1, 0), n_blocks).round().astype(int):
        i = int(np.searchsorted(offsets, pos, side="right") - 1)
        s = series[i]
        start = int(min(pos - offsets[i], max(len(s) - FORECAST_BLOCK, 0)))
        if (i, start) in seen or len(s) == 0:
            continue
        seen.add((i, start))
        zs = np.ascontiguousarray(s.z[start : start + FORECAST_BLOCK])
        if s.psi is not None:
            target = np.asarray(s.psi[start : start + FORECAST_BLOCK], dtype=np.float64)
        else:
            ok = np.isfinite(zs)
            counts = ok.sum(axis=1)
            sums = np.where(ok, zs, 0.0).sum(axis=1)
            target = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
        out.append((zs, np.ascontiguousarray(target)))
    return out


def forecast_mse(
    forecasts: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    blocks: Sequence[tuple[NDArray[np.float64], NDArray[np.float64]]],
    m: int,
) -> float:
    """Mean of (ψ̂[n + m] − target[n + m])² over the frames of ``blocks`` where both are finite,
    each block's first ``FORECAST_BURN_IN`` frames left out (fewer in a block too short to keep
    ``MIN_FORECAST_SCORED``).

    ``forecasts(zs)`` runs a filter from its prior over one block and returns ψ̂[n + m] after
    each frame. inf where no frame has both.
    """
    total, count = 0.0, 0
    for zs, target in blocks:
        if len(target) <= m:
            continue
        err = forecasts(zs)[: len(target) - m] - target[m:]
        ok = np.isfinite(err)
        ok[: min(FORECAST_BURN_IN, max(len(ok) - MIN_FORECAST_SCORED, 0))] = False
        total += float(np.square(err[ok]).sum())
        count += int(ok.sum())
    return total / count if count else math.inf


def count_forecast_pairs(blocks: Sequence[tuple[NDArray[np.float64], NDArray[np.float64]]], m: int) -> int:
    """Frames of ``blocks`` whose target m frames on is finite and that have an observation up to
    them: what ``forecast_mse`` can average over (an upper bound, before the forecasts exist)."""
    return int(sum(np.isfinite(t[m:]).sum() for _, t in blocks if len(t) > m))


def data_fingerprint(series: Sequence[Series], *extra: object) -> str:
    """A digest of the series' observations, references and frame periods, and of ``extra``:
    equal for the same training data, so a fit can reuse its likelihood stage at another m."""
    h = hashlib.blake2b(digest_size=16)
    for s in series:
        h.update(np.ascontiguousarray(s.z, dtype=np.float64).tobytes())
        h.update(b"psi" if s.psi is not None else b"none")
        if s.psi is not None:
            h.update(np.ascontiguousarray(s.psi, dtype=np.float64).tobytes())
        h.update(repr(float(s.dt)).encode())
    h.update(repr(extra).encode())
    return h.hexdigest()


def warn_at_bound(name: str, at_bound: Sequence[str]) -> None:
    """A ``FitBoundWarning`` naming the parameters of ``name``'s fit that ended on a bound."""
    if at_bound:
        warnings.warn(
            f"{name}: the fit of {', '.join(at_bound)} ended on the edge of its search range;"
            " the value is that edge, not an estimate (fit_info['at_bound'])",
            FitBoundWarning,
            stacklevel=4,
        )
