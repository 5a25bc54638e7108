"""The scoring rule (docs/architecture.md, "Scoring rule"): which samples every model is scored on.

For lookahead m, in each test session, the prediction made at frame n (of ψ[n + m]) is scored
for n = W − 1 … N − 1 − m where ψ[n + m] is finite and each stream used in the run has had a
finite observation at or before n. W is the longest input window of any model in the run. The
set depends on the session, the streams and (W, m) only — never on a model — so every model is
scored on the same samples.

Under a time-varying delay (issue 17, ``evaluation.delay``) the target of frame n is ψ(t_n + h_n)
for a horizon h_n in s, between frames by linear interpolation (``delayed_targets``), and
``scored_mask_delay`` applies the same rule to it; with a constant h = m/fps on a uniform clock
both equal ``aligned_targets`` and ``scored_mask`` exactly.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from estimators.interface import aligned_targets  # the one alignment, shared with the models

__all__ = ["aligned_targets", "delayed_targets", "scored_mask", "scored_mask_delay"]

#: A target time within this share of a frame interval of a frame is that frame: t_n + m·dt
#: computed in floating point misses t_{n+m} by rounding, and the target must then be ψ[n + m]
#: exactly (and not NaN because a neighbour of that frame is NaN).
SNAP = 1e-9


def scored_mask(psi: ArrayLike, z: ArrayLike, window: int, lookahead: int) -> NDArray[np.bool_]:
    """Frames n whose prediction is scored, shape (N,) bool.

    Parameters
    ----------
    psi : array_like, shape (N,)
        Reference ψ of the session (rad; NaN = no reference).
    z : array_like, shape (N,) or (N, k)
        Every observation stream used in the run (NaN = missing).
    window : int
        W ≥ 1, the longest input window of the run.
    lookahead : int
        m ≥ 0.
    """
    psi = np.asarray(psi, dtype=np.float64)
    obs = np.asarray(z, dtype=np.float64)
    if obs.ndim == 1:
        obs = obs[:, None]  # (N,) -> (N, 1)
    n = psi.shape[0]
    if obs.shape[0] != n:
        raise ValueError(f"streams have {obs.shape[0]} frames, psi {n}")
    if window < 1 or lookahead < 0:
        raise ValueError(f"need window >= 1 and lookahead >= 0, got {window}, {lookahead}")
    mask = np.zeros(n, dtype=bool)
    last = n - 1 - lookahead
    if last < window - 1:
        return mask
    mask[window - 1 : last + 1] = True
    # psi[n + m] finite
    target_ok = np.zeros(n, dtype=bool)
    target_ok[: n - lookahead] = np.isfinite(psi[lookahead:])
    # every stream has had a finite observation at or before n
    seen = np.all(np.maximum.accumulate(np.isfinite(obs), axis=0), axis=1)  # (N,)
    return mask & target_ok & seen


def delayed_targets(t: ArrayLike, psi: ArrayLike, horizon_s: ArrayLike) -> NDArray[np.float64]:
    """ψ(t_n + h_n) at index n, shape (N,): the target of a forecast made at frame n for h_n s ahead.

    Between the two frames j, j + 1 around τ = t_n + h_n, ψ is interpolated linearly,
    ψ_j + (τ − t_j)/(t_{j+1} − t_j)·(ψ_{j+1} − ψ_j) — never across a NaN: the target is NaN
    where either of the two frames' ψ is. A τ within ``SNAP`` of a frame interval of frame j is
    frame j (its ψ, whatever its neighbours), so a horizon of m frames on a uniform clock gives
    ψ[n + m] exactly, as ``aligned_targets``. NaN also where τ lies beyond the last frame or h_n
    is NaN. ψ is interpolated as stored (unwrapped).

    Parameters
    ----------
    t : array_like, shape (N,)
        Frame times, s, strictly increasing.
    psi : array_like, shape (N,)
        Reference ψ (rad; NaN = no reference).
    horizon_s : float or array_like, shape (N,)
        h_n ≥ 0 in s (e.g. ``evaluation.delay.delays_for_session``); NaN = no target.
    """
    t, psi, h = _delay_arrays(t, psi, horizon_s)
    n = t.shape[0]
    out = np.full(n, np.nan)
    ok = np.isfinite(h)
    if n == 1:  # no interval to interpolate in: only the frame itself
        out[ok & (h == 0)] = psi[0]
        return out
    tau = t + np.where(ok, h, 0.0)  # (N,) target times
    j = np.clip(np.searchsorted(t, tau, side="right") - 1, 0, n - 2)  # the interval [t_j, t_{j+1}]
    frac = (tau - t[j]) / (t[j + 1] - t[j])  # (N,) ≥ 0; > 1 only beyond the last frame
    left = ok & (frac <= SNAP)
    right = ok & ~left & (np.abs(frac - 1.0) <= SNAP)
    inside = ok & ~left & ~right & (frac < 1.0)
    out[left] = psi[j[left]]
    out[right] = psi[j[right] + 1]
    a, b = psi[j[inside]], psi[j[inside] + 1]
    out[inside] = a + frac[inside] * (b - a)  # NaN where either frame's ψ is NaN
    return out


def scored_mask_delay(
    psi: ArrayLike, z: ArrayLike, window: int, t: ArrayLike, horizon_s: ArrayLike
) -> NDArray[np.bool_]:
    """Frames n whose prediction is scored under horizons h_n, shape (N,) bool.

    The rule of ``scored_mask`` with the delayed target: n ≥ W − 1, ``delayed_targets(t, psi,
    horizon_s)[n]`` finite (so t_n + h_n within the session), and every stream seen at or before
    n.

    Parameters
    ----------
    psi : array_like, shape (N,)
        Reference ψ (rad; NaN = no reference).
    z : array_like, shape (N,) or (N, k)
        Every observation stream used in the run (NaN = missing).
    window : int
        W ≥ 1, the longest input window of the run.
    t : array_like, shape (N,)
        Frame times, s, strictly increasing.
    horizon_s : float or array_like, shape (N,)
        h_n ≥ 0 in s; NaN = not scored.
    """
    obs = np.asarray(z, dtype=np.float64)
    if obs.ndim == 1:
        obs = obs[:, None]  # (N,) -> (N, 1)
    target = delayed_targets(t, psi, horizon_s)
    n = target.shape[0]
    if obs.shape[0] != n:
        raise ValueError(f"streams have {obs.shape[0]} frames, psi {n}")
    if window < 1:
        raise ValueError(f"need window >= 1, got {window}")
    mask = np.zeros(n, dtype=bool)
    mask[window - 1 :] = True
    # every stream has had a finite observation at or before n
    seen = np.all(np.maximum.accumulate(np.isfinite(obs), axis=0), axis=1)  # (N,)
    return mask & np.isfinite(target) & seen


def _delay_arrays(
    t: ArrayLike, psi: ArrayLike, horizon_s: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    t = np.asarray(t, dtype=np.float64)
    psi = np.asarray(psi, dtype=np.float64)
    if t.ndim != 1 or t.shape[0] == 0:
        raise ValueError(f"t must have shape (N,) with N >= 1, got {t.shape}")
    if psi.shape != t.shape:
        raise ValueError(f"psi has shape {psi.shape}, t {t.shape}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError("t must be finite and strictly increasing (frame times, s)")
    h = np.asarray(horizon_s, dtype=np.float64)
    if h.ndim == 0:
        h = np.full(t.shape, float(h))
    if h.shape != t.shape:
        raise ValueError(f"horizon_s has shape {h.shape}, t {t.shape}")
    if np.any(np.isinf(h)) or np.any(h < 0):
        raise ValueError("horizon_s must be >= 0 s and finite (NaN = no target)")
    return t, psi, h
