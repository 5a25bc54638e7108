"""The one training function of the project's networks, and its configuration.

Every network of ``models/`` (``MappingNet``, ``KinRegressor``, ``EncoderPredictor``) is fitted
by :func:`train`, which follows the paper's Table 1: Adam, mean-squared error, min-max scaling
of inputs and targets (with ``models.pipeline.MinMaxScaler``, fitted on the training data only),
a fixed batch size and number of epochs. Beside Table 1 it offers what a careful reproduction
needs and the paper does not state: validation each epoch, early stopping with the best
weights restored, gradient clipping, an explicit seed (same seed → bit-identical weights), a
progress bar and a thread count suited to a small machine. The presets of
``models.presets`` choose these settings; ``Preset.PAPER`` is Table 1 exactly.

Determinism: shuffling draws from a ``torch.Generator`` seeded with ``seed + 1`` (the weights
are initialised by the caller from ``seed``); dropout draws from torch's global generator, which
:func:`train` seeds with ``seed + 2`` inside ``torch.random.fork_rng`` so that the caller's global
random state is left as it was.
"""

from __future__ import annotations

import copy
import enum
import logging
import math
import sys
import time
import warnings
from dataclasses import asdict, dataclass, field
from typing import Any, TextIO

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from models.pipeline import MinMaxScaler
from models.resume import ResumeError, TrainingInterrupted, fingerprint, load_state, next_state, save_state

__all__ = [
    "Device",
    "ScalingMode",
    "TrainConfig",
    "TrainData",
    "TrainResult",
    "train",
]

log = logging.getLogger(__name__)

#: Adam's ε: Keras' default (the paper trained its networks in Keras), not torch's 1e-8.
ADAM_EPS = 1e-7


class Device(str, enum.Enum):
    """Where training runs. Inference (``step``, ``predict``) always runs on the CPU."""

    CPU = "cpu"
    CUDA = "cuda"


class ScalingMode(str, enum.Enum):
    """How :func:`train` min-max scales a model's inputs and targets.

    ``PER_FEATURE``: one scaler for the inputs (per input feature, the last axis of ``x``) and
    one for the targets (per target column) — joint vectors. ``SHARED``: one scalar scaler for
    inputs and targets together — a window of a quantity and its future value (ψ), which must
    stay on one axis.
    """

    PER_FEATURE = "per_feature"
    SHARED = "shared"


