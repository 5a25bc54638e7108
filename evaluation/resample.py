"""Putting sessions on another frame clock, and checking that a run has one frame clock.

docs/architecture.md, "Scoring rule": all sessions of a run share one frame rate, because a lookahead m is
counted in frames and turned into milliseconds, the delay analysis' m and the filters' dt with
that one rate. Recordings do not always agree (a 30 fps camera here, 60 fps there), so
``resample_session`` / ``resample_dataset`` (the ``teleop-intent resample`` command) put a
session on a new uniform clock, and ``check_frame_rates`` refuses a run whose sessions do not
share one rate.

The new clock and its values
----------------------------
For a session with time stamps t[0] … t[N−1] and median frame period Δ = median(t[i+1] − t[i]),
the new clock at ``fps`` is t'_k = t[0] + k / fps for k = 0, 1, … while t'_k ≤ t[N−1]:
nothing is extrapolated past the last sample. Each t'_k falls in one interval
t[i] ≤ t'_k ≤ t[i+1] of the original clock; with the weight w = (t'_k − t[i]) / (t[i+1] − t[i]):

* **on a sample** — t'_k within ``SNAP_FRACTION`` · Δ of t[i] (or t[i+1]): that sample's value
  exactly, whatever its neighbour holds (so rounding in k / fps neither reaches for the next
  sample nor drops the last frame);
* **in a gap** — t[i+1] − t[i] > ``GAP_FACTOR`` · Δ (1.5 Δ: the two original samples are more
  than one frame apart, i.e. at least one frame is missing between them, while timing jitter of
  up to half a frame is not a gap): NaN for ψ, ψ_vis and float extra arrays;
* **otherwise** — linear interpolation (1 − w) · x[i] + w · x[i+1], which is NaN where either
  bracketing sample is NaN. So a NaN in the source reaches only the new samples strictly
  between it and its two neighbours.

ψ and ψ_vis are treated alike. The glove and Allegro joints ``q_dhg`` / ``q_arh`` may not hold
NaN (the dataset format), so in a gap they **hold the last reading before the gap** (zero-order
hold) instead of being interpolated. The reason is causality: the ``kin`` and ``fk`` streams are
computed from ``q_arh`` at every frame, and a scored target ψ[n+m] just after a gap would
otherwise be predicted from joint values at frame n that were interpolated towards the reading
*after* the gap, up to the gap's length in the future. Holding the last reading is what a
controller reading the latest joint state would have had. Outside gaps the joints are
interpolated linearly like ψ.

Caveats, said here rather than hidden: no low-pass filter is applied before downsampling (ψ
moves slowly against the frame rate; noise is not averaged away), and an interpolated sample
between t[i] and t[i+1] already holds part of x[i+1]. When upsampling, an observation at t'
therefore carries information up to one *original* frame ahead, so lookaheads shorter than
one original frame period partly see their target; the command line says so when it upsamples.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from evaluation.dataset import MAX_ARRAY_ELEMENTS, Dataset, DatasetWarning, Session

__all__ = [
    "GAP_FACTOR",
    "RESAMPLE_HINT",
    "SNAP_FRACTION",
    "FrameRateError",
    "check_frame_rates",
    "gap_frames",
    "resample_dataset",
    "resample_session",
]

#: Two consecutive original samples further apart than this many median frame periods bound a
#: gap: new samples strictly between them are NaN (ψ, ψ_vis, float extras). 1.5 = "more than one
#: frame apart": one missing frame (2 periods) is a gap, jitter of up to half a period is not.
GAP_FACTOR = 1.5
#: A new instant within this fraction of the median original period of an original sample takes
#: that sample's value exactly (absorbs the rounding of t[0] + k / fps).
SNAP_FRACTION = 1e-6
#: The command that puts sessions on one clock, as error messages name it.
RESAMPLE_HINT = "teleop-intent resample DATASET|SESSION --fps F --out OUT"


class FrameRateError(ValueError):
    """The sessions of a run do not share one frame rate (``check_frame_rates``)."""


@dataclass(frozen=True)
class _Grid:
    """Where each new instant falls on the original clock (see the module docstring).

    Attributes
    ----------
    i : ndarray of int, shape (K,)
        Left original sample of each new instant's interval (0 … N−2).
    w : ndarray, shape (K,)
        Weight of the right sample, in [0, 1]; exactly 0 or 1 on a sample.
    gap : ndarray of bool, shape (K,)
        The new instant lies strictly inside a gap.
    """

    i: NDArray[np.intp]
    w: NDArray[np.float64]
    gap: NDArray[np.bool_]


def _check_fps(fps: float) -> float:
    if isinstance(fps, bool) or not isinstance(fps, (int, float, np.integer, np.floating)):
        raise ValueError(f"fps must be a positive number, got {fps!r}")
    f = float(fps)
    if not (math.isfinite(f) and f > 0):
        raise ValueError(f"fps must be a positive finite number, got {fps!r}")
    return f


def _new_clock(t: NDArray[np.float64], fps: float, period: float) -> NDArray[np.float64]:
    """t[0] + k / fps for k = 0 … while ≤ t[−1] (within the snap tolerance), shape (K,)."""
    end = t[-1] + SNAP_FRACTION * period
    count = int(math.floor((end - t[0]) * fps)) + 1
    while count > 1 and t[0] + (count - 1) / fps > end:  # floor's rounding, either way
        count -= 1
    while t[0] + count / fps <= end:
        count += 1
    return t[0] + np.arange(count) / fps


def _grid(t: NDArray[np.float64], t_new: NDArray[np.float64], period: float) -> _Grid:
    i = np.clip(np.searchsorted(t, t_new, side="right") - 1, 0, t.size - 2)  # t[i] <= t' (mostly) < t[i+1]
    span = t[i + 1] - t[i]  # (K,) length of each new instant's interval, s
    w = np.clip((t_new - t[i]) / span, 0.0, 1.0)
    snap = SNAP_FRACTION * period
    w = np.where(t_new - t[i] <= snap, 0.0, w)  # on the left sample
    w = np.where(t[i + 1] - t_new <= snap, 1.0, w)  # on the right sample
    on_sample = (w == 0.0) | (w == 1.0)
    gap = (span > GAP_FACTOR * period) & ~on_sample
    return _Grid(i=i, w=w, gap=gap)


def _interpolate(x: NDArray[np.float64], g: _Grid, *, hold_in_gaps: bool) -> NDArray[np.float64]:
    """Values of ``x`` (shape (N, ...)) at the new instants, shape (K, ...)."""
    flat = x.reshape(x.shape[0], -1)  # (N, C)
    left, right = flat[g.i], flat[g.i + 1]  # (K, C) each
    w = g.w[:, None]  # (K, 1)
    # (1 - w) x[i] + w x[i+1]; NaN if either side is NaN (NaN * 0 is NaN)
    out = (1.0 - w) * left + w * right
    out = np.where(w == 0.0, left, out)  # on a sample: its value, whatever the neighbour holds
    out = np.where(w == 1.0, right, out)
    gap = g.gap[:, None]
    out = np.where(gap, left if hold_in_gaps else np.nan, out)
    return out.reshape((g.i.size, *x.shape[1:]))


def gap_frames(session: Session, fps: float) -> int:
    """How many frames of the clock at ``fps`` fall inside gaps of ``session``'s clock.

    Those frames are NaN in ψ and ψ_vis after ``resample_session`` (see the module docstring).
    """
    fps = _check_fps(fps)
    if len(session) < 2:
        return 0
    period = float(np.median(np.diff(session.t)))
    t_new = _new_clock(session.t, fps, period)
    return int(np.count_nonzero(_grid(session.t, t_new, period).gap))


def resample_session(session: Session, fps: float) -> Session:
    """The session on the uniform clock t'_k = t[0] + k / fps, k = 0 … while t'_k ≤ t[−1].

    Parameters
    ----------
    session : Session
        Any session (a single-frame one is returned as it is, on its one instant).
    fps : float
        The new frame rate, Hz (> 0).

    Returns
    -------
    Session
        Same name and object; ``meta`` as before plus ``resampled_from_fps`` (the session's
        median-period rate before) and ``resampled_gap_frames`` (new frames inside gaps).
        ψ, ψ_vis and float per-frame extras are linearly interpolated, NaN inside gaps and next
        to a NaN; ``q_dhg`` / ``q_arh`` are interpolated, holding the last reading inside gaps
        (module docstring). Per-frame extras that are not float (e.g. integer frame ids) cannot
        be interpolated and are dropped with a ``DatasetWarning``; other extras are kept.

    Raises
    ------
    ValueError
        ``fps`` not a positive number, or a new clock too long to hold
        (``MAX_ARRAY_ELEMENTS``).
    """
    fps = _check_fps(fps)
    n = len(session)
    meta = {**session.meta, "resampled_from_fps": session.fps, "resampled_gap_frames": 0}
    if n < 2:  # one instant: the new clock is t[0] alone, nothing to interpolate
        return Session(
            t=session.t, psi=session.psi, q_dhg=session.q_dhg, q_arh=session.q_arh, psi_vis=session.psi_vis,
            object=session.object, name=session.name, extra=session.extra, meta=meta,
        )  # fmt: skip
    t = session.t
    period = float(np.median(np.diff(t)))  # Δ, s
    expected = (t[-1] - t[0]) * fps + 1
    widest = max([1, *(a.shape[1] for a in (session.q_dhg, session.q_arh) if a is not None)])
    if expected * widest > MAX_ARRAY_ELEMENTS:
        raise ValueError(
            f"{session.name}: {fps:g} fps over {session.duration:.1f} s makes {expected:.3g} frames,"
            f" more than a session may hold ({MAX_ARRAY_ELEMENTS} values per array)"
        )
    t_new = _new_clock(t, fps, period)  # (K,)
    g = _grid(t, t_new, period)

    def cont(a: NDArray[np.float64] | None) -> NDArray[np.float64] | None:
        return None if a is None else _interpolate(a, g, hold_in_gaps=False)

    def joints(a: NDArray[np.float64] | None) -> NDArray[np.float64] | None:
        return None if a is None else _interpolate(a, g, hold_in_gaps=True)

    extra: dict[str, NDArray] = {}
    dropped = []
    for key, a in session.extra.items():
        if a.ndim == 0 or a.shape[0] != n:
            extra[key] = a  # not per frame: kept as it is
        elif a.dtype.kind == "f":
            extra[key] = _interpolate(a.astype(np.float64), g, hold_in_gaps=False)
        else:
            dropped.append(key)
    if dropped:
        warnings.warn(
            f"{session.name}: per-frame extra array(s) {sorted(dropped)} are not float and cannot be"
            " interpolated; dropped from the resampled session",
            DatasetWarning,
            stacklevel=2,
        )
    meta["resampled_gap_frames"] = int(np.count_nonzero(g.gap))
    return Session(
        t=t_new,
        psi=cont(session.psi),
        q_dhg=joints(session.q_dhg),
        q_arh=joints(session.q_arh),
        psi_vis=cont(session.psi_vis),
        object=session.object,
        name=session.name,
        extra=extra,
        meta=meta,
    )


def resample_dataset(dataset: Dataset, fps: float) -> Dataset:
    """Every session of ``dataset`` on its own clock at ``fps`` (``resample_session``).

    Returns
    -------
    Dataset
        Same name and sessions (in order), ``fps`` set to the new rate, ``meta`` plus
        ``resampled_from_fps`` (the declared rate before); not tied to a folder (``path`` None).
    """
    fps = _check_fps(fps)
    sessions = tuple(resample_session(s, fps) for s in dataset.sessions)
    meta = {**dataset.meta, "resampled_from_fps": dataset.fps}
    return Dataset(name=dataset.name, fps=fps, sessions=sessions, meta=meta)


def check_frame_rates(
    groups: Mapping[str, Sequence[Session]],
    declared: Mapping[str, float] | None = None,
    tol: float = 0.01,
) -> float:
    """The one frame rate that every session of a run shares, or a ``FrameRateError``.

    Each session's own rate is ``Session.fps`` (from its median frame period); single-frame
    sessions have none and are ignored. ``declared`` adds each dataset's declared rate
    (``Dataset.fps``), so a ``dataset.json`` that says 30 fps over 60 fps sessions is caught.
    All these rates agree when the highest is at most ``1 + tol`` times the lowest.

    Parameters
    ----------
    groups : mapping of str to sequence of Session
        The run's sessions by where they come from, with a label the user recognises, e.g.
        ``{"DATASET": ds.sessions, "--test TEST": test.sessions}``.
    declared : mapping of str to float, optional
        Declared rates (Hz) by the same labels, e.g. ``{"DATASET": ds.fps}``.
    tol : float
        Relative tolerance (0.01 = 1 %).

    Returns
    -------
    float
        The common rate, Hz: the first declared rate (in ``declared``'s order) when one is
        given, else the median of the sessions' rates.

    Raises
    ------
    FrameRateError
        Rates that differ by more than ``tol``; the message names the lowest and the highest
        rate, the (first few) sessions at each, and the ``resample`` command. Also when there is
        no rate at all (only single-frame sessions and nothing declared).
    """
    tol = float(tol)
    if not 0 <= tol < 1:
        raise ValueError(f"tol must be in [0, 1), got {tol!r}")
    rates: list[tuple[float, str, str, bool]] = []  # (rate Hz, group label, who, declared?)
    stated = [(float(r), label) for label, r in (declared or {}).items()]
    for r, label in stated:
        if not (math.isfinite(r) and r > 0):
            raise FrameRateError(f"{label}: declared frame rate {r!r} is not a positive number")
        rates.append((r, label, "dataset.json", True))
    for label, sessions in groups.items():
        for s in sessions:
            if len(s) >= 2:
                rates.append((s.fps, label, s.name, False))
    if not rates:
        raise FrameRateError("no frame rate to check: every session has a single frame and none is declared")
    lo = min(r for r, *_ in rates)
    hi = max(r for r, *_ in rates)
    if hi <= lo * (1.0 + tol):
        if stated:
            return stated[0][0]
        return float(np.median([r for r, *_ in rates]))
    raise FrameRateError(
        f"the sessions do not share one frame rate: {_fmt_rate(lo)} fps ({_who(rates, lo, tol)}) vs"
        f" {_fmt_rate(hi)} fps ({_who(rates, hi, tol)}); all sessions of a run, train and test, must"
        f" agree within {tol * 100:g} %: put them on one clock with `{RESAMPLE_HINT}`"
    )


def _fmt_rate(r: float) -> str:
    return f"{r:.5g}"


def _who(rates: list[tuple[float, str, str, bool]], near: float, tol: float, most: int = 3) -> str:
    """The sources whose rate is within ``tol`` of ``near``, by group: its dataset.json (when its
    declared rate is one of them), then the first ``most`` sessions."""
    by_group: dict[str, tuple[list[str], list[str]]] = {}  # label -> (declared, sessions)
    for r, label, who, is_declared in rates:
        if abs(r - near) <= tol * near:
            declared, sessions = by_group.setdefault(label, ([], []))
            (declared if is_declared else sessions).append(who)
    parts = []
    for label, (declared, names) in by_group.items():
        more = f" and {len(names) - most} more" if len(names) > most else ""
        parts.append(f"{label}: {', '.join(declared + names[:most])}{more}")
    return "; ".join(parts)
