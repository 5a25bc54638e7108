"""Train / validation / test splits: the one place the project splits data.

Three ways, as a user's data allows:

* ``SplitMode.TIME`` (the paper's): each session is cut chronologically into 0.8 / 0.1 / 0.1,
  with a gap of at least r + m frames between consecutive parts (r the longest input window, m
  the largest lookahead), so that no input window or target of one part overlaps another's.
* ``SplitMode.SESSION``: whole sessions per part (another day, another operator), when the
  dataset has enough sessions (at least 3, stratified by object when every object has 3).
* ``SplitMode.CV``: rolling origin (expanding window), for recordings too short for a tenth to
  be a test: each session is cut in time into K + 1 blocks; fold k (k = 1 … K) tests on block k
  and fits on everything before it, the last part of that as validation, with the same gaps as
  the time split. The semantics are sktime's ``ExpandingWindowSplitter`` with an initial window
  of one block, a step of one block and the forecasting horizon the whole next block, plus the
  gaps. Each test part starts with the r − 1 frames of the gap before its block, as the input
  window of the block's first frames (never scored, never fitted on). A fold whose training or
  validation part would be shorter than the gap is left out of that session (said in
  ``Split.dropped``); the folds' scored blocks never overlap, so pooled over the folds they
  cover about K/(K + 1) of each session.

The parts are returned as sessions (slices of the originals), so every later step — windows,
scalers, filters' fitting — sees only its part and cannot leak.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from evaluation.dataset import Session

__all__ = [
    "Split",
    "SplitIndices",
    "SplitMode",
    "chronological_split",
    "rolling_origin_indices",
    "rolling_origin_splits",
    "split_sessions",
    "train_val_split",
]


class SplitMode(str, enum.Enum):
    """How to split a dataset."""

    TIME = "time"  # chronological parts inside each session (the paper)
    SESSION = "session"  # whole sessions per part
    CV = "cv"  # rolling origin: K folds, each testing on the block after its training data


@dataclass(frozen=True)
class SplitIndices:
    """Frame ranges ``[start, stop)`` of the three parts of one session."""

    train: tuple[int, int]
    val: tuple[int, int]
    test: tuple[int, int]

    def parts(self) -> dict[str, tuple[int, int]]:
        return {"train": self.train, "val": self.val, "test": self.test}


@dataclass(frozen=True)
class Split:
    """The three parts of a dataset, as sessions."""

    train: tuple[Session, ...]
    val: tuple[Session, ...]
    test: tuple[Session, ...]
    mode: SplitMode
    gap: int
    fold: int | None = None  # 1 … K for a rolling-origin fold, None otherwise
    dropped: tuple[str, ...] = ()  # sessions a rolling-origin fold had to leave out (too short)

    def summary(self) -> dict[str, int]:
        """Frames per part."""
        return {k: sum(len(s) for s in getattr(self, k)) for k in ("train", "val", "test")}


def chronological_split(
    n: int, fractions: Sequence[float] = (0.8, 0.1, 0.1), gap: int = 0
) -> SplitIndices:
    """Cut ``n`` frames into train, val, test in time order, ``gap`` frames between parts.

    The fractions apply to the ``n − 2·gap`` frames that remain once the two gaps are taken
    out; the frames lost to rounding go to train.

    Raises
    ------
    ValueError
        If fractions are not three positive numbers summing to 1, or if a part would be shorter
        than ``gap + 1`` frames (too short to hold one window and its target).
    """
    f = np.asarray(fractions, dtype=float)
    if f.shape != (3,) or np.any(f <= 0) or not math.isclose(float(f.sum()), 1.0, abs_tol=1e-9):
        raise ValueError(f"fractions must be three positive numbers summing to 1, got {fractions}")
    if gap < 0:
        raise ValueError(f"gap must be >= 0, got {gap}")
    usable = n - 2 * gap
    n_val = math.floor(f[1] * usable)
    n_test = math.floor(f[2] * usable)
    n_train = usable - n_val - n_test
    if min(n_train, n_val, n_test) < gap + 1:
        raise ValueError(
            f"{n} frames are too few to split {tuple(fractions)} with gaps of {gap} frames"
            f" (parts would be {n_train}/{n_val}/{n_test} frames; each needs > {gap})"
        )
    a = n_train
    b = a + gap + n_val
    c = b + gap + n_test
    return SplitIndices(train=(0, a), val=(a + gap, b), test=(b + gap, c))


def split_sessions(
    sessions: Sequence[Session],
    mode: SplitMode | str = SplitMode.TIME,
    *,
    window: int = 20,
    lookahead: int = 10,
    fractions: Sequence[float] = (0.8, 0.1, 0.1),
    seed: int = 0,
) -> Split:
    """Split sessions into train / val / test.

    Parameters
    ----------
    sessions : sequence of Session
    mode : SplitMode
        ``"time"``: chronological parts inside each session, with a gap of
        ``window + lookahead`` frames between parts. ``"session"``: whole sessions per part.
    window, lookahead : int
        The longest input window r and the largest lookahead m of the run (frames); they set
        the gap.
    fractions : three floats
        Share of train, val, test.
    seed : int
        Shuffles the sessions in ``"session"`` mode (``np.random.default_rng(seed)``).

    Returns
    -------
    Split
    """
    mode = SplitMode(mode)
    sessions = list(sessions)
    if not sessions:
        raise ValueError("split_sessions needs at least one session")
    gap = int(window) + int(lookahead)
    if mode is SplitMode.TIME:
        parts: dict[str, list[Session]] = {"train": [], "val": [], "test": []}
        for s in sessions:
            try:
                idx = chronological_split(len(s), fractions, gap)
            except ValueError as exc:
                raise ValueError(f"session {s.name!r}: {exc}") from None
            for part, (a, b) in idx.parts().items():
                parts[part].append(s.slice(a, b, label=part))
        return Split(tuple(parts["train"]), tuple(parts["val"]), tuple(parts["test"]), mode, gap)

    if len(sessions) < 3:
        raise ValueError(
            f"split by session needs at least 3 sessions, the dataset has {len(sessions)};"
            " use mode='time'"
        )
    rng = np.random.default_rng(seed)
    by_object: dict[str, list[Session]] = {}
    for s in sessions:
        by_object.setdefault(s.object, []).append(s)
    groups = (
        list(by_object.values())
        if all(len(g) >= 3 for g in by_object.values())
        else [sessions]
    )
    train, val, test = [], [], []
    for g in groups:
        order = [g[i] for i in rng.permutation(len(g))]
        n_test = max(1, round(fractions[2] * len(g)))
        n_val = max(1, round(fractions[1] * len(g)))
        test += order[:n_test]
        val += order[n_test : n_test + n_val]
        train += order[n_test + n_val :]
    return Split(tuple(train), tuple(val), tuple(test), mode, 0)


def train_val_split(
    sessions: Sequence[Session], *, window: int = 20, lookahead: int = 10, val_fraction: float = 0.1
) -> tuple[tuple[Session, ...], tuple[Session, ...]]:
    """Cut each session chronologically into train and validation (for a separate test set).

    The last ``val_fraction`` of the frames left after a gap of ``window + lookahead`` frames is
    validation; the rest before the gap is training.
    """
    if not 0 < val_fraction < 1:
        raise ValueError(f"val_fraction must be in (0, 1), got {val_fraction}")
    gap = int(window) + int(lookahead)
    train, val = [], []
    for s in sessions:
        usable = len(s) - gap
        n_val = math.floor(val_fraction * usable)
        n_train = usable - n_val
        if min(n_train, n_val) < gap + 1:
            raise ValueError(
                f"session {s.name!r}: {len(s)} frames are too few for a train/val split with a"
                f" gap of {gap} frames"
            )
        train.append(s.slice(0, n_train, label="train"))
        val.append(s.slice(n_train + gap, len(s), label="val"))
    return tuple(train), tuple(val)


def rolling_origin_indices(
    n: int, folds: int = 5, gap: int = 0, val_fraction: float = 1.0 / 9.0, context: int = 0
) -> list[SplitIndices | None]:
    """Frame ranges of the K rolling-origin folds of one session of ``n`` frames.

    The session is cut into K + 1 blocks of (nearly) equal length, block j being frames
    ``[round(j·n/(K+1)), round((j+1)·n/(K+1)))``. Fold k (k = 1 … K) tests on block k and fits
    on the frames before ``start_k − gap``: of those, the last ``max(ceil(val_fraction · u), gap
    + 1)`` frames are validation (u the frames before the gap) and the frames before another
    gap are training.

    Parameters
    ----------
    n : int
        Frames of the session.
    folds : int
        K, the number of folds (>= 2).
    gap : int
        Frames left out before validation and before test: r + m (the longest window and the
        largest lookahead), so that no training or validation input window or target reaches a
        test sample's.
    val_fraction : float
        Share of the frames before a test block (less the gap) held out for validation; the
        default 1/9 matches the time split's 0.8 / 0.1.
    context : int
        Frames of the gap just before the test block that the test part starts with (at most
        ``gap``): the input window of the block's first frames. The scoring rule never scores
        them (with ``context = W − 1`` it scores from the block's first frame), and no model
        is fitted on them, so nothing leaks; without them a short block would lose W − 1 of
        its frames to the window.

    Returns
    -------
    list of SplitIndices or None
        One entry per fold, in order; None where the fold's training part would hold fewer than
        ``gap + 1`` frames (the early folds of a short session) or its test block fewer than
        ``gap + 1``.
    """
    if int(folds) != folds or folds < 2:
        raise ValueError(f"folds must be an integer >= 2, got {folds!r}")
    if gap < 0:
        raise ValueError(f"gap must be >= 0, got {gap}")
    if not 0 < val_fraction < 1:
        raise ValueError(f"val_fraction must be in (0, 1), got {val_fraction}")
    if not 0 <= context <= gap:
        raise ValueError(f"context must be in [0, gap = {gap}], got {context}")
    k1 = int(folds) + 1
    edges = [round(j * n / k1) for j in range(k1 + 1)]
    out: list[SplitIndices | None] = []
    for k in range(1, k1):
        start, stop = edges[k], edges[k + 1]
        before = start - gap  # frames usable for fitting
        n_val = max(math.ceil(val_fraction * before), gap + 1)
        n_train = before - n_val - gap
        if n_train < gap + 1 or stop - start < gap + 1:
            out.append(None)
            continue
        out.append(SplitIndices(train=(0, n_train), val=(n_train + gap, before), test=(start - context, stop)))
    return out


def rolling_origin_splits(
    sessions: Sequence[Session],
    folds: int = 5,
    *,
    window: int = 20,
    lookahead: int = 10,
    val_fraction: float = 1.0 / 9.0,
) -> list[Split]:
    """The rolling-origin folds of a dataset: one ``Split`` per fold, each session cut alike.

    Fold k takes from every session its training, validation and test ranges of
    :func:`rolling_origin_indices` (gap ``window + lookahead``, the test part starting with the
    ``window − 1`` frames before its block as input context); a session too short for fold k
    is left out of it (named in ``Split.dropped``), and a fold no session can hold is not
    returned.

    Raises
    ------
    ValueError
        If no fold can be formed (every session too short for even the last fold).
    """
    sessions = list(sessions)
    if not sessions:
        raise ValueError("rolling_origin_splits needs at least one session")
    gap = int(window) + int(lookahead)
    per = [rolling_origin_indices(len(s), folds, gap, val_fraction, context=max(0, int(window) - 1)) for s in sessions]
    out = []
    for k in range(int(folds)):
        parts: dict[str, list[Session]] = {"train": [], "val": [], "test": []}
        dropped = []
        for s, idx in zip(sessions, per):
            if idx[k] is None:
                dropped.append(s.name)
                continue
            for part, (a, b) in idx[k].parts().items():
                parts[part].append(s.slice(a, b, label=f"fold{k + 1}-{part}"))
        if parts["test"]:
            out.append(
                Split(tuple(parts["train"]), tuple(parts["val"]), tuple(parts["test"]), SplitMode.CV, gap,
                      fold=k + 1, dropped=tuple(dropped))
            )  # fmt: skip
    if not out:
        shortest = min(len(s) for s in sessions)
        raise ValueError(
            f"no rolling-origin fold fits: the sessions ({shortest}+ frames) are too short for {folds}"
            f" folds with gaps of {gap} frames; use fewer folds (--folds) or a shorter window"
        )
    return out
