"""The paper's "attention-based convolutional encoder": ψ[n + m] from the last r values of ψ.

The paper (section 1.3, Fig. 5) follows the Keras example "Timeseries classification with a
Transformer model" (keras-io, ``timeseries_classification_transformer.py``), turned from
classification into regression: ``num_blocks`` encoder blocks — multi-head self-attention
(``num_heads`` = 4 heads of ``key_dim`` = 256), then a feed-forward part of two kernel-size-1
convolutions (``ff_dim`` = 4 filters, then back to C), each with dropout, a layer norm and a
residual connection — then global average pooling, an MLP head (128 ReLU units, dropout) and a
linear output of one value. Keras' initialisers are kept (Glorot-uniform kernels, zero biases)
and so are the parameter counts (7169 per attention layer for C = 1, as in the example's
summary).

Two versions of that example exist, and both are here as configuration:

``NormPlacement.PRE`` (the example's original 2021 version)
    ``h = x + Dropout(MHA(LN(x)))``; ``out = h + Conv(Dropout(ReLU(Conv(LN(h)))))``.
``NormPlacement.POST`` (the later version)
    ``h = x + LN(Dropout(MHA(x)))``; ``out = h + LN(Conv(Dropout(ReLU(Conv(h)))))``.

and for the pooling of the (B, T, C) output of the blocks:

``Pooling.CHANNELS`` — Keras ``GlobalAveragePooling1D(data_format="channels_first")``
    That layer reads its input as (batch, channels, steps) and averages the *last* axis; on the
    blocks' (B, T, C) tensor the last axis is C, so it averages over the channels and keeps
    the time axis: (B, T, C) → (B, T). With a univariate ψ (C = 1) the head sees the whole
    r-vector. This is what the 2021 example does (its summary shows the pooling's output as
    ``(None, 500)``, the sequence length).
``Pooling.TIME`` — Keras ``GlobalAveragePooling1D(data_format="channels_last")`` (the default)
    Averages over T: (B, T, C) → (B, C). With C = 1 the head sees one number per window, the
    window's mean (shifted by a learned constant, see below), so it cannot tell a rising ψ from
    a falling one: it learns a lagged, smoothed ψ and stops improving.

The default, and the ``paper`` preset's choice, is ``PRE`` + ``CHANNELS``: the example's
original version, and the pooling that learns.

A fact worth knowing about this architecture on a univariate input (C = 1): Keras'
``LayerNormalization`` (and ``torch.nn.LayerNorm(C)``) normalises over the channel axis, and over
a single channel x − mean(x) = 0, so every layer norm outputs its bias β whatever its input. In
``PRE`` the attention and the feed-forward part then see a constant, and each block adds a
learned constant to its input; in ``POST`` the layer norm replaces the sub-layer's output by β,
with the same effect. With C = 1 the four blocks therefore reduce, exactly, to ``x + c``: the
network is an MLP on the (shifted) window. The blocks are computed in full all the same (they
carry the paper's parameters, and with C > 1 they are not degenerate); a test checks the
identity.

In training the blocks are not quite ``x + c``: dropout acts on the attention probabilities
and on each sub-layer's output, so each block adds a learned constant times random factors. A
step-budgeted training (``TrainConfig.max_steps``) of a univariate net runs that collapsed form
(:meth:`EncoderNet.forward_collapsed`): the same function with the same dropout noise in
distribution, 3–5× cheaper per step, since neither the (B, H, T, T) attention of a constant
input nor its B·H·T·T dropout masks are formed (a row's kept probabilities are one binomial
draw). The epoch mode of Table 1 (the ``paper`` preset) runs the modules, as it always has, so
that its numbers stay the same bit for bit. Tests check the two against each other: the same
outputs and gradients from the same random state where attention dropout is off, the binomial
draws against their distribution, and the same output distribution with every dropout on.

Attention is computed exactly, but in a folded form that costs O(T²·C) per head instead of
O(T²·key_dim) when C < key_dim (see :class:`MultiHeadSelfAttention`); this and the inference
plan of :class:`EncoderNet` (no approximation in either) are what keep one step well under a
millisecond and training within the ``standard`` budget.

Missing observations (NaN) in the input: each missing frame takes the last finite observation
before it (forward fill); frames before the session's first finite observation (and before the
session's start, while fewer than r frames have been seen) take that first finite
observation — it is in the window already, so nothing from the future is used. Until a first
finite observation arrives the prediction is NaN (these frames are never scored, docs/architecture.md).
"""

from __future__ import annotations

import enum
import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import ArrayLike, NDArray
from torch import nn

from estimators.interface import BasePredictor, Series
from estimators.saving import config_from_dict, config_to_dict
from models.base import NetworkModel, glorot_uniform_, init_linear_
from models.inference import EncoderPlan, PlannedModule
from models.pipeline import sliding_windows
from models.presets import ModelKind
from models.training import ScalingMode, TrainConfig, TrainData

__all__ = [
    "EncoderConfig",
    "EncoderNet",
    "EncoderPredictor",
    "MultiHeadSelfAttention",
    "NormPlacement",
    "PointwiseConv1d",
    "Pooling",
    "fill_missing",
    "kept_row_sums",
]


class NormPlacement(str, enum.Enum):
    """Where each block's layer norms sit (see the module docstring)."""

    PRE = "pre"  # LN → sub-layer → dropout → + residual (keras-io example, original 2021)
    POST = "post"  # sub-layer → dropout → LN → + residual (the example's later version)


class Pooling(str, enum.Enum):
    """Which axis of the blocks' (B, T, C) output the global average pooling removes."""

    CHANNELS = "channels"  # mean over C → (B, T); Keras data_format="channels_first"
    TIME = "time"  # mean over T → (B, C); Keras data_format="channels_last"


