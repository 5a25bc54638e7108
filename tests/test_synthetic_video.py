"""The world's camera video, read back by ``teleop-intent extract-video``, and the CLI's errors."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest

from evaluation import load_dataset, load_session
from evaluation.cli import main
from evaluation.synthetic import WorldConfig, simulate_dataset


def small_world() -> WorldConfig:
    """One object, one 4 s session (and a short mapping one), a 480×360 camera."""
    base = WorldConfig()
    return dataclasses.replace(
        base, objects=base.objects[1:2], task_sessions_per_object=1, task_duration_s=4.0,
        mapping_sessions=1, mapping_duration_s=2.0, camera=base.camera.scaled(0.75),
    )


@pytest.fixture(scope="module")
def lossless(tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("video") / "ds"
    simulate_dataset(small_world(), seed=11, out=out, video="ffv1", workers=1, progress=False)
    return out


def test_world_video_read_back_by_extract_video_gives_the_recorded_psi_vis(
    lossless: Path, tmp_path: Path
) -> None:
    ds = load_dataset(lossless)
    s = ds.where(kind="task")[0]
    video = lossless / s.meta["video"]
    assert video.is_file()
    csv = tmp_path / "read.csv"
    argv = ["extract-video", str(video), "--out", str(csv), "--reference-id", "0"]
    assert main([*argv, "--object", s.object]) == 0
    back = load_session(csv)
    assert len(back) == len(s)
    np.testing.assert_allclose(back.t, s.t, atol=1e-6)
    # the same pixels and the same code: the same angles, NaN in the same frames
    assert np.array_equal(np.isnan(back.psi_vis), np.isnan(s.psi_vis))
    np.testing.assert_allclose(back.psi_vis, s.psi_vis, atol=1e-9, equal_nan=True)
    # psi: lightly smoothed psi_vis, NaN exactly where psi_vis is (no interpolation across gaps)
    assert np.array_equal(np.isnan(back.psi), np.isnan(back.psi_vis))
    ok = np.isfinite(back.psi)
    assert np.max(np.abs(back.psi[ok] - back.psi_vis[ok])) < np.radians(3.0)
    assert back.object == s.object
    comments = " ".join(back.meta["comments"])
    assert "never interpolated across a gap" in comments
    assert "moving average of 5 frames" in comments


def test_mjpg_video_reads_back_close_to_the_recorded_psi_vis(tmp_path: Path) -> None:
    out = tmp_path / "ds"
    simulate_dataset(small_world(), seed=11, out=out, video=True, workers=1, progress=False)
    s = load_dataset(out).where(kind="task")[0]
    assert s.meta["video"].endswith(".avi")
    csv = tmp_path / "mjpg.csv"
    video = out / s.meta["video"]
    assert main(["extract-video", str(video), "--out", str(csv), "--reference-id", "0"]) == 0
    back = load_session(csv)
    both = np.isfinite(back.psi_vis) & np.isfinite(s.psi_vis)
    assert np.mean(np.isnan(back.psi_vis) == np.isnan(s.psi_vis)) > 0.95
    difference = np.abs(np.degrees(back.psi_vis[both] - s.psi_vis[both]))
    assert np.median(difference) < 0.2  # JPEG is lossy


def test_extract_video_user_errors_exit_2_with_one_line(
    lossless: Path, tmp_path: Path, capsys
) -> None:
    video = next((lossless / "videos").glob("*.avi"))
    csv = tmp_path / "x.csv"
    run = ["extract-video", str(video), "--out", str(csv)]
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"\x00\x01 not a video")
    cases = [
        (["extract-video", str(tmp_path / "none.mp4"), "--out", str(csv)], "no such video file"),
        (["extract-video", str(bad), "--out", str(csv)], "cannot open"),
        ([*run, "--dictionary", "DICT_9X9_1"], "valid names: DICT_4X4_100"),
        ([*run, "--object-id", "9"], "ids seen: [0, 1]"),
        ([*run, "--reference-id", "5"], "reference marker (id 5"),
        ([*run, "--smooth", "4"], "odd number"),
        (["extract-video", str(video), "--out", str(tmp_path / "x.txt")], "must be a .csv"),
    ]
    for argv, expected in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and expected in err, (argv, err)
    assert not csv.exists()
    # an existing output needs --force
    csv.write_text("keep me\n")
    assert main(["extract-video", str(video), "--out", str(csv), "--reference-id", "0"]) == 2
    assert "exists" in capsys.readouterr().err and csv.read_text() == "keep me\n"


def test_simulate_refuses_a_non_empty_folder(tmp_path: Path, capsys) -> None:
    out = tmp_path / "taken"
    out.mkdir()
    (out / "notes.txt").write_text("mine\n")
    assert main(["simulate", str(out), "--quick"]) == 2
    assert "exists and is not empty" in capsys.readouterr().err
    assert (out / "notes.txt").read_text() == "mine\n"
    assert main(["simulate", str(tmp_path / "w"), "--quick", "--workers", "0"]) == 2


def test_single_marker_video_without_reference(tmp_path: Path) -> None:
    # a recording with one marker only: the angle is taken against the image's x axis
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    m = cv2.copyMakeBorder(cv2.aruco.generateImageMarker(dictionary, 4, 120), 20, 20, 20, 20,
                           cv2.BORDER_CONSTANT, value=255)
    path = tmp_path / "one.avi"
    vw = cv2.VideoWriter(
        str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (320, 240), isColor=False
    )
    degs = np.linspace(-30, 30, 12)
    for d in degs:
        M = cv2.getRotationMatrix2D((80, 80), float(d), 0.5)
        M[:, 2] += (160 - 80, 120 - 80)
        vw.write(cv2.warpAffine(m, M, (320, 240), borderValue=110))
    vw.release()
    csv = tmp_path / "one.csv"
    argv = ["extract-video", str(path), "--out", str(csv), "--object-id", "4", "--smooth", "1"]
    assert main(argv) == 0
    s = load_session(csv)
    np.testing.assert_allclose(np.degrees(s.psi_vis), degs, atol=1.0)
    np.testing.assert_array_equal(s.psi, s.psi_vis)  # --smooth 1: psi is psi_vis
