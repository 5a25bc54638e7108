"""ψ from camera frames: two ArUco markers found by OpenCV, and the angle between their edges.

The paper measures the object's rotation about the viewing axis from two ArUco markers, one
fixed on the robot hand and one on the held object: the angle between the vectors that join two
corners of each marker. This module is the one implementation of that angle in the project. The
synthetic world (``evaluation.synthetic``) calls it on the frames it renders and
``teleop-intent extract-video`` calls it on a user's recording, so both measure ψ_vis the same way.

Conventions
-----------
* An angle is the direction of a marker's edge from corner ``edge[0]`` to corner ``edge[1]``
  (OpenCV's corner order: 0 top-left, 1 top-right, 2 bottom-right, 3 bottom-left, in the
  marker's own frame), measured in the image with the y axis pointing *up*: positive is
  counter-clockwise as the viewer sees the picture. An upright marker reads 0.
* With ``reference_id`` the angle is that of the object marker minus that of the reference
  marker (the paper's hand marker), so a camera that rolls moves neither; without it the angle
  is relative to the image's x axis (one marker, as many recordings have).
* A frame in which a needed marker is not found gives NaN, never an exception. Angles of a
  sequence are unwrapped over the frames where they are finite (no 2π jumps); a gap is never
  filled in.

Speed: the detector runs two adaptive-threshold passes (windows of 5 and 15 px) instead of
OpenCV's three, with sub-pixel corners, and a sequence is searched near the markers of the
previous frame first; ``benchmarks/bench_vision.py`` measures the frame rate (the target is at
least 200 frames/s at 640×480 on one core).
"""

from __future__ import annotations

import enum
import math
import os
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "MAX_VIDEO_FRAMES",
    "ArucoAngleEstimator",
    "CameraCalibration",
    "CornerRefinement",
    "DetectorConfig",
    "VideoAngles",
    "VideoReadWarning",
    "VideoReader",
    "VisionError",
    "aruco_dictionary_names",
    "edge_angle",
    "smooth_runs",
    "unwrap_finite",
]


#: The most frames read from one video (about 93 hours at 30 fps): a reader that never reports
#: an end stops there, with a ``VideoReadWarning``.
MAX_VIDEO_FRAMES = 10_000_000


class VisionError(ValueError):
    """A video, dictionary, marker id or calibration file that cannot be used (a user error)."""


class VideoReadWarning(UserWarning):
    """A video was not read to its end (it ended before the frames its container declares, a
    frame could not be decoded or used, or ``max_frames`` was reached): the frames read so far
    are kept, and the message says how many there are and why reading stopped."""


class CornerRefinement(str, enum.Enum):
    """OpenCV's corner refinement methods (``cv2.aruco.CORNER_REFINE_*``)."""

    NONE = "none"
    SUBPIX = "subpix"
    CONTOUR = "contour"
    APRILTAG = "apriltag"


def _cv2():
    import cv2  # imported on use: `import estimators` stays light

    return cv2


def aruco_dictionary_names() -> tuple[str, ...]:
    """The names of OpenCV's predefined ArUco dictionaries (``DICT_4X4_50`` …), sorted."""
    aruco = _cv2().aruco
    return tuple(sorted(n for n in dir(aruco) if n.startswith("DICT_")))


