"""Training presets: ``quick`` (tests, a first look), ``standard`` (the default run), ``paper``.

The architecture of every network is the same in all presets (the paper's); a preset only sets
the training schedule, through :func:`preset_config`. DESIGN.md gives the budgets: ``quick`` —
the whole ``run`` in under a minute; ``standard`` — the whole run in under 5 minutes on 2 CPU
cores; ``paper`` — Table 1 exactly, however long it takes.

The ``standard`` choices were measured on the default synthetic dataset (12 task sessions of
1801 frames, time split 0.8/0.1/0.1, so ~16 900 training frames and, at stride 4, ~4 200
training windows per encoder) on the project's 2-core machine; the figures are in
the README ("Learned models"). In a ``standard`` run each encoder then trains in 20–23 s and
the kinaesthetic regressor in ~5 s (one torch thread, nothing else running):

=========  ==========  ======  =====  ======  ============================================
preset     model       epochs  batch  lr      other
=========  ==========  ======  =====  ======  ============================================
paper      all         200     16     1e-4    no early stopping, no clipping, stride 1
standard   mapping     30      128    3e-3    patience 5, best weights, clip 1.0
standard   kin         30      128    3e-3    patience 5, best weights, clip 1.0
standard   encoder     20      128    2e-3    patience 4, best weights, clip 1.0, stride 4
quick      mapping     8       256    1e-2    patience 3, best weights, clip 1.0, stride 2
quick      kin         8       256    1e-2    patience 3, best weights, clip 1.0, stride 2
quick      encoder     3       256    3e-3    patience 2, best weights, clip 1.0, stride 4
=========  ==========  ======  =====  ======  ============================================

Why these: the encoder's validation loss is noisy from epoch to epoch, so early stopping keeps
the best epoch (``restore_best``). The four encoder trainings of a ``standard`` run (ψ_vis and
ψ_kin at m = 1 and 3) are most of its time, so the schedule was chosen for the run's 5-minute
budget: test RMSE (deg) on the default dataset, seed 0, one torch thread, all four together:

=====================  ======  ======  ======  ======  ==========
schedule               vis@1   kin@1   vis@3   kin@3   fits (s)
=====================  ======  ======  ======  ======  ==========
persistence            1.53    3.50    4.20    4.31
64 / 1e-3, stride 2    2.29    3.45    2.58    4.37    188
128 / 2e-3, stride 2   1.52    4.09    2.76    4.24    149
64 / 1e-3, stride 4    2.07    3.73    3.12    4.85    92
128 / 2e-3, stride 3   2.01    3.77    3.02    4.64    96
128 / 2e-3, stride 4   2.06    3.68    3.11    4.94    80
=====================  ======  ======  ======  ======  ==========

Windows overlap in all but one frame, so a stride of 4 still sees every frame in four windows
per epoch. Against stride 2 it costs accuracy at m = 3 on this seed (one seed each: how much of
the differences between rows is seed-to-seed spread was not measured) and halves the time. The
filters beat every row at m = 3. Table 1 gives the encoder's schedule; the paper states none
for its mapping and kinaesthetic networks, so ``paper`` uses Table 1 for them too (expect
hours on a CPU: 200 epochs of ~17 000 windows in batches of 16).
"""

from __future__ import annotations

import enum
from dataclasses import replace
from typing import Any

from models.training import TrainConfig

__all__ = ["ModelKind", "Preset", "preset_config"]


class Preset(str, enum.Enum):
    """A training budget (DESIGN.md, "Presets and budgets")."""

    QUICK = "quick"
    STANDARD = "standard"
    PAPER = "paper"


class ModelKind(str, enum.Enum):
    """The networks a preset has a schedule for."""

    MAPPING = "mapping"  # MappingNet, glove → Allegro joints
    KIN = "kin"  # KinRegressor, Allegro joints → ψ_kin
    ENCODER = "encoder"  # EncoderPredictor, window of ψ → ψ[n + m]


_PAPER = TrainConfig()  # the defaults of TrainConfig are Table 1

_TABLE: dict[tuple[Preset, ModelKind], TrainConfig] = {
    (Preset.PAPER, ModelKind.MAPPING): _PAPER,
    (Preset.PAPER, ModelKind.KIN): _PAPER,
    (Preset.PAPER, ModelKind.ENCODER): _PAPER,
    # standard: large batches and a higher learning rate, so that few epochs suffice; early
    # stopping on the validation loss ends a run once it has converged.
    (Preset.STANDARD, ModelKind.MAPPING): TrainConfig(
        epochs=30, batch_size=128, lr=3e-3, patience=5, restore_best=True, grad_clip=1.0
    ),
    (Preset.STANDARD, ModelKind.KIN): TrainConfig(
        epochs=30, batch_size=128, lr=3e-3, patience=5, restore_best=True, grad_clip=1.0
    ),
    (Preset.STANDARD, ModelKind.ENCODER): TrainConfig(
        epochs=20, batch_size=128, lr=2e-3, patience=4, restore_best=True, grad_clip=1.0, stride=4
    ),
    (Preset.QUICK, ModelKind.MAPPING): TrainConfig(
        epochs=8, batch_size=256, lr=1e-2, patience=3, restore_best=True, grad_clip=1.0, stride=2
    ),
    (Preset.QUICK, ModelKind.KIN): TrainConfig(
        epochs=8, batch_size=256, lr=1e-2, patience=3, restore_best=True, grad_clip=1.0, stride=2
    ),
    (Preset.QUICK, ModelKind.ENCODER): TrainConfig(
        epochs=3, batch_size=256, lr=3e-3, patience=2, restore_best=True, grad_clip=1.0, stride=4
    ),
}


def preset_config(preset: Preset | str, kind: ModelKind | str, **overrides: Any) -> TrainConfig:
    """The training schedule of one network under a preset.

    Parameters
    ----------
    preset : Preset or str
        ``"quick"``, ``"standard"`` or ``"paper"``.
    kind : ModelKind or str
        ``"mapping"``, ``"kin"`` or ``"encoder"``.
    **overrides
        Fields of :class:`TrainConfig` to change (e.g. ``seed=3``, ``progress=False``).

    Raises
    ------
    ValueError
        For an unknown preset or kind (the message lists the valid ones).
    """
    try:
        p = Preset(preset)
    except ValueError:
        raise ValueError(
            f"unknown preset {preset!r}; valid: {', '.join(x.value for x in Preset)}"
        ) from None
    try:
        k = ModelKind(kind)
    except ValueError:
        raise ValueError(
            f"unknown model kind {kind!r}; valid: {', '.join(x.value for x in ModelKind)}"
        ) from None
    cfg = _TABLE[(p, k)]
    return replace(cfg, **overrides) if overrides else cfg
