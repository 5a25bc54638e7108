"""Glove → Allegro joint mapping: the paper's MappingNet and its two rivals, on one scorecard.

``MappingNet`` (paper, section 1.2, Fig. 1): a fully connected network 11 → 6 → 6 → 16 on
min-max scaled glove angles and Allegro angles; the hidden width 6 is the knee of the PCA of the
glove data (≈ 98 % of the variance in 6 components). The paper does not name the activation;
``tanh`` is used (``MappingConfig.activation``): a 6-wide ReLU bottleneck easily loses units
for good (dead ReLUs), and the map from joint angles to joint angles is smooth.

Rivals, evaluated on the same held-out pairs by :func:`compare_mappings`:

``RidgeMapping``
    An affine map fitted in closed form (ridge regression on the same min-max scaled inputs,
    unpenalised intercept) — the linear baseline a network has to beat.
``kinematics.FingertipRetargeter``
    Calibration-free: a human hand model driven by the glove, its fingertips retargeted onto
    the Allegro by damped least squares on Pinocchio Jacobians (nothing is learned).

The paper reports an RMSE of 0.0873–0.0933 rad over all joints for its network.
"""

from __future__ import annotations

import enum
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray
from torch import nn

from models.base import NetworkModel, config_from_dict, config_to_dict, init_linear_
from models.pipeline import MinMaxScaler
from models.presets import ModelKind, Preset, preset_config
from models.training import ScalingMode, TrainConfig, TrainData

__all__ = [
    "Activation",
    "MappingConfig",
    "MappingMLP",
    "MappingNet",
    "MappingScore",
    "RidgeMapping",
    "compare_mappings",
    "mapping_pairs",
]

N_GLOVE, N_ALLEGRO = 11, 16


class Activation(str, enum.Enum):
    """Hidden-layer activation of ``MappingNet``."""

    TANH = "tanh"
    RELU = "relu"


@dataclass(frozen=True)
class MappingConfig:
    """Architecture of ``MappingNet``."""

    hidden: int = 6  # width of each hidden layer: the PCA knee of the glove data (paper)
    layers: int = 2  # hidden layers: 11 → 6 → 6 → 16
    activation: Activation = Activation.TANH  # not stated in the paper; see the module docstring

    def __post_init__(self) -> None:
        object.__setattr__(self, "activation", Activation(self.activation))
        if self.hidden < 1 or self.layers < 1:
            raise ValueError(f"MappingConfig: hidden and layers must be >= 1, got {self}")


class MappingMLP(nn.Module):
    """(B, 11) scaled glove angles → (B, 16) scaled Allegro angles."""

    def __init__(self, config: MappingConfig | None = None, generator: torch.Generator | None = None):
        super().__init__()
        cfg = config or MappingConfig()
        widths = (N_GLOVE, *([cfg.hidden] * cfg.layers))
        self.hidden = nn.ModuleList(nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:]))
        self.out = nn.Linear(widths[-1], N_ALLEGRO)
        self.act = torch.tanh if cfg.activation is Activation.TANH else torch.relu
        for layer in (*self.hidden, self.out):
            init_linear_(layer, generator)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for lin in self.hidden:
            x = self.act(lin(x))  # (B, hidden)
        return self.out(x)  # (B, 16)


def _rows(a: Any, width: int, what: str) -> NDArray[np.float64]:
    if isinstance(a, (list, tuple)):
        a = np.concatenate([np.asarray(p, dtype=np.float64) for p in a]) if a else np.empty((0, width))
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != width or not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite with shape (N, {width}), got {arr.shape}")
    return arr


