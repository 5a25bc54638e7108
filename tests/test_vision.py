"""The ArUco pipeline (estimators.vision): real OpenCV rendering and detection, no mocks.

Angles are checked against frames drawn two ways: by a few lines of OpenCV here (independent of
the world's camera) and by the synthetic world's camera (clean, blurred, occluded).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from estimators.vision import (
    ArucoAngleEstimator,
    CameraCalibration,
    DetectorConfig,
    VisionError,
    aruco_dictionary_names,
    edge_angle,
    smooth_runs,
    unwrap_finite,
)
from evaluation.synthetic.camera import Camera, draw_effects
from evaluation.synthetic.config import CameraConfig, WorldConfig

DICT = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)


def plain_frame(
    markers: dict[int, tuple[float, float, float]],
    size: int = 70,
    shape: tuple[int, int] = (480, 640),
    noise: float = 2.0,
    seed: int = 0,
) -> np.ndarray:
    """A grey frame with markers ``id: (u, v, angle_deg)``, drawn with cv2 directly: rotated
    counter-clockwise as seen by ``angle_deg`` (cv2.getRotationMatrix2D's convention)."""
    rng = np.random.default_rng(seed)
    img = np.full(shape, 100.0, np.float32)
    for mid, (u, v, deg) in markers.items():
        m = cv2.aruco.generateImageMarker(DICT, mid, 6 * 20, borderBits=1)
        m = cv2.copyMakeBorder(m, 20, 20, 20, 20, cv2.BORDER_CONSTANT, value=255).astype(np.float32)
        T = m.shape[0]
        M = cv2.getRotationMatrix2D((T / 2, T / 2), deg, size / 120.0)
        M[:, 2] += (u - T / 2, v - T / 2)
        cover = cv2.warpAffine(np.ones_like(m), M, (shape[1], shape[0]))
        tex = cv2.warpAffine(m, M, (shape[1], shape[0]))
        img = img * (1 - cover) + (30 + 0.75 * tex) * cover
    img = cv2.GaussianBlur(img, (0, 0), 0.7) + rng.normal(0, noise, shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def wrap_deg(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


# -- one frame ------------------------------------------------------------------------------------
@pytest.mark.parametrize("deg", [-170.0, -91.0, -33.3, 0.0, 12.5, 47.0, 135.0, 179.0])
def test_marker_rotated_by_a_known_angle_reads_back(deg: float) -> None:
    frame = plain_frame({1: (400, 220, deg), 0: (180, 300, 0.0)})
    single = ArucoAngleEstimator(object_id=1)
    relative = ArucoAngleEstimator(object_id=1, reference_id=0)
    assert abs(wrap_deg(math.degrees(single.angle(frame)) - deg)) < 0.5
    assert abs(wrap_deg(math.degrees(relative.angle(frame)) - deg)) < 0.5


def test_relative_angle_cancels_a_rolled_camera() -> None:
    # both markers turned by the same 25°: relative angle unchanged, absolute one moves by 25°
    a = plain_frame({1: (400, 220, 30.0), 0: (180, 300, 0.0)})
    b = plain_frame({1: (400, 220, 55.0), 0: (180, 300, 25.0)}, seed=1)
    rel = ArucoAngleEstimator(object_id=1, reference_id=0)
    one = ArucoAngleEstimator(object_id=1)
    assert abs(math.degrees(rel.angle(a) - rel.angle(b))) < 0.5
    assert abs(math.degrees(one.angle(b) - one.angle(a)) - 25.0) < 0.5


def test_world_camera_frame_reads_back_within_half_a_degree() -> None:
    cam_cfg = CameraConfig()
    cam = Camera(cam_cfg, WorldConfig().objects[0], np.random.default_rng(3))
    est = ArucoAngleEstimator(cam_cfg.dictionary, cam_cfg.object_marker_id, cam_cfg.hand_marker_id)
    psi = np.radians([-62.0, -20.0, 0.0, 7.5, 33.0, 61.0])
    got = np.array([est.angle(cam.render([p])) for p in psi])
    assert np.all(np.abs(np.degrees(got - psi)) < 0.5)
    # without the reference the marker's angle includes how the hand marker is stuck on
    alone = ArucoAngleEstimator(cam_cfg.dictionary, cam_cfg.object_marker_id)
    expected = math.degrees(0.2) + cam_cfg.hand_marker_angle_deg
    assert abs(math.degrees(alone.angle(cam.render([0.2]))) - expected) < 0.5


def test_error_on_clean_frames_is_small_and_grows_with_motion_blur() -> None:
    cam_cfg = CameraConfig()
    cam = Camera(cam_cfg, WorldConfig().objects[2], np.random.default_rng(5))
    est = ArucoAngleEstimator(cam_cfg.dictionary, cam_cfg.object_marker_id, cam_cfg.hand_marker_id)
    psi = np.random.default_rng(6).uniform(-1.0, 1.0, 40)

    def error(arc_deg: float) -> tuple[float, float]:
        errs = []
        for p in psi:  # blur: the marker averaged over an arc, as over one exposure
            steps = max(1, int(arc_deg / 0.5) + 1)
            sub = p + np.radians(np.linspace(-arc_deg / 2, arc_deg / 2, steps))
            errs.append(est.angle(cam.render(sub)) - p)
        e = np.degrees(np.array(errs))
        return float(np.nanmean(np.abs(e))), float(np.mean(np.isnan(e)))

    clean, blur_mid, blur_big = error(0.0), error(10.0), error(20.0)
    assert clean[0] < 0.5 and clean[1] == 0.0
    assert blur_mid[0] > clean[0]
    assert blur_big[0] > blur_mid[0]


def test_nan_rate_rises_with_occlusion() -> None:
    base = WorldConfig().quick().camera
    n, fps = 240, 30.0
    rates = []
    for rate in (0.0, 0.3, 1.2):
        cfg = dataclasses.replace(base, occlusion_rate_hz=rate)
        cam = Camera(cfg, WorldConfig().objects[0], np.random.default_rng(1))
        fx = draw_effects(
            cfg, n, fps, np.random.default_rng(2), cam.hand_uv, np.tile(cam.object_uv, (n, 1))
        )
        est = ArucoAngleEstimator(cfg.dictionary, cfg.object_marker_id, cfg.hand_marker_id)
        psi = 0.4 * np.sin(np.arange(n) / fps)
        vis = est.angles(cam.render([p], None, fx, k) for k, p in enumerate(psi))
        rates.append(float(np.mean(np.isnan(vis))))
    assert rates[0] == 0.0
    assert rates[0] < rates[1] < rates[2]


def test_a_frame_without_the_marker_is_nan_not_an_error() -> None:
    est = ArucoAngleEstimator(object_id=1, reference_id=0)
    assert math.isnan(est.angle(np.full((240, 320), 128, np.uint8)))
    only_ref = plain_frame({0: (160, 120, 0.0)}, shape=(240, 320))
    assert math.isnan(est.angle(only_ref))
    only_obj = plain_frame({1: (160, 120, 10.0)}, shape=(240, 320))
    assert math.isnan(est.angle(only_obj))  # the reference is missing
    assert abs(math.degrees(ArucoAngleEstimator(object_id=1).angle(only_obj)) - 10.0) < 0.5
    bgr = cv2.cvtColor(only_obj, cv2.COLOR_GRAY2BGR)
    single = ArucoAngleEstimator(object_id=1)
    assert single.angle(bgr) == pytest.approx(single.angle(only_obj))
    with pytest.raises(ValueError, match="uint8"):
        est.angle(np.zeros((10, 10), np.float32))


def test_tracking_a_sequence_gives_the_whole_frame_answer() -> None:
    cam_cfg = CameraConfig()
    cam = Camera(cam_cfg, WorldConfig().objects[1], np.random.default_rng(8))
    est = ArucoAngleEstimator(cam_cfg.dictionary, cam_cfg.object_marker_id, cam_cfg.hand_marker_id)
    psi = np.linspace(-0.8, 0.9, 30)
    frames = [cam.render([p], cam.object_uv + (2.0 * k, -1.0 * k)) for k, p in enumerate(psi)]
    tracked = est.angles(frames)
    whole = unwrap_finite([est.angle(f) for f in frames])
    assert np.all(np.isfinite(tracked))
    np.testing.assert_allclose(tracked, whole, atol=np.radians(1e-3))


# -- errors ----------------------------------------------------------------------------------------
def test_unknown_dictionary_is_an_error_listing_the_valid_names() -> None:
    with pytest.raises(VisionError) as exc:
        ArucoAngleEstimator("DICT_4X4_51")
    msg = str(exc.value)
    assert "DICT_4X4_51" in msg and "DICT_4X4_50" in msg and "DICT_ARUCO_ORIGINAL" in msg
    assert set(aruco_dictionary_names()) >= {"DICT_4X4_50", "DICT_6X6_250", "DICT_APRILTAG_36h11"}


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"object_id": 50}, "0..49"),
        ({"object_id": -1}, "0..49"),
        ({"object_id": 1, "reference_id": 1}, "both 1"),
        ({"object_id": 1.5}, "marker id"),
    ],
)
def test_bad_marker_ids_are_errors(kwargs, match) -> None:
    with pytest.raises(VisionError, match=match):
        ArucoAngleEstimator("DICT_4X4_50", **kwargs)


