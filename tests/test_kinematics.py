"""AllegroHand (Pinocchio) against an FK composed by hand from the URDF, and the FK-geometric ψ."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from kinematics import (
    DEXMO_JOINTS,
    TIP_FRAMES,
    AllegroHand,
    FKAngleEstimator,
    allegro_urdf_path,
    glove_limits,
    grasp_angle,
)


@pytest.fixture(scope="module")
def hand() -> AllegroHand:
    return AllegroHand()


# -- an independent FK: the URDF's <origin> and <axis> elements composed with numpy ------------
def _rpy(r: float, p: float, y: float) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: R = Rz(y) Ry(p) Rx(r)."""
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _axis_angle(axis: np.ndarray, a: float) -> np.ndarray:
    """Rodrigues: rotation by angle a about the unit axis."""
    k = axis / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


def _urdf_chains(path):
    root = ET.parse(path).getroot()
    joints = {}
    for j in root.findall("joint"):
        o = j.find("origin")
        xyz = np.array([float(v) for v in (o.get("xyz", "0 0 0") if o is not None else "0 0 0").split()])
        rpy = np.array([float(v) for v in (o.get("rpy", "0 0 0") if o is not None else "0 0 0").split()])
        ax = j.find("axis")
        axis = np.array([float(v) for v in ax.get("xyz").split()]) if ax is not None else None
        joints[j.find("child").get("link")] = {
            "name": j.get("name"),
            "type": j.get("type"),
            "parent": j.find("parent").get("link"),
            "xyz": xyz,
            "rpy": rpy,
            "axis": axis,
        }
    return joints


def _hand_fk(joints, q_by_name, link):
    """Position of ``link`` in the root frame, walking parent joints up to the root."""
    chain = []
    while link in joints:
        chain.append(joints[link])
        link = joints[link]["parent"]
    T = np.eye(4)
    for j in reversed(chain):
        step = np.eye(4)
        step[:3, :3] = _rpy(*j["rpy"])
        step[:3, 3] = j["xyz"]
        if j["type"] == "revolute":
            rot = np.eye(4)
            rot[:3, :3] = _axis_angle(j["axis"], q_by_name[j["name"]])
            step = step @ rot
        T = T @ step
    return T[:3, 3]


def test_fingertips_match_hand_composed_urdf_fk(hand: AllegroHand) -> None:
    joints = _urdf_chains(allegro_urdf_path())
    rng = np.random.default_rng(7)
    Q = hand.random_q(25, rng)
    got = hand.fingertips(Q)  # (25, 4, 3)
    for k, q in enumerate(Q):
        by_name = dict(zip(hand.joint_names, q))
        want = np.array([_hand_fk(joints, by_name, f) for f in TIP_FRAMES])
        np.testing.assert_allclose(got[k], want, atol=1e-9, rtol=0)


def test_single_and_batch_agree(hand: AllegroHand) -> None:
    Q = hand.random_q(5, np.random.default_rng(1))
    batch = hand.fingertips(Q)
    for k in range(5):
        np.testing.assert_array_equal(hand.fingertips(Q[k]), batch[k])
    assert hand.fingertips([0.0] * 16).shape == (4, 3)


@pytest.mark.parametrize("j, finger", [(0, 0), (5, 1), (10, 2), (12, 3), (13, 3), (15, 3)])
def test_changing_one_joint_moves_only_its_finger(hand: AllegroHand, j: int, finger: int) -> None:
    q = hand.clip(np.full(16, 0.3))
    dq = q.copy()
    dq[j] += 0.2
    moved = np.linalg.norm(hand.fingertips(dq) - hand.fingertips(q), axis=1)  # (4,)
    assert moved[finger] > 1e-3
    others = np.delete(moved, finger)
    np.testing.assert_array_equal(others, 0.0)


def test_joint_names_and_limits(hand: AllegroHand) -> None:
    assert hand.joint_names == tuple(f"joint_{i}.0" for i in range(16))
    assert np.all(hand.lower < hand.upper)
    # the URDF's thumb rotation joint_12.0 has limits [0.263, 1.396]
    assert hand.lower[12] == pytest.approx(0.263)
    assert hand.upper[12] == pytest.approx(1.396)
    q = np.full(16, 10.0)
    np.testing.assert_array_equal(hand.clip(q), hand.upper)
    assert hand.clip(np.full((3, 16), -10.0)).shape == (3, 16)