@dataclass(frozen=True)
class DetectorConfig:
    """Parameters of OpenCV's ArUco detector that this module sets (all others: OpenCV's).

    Attributes
    ----------
    window_min, window_max, window_step : int
        Adaptive-threshold window sizes in px, ``window_min, window_min + window_step, …`` up to
        ``window_max``. Default 5 and 15: two thresholding passes. Over markers of 16–300 px
        with varied contrast, light gradients, noise and blur they found as many markers as
        OpenCV's default three passes (3, 13, 23) in about 70 % of the time; one window missed
        the smallest and the largest. Widen the range for very unevenly lit markers.
    refinement : CornerRefinement
        Default sub-pixel refinement: without it corners snap to whole pixels and ψ_vis on a
        70 px marker scatters by about 0.5° RMS; with it, about 0.1°.
    subpix_window : int
        Half-size (px) of the sub-pixel search window. Default 5, OpenCV's default.
    min_perimeter_rate : float
        Smallest marker perimeter accepted, as a fraction of the image's larger side. Default
        0.03, OpenCV's default.
    edge : tuple of 2 int
        The two corners whose joining vector is a marker's direction. Default (0, 1): the top
        edge, so an upright marker reads 0.
    """

    window_min: int = 5  # px, first adaptive-threshold window
    window_max: int = 15  # px, last window
    window_step: int = 10  # px, two passes: 5 and 15
    refinement: CornerRefinement = CornerRefinement.SUBPIX  # sub-pixel corners: ~0.1° not ~0.5°
    subpix_window: int = 5  # px, OpenCV's default
    min_perimeter_rate: float = 0.03  # fraction of the larger image side, OpenCV's default
    edge: tuple[int, int] = (0, 1)  # top edge: an upright marker reads 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "refinement", CornerRefinement(self.refinement))
        if not (3 <= self.window_min <= self.window_max) or self.window_step < 1:
            raise ValueError(
                f"need 3 <= window_min <= window_max and window_step >= 1, got"
                f" {self.window_min}, {self.window_max}, {self.window_step}"
            )
        if self.subpix_window < 1:
            raise ValueError(f"subpix_window must be >= 1, got {self.subpix_window}")
        if not 0 < self.min_perimeter_rate < 4:
            raise ValueError(f"min_perimeter_rate must be in (0, 4), got {self.min_perimeter_rate}")
        e = tuple(int(i) for i in self.edge)
        if len(e) != 2 or e[0] == e[1] or not all(0 <= i <= 3 for i in e):
            raise ValueError(f"edge must be two different corner indices in 0..3, got {self.edge}")
        object.__setattr__(self, "edge", e)

    def parameters(self):
        """A ``cv2.aruco.DetectorParameters`` with these settings."""
        aruco = _cv2().aruco
        p = aruco.DetectorParameters()
        p.adaptiveThreshWinSizeMin = self.window_min
        p.adaptiveThreshWinSizeMax = self.window_max
        p.adaptiveThreshWinSizeStep = self.window_step
        p.cornerRefinementMethod = {
            CornerRefinement.NONE: aruco.CORNER_REFINE_NONE,
            CornerRefinement.SUBPIX: aruco.CORNER_REFINE_SUBPIX,
            CornerRefinement.CONTOUR: aruco.CORNER_REFINE_CONTOUR,
            CornerRefinement.APRILTAG: aruco.CORNER_REFINE_APRILTAG,
        }[self.refinement]
        p.cornerRefinementWinSize = self.subpix_window
        p.minMarkerPerimeterRate = self.min_perimeter_rate
        return p


