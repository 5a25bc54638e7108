"""Sliding windows equal a naive loop; the min-max scaler."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from models import MinMaxScaler, sliding_windows


def naive_windows(x, r, m, stride):
    xs, ys = [], []
    s = 0
    while s + r - 1 + m <= len(x) - 1:
        xs.append(x[s : s + r])
        ys.append(x[s + r - 1 + m])
        s += stride
    return xs, ys


@settings(max_examples=150, deadline=None)
@given(
    n=st.integers(0, 60),
    r=st.integers(1, 12),
    m=st.integers(0, 6),
    stride=st.integers(1, 5),
    channels=st.sampled_from([None, 1, 3]),
)
def test_windows_equal_a_naive_loop(n, r, m, stride, channels) -> None:
    rng = np.random.default_rng(n * 1000 + r)
    x = rng.normal(size=(n,) if channels is None else (n, channels))
    w, y = sliding_windows(x, r, m, stride)
    xs, ys = naive_windows(x, r, m, stride)
    assert w.shape[0] == y.shape[0] == len(xs)
    if xs:
        np.testing.assert_array_equal(w, np.stack(xs))
        np.testing.assert_array_equal(y, np.stack(ys))
    else:
        assert w.shape[1] == r


def test_windows_are_views_not_copies() -> None:
    x = np.arange(100.0)
    w, _ = sliding_windows(x, 10, 1)
    assert np.shares_memory(w, x)
    assert not w.flags.writeable


@pytest.mark.parametrize("bad", [dict(r=0), dict(r=2.5), dict(m=-1), dict(stride=0)])
def test_windows_bad_arguments(bad) -> None:
    args = dict(r=3, m=1, stride=1) | bad
    with pytest.raises(ValueError):
        sliding_windows(np.arange(10.0), **args)


def test_scaler_maps_training_range_to_unit_interval() -> None:
    x = np.array([[1.0, -2.0], [3.0, 2.0], [np.nan, 0.0]])
    sc = MinMaxScaler().fit(x)
    np.testing.assert_allclose(sc.transform([[1.0, -2.0], [3.0, 2.0]]), [[0, 0], [1, 1]])
    np.testing.assert_allclose(sc.inverse_transform(sc.transform(x)), x)
    # data outside the training range goes outside [0, 1]: the scaler learnt only from train
    assert sc.transform([[5.0, 0.0]])[0, 0] == pytest.approx(2.0)
    back = MinMaxScaler.from_dict(sc.to_dict())
    np.testing.assert_array_equal(back.transform(x), sc.transform(x))


def test_scaler_refuses_a_constant_feature_with_a_clear_message() -> None:
    with pytest.raises(ValueError, match="constant"):
        MinMaxScaler().fit(np.ones(10))
    sc = MinMaxScaler(allow_constant=True).fit(np.ones(10))
    np.testing.assert_array_equal(sc.transform(np.ones(3)), np.zeros(3))
    with pytest.raises(RuntimeError, match="not fitted"):
        MinMaxScaler().transform([1.0])
    with pytest.raises(ValueError, match="finite"):
        MinMaxScaler().fit([np.nan])
