"""Two-stream fusion: one Kalman filter or IMM fed by both ψ_vis and ψ_kin.

The classical counterpart of the paper's stacking ensemble. Both streams measure ψ directly, so
the filter has two measurement rows, H = [[1, 0, 0], [1, 0, 0]], and a diagonal R = diag(R_vis,
R_kin) with each stream's own noise (``fit``: each stream's error against the reference ψ of the
training series). At a frame where one stream is NaN (an ArUco marker lost, say) the filter
updates with the other one only; where both are NaN it only predicts.

Both backends apply the two measurements as sequential scalar updates, which for a diagonal R
is exact (the joint Gaussian factorises): the fast backend in its own loop, the filterpy backend
through ``kalman.SequentialKalmanFilter`` (filterpy's ``update_sequential`` per finite stream,
skipping a NaN one), not one joint update — whose 2×2 innovation covariance is ill-conditioned
after a gap. The tests check the two backends agree to 1e-9.

A fusion predictor takes a ``Series`` with two columns (``n_streams = 2``), e.g.
``series.select("vis", "kin")``, and ``step([z_vis, z_kin])``. ``step`` refuses anything but two
values (a list, tuple or array: ``ValueError`` for the wrong number, ``TypeError`` for a str or
None), and each value as the single-stream predictors do (``estimators.interface``): both are
checked before either reaches the filter, so a refused pair leaves the state unchanged.
"""

from __future__ import annotations

from numpy.typing import ArrayLike

from estimators.imm import IMMPredictor
from estimators.kalman import KalmanPredictor

__all__ = ["IMMFusion", "KalmanFusion"]


class KalmanFusion(KalmanPredictor):
    """A Kalman predictor (CV by default) of ψ fed by two streams with their own R.

    Parameters and attributes are those of ``KalmanPredictor``; ``r_`` has shape (2,) and
    ``step`` takes ``[z_vis, z_kin]`` (either may be NaN). Default name
    ``"KalmanFusion" + model.name`` (``KalmanFusionDAMPED`` for the damped model).
    """

    n_streams = 2

    def _default_name(self) -> str:
        return f"KalmanFusion{self.model.name}" + ("Robust" if self.config.robust is not None else "")

    def _step(self, z: float | ArrayLike) -> float:
        # step has checked z (checks_observations): a tuple of two floats, NaN or in bounds
        return self._engine.step(z)  # type: ignore[arg-type]


class IMMFusion(IMMPredictor):
    """An IMM predictor (hold / move / accelerate) of ψ fed by two streams with their own R.

    Parameters and attributes are those of ``IMMPredictor``; ``r_`` has shape (2,) and ``step``
    takes ``[z_vis, z_kin]`` (either may be NaN). Default name ``"IMMFusion"``
    (``"IMMFusionDamped"`` with a DAMPED mode, e.g. ``IMMConfig.damped()``).
    """

    n_streams = 2

    def _default_name(self) -> str:
        return ("IMMFusionDamped" if self._damped else "IMMFusion") + self._robust_suffix

    def _step(self, z: float | ArrayLike) -> float:
        return self._engine.step(z)  # type: ignore[arg-type]  # checked by step, as above
