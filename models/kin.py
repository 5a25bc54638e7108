"""The kinaesthetic regressor: ψ_kin from the 16 Allegro joint angles (paper, section 1.4).

A fully connected ReLU network 16 → hidden → 1 trained with the reference ψ as target (the paper
used the calibrated visual angle). It is not a predictor of the future: it turns each frame's
``q_arh`` into that frame's ψ_kin, the stream the kinaesthetic encoder then predicts ahead.
Its interpretable rival is ``kinematics.FKAngleEstimator`` (forward kinematics + an affine
calibration); both produce a ψ_kin stream of the same shape.

The paper gives no hidden width; two ReLU layers of 64 are used (``KinConfig``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import ArrayLike, NDArray
from torch import nn

from estimators.saving import config_from_dict, config_to_dict
from models.base import NetworkModel, init_linear_
from models.inference import PlannedModule, dense_plan, scaled_plan
from models.presets import ModelKind
from models.training import ScalingMode, TrainConfig, TrainData

__all__ = ["KinConfig", "KinMLP", "KinRegressor"]

N_JOINTS = 16


@dataclass(frozen=True)
class KinConfig:
    """Architecture of the kinaesthetic regressor."""

    hidden: tuple[int, ...] = (64, 64)  # ReLU layers; the paper states only "ReLU", no width

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise ValueError(f"KinConfig.hidden must be one or more widths >= 1, got {self.hidden}")


class KinMLP(PlannedModule, nn.Module):
    """(B, 16) scaled joint angles → (B, 1) scaled ψ: Linear-ReLU layers, then Linear.

    ``numpy_plan()``: the same for one vector in numpy (``models.inference``).
    """

    _plan_builder = dense_plan

    def __init__(self, config: KinConfig | None = None, generator: torch.Generator | None = None):
        super().__init__()
        cfg = config or KinConfig()
        widths = (N_JOINTS, *cfg.hidden)
        self.hidden = nn.ModuleList(nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:]))
        self.out = nn.Linear(widths[-1], 1)
        for layer in (*self.hidden, self.out):
            init_linear_(layer, generator)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for lin in self.hidden:
            x = F.relu(F.linear(x, lin.weight, lin.bias))  # (B, h)
        return F.linear(x, self.out.weight, self.out.bias)  # (B, 1)


def _stack(q: ArrayLike | Sequence[ArrayLike], width: int, what: str) -> NDArray[np.float64]:
    """One (N, width) array from an array or a list of per-session arrays."""
    if isinstance(q, (list, tuple)):
        parts = [np.asarray(a, dtype=np.float64) for a in q]
        arr = np.concatenate(parts) if parts else np.empty((0, width))
    else:
        arr = np.asarray(q, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != width:
        raise ValueError(f"{what} must have shape (N, {width}), got {arr.shape}")
    return arr


def _stack1(y: ArrayLike | Sequence[ArrayLike], what: str) -> NDArray[np.float64]:
    if isinstance(y, (list, tuple)):
        parts = [np.asarray(a, dtype=np.float64).reshape(-1) for a in y]
        return np.concatenate(parts) if parts else np.empty(0)
    return np.asarray(y, dtype=np.float64).reshape(-1)


class KinRegressor(NetworkModel):
    """ψ_kin (rad) from Allegro joint angles (rad): the paper's 16 → ReLU MLP → 1.

    Parameters
    ----------
    config : KinConfig, optional
    train_config : TrainConfig, optional
        Schedule (default: the ``standard`` preset's for ``kin``).
    name : str

    Attributes
    ----------
    net_ : KinMLP
    x_scaler_, y_scaler_ : MinMaxScaler
        Per-joint scaler of q_arh and scaler of ψ, fitted on the training frames.
    train_result_ : TrainResult

    Examples
    --------
    >>> import numpy as np
    >>> from models import KinRegressor, Preset, preset_config
    >>> rng = np.random.default_rng(0)
    >>> q = rng.uniform(0, 1, (400, 16)); psi = q[:, 0] - q[:, 5]
    >>> kin = KinRegressor(train_config=preset_config(Preset.QUICK, "kin", progress=False))
    >>> kin.fit(q, psi).predict(q).shape
    (400,)
    """

    arch: ClassVar[str] = "KinRegressor"
    kind: ClassVar[ModelKind] = ModelKind.KIN

    def __init__(
        self,
        config: KinConfig | None = None,
        train_config: TrainConfig | None = None,
        name: str = "KinRegressor",
    ) -> None:
        self.config = config or KinConfig()
        self.train_config = train_config
        self.name = name

    def get_params(self) -> dict[str, Any]:
        return {"config": config_to_dict(self.config)}

    @classmethod
    def _from_params(cls, params: Mapping[str, Any]) -> KinRegressor:
        return cls(config=config_from_dict(KinConfig, params["config"]))

    def _build_net(self, generator: torch.Generator | None) -> KinMLP:
        return KinMLP(self.config, generator)

    def fit(
        self,
        q_arh: ArrayLike | Sequence[ArrayLike],
        psi: ArrayLike | Sequence[ArrayLike],
        val: tuple[Any, Any] | None = None,
    ) -> KinRegressor:
        """Train on frames whose ψ and joint angles are finite.

        Parameters
        ----------
        q_arh : array_like, shape (N, 16), or a list of such arrays (one per session)
            Allegro joint angles, rad (a row of NaN, a dropout frame, is skipped).
        psi : array_like, shape (N,), or a list
            Reference ψ, rad (NaN frames are skipped).
        val : (q_arh, psi), optional
            Validation frames (early stopping), same forms.

        Returns
        -------
        self
        """
        q, y = _stack(q_arh, N_JOINTS, "q_arh"), _stack1(psi, "psi")
        if y.shape != (q.shape[0],):
            raise ValueError(f"psi must have one value per frame ({q.shape[0]}), got {y.shape}")
        ok = np.isfinite(y) & np.isfinite(q).all(axis=1)
        if ok.sum() < 2:
            raise ValueError("KinRegressor.fit needs at least 2 frames with a finite psi and finite joint angles")
        xv = yv = None
        if val is not None:
            qv, pv = _stack(val[0], N_JOINTS, "val q_arh"), _stack1(val[1], "val psi")
            if pv.shape != (qv.shape[0],):
                raise ValueError(f"val psi must have one value per frame ({qv.shape[0]}), got {pv.shape}")
            okv = np.isfinite(pv) & np.isfinite(qv).all(axis=1)
            if okv.any():
                xv, yv = qv[okv], pv[okv, None]  # (Nv, 16), (Nv, 1)
        self._fit_net(TrainData(q[ok], y[ok, None], xv, yv, ScalingMode.PER_FEATURE))
        return self

    def predict(self, q_arh: ArrayLike) -> NDArray[np.float64]:
        """ψ_kin (rad) per frame.

        Parameters
        ----------
        q_arh : array_like, shape (N, 16) or (16,)

        Returns
        -------
        ndarray, shape (N,) (or () for one frame)
        """
        net = self._check_net()
        q = np.asarray(q_arh, dtype=np.float64)
        single = q.ndim == 1
        q2 = _stack(q[None] if single else q, N_JOINTS, "q_arh")
        xs = torch.from_numpy(self.x_scaler_.transform(q2).astype(np.float32))  # (N, 16)
        with torch.inference_mode():
            y = net(xs)[:, 0].double().numpy()  # (N,)
        out = self.y_scaler_.inverse_transform(y)  # type: ignore[union-attr]
        return out[0] if single else out

    def predict_one(self, q: ArrayLike) -> float:
        """ψ_kin (rad) of one joint vector (16,): the per-frame call of the paper pipeline.

        Equals ``predict(q)`` (to float32 rounding: the torch forward in float32, this one in
        numpy, float64, ``models.inference``) without its checks.
        """
        self._check_net()
        v = np.asarray(q, dtype=np.float64).reshape(N_JOINTS)
        return float(scaled_plan(self)(v)[0])  # the MLP in numpy, the scalers folded into it

    def __repr__(self) -> str:
        return f"KinRegressor(hidden={self.config.hidden}, name={self.name!r})"
