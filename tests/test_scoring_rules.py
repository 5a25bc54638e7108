"""The scoring rule, the splits and the observation streams at their boundaries, by hand.

What this file proves:

* ``scored_mask`` scores n = W − 1 … N − 1 − m exactly (one sample when N − 1 − m = W − 1, none
  below), for m = 0 too, and refuses W < 1 and m < 0; ``aligned_targets`` at m = 0 is ψ;
* ``chronological_split`` cuts the usable n − 2·gap frames by floor, gives the rounding to train,
  ends at frame n, accepts a part of exactly gap + 1 frames and refuses gap frames, and refuses
  bad fractions and gaps; ``train_val_split`` likewise, with its own boundary;
* ``split_sessions`` in session mode gives each part max(1, round(f·k)) of k sessions, per object
  when every object has at least 3 sessions and over all sessions otherwise, needs 3 sessions,
  and keeps no gap; in time mode the parts are labelled and the refusal names the session;
* ``build_streams`` fits the kinaesthetic regressor on the training parts only (validation for
  early stopping, the parts with a finite ψ), the FK calibration on the training parts per
  object, orders the columns vis, kin, fk, and says why a stream is left out.

Every expected value is written out here from the rule's statement (docs/architecture.md, "Scoring rule";
the split docstrings), not computed with the code under test.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from evaluation import Session
from evaluation.scoring import aligned_targets, scored_mask
from evaluation.splits import SplitMode, chronological_split, split_sessions, train_val_split
from evaluation.streams import build_streams, session_series


# -- scoring rule -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("n", "window", "m", "want"),
    [
        (5, 3, 2, [2]),  # N − 1 − m = 2 = W − 1: exactly one sample
        (5, 4, 2, []),  # 2 < W − 1 = 3: none
        (6, 1, 0, [0, 1, 2, 3, 4, 5]),  # W = 1, m = 0: every frame
        (6, 2, 0, [1, 2, 3, 4, 5]),
        (8, 3, 1, [2, 3, 4, 5, 6]),
        (8, 1, 7, [0]),
    ],
)
def test_scored_frames_by_hand(n: int, window: int, m: int, want: list[int]) -> None:
    got = scored_mask(np.zeros(n), np.zeros((n, 2)), window, m)
    assert got.shape == (n,) and got.dtype == bool
    assert np.flatnonzero(got).tolist() == want


def test_targets_and_streams_gate_the_samples() -> None:
    psi = np.array([0.0, 1.0, np.nan, 3.0, 4.0, 5.0])
    z = np.array([[np.nan, 0.0], [1.0, np.nan], [2.0, 2.0], [np.nan, np.nan], [4.0, 4.0], [5.0, 5.0]])
    # m = 0: psi[2] missing; both streams seen from n = 1 (column 1 from n = 0, column 0 from 1)
    assert np.flatnonzero(scored_mask(psi, z, 1, 0)).tolist() == [1, 3, 4, 5]
    # m = 1: psi[n + 1] missing at n = 1; n ≤ 4
    assert np.flatnonzero(scored_mask(psi, z, 1, 1)).tolist() == [2, 3, 4]
    np.testing.assert_array_equal(aligned_targets(psi, 0), psi)
    np.testing.assert_array_equal(aligned_targets(psi, 5), [5.0, np.nan, np.nan, np.nan, np.nan, np.nan])


@pytest.mark.parametrize(("window", "m"), [(0, 0), (1, -1), (-2, 3)])
def test_scoring_refuses_bad_window_or_lookahead(window: int, m: int) -> None:
    with pytest.raises(ValueError, match="window >= 1 and lookahead >= 0"):
        scored_mask(np.zeros(5), np.zeros(5), window, m)


def test_scoring_refuses_streams_of_another_length() -> None:
    with pytest.raises(ValueError, match="streams have 4 frames, psi 5"):
        scored_mask(np.zeros(5), np.zeros((4, 2)), 1, 0)


# -- chronological split ------------------------------------------------------------------------
def test_chronological_split_by_hand() -> None:
    # n = 1005, gap 10: usable 985; val = test = floor(98.5) = 98; train 789 (rounding to train)
    idx = chronological_split(1005, (0.8, 0.1, 0.1), 10)
    assert (idx.train, idx.val, idx.test) == ((0, 789), (799, 897), (907, 1005))
    idx = chronological_split(100, (0.6, 0.3, 0.1), 0)  # val floor(30) = 30, test floor(10) = 10
    assert idx.parts() == {"train": (0, 60), "val": (60, 90), "test": (90, 100)}
    idx = chronological_split(103, (0.5, 0.25, 0.25), 1)  # usable 101: 25, 25, 51
    assert idx.parts() == {"train": (0, 51), "val": (52, 77), "test": (78, 103)}


def test_chronological_split_part_of_exactly_gap_plus_1_frames() -> None:
    # gap 2: usable = n - 4; the smallest part, floor(0.1 usable), needs 3 frames: n = 34 is the least
    idx = chronological_split(34, (0.8, 0.1, 0.1), 2)
    assert (idx.train, idx.val, idx.test) == ((0, 24), (26, 29), (31, 34))
    with pytest.raises(ValueError, match="too few"):
        chronological_split(33, (0.8, 0.1, 0.1), 2)


@pytest.mark.parametrize(
    ("fractions", "n", "parts"),
    [
        # gap 2, so each part needs 3 frames; usable u = n − 4
        ((0.2, 0.4, 0.4), 13, ((0, 3), (5, 8), (10, 13))),  # u = 9: 3 / 3 / 3
        ((0.2, 0.4, 0.4), 12, None),  # u = 8: train 8 − 3 − 3 = 2
        ((0.5, 0.2, 0.3), 19, ((0, 8), (10, 13), (15, 19))),  # u = 15: val floor(3.0) = 3
        ((0.5, 0.2, 0.3), 18, None),  # u = 14: val floor(2.8) = 2
        ((0.5, 0.3, 0.2), 19, ((0, 8), (10, 14), (16, 19))),  # test floor(3.0) = 3
        ((0.5, 0.3, 0.2), 18, None),  # test floor(2.8) = 2
    ],
)
def test_every_part_must_hold_gap_plus_1_frames(fractions, n: int, parts) -> None:
    if parts is None:
        with pytest.raises(ValueError, match="too few"):
            chronological_split(n, fractions, 2)
    else:
        idx = chronological_split(n, fractions, 2)
        assert (idx.train, idx.val, idx.test) == parts


@pytest.mark.parametrize(
    "fractions", [(0.8, 0.2, 0.0), (0.9, 0.1), (0.7, 0.2, 0.1, 0.0), (0.8, 0.1, 0.1 + 1e-6), (1.0, 0.1, -0.1)]
)
def test_chronological_split_refuses_bad_fractions(fractions) -> None:
    with pytest.raises(ValueError, match="three positive numbers summing to 1"):
        chronological_split(1000, fractions)


def test_chronological_split_refuses_a_negative_gap() -> None:
    with pytest.raises(ValueError, match="gap must be >= 0"):
        chronological_split(1000, (0.8, 0.1, 0.1), -1)


def test_fractions_summing_to_1_within_rounding_are_accepted() -> None:
    idx = chronological_split(1000, (0.7, 0.2, 0.1 + 1e-12), 0)
    assert idx.test == (900, 1000)


# -- sessions -----------------------------------------------------------------------------------
def session(n: int, name: str = "s", obj: str = "cuboid", q: bool = False, vis: bool = True, seed: int = 0) -> Session:
    rng = np.random.default_rng(seed)
    psi = np.sin(np.arange(n) / 15.0) * 0.6
    return Session(
        t=np.arange(n) / 30.0,
        psi=psi,
        psi_vis=psi + rng.normal(0, 0.01, n) if vis else None,
        # the joints follow ψ with a gain of the object's own, so each object has its own calibration
        q_arh=np.clip(0.6 + (0.3 if obj == "cuboid" else 0.15) * np.outer(psi, np.linspace(-1, 1, 16)), 0.27, 1.1)
        if q
        else None,
        object=obj,
        name=name,
    )


def test_time_split_labels_parts_and_names_a_short_session() -> None:
    sp = split_sessions([session(1005, "a")], "time", window=6, lookahead=4)
    assert sp.mode is SplitMode.TIME and sp.gap == 10
    assert [p[0].name for p in (sp.train, sp.val, sp.test)] == ["a[train]", "a[val]", "a[test]"]
    assert [p[0].meta["frames"] for p in (sp.train, sp.val, sp.test)] == [[0, 789], [799, 897], [907, 1005]]
    assert sp.summary() == {"train": 789, "val": 98, "test": 98}
    with pytest.raises(ValueError, match="session 'tiny'"):
        split_sessions([session(1005, "a"), session(40, "tiny")], window=6, lookahead=4)
    with pytest.raises(ValueError, match="at least one session"):
        split_sessions([])


@pytest.mark.parametrize(
    ("k", "fractions", "sizes"),
    [
        (3, (0.8, 0.1, 0.1), (1, 1, 1)),  # max(1, round(0.3)) = 1 each; the rest trains
        (10, (0.8, 0.1, 0.1), (8, 1, 1)),
        (10, (0.6, 0.2, 0.2), (6, 2, 2)),
        (10, (0.4, 0.3, 0.3), (4, 3, 3)),
        (20, (0.5, 0.15, 0.35), (10, 3, 7)),  # round(3.0) = 3, round(7.0) = 7
    ],
)
def test_session_split_sizes(k: int, fractions, sizes) -> None:
    ss = [session(50, f"s{i}") for i in range(k)]
    sp = split_sessions(ss, SplitMode.SESSION, fractions=fractions, seed=1)
    assert (len(sp.train), len(sp.val), len(sp.test)) == sizes
    assert sp.gap == 0 and sp.mode is SplitMode.SESSION
    assert sorted(s.name for p in (sp.train, sp.val, sp.test) for s in p) == sorted(s.name for s in ss)
    assert {len(s) for p in (sp.train, sp.val, sp.test) for s in p} == {50}  # whole sessions


def test_session_split_needs_3_sessions() -> None:
    with pytest.raises(ValueError, match="at least 3 sessions, the dataset has 2; use mode='time'"):
        split_sessions([session(50, "a"), session(50, "b")], "session")


def test_session_split_stratifies_only_when_every_object_has_3() -> None:
    strat = [session(50, f"c{i}", "cuboid") for i in range(4)] + [session(50, f"p{i}", "sphere") for i in range(3)]
    for seed in range(5):
        sp = split_sessions(strat, "session", seed=seed)
        for part in (sp.val, sp.test):  # one of each object per part
            assert sorted(s.object for s in part) == ["cuboid", "sphere"]
        assert len(sp.train) == 3  # 4 - 2 and 3 - 2
    # 5 cuboids and 2 spheres: one pool of 7 (val 1, test 1), so some seed puts no sphere in test
    pool = [session(50, f"c{i}", "cuboid") for i in range(5)] + [session(50, f"p{i}", "sphere") for i in range(2)]
    tests = []
    for seed in range(12):
        sp = split_sessions(pool, "session", seed=seed)
        assert (len(sp.train), len(sp.val), len(sp.test)) == (5, 1, 1)
        tests.append(sp.test[0].object)
    assert set(tests) == {"cuboid", "sphere"}


def test_session_split_depends_on_the_seed_only() -> None:
    ss = [session(50, f"s{i}") for i in range(9)]
    names = [[s.name for s in split_sessions(ss, "session", seed=seed).test] for seed in range(8)]
    assert names[3] == [s.name for s in split_sessions(ss, "session", seed=3).test]
    assert len({tuple(n) for n in names}) > 1


def test_train_val_split_by_hand_and_its_boundary() -> None:
    # gap 5 + 5 = 10: usable n − 10; val = floor(0.1 usable) needs gap + 1 = 11 frames
    tr, va = train_val_split([session(120, "a")], window=5, lookahead=5)
    assert (tr[0].meta["frames"], va[0].meta["frames"]) == ([0, 99], [109, 120])
    assert (tr[0].name, va[0].name) == ("a[train]", "a[val]")
    with pytest.raises(ValueError, match="session 'a': 119 frames are too few"):
        train_val_split([session(119, "a")], window=5, lookahead=5)
    tr, va = train_val_split([session(200, "b")], window=5, lookahead=5, val_fraction=0.25)
    assert (tr[0].meta["frames"], va[0].meta["frames"]) == ([0, 143], [153, 200])  # floor(47.5) = 47
    for bad in (0.0, 1.0, -0.1):
        with pytest.raises(ValueError, match="val_fraction"):
            train_val_split([session(200, "b")], val_fraction=bad)


# -- observation streams ------------------------------------------------------------------------
class RecordingKin:
    """A stand-in kinaesthetic regressor: ψ̂ = mean of the joints; records what it is fitted on."""

    calls: list[tuple] = []

    def fit(self, q, psi, q_val=None, psi_val=None):
        RecordingKin.calls.append((q, psi, q_val, psi_val))
        return self

    def predict(self, q):
        return np.asarray(q).mean(axis=1).astype(np.float32)  # as a torch model would give


def test_streams_are_fitted_on_the_training_parts_only() -> None:
    from kinematics import FKAngleEstimator

    ss = [session(400, f"s{i}", ("cuboid", "sphere")[i % 2], q=True, seed=i) for i in range(3)]
    sp = split_sessions(ss, "time", window=5, lookahead=5)
    RecordingKin.calls = []
    t0 = time.perf_counter()
    st = build_streams(sp, kin_factory=RecordingKin)
    elapsed = time.perf_counter() - t0
    assert st.streams == ("vis", "kin", "fk") and st.skipped == {}
    assert set(st.fit_s) == {"kin", "fk"} and isinstance(st.models["kin"], RecordingKin)
    assert all(0 <= v <= elapsed for v in st.fit_s.values())  # durations of parts of the call
    (q, psi, qv, psiv), = RecordingKin.calls
    np.testing.assert_array_equal(q, np.concatenate([s.q_arh for s in sp.train]))
    np.testing.assert_array_equal(psi, np.concatenate([s.psi for s in sp.train]))
    np.testing.assert_array_equal(qv, np.concatenate([s.q_arh for s in sp.val]))
    np.testing.assert_array_equal(psiv, np.concatenate([s.psi for s in sp.val]))
    fk = FKAngleEstimator().fit(
        np.concatenate([s.q_arh for s in sp.train]),
        np.concatenate([s.psi for s in sp.train]),
        np.concatenate([[s.object] * len(s) for s in sp.train]),
    )
    assert fk.coef_["cuboid"] != pytest.approx(fk.coef_["sphere"], rel=1e-3)  # per object, not pooled
    for part, series in st.parts().items():
        assert [s.name for s in series] == [s.name for s in getattr(sp, part)]
        for s, src in zip(series, getattr(sp, part)):
            assert s.streams == ("vis", "kin", "fk") and s.object == src.object
            np.testing.assert_array_equal(s.z[:, 0], src.psi_vis)
            np.testing.assert_allclose(s.z[:, 1], src.q_arh.mean(axis=1))
            np.testing.assert_allclose(s.z[:, 2], fk.predict(src.q_arh, src.object), rtol=1e-12, atol=1e-12)
            np.testing.assert_array_equal(s.psi, src.psi)
            assert s.z.dtype == np.float64 and s.meta == src.meta


def test_validation_parts_without_a_finite_psi_are_not_given_to_the_regressor() -> None:
    ss = [session(400, f"s{i}", q=True, seed=i) for i in range(2)]
    sp = split_sessions(ss, "time", window=5, lookahead=5)
    sp.val[0].psi[:] = np.nan
    RecordingKin.calls = []
    build_streams(sp, want=("kin",), kin_factory=RecordingKin)
    (_, _, qv, psiv), = RecordingKin.calls
    np.testing.assert_array_equal(qv, sp.val[1].q_arh)
    np.testing.assert_array_equal(psiv, sp.val[1].psi)
    sp.val[1].psi[:] = np.nan
    RecordingKin.calls = []
    build_streams(sp, want=("kin",), kin_factory=RecordingKin)
    assert RecordingKin.calls[0][2:] == (None, None)


def test_streams_left_out_say_why() -> None:
    with_q = [session(400, f"s{i}", q=True, seed=i) for i in range(2)]
    sp = split_sessions(with_q, "time", window=5, lookahead=5)
    st = build_streams(sp, want=("vis", "kin"))
    assert st.streams == ("vis",) and st.skipped == {"kin": "no kinaesthetic regressor available"}
    assert [s.streams for s in st.test] == [("vis",), ("vis",)]
    no_q = split_sessions([session(400, "a"), session(400, "b", q=True), session(400, "c")], window=5, lookahead=5)
    st = build_streams(no_q, want=("kin", "fk", "vis"), kin_factory=RecordingKin)
    assert st.streams == ("vis",)
    # the first three sessions lacking it are named (train parts first)
    assert st.skipped == dict.fromkeys(("fk", "kin"), "sessions without q_arh: a[train], c[train], a[val]")
    no_vis = split_sessions([session(400, n, q=True, vis=False) for n in "ab"], "time", window=5, lookahead=5)
    st = build_streams(no_vis, want=("vis", "kin"), kin_factory=RecordingKin)
    assert st.streams == ("kin",) and st.skipped["vis"] == "sessions without psi_vis: a[train], b[train], a[val]"
    assert [s.z.dtype for s in st.val] == [np.float64, np.float64]  # one float32 stream, kept in float64
    blind = split_sessions([session(400, "a", q=True)], "time", window=5, lookahead=5)
    blind.train[0].psi_vis[:] = np.nan
    st = build_streams(blind, want=("vis", "kin"), kin_factory=RecordingKin)
    assert st.skipped["vis"] == "psi_vis has no finite value in the training part"
    blind.train[0].psi[:] = np.nan
    st = build_streams(blind, want=("kin", "fk"), kin_factory=RecordingKin)
    assert st.streams == () and st.skipped == {
        "kin": "no training frames with both q_arh and a finite psi",
        "fk": "no training frames with both q_arh and a finite psi",
    }
    assert st.test == [] and st.train == []


def test_session_series_columns() -> None:
    s = session(30, "a")
    s = Session(t=s.t, psi=s.psi, psi_vis=s.psi_vis, object="sphere", name="a", meta={"delay_ms": 90.0})
    ser = session_series(s, {"kin": np.ones(30)})
    assert ser.streams == ("vis", "kin") and ser.z.shape == (30, 2) and ser.name == "a"
    assert ser.object == "sphere" and ser.meta == {"delay_ms": 90.0}
    np.testing.assert_array_equal(ser.psi, s.psi)
    np.testing.assert_array_equal(ser.t, s.t)
    np.testing.assert_array_equal(ser.z[:, 0], s.psi_vis)
    assert session_series(session(30, "b", vis=False), {"fk": np.zeros(30)}).streams == ("fk",)
    with pytest.raises(ValueError, match="session 'c' has no psi_vis"):
        session_series(session(30, "c", vis=False))
