"""Inference plans: the networks' batch-1 forward pass in numpy, for the control loop.

At batch 1 the paper's networks are tiny — an MLP of a few thousand weights, an encoder whose
blocks, on one channel, add a constant — and torch's per-call overhead (dispatch, module
calls, tensor wrappers) is almost all of a step's cost. A *plan* is the same function
compiled once from the torch weights into a few numpy arrays, evaluated in float64:

- ``DensePlan``: Linear → activation → … → Linear (``KinMLP``, ``MappingMLP``, an encoder's head);
- ``EncoderPlan``: an ``EncoderNet``. With one input channel (C = 1, every ψ encoder of the
  toolkit) the algebra is exact: a layer norm over one channel outputs its bias β whatever its
  input (x − mean(x) = 0), so under ``PRE`` each block's attention sees a constant, its
  probabilities are 1/T and it adds Σₕ mₕβ₁ + Σₕ cₕ + b_o; the feed-forward part adds
  W₂ relu(β₂W₁ + c₁) + c₂; under ``POST`` each block adds β₁ + β₂. The four blocks are one
  constant K added to the window, which folds into the head's first bias. With C > 1 the
  blocks are computed in full (layer norms over C, the folded attention of
  ``MultiHeadSelfAttention``, the feed-forward part), nothing dropped.

torch stays the training engine and the reference: a plan equals the torch forward (eval mode)
to float32 rounding (``tests/test_inference_plans.py`` draws windows with hypothesis).

A network caches its plan (``numpy_plan()``) and drops it whenever its weights can have
changed through torch — ``train()`` / ``eval()``, ``load_state_dict``, ``.to()``, a new
initialisation — and ``plan_is_current()`` compares the parameters' version counters, which
an in-place edit bumps. The predictors check that at ``reset()``, not at every step: a check
of 68 counters costs more than the encoder's whole plan.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["DensePlan", "EncoderPlan", "PlanCache", "PlannedModule", "dense_plan", "scaled_plan"]


def _np(t: Any) -> NDArray[np.float64]:
    """A torch tensor as a float64 numpy array (a copy, detached)."""
    return t.detach().cpu().double().numpy().copy()


class DensePlan:
    """x ↦ W_L φ(… φ(W₁x + b₁) …) + b_L for one input vector.

    Parameters
    ----------
    layers : sequence of (W, b)
        Weight (out, in) and bias (out,) of each ``nn.Linear``, in order; φ between them.
    activation : {"relu", "tanh"}

    Notes
    -----
    Each layer is one ``np.dot`` into a buffer of the plan's own (the bias a last column of the
    weights, the input carrying a trailing 1), so a plan is for one caller at a time: two
    threads calling the same plan at once would share its buffers. A copy gets its own.

    Examples
    --------
    >>> import numpy as np
    >>> plan = DensePlan([(np.eye(2), np.zeros(2)), (np.ones((1, 2)), np.zeros(1))])
    >>> plan(np.array([1.0, -2.0]))
    array([1.])
    """

    __slots__ = ("_act", "_first", "_hidden", "_last", "_layers", "_name")

    def __init__(self, layers: Sequence[tuple[NDArray[np.float64], NDArray[np.float64]]], activation: str = "relu"):
        if not layers:
            raise ValueError("DensePlan needs at least one layer")
        if activation not in ("relu", "tanh"):
            raise ValueError(f"activation must be 'relu' or 'tanh', got {activation!r}")
        self._name = activation
        self._act = np.maximum if activation == "relu" else None
        self._layers = [
            (np.ascontiguousarray(w, dtype=np.float64), np.asarray(b, dtype=np.float64).reshape(-1).copy())
            for w, b in layers
        ]
        self._compile()

    def _compile(self) -> None:
        """Buffers and augmented matrices for the call: every layer after the first reads its
        input with a trailing 1 and holds its bias as a last column, so that each layer is one
        ``np.dot`` into a preallocated buffer (and one activation, in place)."""
        layers = self._layers
        w1, b1 = layers[0]
        hidden = []
        for w, b in layers[1:-1]:
            buf = np.empty(w.shape[0] + 1)
            buf[-1] = 1.0
            hidden.append((np.hstack([w, b[:, None]]), buf, buf[:-1]))
        self._hidden = tuple(hidden)
        if len(layers) == 1:
            self._last = None
        else:
            w, b = layers[-1]
            self._last = np.hstack([w, b[:, None]])  # (out, in + 1)
        if len(layers) > 1:  # the first layer's buffer gets the trailing 1 of the next's input
            buf = np.empty(w1.shape[0] + 1)
            buf[-1] = 1.0
            self._first = (w1, b1, buf, buf[:-1])
        else:
            self._first = (w1, b1, None, None)

    def __reduce__(self) -> tuple[Any, ...]:
        # the buffers are views of each other: a copy (pickle, deepcopy) is compiled afresh
        return (DensePlan, (self._layers, self._name))

    @classmethod
    def from_linears(cls, linears: Sequence[Any], activation: str = "relu") -> DensePlan:
        """From ``nn.Linear`` modules (the hidden ones, then the output)."""
        return cls([(_np(lin.weight), _np(lin.bias)) for lin in linears], activation)

    def _with_layers(self, layers: list[tuple[NDArray[np.float64], NDArray[np.float64]]]) -> DensePlan:
        return DensePlan(layers, self._name)

    def first_bias_shifted(self, k: float) -> DensePlan:
        """The plan of x ↦ self(x + k) for a scalar k: k·Σ_columns W₁ folded into b₁."""
        layers = list(self._layers)
        w, b = layers[0]
        layers[0] = (w, b + k * w.sum(axis=1))
        return self._with_layers(layers)

    def scaled(
        self,
        in_min: NDArray[np.float64],
        in_scale: NDArray[np.float64],
        out_min: NDArray[np.float64],
        out_scale: NDArray[np.float64],
    ) -> DensePlan:
        """The plan of v ↦ out_scale · self((v − in_min) / in_scale) + out_min: a min-max
        scaler before and its inverse after, folded into the first and the last layer."""
        layers = list(self._layers)
        w, b = layers[0]
        w1 = w / np.asarray(in_scale, dtype=np.float64)  # (out, in): columns divided
        layers[0] = (w1, b - w1 @ np.asarray(in_min, dtype=np.float64))
        w, b = layers[-1]
        k = np.asarray(out_scale, dtype=np.float64).reshape(-1)
        layers[-1] = (w * k[:, None], b * k + np.asarray(out_min, dtype=np.float64).reshape(-1))
        return self._with_layers(layers)

    def __call__(self, x: NDArray[Any]) -> NDArray[np.float64]:
        """The output vector for one input vector (a new array)."""
        w1, b1, buf, view = self._first
        if view is None:  # a single linear layer
            return w1 @ x + b1
        np.dot(w1, x, out=view)
        view += b1
        relu = self._act
        if relu is not None:
            relu(view, 0.0, out=view)
        else:
            np.tanh(view, out=view)
        x = buf
        for w, buf, view in self._hidden:
            np.dot(w, x, out=view)
            if relu is not None:
                relu(view, 0.0, out=view)
            else:
                np.tanh(view, out=view)
            x = buf
        return self._last @ x


def dense_plan(net: Any) -> DensePlan:
    """The plan of an MLP module with ``hidden`` (``nn.Linear`` list), ``out`` and, optionally,
    ``act`` (``torch.tanh``; anything else is ReLU)."""
    import torch

    act = "tanh" if getattr(net, "act", None) is torch.tanh else "relu"
    return DensePlan.from_linears([*net.hidden, net.out], act)


def scaled_plan(model: Any) -> DensePlan:
    """A fitted ``NetworkModel``'s MLP plan with its scalers folded in (raw input → raw output),
    cached on the model while the network's plan is the same object."""
    base = model.net_.numpy_plan()
    cached = model.__dict__.get("_scaled_plan")
    if cached is None or cached[0] is not base:
        sx, sy = model.x_scaler_, model.y_scaler_
        cached = (base, base.scaled(sx.min_, sx.scale_, sy.min_, sy.scale_))
        model.__dict__["_scaled_plan"] = cached
    return cached[1]


