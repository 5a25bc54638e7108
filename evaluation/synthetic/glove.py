"""The operator's hand and the Dexmo-like glove on it: synergies, independence, encoders.

Human hand postures live close to a low-dimensional space of synergies (Santello et al., 1998):
the glove's 11 readings are here

    g = rest + L · s + r,       L: (11, k) loadings, s: (k,) activations,
                                r: independent motion of each joint (small, OU in time),

then read through encoders with noise and quantisation, within the glove's stops. With k = 6
synergies that carry nearly all the motion, PCA of the readings has its knee at the 6th
component with about 98 % of the variance — a property of this hand, not of a session.

The first synergy turns the held object (thumb across the palm, fingers leaning the other way).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from evaluation.synthetic.config import GloveConfig, ObjectConfig
from evaluation.synthetic.signals import ou_process
from kinematics import glove_limits

__all__ = ["Hand"]


class Hand:
    """The operator's hand in the glove.

    Parameters
    ----------
    config : GloveConfig

    Attributes
    ----------
    loadings : ndarray, shape (11, k)
        Synergy loadings, rad per unit activation.
    rest : ndarray, shape (11,)
        Relaxed posture, rad.
    lower, upper : ndarray, shape (11,)
        The glove's stops (``kinematics.glove_limits``), rad.
    """

    def __init__(self, config: GloveConfig) -> None:
        self.config = config
        self.loadings = np.array(config.synergies, dtype=np.float64).T  # (11, k)
        self.rest = np.array(config.rest_posture, dtype=np.float64)
        self.lower, self.upper = glove_limits()

    @property
    def k(self) -> int:
        """Number of synergies."""
        return self.loadings.shape[1]

    def grasp_activation(self, obj: ObjectConfig) -> NDArray[np.float64]:
        """The activations (k,) that hold ``obj`` at ψ = 0: roll (synergy 1), closure (2) and
        spread (4)."""
        s = np.zeros(self.k)
        s[0] = obj.grasp_roll
        s[1] = obj.grasp_closure
        if self.k > 3:
            s[3] = obj.grasp_spread
        return s

    def posture(self, activations: NDArray[np.float64]) -> NDArray[np.float64]:
        """Glove joint angles (…, 11) of synergy activations (…, k), without the independent
        motion, rad."""
        return self.rest + np.asarray(activations) @ self.loadings.T

    def independent(self, n: int, dt: float, rng: np.random.Generator) -> NDArray[np.float64]:
        """Motion of each joint outside the synergies, (n, 11) rad (OU)."""
        c = self.config
        return ou_process(n, dt, c.independent_tau_s, np.full(11, c.independent_std), rng)

    def read(
        self, true_angles: NDArray[np.float64], rng: np.random.Generator
    ) -> NDArray[np.float64]:
        """What the glove's encoders report for the true joint angles (n, 11): noise, then
        quantisation, within the stops. rad, shape (n, 11)."""
        c = self.config
        g = np.clip(true_angles, self.lower, self.upper)
        g = g + c.encoder_noise * rng.standard_normal(g.shape)
        if c.resolution > 0:
            g = np.round(g / c.resolution) * c.resolution
        return np.clip(g, self.lower, self.upper)
