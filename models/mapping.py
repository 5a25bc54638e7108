"""Glove → Allegro joint mapping: the paper's MappingNet and its two rivals, on one scorecard.

``MappingNet`` (paper, section 1.2, Fig. 1): a fully connected network G → 6 → 6 → 16 on
min-max scaled glove readings and Allegro angles, G the glove's channel count (the Dexmo's 11 in
the paper; any width here, taken from the training pairs and kept in the checkpoint); the
hidden width 6 is the knee of the PCA of the paper's glove data (≈ 98 % of the variance in 6
components; ``MappingConfig.hidden`` sets another). The paper does not name the activation;
``tanh`` is used (``MappingConfig.activation``): a 6-wide ReLU bottleneck easily loses units
for good (dead ReLUs), and the map from joint angles to joint angles is smooth.

Rivals, evaluated on the same held-out pairs by :func:`compare_mappings`:

``MeanPose``
    The yardstick: the training pairs' mean Allegro pose, whatever the glove reads. A mapping
    that does not beat it learned nothing from the glove; each mapping's ``skill``
    (``MappingComparison.skill``) is 1 − MSE / MSE(MeanPose) on the same test pairs, as the ψ
    predictors' skill is against persistence.
``RidgeMapping``
    An affine map fitted in closed form (ridge regression on the same min-max scaled inputs,
    unpenalised intercept) — the linear baseline a network has to beat.
``kinematics.FingertipRetargeter``
    Calibration-free: a human hand model driven by the glove, its fingertips retargeted onto
    the Allegro by damped least squares on Pinocchio Jacobians (nothing is learned). It reads
    the Dexmo's 11 angles by name, so it runs only on that layout
    (``kinematics.dexmo_layout_problem``); on another glove it is skipped with the reason.

Pairs are frames where both the glove and the Allegro have a reading: a frame where either is a
row of NaN (an imported recording's dropout, docs/architecture.md "Dataset format") is dropped from fitting
and scoring, and counted (``MappingComparison.dropped``).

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

from estimators.saving import config_from_dict, config_to_dict
from models.base import NetworkModel, init_linear_
from models.inference import PlannedModule, dense_plan, scaled_plan
from models.pipeline import MinMaxScaler
from models.presets import ModelKind, Preset, preset_config
from models.training import ScalingMode, TrainConfig, TrainData

__all__ = [
    "Activation",
    "MappingComparison",
    "MappingConfig",
    "MappingMLP",
    "MappingNet",
    "MappingScore",
    "MeanPose",
    "RidgeMapping",
    "compare_mappings",
    "glove_layout",
    "mapping_pairs",
    "mapping_skill",
]

#: The Dexmo's channel count: the glove width of a network built before any data (and of every
#: checkpoint written before the width was stored); the Allegro's joint count.
N_GLOVE, N_ALLEGRO = 11, 16


class Activation(str, enum.Enum):
    """Hidden-layer activation of ``MappingNet``."""

    TANH = "tanh"
    RELU = "relu"


@dataclass(frozen=True)
class MappingConfig:
    """Architecture of ``MappingNet``."""

    hidden: int = 6  # width of each hidden layer: the PCA knee of the glove data (paper)
    layers: int = 2  # hidden layers: G → 6 → 6 → 16
    activation: Activation = Activation.TANH  # not stated in the paper; see the module docstring

    def __post_init__(self) -> None:
        object.__setattr__(self, "activation", Activation(self.activation))
        if self.hidden < 1 or self.layers < 1:
            raise ValueError(f"MappingConfig: hidden and layers must be >= 1, got {self}")


class MappingMLP(PlannedModule, nn.Module):
    """(B, G) scaled glove readings → (B, 16) scaled Allegro angles (G = ``n_glove``).

    ``numpy_plan()``: the same for one vector in numpy (``models.inference``).
    """

    _plan_builder = dense_plan

    def __init__(
        self,
        config: MappingConfig | None = None,
        generator: torch.Generator | None = None,
        n_glove: int = N_GLOVE,
    ):
        super().__init__()
        cfg = config or MappingConfig()
        widths = (int(n_glove), *([cfg.hidden] * cfg.layers))
        self.hidden = nn.ModuleList(nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:]))
        self.out = nn.Linear(widths[-1], N_ALLEGRO)
        self.act = torch.tanh if cfg.activation is Activation.TANH else torch.relu
        for layer in (*self.hidden, self.out):
            init_linear_(layer, generator)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for lin in self.hidden:
            x = self.act(lin(x))  # (B, hidden)
        return self.out(x)  # (B, 16)


def _rows(a: Any, width: int | None, what: str) -> NDArray[np.float64]:
    """One finite (N, width) array from an array or a list of them; ``width=None``: any ≥ 1
    (a glove), the same for every array of the list."""
    if isinstance(a, (list, tuple)):
        parts = [np.asarray(p, dtype=np.float64) for p in a]
        widths = {p.shape[1] for p in parts if p.ndim == 2}
        if len(widths) > 1:
            raise ValueError(f"{what}: the arrays have different widths {sorted(widths)}")
        a = np.concatenate(parts) if parts else np.empty((0, width or 0))
    arr = np.asarray(a, dtype=np.float64)
    want = width if width is not None else "G"
    if arr.ndim != 2 or (arr.shape[1] != width if width is not None else arr.shape[1] < 1):
        raise ValueError(f"{what} must be finite with shape (N, {want}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(
            f"{what} must be finite with shape (N, {want}); it holds NaN or inf (drop dropout frames"
            " first: mapping_pairs does)"
        )
    return arr


class MappingNet(NetworkModel):
    """The paper's glove → Allegro network, G → 6 → 6 → 16 (glove readings → rad).

    Parameters
    ----------
    config : MappingConfig, optional
    train_config : TrainConfig, optional
        Schedule (default: the ``standard`` preset's for ``mapping``).
    name : str

    Attributes
    ----------
    n_glove_ : int or None
        G, the glove's channel count, taken from the training pairs by ``fit`` (and from the
        checkpoint by ``load``; 11 for a checkpoint written before it was stored). None before.
    net_ : MappingMLP
    x_scaler_, y_scaler_ : MinMaxScaler
        Per-channel scalers of q_dhg and q_arh, fitted on the training pairs.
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
        self.n_glove_: int | None = None

    @property
    def n_glove(self) -> int:
        """G, the input width of the network: ``n_glove_``, or the Dexmo's 11 before ``fit``."""
        return N_GLOVE if self.n_glove_ is None else self.n_glove_

    def get_params(self) -> dict[str, Any]:
        return {"config": config_to_dict(self.config), "n_glove": self.n_glove}

    @classmethod
    def _from_params(cls, params: Mapping[str, Any]) -> MappingNet:
        model = cls(config=config_from_dict(MappingConfig, params["config"]))
        g = params.get("n_glove", N_GLOVE)  # absent from checkpoints of the 11-channel days
        if isinstance(g, bool) or not isinstance(g, (int, float)) or g < 1:
            raise ValueError(f"n_glove must be a channel count >= 1, got {g!r}")
        model.n_glove_ = int(g)
        return model

    def _build_net(self, generator: torch.Generator | None) -> MappingMLP:
        return MappingMLP(self.config, generator, n_glove=self.n_glove)

    def fit(
        self,
        q_dhg: ArrayLike | Sequence[ArrayLike],
        q_arh: ArrayLike | Sequence[ArrayLike],
        val: tuple[Any, Any] | None = None,
    ) -> MappingNet:
        """Train on glove/Allegro pairs; the network's input width G is that of ``q_dhg``.

        Parameters
        ----------
        q_dhg : array_like, shape (N, G), or a list of such arrays
            Glove readings (finite; ``mapping_pairs`` drops dropout frames), any width G ≥ 1.
        q_arh : array_like, shape (N, 16), or a list
            Allegro angles, rad, paired frame by frame.
        val : (q_dhg, q_arh), optional
            Validation pairs (early stopping), the same G.

        Changes ``n_glove_`` (to G) and the fitted attributes.
        """
        x, y = _rows(q_dhg, None, "q_dhg"), _rows(q_arh, N_ALLEGRO, "q_arh")
        if x.shape[0] != y.shape[0]:
            raise ValueError(f"q_dhg and q_arh must pair frame by frame: {x.shape[0]} vs {y.shape[0]}")
        xv = yv = None
        if val is not None:
            xv, yv = _rows(val[0], x.shape[1], "val q_dhg"), _rows(val[1], N_ALLEGRO, "val q_arh")
        self.n_glove_ = int(x.shape[1])
        self._fit_net(TrainData(x, y, xv, yv, ScalingMode.PER_FEATURE))
        return self

    def predict(self, q_dhg: ArrayLike) -> NDArray[np.float64]:
        """Allegro angles (N, 16) (or (16,) for one frame), rad, of glove readings (N, G) or (G,)."""
        net = self._check_net()
        g = np.asarray(q_dhg, dtype=np.float64)
        single = g.ndim == 1
        g2 = _rows(g[None] if single else g, self.n_glove, "q_dhg")
        xs = torch.from_numpy(self.x_scaler_.transform(g2).astype(np.float32))  # (N, G)
        with torch.inference_mode():
            y = net(xs).double().numpy()  # (N, 16)
        out = self.y_scaler_.inverse_transform(y)  # type: ignore[union-attr]
        return out[0] if single else out

    def predict_one(self, q_dhg: ArrayLike) -> NDArray[np.float64]:
        """Allegro angles (16,), rad, of one glove reading (G,): the control loop's per-frame
        call, in numpy with the scalers folded in (``models.inference``); equals
        ``predict(q_dhg)`` to float32 rounding, without its checks."""
        self._check_net()
        return scaled_plan(self)(np.asarray(q_dhg, dtype=np.float64).reshape(-1))


