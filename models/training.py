"""The one training function of the project's networks, and its configuration.

Every network of ``models/`` (``MappingNet``, ``KinRegressor``, ``EncoderPredictor``) is fitted
by :func:`train`, which follows the paper's Table 1: Adam, mean-squared error, min-max scaling
of inputs and targets (with ``models.pipeline.MinMaxScaler``, fitted on the training data only),
a fixed batch size and number of epochs. Beside Table 1 it offers what a careful reproduction
needs and the paper does not state: validation, early stopping with the best weights restored,
gradient clipping, an explicit seed (same seed → bit-identical weights), a progress bar and a
thread count suited to a small machine. The presets of ``models.presets`` choose these
settings; ``Preset.PAPER`` is Table 1 exactly.

Two schedules:

*epoch mode* (``TrainConfig.max_steps`` is None; Table 1)
    ``epochs`` passes over the shuffled training samples in batches of ``batch_size`` (the last
    batch of a pass holds the rest), a constant learning rate, a validation check after each
    epoch; ``patience`` counts epochs.
*step mode* (``max_steps`` set)
    A budget of ``max_steps`` optimiser steps, whatever the size of the training set, so that one
    schedule fits a 600-frame recording and a 17 000-frame dataset alike. Every batch holds
    b = min(``batch_size``, N) samples: the next b of a stream of random permutations of the N
    training samples (a batch may span two permutations), so after k steps every sample has been
    seen k·b/N times, ± 1. The validation loss is checked on the full validation set every
    ``eval_every`` steps and after the last step; ``patience`` counts checks, and never stops a
    training before ``min_steps``. The learning rate follows ``lr_schedule`` (see
    :func:`lr_at_step`). With ``ema_decay`` set, the weights that are validated, kept as the
    best and returned are an exponential moving average of the iterates (Polyak averaging):
    θ̄ ← d·θ̄ + (1 − d)·θ after each step, d = min(``ema_decay``, (1 + t)/(10 + t)) after t
    steps. Under dropout the iterates wander about a minimum; their average lies nearer to it,
    and its validation loss is smooth enough for patience to mean something.

Determinism: shuffling draws from a ``torch.Generator`` seeded with ``seed + 1`` (the weights
are initialised by the caller from ``seed``); dropout draws from torch's global generator, which
:func:`train` seeds with ``seed + 2`` inside ``torch.random.fork_rng`` so that the caller's global
random state is left as it was. Validation passes draw nothing (eval mode), so how often the
validation loss is checked does not change the path the weights take.
"""

from __future__ import annotations

import contextlib
import copy
import enum
import logging
import math
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from estimators.saving import config_from_dict, config_to_dict
from models.pipeline import MinMaxScaler
from models.progress import progress_bar
from models.resume import (
    ResumeError,
    TrainingInterrupted,
    TrainingStore,
    fingerprint,
    load_state,
    next_state,
    save_state,
)

if TYPE_CHECKING:
    from tqdm import tqdm