class EncoderPlan:
    """An ``EncoderNet`` (eval mode) as a numpy function of one window.

    Call it with the window, shape (T,) for C = 1 or (T, C), scaled as the network's input;
    it returns the network's (scaled) output as a float. A net of several outputs (the
    multi-horizon head, ``models.multihorizon``) is called through :meth:`vector`, which
    returns all of them; calling such a plan raises ``ValueError`` rather than give one.
    """

    def __init__(self, net: Any) -> None:
        cfg = net.config  # (its enums read by value: this module imports no model)
        self.outputs = int(net.out.out_features)
        self.channels = int(cfg.channels)
        self.window = int(net.window)
        self.pool_time = cfg.pooling.value == "time"
        pre = cfg.norm.value == "pre"
        head = DensePlan.from_linears([*net.hidden, net.out], "relu")
        if self.channels == 1:
            k = sum(_univariate_block_constant(b, pre) for b in net.blocks)
            self.constant = float(k)  # what the blocks add to every frame of the window
            self._head = head.first_bias_shifted(self.constant)  # head(· + K): K in its first bias
            self._call: Callable[[NDArray[Any]], float] = (
                self._univariate_time if self.pool_time else self._univariate_channels
            )
        else:
            self.constant = math.nan
            self._blocks = [_FullBlock(b, pre) for b in net.blocks]
            self._head = head
            self._call = self._full
        if self.outputs != 1:
            self._call = self._not_one

    def __call__(self, x: NDArray[Any]) -> float:
        return self._call(x)

    def vector(self, x: NDArray[Any]) -> NDArray[np.float64]:
        """Every (scaled) output of the network for one window, shape (outputs,), a new array."""
        if self.channels != 1:
            return self._head(self._pooled_full(x))
        if self.pool_time:
            return self._head(np.array([x.mean(dtype=np.float64)]))
        return self._head(x)  # head(x + K), K folded into its first bias

    def _not_one(self, x: NDArray[Any]) -> float:
        raise ValueError(f"this EncoderPlan has {self.outputs} outputs: call plan.vector(x) for them")

    def _univariate_channels(self, x: NDArray[Any]) -> float:
        return float(self._head(x)[0])  # head(x + K), K folded into its first bias

    def _univariate_time(self, x: NDArray[Any]) -> float:
        return float(self._head(np.array([x.mean(dtype=np.float64)]))[0])

    def _full(self, x: NDArray[Any]) -> float:
        return float(self._head(self._pooled_full(x))[0])

    def _pooled_full(self, x: NDArray[Any]) -> NDArray[np.float64]:
        """C > 1: the blocks in full, then the pooling: (T, C) -> (C,) or (T,)."""
        h = np.asarray(x, dtype=np.float64).reshape(self.window, self.channels)  # (T, C)
        for blk in self._blocks:
            h = blk(h)
        return h.mean(axis=0) if self.pool_time else h.mean(axis=1)  # (C,) or (T,)