@dataclass(frozen=True)
class EncoderConfig:
    """Architecture of the encoder (defaults: the Keras example's hyperparameters)."""

    key_dim: int = 256  # size of each attention head (Keras key_dim / the example's head_size)
    num_heads: int = 4  # attention heads
    ff_dim: int = 4  # filters of the first kernel-size-1 convolution of the feed-forward part
    num_blocks: int = 4  # encoder blocks
    mlp_units: tuple[int, ...] = (128,)  # hidden ReLU layers of the head
    dropout: float = 0.25  # dropout in the blocks (attention probabilities, both sub-layers)
    mlp_dropout: float = 0.4  # dropout after each hidden layer of the head
    norm: NormPlacement = NormPlacement.PRE  # the 2021 example (see the module docstring)
    pooling: Pooling = Pooling.CHANNELS  # keeps the r-vector for the head; TIME stops learning
    ln_eps: float = 1e-6  # layer-norm epsilon (Keras example)
    channels: int = 1  # C, input channels; 1 for one stream of ψ

    def __post_init__(self) -> None:
        object.__setattr__(self, "norm", NormPlacement(self.norm))
        object.__setattr__(self, "pooling", Pooling(self.pooling))
        object.__setattr__(self, "mlp_units", tuple(int(u) for u in self.mlp_units))
        for name in ("key_dim", "num_heads", "ff_dim", "channels"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"EncoderConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.num_blocks < 0 or any(u < 1 for u in self.mlp_units):
            raise ValueError("EncoderConfig: num_blocks must be >= 0 and every mlp unit >= 1")
        for name in ("dropout", "mlp_dropout"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"EncoderConfig.{name} must be in [0, 1), got {getattr(self, name)}")


# -- building blocks ---------------------------------------------------------------------------
class PointwiseConv1d(nn.Module):
    """A kernel-size-1 convolution over time, applied to (B, T, C) tensors without transposing.

    A convolution of kernel size 1 is the same linear map at every time step, so it is one
    ``F.linear`` over the last axis. ``weight`` has shape (out, in): the weight of the
    equivalent ``nn.Conv1d(in, out, kernel_size=1)`` without its trailing kernel axis of 1.
    """

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.empty(out_channels, in_channels))
        self.bias = nn.Parameter(torch.zeros(out_channels))

    def reset_parameters(self, generator: torch.Generator | None) -> None:
        out_c, in_c = self.weight.shape
        glorot_uniform_(self.weight, in_c, out_c, generator)  # Keras Conv1D: fans in·k, out·k
        with torch.no_grad():
            self.bias.zero_()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.linear(x, self.weight, self.bias)  # (B, T, in) -> (B, T, out)