__all__ = [
    "Device",
    "LRSchedule",
    "ScalingMode",
    "StopReason",
    "TrainConfig",
    "TrainData",
    "TrainResult",
    "lr_at_step",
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


class LRSchedule(str, enum.Enum):
    """The learning rate over the optimiser steps of a step-mode training (:func:`lr_at_step`).

    ``CONSTANT``: ``lr`` (after the warm-up). ``COSINE``: after the warm-up, half a cosine from
    ``lr`` down to 0 at ``max_steps``. ``ONECYCLE``: torch's ``OneCycleLR`` with its defaults —
    half a cosine up from lr/25 to ``lr`` over the first 30 % of the steps, then down to
    lr/(25·10⁴).
    """

    CONSTANT = "constant"
    COSINE = "cosine"
    ONECYCLE = "onecycle"


class StopReason(str, enum.Enum):
    """Why a training ended."""

    PATIENCE = "patience"  # the validation loss stopped improving (early stopping)
    MAX_STEPS = "max_steps"  # step mode: the step budget was spent
    EPOCHS = "epochs"  # epoch mode: every epoch ran
    NO_VALIDATION = "no_validation"  # there was no validation data: the whole schedule ran


@dataclass(frozen=True)
class TrainConfig:
    """How a network is trained (the presets of ``models.presets`` fill it in).

    The loss is always the mean-squared error on the min-max scaled targets and the optimiser
    always Adam (Table 1); everything else is here. ``max_steps`` chooses the mode (module
    docstring): None is Table 1's epoch mode, a number of optimiser steps the step mode.
    """

    epochs: int | None = 200  # Table 1: 200 epochs. Epoch mode only: None in step mode (set
    #   there whatever was given), where the budget is max_steps
    batch_size: int = 16  # Table 1: batch size 16 (step mode: at most N, the training samples)
    lr: float = 1e-4  # Table 1: Adam, learning rate 1e-4 (step mode: the schedule's peak)
    patience: int | None = None  # early stopping after this many validation checks (epochs in
    #   epoch mode) without a better validation loss; None = off (Table 1 runs every epoch)
    min_delta: float = 0.0  # a validation loss must fall by more than this (scaled MSE) to count
    restore_best: bool = False  # end with the weights of the best validation check (Keras'
    #   restore_best_weights); off = the weights of the last step, as a plain Keras fit
    grad_clip: float | None = None  # clip the gradient's global L2 norm to this; None = no
    #   clipping (Table 1 has none)
    stride: int = 1  # use every stride-th training sample (window or frame); 1 = all, the paper's
    #   stride. Validation always uses every sample.
    seed: int = 0  # weights from seed, shuffling from seed + 1, dropout from seed + 2
    device: Device = Device.CPU  # where the training runs; the model comes back on the CPU
    threads: int | None = None  # torch intra-op threads while training; None = 1 (these networks
    #   are small: a second thread gained nothing on 2 cores, and beside any other busy process
    #   it made training 3-5x slower), restored afterwards
    progress: bool = True  # a progress bar on stderr (models.progress), only when stderr is a terminal
    eval_batch_size: int = 4096  # batch of the validation passes (memory only, same result)
    max_steps: int | None = None  # step mode: the budget of optimiser steps; None = epoch mode
    min_steps: int = 0  # step mode: early stopping waits at least this many steps, so that a
    #   small training set still gets many passes (0 = no minimum)
    eval_every: int | None = None  # step mode: optimiser steps between validation checks (and
    #   one after the last step); None = max_steps // 20, at least 1
    lr_schedule: LRSchedule = LRSchedule.CONSTANT  # step mode: the learning rate over the steps
    warmup_steps: int = 0  # step mode, constant and cosine: the lr rises linearly over the first
    #   warmup_steps steps (lr·(t + 1)/warmup_steps at step t); 0 = none
    ema_decay: float | None = None  # step mode: validate, keep and return an exponential moving
    #   average of the weights (Polyak averaging, see train); None = the weights themselves

    def __post_init__(self) -> None:
        object.__setattr__(self, "device", Device(self.device))
        try:
            object.__setattr__(self, "lr_schedule", LRSchedule(self.lr_schedule))
        except ValueError:
            raise ValueError(
                f"TrainConfig.lr_schedule must be one of {', '.join(x.value for x in LRSchedule)},"
                f" got {self.lr_schedule!r}"
            ) from None
        step_mode = self.max_steps is not None
        if step_mode:
            object.__setattr__(self, "epochs", None)  # the budget is max_steps
        names = ["batch_size", "stride", "eval_batch_size"] + (["max_steps"] if step_mode else ["epochs"])
        for name in names:
            v = getattr(self, name)
            if v is None or isinstance(v, bool) or int(v) != v or v < 1:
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
        if not step_mode:
            given = [
                f"{name}={getattr(self, name)!r}"
                for name, default in (
                    ("min_steps", 0), ("eval_every", None),
                    ("lr_schedule", LRSchedule.CONSTANT), ("warmup_steps", 0), ("ema_decay", None),
                )
                if getattr(self, name) != default
            ]  # fmt: skip
            if given:
                raise ValueError(
                    f"TrainConfig: {', '.join(given)} apply to step mode only; set max_steps"
                    " (epoch mode validates every epoch at a constant lr)"
                )
            return
        for name in ("min_steps", "warmup_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 0:
                raise ValueError(f"TrainConfig.{name} must be an integer >= 0, got {v!r}")
        assert self.max_steps is not None
        if self.min_steps > self.max_steps:
            raise ValueError(
                f"TrainConfig.min_steps ({self.min_steps}) must not exceed max_steps ({self.max_steps})"
            )
        if self.eval_every is not None and (
            isinstance(self.eval_every, bool) or int(self.eval_every) != self.eval_every or self.eval_every < 1
        ):
            raise ValueError(f"TrainConfig.eval_every must be None or an integer >= 1, got {self.eval_every!r}")
        if self.warmup_steps >= self.max_steps:
            raise ValueError(
                f"TrainConfig.warmup_steps ({self.warmup_steps}) must be below max_steps ({self.max_steps})"
            )
        if self.ema_decay is not None and not 0.0 < self.ema_decay < 1.0:
            raise ValueError(f"TrainConfig.ema_decay must be None or in (0, 1), got {self.ema_decay!r}")
        if self.warmup_steps and self.lr_schedule is LRSchedule.ONECYCLE:
            raise ValueError(
                "TrainConfig.warmup_steps must be 0 with lr_schedule='onecycle' (its rise is the"
                " first 30 % of max_steps); use 'constant' or 'cosine' with a warm-up"
            )

    @property
    def step_mode(self) -> bool:
        """Whether the schedule is a budget of optimiser steps (``max_steps`` set)."""
        return self.max_steps is not None

    @property
    def check_every(self) -> int:
        """Step mode: optimiser steps between validation checks (``eval_every`` resolved)."""
        if self.max_steps is None:
            raise ValueError("TrainConfig.check_every: epoch mode checks once per epoch")
        return int(self.eval_every) if self.eval_every is not None else max(1, self.max_steps // 20)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (enums as their values; ``estimators.saving.config_to_dict``)."""
        return config_to_dict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        """The config ``to_dict`` wrote (``estimators.saving.config_from_dict``: a key that is not
        a field is a ``ValueError``)."""
        return config_from_dict(cls, d)


#: OneCycleLR's defaults (torch.optim.lr_scheduler), which ``LRSchedule.ONECYCLE`` follows.
_ONECYCLE_PCT_START, _ONECYCLE_DIV, _ONECYCLE_FINAL_DIV = 0.3, 25.0, 1e4


def lr_at_step(cfg: TrainConfig, step: int) -> float:
    """The learning rate of optimiser step ``step`` (0-based) of a step-mode training.

    With η = ``cfg.lr``, T = ``cfg.max_steps``, W = ``cfg.warmup_steps``, t = ``step``:

    * warm-up (``CONSTANT``, ``COSINE``), t < W: η·(t + 1)/W;
    * ``CONSTANT``: η;
    * ``COSINE``: η·½(1 + cos(π·(t − W)/(T − W)));
    * ``ONECYCLE`` (torch's ``OneCycleLR``, cosine annealing): with t₁ = 0.3·T − 1,
      η₀ = η/25 and η_min = η₀/10⁴, cos_anneal(a, b, p) = b + (a − b)·½(1 + cos(π·p)):
      t ≤ t₁: cos_anneal(η₀, η, t/t₁); after: cos_anneal(η, η_min, (t − t₁)/(T − 1 − t₁)).

    Raises
    ------
    ValueError
        In epoch mode (its rate is the constant ``cfg.lr``) or for a step outside [0, T).
    """
    if cfg.max_steps is None:
        raise ValueError("lr_at_step: epoch mode has the constant learning rate cfg.lr")
    T, W, lr, t = cfg.max_steps, cfg.warmup_steps, cfg.lr, int(step)
    if not 0 <= t < T:
        raise ValueError(f"lr_at_step: step must be in [0, {T}), got {step!r}")
    if cfg.lr_schedule is LRSchedule.ONECYCLE:

        def anneal(start: float, end: float, pct: float) -> float:
            return end + (start - end) / 2.0 * (math.cos(math.pi * pct) + 1.0)

        lr0 = lr / _ONECYCLE_DIV
        end1 = float(_ONECYCLE_PCT_START * T) - 1.0  # last step of the rise
        if t <= end1:
            return anneal(lr0, lr, t / end1)
        return anneal(lr, lr0 / _ONECYCLE_FINAL_DIV, (t - end1) / (T - 1 - end1))
    if t < W:
        return lr * (t + 1) / W
    if cfg.lr_schedule is LRSchedule.COSINE:
        return lr * 0.5 * (1.0 + math.cos(math.pi * (t - W) / (T - W)))
    return lr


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
        Mean MSE on the scaled targets per validation check — per epoch in epoch mode, per
        ``eval_every`` steps (and after the last step) in step mode. Training loss with dropout
        on, averaged over the steps since the previous check (as Keras reports it); validation
        loss in eval mode on the full validation set. ``val_loss`` is empty without validation.
    best_epoch : int
        Index (0-based) into ``val_loss`` of the lowest validation loss — in epoch mode the
        epoch (the last check without validation).
    epochs_run : int
        Epoch mode: epochs actually run (fewer than ``epochs`` after early stopping). Step mode:
        completed passes over the training samples, ⌊steps·batch_size/n_train⌋.
    stopped_early : bool
        Whether patience ended the training (``stop_reason`` is ``PATIENCE``).
    restored_best : bool
        Whether the final weights are those of the best check (``best_step``).
    fit_s : float
        Wall time of the training loop, s.
    n_train, n_val : int
        Training samples (after the stride) and validation samples.
    x_scaler, y_scaler : MinMaxScaler
        The fitted scalers (the same object twice in ``SHARED`` mode).
    threads : int
        Torch threads used.
    steps : int
        Optimiser steps taken.
    best_step : int
        Optimiser steps taken when the best validation loss was checked (``steps`` without
        validation).
    best_val_loss : float or None
        That validation loss (scaled MSE); None without validation.
    stop_reason : StopReason
    check_steps : list of int
        Optimiser steps taken at each check (one per entry of ``train_loss``).
    batch_size : int
        Samples per batch: ``batch_size`` of the config, at most ``n_train`` in step mode.
    epochs : float
        Passes over the training samples: ``epochs_run`` in epoch mode, steps·batch_size/n_train
        in step mode.
    converged : bool
        Whether the validation loss had stopped improving when training ended: patience ran
        out, or the last tenth of the checks (at least one) brought no new best. False when the
        budget cut training off while it was still improving, and without validation.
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
    steps: int = 0
    best_step: int = 0
    best_val_loss: float | None = None
    stop_reason: StopReason = StopReason.EPOCHS
    check_steps: list[int] = field(default_factory=list)
    batch_size: int = 0
    epochs: float = 0.0
    converged: bool = False

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (losses, epochs, steps, time; not the scalers)."""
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
            "steps": int(self.steps),
            "best_step": int(self.best_step),
            "best_val_loss": None if self.best_val_loss is None else float(self.best_val_loss),
            "stop_reason": StopReason(self.stop_reason).value,
            "check_steps": [int(v) for v in self.check_steps],
            "batch_size": int(self.batch_size),
            "epochs": float(self.epochs),
            "converged": bool(self.converged),
        }


def _report_progress(bar: tqdm, done: int, train_loss: float, val_loss: float | None) -> None:
    """Move ``bar`` to ``done`` epochs (steps in step mode) with the latest losses; called after
    every validation check, whether the bar is drawn or not. It reads the losses and draws
    nothing from any random generator, so the training is the same with and without a bar."""
    val = f" val {val_loss:.3g}" if val_loss is not None else ""
    bar.set_postfix_str(f"loss {train_loss:.3g}{val}", refresh=False)
    bar.update(done - bar.n)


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
) -> None:
    """Put a saved training state back into model, optimiser and generators."""
    try:
        model.load_state_dict({k: v.to(device) for k, v in saved.model.items()}, strict=True)
        sd = optim.state_dict()
        sd["state"] = {i: {k: v.to(device) for k, v in st.items()} for i, st in saved.optim.items()}
        optim.load_state_dict(sd)
        shuffle.set_state(saved.shuffle)
        torch.set_rng_state(saved.global_rng)
    except (RuntimeError, KeyError, ValueError) as exc:
        raise ResumeError(f"the saved training state does not fit this network ({exc}); run without --resume") from None


class _BatchStream:
    """Step mode's batches: the next b indices of a stream of random permutations of 0..N−1.

    ``order`` is the current permutation and ``pos`` the next unused place in it; both are part
    of a saved training state, so a resumed training draws the same batches.
    """

    def __init__(
        self, n: int, b: int, shuffle: torch.Generator, device: torch.device,
        order: torch.Tensor | None = None, pos: int = 0,
    ) -> None:  # fmt: skip
        self.n, self.b, self.shuffle, self.device = n, b, shuffle, device
        # a resumed stream takes its saved permutation (drawing a new one would move `shuffle`)
        self.order = torch.randperm(n, generator=shuffle) if order is None else order.to(torch.int64)  # (N,)
        self.pos = int(pos)

    def next(self) -> torch.Tensor:
        """Indices of the next batch, shape (b,), on the training device."""
        a, b = self.pos, self.pos + self.b
        if b <= self.n:
            idx = self.order[a:b]  # (b,)
            self.pos = b
        else:  # the rest of this permutation, then the start of a new one
            head = self.order[a:]  # (n − a,)
            self.order = torch.randperm(self.n, generator=self.shuffle)  # (N,)
            self.pos = self.b - head.shape[0]
            idx = torch.cat([head, self.order[: self.pos]])  # (b,)
        return idx.to(self.device)


@contextlib.contextmanager
def _swapped(params: list[nn.Parameter], avg: list[torch.Tensor] | None) -> Iterator[None]:
    """Inside the block the parameters hold ``avg`` (and ``avg`` the parameters); swapped back
    after it. Nothing happens when ``avg`` is None."""
    if avg is None:
        yield
        return

    def swap() -> None:
        with torch.no_grad():
            for p, a in zip(params, avg):
                tmp = p.detach().clone()
                p.copy_(a)
                a.copy_(tmp)

    swap()
    try:
        yield
    finally:
        swap()


def _converged(stopped: bool, has_val: bool, wait: int, checks: int) -> bool:
    """Whether the validation loss had stopped improving (``TrainResult.converged``)."""
    if stopped:
        return True
    if not has_val or checks == 0:
        return False
    return wait >= max(1, math.ceil(checks / 10))


def train(
    model: nn.Module,
    data: TrainData,
    cfg: TrainConfig | None = None,
    *,
    label: str = "train",
    store: TrainingStore | None = None,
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
        Schedule (default: ``TrainConfig()``, i.e. Table 1). Epoch or step mode (module
        docstring).
    label : str
        Shown at the left of the progress bar.
    store : TrainingStore, optional
        Where the training saves (and resumes) its state (``models.resume``); None: the current
        ``checkpointing`` block's, if any.

    Returns
    -------
    TrainResult

    Raises
    ------
    TrainingInterrupted
        On Ctrl-C, saying how far training got (and where its state is, when checkpointing).
    """
    cfg = cfg or TrainConfig()
    device = _device(cfg)
    x_scaler, y_scaler = data.fit_scalers()
    step_mode = cfg.max_steps is not None
    early = cfg.patience is not None
    if (early or cfg.restore_best) and not data.has_val:
        budget = f"all {cfg.max_steps} steps" if step_mode else f"all {cfg.epochs} epochs"
        warnings.warn(
            f"{label}: early stopping / best-weights restore need validation data; none was"
            f" given, so {budget} run and the last weights are kept",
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
    # step mode: every batch is full, at most all samples; epoch mode: Table 1's batch
    bsz = min(cfg.batch_size, n) if step_mode else cfg.batch_size

    threads = cfg.threads or 1
    old_threads = torch.get_num_threads()
    fork_devices = [device.index or 0] if device.type == "cuda" else []
    total_units = int(cfg.max_steps if step_mode else cfg.epochs)  # type: ignore[arg-type]
    bar = None  # made once the start is known (a resumed training starts part way)
    train_loss: list[float] = []
    val_loss: list[float] = []
    check_steps: list[int] = []
    best, best_epoch, best_state, wait = math.inf, -1, None, 0
    best_step = 0
    steps = 0
    stopped = False
    state_stem, resume = next_state(label, store)
    skip = ("progress", "eval_batch_size")
    if not step_mode:  # so that epoch-mode states written before step mode existed still resume
        skip += ("max_steps", "min_steps", "eval_every", "lr_schedule", "warmup_steps", "ema_decay")
    schedule = {k: v for k, v in cfg.to_dict().items() if k not in skip}
    data_id = ""  # which data a saved state is for; hashed only when there is a state to save
    if state_stem is not None:
        data_id = fingerprint(data.x, data.y, data.x_val, data.y_val) + f";{data.scaling.value}"
    spent = 0.0  # seconds of earlier runs of a resumed training
    saved_units = 0  # epochs (steps in step mode) whose state is on disk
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
                _restore(saved, model, optim, shuffle, device)
                lp = saved.loop
                start = saved_units = int(lp["step"] if step_mode else lp["epoch"])
                train_loss, val_loss = list(lp["train_loss"]), list(lp["val_loss"])
                best, best_epoch, wait, stopped = lp["best"], lp["best_epoch"], lp["wait"], lp["stopped"]
                spent = float(lp.get("seconds", 0.0))
                best_state = {k: v.to(device) for k, v in saved.best.items()} if saved.best is not None else None
                if step_mode:
                    check_steps, best_step, steps = list(lp["check_steps"]), int(lp["best_step"]), start
                log.info("%s: resumed from %s after %s %d", label, state_stem, "step" if step_mode else "epoch", start)
            bar = progress_bar(
                total_units, label, enabled=cfg.progress, unit="step" if step_mode else "epoch", initial=start
            )

            def save(loop: dict[str, Any], extra: dict[str, torch.Tensor] | None = None) -> None:
                assert state_stem is not None
                loop = {
                    **loop, "train_loss": train_loss, "val_loss": val_loss, "best": best,
                    "best_epoch": best_epoch, "wait": wait, "stopped": stopped,
                    "seconds": spent + time.perf_counter() - t0,
                }  # fmt: skip
                save_state(
                    state_stem, model=model, optim=optim, best_state=best_state, shuffle=shuffle,
                    loop=loop, schedule=schedule, data=data_id, extra=extra,
                )  # fmt: skip

            if not step_mode:
                for epoch in range(start, int(cfg.epochs)):  # type: ignore[arg-type]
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
                    _report_progress(bar, epoch + 1, train_loss[-1], v)
                    if early and wait >= cfg.patience:
                        stopped = True
                    if state_stem is not None:
                        save({"epoch": epoch + 1})
                        saved_units = epoch + 1
                per_epoch = -(-n // cfg.batch_size)  # ⌈N / B⌉ steps in each epoch
                steps = len(train_loss) * per_epoch
                check_steps = [per_epoch * (i + 1) for i in range(len(train_loss))]
                best_step = per_epoch * (best_epoch + 1) if data.has_val else steps
            else:
                T, every = int(cfg.max_steps), cfg.check_every  # type: ignore[arg-type]
                if saved is not None:
                    order = saved.extra.get("order")
                    if order is None or order.shape != (n,) or "pos" not in saved.loop:
                        raise ResumeError(f"{state_stem}: the saved step-mode state has no valid batch order")
                    stream = _BatchStream(n, bsz, shuffle, device, order, saved.loop["pos"])
                else:
                    stream = _BatchStream(n, bsz, shuffle, device)
                params = [p for p in model.parameters()]
                avg = None  # the moving average of the weights, one tensor per parameter
                if cfg.ema_decay is not None:
                    if saved is not None:
                        avg = [saved.extra[f"ema.{i}"].to(device) for i in range(len(params))] if all(
                            f"ema.{i}" in saved.extra for i in range(len(params))
                        ) else None
                        if avg is None:
                            raise ResumeError(f"{state_stem}: the saved state lacks its weight average; delete it")
                    else:
                        avg = [p.detach().clone() for p in params]
                model.train()
                acc = torch.zeros((), device=device)  # sum of the training losses since the last check
                since = 0
                while steps < T and not stopped:
                    lr = lr_at_step(cfg, steps)
                    for g in optim.param_groups:
                        g["lr"] = lr
                    idx = stream.next()  # (b,)
                    pred = model(x[idx])  # (b, d)
                    loss = torch.mean((pred - y[idx]) ** 2)  # MSE (Table 1)
                    optim.zero_grad(set_to_none=True)
                    loss.backward()
                    if cfg.grad_clip is not None:
                        nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
                    optim.step()
                    acc += loss.detach()
                    since += 1
                    steps += 1
                    if avg is not None:
                        # θ̄ ← d·θ̄ + (1 − d)·θ; d grows from 0.18 to ema_decay so that the
                        # first weights do not linger in the average of a short training
                        d = min(cfg.ema_decay, (1.0 + steps) / (10.0 + steps))  # type: ignore[type-var]
                        with torch.no_grad():
                            for a, p in zip(avg, params):
                                a.lerp_(p, 1.0 - d)
                    if steps % every and steps < T:
                        continue
                    # a validation check: every `every` steps and after the last one
                    train_loss.append(float(acc) / since)
                    acc.zero_()
                    since = 0
                    check_steps.append(steps)
                    v = None
                    if data.has_val:
                        with _swapped(params, avg):  # validate the average (if there is one)
                            v = _mean_loss(model, xv, yv, cfg.eval_batch_size)
                            val_loss.append(v)
                            if v < best - cfg.min_delta:
                                best, best_epoch, best_step, wait = v, len(val_loss) - 1, steps, 0
                                if cfg.restore_best:
                                    best_state = copy.deepcopy(model.state_dict())
                            else:
                                wait += 1
                    _report_progress(bar, steps, train_loss[-1], v)
                    if early and wait >= cfg.patience and steps >= cfg.min_steps:
                        stopped = True
                    if state_stem is not None:
                        extra = {"order": stream.order}
                        extra.update({f"ema.{i}": a for i, a in enumerate(avg or [])})
                        loop = {"step": steps, "pos": stream.pos, "check_steps": check_steps, "best_step": best_step}
                        save(loop, extra)
                        saved_units = steps
                if not data.has_val:
                    best_step = steps
                if avg is not None:  # the training returns the average
                    with torch.no_grad():
                        for p, a in zip(params, avg):
                            p.copy_(a)
    except KeyboardInterrupt:
        unit = "steps" if step_mode else "epochs"
        done = steps if step_mode else len(train_loss)
        if state_stem is None:
            raise TrainingInterrupted(label, done, total_units, None, unit=unit) from None
        raise TrainingInterrupted(
            label, saved_units, total_units, state_stem if saved_units else None, unit=unit
        ) from None
    finally:
        torch.set_num_threads(old_threads)
        if bar is not None:
            bar.close()
    restored = False
    if cfg.restore_best and best_state is not None:
        if best_epoch != len(train_loss) - 1:  # the last check was not the best
            model.load_state_dict(best_state)
        restored = True
    if not data.has_val:
        best_epoch = len(train_loss) - 1
    model.to("cpu").eval()
    fit_s = spent + time.perf_counter() - t0
    if not data.has_val:
        reason = StopReason.NO_VALIDATION
    elif stopped:
        reason = StopReason.PATIENCE
    else:
        reason = StopReason.MAX_STEPS if step_mode else StopReason.EPOCHS
    log.info(
        "%s: %d steps (%d checks) in %.1f s, train loss %.3g, best val %.3g at step %d (%s)",
        label,
        steps,
        len(train_loss),
        fit_s,
        train_loss[-1],
        best if data.has_val else float("nan"),
        best_step,
        reason.value,
    )
    return TrainResult(
        train_loss=train_loss,
        val_loss=val_loss,
        best_epoch=best_epoch,
        epochs_run=(steps * bsz) // n if step_mode else len(train_loss),
        stopped_early=stopped,
        restored_best=restored,
        fit_s=fit_s,
        n_train=n,
        n_val=int(data.x_val.shape[0]) if data.has_val else 0,
        x_scaler=x_scaler,
        y_scaler=y_scaler,
        threads=threads,
        device=device.type,
        steps=steps,
        best_step=best_step,
        best_val_loss=float(best) if data.has_val and math.isfinite(best) else None,
        stop_reason=reason,
        check_steps=check_steps,
        batch_size=bsz,
        epochs=steps * bsz / n if step_mode else float(len(train_loss)),
        converged=_converged(stopped, data.has_val, wait, len(val_loss)),
    )