@dataclass
class RidgeMapping:
    """Affine glove → Allegro map by ridge regression (closed form), glove readings → rad.

    Inputs (any width G) are min-max scaled (``models.pipeline.MinMaxScaler``, fitted on the
    training pairs); the intercept is not penalised. Solves (XᵀX + αI) W = XᵀY on centred data.

    Attributes
    ----------
    scaler_ : MinMaxScaler
    coef_ : ndarray, shape (G, 16)
        rad per unit of scaled input.
    intercept_ : ndarray, shape (16,)
    """

    alpha: float = 1e-3  # ridge penalty on the scaled inputs
    name: str = "RidgeMapping"
    scaler_: MinMaxScaler | None = field(default=None, init=False, repr=False)
    coef_: NDArray[np.float64] | None = field(default=None, init=False, repr=False)
    intercept_: NDArray[np.float64] | None = field(default=None, init=False, repr=False)

    def fit(self, q_dhg: ArrayLike | Sequence[ArrayLike], q_arh: ArrayLike | Sequence[ArrayLike]) -> RidgeMapping:
        x, y = _rows(q_dhg, None, "q_dhg"), _rows(q_arh, N_ALLEGRO, "q_arh")
        if x.shape[0] != y.shape[0] or x.shape[0] < 2:
            raise ValueError("RidgeMapping.fit needs at least 2 pairs, paired frame by frame")
        self.scaler_ = MinMaxScaler(allow_constant=True).fit(x)
        xs = self.scaler_.transform(x)  # (N, G)
        xm, ym = xs.mean(axis=0), y.mean(axis=0)
        xc, yc = xs - xm, y - ym  # centred: the intercept is not penalised
        # (XᵀX + αI) W = XᵀY
        self.coef_ = np.linalg.solve(xc.T @ xc + self.alpha * np.eye(x.shape[1]), xc.T @ yc)  # (G, 16)
        self.intercept_ = ym - xm @ self.coef_
        return self

    def predict(self, q_dhg: ArrayLike) -> NDArray[np.float64]:
        """Allegro angles (N, 16) (or (16,)), rad, of glove readings (N, G) (or (G,))."""
        if self.coef_ is None or self.scaler_ is None:
            raise RuntimeError("RidgeMapping is not fitted yet: call fit(q_dhg, q_arh) first")
        g = np.asarray(q_dhg, dtype=np.float64)
        if g.shape[-1:] != self.coef_.shape[:1]:
            raise ValueError(f"q_dhg must have {self.coef_.shape[0]} channels (as fitted), got shape {g.shape}")
        return self.scaler_.transform(g) @ self.coef_ + self.intercept_


