"""What the project's networks share: parameters, weight initialisation, fitting through
:func:`models.training.train`, and the registry that checkpoints use.

A *network model* (``MappingNet``, ``KinRegressor``, ``EncoderPredictor``) follows
scikit-learn's conventions: ``__init__`` only stores its parameters (the architecture config and
the training schedule), ``fit`` learns and returns ``self``, learned attributes end in ``_``
(``net_`` — the ``torch.nn.Module``, ``x_scaler_``/``y_scaler_`` — the min-max scalers fitted on
its training data, ``train_result_``). ``get_params()`` returns the JSON-able parameters that
fix the architecture: they are what a checkpoint stores and compares.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar

import torch
from torch import nn

from models.checkpoint import load_checkpoint, register_architecture, registered_architectures, save_checkpoint
from models.pipeline import MinMaxScaler
from models.presets import ModelKind, Preset, preset_config
from models.resume import TrainingStore
from models.training import TrainConfig, TrainData, TrainResult, train

try:  # Python >= 3.11
    from typing import Self
except ImportError:  # pragma: no cover - Python 3.10
    from typing_extensions import Self

__all__ = [
    "NetworkModel",
    "glorot_uniform_",
    "registered_architectures",
]

def glorot_uniform_(
    w: torch.Tensor, fan_in: int, fan_out: int, generator: torch.Generator | None
) -> torch.Tensor:
    """Keras' default kernel initialiser: U(−a, a), a = √(6 / (fan_in + fan_out)), in place."""
    a = math.sqrt(6.0 / (fan_in + fan_out))
    with torch.no_grad():
        return w.uniform_(-a, a, generator=generator)


def init_linear_(layer: nn.Linear, generator: torch.Generator | None) -> None:
    """Glorot-uniform weight and zero bias (Keras' ``Dense`` defaults), in place."""
    glorot_uniform_(layer.weight, layer.in_features, layer.out_features, generator)
    if layer.bias is not None:
        with torch.no_grad():
            layer.bias.zero_()


