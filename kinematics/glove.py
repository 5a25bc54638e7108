"""The Dexmo-like 11-DOF haptic glove: joint layout and ranges.

The glove reads three joints of the thumb (rotation about the palm, split away from the palm,
bend) and two of each other finger (split = ab/adduction, bend = flexion), 11 in all. The order
of ``DEXMO_JOINTS`` is the column order of every ``q_dhg`` array of the project (DESIGN.md).
Ranges are those of a human hand within the glove's mechanical stops, in rad.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["DEXMO_JOINTS", "GloveJoint", "glove_limits"]


@dataclass(frozen=True)
class GloveJoint:
    """One glove joint: its name, finger, kind and range (rad)."""

    name: str
    finger: str  # thumb | index | middle | ring | little
    kind: str  # rotation | split | bend
    lower: float  # rad
    upper: float  # rad

    def __post_init__(self) -> None:
        if not self.lower < self.upper:
            raise ValueError(f"{self.name}: lower {self.lower} must be below upper {self.upper}")


#: The 11 glove joints, in ``q_dhg`` column order.
DEXMO_JOINTS: tuple[GloveJoint, ...] = (
    GloveJoint("thumb_rotation", "thumb", "rotation", 0.0, 1.40),
    GloveJoint("thumb_split", "thumb", "split", 0.0, 0.90),
    GloveJoint("thumb_bend", "thumb", "bend", 0.0, 1.30),
    GloveJoint("index_split", "index", "split", -0.35, 0.35),
    GloveJoint("index_bend", "index", "bend", 0.0, 1.60),
    GloveJoint("middle_split", "middle", "split", -0.30, 0.30),
    GloveJoint("middle_bend", "middle", "bend", 0.0, 1.60),
    GloveJoint("ring_split", "ring", "split", -0.30, 0.30),
    GloveJoint("ring_bend", "ring", "bend", 0.0, 1.60),
    GloveJoint("little_split", "little", "split", -0.40, 0.40),
    GloveJoint("little_bend", "little", "bend", 0.0, 1.60),
)


def glove_limits() -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Lower and upper limits of the 11 glove joints, each shape (11,), rad."""
    lo = np.array([j.lower for j in DEXMO_JOINTS])
    hi = np.array([j.upper for j in DEXMO_JOINTS])
    return lo, hi