class MappingNet(NetworkModel):
    """The paper's glove → Allegro network, 11 → 6 → 6 → 16 (rad → rad).

    Parameters
    ----------
    config : MappingConfig, optional
    train_config : TrainConfig, optional
        Schedule (default: the ``standard`` preset's for ``mapping``).
    name : str

    Attributes
    ----------
    net_ : MappingMLP
    x_scaler_, y_scaler_ : MinMaxScaler
        Per-joint scalers of q_dhg and q_arh, fitted on the training pairs.
    train_result_ : TrainResult
    """

    arch: ClassVar[str] = "MappingNet"
    kind: ClassVar[ModelKind] = ModelKind.MAPPING

    def __init__(
        self,
        config: MappingConfig | None = None,
        train_config: TrainConfig | None = None,
        name: str = "MappingNet",
    ) -> None:
        self.config = config or MappingConfig()
        self.train_config = train_config
        self.name = name

    def get_params(self) -> dict[str, Any]:
        return {"config": config_to_dict(self.config)}

    @classmethod
    def _from_params(cls, params: Mapping[str, Any]) -> MappingNet:
        return cls(config=config_from_dict(MappingConfig, params["config"]))

    def _build_net(self, generator: torch.Generator | None) -> MappingMLP:
        return MappingMLP(self.config, generator)

    def fit(
        self,
        q_dhg: ArrayLike | Sequence[ArrayLike],
        q_arh: ArrayLike | Sequence[ArrayLike],
        val: tuple[Any, Any] | None = None,
    ) -> MappingNet:
        """Train on glove/Allegro pairs.

        Parameters
        ----------
        q_dhg : array_like, shape (N, 11), or a list of such arrays
            Glove angles, rad.
        q_arh : array_like, shape (N, 16), or a list
            Allegro angles, rad, paired frame by frame.
        val : (q_dhg, q_arh), optional
            Validation pairs (early stopping).
        """
        x, y = _rows(q_dhg, N_GLOVE, "q_dhg"), _rows(q_arh, N_ALLEGRO, "q_arh")
        if x.shape[0] != y.shape[0]:
            raise ValueError(f"q_dhg and q_arh must pair frame by frame: {x.shape[0]} vs {y.shape[0]}")
        xv = yv = None
        if val is not None:
            xv, yv = _rows(val[0], N_GLOVE, "val q_dhg"), _rows(val[1], N_ALLEGRO, "val q_arh")
        self._fit_net(TrainData(x, y, xv, yv, ScalingMode.PER_FEATURE))
        return self

    def predict(self, q_dhg: ArrayLike) -> NDArray[np.float64]:
        """Allegro angles (N, 16) (or (16,) for one frame), rad."""
        net = self._check_net()
        g = np.asarray(q_dhg, dtype=np.float64)
        single = g.ndim == 1
        g2 = _rows(g[None] if single else g, N_GLOVE, "q_dhg")
        xs = torch.from_numpy(self.x_scaler_.transform(g2).astype(np.float32))  # (N, 11)
        with torch.inference_mode():
            y = net(xs).double().numpy()  # (N, 16)
        out = self.y_scaler_.inverse_transform(y)  # type: ignore[union-attr]
        return out[0] if single else out


@dataclass
class RidgeMapping:
    """Affine glove → Allegro map by ridge regression (closed form), rad → rad.

    Inputs are min-max scaled (``models.pipeline.MinMaxScaler``, fitted on the training
    pairs); the intercept is not penalised. Solves (XᵀX + αI) W = XᵀY on centred data.

    Attributes
    ----------
    scaler_ : MinMaxScaler
    coef_ : ndarray, shape (11, 16)
        rad per unit of scaled input.
    intercept_ : ndarray, shape (16,)
    """

    alpha: float = 1e-3  # ridge penalty on the scaled inputs
    name: str = "RidgeMapping"
    scaler_: MinMaxScaler | None = field(default=None, init=False, repr=False)
    coef_: NDArray[np.float64] | None = field(default=None, init=False, repr=False)
    intercept_: NDArray[np.float64] | None = field(default=None, init=False, repr=False)

    def fit(self, q_dhg: ArrayLike | Sequence[ArrayLike], q_arh: ArrayLike | Sequence[ArrayLike]) -> RidgeMapping:
        x, y = _rows(q_dhg, N_GLOVE, "q_dhg"), _rows(q_arh, N_ALLEGRO, "q_arh")
        if x.shape[0] != y.shape[0] or x.shape[0] < 2:
            raise ValueError("RidgeMapping.fit needs at least 2 pairs, paired frame by frame")
        self.scaler_ = MinMaxScaler(allow_constant=True).fit(x)
        xs = self.scaler_.transform(x)
        xm, ym = xs.mean(axis=0), y.mean(axis=0)
        xc, yc = xs - xm, y - ym  # centred: the intercept is not penalised
        # (XᵀX + αI) W = XᵀY
        self.coef_ = np.linalg.solve(xc.T @ xc + self.alpha * np.eye(N_GLOVE), xc.T @ yc)
        self.intercept_ = ym - xm @ self.coef_
        return self

    def predict(self, q_dhg: ArrayLike) -> NDArray[np.float64]:
        if self.coef_ is None or self.scaler_ is None:
            raise RuntimeError("RidgeMapping is not fitted yet: call fit(q_dhg, q_arh) first")
        g = np.asarray(q_dhg, dtype=np.float64)
        return self.scaler_.transform(g) @ self.coef_ + self.intercept_