class MultiHeadSelfAttention(nn.Module):
    """Keras ``MultiHeadAttention(num_heads=H, key_dim=D)(x, x)``, with explicit projections.

    Parameters ``q``, ``k``, ``v`` (C → H·D, with bias) and ``o`` (H·D → C, with bias) are the
    four projections of Keras' layer. The result is softmax(q kᵀ / √D) v per head, projected
    back to C; dropout (rate ``dropout``) acts on the attention probabilities, as in Keras.

    Two exact ways to compute it:

    * standard (``folded=False``): project to (B, H, T, D), scores q kᵀ/√D, softmax over the
      keys, weighted values, output projection.
    * folded (the default when C < D): per head, with W the (D, C) projection matrices,
      qᵢ·kⱼ = xᵢᵀ(W_qᵀW_k)xⱼ + (W_kᵀb_q)·xⱼ + [terms in i alone], and the terms in i alone
      cancel in the softmax over j; the output Σⱼ pᵢⱼ W_o(W_v xⱼ + b_v) folds W_oW_v into a
      C×C matrix and W_o b_v into a C-vector. Everything is then C×C instead of D long: a
      univariate input costs O(T²) per head instead of O(T²·256). Same function, same
      gradients; only the rounding differs.
    """

    def __init__(
        self, channels: int, num_heads: int, key_dim: int, dropout: float = 0.0,
        folded: bool | None = None,
    ) -> None:
        super().__init__()
        self.channels, self.num_heads, self.key_dim = channels, num_heads, key_dim
        self.dropout = float(dropout)
        self.folded = (channels < key_dim) if folded is None else bool(folded)
        self.q = nn.Linear(channels, num_heads * key_dim)
        self.k = nn.Linear(channels, num_heads * key_dim)
        self.v = nn.Linear(channels, num_heads * key_dim)
        self.o = nn.Linear(num_heads * key_dim, channels)

    def reset_parameters(self, generator: torch.Generator | None) -> None:
        # Keras EinsumDense kernels (C, H, D) and (H, D, C): Glorot fans C and H·D; zero biases
        for lin in (self.q, self.k, self.v, self.o):
            init_linear_(lin, generator)

    def folded_mats(self) -> tuple[torch.Tensor, ...]:
        """(A, u, M, c, const) of the folded form (class docstring), from the current weights.

        Shapes: A (H, C, C), u (H, C), M (H, C, C), c (H, C), const = Σ_h c_h + b_o (C,).
        """
        H, D, C = self.num_heads, self.key_dim, self.channels
        scale = 1.0 / math.sqrt(D)
        wq = self.q.weight.view(H, D, C)  # (H·D, C) -> (H, D, C)
        wk = self.k.weight.view(H, D, C)  # (H, D, C)
        wv = self.v.weight.view(H, D, C)  # (H, D, C)
        bq = self.q.bias.view(H, D)  # (H, D)
        bv = self.v.bias.view(H, D)  # (H, D)
        wo = self.o.weight.view(C, H, D)  # (C, H·D) -> (C, H, D)
        a = torch.einsum("hdc,hde->hce", wq, wk) * scale  # (H, C, C): xᵢᵀ A xⱼ
        u = torch.einsum("hdc,hd->hc", wk, bq) * scale  # (H, C): the term in xⱼ alone
        m = torch.einsum("hdc,ehd->hce", wv, wo)  # (H, C, C): value, then output projection
        c = torch.einsum("hd,ehd->he", bv, wo)  # (H, C): value bias through the output
        const = c.sum(dim=0) + self.o.bias  # (C,): bias part when attention rows sum to 1
        return a, u, m, c, const

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, T, C = x.shape  # (B, T, C)
        H, D = self.num_heads, self.key_dim
        drop = self.training and self.dropout > 0
        if not self.folded:
            q = self.q(x).view(B, T, H, D).transpose(1, 2)  # (B, T, H·D) -> (B, H, T, D)
            k = self.k(x).view(B, T, H, D).transpose(1, 2)  # (B, H, T, D)
            v = self.v(x).view(B, T, H, D).transpose(1, 2)  # (B, H, T, D)
            s = (q @ k.transpose(-1, -2)) / math.sqrt(D)  # (B, H, T, T)
            p = torch.softmax(s, dim=-1)  # (B, H, T, T), softmax over the keys j
            if drop:
                p = F.dropout(p, self.dropout, True)
            y = (p @ v).transpose(1, 2).reshape(B, T, H * D)  # (B, H, T, D) -> (B, T, H·D)
            return self.o(y)  # (B, T, C)
        a, u, m, c, const = self.folded_mats()
        if C == 1:
            return self._attend_univariate(x, a, u, m, c, const)
        xh = x.unsqueeze(1)  # (B, 1, T, C)
        s = (xh @ a) @ xh.transpose(-1, -2)  # (B, H, T, C) @ (B, 1, C, T) -> (B, H, T, T)
        s = s + (x @ u.T).transpose(1, 2).unsqueeze(2)  # (B, T, H) -> (B, H, 1, T): term in xⱼ
        p = torch.softmax(s, dim=-1)  # (B, H, T, T)
        if drop:
            p = F.dropout(p, self.dropout, True)
        y = ((p @ xh) @ m).sum(dim=1)  # (B, H, T, C) @ (H, C, C) -> sum over heads (B, T, C)
        w = p.sum(dim=-1).transpose(1, 2)  # (B, H, T) -> (B, T, H): row sums (1 without dropout)
        return y + w @ c + self.o.bias  # (B, T, C)

    def _attend_univariate(
        self, x: torch.Tensor, a: torch.Tensor, u: torch.Tensor, m: torch.Tensor,
        c: torch.Tensor, const: torch.Tensor,
    ) -> torch.Tensor:
        """The folded form for C = 1, where every C×C matrix is a number per head."""
        B, T, _ = x.shape  # (B, T, 1)
        H = self.num_heads
        ti = x.view(B, 1, T, 1)  # query positions i
        tj = x.view(B, 1, 1, T)  # key positions j
        s = (ti * a.view(H, 1, 1) + u.view(H, 1, 1)) * tj  # sᵢⱼ = xⱼ (a xᵢ + u): (B, H, T, T)
        p = torch.softmax(s, dim=-1)  # (B, H, T, T)
        if self.training and self.dropout > 0:
            p = F.dropout(p, self.dropout, True)
            y = ((p * tj).sum(dim=-1) * m.view(1, H, 1)).sum(dim=1)  # Σ_h m_h Σ_j pᵢⱼ xⱼ: (B, T)
            rows = (p.sum(dim=-1) * c.view(1, H, 1)).sum(dim=1)  # Σ_h c_h Σ_j pᵢⱼ: (B, T)
            return (y + rows).unsqueeze(-1) + self.o.bias  # (B, T, 1)
        w = (p * m.view(1, H, 1, 1)).sum(dim=1)  # heads folded into the weights: (B, T, T)
        return torch.baddbmm(const.view(1, 1, 1), w, x)  # (B, T, T) @ (B, T, 1) -> (B, T, 1)


class EncoderBlock(nn.Module):
    """One block of the Keras example (``transformer_encoder``), in either norm placement."""

    def __init__(self, cfg: EncoderConfig) -> None:
        super().__init__()
        C = cfg.channels
        self.pre = cfg.norm is NormPlacement.PRE
        self.norm1 = nn.LayerNorm(C, eps=cfg.ln_eps)
        self.attn = MultiHeadSelfAttention(C, cfg.num_heads, cfg.key_dim, cfg.dropout)
        self.drop1 = nn.Dropout(cfg.dropout)
        self.norm2 = nn.LayerNorm(C, eps=cfg.ln_eps)
        self.ff1 = PointwiseConv1d(C, cfg.ff_dim)
        self.drop2 = nn.Dropout(cfg.dropout)
        self.ff2 = PointwiseConv1d(cfg.ff_dim, C)

    def reset_parameters(self, generator: torch.Generator | None) -> None:
        self.norm1.reset_parameters()  # γ = 1, β = 0 (Keras)
        self.norm2.reset_parameters()
        self.attn.reset_parameters(generator)
        self.ff1.reset_parameters(generator)
        self.ff2.reset_parameters(generator)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, T, C) -> (B, T, C)
        if self.pre:
            h = x + self.drop1(self.attn(self.norm1(x)))  # (B, T, C)
            f = self.ff2(self.drop2(F.relu(self.ff1(self.norm2(h)))))  # (B, T, ff) -> (B, T, C)
        else:
            h = x + self.norm1(self.drop1(self.attn(x)))  # (B, T, C)
            f = self.norm2(self.ff2(self.drop2(F.relu(self.ff1(h)))))  # (B, T, ff) -> (B, T, C)
        return h + f