class NetworkModel:
    """Base of the project's torch models (see the module docstring).

    Subclasses set ``arch`` (the name a checkpoint records) and ``kind`` (for the presets) and
    implement ``get_params``, ``_build_net`` and ``_from_params``.
    """

    arch: ClassVar[str] = ""
    kind: ClassVar[ModelKind]

    train_config: TrainConfig | None
    net_: nn.Module | None = None
    x_scaler_: MinMaxScaler | None = None
    y_scaler_: MinMaxScaler | None = None
    train_result_: TrainResult | None = None
    #: Where ``fit``'s training saves its state (``models.resume.TrainingStore``), handed over
    #: explicitly by a caller such as the evaluation runner; None: the current ``checkpointing``
    #: block's, if any. Not a parameter: it is not saved with the model.
    training_store: TrainingStore | None = None

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if cls.__dict__.get("arch"):  # a class that names its own architecture: a subclass that
            register_architecture(cls)  # inherits the name (a test's variant) must not take it over

    # -- to implement ------------------------------------------------------------------------
    def get_params(self) -> dict[str, Any]:
        """The JSON-able parameters that fix the architecture (what checkpoints compare)."""
        raise NotImplementedError

    @classmethod
    def _from_params(cls, params: Mapping[str, Any]) -> Self:
        """A new, unfitted model from ``get_params()``'s output."""
        raise NotImplementedError

    def _build_net(self, generator: torch.Generator | None) -> nn.Module:
        """A freshly initialised ``nn.Module`` (weights drawn from ``generator``)."""
        raise NotImplementedError

    # -- shared ------------------------------------------------------------------------------
    def resolved_train_config(self) -> TrainConfig:
        """The schedule ``fit`` uses: ``train_config``, or the ``standard`` preset's."""
        return self.train_config or preset_config(Preset.STANDARD, self.kind)

    def new_net(self, seed: int | None = None) -> nn.Module:
        """A freshly initialised network, its weights drawn from ``torch.Generator(seed)``.

        Built inside ``torch.random.fork_rng``: torch's layer constructors draw a default
        initialisation from the global generator before ours overwrites it, and the caller's
        global random state must not change.
        """
        with torch.random.fork_rng(devices=[]):
            gen = None if seed is None else torch.Generator().manual_seed(int(seed))
            return self._build_net(gen)

    def _fit_net(self, data: TrainData) -> None:
        """Build the network from the seed, train it, keep it and its scalers."""
        cfg = self.resolved_train_config()
        net = self.new_net(cfg.seed)
        self._prepare_training(net, cfg)
        result = train(net, data, cfg, label=getattr(self, "name", self.arch), store=self.training_store)
        self.net_ = net.eval()
        self.x_scaler_, self.y_scaler_ = result.x_scaler, result.y_scaler
        self.train_result_ = result

    def _prepare_training(self, net: nn.Module, cfg: TrainConfig) -> None:
        """Subclass hook: set up ``net`` for a training under ``cfg`` (default: nothing)."""

    @property
    def is_fitted(self) -> bool:
        return self.net_ is not None and self.x_scaler_ is not None

    def _check_net(self) -> nn.Module:
        if self.net_ is None or self.x_scaler_ is None or self.y_scaler_ is None:
            raise RuntimeError(
                f"{type(self).__name__} is not fitted yet: call fit(...) or load a checkpoint"
            )
        return self.net_

    @property
    def n_params(self) -> int:
        """Number of trainable parameters of the network."""
        net = self.net_ if self.net_ is not None else self.new_net(0)
        return int(sum(p.numel() for p in net.parameters()))

    def save(self, path: Any) -> Any:
        """Write a checkpoint (see ``models.checkpoint.save_checkpoint``)."""
        return save_checkpoint(self, path)

    @classmethod
    def load(cls, path: Any) -> Self:
        """Read a checkpoint of this class (``ValueError`` if it holds another)."""
        return load_checkpoint(path, expect=cls)  # type: ignore[return-value]

    def _after_load(self) -> None:
        """Hook run once weights and scalers are restored (e.g. reset per-session state)."""

    # -- what training did ---------------------------------------------------------------------
    #: The keys of :meth:`training_summary` (subclasses may add their own after these).
    SUMMARY_KEYS: ClassVar[tuple[str, ...]] = (
        "steps", "epochs", "batch_size", "n_train", "n_val", "stop_reason", "best_step",
        "best_val_loss", "converged",
    )  # fmt: skip

    def training_summary(self) -> dict[str, Any]:
        """How the network's training went, as JSON-able values.

        Returns
        -------
        dict
            ``steps`` (optimiser steps), ``epochs`` (float: passes over the ``n_train``
            training samples, steps × ``batch_size`` / n_train in step mode), ``batch_size``,
            ``n_train``, ``n_val``, ``stop_reason`` (``"patience"``, ``"max_steps"``,
            ``"epochs"`` or ``"no_validation"``), ``best_step`` (steps taken at the best
            validation check), ``best_val_loss`` (that check's MSE on the min-max *scaled*
            targets; None without validation), ``converged`` (bool: the validation loss had
            stopped improving — patience ran out, or the last tenth of the checks brought no new
            best — rather than the budget cutting it off while still improving; False without
            validation), and whatever the subclass adds
            (``EncoderPredictor``: ``val_mse``, ``val_mse_persistence``). Every value is None for
            a model loaded from a checkpoint (its training is not part of it).

        Raises
        ------
        RuntimeError
            If the model is not fitted.
        """
        self._check_net()
        r = self.train_result_
        if r is None:
            return {k: None for k in (*self.SUMMARY_KEYS, *self._summary_extra())}
        return {
            "steps": int(r.steps),
            "epochs": float(r.epochs),
            "batch_size": int(r.batch_size),
            "n_train": int(r.n_train),
            "n_val": int(r.n_val),
            "stop_reason": r.stop_reason.value,
            "best_step": int(r.best_step),
            "best_val_loss": None if r.best_val_loss is None else float(r.best_val_loss),
            "converged": bool(r.converged),
            **self._summary_extra(),
        }

    def _summary_extra(self) -> dict[str, Any]:
        """Subclass hook: further entries of :meth:`training_summary` (JSON-able)."""
        return {}