@dataclass
class MeanPose:
    """The baseline mapping: the training pairs' mean Allegro pose for every glove reading, rad.

    It reads the glove only for its width (``predict`` checks it); the prediction is the same
    pose whatever the readings, so its held-out MSE is what a mapping must beat to have learned
    anything from the glove (the denominator of ``MappingComparison.skill``).

    Attributes
    ----------
    n_glove_ : int
        G, the glove's channel count of the training pairs.
    mean_ : ndarray, shape (16,)
        Mean Allegro pose of the training pairs, rad.
    """

    name: str = "MeanPose"
    n_glove_: int | None = field(default=None, init=False, repr=False)
    mean_: NDArray[np.float64] | None = field(default=None, init=False, repr=False)

    def fit(self, q_dhg: ArrayLike | Sequence[ArrayLike], q_arh: ArrayLike | Sequence[ArrayLike]) -> MeanPose:
        """Learn the mean pose of ``q_arh`` (N, 16), rad, paired with ``q_dhg`` (N, G) (G kept).

        Changes ``n_glove_`` and ``mean_``.
        """
        x, y = _rows(q_dhg, None, "q_dhg"), _rows(q_arh, N_ALLEGRO, "q_arh")
        if x.shape[0] != y.shape[0] or x.shape[0] < 1:
            raise ValueError(f"MeanPose.fit needs at least 1 pair, paired frame by frame: {x.shape[0]} vs {y.shape[0]}")
        self.n_glove_ = int(x.shape[1])
        self.mean_ = y.mean(axis=0)  # (16,)
        return self

    def predict(self, q_dhg: ArrayLike) -> NDArray[np.float64]:
        """The mean pose (N, 16) (or (16,) for one frame), rad, for glove readings (N, G) (or (G,))."""
        if self.mean_ is None or self.n_glove_ is None:
            raise RuntimeError("MeanPose is not fitted yet: call fit(q_dhg, q_arh) first")
        g = np.asarray(q_dhg, dtype=np.float64)
        if g.ndim not in (1, 2) or g.shape[-1] != self.n_glove_:
            raise ValueError(f"q_dhg must have {self.n_glove_} channels (as fitted), got shape {g.shape}")
        if g.ndim == 1:
            return self.mean_.copy()
        return np.broadcast_to(self.mean_, (g.shape[0], N_ALLEGRO)).copy()  # (N, 16)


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

    @property
    def mse(self) -> float:
        """MSE over all joints and frames, rad² (the mean of ``rmse_joint``²: every joint has
        the same n frames)."""
        return float(np.mean(self.rmse_joint**2))

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "rmse": self.rmse,
            "rmse_joint": [float(v) for v in self.rmse_joint],
            "us_per_frame": self.us_per_frame,
            "fit_s": self.fit_s,
            "n": self.n,
        }


