"""Splits: chronological parts with gaps, whole sessions per part; no sample in two parts."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from evaluation import Session, SplitMode, chronological_split, split_sessions
from evaluation.splits import train_val_split
from models import sliding_windows


def session(n: int, name: str = "s", obj: str = "cuboid") -> Session:
    return Session(t=np.arange(n) / 30.0, psi=np.arange(n, dtype=float), object=obj, name=name)


@settings(max_examples=200, deadline=None)
@given(n=st.integers(30, 3000), r=st.integers(1, 25), m=st.integers(0, 12))
def test_no_window_or_target_is_shared_between_parts(n: int, r: int, m: int) -> None:
    gap = r + m
    try:
        idx = chronological_split(n, (0.8, 0.1, 0.1), gap)
    except ValueError:
        assert np.floor(0.1 * (n - 2 * gap)) < gap + 1  # refused only when a part is too short
        return
    used = {}
    frames = np.arange(n, dtype=float)
    for part, (a, b) in idx.parts().items():
        w, y = sliding_windows(frames[a:b], r, m)
        used[part] = set(np.unique(np.r_[w.ravel(), y]).astype(int))
        assert all(a <= i < b for i in used[part])
    assert not used["train"] & used["val"]
    assert not used["val"] & used["test"]
    assert not used["train"] & used["test"]
    # and the parts are at least r + m frames apart
    assert idx.val[0] - idx.train[1] >= gap and idx.test[0] - idx.val[1] >= gap
    # chronological, in the paper's proportions of the usable frames
    assert idx.train[0] == 0 and idx.train[1] <= idx.val[0] < idx.val[1] <= idx.test[0]
    usable = n - 2 * gap
    assert abs((idx.test[1] - idx.test[0]) - 0.1 * usable) <= 1


def test_split_sessions_time_mode_slices_each_session() -> None:
    ss = [session(1000, f"s{i}") for i in range(3)]
    sp = split_sessions(ss, SplitMode.TIME, window=20, lookahead=10)
    assert sp.gap == 30
    assert len(sp.train) == len(sp.val) == len(sp.test) == 3
    for tr, va, te in zip(sp.train, sp.val, sp.test):
        assert tr.psi[-1] + sp.gap < va.psi[0] and va.psi[-1] + sp.gap < te.psi[0]
    assert sp.train[0].name == "s0[train]"
    assert sum(sp.summary().values()) == 3 * (1000 - 60)


def test_split_sessions_refuses_sessions_too_short() -> None:
    with pytest.raises(ValueError, match="too few"):
        split_sessions([session(50, "short")], window=20, lookahead=10)


def test_split_by_session_stratifies_by_object_and_never_shares_a_session() -> None:
    ss = [session(100, f"{o}{i}", o) for o in ("cuboid", "sphere") for i in range(5)]
    sp = split_sessions(ss, SplitMode.SESSION, seed=3)
    names = [[s.name for s in part] for part in (sp.train, sp.val, sp.test)]
    flat = [n for part in names for n in part]
    assert sorted(flat) == sorted(s.name for s in ss) and len(set(flat)) == len(flat)
    for part in (sp.val, sp.test):
        assert {s.object for s in part} == {"cuboid", "sphere"}
    again = split_sessions(ss, "session", seed=3)
    assert [s.name for s in again.test] == names[2]
    with pytest.raises(ValueError, match="at least 3"):
        split_sessions(ss[:2], SplitMode.SESSION)


@pytest.mark.parametrize("fractions", [(0.5, 0.5), (0.8, 0.3, -0.1), (0.8, 0.1, 0.2)])
def test_bad_fractions(fractions) -> None:
    with pytest.raises(ValueError, match="fractions"):
        chronological_split(1000, fractions)


@pytest.mark.parametrize(("n", "window", "lookahead"), [(600, 25, 5), (1000, 20, 10), (333, 10, 1)])
def test_train_val_split_leaves_window_plus_lookahead_frames_out(n: int, window: int, lookahead: int) -> None:
    gap = window + lookahead
    (tr,), (va,) = train_val_split([session(n)], window=window, lookahead=lookahead)
    # psi = frame number: the last 10 % of the n - gap frames after the gap are validation
    n_val = (n - gap) // 10
    np.testing.assert_array_equal(tr.psi, np.arange(0, n - gap - n_val))
    np.testing.assert_array_equal(va.psi, np.arange(n - n_val, n))
    assert va.psi[0] - tr.psi[-1] - 1 == gap


def test_split_by_session_keeps_sessions_whole_with_no_gap() -> None:
    ss = [session(100 + i, f"s{i}") for i in range(6)]
    sp = split_sessions(ss, SplitMode.SESSION, window=25, lookahead=5, seed=1)
    assert sp.gap == 0
    parts = [s for part in (sp.train, sp.val, sp.test) for s in part]
    assert sorted(s.name for s in parts) == sorted(s.name for s in ss)
    for s in parts:
        np.testing.assert_array_equal(s.psi, np.arange(len(s)))