@dataclass(frozen=True, eq=False)
class CameraCalibration:
    """A pinhole camera's intrinsics and lens distortion, as OpenCV's calibration writes them.

    Attributes
    ----------
    camera_matrix : ndarray, shape (3, 3)
        K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], px.
    distortion : ndarray, shape (k,)
        OpenCV distortion coefficients (k1, k2, p1, p2[, k3 …]), k in {4, 5, 8, 12, 14}.
    """

    camera_matrix: NDArray[np.float64]
    distortion: NDArray[np.float64]

    def __post_init__(self) -> None:
        K = np.asarray(self.camera_matrix, dtype=np.float64)
        d = np.asarray(self.distortion, dtype=np.float64).reshape(-1)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise VisionError(f"camera_matrix must be a finite 3x3 matrix with fx, fy > 0, got {K.tolist()}")
        if d.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(d)):
            raise VisionError(f"distortion_coefficients must hold 4, 5, 8, 12 or 14 finite numbers, got {d.size}")
        object.__setattr__(self, "camera_matrix", K)
        object.__setattr__(self, "distortion", d)

    @classmethod
    def from_file(cls, path: str | os.PathLike[str]) -> CameraCalibration:
        """Read ``camera_matrix`` and ``distortion_coefficients`` from an OpenCV YAML/XML file
        (the names OpenCV's calibration sample writes)."""
        cv2 = _cv2()
        path = Path(path)
        if not path.is_file():
            raise VisionError(f"{path}: calibration file not found")
        try:
            fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        except (cv2.error, SystemError) as exc:  # OpenCV 5 wraps a parse error in SystemError
            cause = getattr(exc, "err", None) or str(exc.__cause__ or exc).strip().splitlines()[-1]
            raise VisionError(f"{path}: not a readable OpenCV YAML/XML file ({cause})") from None
        try:
            if not fs.isOpened():
                raise VisionError(f"{path}: not an OpenCV YAML/XML file")
            keys = list(fs.root().keys())
            out = {}
            for name in ("camera_matrix", "distortion_coefficients"):
                node = fs.getNode(name)
                if node.empty():
                    raise VisionError(f"{path}: no {name!r} in the file (found {keys})")
                m = node.mat()
                if m is None:
                    raise VisionError(f"{path}: {name!r} is not a matrix")
                out[name] = m
        finally:
            fs.release()
        return cls(out["camera_matrix"], out["distortion_coefficients"])

    def to_file(self, path: str | os.PathLike[str]) -> Path:
        """Write the calibration as OpenCV YAML (``.yml``/``.yaml``) or XML (``.xml``)."""
        cv2 = _cv2()
        path = Path(path)
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
        fs.write("camera_matrix", self.camera_matrix)
        fs.write("distortion_coefficients", self.distortion.reshape(1, -1))
        fs.release()
        return path

    def undistort(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Pixel points (n, 2) of the distorted image → where an ideal pinhole camera with the
        same K would see them, (n, 2) px."""
        cv2 = _cv2()
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 1, 2)
        und = cv2.undistortPoints(pts, self.camera_matrix, self.distortion, P=self.camera_matrix)
        return und.reshape(-1, 2)


def edge_angle(corners: ArrayLike, edge: tuple[int, int] = (0, 1)) -> float:
    """Direction (rad) of a marker's edge from corner ``edge[0]`` to ``edge[1]``.

    Parameters
    ----------
    corners : array_like, shape (4, 2)
        The marker's corners in px (x right, y down), OpenCV's order.
    edge : tuple of 2 int
        The two corners.

    Returns
    -------
    float
        atan2(−Δy, Δx) in (−π, π]: counter-clockwise positive as the picture is seen.
    """
    c = np.asarray(corners, dtype=np.float64).reshape(4, 2)
    d = c[edge[1]] - c[edge[0]]
    return math.atan2(-d[1], d[0])


def _wrap(a: float) -> float:
    """Angle into (−π, π]."""
    return math.atan2(math.sin(a), math.cos(a))


def unwrap_finite(psi: ArrayLike) -> NDArray[np.float64]:
    """Unwrap angles (rad) over their finite entries; NaN entries stay NaN.

    Consecutive finite values (across any NaN gap between them) never differ by more than π,
    so a marker that turns through ±π does not jump by 2π. Nothing is filled in.
    """
    a = np.array(psi, dtype=np.float64).reshape(-1)
    ok = np.isfinite(a)
    if ok.any():
        a[ok] = np.unwrap(a[ok])
    return a


def smooth_runs(x: ArrayLike, window: int) -> NDArray[np.float64]:
    """Centred moving average of ``window`` frames within each run of finite values.

    NaN stays NaN and a gap is never bridged: a frame's average uses only the frames of its own
    run, the window shrinking symmetrically near a run's ends (so a run's first and last
    frames are kept as they are).

    Parameters
    ----------
    x : array_like, shape (N,)
    window : int
        Odd number of frames, >= 1 (1 returns a copy).
    """
    a = np.array(x, dtype=np.float64).reshape(-1)
    if window < 1 or window % 2 == 0:
        raise ValueError(f"window must be an odd number >= 1, got {window}")
    out = a.copy()
    if window == 1:
        return out
    h = window // 2
    ok = np.isfinite(a)
    # runs of finite values: [start, stop)
    edges = np.flatnonzero(np.diff(np.r_[0, ok.astype(np.int8), 0]))
    for start, stop in zip(edges[::2], edges[1::2]):
        seg = a[start:stop]
        c = np.r_[0.0, np.cumsum(seg)]  # prefix sums: mean over [i-k, i+k] in O(1)
        i = np.arange(stop - start)
        k = np.minimum(h, np.minimum(i, stop - start - 1 - i))  # symmetric half-width
        out[start:stop] = (c[i + k + 1] - c[i - k]) / (2 * k + 1)
    return out


@dataclass(frozen=True, eq=False)
class VideoAngles:
    """ψ_vis of every frame of a video, and what the scan saw.

    Attributes
    ----------
    t : ndarray, shape (N,)
        Frame times in s (from the container's time stamps when they increase, else n / fps).
    psi : ndarray, shape (N,)
        Unwrapped angle in rad, NaN where a needed marker was not found.
    fps : float
        The container's frame rate (0 if it gives none).
    ids_seen : tuple of int
        Every marker id of the dictionary found in at least one frame (a frame searched only
        near the tracked markers adds only those).
    object_frames, reference_frames : int
        Frames in which the object (reference) marker was found.
    problem : str or None
        Why the video was not read to its end (the ``VideoReadWarning`` given), None when it was.
    """

    t: NDArray[np.float64]
    psi: NDArray[np.float64]
    fps: float
    ids_seen: tuple[int, ...]
    object_frames: int
    reference_frames: int
    problem: str | None = None

    @property
    def detected_fraction(self) -> float:
        """Fraction of frames with a finite ψ_vis."""
        return float(np.mean(np.isfinite(self.psi))) if len(self.psi) else 0.0


class VideoReader:
    """The frames of a video file, in grey levels: what ``cv2.VideoCapture`` reads (mp4, avi …).

    Opening happens on construction, so a file that cannot be read fails at once. Iterating
    yields each frame as an (H, W) uint8 array and appends the container's time stamp of the
    frame (s) to ``times``.

    Reading stops, keeping the frames read so far, at the first frame that cannot be decoded,
    at a frame that is not an 8-bit grey/BGR/BGRA image of the first frame's size, after
    ``max_frames`` frames (a reader that never reports an end cannot loop forever), and at the
    end of the file. Stopping before the frame count the container declares, or for any of
    the other reasons, is a ``VideoReadWarning`` naming the file, how many frames were read and
    why (none if no frame at all was read: the caller then has nothing and raises).

    Parameters
    ----------
    path : path
    max_frames : int
        The most frames read. Default ``MAX_VIDEO_FRAMES``.

    Attributes
    ----------
    fps : float
        The container's frame rate (0 if it gives none).
    frame_count : int
        The number of frames the container declares (0 if it declares none).
    times : list of float
        Time stamps (s) of the frames read so far.
    problem : str or None
        How many frames were read and why reading stopped before the end, once it has; None
        otherwise.

    Raises
    ------
    VisionError
        If the file does not exist or OpenCV cannot open it as a video.
    """

    def __init__(self, path: str | os.PathLike[str], max_frames: int = MAX_VIDEO_FRAMES) -> None:
        cv2 = _cv2()
        self.path = Path(path)
        if not self.path.is_file():
            raise VisionError(f"{self.path}: no such video file")
        self._cap = cv2.VideoCapture(str(self.path))
        if not self._cap.isOpened():
            self._cap.release()
            raise VisionError(
                f"{self.path}: OpenCV cannot open this as a video (not a video, truncated or damaged,"
                " or a codec this OpenCV build cannot decode)"
            )
        if max_frames < 1:
            self._cap.release()
            raise ValueError(f"max_frames must be >= 1, got {max_frames}")
        self.max_frames = int(max_frames)
        fps = float(self._cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.fps = fps if math.isfinite(fps) and fps > 0 else 0.0
        count = float(self._cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0.0)
        self.frame_count = int(count) if math.isfinite(count) and 0 < count < 1e12 else 0
        self.times: list[float] = []
        self.problem: str | None = None

    def __iter__(self) -> Iterator[NDArray[np.uint8]]:
        cv2 = _cv2()
        first: tuple[int, ...] | None = None  # (H, W) of the first frame
        try:
            while True:
                n = len(self.times)
                if n >= self.max_frames:
                    self._stop(f"stopped at max_frames = {self.max_frames}")
                    break
                try:
                    ok, frame = self._cap.read()
                except cv2.error as exc:  # a decoder that throws instead of returning False
                    detail = (str(exc).strip().splitlines() or [type(exc).__name__])[-1]
                    self._stop(f"OpenCV failed on frame {n} ({detail})")
                    break
                if not ok or frame is None:
                    if n < self.frame_count:
                        self._stop(
                            f"frame {n} could not be decoded, of the {self.frame_count} the file declares:"
                            " the file ended early or is damaged (the last frame read may be incomplete)"
                        )
                    break
                gray, why = self._grey_frame(frame, first)
                if gray is None:
                    self._stop(f"frame {n} {why}")
                    break
                first = first or gray.shape
                self.times.append(float(self._cap.get(cv2.CAP_PROP_POS_MSEC)) / 1000.0)
                yield gray
        finally:
            self._cap.release()

    def _stop(self, reason: str) -> None:
        """Record (and, if frames were read, warn) why reading stops before the end."""
        n = len(self.times)
        self.problem = f"read {n} frame{'' if n == 1 else 's'}, then {reason}"
        if n:
            warnings.warn(f"{self.path}: {self.problem}; the frames read are kept", VideoReadWarning, stacklevel=3)

    @staticmethod
    def _grey_frame(frame: object, first: tuple[int, ...] | None) -> tuple[NDArray[np.uint8] | None, str]:
        """The frame in grey levels, or None and what is wrong with it."""
        if not isinstance(frame, np.ndarray):
            return None, f"is not an image (a {type(frame).__name__})"
        if frame.dtype != np.uint8:
            return None, f"has dtype {frame.dtype}, not uint8"
        if frame.size == 0 or not (frame.ndim == 2 or (frame.ndim == 3 and frame.shape[2] in (1, 3, 4))):
            return None, f"has shape {frame.shape}, not (H, W) or (H, W, 1/3/4)"
        if frame.ndim == 3:
            cv2 = _cv2()
            c = frame.shape[2]
            frame = (
                frame[:, :, 0] if c == 1 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY if c == 3 else cv2.COLOR_BGRA2GRAY)
            )
        if first is not None and frame.shape != first:
            return None, f"is {frame.shape[1]}x{frame.shape[0]} px, the frames before it {first[1]}x{first[0]}"
        return np.ascontiguousarray(frame), ""


@dataclass(eq=False)
class ArucoAngleEstimator:
    """ψ_vis (rad) of an object from an ArUco marker on it, optionally relative to another.

    Parameters
    ----------
    dictionary : str
        Name of an OpenCV predefined dictionary (``aruco_dictionary_names()``). Default
        ``DICT_4X4_50``: large cells, robust at small marker sizes.
    object_id : int
        The id of the marker on the object. Default 1 (the synthetic world's).
    reference_id : int or None
        The id of the reference marker (the paper's marker on the hand), or None to measure
        relative to the image's x axis.
    calibration : CameraCalibration, path or None
        Camera intrinsics and distortion (or an OpenCV YAML/XML file holding them); corners are
        undistorted before the angle is taken. None: corners used as detected.
    detector : DetectorConfig
        Detector settings.

    Examples
    --------
    >>> import numpy as np
    >>> est = ArucoAngleEstimator("DICT_4X4_50", object_id=1)
    >>> est.angle(np.full((120, 160), 128, np.uint8))      # no marker: NaN, not an error
    nan
    """

    dictionary: str = "DICT_4X4_50"
    object_id: int = 1
    reference_id: int | None = None
    calibration: CameraCalibration | str | os.PathLike[str] | None = None
    detector: DetectorConfig = field(default_factory=DetectorConfig)

    def __post_init__(self) -> None:
        cv2 = _cv2()
        names = aruco_dictionary_names()
        if not isinstance(self.dictionary, str) or self.dictionary not in names:
            raise VisionError(f"unknown ArUco dictionary {self.dictionary!r}; valid names: {', '.join(names)}")
        self._dict = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        n_ids = int(self._dict.bytesList.shape[0])
        for what, mid in (("object_id", self.object_id), ("reference_id", self.reference_id)):
            if mid is None and what == "reference_id":
                continue
            is_int = isinstance(mid, (int, np.integer)) and not isinstance(mid, bool)
            if not is_int or not 0 <= int(mid) < n_ids:
                raise VisionError(
                    f"{what} must be a marker id in 0..{n_ids - 1} of {self.dictionary}, got {mid!r}",
                )
        self.object_id = int(self.object_id)
        if self.reference_id is not None:
            self.reference_id = int(self.reference_id)
            if self.reference_id == self.object_id:
                raise VisionError(f"reference_id and object_id are both {self.object_id}")
        if self.calibration is not None and not isinstance(self.calibration, CameraCalibration):
            self.calibration = CameraCalibration.from_file(self.calibration)
        self._detector = cv2.aruco.ArucoDetector(self._dict, self.detector.parameters())
        # a second detector for windows of a frame: its perimeter limits are rescaled per window
        # so that they mean the same as in the whole frame (OpenCV's are relative to image size)
        self._roi_params = self.detector.parameters()
        self._roi_detector = cv2.aruco.ArucoDetector(self._dict, self._roi_params)

    # -- one frame ----------------------------------------------------------------------------
    def detect(self, frame: NDArray[np.uint8]) -> dict[int, NDArray[np.float64]]:
        """All markers of the dictionary in a frame.

        Parameters
        ----------
        frame : ndarray, shape (H, W) or (H, W, 3), uint8
            A grey-level or BGR image.

        Returns
        -------
        dict of int to ndarray, shape (4, 2)
            Corners (px, OpenCV's order) per marker id, undistorted when a calibration is set.
            An id seen twice keeps its first detection.
        """
        return self._undistorted(self._raw_detect(self._gray(frame)))

    def _raw_detect(self, gray: NDArray[np.uint8], full_side: int | None = None) -> dict[int, NDArray[np.float64]]:
        """Markers in ``gray`` (corners as detected); ``full_side``: when ``gray`` is a window
        of a frame, that frame's larger side."""
        if full_side is None:
            detector = self._detector
        else:
            k = full_side / max(gray.shape)
            self._roi_params.minMarkerPerimeterRate = self.detector.min_perimeter_rate * k
            self._roi_params.maxMarkerPerimeterRate = 4.0 * k  # OpenCV's default 4, rescaled
            self._roi_detector.setDetectorParameters(self._roi_params)
            detector = self._roi_detector
        corners, ids, _rejected = detector.detectMarkers(gray)
        out: dict[int, NDArray[np.float64]] = {}
        if ids is None:
            return out
        for c, i in zip(corners, ids.reshape(-1)):
            out.setdefault(int(i), np.asarray(c, dtype=np.float64).reshape(4, 2))
        return out

    def _undistorted(self, found: dict[int, NDArray[np.float64]]) -> dict[int, NDArray[np.float64]]:
        if self.calibration is None or not found:
            return found
        keys = list(found)
        und = self.calibration.undistort(np.concatenate([found[k] for k in keys]))  # (4n, 2)
        return {k: und[4 * j : 4 * j + 4] for j, k in enumerate(keys)}

    def angle(self, frame: NDArray[np.uint8]) -> float:
        """ψ_vis of one frame (rad, in (−π, π]); NaN where a needed marker is not found."""
        return self._angle_of(self.detect(frame))

    def _angle_of(self, found: dict[int, NDArray[np.float64]]) -> float:
        obj = found.get(self.object_id)
        if obj is None:
            return math.nan
        a = edge_angle(obj, self.detector.edge)
        if self.reference_id is None:
            return a
        ref = found.get(self.reference_id)
        if ref is None:
            return math.nan
        return _wrap(a - edge_angle(ref, self.detector.edge))

    # -- sequences ----------------------------------------------------------------------------
    def _track(self, frames: Iterable[NDArray[np.uint8]]) -> Iterator[tuple[float, dict[int, NDArray[np.float64]]]]:
        """(angle, markers found) per frame, searching near the last place of each needed marker.

        Once every needed marker has been found, the next frame is searched only in a window
        around each of them (the marker's box, widened by half its size and at least 32 px on
        every side); if a marker is not there, the whole frame is searched. The adaptive threshold
        and the corner refinement are local (windows of at most 15 and 11 px) and the size limits
        are rescaled to mean what they mean in the whole frame, so a marker found in a window
        has the same corners as in the whole frame.
        """
        needed = [self.object_id] + ([self.reference_id] if self.reference_id is not None else [])
        last: dict[int, NDArray[np.float64]] = {}  # raw (distorted) corners of the needed markers
        for frame in frames:
            gray = self._gray(frame)
            H, W = gray.shape
            raw: dict[int, NDArray[np.float64]] = {}
            if all(m in last for m in needed):
                for m in needed:
                    c = last[m]
                    size = float(np.max(c.max(axis=0) - c.min(axis=0)))
                    pad = max(32.0, 0.5 * size)
                    x0, y0 = (np.floor(c.min(axis=0) - pad)).astype(int)
                    x1, y1 = (np.ceil(c.max(axis=0) + pad)).astype(int) + 1
                    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
                    if x1 - x0 < 8 or y1 - y0 < 8:
                        break
                    found = self._raw_detect(np.ascontiguousarray(gray[y0:y1, x0:x1]), max(H, W))
                    if m not in found:
                        break
                    raw[m] = found[m] + (x0, y0)
            if not all(m in raw for m in needed):
                raw = self._raw_detect(gray)
            last = {m: raw[m] for m in needed if m in raw}
            und = self._undistorted(raw)
            yield self._angle_of(und), und

    def angles(self, frames: Iterable[NDArray[np.uint8]]) -> NDArray[np.float64]:
        """ψ_vis of a sequence of frames (a video), unwrapped over the frames where it is finite.

        Frames are taken in order: after a frame in which the needed markers were found, the next
        is first searched near them (several times faster than the whole frame, the same
        corners; see ``_track``). ``teleop-intent extract-video`` and the synthetic world both
        measure ψ_vis with this method.

        Returns
        -------
        ndarray, shape (N,)
            rad; NaN where a needed marker is not found.
        """
        return unwrap_finite([a for a, _found in self._track(frames)])

    def scan_video(self, path: str | os.PathLike[str], *, max_frames: int = MAX_VIDEO_FRAMES) -> VideoAngles:
        """ψ_vis of every frame of a video, with what was seen (see ``VideoAngles``).

        A video that cannot be read to its end (truncated, damaged, or longer than
        ``max_frames``) gives the frames read before the problem, with a ``VideoReadWarning``
        saying how many and why (also in ``VideoAngles.problem``).

        Parameters
        ----------
        path : path
        max_frames : int
            The most frames read. Default ``MAX_VIDEO_FRAMES``.

        Raises
        ------
        VisionError
            If the video cannot be opened or has no frame that can be decoded, or if the object
            (or reference) marker is found in none of its frames (the message lists the ids
            that were seen).
        """
        reader = VideoReader(path, max_frames=max_frames)
        raw: list[float] = []
        seen: set[int] = set()
        n_obj = n_ref = 0
        for a, found in self._track(reader):
            seen.update(found)
            n_obj += self.object_id in found
            n_ref += self.reference_id in found if self.reference_id is not None else 0
            raw.append(a)
        fps = reader.fps
        n = len(raw)
        if n == 0:
            why = f" ({reader.problem})" if reader.problem else ""
            raise VisionError(f"{reader.path}: the video has no frame that OpenCV can decode{why}")
        ids = tuple(sorted(seen))
        for what, mid, count in (
            ("object", self.object_id, n_obj),
            ("reference", self.reference_id, n_ref),
        ):
            if mid is not None and count == 0:
                raise VisionError(
                    f"{reader.path}: the {what} marker (id {mid} of {self.dictionary}) is in"
                    f" none of the {n} frames; ids seen: {list(ids) if ids else 'none'}"
                )
        t = np.asarray(reader.times, dtype=np.float64)
        if not (np.all(np.isfinite(t)) and (n == 1 or np.all(np.diff(t) > 0))):
            t = np.arange(n) / (fps if fps > 0 else 30.0)  # time stamps unusable: n / fps
        return VideoAngles(
            t=t - t[0],
            psi=unwrap_finite(raw),
            fps=fps,
            ids_seen=ids,
            object_frames=n_obj,
            reference_frames=n_ref,
            problem=reader.problem,
        )

    def video(self, path: str | os.PathLike[str]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Frame times (s, from 0) and unwrapped ψ_vis (rad, NaN where not found) of a video.

        Raises
        ------
        VisionError
            As ``scan_video``.
        """
        r = self.scan_video(path)
        return r.t, r.psi

    # -- helpers -------------------------------------------------------------------------------
    @staticmethod
    def _gray(frame: NDArray[np.uint8]) -> NDArray[np.uint8]:
        a = np.asarray(frame)
        if a.dtype != np.uint8:
            raise ValueError(f"a frame must be uint8 (grey or BGR), got dtype {a.dtype}")
        if a.ndim == 2:
            return a
        if a.ndim == 3 and a.shape[2] in (3, 4):
            cv2 = _cv2()
            return cv2.cvtColor(a, cv2.COLOR_BGR2GRAY if a.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
        raise ValueError(f"a frame must have shape (H, W) or (H, W, 3), got {a.shape}")
