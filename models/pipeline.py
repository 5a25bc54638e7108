"""The learned models' input pipeline: sliding windows and the min-max scaler.

Written once here and used by every network of ``models/`` (docs/architecture.md, "one concept, one
home"). The scaler is fitted by each model on the training data it is given — never on
validation or test data — so a model cannot see the range of what it will be scored on.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import ArrayLike, NDArray

__all__ = ["MinMaxScaler", "sliding_targets", "sliding_windows"]


def sliding_windows(
    x: ArrayLike, r: int, m: int = 0, stride: int = 1
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Input windows and their targets m steps ahead, as strided views (no Python loop).

    For each window start s = 0, stride, 2·stride, … with s + r − 1 + m ≤ N − 1, the input is
    ``x[s : s + r]`` (ending at frame n = s + r − 1) and the target is ``x[n + m]``.

    Parameters
    ----------
    x : array_like, shape (N,) or (N, C)
        The series (C channels).
    r : int
        Window length (≥ 1).
    m : int
        Lookahead (≥ 0); with m = 0 the target is the window's last value.
    stride : int
        Step between window starts (≥ 1).

    Returns
    -------
    windows : ndarray, shape (W, r) or (W, r, C)
        Read-only views into ``x``; copy before writing.
    targets : ndarray, shape (W,) or (W, C)
        ``x[s + r - 1 + m]`` for each window.
    """
    if int(r) != r or r < 1:
        raise ValueError(f"window length r must be an integer >= 1, got {r}")
    if int(m) != m or m < 0:
        raise ValueError(f"lookahead m must be an integer >= 0, got {m}")
    if int(stride) != stride or stride < 1:
        raise ValueError(f"stride must be an integer >= 1, got {stride}")
    a = np.asarray(x, dtype=np.float64)
    if a.ndim not in (1, 2):
        raise ValueError(f"x must have shape (N,) or (N, C), got {a.shape}")
    n_win = a.shape[0] - (r - 1) - m  # windows whose target exists, before the stride
    if n_win <= 0:
        empty_w = np.empty((0, r, *a.shape[1:]))
        return empty_w, np.empty((0, *a.shape[1:]))
    v = sliding_window_view(a[: a.shape[0] - m], r, axis=0)  # (N-m-r+1, r) or (.., C, r)
    if a.ndim == 2:
        v = np.moveaxis(v, -1, 1)  # (W, C, r) -> (W, r, C)
    windows = v[::stride]
    targets = a[r - 1 + m :: stride][: windows.shape[0]]
    return windows, targets


def sliding_targets(x: ArrayLike, r: int, horizons: int, stride: int = 1) -> NDArray[np.float64]:
    """The targets x[n + 1], …, x[n + M] of the windows of ``sliding_windows(x, r, M, stride)``.

    Parameters
    ----------
    x : array_like, shape (N,)
        The series.
    r : int
        Window length (≥ 1); window s ends at frame n = s + r − 1.
    horizons : int
        M ≥ 1, the furthest lookahead: only windows whose M targets all exist are kept, the
        windows ``sliding_windows(x, r, M, stride)`` returns.
    stride : int
        Step between window starts (≥ 1).

    Returns
    -------
    ndarray, shape (W, M)
        Row i (the window starting at s = i·stride), column k − 1: ``x[s + r - 1 + k]`` (a
        read-only view into ``x``); column m − 1 equals the targets of
        ``sliding_windows(x, r, m, stride)`` on the same windows.
    """
    if int(horizons) != horizons or horizons < 1:
        raise ValueError(f"horizons M must be an integer >= 1, got {horizons}")
    windows, _ = sliding_windows(x, r, int(horizons), stride)  # checks r, stride and x
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 1:
        raise ValueError(f"sliding_targets takes one series, shape (N,), got {a.shape}")
    if windows.shape[0] == 0:
        return np.empty((0, int(horizons)))
    v = sliding_window_view(a[int(r) :], int(horizons))  # (N - r - M + 1, M): x[s + r + k - 1]
    return v[::stride][: windows.shape[0]]


@dataclass
class MinMaxScaler:
    """Affine map of each feature's training range [min, max] onto [0, 1].

    ``fit`` ignores NaN. A feature whose training range is zero (a constant series) cannot be
    scaled: ``fit`` raises ``ValueError`` naming it, unless ``allow_constant`` is set, in which
    case that feature is only shifted (scale 1).

    Attributes
    ----------
    min_, scale_ : ndarray, shape (C,) or ()
        x_scaled = (x − min_) / scale_.
    """

    allow_constant: bool = False
    min_: NDArray[np.float64] | None = field(default=None, init=False)
    scale_: NDArray[np.float64] | None = field(default=None, init=False)

    def fit(self, x: ArrayLike) -> MinMaxScaler:
        """Learn the range of ``x`` (shape (N,) or (N, C)) over its first axis."""
        a = np.asarray(x, dtype=np.float64)
        if a.size == 0 or not np.any(np.isfinite(a)):
            raise ValueError("MinMaxScaler.fit needs at least one finite value")
        if np.any(np.isinf(a)):
            raise ValueError("MinMaxScaler.fit: x contains inf")
        lo = np.nanmin(a, axis=0)
        hi = np.nanmax(a, axis=0)
        span = hi - lo
        flat = np.atleast_1d(span == 0)
        if np.any(flat):
            if not self.allow_constant:
                cols = np.flatnonzero(flat).tolist()
                raise ValueError(
                    f"MinMaxScaler.fit: feature(s) {cols} are constant over the training data"
                    " (zero range), so min-max scaling is undefined; train on data that varies"
                )
            span = np.where(span == 0, 1.0, span)
        self.min_, self.scale_ = lo, span
        return self

    def _check(self) -> None:
        if self.min_ is None or self.scale_ is None:
            raise RuntimeError("MinMaxScaler is not fitted yet: call fit(x) first")

    def transform(self, x: ArrayLike) -> NDArray[np.float64]:
        """(x − min_) / scale_, same shape as ``x``."""
        self._check()
        return (np.asarray(x, dtype=np.float64) - self.min_) / self.scale_

    def inverse_transform(self, y: ArrayLike) -> NDArray[np.float64]:
        """y · scale_ + min_, same shape as ``y``."""
        self._check()
        return np.asarray(y, dtype=np.float64) * self.scale_ + self.min_

    def fit_transform(self, x: ArrayLike) -> NDArray[np.float64]:
        return self.fit(x).transform(x)

    def to_dict(self) -> dict[str, list[float] | bool]:
        """JSON-able state (for checkpoints)."""
        self._check()
        return {
            "allow_constant": self.allow_constant,
            "min": np.atleast_1d(self.min_).tolist(),
            "scale": np.atleast_1d(self.scale_).tolist(),
            "scalar": bool(np.ndim(self.min_) == 0),
        }

    @classmethod
    def from_dict(cls, d: dict) -> MinMaxScaler:
        s = cls(allow_constant=bool(d["allow_constant"]))
        lo, sc = np.asarray(d["min"], dtype=float), np.asarray(d["scale"], dtype=float)
        if d.get("scalar"):
            lo, sc = lo.reshape(()), sc.reshape(())
        s.min_, s.scale_ = lo, sc
        return s
