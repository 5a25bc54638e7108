"""What every way into the toolkit shares: the options of an import, the errors and warnings, and
a recording's streams as read (before they are put on one frame clock by ``evaluation.ingest.clock``).
"""

from __future__ import annotations

import enum
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from kinematics.allegro import ALLEGRO_JOINTS

__all__ = [
    "ALLEGRO_JOINTS",
    "Axis",
    "ImportOptions",
    "IngestError",
    "IngestWarning",
    "Recording",
    "Role",
    "Stream",
    "TimeSource",
]

#: A progress callback: called now and then with a line saying how far reading has come.
Progress = Callable[[str], None]


class IngestError(ValueError):
    """A recording, topic, file or option that cannot be imported (a user error).

    The message is one line and names what is at fault, with the valid choices where there
    are some (the topics of the bag, the types accepted, the joint names present …).
    """


class IngestWarning(UserWarning):
    """Something in a recording is odd but was handled (messages sorted or merged, record time
    used for stamps, a damaged bag read as far as possible); the message says how many."""


class Role(str, enum.Enum):
    """What a stream of a recording becomes in the session."""

    ROBOT = "robot"  # Allegro joint angles -> q_arh
    GLOVE = "glove"  # glove channels -> q_dhg
    PSI = "psi"  # a reference angle -> psi
    IMAGE = "image"  # camera frames -> psi_vis (and the frame clock)


class Axis(str, enum.Enum):
    """The axis of ``--psi-axis``: the twist of a rotation about it is ψ."""

    X = "x"
    Y = "y"
    Z = "z"

    @property
    def vector(self) -> NDArray[np.float64]:
        """The unit vector, shape (3,)."""
        return np.eye(3)[("x", "y", "z").index(self.value)]


class TimeSource(str, enum.Enum):
    """Which time stamps a message is placed at (``--time``)."""

    HEADER = "header"  # the message's header stamp; record time where it has none or it is zero
    RECORD = "record"  # the time the recorder wrote it


@dataclass(frozen=True)
class ImportOptions:
    """How a recording is imported (the options of ``teleop-intent import``).

    Attributes
    ----------
    robot, glove, psi, image : str or None
        The topic (bag) or file (folder of logs) of each stream; None: not imported (for a
        folder of logs ``robot.csv``, ``glove.csv``, ``psi.csv`` are taken where present).
    robot_joints : tuple of 16 str or None
        The names in the robot's messages (or columns) of joint_0.0 … joint_15.0, in that order;
        None: the Allegro names themselves (CSV logs also accept ``arh_0 … arh_15``).
    psi_axis : Axis
        The axis about which a rotation's twist is ψ. Default z, the camera's viewing axis.
    object : str
        Object name written into the session.
    name : str or None
        Session name; None: the stem of the source.
    time : TimeSource
        Header stamps (default) or record time.
    fps : float or None
        Rate of the regular frame clock, Hz; needed when there is no image stream and no
        ``clock``.
    clock : str or None
        A stream (topic of the import, or a file of the log folder) whose stamps are the clock.
    max_gap_ms : float or None
        A frame further than this from the nearest message of a stream is NaN for that stream;
        None: two clock periods.
    smooth : int
        Frames of the centred moving average that makes ψ from ψ_vis (odd; 1 = none); used
        when there are images and no ``psi``. Default 5, as ``extract-video``.
    dictionary, object_id, reference_id, calibration :
        The ArUco settings of ``estimators.vision.ArucoAngleEstimator``.
    """

    robot: str | None = None
    glove: str | None = None
    psi: str | None = None
    image: str | None = None
    robot_joints: tuple[str, ...] | None = None
    psi_axis: Axis = Axis.Z  # the camera's viewing axis (docs/architecture.md)
    object: str = "unknown"  # as a session without an object name
    name: str | None = None  # the source's stem
    time: TimeSource = TimeSource.HEADER  # when the message was measured, not when it was written
    fps: float | None = None  # no default: a grid clock's rate is the user's choice
    clock: str | None = None  # the image stream, else a grid at fps
    max_gap_ms: float | None = None  # two clock periods: one lost message is bridged, more is not
    smooth: int = 5  # extract-video's default
    dictionary: str = "DICT_4X4_50"  # the synthetic world's
    object_id: int = 1  # the synthetic world's object marker
    reference_id: int | None = None  # angle to the image x axis
    calibration: str | os.PathLike[str] | None = None  # corners used as detected

    def __post_init__(self) -> None:
        object.__setattr__(self, "psi_axis", _enum(Axis, self.psi_axis, "psi_axis"))
        object.__setattr__(self, "time", _enum(TimeSource, self.time, "time"))
        if self.robot_joints is not None:
            names = tuple(str(n).strip() for n in self.robot_joints)
            if len(names) != 16 or "" in names:
                raise IngestError(
                    f"robot_joints: needs the 16 names of joint_0.0 … joint_15.0 in that order, got {len(names)}"
                )
            if len(set(names)) != 16:
                raise IngestError(
                    f"robot_joints: names must differ, got {sorted(n for n in names if names.count(n) > 1)}"
                )
            object.__setattr__(self, "robot_joints", names)
        for what, value in (("fps", self.fps), ("max_gap_ms", self.max_gap_ms)):
            if value is not None and not (
                isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value > 0
            ):
                raise IngestError(f"{what}: must be a positive number, got {value!r}")
        if isinstance(self.smooth, bool) or not isinstance(self.smooth, int) or self.smooth < 1 or self.smooth % 2 == 0:
            raise IngestError(f"smooth: must be an odd number of frames >= 1, got {self.smooth!r}")

    @property
    def robot_names(self) -> tuple[str, ...]:
        """The names looked up for joint_0.0 … joint_15.0."""
        return self.robot_joints or ALLEGRO_JOINTS


