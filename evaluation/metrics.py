"""Scores of ψ predictions: pure functions of arrays (docs/architecture.md, "one concept, one home").

Point scores (MSE, MAE in rad² / rad; on the training part's min-max scale of ψ, as the paper's
Table 2 reports; RMSE in degrees for people; skill against persistence), and the statistics that
say whether a difference is real when errors are autocorrelated, as forecast errors of a
smooth angle are:

* a 95 % interval for an MSE by the moving-block bootstrap (Künsch 1989), blocks of the
  Politis–White (2004) optimal length, from ``arch``;
* the Diebold–Mariano (1995) test of equal accuracy with the Harvey–Leybourne–Newbold (1997)
  small-sample correction (a few lines: no library implements the correction);
* the Model Confidence Set of Hansen, Lunde & Nason (2011), from ``arch``: the models not
  significantly worse than the best.

The samples of a benchmark come from several test sessions and, under rolling-origin evaluation,
from several folds: a bootstrap block must not run from the end of one into the start of
another. Given ``segments`` (a label per sample; a segment is a run of equal labels), the
interval and the MCS resample whole non-overlapping blocks cut inside each segment (Carlstein
1986), and the DM test's autocovariances pair only samples of the same segment.

Every function takes targets and predictions (or errors) as arrays and returns numbers; nothing
here knows about models, timing or reports.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats

__all__ = [
    "DMResult",
    "MCSResult",
    "coverage",
    "diebold_mariano",
    "explained_variance",
    "knee",
    "mae",
    "model_confidence_set",
    "mse",
    "mse_interval",
    "normalised",
    "rmse_deg",
    "segment_blocks",
    "skill",
]


def _pair(y: ArrayLike, yhat: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    a = np.asarray(y, dtype=np.float64).reshape(-1)
    b = np.asarray(yhat, dtype=np.float64).reshape(-1)
    if a.shape != b.shape:
        raise ValueError(f"targets and predictions differ in length: {a.shape} vs {b.shape}")
    if a.size == 0:
        raise ValueError("no samples to score")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("targets and predictions must be finite (select the scored samples first)")
    return a, b


def mse(y: ArrayLike, yhat: ArrayLike) -> float:
    """Mean squared error, in the square of the inputs' unit (rad²)."""
    a, b = _pair(y, yhat)
    return float(np.mean((b - a) ** 2))


def mae(y: ArrayLike, yhat: ArrayLike) -> float:
    """Mean absolute error, in the inputs' unit (rad)."""
    a, b = _pair(y, yhat)
    return float(np.mean(np.abs(b - a)))


def rmse_deg(y: ArrayLike, yhat: ArrayLike) -> float:
    """Root mean squared error in degrees, for inputs in rad."""
    return math.degrees(math.sqrt(mse(y, yhat)))


def normalised(value: float, psi_range: float, power: int) -> float:
    """A score on the min-max scale of ψ: ``value / range**power``.

    Min-max scaling maps ψ to (ψ − min) / range, so errors scale by 1/range: MSE by range⁻²
    (``power=2``), MAE by range⁻¹ (``power=1``). ``psi_range`` is the training part's
    max − min of ψ (rad), never the test part's.
    """
    if not psi_range > 0:
        raise ValueError(f"psi_range must be positive, got {psi_range}")
    return float(value) / float(psi_range) ** power


def skill(mse_model: float, mse_persistence: float) -> float:
    """1 − MSE / MSE(persistence) on the same stream and samples (0: no better; 1: perfect)."""
    if not mse_persistence > 0:
        return math.nan
    return 1.0 - float(mse_model) / float(mse_persistence)


def coverage(y: ArrayLike, yhat: ArrayLike, variance: ArrayLike, level: float = 0.95) -> float:
    """Share of targets inside the Gaussian ``level`` prediction interval yhat ± z·sqrt(var)."""
    a, b = _pair(y, yhat)
    v = np.asarray(variance, dtype=np.float64).reshape(-1)
    if v.shape != a.shape or np.any(~np.isfinite(v)) or np.any(v < 0):
        raise ValueError("variance must be finite, non-negative and of the targets' length")
    z = stats.norm.ppf(0.5 + level / 2)
    return float(np.mean(np.abs(a - b) <= z * np.sqrt(v)))