class EncoderNet(PlannedModule, nn.Module):
    """The whole network: (B, T, C) scaled windows → (B, outputs) scaled ψ[n + m].

    Parameters
    ----------
    window : int
        T, the window length r (the head's input size under ``Pooling.CHANNELS``).
    config : EncoderConfig
    generator : torch.Generator, optional
        Source of the initial weights (Keras initialisers).
    outputs : int
        Width of the linear output layer: 1, the paper's (one lookahead m), or M for
        ``models.multihorizon`` (ψ[n + 1] … ψ[n + M]). Not a field of ``EncoderConfig``: the
        config is what the paper encoder's checkpoints record and compare, and it stays as it
        was; with 1 output the weights are drawn exactly as before.

    Notes
    -----
    In training (and whenever autograd is on) the modules run one by one. In eval mode
    without autograd a univariate net (C = 1, folded attention) runs a flat *inference plan*
    instead: the same operations on tensors gathered
    once (the folded attention matrices included), because at batch 1 calling ~50 modules and
    fetching their parameters costs more than the arithmetic. The plan is rebuilt whenever a
    parameter changes (its version counter or storage) and on ``train()``/``eval()``,
    ``load_state_dict`` and ``.to()``; a test checks it against the module path.

    ``numpy_plan()`` is the same forward pass for one window in numpy (``models.inference``:
    on one channel the blocks are one exact constant), what ``EncoderPredictor.step`` runs.
    """

    _plan_builder = EncoderPlan

    def __init__(
        self, window: int, config: EncoderConfig | None = None,
        generator: torch.Generator | None = None, outputs: int = 1,
    ) -> None:
        super().__init__()
        cfg = config or EncoderConfig()
        if isinstance(outputs, bool) or int(outputs) != outputs or outputs < 1:
            raise ValueError(f"EncoderNet: outputs must be an integer >= 1, got {outputs!r}")
        self.window, self.config = int(window), cfg
        self.blocks = nn.ModuleList([EncoderBlock(cfg) for _ in range(cfg.num_blocks)])
        width = self.window if cfg.pooling is Pooling.CHANNELS else cfg.channels
        hidden: list[nn.Linear] = []
        for units in cfg.mlp_units:  # Dense(units, relu) + Dropout(mlp_dropout)
            hidden.append(nn.Linear(width, units))
            width = units
        self.hidden = nn.ModuleList(hidden)
        self.head_dropout = nn.Dropout(cfg.mlp_dropout)
        self.out = nn.Linear(width, int(outputs))  # linear output: regression, one value per lookahead
        self._plan: tuple[tuple[torch.Tensor, ...], tuple[int, ...], tuple[Any, ...]] | None = None
        #: In training mode, a univariate net runs :meth:`forward_collapsed` instead of the
        #: modules (``EncoderPredictor`` sets it for step-budgeted trainings).
        self.collapsed_training = False
        self.reset_parameters(generator)

    def reset_parameters(self, generator: torch.Generator | None) -> None:
        for b in self.blocks:
            b.reset_parameters(generator)
        for layer in (*self.hidden, self.out):
            init_linear_(layer, generator)
        self._plan = None
        self._drop_numpy_plan()

    # -- module path ---------------------------------------------------------------------------
    def pool(self, x: torch.Tensor) -> torch.Tensor:
        """Global average pooling of the blocks' output (see ``Pooling``)."""
        if self.config.pooling is Pooling.CHANNELS:
            return x.mean(dim=2)  # (B, T, C) -> (B, T): over the channels
        return x.mean(dim=1)  # (B, T, C) -> (B, C): over time

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """The encoder blocks alone, (B, T, C) → (B, T, C), module by module."""
        for b in self.blocks:
            x = b(x)  # (B, T, C)
        return x

    def forward_modules(self, x: torch.Tensor) -> torch.Tensor:
        """The forward pass module by module (always used in training)."""
        x = self.pool(self.encode(x))  # (B, T) or (B, C)
        for lin in self.hidden:
            x = self.head_dropout(F.relu(lin(x)))  # (B, units)
        return self.out(x)  # (B, outputs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.training and self.collapsed_training and self.config.channels == 1:
            return self.forward_collapsed(x)
        if (
            self.training
            or torch.is_grad_enabled()  # gradients must reach the parameters: modules
            or self.config.channels != 1
            or not self._plannable()
        ):
            return self.forward_modules(x)
        return self._forward_plan(x, self._get_plan())

    def forward_collapsed(self, x: torch.Tensor) -> torch.Tensor:
        """The forward pass of a univariate net (C = 1) with each block collapsed, dropout included.

        Every layer norm over one channel outputs its bias β exactly (x − mean(x) = 0), and its
        gradient to x is exactly 0; so in ``PRE`` a block's attention sees the constant β₁ at
        every position. Its scores are then equal and its probabilities 1/T; with dropout
        (rate p, kept entries scaled by 1/(1 − p)) the attention's output at position i is
        Σₕ Rₕᵢ·(mₕβ₁ + cₕ) + b_o, where Rₕᵢ = Kₕᵢ / (T(1 − p)), Kₕᵢ the number of the T
        probabilities of row i of head h that dropout keeps, and mₕ = W_o,ₕ·W_v,ₕ,
        cₕ = W_o,ₕ·b_v,ₕ as in
        :meth:`MultiHeadSelfAttention.folded_mats`. Kₕᵢ ~ Binomial(T, 1 − p), independent
        over (b, h, i): it is drawn as such (:func:`kept_row_sums`) instead of from T·T
        Bernoulli masks per head. The feed-forward part sees β₂: its output is
        ff2(dropout(relu(β₂·w₁ + c₁))). ``POST`` puts a layer norm after each sub-layer, so its
        blocks add β₁ + β₂ whatever the dropout. The other dropout masks (after each sub-layer
        and in the head) are drawn as :meth:`forward_modules` draws them. The query and key
        projections and the layer norms' γ, whose gradient there is zero up to rounding, get
        none here.

        Shapes: x (B, T, 1) → (B, outputs).
        """
        if self.config.channels != 1:
            raise ValueError("EncoderNet.forward_collapsed needs a univariate net (channels = 1)")
        B, T, _ = x.shape  # (B, T, 1)
        h = x.reshape(B, T)  # (B, T): the one channel
        train = self.training
        for b in self.blocks:
            if b.pre:
                at = b.attn
                H, D = at.num_heads, at.key_dim
                m = (at.v.weight.view(H, D) * at.o.weight.view(H, D)).sum(dim=1)  # (H,) W_o,ₕ·W_v,ₕ
                c = (at.v.bias.view(H, D) * at.o.weight.view(H, D)).sum(dim=1)  # (H,) W_o,ₕ·b_v,ₕ
                k = m * b.norm1.bias + c  # (H,): head h's output for probabilities summing to 1
                if train and at.dropout > 0:
                    rows = kept_row_sums(B, H, T, at.dropout, x.device)  # (B, H, T): Rₕᵢ
                    att = (rows * k.view(1, H, 1)).sum(dim=1) + at.o.bias  # (B, T)
                else:
                    att = (k.sum() + at.o.bias).expand(B, T)  # (B, T)
                h = h + b.drop1(att)  # (B, T)
                f = F.relu(b.norm2.bias * b.ff1.weight[:, 0] + b.ff1.bias)  # (ff,): relu(β₂w₁ + c₁)
                f = b.drop2(f.expand(B, T, f.shape[0]))  # (B, T, ff)
                h = h + F.linear(f, b.ff2.weight, b.ff2.bias)[..., 0]  # (B, T, ff) -> (B, T)
            else:
                if train:  # masks that change nothing (a layer norm follows each), drawn as the
                    #   modules draw them so that the head's masks are the same ones
                    b.drop1(h.new_zeros(B, T))
                    b.drop2(h.new_zeros(B, T, b.ff1.weight.shape[0]))
                h = h + (b.norm1.bias + b.norm2.bias)  # (B, T): both sub-layers end in a layer norm
        if self.config.pooling is Pooling.CHANNELS:
            z = h  # the mean over one channel: (B, T)
        else:
            z = h.mean(dim=1, keepdim=True)  # mean over time: (B, 1)
        for lin in self.hidden:
            z = self.head_dropout(F.relu(lin(z)))  # (B, units)
        return self.out(z)  # (B, outputs)

    # -- inference plan (eval, C = 1) ----------------------------------------------------------
    def _plannable(self) -> bool:
        return all(b.attn.folded for b in self.blocks)

    def train(self, mode: bool = True) -> EncoderNet:
        self._plan = None
        return super().train(mode)

    def _apply(self, fn: Any, *args: Any, **kwargs: Any) -> EncoderNet:
        self._plan = None
        return super()._apply(fn, *args, **kwargs)

    def _load_from_state_dict(self, *args: Any, **kwargs: Any) -> None:
        self._plan = None
        super()._load_from_state_dict(*args, **kwargs)

    def _get_plan(self) -> tuple[Any, ...]:
        plan = self._plan
        if plan is not None:
            params, versions, steps = plan
            if all(p._version == v for p, v in zip(params, versions)):
                return steps
        params = tuple(self.parameters())
        with torch.no_grad():
            blocks = []
            for b in self.blocks:
                H = b.attn.num_heads
                a, u, m, _, const = b.attn.folded_mats()  # (H,1,1), (H,1), (H,1,1), (1,)
                blocks.append((
                    b.norm1.weight.detach(), b.norm1.bias.detach(), b.norm1.eps,
                    # (H, 1, 1), (H, 1, 1), (1, H, 1, 1): broadcast over (B, H, T, T)
                    a.reshape(H, 1, 1), u.reshape(H, 1, 1), m.reshape(1, H, 1, 1), const,
                    b.norm2.weight.detach(), b.norm2.bias.detach(), b.norm2.eps,
                    b.ff1.weight.detach().T.contiguous(), b.ff1.bias.detach(),  # (1, ff), (ff,)
                    b.ff2.weight.detach().T.contiguous(), b.ff2.bias.detach(),  # (ff, 1), (1,)
                ))
            head = tuple((h.weight.detach().T.contiguous(), h.bias.detach()) for h in self.hidden)
            out = (self.out.weight.detach().T.contiguous(), self.out.bias.detach())
            steps = (tuple(blocks), head, out)
        self._plan = (params, tuple(p._version for p in params), steps)
        return steps

    def _forward_plan(self, x: torch.Tensor, steps: tuple[Any, ...]) -> torch.Tensor:
        """Eval forward for C = 1: the module path's operations, on gathered tensors.

        The residual stream is kept as a (B·T, 1) matrix so that each kernel-size-1
        convolution is a single ``addmm``; ``torch.layer_norm`` is called without the Python
        wrapper of ``F.layer_norm``; pooling over one channel is a reshape (the mean of one
        value is that value).
        """
        blocks, head, (wo, bo) = steps
        B, T, _ = x.shape  # (B, T, 1)
        pre = self.config.norm is NormPlacement.PRE
        one = (1,)
        ln = torch.layer_norm
        x = x.reshape(B * T, 1)  # (B, T, 1) -> (B·T, 1)
        for g1, b1, e1, a, u, m, const, g2, b2, e2, w1, c1, w2, c2 in blocks:
            y = ln(x, one, g1, b1, e1, False) if pre else x  # attention input (B·T, 1)
            # folded attention, C = 1, no dropout: sᵢⱼ = (a xᵢ + u) xⱼ per head
            s = torch.addcmul(u, y.view(B, 1, T, 1), a) * y.view(B, 1, 1, T)  # (B, H, T, T)
            p = torch.softmax(s, dim=-1)  # (B, H, T, T)
            w = (p * m).sum(dim=1)  # Σ_h m_h pᵢⱼ: heads folded into the weights, (B, T, T)
            att = torch.baddbmm(const.view(1, 1, 1), w, y.view(B, T, 1)).view(B * T, 1)  # (B·T, 1)
            if pre:
                h = x + att  # (B·T, 1)
                f = torch.relu(torch.addmm(c1, ln(h, one, g2, b2, e2, False), w1))  # (B·T, ff)
                x = torch.addmm(h, f, w2) + c2  # h + conv2(f): (B·T, 1)
            else:
                h = x + ln(att, one, g1, b1, e1, False)  # (B·T, 1)
                f = torch.relu(torch.addmm(c1, h, w1))  # (B·T, ff)
                x = h + ln(torch.addmm(c2, f, w2), one, g2, b2, e2, False)  # (B·T, 1)
        if self.config.pooling is Pooling.CHANNELS:
            x = x.view(B, T)  # mean over the one channel: (B·T, 1) -> (B, T)
        else:
            x = x.view(B, T).mean(dim=1, keepdim=True)  # mean over time: (B, 1)
        for w, c in head:
            x = torch.relu(torch.addmm(c, x, w))  # (B, units)
        return torch.addmm(bo, x, wo)  # (B, outputs)


