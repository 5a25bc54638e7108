"""ψ from the hand's geometry: the interpretable alternative to the paper's 16 → 1 network.

An object held between the thumb and the opposing fingers turns, seen by a camera, with the line
that joins them. ``grasp_angle`` measures that line: the vector from the thumb tip to the mean of
the index, middle and ring tips, projected on the camera's image plane (the plane normal to the
viewing axis), and its in-plane angle from a reference direction. ``FKAngleEstimator`` maps that
angle to the object's ψ with an affine calibration ψ ≈ a·θ + b fitted by least squares, one per
object (a grasp of a sphere sits differently from a grasp of a cuboid), and a pooled one for
objects it has not seen.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kinematics.allegro import AllegroHand

__all__ = ["FKAngleConfig", "FKAngleEstimator", "grasp_angle"]


@dataclass(frozen=True)
class FKAngleConfig:
    """Geometry of the FK-geometric ψ.

    Attributes
    ----------
    view_axis : tuple of 3 float
        The camera's viewing axis in the palm frame. Default +x, the palm normal of the Allegro
        URDF: a camera in front of the palm, looking at the held object.
    reference : tuple of 3 float
        The image-plane direction of θ = 0 (projected on the plane if it is not in it). Default
        +z, the direction of the fingers, so that θ stays far from the ±π wrap in a grasp.
    """

    view_axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    reference: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        n = np.asarray(self.view_axis, dtype=float)
        r = np.asarray(self.reference, dtype=float)
        if n.shape != (3,) or r.shape != (3,) or not np.all(np.isfinite(np.r_[n, r])):
            raise ValueError("view_axis and reference must be finite 3-vectors")
        if np.linalg.norm(n) == 0:
            raise ValueError("view_axis must be non-zero")
        n = n / np.linalg.norm(n)
        if np.linalg.norm(r - (r @ n) * n) < 1e-9:
            raise ValueError("reference must not be parallel to view_axis")

    def basis(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Orthonormal image-plane axes (e1, e2): e1 along the reference, e2 = n × e1."""
        n = np.asarray(self.view_axis, dtype=float)
        n = n / np.linalg.norm(n)
        r = np.asarray(self.reference, dtype=float)
        e1 = r - (r @ n) * n
        e1 /= np.linalg.norm(e1)
        return e1, np.cross(n, e1)


def grasp_angle(
    tips: ArrayLike, config: FKAngleConfig | None = None
) -> NDArray[np.float64] | float:
    """In-plane angle θ (rad) of the thumb → opposing-fingers vector.

    Parameters
    ----------
    tips : array_like, shape (4, 3) or (N, 4, 3)
        Fingertip positions (index, middle, ring, thumb) as from ``AllegroHand.fingertips``.
    config : FKAngleConfig, optional
        Viewing axis and reference direction.

    Returns
    -------
    float or ndarray, shape (N,)
        θ in (-π, π], positive counter-clockwise about the viewing axis; unwrapped along N so
        that a sequence has no 2π jumps.
    """
    cfg = config or FKAngleConfig()
    p = np.asarray(tips, dtype=np.float64)
    single = p.ndim == 2
    p = p[None] if single else p
    if p.shape[1:] != (4, 3):
        raise ValueError(f"tips must have shape (4, 3) or (N, 4, 3), got {np.shape(tips)}")
    v = p[:, :3].mean(axis=1) - p[:, 3]  # (N, 3): thumb tip -> mean of the opposing tips
    e1, e2 = cfg.basis()
    theta = np.arctan2(v @ e2, v @ e1)  # (N,)
    if single:
        return float(theta[0])
    return np.unwrap(theta)


@dataclass
class FKAngleEstimator:
    """ψ_kin from the Allegro joints by forward kinematics and an affine calibration.

    ``fit`` learns, per object, ψ ≈ a·θ(q) + b by least squares on the training frames whose ψ
    is finite, and a pooled (a, b) over all of them for objects not seen in training.

    Parameters
    ----------
    hand : AllegroHand, optional
        The kinematic model (built on first use if not given).
    config : FKAngleConfig
        Viewing geometry.

    Attributes
    ----------
    coef_ : dict of str to (float, float)
        The calibration (a, b) per object; key ``""`` holds the pooled one.

    Examples
    --------
    >>> import numpy as np
    >>> est = FKAngleEstimator()
    >>> q = np.tile(np.linspace(0.1, 0.3, 16), (5, 1))
    >>> theta = est.angle(q)                       # raw geometric angle, shape (5,)
    >>> est.fit(q, 2.0 * theta + 0.1).predict(q).round(6).tolist() == (2 * theta + 0.1).round(6).tolist()
    True
    """

    hand: AllegroHand | None = None
    config: FKAngleConfig = field(default_factory=FKAngleConfig)
    coef_: dict[str, tuple[float, float]] = field(default_factory=dict, init=False)

    def _hand(self) -> AllegroHand:
        if self.hand is None:
            self.hand = AllegroHand()
        return self.hand

    def angle(self, q_arh: ArrayLike) -> NDArray[np.float64]:
        """The raw geometric angle θ (rad) of each joint vector, shape (N,)."""
        q = np.atleast_2d(np.asarray(q_arh, dtype=np.float64))
        return np.asarray(grasp_angle(self._hand().fingertips(q), self.config)).reshape(-1)

    def fit(
        self,
        q_arh: ArrayLike,
        psi: ArrayLike,
        objects: str | Sequence[str] | None = None,
    ) -> FKAngleEstimator:
        """Fit the affine calibration on training frames.

        Parameters
        ----------
        q_arh : array_like, shape (N, 16)
            Allegro joint angles (rad).
        psi : array_like, shape (N,)
            Reference ψ (rad); NaN frames are ignored.
        objects : str or sequence of N str, optional
            The object of each frame (or one name for all); a calibration is fitted per object.
        """
        theta = self.angle(q_arh)
        psi = np.asarray(psi, dtype=np.float64).reshape(-1)
        if psi.shape != theta.shape:
            raise ValueError(f"psi must have shape {theta.shape}, got {psi.shape}")
        obj = np.asarray(
            [objects or ""] * len(psi) if objects is None or isinstance(objects, str) else objects
        )
        if obj.shape != psi.shape:
            raise ValueError(f"objects must name each of the {len(psi)} frames")
        ok = np.isfinite(psi)
        if ok.sum() < 2:
            raise ValueError("FKAngleEstimator.fit needs at least 2 frames with a finite psi")
        self.coef_ = {"": self._lstsq(theta[ok], psi[ok])}
        for name in np.unique(obj[ok]):
            sel = ok & (obj == name)
            if name != "" and sel.sum() >= 2:
                self.coef_[str(name)] = self._lstsq(theta[sel], psi[sel])
        return self

    @staticmethod
    def _lstsq(theta: NDArray[np.float64], psi: NDArray[np.float64]) -> tuple[float, float]:
        # minimise || [θ 1] [a b]' - ψ ||²
        A = np.stack([theta, np.ones_like(theta)], axis=1)  # (n, 2)
        (a, b), *_ = np.linalg.lstsq(A, psi, rcond=None)
        return float(a), float(b)

    def predict(self, q_arh: ArrayLike, object: str | None = None) -> NDArray[np.float64]:
        """ψ_kin (rad) for each joint vector, shape (N,), with the calibration of ``object``
        (the pooled one for an object not seen in ``fit``)."""
        if not self.coef_:
            raise RuntimeError("FKAngleEstimator is not fitted yet: call fit(q_arh, psi) first")
        a, b = self.coef_.get(object or "", self.coef_[""])
        return a * self.angle(q_arh) + b