@dataclass(frozen=True)
class MappingScore:
    """One mapping on the held-out pairs.

    Attributes
    ----------
    name : str
    rmse_joint : ndarray, shape (16,)
        RMSE per Allegro joint, rad.
    rmse : float
        RMSE over all joints and frames, rad.
    us_per_frame : float
        Time per frame of the per-frame call (µs): ``predict`` of one row for the networks and
        ridge, one warm-started ``step`` for the retargeter.
    fit_s : float
        Fitting time, s (0 for the retargeter, which learns nothing).
    n : int
        Held-out frames.
    """

    name: str
    rmse_joint: NDArray[np.float64]
    rmse: float
    us_per_frame: float
    fit_s: float
    n: int

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "rmse": self.rmse,
            "rmse_joint": [float(v) for v in self.rmse_joint],
            "us_per_frame": self.us_per_frame,
            "fit_s": self.fit_s,
            "n": self.n,
        }


def mapping_pairs(items: Sequence[Any]) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """(q_dhg, q_arh) per session, from sessions (objects with ``.q_dhg``, ``.q_arh``) or pairs.

    Raises
    ------
    ValueError
        If an item has no glove or no Allegro angles (the message names it).
    """
    out = []
    for it in items:
        if isinstance(it, tuple):
            g, a = it
        else:
            g, a = getattr(it, "q_dhg", None), getattr(it, "q_arh", None)
            if g is None or a is None:
                raise ValueError(
                    f"session {getattr(it, 'name', '?')!r} lacks q_dhg or q_arh: the mapping"
                    " needs both"
                )
        out.append((_rows(g, N_GLOVE, "q_dhg"), _rows(a, N_ALLEGRO, "q_arh")))
    return out


def _rmse(pred: NDArray[np.float64], true: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    err2 = (pred - true) ** 2  # (N, 16)
    return np.sqrt(err2.mean(axis=0)), float(np.sqrt(err2.mean()))


def _per_frame_us(fn: Any, rows: NDArray[np.float64], n: int = 200) -> float:
    k = min(n, rows.shape[0])
    t0 = time.perf_counter()
    for i in range(k):
        fn(rows[i])
    return (time.perf_counter() - t0) / max(k, 1) * 1e6


def compare_mappings(
    train: Sequence[Any],
    test: Sequence[Any],
    val: Sequence[Any] | None = None,
    *,
    preset: Preset | str = Preset.STANDARD,
    train_config: TrainConfig | None = None,
    retargeter: Any = None,
    timing_frames: int = 200,
) -> list[MappingScore]:
    """Fit ``MappingNet`` and ``RidgeMapping`` on ``train``; score them and the retargeter on
    the same ``test`` pairs.

    Parameters
    ----------
    train, test : sequence of sessions (``.q_dhg``, ``.q_arh``) or of (q_dhg, q_arh) pairs
    val : same, optional
        Early stopping of ``MappingNet`` (never scored).
    preset : Preset
        Training schedule of ``MappingNet`` (unless ``train_config`` is given).
    retargeter : FingertipRetargeter, optional
        Built with the default hand model if not given. It runs each test session as one
        warm-started sequence (``reset()`` at the start of each).
    timing_frames : int
        Frames timed per model for ``us_per_frame``.

    Returns
    -------
    list of MappingScore
        ``MappingNet``, ``RidgeMapping``, ``FingertipRetargeter``, in that order.
    """
    from kinematics.retarget import FingertipRetargeter

    tr, te = mapping_pairs(train), mapping_pairs(test)
    if not tr or not te:
        raise ValueError("compare_mappings needs training and test pairs")
    va = mapping_pairs(val) if val else None
    g_tr = np.concatenate([g for g, _ in tr])
    a_tr = np.concatenate([a for _, a in tr])
    g_te = np.concatenate([g for g, _ in te])
    a_te = np.concatenate([a for _, a in te])
    cfg = train_config or preset_config(preset, ModelKind.MAPPING)
    scores = []

    net = MappingNet(train_config=cfg)
    t0 = time.perf_counter()
    net.fit(g_tr, a_tr, None if va is None else ([g for g, _ in va], [a for _, a in va]))
    fit_s = time.perf_counter() - t0
    rj, r = _rmse(net.predict(g_te), a_te)
    scores.append(MappingScore("MappingNet", rj, r, _per_frame_us(net.predict, g_te, timing_frames), fit_s, len(g_te)))

    ridge = RidgeMapping()
    t0 = time.perf_counter()
    ridge.fit(g_tr, a_tr)
    fit_s = time.perf_counter() - t0
    rj, r = _rmse(ridge.predict(g_te), a_te)
    us = _per_frame_us(ridge.predict, g_te, timing_frames)
    scores.append(MappingScore("RidgeMapping", rj, r, us, fit_s, len(g_te)))

    rt = retargeter or FingertipRetargeter()
    pred = np.concatenate([rt.retarget(g) for g, _ in te])
    rj, r = _rmse(pred, a_te)
    rt.reset()
    us = _per_frame_us(rt.step, te[0][0], timing_frames)
    scores.append(MappingScore("FingertipRetargeter", rj, r, us, 0.0, len(g_te)))
    return scores
