"""Training presets: ``quick`` (tests, a first look), ``standard`` (the default run), ``paper``.

The architecture of every network is the same in all presets (the paper's); a preset only sets
the training schedule, through :func:`preset_config`. docs/architecture.md gives the budgets: ``quick`` —
the whole ``run`` in under a minute; ``standard`` — the whole run in under 5 minutes on 2 CPU
cores; ``paper`` — Table 1 exactly, however long it takes.

``quick`` and ``standard`` are budgets of optimiser steps (``TrainConfig.max_steps``, see
``models.training``), not of epochs, so that one schedule fits a 600-frame recording and the
17 000-frame default world alike: the epoch schedule that suited the world gave a 600-frame
recording 20 steps or fewer, far too few to learn anything. A small training set gets many
epochs (``min_steps`` guarantees them before early stopping may end a training), a large one
few. Validation is checked every ``eval_every`` steps on the moving average of the weights
(``ema_decay``), and the best check's weights are kept.

=========  ========  =====  =====  ====  =====  ==========================================
preset     model     steps  batch  lr    min    other
=========  ========  =====  =====  ====  =====  ==========================================
paper      all       –      16     1e-4  –      200 epochs, constant rate, no early stopping,
                                                no clipping (Table 1)
standard   encoder   4000   256    3e-3  2000   cosine; EMA 0.995; check every 200; patience 5
standard   mapping   3000   256    3e-3  1000   cosine; EMA 0.995; check every 150; patience 5
standard   kin       3000   256    3e-3  1000   as mapping
quick      encoder   80     64     1e-2  40     cosine, warm-up 8; EMA 0.95; check every 20;
                                                patience 2
quick      mapping   400    256    1e-2  100    cosine; EMA 0.99; check every 40; patience 3
quick      kin       400    256    1e-2  100    as mapping
=========  ========  =====  =====  ====  =====  ==========================================

Every ``quick``/``standard`` schedule restores its best weights, clips the gradient norm to 1.0
and uses every sample (stride 1). The encoder's steps are what a run costs; a step-budgeted
training runs the encoder's blocks in their collapsed form (``models.encoder``: the same
function and dropout noise, 3–5× cheaper a step), the epoch mode of ``paper`` its modules.

Measured on the default world (``WorldConfig()``, seed 0: 12 sessions of 1801 frames, time split
0.8 / 0.1 / 0.1, ~16 700 training windows per encoder) through ``run_benchmark`` with
Persistence and Encoder on ψ_vis and ψ_kin at m = 1 and 3: test RMSE in degrees, and the four
encoder trainings' seconds together, one torch thread each, on a 2-core AMD EPYC VM with other
processes running beside them (load 1–2), so the seconds are as measured, not best cases. Each
row trains the kinaesthetic regressor with its preset's MLP schedule, which changes ψ_kin and
persistence on it ("old": the epoch schedules that these replace):

=======================================  =====  =====  =====  =====  ========
schedule of the encoder                  vis@1  kin@1  vis@3  kin@3  fits (s)
=======================================  =====  =====  =====  =====  ========
persistence, old ψ_kin                   1.53   3.59   4.20   4.33
persistence, new ψ_kin                   1.53   3.53   4.20   4.23
paper (200 epochs of 16, lr 1e-4)        1.07   –      –      –      ~1140
old standard (20 epochs of 128, str. 4)  2.06   3.99   3.14   5.15   58
**standard** (4000 × 256, cosine, EMA)   1.17   3.54   2.05   4.08   159
5000 × 128, cosine, EMA                  1.18   3.55   2.03   4.04   158
3000 × 256, cosine, EMA                  1.20   3.53   2.19   4.12   124
4000 × 256, constant rate, EMA           1.20   3.59   2.05   4.09   163
4000 × 256, one-cycle, EMA               1.17   3.65   2.06   4.16   134
4000 × 256, cosine, no EMA               1.12   3.69   2.26   4.36   108
old quick (3 epochs of 256, stride 4)    4.26   6.98   5.66   8.08   11
**quick** (80 × 64)                      4.46   8.18   5.05   7.81   4
=======================================  =====  =====  =====  =====  ========

(persistence on ψ_kin of the quick rows: 6.07 and 6.06 at m = 1, 6.50 and 6.48 at m = 3.)
The paper row is Encoder/vis at m = 1 only: one training of about 19 minutes on one core, on the
same split and test samples, measured before these schedules; its other columns were not run.

Why these. The encoder's progress is bound by its number of steps, not of samples: after 1500
steps, batches of 64, 256 and 512 ended within 4 % of each other in validation MSE, while going
from 1500 to 5000 steps took vis@1 from 1.55 to 1.16; a rate above 3e-3 (6e-3, 1.2e-2) was no
faster. The moving average makes the validation loss smooth enough for patience to mean
something: without it, at a constant rate the validation loss wandered by ±15 % from check to
check, and with the cosine rate patience ended all four trainings at 2600–2800 steps (hence the
last standard row's fast fits, and its lucky vis@1 beside the worst m = 3). 4000 steps of 256
keep the whole ``teleop-intent run --preset standard`` within its budget: 3 min 59 s, of which
29 s simulating the world, 163 s the four encoder trainings and 5.6 s the kinaesthetic regressor
(its Encoder/vis at m = 1: 1.17); 3000 steps would save ~35 s for 1.20 at vis@1. One seed of the
weights in each row: with seeds 1 and 2 (the same data) ``standard`` gave 1.12 and 1.31 at
vis@1, a spread larger than most differences between rows. On a 600-frame recording
``standard``'s 2000–4000 steps of 256 are 1000–2000 epochs. ``quick`` costs about what the epoch
schedule did: the whole quick run took 40.7 s against 39.4 s (back to back, time split; 5-fold
rolling origin: 85 s against 76.5 s), and its Encoder/vis at m = 1 on the quick world came to
1.95° instead of 19.7°; it has converged nowhere. Table 1 gives the encoder's schedule; the
paper states none for its mapping and kinaesthetic networks, so ``paper`` uses Table 1 for them
too (hours on a CPU: 200 epochs of ~17 000 windows in batches of 16).
"""