def test_a_video_that_cannot_be_opened_is_an_error(tmp_path: Path) -> None:
    est = ArucoAngleEstimator()
    with pytest.raises(VisionError, match="no such video file"):
        est.video(tmp_path / "missing.mp4")
    fake = tmp_path / "fake.mp4"
    fake.write_text("not a video at all\n")
    with pytest.raises(VisionError, match="cannot open"):
        est.video(fake)


def write_video(
    path: Path, frames: list[np.ndarray], fourcc: str = "MJPG", fps: float = 30.0
) -> Path:
    h, w = frames[0].shape
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h), isColor=False)
    assert vw.isOpened()
    for f in frames:
        vw.write(f)
    vw.release()
    return path


def test_a_marker_missing_from_the_whole_video_is_an_error(tmp_path: Path) -> None:
    frames = [
        plain_frame({0: (160, 120, 5.0 * k), 3: (250, 120, 0.0)}, shape=(240, 320), seed=k)
        for k in range(6)
    ]
    video = write_video(tmp_path / "ref_only.avi", frames)
    missing = r"object marker \(id 1 .*none of the 6 frames; ids seen: \[0, 3\]"
    with pytest.raises(VisionError, match=missing):
        ArucoAngleEstimator(object_id=1, reference_id=0).video(video)
    with pytest.raises(VisionError, match=r"reference marker \(id 7 .*ids seen: \[0, 3\]"):
        ArucoAngleEstimator(object_id=0, reference_id=7).video(video)