def _pair_of(it: Any) -> tuple[Any, Any, str]:
    """(q_dhg, q_arh, name) of a session (``.q_dhg``, ``.q_arh``) or of a pair."""
    if isinstance(it, tuple):
        g, a = it
        return g, a, "pair"
    g, a = getattr(it, "q_dhg", None), getattr(it, "q_arh", None)
    name = getattr(it, "name", "?")
    if g is None or a is None:
        raise ValueError(f"session {name!r} lacks q_dhg or q_arh: the mapping needs both")
    return g, a, f"session {name!r}"


def _finite_pairs(g: Any, a: Any, what: str) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:
    """The frames of one session where glove and Allegro both have a reading, and how many
    frames were dropped (a row of NaN in either: a dropout)."""
    g2, a2 = np.asarray(g, dtype=np.float64), np.asarray(a, dtype=np.float64)
    if g2.ndim != 2 or g2.shape[1] < 1 or a2.ndim != 2 or a2.shape[1] != N_ALLEGRO:
        raise ValueError(f"{what}: q_dhg must have shape (N, G), q_arh (N, {N_ALLEGRO}); got {g2.shape}, {a2.shape}")
    if g2.shape[0] != a2.shape[0]:
        raise ValueError(f"{what}: q_dhg and q_arh must pair frame by frame: {g2.shape[0]} vs {a2.shape[0]}")
    if np.isinf(g2).any() or np.isinf(a2).any():
        raise ValueError(f"{what}: q_dhg or q_arh holds inf")
    keep = ~np.isnan(g2).any(axis=1) & ~np.isnan(a2).any(axis=1)  # (N,)
    return g2[keep], a2[keep], int(keep.size - keep.sum())