from __future__ import annotations

import enum
from dataclasses import replace
from typing import Any

from models.training import TrainConfig

__all__ = ["ModelKind", "Preset", "preset_config"]


class Preset(str, enum.Enum):
    """A training budget (docs/architecture.md, "Presets and budgets")."""

    QUICK = "quick"
    STANDARD = "standard"
    PAPER = "paper"


class ModelKind(str, enum.Enum):
    """The networks a preset has a schedule for."""

    MAPPING = "mapping"  # MappingNet, glove → Allegro joints
    KIN = "kin"  # KinRegressor, Allegro joints → ψ_kin
    ENCODER = "encoder"  # EncoderPredictor, window of ψ → ψ[n + m]


_PAPER = TrainConfig()  # the defaults of TrainConfig are Table 1

#: standard, mapping and kinaesthetic MLPs: 3000 steps of 256 (≈ 45 epochs of the default world's
#: ~17 000 frames), early stopping after 5 checks (750 steps) without a better validation loss
_STANDARD_MLP = TrainConfig(
    max_steps=3000, min_steps=1000, eval_every=150, patience=5, batch_size=256, lr=3e-3,
    lr_schedule="cosine", ema_decay=0.995, restore_best=True, grad_clip=1.0,
)
#: quick, mapping and kinaesthetic MLPs: an eighth of standard's steps at a higher rate
_QUICK_MLP = TrainConfig(
    max_steps=400, min_steps=100, eval_every=40, patience=3, batch_size=256, lr=1e-2,
    lr_schedule="cosine", ema_decay=0.99, restore_best=True, grad_clip=1.0,
)

_TABLE: dict[tuple[Preset, ModelKind], TrainConfig] = {
    (Preset.PAPER, ModelKind.MAPPING): _PAPER,
    (Preset.PAPER, ModelKind.KIN): _PAPER,
    (Preset.PAPER, ModelKind.ENCODER): _PAPER,
    # standard: a budget of optimiser steps whatever the data's size (encoder: ~61 epochs of the
    # default world, over 1000 of a 600-frame recording from min_steps alone), a cosine rate, the
    # weights' average validated and kept, early stopping once the validation loss has not
    # improved for 5 checks (1000 steps) after min_steps
    (Preset.STANDARD, ModelKind.MAPPING): _STANDARD_MLP,
    (Preset.STANDARD, ModelKind.KIN): _STANDARD_MLP,
    (Preset.STANDARD, ModelKind.ENCODER): TrainConfig(
        max_steps=4000, min_steps=2000, eval_every=200, patience=5, batch_size=256, lr=3e-3,
        lr_schedule="cosine", ema_decay=0.995, restore_best=True, grad_clip=1.0,
    ),
    # quick: about the cost of the epoch schedule it replaces (the tests' runs and a first look);
    # converged on no dataset
    (Preset.QUICK, ModelKind.MAPPING): _QUICK_MLP,
    (Preset.QUICK, ModelKind.KIN): _QUICK_MLP,
    (Preset.QUICK, ModelKind.ENCODER): TrainConfig(
        max_steps=80, min_steps=40, eval_every=20, patience=2, batch_size=64, lr=1e-2,
        lr_schedule="cosine", warmup_steps=8, ema_decay=0.95, restore_best=True, grad_clip=1.0,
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