def _block_length(x: NDArray[np.float64]) -> int:
    """Politis–White optimal block length for the moving-block bootstrap (at least 1); n^(1/3)
    where the series is too short for its estimate."""
    from arch.bootstrap import optimal_block_length

    if np.ptp(x) == 0:
        return 1
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            b = float(optimal_block_length(x)["circular"].iloc[0])
    except (ValueError, np.linalg.LinAlgError):  # too few samples for its autocorrelation estimate
        b = math.nan
    if not math.isfinite(b):
        b = x.size ** (1 / 3)  # the rate-optimal order of the block length, n^(1/3)
    return int(min(max(1, math.ceil(b)), max(1, x.size // 3)))


def _segment_starts(segments: ArrayLike, n: int) -> NDArray[np.bool_]:
    """True at the first sample of each segment (a run of equal labels)."""
    seg = np.asarray(segments).reshape(-1)
    if seg.shape != (n,):
        raise ValueError(f"segments must have one label per sample ({n}), got shape {seg.shape}")
    start = np.ones(n, dtype=bool)
    start[1:] = seg[1:] != seg[:-1]
    return start


def segment_blocks(segments: ArrayLike, block: int) -> NDArray[np.int64]:
    """Block index of every sample: each segment cut into consecutive blocks of ``block`` samples.

    A segment's last, shorter remainder joins its last full block, and a segment shorter than
    ``block`` is one block, so no block crosses a segment boundary and no sample is dropped.

    Parameters
    ----------
    segments : array_like, shape (n,)
        A label per sample, in time order; a segment is a run of equal labels.
    block : int
        Block length (>= 1).

    Returns
    -------
    ndarray of int, shape (n,)
        0, 0, …, 1, 1, … — the number of blocks is ``out[-1] + 1``.

    Examples
    --------
    >>> segment_blocks([0, 0, 0, 0, 0, 1, 1], 2).tolist()
    [0, 0, 1, 1, 1, 2, 2]
    """
    if int(block) != block or block < 1:
        raise ValueError(f"block must be an integer >= 1, got {block!r}")
    seg = np.asarray(segments).reshape(-1)
    n = seg.size
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    starts = np.flatnonzero(_segment_starts(seg, n))
    ends = np.append(starts[1:], n)
    out = np.empty(n, dtype=np.int64)
    nxt = 0
    for a, b in zip(starts, ends):
        k = max(1, (b - a) // int(block))  # blocks in this segment
        out[a:b] = nxt + np.minimum(np.arange(b - a) // int(block), k - 1)
        nxt += k
    return out


def mse_interval(
    y: ArrayLike,
    yhat: ArrayLike,
    *,
    level: float = 0.95,
    reps: int = 1000,
    block: int | None = None,
    seed: int = 0,
    segments: ArrayLike | None = None,
) -> tuple[float, float]:
    """Percentile interval for the MSE by the moving-block bootstrap of the squared errors.

    Parameters
    ----------
    y, yhat : array_like, shape (n,)
        Scored targets and predictions (rad), in time order.
    level : float
        Coverage of the interval.
    reps : int
        Bootstrap replications.
    block : int, optional
        Block length; default the Politis–White optimal length of the squared errors.
    seed : int
        Seed of the resampling (``np.random.default_rng``).
    segments : array_like, shape (n,), optional
        A label per sample (e.g. one per test session and fold). Given, the bootstrap draws
        whole blocks of :func:`segment_blocks` with replacement (as many as there are) and the
        statistic is the pooled mean of the squared errors in the drawn blocks; no block spans
        two segments. Without it, the moving-block bootstrap over the whole series.

    Returns
    -------
    (lo, hi) : floats, rad²
    """
    from arch.bootstrap import MovingBlockBootstrap

    a, b = _pair(y, yhat)
    e2 = (b - a) ** 2
    if e2.size < 3:
        m = float(e2.mean())
        return m, m
    size = block or _block_length(e2)
    if segments is not None:
        _segment_starts(segments, e2.size)  # checks the shape
        ids = segment_blocks(segments, size)
        sums = np.bincount(ids, weights=e2)
        counts = np.bincount(ids).astype(np.float64)
        draw = np.random.default_rng(seed).integers(0, sums.size, size=(reps, sums.size))
        stat = sums[draw].sum(axis=1) / counts[draw].sum(axis=1)
        lo, hi = np.percentile(stat, [50 * (1 - level), 50 * (1 + level)])
        return float(lo), float(hi)
    bs = MovingBlockBootstrap(size, e2, seed=np.random.default_rng(seed))
    lo, hi = bs.conf_int(np.mean, reps=reps, method="percentile", size=level).ravel()
    return float(lo), float(hi)


@dataclass(frozen=True)
class DMResult:
    """Diebold–Mariano test with the HLN correction.

    ``mean_diff`` is the mean loss differential d̄ = mean(L(e1) − L(e2)): negative when the
    first forecast is the more accurate. ``statistic`` is the corrected statistic, compared
    with Student's t on n − 1 degrees of freedom; ``pvalue`` is two-sided.
    """

    statistic: float
    pvalue: float
    mean_diff: float
    n: int
    horizon: int


def diebold_mariano(
    e1: ArrayLike, e2: ArrayLike, *, horizon: int = 1, power: int = 2, segments: ArrayLike | None = None
) -> DMResult:
    """Test equal accuracy of two forecasts from their errors (Diebold & Mariano 1995).

    The loss differential d_t = |e1_t|^p − |e2_t|^p; its long-run variance is estimated from
    the autocovariances up to lag h − 1 (an h-step forecast's errors are MA(h − 1)); the
    statistic is multiplied by the Harvey–Leybourne–Newbold factor
    sqrt((n + 1 − 2h + h(h − 1)/n) / n) and referred to t(n − 1).

    Parameters
    ----------
    e1, e2 : array_like, shape (n,)
        Forecast errors of the two models on the same samples, in time order.
    horizon : int
        Forecast horizon h ≥ 1 (the lookahead m).
    power : int
        Loss exponent p (2: squared error, 1: absolute error).
    segments : array_like, shape (n,), optional
        A label per sample; the autocovariance at lag k then sums only the products
        d_t · d_{t−k} of samples in the same segment (the ends of two test blocks are not
        neighbours in time).
    """
    a, b = _pair(e1, e2)
    h = int(horizon)
    if h < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    d = np.abs(a) ** power - np.abs(b) ** power
    n = d.size
    if n < 2 * h + 1:
        raise ValueError(f"{n} samples are too few for a DM test at horizon {h}")
    dbar = float(d.mean())
    dc = d - dbar
    # gamma_k = (1/n) sum_t dc_t dc_{t-k}, over pairs inside one segment when segments are given
    same = None if segments is None else np.asarray(segments).reshape(-1)
    if same is not None:
        _segment_starts(same, n)
    gamma = [
        float(dc[k:] @ dc[: n - k]) / n
        if same is None or k == 0
        else float((dc[k:] * (same[k:] == same[: n - k])) @ dc[: n - k]) / n
        for k in range(h)
    ]
    lrv = gamma[0] + 2.0 * sum(gamma[1:])
    if lrv <= 0:  # a degenerate (e.g. identical) pair: no evidence either way
        if dbar == 0:
            return DMResult(0.0, 1.0, dbar, n, h)
        return DMResult(math.copysign(math.inf, dbar), 0.0, dbar, n, h)
    dm = dbar / math.sqrt(lrv / n)
    hln = math.sqrt((n + 1 - 2 * h + h * (h - 1) / n) / n)
    stat = dm * hln
    p = 2.0 * float(stats.t.sf(abs(stat), df=n - 1))
    return DMResult(float(stat), p, dbar, n, h)


@dataclass(frozen=True)
class MCSResult:
    """Model Confidence Set: ``included`` are the models not significantly worse than the best
    at ``size``; ``pvalues`` the MCS p-value of every model (in the input order)."""

    included: tuple[str, ...]
    excluded: tuple[str, ...]
    pvalues: dict[str, float]
    size: float
    blocks: int = 0  # independent blocks the bootstrap resampled (with ``segments``), else 0
    block_length: int = 0  # their length (samples)


def model_confidence_set(
    losses: ArrayLike,
    names: list[str],
    *,
    size: float = 0.05,
    reps: int = 1000,
    block: int | None = None,
    seed: int = 0,
    segments: ArrayLike | None = None,
) -> MCSResult:
    """The Model Confidence Set of Hansen, Lunde & Nason (2011), via ``arch.bootstrap.MCS``.

    Parameters
    ----------
    losses : array_like, shape (n, k)
        Per-sample losses (e.g. squared errors) of k models on the same n samples.
    names : list of k str
    size : float
        Test size: the set contains the best model with probability ≥ 1 − size.
    reps, block, seed :
        Bootstrap replications, block length (default the Politis–White length of the mean
        loss differential), and seed. The stationary bootstrap and the range statistic
        (``method="R"``) are used.
    segments : array_like, shape (n,), optional
        A label per sample. Given, the losses are first averaged over the blocks of
        :func:`segment_blocks` (none spans two segments) and the MCS bootstraps those block
        means independently; ``blocks`` of the result says how many there were — the test's
        effective sample size.
    """
    from arch.bootstrap import MCS

    L = np.asarray(losses, dtype=np.float64)
    if L.ndim != 2 or L.shape[1] != len(names):
        raise ValueError(f"losses must have shape (n, {len(names)}), got {L.shape}")
    if not np.all(np.isfinite(L)):
        raise ValueError("losses must be finite")
    # models with identical losses are one model to the test (arch's elimination step fails on
    # exact ties); they share its verdict
    _, first, group = np.unique(L.T, axis=0, return_index=True, return_inverse=True)
    group = np.asarray(group).reshape(-1)
    uniq = np.sort(first)  # column of each distinct model, in input order
    rank = {int(c): k for k, c in enumerate(uniq)}
    of = [rank[int(first[g])] for g in group]  # distinct-model index of each input model
    U = L[:, uniq]
    blk = block or _block_length(U.mean(axis=1) - U[:, 0])
    n_blocks = 0
    if segments is not None:
        _segment_starts(segments, L.shape[0])
        ids = segment_blocks(segments, blk)
        n_blocks = int(ids[-1]) + 1 if ids.size else 0
        U = np.stack([np.bincount(ids, weights=U[:, j]) for j in range(U.shape[1])], axis=1) / np.bincount(ids)[:, None]
    if uniq.size == 1:
        return MCSResult(tuple(names), (), dict.fromkeys(names, 1.0), size, n_blocks, blk)
    mcs = MCS(U, size=size, reps=reps, block_size=1 if segments is not None else blk, method="R",
              bootstrap="stationary", seed=np.random.default_rng(seed))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mcs.compute()
    pv_u = {int(i): float(p) for i, p in mcs.pvalues.iloc[:, 0].items()}
    inc_u = {int(i) for i in mcs.included}
    pvalues = {n: pv_u[of[k]] for k, n in enumerate(names)}
    included = tuple(n for k, n in enumerate(names) if of[k] in inc_u)
    excluded = tuple(n for k, n in enumerate(names) if of[k] not in inc_u)
    return MCSResult(included, excluded, pvalues, size, n_blocks, blk)


def explained_variance(x: ArrayLike) -> NDArray[np.float64]:
    """Share of the variance of each principal component of ``x`` (shape (N, d)), descending.

    The glove's synergies show here: the paper found about 98 % in 6 components of 11.
    """
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] < 2:
        raise ValueError(f"x must have shape (N >= 2, d), got {a.shape}")
    a = a - a.mean(axis=0)
    var = np.linalg.svd(a, compute_uv=False) ** 2
    total = var.sum()
    if total == 0:
        raise ValueError("x is constant: no variance to explain")
    return var / total


def knee(fractions: ArrayLike) -> int:
    """The knee of a descending explained-variance curve: the component (1-based) after which
    the next one holds the least in proportion (largest ratio fᵢ / fᵢ₊₁)."""
    f = np.asarray(fractions, dtype=np.float64)
    if f.ndim != 1 or f.size < 2:
        raise ValueError("need at least two components")
    tail = np.maximum(f[1:], np.finfo(float).tiny)
    return int(np.argmax(f[:-1] / tail)) + 1