def test_video_angles_are_unwrapped_and_nan_where_unseen(tmp_path: Path) -> None:
    degs = np.arange(0, 400, 20.0)  # more than a full turn
    frames = [plain_frame({1: (160, 120, d)}, shape=(240, 320), seed=k) for k, d in enumerate(degs)]
    frames[5] = np.full((240, 320), 100, np.uint8)  # a frame without the marker
    video = write_video(tmp_path / "turn.avi", frames, fps=25.0)
    t, psi = ArucoAngleEstimator(object_id=1).video(video)
    np.testing.assert_allclose(t, np.arange(len(degs)) / 25.0, atol=1e-6)
    assert np.isnan(psi[5]) and np.isfinite(np.delete(psi, 5)).all()
    ok = np.isfinite(psi)
    np.testing.assert_allclose(np.degrees(psi[ok]), degs[ok], atol=1.0)  # MJPG: a little lossy


# -- calibration -----------------------------------------------------------------------------------
def test_calibration_file_round_trip_and_errors(tmp_path: Path) -> None:
    K = np.array([[610.0, 0, 318.0], [0, 605.0, 242.0], [0, 0, 1]])
    cal = CameraCalibration(K, np.array([-0.3, 0.1, 0.001, -0.002, 0.0]))
    for name in ("cam.yml", "cam.xml"):
        back = CameraCalibration.from_file(cal.to_file(tmp_path / name))
        np.testing.assert_allclose(back.camera_matrix, K)
        np.testing.assert_allclose(back.distortion, cal.distortion)
    (tmp_path / "other.yml").write_text("%YAML:1.0\nK: 3\n")
    with pytest.raises(VisionError, match="no 'camera_matrix'"):
        CameraCalibration.from_file(tmp_path / "other.yml")
    (tmp_path / "broken.yml").write_text("camera_matrix: [1, 2\n")
    with pytest.raises(VisionError, match="not a readable OpenCV"):
        CameraCalibration.from_file(tmp_path / "broken.yml")
    with pytest.raises(VisionError, match="not found"):
        ArucoAngleEstimator(calibration=tmp_path / "nope.yml")
    with pytest.raises(VisionError, match="distortion"):
        CameraCalibration(K, np.zeros(3))