@dataclass(frozen=True)
class TrainConfig:
    """How a network is trained (the presets of ``models.presets`` fill it in).

    The loss is always the mean-squared error on the min-max scaled targets and the optimiser
    always Adam (Table 1); everything else is here.
    """

    epochs: int = 200  # Table 1: 200 epochs
    batch_size: int = 16  # Table 1: batch size 16
    lr: float = 1e-4  # Table 1: Adam, learning rate 1e-4
    patience: int | None = None  # early stopping after this many epochs without a better
    #   validation loss; None = off (Table 1 runs every epoch)
    min_delta: float = 0.0  # a validation loss must fall by more than this (scaled MSE) to count
    restore_best: bool = False  # end with the weights of the best validation epoch (Keras'
    #   restore_best_weights); off = the weights of the last epoch, as a plain Keras fit
    grad_clip: float | None = None  # clip the gradient's global L2 norm to this; None = no
    #   clipping (Table 1 has none)
    stride: int = 1  # use every stride-th training sample (window or frame); 1 = all, the paper's
    #   stride. Validation always uses every sample.
    seed: int = 0  # weights from seed, shuffling from seed + 1, dropout from seed + 2
    device: Device = Device.CPU  # where the training runs; the model comes back on the CPU
    threads: int | None = None  # torch intra-op threads while training; None = 1 (these networks
    #   are small: a second thread gained nothing on 2 cores, and beside any other busy process
    #   it made training 3-5x slower), restored afterwards
    progress: bool = True  # a progress bar on stderr, only when stderr is a terminal
    eval_batch_size: int = 4096  # batch of the validation passes (memory only, same result)

    def __post_init__(self) -> None:
        object.__setattr__(self, "device", Device(self.device))
        for name in ("epochs", "batch_size", "stride", "eval_batch_size"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise ValueError(f"TrainConfig.{name} must be an integer >= 1, got {v!r}")
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"TrainConfig.lr must be a positive number, got {self.lr!r}")
        if self.patience is not None and (int(self.patience) != self.patience or self.patience < 1):
            raise ValueError(f"TrainConfig.patience must be None or >= 1, got {self.patience!r}")
        if not self.min_delta >= 0:
            raise ValueError(f"TrainConfig.min_delta must be >= 0, got {self.min_delta!r}")
        if self.grad_clip is not None and not self.grad_clip > 0:
            raise ValueError(f"TrainConfig.grad_clip must be None or > 0, got {self.grad_clip!r}")
        if self.threads is not None and (int(self.threads) != self.threads or self.threads < 1):
            raise ValueError(f"TrainConfig.threads must be None or >= 1, got {self.threads!r}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (enums as their values)."""
        d = asdict(self)
        d["device"] = self.device.value
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        return cls(**d)


@dataclass(frozen=True)
class TrainData:
    """Unscaled training (and validation) samples of one network.

    Parameters
    ----------
    x : ndarray, shape (N, ...)
        Inputs, e.g. (N, 11) glove angles (rad) or (N, r, 1) windows of ψ (rad). Finite.
    y : ndarray, shape (N, d)
        Targets, e.g. (N, 16) Allegro angles or (N, 1) ψ[n + m] (rad). Finite.
    x_val, y_val : ndarray, optional
        Validation samples of the same shapes (without them: no validation, no early stopping).
    scaling : ScalingMode
        How inputs and targets are min-max scaled.
    """

    x: NDArray[np.float64]
    y: NDArray[np.float64]
    x_val: NDArray[np.float64] | None = None
    y_val: NDArray[np.float64] | None = None
    scaling: ScalingMode = ScalingMode.PER_FEATURE

    def __post_init__(self) -> None:
        object.__setattr__(self, "scaling", ScalingMode(self.scaling))
        x, y = np.asarray(self.x, dtype=np.float64), np.asarray(self.y, dtype=np.float64)
        if y.ndim != 2 or x.ndim < 2 or x.shape[0] != y.shape[0]:
            raise ValueError(
                f"TrainData: x must be (N, ...) and y (N, d) with the same N, got {x.shape}, {y.shape}"
            )
        if x.shape[0] == 0:
            raise ValueError("TrainData: no training samples (N = 0)")
        if (self.x_val is None) != (self.y_val is None):
            raise ValueError("TrainData: give both x_val and y_val, or neither")
        arrays = {"x": x, "y": y}
        if self.x_val is not None:
            xv = np.asarray(self.x_val, dtype=np.float64)
            yv = np.asarray(self.y_val, dtype=np.float64)
            if xv.shape[1:] != x.shape[1:] or yv.shape[1:] != y.shape[1:] or xv.shape[0] != yv.shape[0]:
                raise ValueError(
                    f"TrainData: validation shapes {xv.shape}, {yv.shape} do not match"
                    f" the training shapes {x.shape}, {y.shape}"
                )
            arrays.update(x_val=xv, y_val=yv)
            object.__setattr__(self, "x_val", xv)
            object.__setattr__(self, "y_val", yv)
        for name, a in arrays.items():
            if not np.all(np.isfinite(a)):
                raise ValueError(f"TrainData.{name} must be finite (found NaN or inf)")
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "y", y)

    @property
    def has_val(self) -> bool:
        return self.x_val is not None and self.x_val.shape[0] > 0

    def fit_scalers(self) -> tuple[MinMaxScaler, MinMaxScaler]:
        """Min-max scalers of inputs and targets, fitted on the training samples only.

        ``PER_FEATURE``: x over all axes but the last (a constant feature is only shifted);
        ``SHARED``: one scalar scaler over every value of x and y, returned twice.
        """
        if self.scaling is ScalingMode.SHARED:
            values = np.concatenate([self.x.reshape(-1), self.y.reshape(-1)])  # (N·r + N·d,)
            s = MinMaxScaler().fit(values)
            return s, s
        feats = self.x.reshape(-1, self.x.shape[-1])  # (N·…, F)
        return (
            MinMaxScaler(allow_constant=True).fit(feats),
            MinMaxScaler(allow_constant=True).fit(self.y),
        )


