"""The scoring rule: one sample set per session and lookahead, independent of the model."""

from __future__ import annotations

import numpy as np
import pytest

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
