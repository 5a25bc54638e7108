"""A multi-horizon encoder: ψ̂[n + 1] … ψ̂[n + M] from one network, any horizon in between.

The paper's encoder (``models.encoder``) forecasts one lookahead m, fixed when it is trained; to
compare it with the filters at varying horizons (issue 17) one would train one encoder per m.
:class:`MultiHorizonEncoderPredictor` is the same network — the same blocks, pooling and MLP
head, built by :class:`~models.encoder.EncoderNet` — whose last linear layer has M outputs
instead of one, trained once for the horizons h = 1 … M. Everything else is the encoder's: the
windows of r frames, the missing data (forward fill, NaN before the first observation), the
ring buffer and the numpy plan of ``step`` (``EncoderPlan.vector``: the head's last layer has M
rows), checkpoints.

What it learns differs from the paper encoder's, because one loss serves M horizons whose errors
differ by a factor of 30 or more (ψ moves ~h times as far in h frames). Trained on ψ[n + h] on
one shared min-max scale of ψ (as the paper encoder is), the far horizons' errors made the loss,
the near ones were neglected, and the forecast at h = 1 was worse than persistence. So, with
x_last the window's last (forward-filled) value:

- targets: the displacements d_h = ψ[n + h] − x_last, each divided by s_h, its RMS over the
  training windows (:func:`_displacement_scaler`) — persistence's RMS error at h. The loss, the
  mean over h of the MSE of the scaled outputs, is the mean over h of each horizon's MSE
  relative to persistence's: every horizon counts alike, and a network whose outputs are 0 is
  persistence at every horizon (the forecast is x_last + s_h · output h);
- input: the window relative to its last value, (ψ[n − j] − x_last) / s, s the power of two
  nearest those values' RMS (:func:`_input_scaler`, kept as ``x_scaler_``: ψ ↦ ψ / s). The
  network then sees the motion at its own scale (of order 1) rather than a level on a range
  ~100 times the motion of a frame, and forecasts the same motion alike wherever ψ is; s being a
  power of two, the scaling is exact, and h = 0 is the last observation bit for bit.

On the default synthetic world (M = 24 at 30 fps, ψ_vis) this took the test RMSE at m = 1 from
2.59° to 0.74° (persistence 1.53°, the paper encoder trained at m = 1 1.17°) and at m = 3 from
2.82° to 1.53° (paper encoder 2.09°); the displacement targets alone (absolute input) gave
0.80° and 1.78°.

It takes a horizon in seconds, as the filters do (``takes_horizon``, ``estimators.interface``):
``step(z, horizon=τ)``, ``predict_series(series, horizons)`` (one τ per frame) and
``forecast_at(τ)`` (from the current window, without stepping). τ becomes h = τ / dt frames,
dt = 1 / ``fps`` (the training data's frame rate, checked at ``fit``), and the forecast at h is
the linear interpolation between the forecasts at ⌊h⌋ and ⌈h⌉:

- h a whole number k in 1 … M: x_last + displacement k exactly (within ``HORIZON_SNAP`` =
  1e-9 frames of a whole number h is that number, as the filters split a horizon, so that
  τ = k·dt lands on displacement k despite the rounding of k·dt / dt);
- 0 ≤ h < 1: between the window's last observation (h = 0: persistence, the last finite
  observation, exactly: displacement 0) and x_last + displacement 1;
- h > M: clamped to M — x_last + displacement M — and counted in
  :attr:`~MultiHorizonEncoderPredictor.n_clamped`: the network was not trained beyond M, and an
  evaluation must know it was asked (:meth:`~MultiHorizonEncoderPredictor.beyond_range` says
  beforehand which horizons will be clamped);
- τ negative, NaN, ±inf or beyond ``MAX_HORIZON``: ``ValueError``; not a number: ``TypeError``
  (the interface's ``check_horizon``; the state is unchanged).

For the fixed-m paper encoder, :func:`nearest_trained` picks, among the m it was trained for,
the one nearest to a horizon in seconds.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from estimators._models import HORIZON_SNAP, split_horizon
from estimators.interface import Series
from estimators.saving import config_from_dict, config_to_dict
from models.encoder import EncoderConfig, EncoderNet, EncoderPredictor, fill_missing
from models.pipeline import MinMaxScaler, sliding_targets, sliding_windows
from models.training import ScalingMode, TrainData

__all__ = ["MultiHorizonEncoderPredictor", "nearest_trained"]

#: How far a training series' frame period may be from 1 / fps (relative) before ``fit`` refuses.
_DT_TOLERANCE = 0.01


def nearest_trained(horizon_s: ArrayLike, fps: float, trained_ms: Sequence[int]) -> Any:
    """The lookahead among ``trained_ms`` nearest to each horizon, for a fixed-m predictor.

    Parameters
    ----------
    horizon_s : float or array_like
        Horizons τ in s (≥ 0).
    fps : float
        Frame rate (frames per s) the lookaheads are counted in: τ is τ / dt frames, dt = 1 / fps.
    trained_ms : sequence of int
        The lookaheads m (frames) predictors were trained for.

    Returns
    -------
    int or ndarray of int
        For each τ the m minimising |m − τ·fps|; a tie goes to the smaller m. An int for a
        scalar τ, else an array of the shape of ``horizon_s``.

    Examples
    --------
    >>> nearest_trained(0.2, 10.0, [1, 3, 5])   # 2 frames: a tie, the smaller m
    1
    >>> nearest_trained([0.0, 0.1, 0.4], 30.0, [1, 3, 5]).tolist()
    [1, 3, 5]
    """
    ms = np.unique(np.asarray(trained_ms, dtype=np.int64))  # sorted
    if ms.size == 0:
        raise ValueError("nearest_trained: trained_ms is empty")
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"nearest_trained: fps must be a positive number, got {fps!r}")
    tau = np.asarray(horizon_s, dtype=np.float64)
    if not np.all(np.isfinite(tau) & (tau >= 0)):
        raise ValueError("nearest_trained: horizons must be finite and >= 0 (s)")
    gap = np.abs(tau[..., None] / (1.0 / fps) - ms)  # (..., len(ms)) frames: τ / dt, as the filters
    best = ms[np.argmin(gap, axis=-1)]  # argmin takes the first, the smaller m, on a tie
    return int(best) if best.ndim == 0 else best


@dataclass(frozen=True)
class _GivenScalers(TrainData):
    """Training samples whose scalers the predictor fitted itself: ``train`` uses these instead
    of fitting min-max scalers (a displacement is scaled by its RMS, not by its range)."""

    scalers: tuple[MinMaxScaler, MinMaxScaler] | None = None

    def fit_scalers(self) -> tuple[MinMaxScaler, MinMaxScaler]:
        assert self.scalers is not None
        return self.scalers


def _power_of_two(v: float) -> float:
    """The power of two nearest ``v`` (> 0) on a log scale; 1 where ``v`` is 0 or not finite."""
    if not (math.isfinite(v) and v > 0.0):
        return 1.0
    return math.ldexp(1.0, round(math.log2(v)))


def _scaler(min_: ArrayLike, scale: ArrayLike) -> MinMaxScaler:
    """A fitted ``MinMaxScaler`` x ↦ (x − min_) / scale (0-d arrays: the scalar form)."""
    sc = MinMaxScaler(allow_constant=True)
    sc.min_, sc.scale_ = np.asarray(min_, dtype=np.float64), np.asarray(scale, dtype=np.float64)
    return sc


def _input_scaler(windows: NDArray[np.float64]) -> MinMaxScaler:
    """The scalar scaler of a multi-horizon encoder's input: ψ ↦ ψ / s (rad → net units).

    s is the power of two nearest the RMS of the windows' values relative to their last one
    (ψ[n − j] − ψ[n], j = 1 … r − 1), so that the network's relative inputs are of order 1 and
    the scaling is exact in binary floating point: ``transform`` then ``inverse_transform``
    gives back the same float, and a forecast at h = 0 is the last observation bit for bit.

    Parameters
    ----------
    windows : ndarray, shape (W, r)
        Filled training windows (rad).
    """
    rel = windows[:, :-1] - windows[:, -1:]  # (W, r − 1)
    rms = float(np.sqrt(np.mean(rel**2))) if rel.size else 0.0
    return _scaler(0.0, _power_of_two(rms))


def _displacement_scaler(disp: NDArray[np.float64]) -> MinMaxScaler:
    """The per-horizon scaler of a multi-horizon encoder's targets: d_h ↦ d_h / s_h.

    s_h is the RMS over the training windows of the displacement d_h = ψ[n + h] − x_last
    (x_last the window's last, forward-filled value): persistence's RMS error at h on those
    windows (1 where it is 0). No centring, so that an output of 0 is persistence.

    Parameters
    ----------
    disp : ndarray, shape (W, M)
        The training windows' displacements (rad).
    """
    rms = np.sqrt(np.mean(disp**2, axis=0))  # (M,)
    return _scaler(np.zeros(disp.shape[1]), np.where(np.isfinite(rms) & (rms > 0.0), rms, 1.0))


class MultiHorizonEncoderPredictor(EncoderPredictor):
    """ψ̂[n + h] for any horizon h ≤ M from the last r observations of one ψ stream.

    Parameters
    ----------
    window : int
        r, frames per input window (as the paper encoder: 10 for ψ_vis, 20 for ψ_kin).
    max_lookahead : int
        M ≥ 1, the furthest horizon trained (frames): the net's M outputs are the displacements
        ψ̂[n + h] − x_last, h = 1 … M.
    lookahead : int
        m, 1 ≤ m ≤ M: the horizon (frames) of ``step(z)`` and ``predict_series(series)`` when
        no horizon is given, and the ``lookahead`` the evaluation scores it at.
    config : EncoderConfig, optional
        Architecture of the body (default: the Keras example's, as the paper encoder).
    train_config : TrainConfig, optional
        Schedule (default: the ``standard`` preset's for encoders).
    fps : float
        Frame rate (frames per s) of the data: a horizon τ (s) is h = τ / dt frames, dt = 1 / fps.
        ``fit`` refuses training or validation series whose frame period is not dt (within 1 %).
    name : str
        Name in reports.

    Attributes
    ----------
    net_ : EncoderNet
        With ``outputs = M``; its input is the window relative to its last value, its outputs
        the M scaled displacements (module docstring).
    x_scaler_ : MinMaxScaler
        Scalar: ψ ↦ ψ / s (:func:`_input_scaler`; ``min_`` = 0, ``scale_`` = s, a power of two).
    y_scaler_ : MinMaxScaler
        Per horizon: d_h ↦ d_h / s_h (:func:`_displacement_scaler`; ``min_`` = 0, ``scale_`` the
        M RMS displacements of the training windows).
    val_mse_by_horizon_, val_mse_persistence_by_horizon_ : list of float or None
        On the validation windows of ``fit`` (rad²), for h = 1 … M: the MSE of the forecast at
        h and of persistence. None without validation windows.
    val_mse_, val_mse_persistence_ : float or None
        Their entries at the *current* ``lookahead`` m (read-only; None for m outside 1 … M or
        without validation): what :meth:`training_summary` reports as ``val_mse`` and
        ``val_mse_persistence``, as the paper encoder reports them at its m.

    Notes
    -----
    ``fit`` trains on every window of r frames whose M targets ψ[n + 1] … ψ[n + M] are all
    finite (the series' reference ``psi``, or the stream itself) and whose last frame has seen
    a finite observation: the windows a single-m encoder at m = M trains on. The loss is the
    mean over the horizons of the MSE of the scaled displacements, i.e. of each horizon's MSE
    relative to persistence's on the training windows: every horizon counts alike.

    Per-session state: the encoder's ring buffer and, after each step, the M displacements of
    the current window, which ``forecast_at(τ)`` interpolates (module docstring) without
    changing them (NaN before the session's first observation: there is no prior), and the
    count :attr:`n_clamped`. ``step(z, horizon=τ)`` is ``step(z)`` then ``forecast_at(τ)``;
    ``predict_series(series, horizons)`` equals the loop of ``step(z[n], horizons[n])`` (to
    float32 rounding: it runs torch in batches, ``step`` the numpy plan), :attr:`n_clamped`
    included, and leaves the state as after the last frame.
    """

    arch: ClassVar[str] = "MultiHorizonEncoderPredictor"
    takes_horizon: ClassVar[bool] = True  # step(z, horizon), predict_series(series, horizons), forecast_at

    val_mse_by_horizon_: list[float] | None = None
    val_mse_persistence_by_horizon_: list[float] | None = None

    def __init__(
        self,
        window: int = 10,
        max_lookahead: int = 5,
        lookahead: int = 1,
        config: EncoderConfig | None = None,
        train_config: Any = None,
        fps: float = 30.0,
        name: str = "EncoderMH",
    ) -> None:
        if isinstance(max_lookahead, bool) or int(max_lookahead) != max_lookahead or max_lookahead < 1:
            raise ValueError(f"max_lookahead M must be an integer >= 1, got {max_lookahead!r}")
        if isinstance(lookahead, bool) or int(lookahead) != lookahead or not 1 <= lookahead <= max_lookahead:
            raise ValueError(
                f"lookahead m must be an integer in [1, max_lookahead = {max_lookahead}], got {lookahead!r}"
            )
        if isinstance(fps, bool) or not (isinstance(fps, numbers.Real) and math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be a positive number (frames per s), got {fps!r}")
        super().__init__(window, lookahead, config, train_config, name)
        self.max_lookahead = int(max_lookahead)
        self.fps = float(fps)
        self._y: NDArray[np.float64] | None = None  # the M displacements (rad) of the current window
        self._dscale = np.ones(self.max_lookahead)  # y_scaler_'s, from the first reset after a fit
        self._dmin = np.zeros(self.max_lookahead)
        self._clamped = 0

    # -- parameters / checkpoints --------------------------------------------------------------
    def get_params(self) -> dict[str, Any]:
        return {
            "window": self.window,
            "max_lookahead": self.max_lookahead,
            "lookahead": self.lookahead,
            "fps": self.fps,
            "config": config_to_dict(self.config),
        }

    @classmethod
    def _from_params(cls, params: Mapping[str, Any]) -> MultiHorizonEncoderPredictor:
        return cls(
            window=params["window"],
            max_lookahead=params["max_lookahead"],
            lookahead=params["lookahead"],
            config=config_from_dict(EncoderConfig, params["config"]),
            fps=params["fps"],
        )

    def _build_net(self, generator: torch.Generator | None) -> EncoderNet:
        return EncoderNet(self.window, self.config, generator, outputs=self.max_lookahead)

    def _after_load(self) -> None:
        sy = self.y_scaler_
        if sy is None or sy is self.x_scaler_ or np.shape(sy.scale_) != (self.max_lookahead,):
            # a checkpoint of the earlier parametrisation (ψ[n + h] on the input's min-max scale):
            # its weights would be read as displacements, every forecast silently wrong
            raise ValueError(
                f"{self.name}: the checkpoint's scalers.y is not one scale per horizon"
                f" ({self.max_lookahead}): it holds a multi-horizon encoder trained on absolute ψ"
                " on one shared scale, before forecasts became displacements; retrain it"
            )
        super()._after_load()

    # -- horizons ------------------------------------------------------------------------------
    @property
    def max_horizon_s(self) -> float:
        """M / fps: the furthest horizon (s) answered without clamping."""
        return self.max_lookahead / self.fps

    @property
    def n_clamped(self) -> int:
        """Forecasts asked beyond M frames (and answered at M) since the last ``reset``: by
        ``step(z, horizon)``, ``forecast_at`` or, frame by frame, ``predict_series(series,
        horizons)``."""
        return self._clamped

    def horizon_frames(self, horizons: ArrayLike) -> NDArray[np.float64]:
        """Horizons τ (s) as the fractional frames h = τ / dt (dt = 1 / fps) the outputs are
        interpolated at, before clamping; within ``HORIZON_SNAP`` of a whole number, that number
        (as the filters split a horizon, ``estimators._models.split_horizon``). Same shape.

        Raises
        ------
        ValueError
            If a horizon is negative, NaN or infinite.
        """
        tau = np.asarray(horizons, dtype=np.float64)
        if not np.all(np.isfinite(tau) & (tau >= 0.0)):
            raise ValueError(f"{self.name}: horizons must be finite and >= 0 (s)")
        k, f = self._split(tau)
        return k + f

    def beyond_range(self, horizons: ArrayLike) -> NDArray[np.bool_]:
        """Which horizons (s) lie beyond M frames, where the forecast is clamped to the one at M."""
        return self.horizon_frames(horizons) > self.max_lookahead

    def _split(self, tau: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``split_horizon`` on an array: (whole frames k, fraction f ∈ [0, 1)), as floats."""
        u = tau / (1.0 / self.fps)  # τ / dt, formed as the filters form it
        k = np.rint(u)
        snap = np.abs(u - k) <= HORIZON_SNAP
        low = np.floor(u)
        return np.where(snap, k, low), np.where(snap, 0.0, u - low)

    def _at(self, k: int, f: float) -> float:
        """The forecast (rad) k + f frames after the current window's last frame; counts a clamp."""
        M = self.max_lookahead
        if k > M or (k == M and f > 0.0):
            self._clamped += 1
            k, f = M, 0.0
        return self._forecast(k, f)

    def _forecast(self, k: int, f: float) -> float:
        """x_last + the displacement k + f frames ahead (0 ≤ k ≤ M, f = 0 at k = M), linear
        between displacement k (0 at k = 0: persistence) and k + 1."""
        y = self._y
        if y is None:  # nothing observed yet
            return math.nan
        lo = 0.0 if k == 0 else float(y[k - 1])  # displacement 0: the window's last value
        hi = float(y[min(k, self.max_lookahead - 1)])  # displacement k + 1 (or M, at k = M, where f = 0)
        return (self._last * self._scale + self._mn) + (lo + f * (hi - lo))

    # -- the interface's horizon hooks (τ checked by BasePredictor) -----------------------------
    def _step_at(self, z: float | ArrayLike, tau: float) -> float:
        self._step(z)
        return self._at(*split_horizon(tau, 1.0 / self.fps))

    def _forecast_at(self, tau: float) -> float:
        return self._at(*split_horizon(tau, 1.0 / self.fps))

    def _predict_series_at(self, series: Series, tau: NDArray[np.float64]) -> NDArray[np.float64]:
        k, f = self._split(tau)
        return self._predict_horizons(series, k, f)

    # -- training ------------------------------------------------------------------------------
    def _windows(self, series: Sequence[Series]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Input windows (W, r) and their targets ψ[n + 1] … ψ[n + M], (W, M), unscaled, rad."""
        r, M = self.window, self.max_lookahead
        xs, ys = [], []
        for s in series:
            z = s.z[:, 0]
            target = s.psi if s.psi is not None else z
            filled, seen = fill_missing(z)
            w, _ = sliding_windows(filled, r, M)  # (W, r), window ending at n = s + r - 1
            t = sliding_targets(target, r, M)  # (W, M): target[n + 1 … n + M]
            seen_end = seen[r - 1 : r - 1 + w.shape[0]]  # (W,): a finite observation by n
            ok = seen_end & np.isfinite(t).all(axis=1)
            xs.append(w[ok])
            ys.append(t[ok])
        if not xs:
            return np.empty((0, r)), np.empty((0, M))
        return np.concatenate(xs), np.concatenate(ys)

    def _check_rate(self, series: Sequence[Series]) -> None:
        for s in series:
            if len(s) >= 2 and abs(s.dt * self.fps - 1.0) > _DT_TOLERANCE:
                raise ValueError(
                    f"{self.name}: series {s.name!r} has a frame period of {s.dt:.6g} s, not 1 / fps ="
                    f" {1.0 / self.fps:.6g} s: construct the predictor with fps={1.0 / s.dt:.6g}"
                    " (horizons in s are counted in frames of the training data)"
                )

    def _fit(self, train: list[Series], val: list[Series] | None) -> None:
        self._check_rate([*train, *(val or [])])
        x, y = self._windows(train)
        if x.shape[0] == 0:
            raise ValueError(
                f"{self.name}: no training window (each needs {self.window} + {self.max_lookahead} frames,"
                " M finite targets and an observation before its end)"
            )
        xv = yv = None
        if val:
            xv, yv = self._windows(val)
            if xv.shape[0] == 0:
                xv = yv = None
        disp = y - x[:, -1:]  # (W, M): ψ[n + h] − x_last
        data = _GivenScalers(
            (x - x[:, -1:])[..., None],  # (W, r, 1): ψ relative to x_last; x_scaler_ divides by s
            disp,
            None if xv is None else (xv - xv[:, -1:])[..., None],
            None if yv is None or xv is None else yv - xv[:, -1:],
            scaling=ScalingMode.PER_FEATURE,
            scalers=(_input_scaler(x), _displacement_scaler(disp)),
        )
        self._fit_net(data)
        self.val_mse_by_horizon_ = self.val_mse_persistence_by_horizon_ = None
        if xv is not None and yv is not None:
            mse = np.mean((self._predict_windows(xv) - yv) ** 2, axis=0)  # (M,) rad²
            # persistence: the window's last (forward-filled) value for every horizon
            pers = np.mean((xv[:, -1:] - yv) ** 2, axis=0)  # (M,)
            self.val_mse_by_horizon_ = [float(v) for v in mse]
            self.val_mse_persistence_by_horizon_ = [float(v) for v in pers]

    def _at_lookahead(self, values: list[float] | None) -> float | None:
        m = self.lookahead
        return None if values is None or not 1 <= m <= len(values) else values[m - 1]

    @property  # type: ignore[override]
    def val_mse_(self) -> float | None:
        """The validation MSE (rad²) at the current ``lookahead`` (``val_mse_by_horizon_``)."""
        return self._at_lookahead(self.val_mse_by_horizon_)

    @property  # type: ignore[override]
    def val_mse_persistence_(self) -> float | None:
        """Persistence's validation MSE (rad²) at the current ``lookahead``."""
        return self._at_lookahead(self.val_mse_persistence_by_horizon_)

    def _displacements(self, w: NDArray[np.float64]) -> NDArray[np.float64]:
        """The M forecast displacements (rad) of filled, unscaled windows, (W, r) -> (W, M)."""
        xs = self.x_scaler_.transform(w)  # type: ignore[union-attr]  # (W, r), as step scales them
        u = (xs - xs[:, -1:]).astype(np.float32)  # relative to the last value, as step forms it
        return self.y_scaler_.inverse_transform(self._forward_scaled(u))  # type: ignore[union-attr]

    def _predict_windows(self, w: NDArray[np.float64]) -> NDArray[np.float64]:
        """ψ̂[n + 1 … n + M] of filled, unscaled windows, (W, r) -> (W, M) rad."""
        return w[:, -1:] + self._displacements(w)

    def _summary_extra(self) -> dict[str, Any]:
        return {
            "val_mse": self.val_mse_,  # at the current lookahead: a copy set to another m reports it
            "val_mse_persistence": self.val_mse_persistence_,
            "max_lookahead": self.max_lookahead,
            "val_mse_by_horizon": self.val_mse_by_horizon_,
            "val_mse_persistence_by_horizon": self.val_mse_persistence_by_horizon_,
        }

    # -- inference -----------------------------------------------------------------------------
    def _reset(self) -> None:
        super()._reset()
        self._y = None
        self._clamped = 0
        sc = self.y_scaler_
        if sc is not None:
            self._dscale = np.asarray(sc.scale_, dtype=np.float64) * np.ones(self.max_lookahead)
            self._dmin = np.asarray(sc.min_, dtype=np.float64) * np.ones(self.max_lookahead)

    def _outputs(self, window: NDArray[np.float64]) -> NDArray[np.float64]:
        """The M displacements (rad) of one scaled window (r,) by the numpy plan."""
        y = self.net_.numpy_plan().vector(window - window[-1])  # type: ignore[union-attr]  # (M,) scaled
        return y * self._dscale + self._dmin

    def _step(self, z: float | ArrayLike) -> float:
        window = self._push(z)
        if window is None:  # nothing observed yet
            return math.nan
        self._y = self._outputs(window)
        return self._forecast(min(self.lookahead, self.max_lookahead), 0.0)

    def _predict_series(self, series: Series) -> NDArray[np.float64]:
        n = len(series)
        return self._predict_horizons(series, np.full(n, float(self.lookahead)), np.zeros(n))

    def _predict_horizons(self, series: Series, k: NDArray[np.float64], f: NDArray[np.float64]) -> NDArray[np.float64]:
        """The forecasts k + f frames (N,) ahead, for every frame of ``series``, in batches."""
        self._reset()
        M = self.max_lookahead
        beyond = (k > M) | ((k == M) & (f > 0.0))
        self._clamped = int(np.count_nonzero(beyond))
        k = np.where(beyond, M, k).astype(np.int64)
        f = np.where(beyond, 0.0, f)
        z = series.z[:, 0]
        out = np.full(len(series), np.nan)
        self._check_net()
        filled, seen = fill_missing(z)
        if not seen.any():
            return out
        r = self.window
        padded = np.concatenate([np.full(r - 1, filled[0]), filled])  # before the start: first
        w, _ = sliding_windows(padded, r, 0)  # (N, r), the window ending at each frame
        # displacement 0 is persistence (the window's last value), 1 … M the network's
        table = np.concatenate([np.zeros((len(series), 1)), self._displacements(w)], axis=1)  # (N, M + 1)
        rows = np.arange(len(series))
        lo = table[rows, k]
        hi = table[rows, np.minimum(k + 1, M)]
        pred = filled + (lo + f * (hi - lo))
        out[seen] = pred[seen]
        self._replay_state(z)
        return out

    def _replay_state(self, z: NDArray[np.float64]) -> None:
        super()._replay_state(z)
        if self._seen:  # the M displacements of the last window, as the step loop's last step left them
            self._y = self._outputs(self._buf[: self.window])

    def __repr__(self) -> str:
        c = self.config
        return (
            f"MultiHorizonEncoderPredictor(window={self.window}, max_lookahead={self.max_lookahead},"
            f" lookahead={self.lookahead}, fps={self.fps:g}, norm={c.norm.value},"
            f" pooling={c.pooling.value}, name={self.name!r})"
        )
