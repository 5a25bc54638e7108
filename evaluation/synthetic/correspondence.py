"""The world's true glove → Allegro correspondence F: 11 glove angles → 16 Allegro joints.

Written in joint space, finger by finger (glove order ``kinematics.DEXMO_JOINTS``, Allegro order
joint_0.0 … joint_15.0; index 0–3, middle 4–7, ring 8–11, thumb 12–15):

* abduction ``q0, q4, q8`` = offset + gain · split · (1 − loss · σ(4 (bend − 1))):
  a finger spreads less as it closes (a product coupling of two readings);
* proximal flexion = offset + gain_p · bend;
  middle flexion = offset + gain_m · bend · σ(6 (bend − onset)), a gate that opens once the
  proximal joint has moved;
  distal flexion = offset + coupling · middle term + 0.08 · sin(2 · bend);
* the Allegro ring finger has both the ring and the little readings:
  bend = (1 − w) ring + w little, split likewise;
* thumb: ``q12`` = 0.35 + gain_r · rotation · (1 − 0.15 tanh(split)),
  ``q13`` = offset + gain_s · tanh(1.3 split) · (0.8 + 0.2 cos(rotation)) + 0.12 rotation,
  ``q14`` = offset + 0.9 bend − 0.2 bend · split,
  ``q15`` = offset + 1.1 bend · σ(3 (bend − 0.5)) + 0.1;
* per-finger calibration offsets; a smooth saturation into the Allegro's joint limits
  (``softclip``, then an exact clip).

σ is the logistic function. F is neither the toolkit's fingertip retargeter nor a network of
the paper's 11 → 6 → 6 → 16 shape: the models under test do not contain the world's formula.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from evaluation.synthetic.config import CorrespondenceConfig

__all__ = ["GroundTruthMap", "softclip"]


def _sigmoid(x: NDArray[np.float64]) -> NDArray[np.float64]:
    return 0.5 * (1.0 + np.tanh(0.5 * x))  # = 1 / (1 + e^-x), without overflow


def _softplus(x: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.logaddexp(0.0, x)


def softclip(
    x: ArrayLike, lower: ArrayLike, upper: ArrayLike, sharpness: float
) -> NDArray[np.float64]:
    """A smooth clip into [lower, upper]: ≈ x inside, bending onto the limits over ~1/sharpness.

    y = x − softplus(k (x − upper)) / k + softplus(k (lower − x)) / k, then clipped exactly
    (the smooth form can overshoot a limit by at most log 2 / k).
    """
    x = np.asarray(x, dtype=np.float64)
    lo = np.asarray(lower, dtype=np.float64)
    hi = np.asarray(upper, dtype=np.float64)
    k = float(sharpness)
    y = x - _softplus(k * (x - hi)) / k + _softplus(k * (lo - x)) / k
    return np.clip(y, lo, hi)


class GroundTruthMap:
    """F: glove angles → Allegro joint angles (see the module docstring).

    Parameters
    ----------
    config : CorrespondenceConfig
    lower, upper : array_like, shape (16,)
        The Allegro joint limits (``AllegroHand.lower``/``upper``), rad.
    """

    def __init__(self, config: CorrespondenceConfig, lower: ArrayLike, upper: ArrayLike) -> None:
        self.config = config
        self.lower = np.asarray(lower, dtype=np.float64)
        self.upper = np.asarray(upper, dtype=np.float64)
        if self.lower.shape != (16,) or self.upper.shape != (16,):
            raise ValueError("lower and upper must be the 16 Allegro joint limits")

    def __call__(self, glove: ArrayLike) -> NDArray[np.float64]:
        """Allegro joint angles of glove angles.

        Parameters
        ----------
        glove : array_like, shape (11,) or (n, 11)
            rad, ``DEXMO_JOINTS`` order.

        Returns
        -------
        ndarray, shape (16,) or (n, 16)
            rad, joint_0.0 … joint_15.0, within the joint limits.
        """
        c = self.config
        g = np.asarray(glove, dtype=np.float64)
        one = g.ndim == 1
        g = np.atleast_2d(g)
        if g.shape[1] != 11:
            raise ValueError(
                f"glove angles must have shape (11,) or (n, 11), got {np.shape(glove)}"
            )
        tr, ts, tb = g[:, 0], g[:, 1], g[:, 2]
        w = c.ring_little_mix
        # index, middle, ring (with the little finger)
        splits = (g[:, 3], g[:, 5], (1 - w) * g[:, 7] + w * g[:, 9])
        bends = (g[:, 4], g[:, 6], (1 - w) * g[:, 8] + w * g[:, 10])
        q = np.empty((g.shape[0], 16))
        for f in range(3):
            s, b = splits[f], bends[f]
            off = c.finger_offsets[f]
            j = 4 * f
            # abduction shrinks as the finger closes: split x closure product
            q[:, j] = c.abduction_offsets[f] + c.abduction_gain * s * (
                1.0 - c.abduction_closing_loss * _sigmoid(4.0 * (b - 1.0))
            )
            q[:, j + 1] = off + c.proximal_gain * b
            mid = c.middle_gain * b * _sigmoid(6.0 * (b - c.middle_onset))  # gated middle joint
            q[:, j + 2] = off + mid
            q[:, j + 3] = off + c.distal_coupling * mid + 0.08 * np.sin(2.0 * b)
        off = c.finger_offsets[3]
        q[:, 12] = 0.35 + c.thumb_rotation_gain * tr * (1.0 - 0.15 * np.tanh(ts))
        q[:, 13] = (
            c.abduction_offsets[3]
            + c.thumb_split_gain * np.tanh(1.3 * ts) * (0.8 + 0.2 * np.cos(tr))
            + 0.12 * tr
        )
        q[:, 14] = off + 0.9 * tb - 0.2 * tb * ts
        q[:, 15] = off + 1.1 * tb * _sigmoid(3.0 * (tb - 0.5)) + 0.1
        q = softclip(q, self.lower, self.upper, c.saturation_sharpness)
        return q[0] if one else q