def test_calibration_undistorts_the_corners(tmp_path: Path) -> None:
    # an ideal frame with a marker near the corner, then warped through strong barrel distortion
    K = np.array([[500.0, 0, 320.0], [0, 500.0, 240.0], [0, 0, 1]])
    dist = np.array([-0.35, 0.12, 0.0, 0.0, 0.0])
    H, W = 480, 640
    deg = 20.0
    ideal = plain_frame({1: (540, 400, deg)}, size=80, noise=0.0)
    # distorted pixel (x, y) shows the ideal pixel undistortPoints((x, y))
    xs, ys = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    pts = np.stack([xs.ravel(), ys.ravel()], axis=1).reshape(-1, 1, 2)
    src = cv2.undistortPoints(pts, K, dist, P=K).reshape(H, W, 2).astype(np.float32)
    distorted = cv2.remap(ideal, src[..., 0], src[..., 1], cv2.INTER_LINEAR, borderValue=100)
    cal_file = CameraCalibration(K, dist).to_file(tmp_path / "cal.yml")
    raw = math.degrees(ArucoAngleEstimator(object_id=1).angle(distorted))
    fixed = math.degrees(ArucoAngleEstimator(object_id=1, calibration=cal_file).angle(distorted))
    assert abs(raw - deg) > 1.0  # the lens bends the marker's edge …
    assert abs(fixed - deg) < 0.5  # … and undistorting the corners takes it out


# -- helpers ---------------------------------------------------------------------------------------
def test_edge_angle_convention() -> None:
    square = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], float)  # upright, y down
    assert edge_angle(square) == 0.0
    turned = np.array(
        [[0, 0], [7.07, -7.07], [14.14, 0], [7.07, 7.07]]
    )  # 45° counter-clockwise as seen
    assert math.degrees(edge_angle(turned)) == pytest.approx(45.0, abs=0.01)
    with pytest.raises(ValueError, match="edge"):
        DetectorConfig(edge=(1, 1))


def test_unwrap_finite_keeps_gaps() -> None:
    a = np.array([3.0, np.nan, -3.1, -3.0, np.nan])
    out = unwrap_finite(a)
    assert np.isnan(out[1]) and np.isnan(out[4])
    assert out[2] == pytest.approx(-3.1 + 2 * math.pi)
    assert out[3] == pytest.approx(-3.0 + 2 * math.pi)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.one_of(st.floats(-10, 10, allow_nan=False), st.just(float("nan"))),
        min_size=1,
        max_size=40,
    ),
    st.sampled_from([1, 3, 5, 7]),
)
def test_smoothing_never_fills_or_crosses_a_gap(values: list[float], window: int) -> None:
    x = np.array(values)
    y = smooth_runs(x, window)
    assert np.array_equal(np.isnan(x), np.isnan(y))
    ok = np.isfinite(x)
    edges = np.flatnonzero(np.diff(np.r_[0, ok.astype(int), 0]))
    for start, stop in zip(edges[::2], edges[1::2]):  # each run: its values only, ends kept
        seg = x[start:stop]
        assert np.all(y[start:stop] >= seg.min() - 1e-9)
        assert np.all(y[start:stop] <= seg.max() + 1e-9)
        assert y[start] == pytest.approx(seg[0]) and y[stop - 1] == pytest.approx(seg[-1])
    assert np.allclose(smooth_runs(np.full(9, 2.5), window), 2.5)
    with pytest.raises(ValueError, match="odd"):
        smooth_runs(x, 4)