def _enum(cls: type[enum.Enum], value: object, what: str):
    try:
        return cls(value)
    except ValueError:
        raise IngestError(f"{what}: {value!r} is not one of {', '.join(m.value for m in cls)}") from None


@dataclass(eq=False)
class Stream:
    """One stream of a recording as read: rows of values at time stamps, in the order read.

    Attributes
    ----------
    role : Role
    name : str
        The topic, or the log file's name.
    msgtype : str
        The ROS message type (``sensor_msgs/msg/JointState`` …), or ``csv``.
    t : ndarray, shape (M,)
        Time stamps, s, relative to the recording's ``epoch``; in the order read (not sorted).
    values : ndarray, shape (M, C)
        One row per message (ψ and ψ_vis: C = 1, rad).
    columns : tuple of str
        The names of the C columns.
    header : bool
        Whether the stamps are the messages' own (header stamps, a log's ``t``), which must not
        go backwards by more than a clock period, rather than record time.
    record_time : int
        Messages placed at record time because they have no header or a zero stamp.
    dropped : int
        Messages left out because a value was not finite.
    """

    role: Role
    name: str
    msgtype: str
    t: NDArray[np.float64]
    values: NDArray[np.float64]
    columns: tuple[str, ...]
    header: bool = True
    record_time: int = 0
    dropped: int = 0
    facts: dict = field(default_factory=dict)  # source-specific facts for the session's meta


@dataclass(eq=False)
class Recording:
    """The streams of one recording, before alignment.

    Attributes
    ----------
    path : Path
    streams : dict of Role to Stream
    epoch : float
        Absolute time (s, e.g. Unix time) of ``t = 0`` of every stream.
    epoch_ns : int or None
        The same in integer nanoseconds, where the source has them exactly (a bag's stamps).
    clock : Stream or None
        A stream whose stamps are the frame clock (``ImportOptions.clock``); None: the image
        stream, else a grid.
    """

    path: Path
    streams: dict[Role, Stream]
    epoch: float = 0.0
    clock: Stream | None = None
    epoch_ns: int | None = None