def test_pinocchio_order_round_trip(hand: AllegroHand) -> None:
    q = np.arange(16.0)
    np.testing.assert_array_equal(hand.from_pinocchio(hand.to_pinocchio(q)), q)
    # Pinocchio keeps the thumb chain right after the index finger
    assert not np.array_equal(hand.to_pinocchio(q), q)


def test_bad_inputs(hand: AllegroHand) -> None:
    with pytest.raises(ValueError, match="shape"):
        hand.fingertips(np.zeros(15))
    with pytest.raises(ValueError, match="finite"):
        hand.fingertips(np.full(16, np.nan))
    with pytest.raises(ValueError, match=r"link_3\.0_tip"):  # the message lists valid frames
        hand.frame_id("no_such_link")


def test_frame_jacobian_matches_finite_differences(hand: AllegroHand) -> None:
    q = hand.clip(np.random.default_rng(3).uniform(0.1, 0.8, 16))
    p, J = hand.frame_jacobian(q, "link_15.0_tip")
    np.testing.assert_allclose(p, hand.fingertips(q)[3], atol=1e-12)
    eps = 1e-6
    Jfd = np.empty((3, 16))
    for i in range(16):
        e = np.zeros(16)
        e[i] = eps
        Jfd[:, i] = (hand.fingertips(q + e)[3] - hand.fingertips(q - e)[3]) / (2 * eps)
    np.testing.assert_allclose(J, Jfd, atol=1e-7)


def test_batch_fk_of_10k_configurations(hand: AllegroHand) -> None:
    out = hand.fingertips(hand.random_q(10_000, np.random.default_rng(0)))
    assert out.shape == (10_000, 4, 3)
    assert np.all(np.isfinite(out))


def test_dexmo_joints() -> None:
    assert len(DEXMO_JOINTS) == 11
    assert [j.kind for j in DEXMO_JOINTS if j.finger == "thumb"] == ["rotation", "split", "bend"]
    for finger in ("index", "middle", "ring", "little"):
        assert [j.kind for j in DEXMO_JOINTS if j.finger == finger] == ["split", "bend"]
    lo, hi = glove_limits()
    assert lo.shape == hi.shape == (11,) and np.all(lo < hi)


# -- FK-geometric ψ --------------------------------------------------------------------------
def test_grasp_angle_is_the_in_plane_angle() -> None:
    # thumb at the origin, the three fingers at (x, cos a, sin a)·0.1 → angle a from +z toward... e2
    a = 0.4
    tips = np.zeros((4, 3))
    v = np.array([0.03, 0.1 * np.sin(a), 0.1 * np.cos(a)])  # x (viewing axis) component ignored
    tips[:3] = v
    # e1 = +z, e2 = x × z = -y; so theta = atan2(v·(-y), v·z) = -a
    assert grasp_angle(tips) == pytest.approx(-a)


def test_grasp_angle_is_unwrapped_over_a_sequence() -> None:
    angles = np.linspace(0, 4 * np.pi, 200)
    tips = np.zeros((200, 4, 3))
    tips[:, :3, 2] = np.cos(angles)[:, None]
    tips[:, :3, 1] = -np.sin(angles)[:, None]
    np.testing.assert_allclose(grasp_angle(tips), angles, atol=1e-12)


def test_fk_estimator_recovers_an_affine_calibration_per_object(hand: AllegroHand) -> None:
    rng = np.random.default_rng(5)
    Q = hand.clip(rng.uniform(0.2, 0.9, (60, 16)))
    est = FKAngleEstimator(hand=hand)
    theta = est.angle(Q)
    objects = np.array(["cuboid"] * 30 + ["sphere"] * 30)
    psi = np.where(objects == "cuboid", 1.5 * theta - 0.2, -0.7 * theta + 0.3)
    psi[::7] = np.nan  # frames with no reference are ignored
    est.fit(Q, psi, objects)
    assert est.coef_["cuboid"] == pytest.approx((1.5, -0.2))
    assert est.coef_["sphere"] == pytest.approx((-0.7, 0.3))
    np.testing.assert_allclose(est.predict(Q[:30], "cuboid"), 1.5 * theta[:30] - 0.2, atol=1e-10)
    # an object not seen in training uses the pooled calibration
    assert est.predict(Q[:3], "teapot").shape == (3,)
    with pytest.raises(RuntimeError, match="fit"):
        FKAngleEstimator(hand=hand).predict(Q)