@dataclass
class TrainResult:
    """What :func:`train` did.

    Attributes
    ----------
    train_loss, val_loss : list of float
        Mean MSE per epoch on the scaled targets (training loss with dropout on, as Keras
        reports it; validation loss in eval mode). ``val_loss`` is empty without validation.
    best_epoch : int
        Index (0-based) of the epoch with the lowest validation loss (the last epoch without
        validation).
    epochs_run : int
        Epochs actually run (fewer than ``epochs`` after early stopping).
    stopped_early : bool
    restored_best : bool
        Whether the final weights are those of ``best_epoch``.
    fit_s : float
        Wall time of the training loop, s.
    n_train, n_val : int
        Samples used per epoch (after the stride) and validation samples.
    x_scaler, y_scaler : MinMaxScaler
        The fitted scalers (the same object twice in ``SHARED`` mode).
    threads : int
        Torch threads used.
    """

    train_loss: list[float]
    val_loss: list[float]
    best_epoch: int
    epochs_run: int
    stopped_early: bool
    restored_best: bool
    fit_s: float
    n_train: int
    n_val: int
    x_scaler: MinMaxScaler = field(repr=False)
    y_scaler: MinMaxScaler = field(repr=False)
    threads: int = 1
    device: str = "cpu"

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (losses, epochs, time; not the scalers)."""
        return {
            "train_loss": [float(v) for v in self.train_loss],
            "val_loss": [float(v) for v in self.val_loss],
            "best_epoch": int(self.best_epoch),
            "epochs_run": int(self.epochs_run),
            "stopped_early": bool(self.stopped_early),
            "restored_best": bool(self.restored_best),
            "fit_s": float(self.fit_s),
            "n_train": int(self.n_train),
            "n_val": int(self.n_val),
            "threads": int(self.threads),
            "device": self.device,
        }


class _ProgressBar:
    """A one-line bar on a terminal (nothing when the stream is not a TTY or when disabled)."""

    def __init__(self, total: int, enabled: bool, label: str, stream: TextIO | None = None):
        self.stream = stream or sys.stderr
        self.total = total
        self.label = label
        self.enabled = bool(enabled) and bool(getattr(self.stream, "isatty", lambda: False)())

    def update(self, epoch: int, train_loss: float, val_loss: float | None) -> None:
        if not self.enabled:
            return
        width = 24
        done = int(width * epoch / self.total)
        val = f" val {val_loss:.3g}" if val_loss is not None else ""
        self.stream.write(
            f"\r{self.label} [{'#' * done}{'.' * (width - done)}] {epoch}/{self.total}"
            f" loss {train_loss:.3g}{val}  "
        )
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()


def _device(cfg: TrainConfig) -> torch.device:
    if cfg.device is Device.CUDA and not torch.cuda.is_available():
        raise ValueError(
            f"TrainConfig.device='cuda' but torch {torch.__version__} sees no CUDA device;"
            " use device='cpu'"
        )
    return torch.device(cfg.device.value)


@torch.no_grad()
def _mean_loss(model: nn.Module, x: torch.Tensor, y: torch.Tensor, batch: int) -> float:
    """Mean MSE of ``model`` on (x, y) in eval mode, in batches (sum of squared errors / size)."""
    was_training = model.training
    model.eval()
    total = 0.0
    for a in range(0, x.shape[0], batch):
        err = model(x[a : a + batch]) - y[a : a + batch]  # (b, d)
        total += float(torch.sum(err * err))
    model.train(was_training)
    return total / (y.shape[0] * y.shape[1])


def _restore(
    saved: Any, model: nn.Module, optim: torch.optim.Optimizer, shuffle: torch.Generator, device: torch.device
) -> int:
    """Put a saved training state back into model, optimiser and generators; return its epoch."""
    try:
        model.load_state_dict({k: v.to(device) for k, v in saved.model.items()}, strict=True)
        sd = optim.state_dict()
        sd["state"] = {i: {k: v.to(device) for k, v in st.items()} for i, st in saved.optim.items()}
        optim.load_state_dict(sd)
        shuffle.set_state(saved.shuffle)
        torch.set_rng_state(saved.global_rng)
    except (RuntimeError, KeyError, ValueError) as exc:
        raise ResumeError(f"the saved training state does not fit this network ({exc}); run without --resume") from None
    return int(saved.loop["epoch"])


def train(
    model: nn.Module, data: TrainData, cfg: TrainConfig | None = None, *, label: str = "train"
) -> TrainResult:
    """Train ``model`` on ``data`` in place; return what happened.

    The model maps a batch of scaled inputs, shape (B, ...) like ``data.x``, to scaled
    predictions of shape (B, d) like ``data.y``. Its weights must already be initialised (the
    caller does it from ``cfg.seed``, so that the same seed gives the same weights).

    Parameters
    ----------
    model : torch.nn.Module
        Trained in place; returned on the CPU, in eval mode.
    data : TrainData
        Unscaled samples; the scalers are fitted on ``data.x``/``data.y`` only (never on the
        validation samples) and returned in the result.
    cfg : TrainConfig, optional
        Schedule (default: ``TrainConfig()``, i.e. Table 1).
    label : str
        Shown at the left of the progress bar.

    Returns
    -------
    TrainResult
    """
    cfg = cfg or TrainConfig()
    device = _device(cfg)
    x_scaler, y_scaler = data.fit_scalers()
    early = cfg.patience is not None
    if (early or cfg.restore_best) and not data.has_val:
        warnings.warn(
            f"{label}: early stopping / best-weights restore need validation data; none was"
            f" given, so all {cfg.epochs} epochs run and the last weights are kept",
            RuntimeWarning,
            stacklevel=2,
        )
        early = False

    def tensor(a: NDArray[np.float64]) -> torch.Tensor:
        return torch.as_tensor(a, dtype=torch.float32, device=device)

    sl = slice(None, None, cfg.stride)
    x = tensor(x_scaler.transform(data.x[sl]))  # (N, ...)
    y = tensor(y_scaler.transform(data.y[sl]))  # (N, d)
    if data.has_val:
        xv = tensor(x_scaler.transform(data.x_val))  # (Nv, ...)
        yv = tensor(y_scaler.transform(data.y_val))  # (Nv, d)
    n = int(x.shape[0])

    threads = cfg.threads or 1
    old_threads = torch.get_num_threads()
    fork_devices = [device.index or 0] if device.type == "cuda" else []
    bar = _ProgressBar(cfg.epochs, cfg.progress, label)
    train_loss: list[float] = []
    val_loss: list[float] = []
    best, best_epoch, best_state, wait = math.inf, -1, None, 0
    stopped = False
    state_stem, resume = next_state(label)
    schedule = {k: v for k, v in cfg.to_dict().items() if k not in ("progress", "eval_batch_size")}
    data_id = ""  # which data a saved state is for; hashed only when there is a state to save
    if state_stem is not None:
        data_id = fingerprint(data.x, data.y, data.x_val, data.y_val) + f";{data.scaling.value}"
    spent = 0.0  # seconds of earlier runs of a resumed training
    saved_epochs = 0  # epochs whose state is on disk
    t0 = time.perf_counter()
    try:
        torch.set_num_threads(threads)
        with torch.random.fork_rng(devices=fork_devices):
            torch.manual_seed(cfg.seed + 2)  # dropout masks (inside fork_rng: caller unaffected)
            shuffle = torch.Generator().manual_seed(cfg.seed + 1)
            model.to(device)
            # fused: one kernel for all parameters (many small tensors here); same update rule
            optim = torch.optim.Adam(model.parameters(), lr=cfg.lr, eps=ADAM_EPS, fused=True)
            start = 0
            saved = load_state(state_stem, schedule=schedule, data=data_id) if state_stem and resume else None
            if saved is not None:
                start = saved_epochs = _restore(saved, model, optim, shuffle, device)
                lp = saved.loop
                train_loss, val_loss = list(lp["train_loss"]), list(lp["val_loss"])
                best, best_epoch, wait, stopped = lp["best"], lp["best_epoch"], lp["wait"], lp["stopped"]
                spent = float(lp.get("seconds", 0.0))
                best_state = {k: v.to(device) for k, v in saved.best.items()} if saved.best is not None else None
                log.info("%s: resumed from %s after epoch %d", label, state_stem, start)
            for epoch in range(start, cfg.epochs):
                if stopped:
                    break
                model.train()
                order = torch.randperm(n, generator=shuffle).to(device)  # (N,)
                total = 0.0
                for a in range(0, n, cfg.batch_size):
                    idx = order[a : a + cfg.batch_size]  # (B,)
                    pred = model(x[idx])  # (B, d)
                    loss = torch.mean((pred - y[idx]) ** 2)  # MSE (Table 1)
                    optim.zero_grad(set_to_none=True)
                    loss.backward()
                    if cfg.grad_clip is not None:
                        nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
                    optim.step()
                    total += float(loss.detach()) * idx.shape[0]
                train_loss.append(total / n)
                v = None
                if data.has_val:
                    v = _mean_loss(model, xv, yv, cfg.eval_batch_size)
                    val_loss.append(v)
                    if v < best - cfg.min_delta:
                        best, best_epoch, wait = v, epoch, 0
                        if cfg.restore_best:
                            best_state = copy.deepcopy(model.state_dict())
                    else:
                        wait += 1
                bar.update(epoch + 1, train_loss[-1], v)
                if early and wait >= cfg.patience:
                    stopped = True
                if state_stem is not None:
                    loop = {
                        "epoch": epoch + 1, "train_loss": train_loss, "val_loss": val_loss, "best": best,
                        "best_epoch": best_epoch, "wait": wait, "stopped": stopped,
                        "seconds": spent + time.perf_counter() - t0,
                    }  # fmt: skip
                    save_state(
                        state_stem, model=model, optim=optim, best_state=best_state, shuffle=shuffle,
                        loop=loop, schedule=schedule, data=data_id,
                    )  # fmt: skip
                    saved_epochs = epoch + 1
    except KeyboardInterrupt:
        if state_stem is None:
            raise TrainingInterrupted(label, len(train_loss), cfg.epochs, None) from None
        raise TrainingInterrupted(label, saved_epochs, cfg.epochs, state_stem if saved_epochs else None) from None
    finally:
        torch.set_num_threads(old_threads)
        bar.close()
    restored = False
    if cfg.restore_best and best_state is not None:
        if best_epoch != len(train_loss) - 1:  # the last epoch was not the best
            model.load_state_dict(best_state)
        restored = True
    if not data.has_val:
        best_epoch = len(train_loss) - 1
    model.to("cpu").eval()
    fit_s = spent + time.perf_counter() - t0
    log.info(
        "%s: %d epochs in %.1f s, train loss %.3g, best val %.3g at epoch %d",
        label,
        len(train_loss),
        fit_s,
        train_loss[-1],
        best if data.has_val else float("nan"),
        best_epoch,
    )
    return TrainResult(
        train_loss=train_loss,
        val_loss=val_loss,
        best_epoch=best_epoch,
        epochs_run=len(train_loss),
        stopped_early=stopped,
        restored_best=restored,
        fit_s=fit_s,
        n_train=n,
        n_val=int(data.x_val.shape[0]) if data.has_val else 0,
        x_scaler=x_scaler,
        y_scaler=y_scaler,
        threads=threads,
        device=device.type,
    )
