"""The Dexmo-like 11-DOF haptic glove: joint layout and ranges.

The glove reads three joints of the thumb (rotation about the palm, split away from the palm,
bend) and two of each other finger (split = ab/adduction, bend = flexion), 11 in all. The order
of ``DEXMO_JOINTS`` is the column order of every ``q_dhg`` array of the project (docs/architecture.md).
Ranges are those of a human hand within the glove's mechanical stops, in rad.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["DEXMO_JOINTS", "GloveJoint", "dexmo_layout_problem", "glove_limits"]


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


def dexmo_layout_problem(channels: int, names: Sequence[str] | None = None) -> str | None:
    """Why glove readings of ``channels`` columns named ``names`` are not the Dexmo's layout,
    or None where they are.

    The Dexmo's layout is 11 channels in ``DEXMO_JOINTS`` order, named either by those joint
    names or by the dataset format's default column names ``dhg_0 … dhg_10`` (a session that
    names no channels). What reads the glove joint by joint (the fingertip retargeter) needs it.

    Parameters
    ----------
    channels : int
        G, the glove's channel count.
    names : sequence of str, optional
        The channels' names (``Session.glove_joints``); None or empty: unnamed.

    Examples
    --------
    >>> dexmo_layout_problem(11) is None
    True
    >>> dexmo_layout_problem(22, [f"cg_{i:02d}" for i in range(22)])
    "needs the Dexmo's 11-channel layout; this glove has 22 channels (cg_00 …)"
    """
    n = len(DEXMO_JOINTS)
    names = tuple(names or ())
    shown = f" ({', '.join(names[:3])}{' …' if len(names) > 3 else ''})" if names else ""
    if channels != n:
        head = f" ({names[0]} …)" if names else ""
        return f"needs the Dexmo's {n}-channel layout; this glove has {channels} channels{head}"
    dexmo = tuple(j.name for j in DEXMO_JOINTS)
    default = tuple(f"dhg_{i}" for i in range(n))
    if names and names not in (dexmo, default):
        return (
            f"needs the Dexmo's {n}-channel layout ({', '.join(dexmo[:3])} …, kinematics.DEXMO_JOINTS);"
            f" this glove's {n} channels are named otherwise{shown}"
        )
    return None
