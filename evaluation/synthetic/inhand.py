"""The held object's angle ψ: the robot's fingertip geometry, and what real in-hand rotation adds.

1. Geometry. The fingertips of the Allegro (Pinocchio forward kinematics,
   ``kinematics.AllegroHand.fingertips``) give the grasp angle θ of the thumb → fingers line
   in the image plane (``kinematics.grasp_angle``). An object rolling between the tips turns by
   ψ_g = lever_gain · (θ − θ_grasp), θ_grasp the angle at the object's grasp.
2. Compliance. Soft fingertips and contacts: the object follows ψ_g through a first-order lag
   (``compliance_tau_s``, tens of ms).
3. Slip. Above an angular speed proportional to the friction, the grip slips: the object loses
   a fraction ``slip_loss`` of the speed above the onset, and the loss accumulates (slip does
   not come back by itself).
4. Calibration. A per-session offset between the markers' ψ and the hand's geometry (markers
   stuck on anew, the object regrasped).

So ψ is what the robot's joints carry, but the FK-geometric estimator — an affine map of θ —
is good and not perfect: it cannot see the lag, the accumulated slip or the session's offset.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from evaluation.synthetic.config import ObjectConfig
from evaluation.synthetic.signals import first_order_lag

__all__ = ["ObjectMotion", "object_angle"]


@dataclass(frozen=True, eq=False)
class ObjectMotion:
    """The parts of ψ over a session (all rad, shape (n,)).

    Attributes
    ----------
    psi : ndarray
        ψ = compliant + slip + offset.
    geometric : ndarray
        ψ_g = lever_gain · (θ − θ_grasp).
    compliant : ndarray
        ψ_g through the compliance lag.
    slip : ndarray
        The accumulated slip.
    offset : float
        The session's calibration offset.
    """

    psi: NDArray[np.float64]
    geometric: NDArray[np.float64]
    compliant: NDArray[np.float64]
    slip: NDArray[np.float64]
    offset: float


def object_angle(
    theta: NDArray[np.float64], theta_grasp: float, obj: ObjectConfig, dt: float, offset: float
) -> ObjectMotion:
    """ψ of a session from the robot's grasp angle.

    Parameters
    ----------
    theta : ndarray, shape (n,)
        Grasp angle θ of the Allegro's fingertips at each simulation step, rad (unwrapped).
    theta_grasp : float
        θ at the object's grasp, rad.
    obj : ObjectConfig
    dt : float
        Simulation step, s.
    offset : float
        The session's calibration offset, rad.

    Returns
    -------
    ObjectMotion
    """
    geometric = obj.lever_gain * (np.asarray(theta, dtype=np.float64) - theta_grasp)
    compliant = first_order_lag(geometric, dt, obj.compliance_tau_s)
    omega = np.gradient(compliant, dt)  # rad/s, the speed the contacts are asked to carry
    excess = np.maximum(np.abs(omega) - obj.slip_onset, 0.0)
    # slip opposes the motion and accumulates:
    # dψ_slip/dt = −loss · sign(ω) · max(|ω| − onset, 0)
    slip = np.cumsum(-obj.slip_loss * np.sign(omega) * excess) * dt
    return ObjectMotion(
        psi=compliant + slip + offset,
        geometric=geometric,
        compliant=compliant,
        slip=slip,
        offset=float(offset),
    )