def glove_layout(items: Sequence[Any]) -> tuple[int | None, tuple[str, ...] | None]:
    """G and the channel names shared by every item (sessions or (q_dhg, q_arh) pairs).

    Names are compared where a session gives them (``meta["glove_joints"]``).

    Returns
    -------
    (int or None, tuple of str or None)
        G (None without items) and the names (None where no session gives them).

    Raises
    ------
    ValueError
        Naming the first item whose width or names differ from the first's, or that lacks
        q_dhg or q_arh.
    """
    width: tuple[int, str] | None = None
    names: tuple[tuple[str, ...], str] | None = None
    for it in items:
        g, _, what = _pair_of(it)
        shape = np.shape(g)
        if len(shape) == 2:
            if width is None:
                width = (int(shape[1]), what)
            elif shape[1] != width[0]:
                raise ValueError(
                    f"the glove data of one mapping comparison must share their width G: {width[1]} has"
                    f" {width[0]} channels, {what} {shape[1]}"
                )
        meta = getattr(it, "meta", None)
        given = meta.get("glove_joints") if isinstance(meta, Mapping) else None
        if given:
            given = tuple(str(x) for x in given)
            if names is None:
                names = (given, what)
            elif given != names[0]:
                a, b = names[0], given
                k = next((i for i, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
                raise ValueError(
                    "the glove data of one mapping comparison must share their channels (glove_joints):"
                    f" {names[1]} names {len(a)} ({', '.join(a[:3])} …), {what} {len(b)} ({', '.join(b[:3])} …),"
                    f" first different at channel {k}"
                )
    return (None if width is None else width[0]), (None if names is None else names[0])


def mapping_pairs(items: Sequence[Any]) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """(q_dhg, q_arh) per session, from sessions (objects with ``.q_dhg``, ``.q_arh``) or pairs,
    without the frames where either is a row of NaN (a dropout).

    Returns
    -------
    list of (ndarray (n, G), ndarray (n, 16))
        Finite pairs, one entry per item (n may be 0 where every frame was a dropout).

    Raises
    ------
    ValueError
        If an item has no glove or no Allegro angles (the message names it), arrays of the
        wrong shape or with inf, or items of different glove widths G or channel names.
    """
    glove_layout(items)
    out = []
    for it in items:
        g, a, what = _pair_of(it)
        g2, a2, _ = _finite_pairs(g, a, what)
        out.append((g2, a2))
    return out


def _dropped(items: Sequence[Any]) -> int:
    """Frames of ``items`` that ``mapping_pairs`` drops."""
    return sum(_finite_pairs(*_pair_of(it))[2] for it in items)


class MappingComparison(list):
    """What :func:`compare_mappings` returns: the list of ``MappingScore`` (``MappingNet``,
    ``RidgeMapping``, ``FingertipRetargeter`` where it ran, then the baseline ``MeanPose``), and
    what else it found.

    Attributes
    ----------
    baseline : str or None
        The name of the baseline row (``"MeanPose"``), None where the scores hold none.
    learned : tuple of str
        The mappings fitted to the glove (``MappingNet``, ``RidgeMapping``): those that must beat
        the baseline to have learned anything.
    skill : dict of str to float or None
        Per mapping, 1 − MSE / MSE(baseline) on the same test pairs: 0 for the baseline, 1 for a
        perfect map, below 0 where it does worse than the mean pose. None for every mapping where
        the baseline's MSE is 0 (a test of one pose, the training mean) or there is no baseline.
    channels : int
        G, the glove's channel count.
    glove_joints : tuple of str or None
        The channel names the sessions gave (None where none did).
    skipped : dict of str to str
        Mappings not run, with the reason (the retargeter on a glove that is not the Dexmo's).
    dropped : dict of str to int
        Frames dropped per part (``train``, ``val``, ``test``): a row of NaN in q_dhg or q_arh.
    """

    def __init__(
        self,
        scores: Sequence[MappingScore],
        channels: int,
        glove_joints: tuple[str, ...] | None,
        skipped: Mapping[str, str],
        dropped: Mapping[str, int],
        baseline: str | None = None,
        learned: Sequence[str] = (),
    ) -> None:
        super().__init__(scores)
        self.baseline = baseline
        self.learned = tuple(learned)
        self.skill = mapping_skill(scores, baseline)
        self.channels = channels
        self.glove_joints = glove_joints
        self.skipped = dict(skipped)
        self.dropped = dict(dropped)


def mapping_skill(scores: Sequence[MappingScore], baseline: str | None = "MeanPose") -> dict[str, float | None]:
    """Skill of each mapping against the baseline row: 1 − MSE / MSE(baseline).

    Parameters
    ----------
    scores : sequence of MappingScore
        Scored on the same test pairs.
    baseline : str or None
        The name of the baseline row among ``scores``.

    Returns
    -------
    dict of str to float or None
        Per score's name; None throughout where the baseline is absent or its MSE is 0 (the
        ratio is undefined).
    """
    base = next((s for s in scores if s.name == baseline), None)
    mse0 = None if base is None else base.mse
    if mse0 is None or not mse0 > 0:
        return {s.name: None for s in scores}
    # skill = 1 − MSE / MSE_mean
    return {s.name: 1.0 - s.mse / mse0 for s in scores}


def _rmse(pred: NDArray[np.float64], true: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    err2 = (pred - true) ** 2  # (N, 16)
    return np.sqrt(err2.mean(axis=0)), float(np.sqrt(err2.mean()))


def _per_frame_us(fn: Any, rows: NDArray[np.float64], n: int = 200) -> float:
    k = min(n, rows.shape[0])
    t0 = time.perf_counter()
    for i in range(k):
        fn(rows[i])
    return (time.perf_counter() - t0) / max(k, 1) * 1e6


def _closed_form_score(name: str, model: Any, train: tuple, test: tuple, timing_frames: int) -> MappingScore:
    """Fit a mapping with ``fit(q_dhg, q_arh)`` / ``predict(q_dhg)`` on the training pairs and
    score it on the test pairs (RMSE, per-frame call time, fit time)."""
    t0 = time.perf_counter()
    model.fit(*train)
    fit_s = time.perf_counter() - t0
    rj, r = _rmse(model.predict(test[0]), test[1])
    return MappingScore(name, rj, r, _per_frame_us(model.predict, test[0], timing_frames), fit_s, len(test[0]))


def compare_mappings(
    train: Sequence[Any],
    test: Sequence[Any],
    val: Sequence[Any] | None = None,
    *,
    preset: Preset | str = Preset.STANDARD,
    train_config: TrainConfig | None = None,
    config: MappingConfig | None = None,
    retargeter: Any = None,
    timing_frames: int = 200,
) -> MappingComparison:
    """Fit ``MappingNet``, ``RidgeMapping`` and the ``MeanPose`` baseline on ``train``; score
    them and the retargeter on the same ``test`` pairs, with each one's skill against
    ``MeanPose``.

    Frames where q_dhg or q_arh is a row of NaN are dropped from every part (counted in
    ``dropped``). Every session of the comparison must share the glove's width G and, where
    sessions name them (``meta["glove_joints"]``), its channel names.

    Parameters
    ----------
    train, test : sequence of sessions (``.q_dhg``, ``.q_arh``) or of (q_dhg, q_arh) pairs
    val : same, optional
        Early stopping of ``MappingNet`` (never scored).
    preset : Preset
        Training schedule of ``MappingNet`` (unless ``train_config`` is given).
    config : MappingConfig, optional
        ``MappingNet``'s architecture (default: the paper's, hidden width 6; e.g. the knee of the
        glove's PCA, ``evaluation.metrics.knee``, for another glove).
    retargeter : FingertipRetargeter, optional
        Built with the default hand model if not given. It runs each test session as one
        warm-started sequence (``reset()`` at the start of each), on the Dexmo's layout only
        (11 channels, ``DEXMO_JOINTS`` order): on another glove it is skipped with the reason.
    timing_frames : int
        Frames timed per model for ``us_per_frame``.

    Returns
    -------
    MappingComparison
        A list of ``MappingScore``: ``MappingNet``, ``RidgeMapping``, ``FingertipRetargeter``
        (where it ran), ``MeanPose``, in that order (the baseline last, so that the rows of the
        rivals keep their places); with ``skill``, ``baseline``, ``learned``, ``channels``,
        ``glove_joints``, ``skipped`` and ``dropped``.

    Raises
    ------
    ValueError
        Without training or test pairs (after dropping), or if the sessions' gloves differ.
    """
    from kinematics.retarget import FingertipRetargeter

    parts = {"train": list(train), "val": list(val or []), "test": list(test)}
    channels, names = glove_layout([it for p in parts.values() for it in p])
    tr, te = mapping_pairs(parts["train"]), mapping_pairs(parts["test"])
    va = mapping_pairs(parts["val"]) if val else None
    dropped = {k: _dropped(v) for k, v in parts.items()}
    if not tr or not te or not sum(len(g) for g, _ in tr) or not sum(len(g) for g, _ in te):
        raise ValueError(f"compare_mappings needs training and test pairs (frames dropped as dropouts: {dropped})")
    g_tr = np.concatenate([g for g, _ in tr])
    a_tr = np.concatenate([a for _, a in tr])
    g_te = np.concatenate([g for g, _ in te])
    a_te = np.concatenate([a for _, a in te])
    if va is not None and not sum(len(g) for g, _ in va):
        va = None
    cfg = train_config or preset_config(preset, ModelKind.MAPPING)
    scores = []

    net = MappingNet(config, train_config=cfg)
    t0 = time.perf_counter()
    net.fit(g_tr, a_tr, None if va is None else ([g for g, _ in va], [a for _, a in va]))
    fit_s = time.perf_counter() - t0
    rj, r = _rmse(net.predict(g_te), a_te)
    scores.append(MappingScore("MappingNet", rj, r, _per_frame_us(net.predict, g_te, timing_frames), fit_s, len(g_te)))

    scores.append(_closed_form_score("RidgeMapping", RidgeMapping(), (g_tr, a_tr), (g_te, a_te), timing_frames))

    skipped: dict[str, str] = {}
    why = FingertipRetargeter.layout_problem(int(g_tr.shape[1]), names)
    if why is not None:
        skipped["FingertipRetargeter"] = why
    else:
        rt = retargeter or FingertipRetargeter()
        pred = np.concatenate([rt.retarget(g) for g, _ in te])
        rj, r = _rmse(pred, a_te)
        rt.reset()
        first = next(g for g, _ in te if len(g))
        us = _per_frame_us(rt.step, first, timing_frames)
        scores.append(MappingScore("FingertipRetargeter", rj, r, us, 0.0, len(g_te)))

    # the baseline last: it draws no random numbers, so the rows above are as they were without it
    scores.append(_closed_form_score("MeanPose", MeanPose(), (g_tr, a_tr), (g_te, a_te), timing_frames))
    return MappingComparison(
        scores,
        int(channels or g_tr.shape[1]),
        names,
        skipped,
        dropped,
        baseline="MeanPose",
        learned=("MappingNet", "RidgeMapping"),
    )
