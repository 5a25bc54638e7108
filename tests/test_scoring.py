"""The scoring rule: one sample set per session and lookahead, independent of the model."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from evaluation.scoring import aligned_targets, scored_mask


def test_scored_mask_by_hand() -> None:
    psi = np.array([0.0, 1, 2, np.nan, 4, 5, 6, 7])
    vis = np.array([np.nan, np.nan, 2, 3, 4, np.nan, 6, 7])
    # W = 2, m = 1: n from 1 to 6; psi[n+1] finite excludes n = 2; vis seen from n = 2 on
    got = scored_mask(psi, vis, window=2, lookahead=1)
    want = np.array([False, False, False, True, True, True, True, False])
    np.testing.assert_array_equal(got, want)


def test_every_stream_must_have_been_seen() -> None:
    psi = np.arange(6.0)
    z = np.array([[0, np.nan], [1, np.nan], [2, np.nan], [3, 3], [4, np.nan], [5, 5]])
    np.testing.assert_array_equal(
        scored_mask(psi, z, window=1, lookahead=0), [False, False, False, True, True, True]
    )


def test_mask_is_empty_when_the_session_is_too_short() -> None:
    assert not scored_mask(np.zeros(5), np.zeros(5), window=5, lookahead=1).any()


def test_aligned_targets() -> None:
    np.testing.assert_array_equal(aligned_targets(np.arange(4.0), 2), [2, 3, np.nan, np.nan])


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="frames"):
        scored_mask(np.zeros(4), np.zeros(3), 1, 0)
    with pytest.raises(ValueError, match="window"):
        scored_mask(np.zeros(4), np.zeros(4), 0, 0)


@pytest.mark.parametrize("window", [1, 2, 5, 20])
@pytest.mark.parametrize("lookahead", [0, 1, 3])
def test_first_scored_frame_is_window_minus_1(window: int, lookahead: int) -> None:
    # every stream seen from frame 0, every reference finite: exactly n = W - 1 ... N - 1 - m
    rng = np.random.default_rng(10 * window + lookahead)
    n = 40
    got = scored_mask(rng.normal(size=n), rng.normal(size=(n, 2)), window, lookahead)
    np.testing.assert_array_equal(np.flatnonzero(got), np.arange(window - 1, n - lookahead))


@settings(max_examples=200, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 60),
    window=st.integers(1, 25),
    lookahead=st.integers(0, 12),
    k=st.integers(1, 3),
    p_nan=st.floats(0.0, 0.9),
)
def test_scored_mask_follows_the_rule_word_for_word(seed, n, window, lookahead, k, p_nan) -> None:
    rng = np.random.default_rng(seed)
    psi = np.where(rng.random(n) < p_nan / 2, np.nan, rng.normal(size=n))
    z = np.where(rng.random((n, k)) < p_nan, np.nan, rng.normal(size=(n, k)))
    want = [
        window - 1 <= i <= n - 1 - lookahead
        and np.isfinite(psi[i + lookahead])
        and all(np.isfinite(z[: i + 1, c]).any() for c in range(k))
        for i in range(n)
    ]
    np.testing.assert_array_equal(scored_mask(psi, z, window, lookahead), want)
