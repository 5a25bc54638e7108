"""Train / validation / test splits: the one place the project splits data.

Two ways, as a user's data allows:

* ``SplitMode.TIME`` (the paper's): each session is cut chronologically into 0.8 / 0.1 / 0.1,
  with a gap of at least r + m frames between consecutive parts (r the longest input window, m
  the largest lookahead), so that no input window or target of one part overlaps another's.
* ``SplitMode.SESSION``: whole sessions per part (another day, another operator), when the
  dataset has enough sessions (at least 3, stratified by object when every object has 3).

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
    "split_sessions",
    "train_val_split",
]


class SplitMode(str, enum.Enum):
    """How to split a dataset."""

    TIME = "time"  # chronological parts inside each session (the paper)
    SESSION = "session"  # whole sessions per part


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
