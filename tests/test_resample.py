"""Resampling onto a new frame clock (evaluation.resample, ``teleop-intent resample``) and the
one-frame-rate check of a run.

Expected values are worked out by hand in the comments (the bracketing samples and the weight
w of each new instant), never by calling an interpolation routine on the same arrays.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from evaluation import Dataset, DatasetWarning, Session, load_dataset, load_session, save_dataset
from evaluation.cli import main
from evaluation.resample import (
    FrameRateError,
    check_frame_rates,
    gap_frames,
    resample_dataset,
    resample_session,
)

NAN = np.nan


def _session(t, psi, name="s", **kw) -> Session:
    return Session(t=np.asarray(t, dtype=float), psi=np.asarray(psi, dtype=float), name=name, **kw)


def _at(fps: float, n: int, name: str) -> Session:
    return _session(np.arange(n) / fps, np.zeros(n), name=name)


# -- values against hand computation -------------------------------------------------------------
def test_values_between_samples_are_the_hand_computed_interpolation() -> None:
    # 10 fps, t = 5.0, 5.1, 5.2, 5.3; resampled at 25 fps: t' = 5 + 0.04 k for k = 0 … 7
    # (5.32 > 5.3 is not taken). Offsets 0.04, 0.08 lie in [5.0, 5.1] with w = 0.4, 0.8;
    # 0.12, 0.16 in [5.1, 5.2] with w = 0.2, 0.6; 0.20 is the sample t[2]; 0.24, 0.28 in
    # [5.2, 5.3] with w = 0.4, 0.8.
    t = 5.0 + np.array([0.0, 0.1, 0.2, 0.3])
    psi = [0.0, 1.0, 4.0, 9.0]
    vis = [1.0, 1.0, 2.0, 2.0]
    q = np.array([0.0, 1.0, 4.0, 9.0])[:, None] + np.arange(16)  # column j = psi + j
    s = _session(
        t, psi, name="hand", psi_vis=vis, q_arh=q, q_dhg=2 * q[:, :11], object="cuboid",
        meta={"delay_ms": 88.0},
        extra={"temp": np.array([10.0, 20.0, 30.0, 40.0]), "calib": np.array([1.0, 2.0])},
    )  # fmt: skip
    r = resample_session(s, 25.0)
    want_t = 5.0 + np.array([0.0, 0.04, 0.08, 0.12, 0.16, 0.20, 0.24, 0.28])
    # psi: 0.4·1 = 0.4, 0.8·1 = 0.8, 1 + 0.2·3 = 1.6, 1 + 0.6·3 = 2.8, 4, 4 + 0.4·5 = 6, 4 + 0.8·5 = 8
    want_psi = np.array([0.0, 0.4, 0.8, 1.6, 2.8, 4.0, 6.0, 8.0])
    # psi_vis: 1, 1, 1, 1 + 0.2·1 = 1.2, 1 + 0.6·1 = 1.6, 2, 2, 2
    want_vis = np.array([1.0, 1.0, 1.0, 1.2, 1.6, 2.0, 2.0, 2.0])
    # temp rises 10 per 0.1 s: 10 + 100·offset
    want_temp = np.array([10.0, 14.0, 18.0, 22.0, 26.0, 30.0, 34.0, 38.0])
    np.testing.assert_allclose(r.t, want_t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.psi, want_psi, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.psi_vis, want_vis, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.q_arh, want_psi[:, None] + np.arange(16), rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.q_dhg, 2 * (want_psi[:, None] + np.arange(11)), rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.extra["temp"], want_temp, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(r.extra["calib"], [1.0, 2.0])  # not per frame: kept as it was
    assert (r.name, r.object) == ("hand", "cuboid")
    assert r.meta["delay_ms"] == 88.0
    assert r.meta["resampled_from_fps"] == pytest.approx(10.0)
    assert r.meta["resampled_gap_frames"] == 0
    assert r.fps == pytest.approx(25.0)


def test_per_frame_arrays_that_are_not_float_are_dropped_with_a_warning() -> None:
    s = _session([0.0, 0.1, 0.2], [0.0, 1.0, 2.0], extra={"frame_id": np.array([7, 8, 9])})
    with pytest.warns(DatasetWarning, match="frame_id"):
        r = resample_session(s, 20.0)
    assert "frame_id" not in r.extra


# -- gaps and NaN ----------------------------------------------------------------------------------
def test_a_three_frame_dropout_stays_nan_and_the_joints_hold_the_last_reading() -> None:
    # 30 fps with frames 4, 5, 6 lost: t[3] = 3/30 and t[4] = 7/30 are 4 periods apart (> 1.5).
    frames = np.array([0, 1, 2, 3, 7, 8, 9])
    q = np.tile(frames[:, None].astype(float), (1, 16))
    s = _session(frames / 30.0, frames.astype(float), psi_vis=frames.astype(float), q_arh=q)
    r = resample_session(s, 30.0)
    # the clock 0 … 9 / 30; frames 4, 5, 6 fall strictly inside the gap
    np.testing.assert_allclose(r.t, np.arange(10) / 30.0, rtol=0, atol=1e-15)
    want = np.array([0, 1, 2, 3, NAN, NAN, NAN, 7, 8, 9])
    np.testing.assert_array_equal(r.psi, want)
    np.testing.assert_array_equal(r.psi_vis, want)
    # inside the gap the joints hold frame 3's reading (3), never the reading after the gap
    np.testing.assert_array_equal(r.q_arh[:, 5], [0, 1, 2, 3, 3, 3, 3, 7, 8, 9])
    assert np.isfinite(r.q_arh).all()
    assert r.meta["resampled_gap_frames"] == 3
    assert gap_frames(s, 30.0) == 3


@pytest.mark.parametrize(("spacing", "gap"), [(1.4, False), (1.6, True)])
def test_a_gap_is_two_samples_more_than_one_and_a_half_periods_apart(spacing: float, gap: bool) -> None:
    # periods 1, 1, 1, spacing, 1, 1, 1 (in 1/30 s): the median is 1; psi = frame time · 30
    f = np.array([0, 1, 2, 3, 3 + spacing, 4 + spacing, 5 + spacing])
    s = _session(f / 30.0, f)
    r = resample_session(s, 30.0)
    # t' = 4/30 lies between t = 3/30 and (3 + spacing)/30; psi is linear in t, so 4 unless a gap
    assert r.t[4] == pytest.approx(4 / 30.0)
    if gap:
        assert np.isnan(r.psi[4])
    else:
        assert r.psi[4] == pytest.approx(4.0)


def test_nan_in_the_source_reaches_only_the_new_samples_next_to_it() -> None:
    # 10 fps → 20 fps: new sample k is at k/20; even k sit on original frame k/2, odd k halfway.
    # psi[3] is NaN (t = 0.3 = new k 6): k = 5 (0.25) and k = 7 (0.35) bracket it, so k = 5, 6, 7
    # are NaN and every other new sample is finite; psi_vis likewise around its NaN at frame 1.
    psi = np.array([0.0, 1.0, 2.0, NAN, 4.0, 5.0, 6.0])
    vis = np.array([0.0, NAN, 2.0, 3.0, 4.0, 5.0, 6.0])
    s = _session(np.arange(7) / 10.0, psi, psi_vis=vis)
    r = resample_session(s, 20.0)
    assert len(r) == 13
    want_psi = [0, 0.5, 1, 1.5, 2, NAN, NAN, NAN, 4, 4.5, 5, 5.5, 6]
    want_vis = [0, NAN, NAN, NAN, 2, 2.5, 3, 3.5, 4, 4.5, 5, 5.5, 6]
    np.testing.assert_allclose(r.psi, want_psi, rtol=0, atol=1e-12)  # NaN where NaN, nowhere else
    np.testing.assert_allclose(r.psi_vis, want_vis, rtol=0, atol=1e-12)


def test_a_new_instant_a_rounding_error_off_a_sample_takes_that_sample() -> None:
    # t accumulated by adding 0.1 s: t[8] and t[9] are 1.1e-16 s below t[0] + 8/10 and + 9/10.
    # Without snapping, new frame 8 would reach for the NaN at t[9] and frame 9 (past t[-1] by an
    # ulp) would be dropped.
    t = np.cumsum(np.full(10, 0.1))
    assert t[0] + 9 / 10 > t[-1]  # the situation the test is about
    psi = np.arange(10.0)
    psi[9] = NAN
    r = resample_session(_session(t, psi), 10.0)
    assert len(r) == 10
    assert r.psi[8] == 8.0
    assert np.isnan(r.psi[9])


def test_resampling_at_the_session_own_rate_gives_it_back() -> None:
    # stamps accumulated frame by frame (drifting by ulps from t[0] + k/30); every new instant is
    # an original sample, so every value, NaN included, comes back as it was
    rng = np.random.default_rng(0)
    t = 0.25 + np.cumsum(np.full(50, 1 / 30))
    psi = rng.normal(size=50)
    psi[rng.choice(50, 8, replace=False)] = NAN
    vis = rng.normal(size=50)
    vis[10:14] = NAN
    s = _session(t, psi, psi_vis=vis, q_arh=rng.uniform(size=(50, 16)))
    r = resample_session(s, 30.0)
    assert len(r) == 50
    np.testing.assert_array_equal(r.psi, psi)
    np.testing.assert_array_equal(r.psi_vis, vis)
    np.testing.assert_array_equal(r.q_arh, s.q_arh)


def test_nothing_is_extrapolated_past_the_last_sample() -> None:
    # 0.3 s at 7 fps: t' = 0, 1/7, 2/7 (0.286 s); 3/7 = 0.43 s is past t[-1] = 0.3 s
    s = _session([0.0, 0.1, 0.2, 0.3], [0.0, 10.0, 20.0, 30.0])
    r = resample_session(s, 7.0)
    assert len(r) == 3
    assert r.t[-1] <= s.t[-1]
    # psi rises 100 per s: 100 · 2/7 at the last new instant, not the last original value 30
    assert r.psi[-1] == pytest.approx(200.0 / 7.0)


def test_downsampling_60_to_25_fps_against_hand_values() -> None:
    # 60 fps frames f = 0 … 12 (0.2 s), psi = f²; at 25 fps t' = 0.04 k, i.e. f' = 2.4 k:
    # 2.4 → 0.6·4 + 0.4·9 = 6; 4.8 → 0.2·16 + 0.8·25 = 23.2; 7.2 → 0.8·49 + 0.2·64 = 52;
    # 9.6 → 0.4·81 + 0.6·100 = 92.4; 12 → 144
    f = np.arange(13.0)
    r = resample_session(_session(f / 60.0, f**2), 25.0)
    np.testing.assert_allclose(r.psi, [0.0, 6.0, 23.2, 52.0, 92.4, 144.0], rtol=0, atol=1e-9)
    # 60 → 30 fps: every other frame, exactly
    r2 = resample_session(_session(f / 60.0, f**2), 30.0)
    np.testing.assert_array_equal(r2.psi, f[::2] ** 2)


def test_upsampling_30_to_90_fps_adds_two_samples_per_period() -> None:
    # psi = 0, 3, 6 at 30 fps → 0, 1, 2, …, 6 at 90 fps (w = 1/3, 2/3 between samples)
    r = resample_session(_session(np.arange(3) / 30.0, [0.0, 3.0, 6.0]), 90.0)
    np.testing.assert_allclose(r.psi, np.arange(7.0), rtol=0, atol=1e-12)
    assert r.meta["resampled_from_fps"] == pytest.approx(30.0)


def test_a_single_frame_session_stays_one_frame() -> None:
    r = resample_session(_session([2.0], [0.5]), 60.0)
    assert len(r) == 1 and r.t[0] == 2.0 and r.psi[0] == 0.5


@pytest.mark.parametrize("fps", [0.0, -30.0, float("nan"), float("inf")])
def test_a_bad_frame_rate_is_refused(fps: float) -> None:
    with pytest.raises(ValueError, match="fps"):
        resample_session(_at(30.0, 5, "a"), fps)


def test_resample_dataset_resamples_every_session_and_sets_fps() -> None:
    ds = Dataset(name="d", fps=30.0, sessions=(_at(30.0, 7, "a"), _at(30.0, 5, "b")), meta={"seed": 3})
    new = resample_dataset(ds, 15.0)
    assert new.fps == 15.0 and new.name == "d"
    assert [s.name for s in new] == ["a", "b"]
    # 7 frames (0.2 s) at 15 fps: t' = 0, 1/15, 2/15, 3/15 → 4; 5 frames (0.133 s): 0, 1/15, 2/15 → 3
    assert [len(s) for s in new] == [4, 3]
    assert new.meta == {"seed": 3, "resampled_from_fps": 30.0}


# -- command line --------------------------------------------------------------------------------
def test_cli_round_trip_of_a_csv_session(tmp_path: Path, capsys) -> None:
    frames = np.array([0, 1, 2, 3, 7, 8, 9])
    s = _session(frames / 30.0, frames * 0.01, name="take", psi_vis=frames * 0.01, object="sphere")
    src = tmp_path / "take.csv"
    s.to_csv(src, comments=["recorded on the bench"])
    out = tmp_path / "take60.csv"
    assert main(["resample", str(src), "--fps", "60", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    # 0 … 9/30 at 60 fps: 19 frames; new frames 7 … 13 (7/60 … 13/60) lie inside the 3/30 … 7/30 gap
    assert "7 -> 19 frames" in printed and "7 new frames fall in gaps" in printed
    back = load_session(out)
    assert back.object == "sphere" and len(back) == 19
    np.testing.assert_allclose(back.t, np.arange(19) / 60.0, rtol=0, atol=1e-15)
    want = np.r_[np.arange(7) * 0.005, np.full(7, NAN), 0.07 + np.arange(5) * 0.005]  # 0.01 per 1/30 s
    np.testing.assert_allclose(back.psi, want, rtol=0, atol=1e-12)
    np.testing.assert_allclose(back.psi_vis, want, rtol=0, atol=1e-12)
    assert back.meta["comments"][0] == "recorded on the bench"
    assert "resample" in back.meta["comments"][1]


def test_cli_round_trip_of_a_dataset_folder(tmp_path: Path, capsys) -> None:
    f = np.arange(9.0)
    a = _session(f / 30.0, f, name="a", q_arh=np.tile(f[:, None], (1, 16)))
    b = _session(f[:5] / 30.0, f[:5] * 2, name="b")
    save_dataset([a, b], tmp_path / "ds", name="bench", fps=30.0)
    assert main(["resample", str(tmp_path / "ds"), "--fps", "15", "--out", str(tmp_path / "ds15")]) == 0
    assert "14 -> 8 frames" in capsys.readouterr().out  # 9 → 5 and 5 → 3: every other frame
    ds = load_dataset(tmp_path / "ds15")
    assert ds.fps == 15.0 and ds.name == "bench"
    assert [s.name for s in ds] == ["a", "b"]
    np.testing.assert_array_equal(ds["a"].psi, [0.0, 2.0, 4.0, 6.0, 8.0])
    np.testing.assert_array_equal(ds["a"].q_arh[:, 0], [0.0, 2.0, 4.0, 6.0, 8.0])
    np.testing.assert_array_equal(ds["b"].psi, [0.0, 4.0, 8.0])
    manifest = json.loads((tmp_path / "ds15" / "dataset.json").read_text())
    assert manifest["sessions"][0]["resampled_from_fps"] == pytest.approx(30.0)


def test_cli_npz_session_writes_npz(tmp_path: Path) -> None:
    _at(30.0, 7, "n").to_npz(tmp_path / "n.npz")
    assert main(["resample", str(tmp_path / "n.npz"), "--fps", "15", "--out", str(tmp_path / "m.npz")]) == 0
    assert len(load_session(tmp_path / "m.npz")) == 4


@pytest.mark.parametrize(
    ("out", "fps", "needle"),
    [
        ("b.npz", "60", "must be a .csv file"),  # another kind of file than the input
        ("a.csv", "60", "exists"),  # the input itself, without --force
        ("b.csv", "0", "--fps"),
        ("b.csv", "nan", "--fps"),
    ],
)
def test_cli_user_errors_exit_2_with_one_line(tmp_path: Path, capsys, out: str, fps: str, needle: str) -> None:
    _at(30.0, 5, "a").to_csv(tmp_path / "a.csv")
    assert main(["resample", str(tmp_path / "a.csv"), "--fps", fps, "--out", str(tmp_path / out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("teleop-intent: error: ") and needle in err, err


def test_cli_refuses_a_non_empty_output_folder(tmp_path: Path, capsys) -> None:
    save_dataset([_at(30.0, 5, "a")], tmp_path / "ds")
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "x").write_text("x")
    assert main(["resample", str(tmp_path / "ds"), "--fps", "15", "--out", str(tmp_path / "taken")]) == 2
    assert "--force" in capsys.readouterr().err
    assert (tmp_path / "taken" / "x").exists()


# -- one frame rate per run ----------------------------------------------------------------------
def test_mixed_frame_rates_are_refused_naming_both_rates_and_the_sessions() -> None:
    train = [_at(30.0, 20, f"train{k}") for k in range(5)]
    test = [_at(60.0, 20, "fast")]
    with pytest.raises(FrameRateError) as info:
        check_frame_rates({"DATASET": train, "--test TEST": test}, {"DATASET": 30.0, "--test TEST": 60.0})
    msg = str(info.value)
    assert "30 fps" in msg and "60 fps" in msg
    assert "train0" in msg and "fast" in msg and "and 2 more" in msg  # the first few of five
    assert "teleop-intent resample DATASET|SESSION --fps F --out OUT" in msg
    assert isinstance(info.value, ValueError)


def test_a_declared_rate_that_disagrees_with_the_sessions_is_refused() -> None:
    with pytest.raises(FrameRateError, match=r"30 fps \(DATASET: dataset.json\).*60 fps"):
        check_frame_rates({"DATASET": [_at(60.0, 10, "a")]}, {"DATASET": 30.0})


@pytest.mark.parametrize(("other", "ok"), [(30.15, True), (29.85, True), (30.6, False), (29.4, False)])
def test_the_tolerance_is_one_percent(other: float, ok: bool) -> None:
    # 30.15 and 29.85 are 0.5 % off 30; 30.6 and 29.4 are 2 % off
    groups = {"DATASET": [_at(30.0, 10, "a")], "--test TEST": [_at(other, 10, "b")]}
    if ok:
        assert check_frame_rates(groups, {"DATASET": 30.0}) == 30.0  # the declared rate
        assert check_frame_rates(groups) == pytest.approx((30.0 + other) / 2)  # the median of two
    else:
        with pytest.raises(FrameRateError, match="within 1 %"):
            check_frame_rates(groups, {"DATASET": 30.0})


def test_single_frame_sessions_are_ignored() -> None:
    lone = _session([0.0], [0.0], name="lone")
    assert check_frame_rates({"DATASET": [_at(30.0, 10, "a"), lone]}) == pytest.approx(30.0)
    with pytest.raises(FrameRateError, match="no frame rate"):
        check_frame_rates({"DATASET": [lone]})


def test_a_resampled_dataset_passes_the_check() -> None:
    fast = Dataset(name="t", fps=60.0, sessions=(_at(60.0, 30, "fast"),))
    slow = Dataset(name="d", fps=30.0, sessions=(_at(30.0, 30, "slow"),))
    with pytest.raises(FrameRateError):
        check_frame_rates({"DATASET": slow.sessions, "--test TEST": fast.sessions})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fixed = resample_dataset(fast, 30.0)
    rate = check_frame_rates(
        {"DATASET": slow.sessions, "--test TEST": fixed.sessions}, {"DATASET": slow.fps, "--test TEST": fixed.fps}
    )
    assert rate == 30.0