@functools.lru_cache(maxsize=64)
def _binomial_cdf(n: int, q: float) -> torch.Tensor:
    """P(K ≤ k) for k = 0..n, K ~ Binomial(n, q), float64, the last entry exactly 1."""
    pmf = [math.comb(n, k) * q**k * (1.0 - q) ** (n - k) for k in range(n + 1)]
    cdf = torch.tensor(pmf, dtype=torch.float64).cumsum(0)  # (n + 1,)
    cdf[-1] = 1.0
    return cdf


def kept_row_sums(batch: int, heads: int, t: int, p: float, device: torch.device | str = "cpu") -> torch.Tensor:
    """Row sums of dropped-out uniform attention probabilities, shape (batch, heads, t).

    Each entry is K / (t(1 − p)) with K ~ Binomial(t, 1 − p): Σⱼ mᵢⱼ·(1/t)/(1 − p) for t
    independent Bernoulli(1 − p) masks mᵢⱼ, the way ``F.dropout`` treats a row of t
    probabilities 1/t — drawn by inverting the binomial's distribution function with one uniform
    number per row instead of t masks. Draws from torch's global generator.
    """
    cdf = _binomial_cdf(int(t), 1.0 - float(p)).to(device)  # (t + 1,)
    u = torch.rand(batch, heads, t, dtype=torch.float64, device=device)  # (batch, heads, t)
    k = torch.searchsorted(cdf, u, right=True)  # K: cdf[K − 1] ≤ u < cdf[K]
    return k.to(torch.float32) / (t * (1.0 - p))