def _univariate_block_constant(b: Any, pre: bool) -> float:
    """What one block adds to every frame of a one-channel input (module docstring)."""
    beta1 = float(b.norm1.bias.detach().double()[0])
    beta2 = float(b.norm2.bias.detach().double()[0])
    if not pre:
        return beta1 + beta2
    at = b.attn
    H, D = at.num_heads, at.key_dim
    wv = _np(at.v.weight).reshape(H, D)  # (H·D, 1) -> (H, D)
    bv = _np(at.v.bias).reshape(H, D)
    wo = _np(at.o.weight).reshape(H, D)  # (1, H·D) -> (H, D)
    m = (wv * wo).sum(axis=1)  # (H,): value then output projection, per head
    c = (bv * wo).sum(axis=1)  # (H,): the value bias through the output
    att = float(beta1 * m.sum() + c.sum() + float(_np(at.o.bias)[0]))  # probabilities 1/T sum to 1
    f = np.maximum(beta2 * _np(b.ff1.weight)[:, 0] + _np(b.ff1.bias), 0.0)  # (ff,)
    ff = float(_np(b.ff2.weight)[0] @ f + float(_np(b.ff2.bias)[0]))
    return att + ff


class _FullBlock:
    """One encoder block for C > 1, in numpy (folded attention, no dropout)."""

    def __init__(self, b: Any, pre: bool) -> None:
        at = copy.deepcopy(b.attn).double()  # the folded products in float64, not float32
        a, u, m, _c, const = (t.detach() for t in at.folded_mats())
        self.pre = pre
        self.a, self.u, self.m, self.const = _np(a), _np(u), _np(m), _np(const)  # (H,C,C) (H,C) (H,C,C) (C,)
        self.ln1 = (_np(b.norm1.weight), _np(b.norm1.bias), float(b.norm1.eps))
        self.ln2 = (_np(b.norm2.weight), _np(b.norm2.bias), float(b.norm2.eps))
        self.w1, self.c1 = _np(b.ff1.weight).T.copy(), _np(b.ff1.bias)  # (C, ff), (ff,)
        self.w2, self.c2 = _np(b.ff2.weight).T.copy(), _np(b.ff2.bias)  # (ff, C), (C,)

    @staticmethod
    def _ln(x: NDArray[np.float64], g: NDArray[np.float64], b: NDArray[np.float64], eps: float):
        mu = x.mean(axis=-1, keepdims=True)
        var = ((x - mu) ** 2).mean(axis=-1, keepdims=True)  # biased, as torch's layer norm
        return (x - mu) / np.sqrt(var + eps) * g + b

    def _attention(self, y: NDArray[np.float64]) -> NDArray[np.float64]:
        s = np.einsum("ic,hcd,jd->hij", y, self.a, y) + (y @ self.u.T).T[:, None, :]  # (H, T, T)
        s -= s.max(axis=-1, keepdims=True)
        p = np.exp(s)
        p /= p.sum(axis=-1, keepdims=True)  # softmax over the keys j
        return np.einsum("hij,jc,hcd->id", p, y, self.m) + self.const  # (T, C)

    def __call__(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        if self.pre:
            h = x + self._attention(self._ln(x, *self.ln1))
            f = np.maximum(self._ln(h, *self.ln2) @ self.w1 + self.c1, 0.0)
            return h + f @ self.w2 + self.c2
        h = x + self._ln(self._attention(x), *self.ln1)
        f = np.maximum(h @ self.w1 + self.c1, 0.0)
        return h + self._ln(f @ self.w2 + self.c2, *self.ln2)


class PlanCache:
    """A module's plan, built on first use and kept while its parameters are unchanged.

    ``get()`` returns the plan (building it if there is none); ``current()`` says whether the
    parameters' version counters are those the plan was built from; ``drop()`` forgets it.
    """

    __slots__ = ("_build", "_module", "_params", "_plan", "_versions")

    def __init__(self, module: Any, build: Callable[[Any], Any]) -> None:
        self._module, self._build = module, build
        self._plan: Any = None
        self._params: tuple[Any, ...] = ()
        self._versions: tuple[int, ...] = ()

    def get(self) -> Any:
        plan = self._plan
        if plan is None:
            import torch

            params = tuple(self._module.parameters())
            with torch.no_grad():
                plan = self._build(self._module)
            self._plan, self._params = plan, params
            self._versions = tuple([p._version for p in params])
        return plan

    def current(self) -> bool:
        """The plan exists and no parameter changed since it was built (in place or replaced)."""
        if self._plan is None:
            return False
        params = tuple(self._module.parameters())
        if len(params) != len(self._params) or any(p is not q for p, q in zip(params, self._params)):
            return False
        return tuple([p._version for p in params]) == self._versions

    def drop(self) -> None:
        self._plan = None

    def __getstate__(self) -> dict[str, Any]:  # a copy (pickle, deepcopy) builds its own plan
        return {"_module": self._module, "_build": self._build}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self._module, self._build = state["_module"], state["_build"]
        self._plan, self._params, self._versions = None, (), ()

    def refresh(self) -> Any:
        """The plan, rebuilt first if a parameter changed (``current`` is False)."""
        if not self.current():
            self._plan = None
        return self.get()


class PlannedModule:
    """Mixin for an ``nn.Module`` with a numpy plan (``_plan_builder(module)``): the plan is
    cached and dropped on ``train()``/``eval()``, ``load_state_dict`` and ``.to()``."""

    _plan_builder: Callable[[Any], Any]

    def _plans(self) -> PlanCache:
        cache = self.__dict__.get("_np_plans")
        if cache is None:
            cache = PlanCache(self, type(self)._plan_builder)
            self.__dict__["_np_plans"] = cache
        return cache

    def numpy_plan(self) -> Any:
        """The forward pass (eval mode, batch 1) as a numpy function of one input."""
        cache = self.__dict__.get("_np_plans")
        plan = cache._plan if cache is not None else None
        return plan if plan is not None else self._plans().get()

    def refresh_numpy_plan(self) -> Any:
        """``numpy_plan()``, rebuilt first if a parameter was changed in place or replaced."""
        return self._plans().refresh()

    def _drop_numpy_plan(self) -> None:
        cache = self.__dict__.get("_np_plans")
        if cache is not None:
            cache.drop()

    def train(self, mode: bool = True) -> Any:
        self._drop_numpy_plan()
        return super().train(mode)  # type: ignore[misc]

    def _apply(self, fn: Any, *args: Any, **kwargs: Any) -> Any:
        self._drop_numpy_plan()
        return super()._apply(fn, *args, **kwargs)  # type: ignore[misc]

    def _load_from_state_dict(self, *args: Any, **kwargs: Any) -> None:
        self._drop_numpy_plan()
        super()._load_from_state_dict(*args, **kwargs)  # type: ignore[misc]
