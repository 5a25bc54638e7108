"""FingertipRetargeter / FingertipIK: glove → human fingertips → Allegro joints by DLS."""

from __future__ import annotations

import numpy as np
import pytest

from kinematics import (
    AllegroHand,
    FingertipIK,
    FingertipRetargeter,
    HumanHandModel,
    IKConfig,
    glove_limits,
)


@pytest.fixture(scope="module")
def hand():
    return AllegroHand()


@pytest.fixture(scope="module")
def retargeter(hand):
    return FingertipRetargeter(hand=hand)


def test_round_trip_from_random_allegro_poses(hand):
    """Targets the hand itself reached are found again within 1 mm, from the neutral start."""
    ik = FingertipIK(hand)
    rng = np.random.default_rng(0)
    start = 0.5 * (hand.lower + hand.upper)
    for q_true in hand.random_q(25, rng):
        res = ik.solve(hand.fingertips(q_true), start)
        tips = hand.fingertips(res.q)
        assert np.max(np.linalg.norm(tips - hand.fingertips(q_true), axis=1)) < 1e-3
        assert np.all(res.error < 1e-3)
        assert np.all(res.q >= hand.lower) and np.all(res.q <= hand.upper)


def test_round_trip_of_a_smooth_allegro_motion_with_warm_starts(hand):
    ik = FingertipIK(hand)
    t = np.linspace(0, 1, 30)[:, None]
    q_path = hand.lower + (hand.upper - hand.lower) * (0.5 + 0.4 * np.sin(2 * t + np.arange(16)))
    q = 0.5 * (hand.lower + hand.upper)
    iters = []
    for q_true in q_path:
        res = ik.solve(hand.fingertips(q_true), q)
        q = res.q
        iters.append(res.iters)
        assert np.max(res.error) < 1e-3
    assert np.median(iters) <= 5  # a warm start needs few iterations


def test_unreachable_targets_end_in_a_compromise_within_limits(hand):
    ik = FingertipIK(hand, IKConfig(max_iters=30))
    far = np.full((4, 3), 1.0)  # a metre away
    res = ik.solve(far, np.zeros(16))
    assert not res.converged and np.all(np.isfinite(res.q))
    assert np.all(res.q >= hand.lower) and np.all(res.q <= hand.upper)
    with pytest.raises(ValueError, match="shape"):
        ik.solve(np.zeros((3, 3)), np.zeros(16))


def test_straight_glove_gives_the_straight_allegro_fingertips(retargeter, hand):
    """With every glove angle 0 the human fingers lie along the straight Allegro fingers and
    are as long as them (finger by finger scaling)."""
    targets = retargeter.human_fingertips(np.zeros(11))
    tips = hand.fingertips(hand.clip(np.zeros(16)))
    np.testing.assert_allclose(targets, tips, atol=1e-9)


def test_human_hand_model_geometry(retargeter):
    g = np.zeros(11)
    straight = retargeter.human_fingertips(g)
    g[4] = 1.0  # index_bend
    bent = retargeter.human_fingertips(g)
    assert bent[0, 0] > straight[0, 0] + 0.02  # flexion moves the tip to the palm's front (+x)
    assert bent[0, 2] < straight[0, 2]  # and shortens its reach along the fingers
    np.testing.assert_array_equal(bent[1:], straight[1:])  # other fingers untouched
    g = np.zeros(11)
    g[3] = 0.3  # index_split of the straight finger: turns it towards +y about the palm normal
    split = retargeter.human_fingertips(g)
    assert split[0, 1] > straight[0, 1] + 0.02
    assert split[0, 0] == pytest.approx(straight[0, 0], abs=1e-9)
    g2 = np.zeros(11)
    g2[9:] = [0.4, 1.6]  # the little finger has no Allegro counterpart
    np.testing.assert_array_equal(retargeter.human_fingertips(g2), straight)
    lo, hi = glove_limits()
    batch = retargeter.human_fingertips(np.stack([lo, hi]))
    assert batch.shape == (2, 4, 3)
    with pytest.raises(ValueError, match="11"):
        retargeter.human_fingertips(np.zeros(10))


def test_sequence_is_warm_started_and_reset(retargeter, hand):
    lo, hi = glove_limits()
    t = np.linspace(0, 3, 40)[:, None]
    g = lo + (hi - lo) * (0.5 + 0.3 * np.sin(t + np.arange(11)))
    q = retargeter.retarget(g)
    assert q.shape == (40, 16)
    assert np.all(q >= hand.lower) and np.all(q <= hand.upper)
    tips = hand.fingertips(q)
    err = np.linalg.norm(tips - retargeter.human_fingertips(g), axis=-1)  # (40, 4)
    assert np.median(err) < 5e-3  # mostly reachable targets
    # step after reset starts from the neutral pose and is deterministic
    retargeter.reset()
    assert retargeter.q_last_ is None
    first = retargeter.step(g[0])
    np.testing.assert_array_equal(first, q[0])
    np.testing.assert_array_equal(retargeter.q_last_, first)


def test_hand_model_validation():
    with pytest.raises(ValueError, match="three positive lengths"):
        HumanHandModel(index=(0.04, 0.0, 0.01))
    with pytest.raises(ValueError, match="positive"):
        IKConfig(damping=0.0)