# -- missing data ------------------------------------------------------------------------------
def fill_missing(z: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Forward-fill NaN; frames before the first finite value take that value.

    Parameters
    ----------
    z : array_like, shape (N,)
        Observations (NaN = missing).

    Returns
    -------
    filled : ndarray, shape (N,)
        ``z`` with each NaN replaced by the last finite value before it, and each frame before
        the first finite value by that first value (all NaN if ``z`` has no finite value).
    seen : ndarray of bool, shape (N,)
        Whether a finite value was observed at or before each frame: where it is False the
        filled value comes from the future and no prediction is made.
    """
    z = np.asarray(z, dtype=np.float64).reshape(-1)
    ok = np.isfinite(z)
    seen = np.cumsum(ok) > 0  # (N,)
    if not ok.any():
        return np.full_like(z, np.nan), seen
    last = np.maximum.accumulate(np.where(ok, np.arange(z.size), -1))  # (N,) index of last finite
    first = int(np.argmax(ok))
    filled = z[np.where(last >= 0, last, first)]
    return filled, seen


# -- the predictor -----------------------------------------------------------------------------
class EncoderPredictor(NetworkModel, BasePredictor):
    """ψ̂[n + m] from the last r observations of one ψ stream, by the paper's encoder.

    Parameters
    ----------
    window : int
        r, frames per input window (paper: 10 for ψ_vis, 20 for ψ_kin).
    lookahead : int
        m, frames ahead (paper: 1).
    config : EncoderConfig, optional
        Architecture (default: the Keras example's; ``PRE`` + ``CHANNELS``).
    train_config : TrainConfig, optional
        Schedule (default: the ``standard`` preset's for encoders).
    name : str
        Name in reports.

    Attributes
    ----------
    net_ : EncoderNet
    x_scaler_ : MinMaxScaler
        Scalar min-max scaler of ψ, fitted on the training inputs and targets (``y_scaler_`` is
        the same object).
    train_result_ : TrainResult
    val_mse_, val_mse_persistence_ : float or None
        On the validation windows of ``fit`` (rad²): the mean squared error of the final
        weights' forecasts, and that of persistence — the last finite observation at or before
        each window's end, the window's last filled value — as the forecast of the same targets.
        None without validation windows. Both are in :meth:`training_summary`.

    Notes
    -----
    ``fit`` trains on every window of r frames whose target ψ[n + m] (the series' reference
    ``psi``, or the stream itself where a series has none) is finite and whose last frame has
    seen a finite observation; missing inputs are filled as the module docstring says.
    ``step`` keeps the last r (filled, scaled) observations in a ring buffer and runs the net's
    numpy plan on them (``EncoderNet.numpy_plan``, equal to the torch forward to float32
    rounding; weights changed in place take effect at the next ``reset``); ``predict_series``
    runs the same windows through torch, in batches.
    """

    arch: ClassVar[str] = "EncoderPredictor"
    kind: ClassVar[ModelKind] = ModelKind.ENCODER
    n_streams: ClassVar[int] = 1
    requires_fit: ClassVar[bool] = True
    handles_missing: ClassVar[bool] = True
    gives_variance: ClassVar[bool] = False
    # ±inf, |z| > MAX_ABS_OBSERVATION and non-numbers are refused before the window sees them
    # (NaN = missing), as for the filters (estimators.interface)
    checks_observations: ClassVar[bool] = True

    #: Windows per forward pass in ``predict_series``.
    batch_size: ClassVar[int] = 4096

    val_mse_: float | None = None
    val_mse_persistence_: float | None = None

    def __init__(
        self,
        window: int = 10,
        lookahead: int = 1,
        config: EncoderConfig | None = None,
        train_config: Any = None,
        name: str = "Encoder",
    ) -> None:
        if int(window) != window or window < 1:
            raise ValueError(f"window r must be an integer >= 1, got {window!r}")
        if int(lookahead) != lookahead or lookahead < 0:
            raise ValueError(f"lookahead m must be an integer >= 0, got {lookahead!r}")
        self.window = int(window)
        self.lookahead = int(lookahead)
        self.config = config or EncoderConfig()
        self.train_config = train_config
        self.name = name
        self._buf = np.zeros(2 * self.window, dtype=np.float64)  # the numpy plan's input
        self._pos = 0
        self._seen = False
        self._last = math.nan
        self._mn, self._scale = 0.0, 1.0  # x_scaler_'s, as floats, from the first reset after a fit

    # -- parameters / checkpoints --------------------------------------------------------------
    def get_params(self) -> dict[str, Any]:
        return {
            "window": self.window,
            "lookahead": self.lookahead,
            "config": config_to_dict(self.config),
        }

    @classmethod
    def _from_params(cls, params: Mapping[str, Any]) -> EncoderPredictor:
        return cls(
            window=params["window"],
            lookahead=params["lookahead"],
            config=config_from_dict(EncoderConfig, params["config"]),
        )

    def _build_net(self, generator: torch.Generator | None) -> EncoderNet:
        return EncoderNet(self.window, self.config, generator)

    def _prepare_training(self, net: nn.Module, cfg: TrainConfig) -> None:
        # a step budget trains through the collapsed blocks (module docstring); epoch mode,
        # Table 1's, through the modules as it always has
        assert isinstance(net, EncoderNet)
        net.collapsed_training = cfg.step_mode

    def _after_load(self) -> None:
        self._fitted = True
        self._reset()

    # -- training ------------------------------------------------------------------------------
    def _windows(self, series: Sequence[Series]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Input windows (W, r) and targets (W,) of a list of series (unscaled, rad)."""
        r, m = self.window, self.lookahead
        xs, ys = [], []
        for s in series:
            z = s.z[:, 0]
            target = s.psi if s.psi is not None else z
            filled, seen = fill_missing(z)
            w, _ = sliding_windows(filled, r, m)  # (W, r), window ending at n = s + r - 1
            _, t = sliding_windows(target, r, m)  # (W,): target[n + m]
            seen_end = seen[r - 1 : r - 1 + w.shape[0]]  # (W,): a finite observation by n
            ok = seen_end & np.isfinite(t)
            xs.append(w[ok])
            ys.append(t[ok])
        if not xs:
            return np.empty((0, r)), np.empty(0)
        return np.concatenate(xs), np.concatenate(ys)

    def _fit(self, train: list[Series], val: list[Series] | None) -> None:
        xv, yv = self._fit_windows(train, val, f"{self.window} + {self.lookahead} frames, a finite target")
        self.val_mse_ = self.val_mse_persistence_ = None
        if xv is not None and yv is not None:
            err = self._predict_windows(xv) - yv  # (Wv,) rad
            self.val_mse_ = float(np.mean(err**2))
            # persistence: a window is forward-filled, so its last value is the last finite
            # observation at or before its end
            self.val_mse_persistence_ = float(np.mean((xv[:, -1] - yv) ** 2))

    def _fit_windows(
        self, train: list[Series], val: list[Series] | None, needs: str
    ) -> tuple[NDArray[np.float64] | None, NDArray[np.float64] | None]:
        """Train on the windows of ``train`` (early stopping on ``val``'s); return the validation
        windows and targets (None where there are none). ``needs`` says what a window needs, for
        the error when there is none. Targets are (W,) for one output, (W, M) for M."""
        x, y = self._windows(train)
        if x.shape[0] == 0:
            raise ValueError(f"{self.name}: no training window (each needs {needs} and an observation before its end)")
        xv = yv = None
        if val:
            xv, yv = self._windows(val)
            if xv.shape[0] == 0:
                xv = yv = None

        def columns(a: NDArray[np.float64]) -> NDArray[np.float64]:
            return a if a.ndim == 2 else a[:, None]  # (W,) -> (W, 1)

        data = TrainData(
            x[..., None],  # (W, r) -> (W, r, 1)
            columns(y),
            None if xv is None else xv[..., None],  # (Wv, r) -> (Wv, r, 1)
            None if yv is None else columns(yv),
            scaling=ScalingMode.SHARED,
        )
        self._fit_net(data)
        return xv, yv

    def _predict_windows(self, w: NDArray[np.float64]) -> NDArray[np.float64]:
        """ψ̂ of filled, unscaled windows, shape (W, r) -> (W,) rad, with the current weights."""
        xs = self.x_scaler_.transform(w).astype(np.float32)  # type: ignore[union-attr]  # (W, r)
        return self.y_scaler_.inverse_transform(self._forward_scaled(xs)[:, 0])  # type: ignore[union-attr]

    def _forward_scaled(self, xs: NDArray[np.float32]) -> NDArray[np.float64]:
        """The net's scaled outputs for scaled windows, (W, r) -> (W, outputs), through torch in
        batches of ``batch_size`` (eval mode)."""
        net = self._check_net()
        if net.training:
            net.eval()
        out = np.empty((xs.shape[0], net.out.out_features), dtype=np.float64)  # type: ignore[union-attr]
        with torch.inference_mode():
            for a in range(0, xs.shape[0], self.batch_size):
                xb = torch.from_numpy(xs[a : a + self.batch_size]).unsqueeze(-1)  # (B, r) -> (B, r, 1)
                out[a : a + xb.shape[0]] = net(xb).double().numpy()  # (B, outputs)
        return out

    def _summary_extra(self) -> dict[str, Any]:
        return {"val_mse": self.val_mse_, "val_mse_persistence": self.val_mse_persistence_}

    # -- inference -----------------------------------------------------------------------------
    def _reset(self) -> None:
        self._buf[:] = 0.0
        self._pos = 0
        self._seen = False
        self._last = math.nan
        if self.net_ is not None:  # weights edited in place since the plan was built: rebuild it
            self.net_.refresh_numpy_plan()
        sc = self.x_scaler_
        if sc is not None:  # the step's scaling as Python floats (the scaler changes at fit/load)
            self._mn, self._scale = float(sc.min_), float(sc.scale_)  # type: ignore[arg-type]

    def _step(self, z: float | ArrayLike) -> float:
        window = self._push(z)
        if window is None:  # nothing observed yet
            return math.nan
        y = self.net_.numpy_plan()(window)  # type: ignore[union-attr]
        return y * self._scale + self._mn

    def _push(self, z: float | ArrayLike) -> NDArray[np.float64] | None:
        """Take one observation into the ring buffer (forward fill, first-observation padding);
        return the window of the last r filled, scaled values, oldest first (a view into the
        buffer), or None while no finite observation has been seen."""
        try:
            z = float(z)  # type: ignore[arg-type]
        except TypeError:  # a one-element array
            a = np.asarray(z, dtype=np.float64).reshape(-1)
            if a.size != 1:
                raise ValueError(f"{self.name}.step takes one value per frame, got shape {np.shape(z)}") from None
            z = float(a[0])
        if math.isfinite(z):
            v = (z - self._mn) / self._scale
            if not self._seen:  # earlier frames of the window take the first observation
                self._buf[:] = v
                self._seen = True
            self._last = v
        elif not self._seen:
            return None
        else:
            v = self._last  # forward fill
        r, i = self.window, self._pos
        self._buf[i] = v
        self._buf[i + r] = v
        self._pos = i = (i + 1) % r
        return self._buf[i : i + r]  # oldest first

    def _predict_series(self, series: Series) -> NDArray[np.float64]:
        self._reset()
        z = series.z[:, 0]
        out = np.full(len(series), np.nan)
        forward = self._series_forward(z)
        if forward is None:
            return out
        scaled, _, seen = forward
        pred = self.y_scaler_.inverse_transform(scaled[:, 0])  # type: ignore[union-attr]
        out[seen] = pred[seen]
        # leave the per-session state as after the last frame (interface contract)
        self._replay_state(z)
        return out

    def _series_forward(
        self, z: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]] | None:
        """The windows ``step`` would see at each frame of ``z`` (N,), through torch in batches.

        Returns (scaled outputs (N, outputs), filled observations (N,) rad, seen (N,)), or None
        when ``z`` holds no finite observation.
        """
        self._check_net()
        filled, seen = fill_missing(z)
        if not seen.any():
            return None
        r = self.window
        padded = np.concatenate([np.full(r - 1, filled[0]), filled])  # before the start: first
        w, _ = sliding_windows(padded, r, 0)  # (N, r), window ending at each frame
        xs = self.x_scaler_.transform(w).astype(np.float32)  # type: ignore[union-attr]
        return self._forward_scaled(xs), filled, seen

    def _replay_state(self, z: NDArray[np.float64]) -> None:
        """Set the ring buffer as a step loop over ``z`` would leave it (no forward passes)."""
        sc = self.x_scaler_
        filled, seen = fill_missing(z)
        if not seen[-1]:
            return
        r = self.window
        tail = np.concatenate([np.full(r, filled[0]), filled])[-r:]  # last r filled values
        v = sc.transform(tail)  # type: ignore[union-attr]  # as step scales each value
        self._buf[:r] = v
        self._buf[r:] = v
        self._pos = 0
        self._seen = True
        self._last = float(sc.transform(filled[-1]))  # type: ignore[union-attr]

    def __repr__(self) -> str:
        c = self.config
        return (
            f"EncoderPredictor(window={self.window}, lookahead={self.lookahead},"
            f" norm={c.norm.value}, pooling={c.pooling.value}, name={self.name!r})"
        )
