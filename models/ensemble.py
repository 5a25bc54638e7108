"""Stacking ensemble: Y = α·ŷ₁ + β·ŷ₂ (+ …), the paper's hybrid model (section 1.5, Alg. 1).

The paper feeds the predictions of its two pre-trained encoders, [ŷ_vis, ŷ_kin], to a single
linear layer without hidden units. Here the layer's weights are fitted in closed form by least
squares (``numpy.linalg.lstsq``): for a linear layer trained with MSE that is the exact
minimiser that gradient descent approaches, with no learning rate or epochs to choose.

Stacking is only honest if the meta-learner sees predictions the bases made on data they were
not trained on (sktime's rule). ``fit(train, val)`` therefore (1) fits each base on ``train``
(with ``val`` passed on for early stopping), (2) runs each base over the ``val`` series, and
(3) fits α, β, … on those validation predictions against the reference they forecast: the
bases' forecasts made at frame n are regressed on ψ[n + m] (``estimators.interface.aligned_targets``,
the alignment the scoring rule uses), over the frames where the target and every forecast are
finite. It refuses to fit without validation data.

The ensemble works through the common predictor interface only, so any list of predictors —
the paper's two encoders, two Kalman filters, an encoder and an IMM — is one line::

    StackingEnsemble([(enc_vis, "vis"), (enc_kin, "kin")])

Each base is given the stream(s) it reads: the ensemble takes multi-stream ``Series`` (e.g.
streams ``("vis", "kin")``) and hands each base the columns it names, through
``Series.select``. ``step(z)`` takes one value per stream of ``streams``, in that order.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from estimators.interface import BasePredictor, Series, Stream, aligned_targets

__all__ = ["StackingEnsemble"]


def _stream_key(s: str | Stream) -> str:
    return str(getattr(s, "value", s))


class StackingEnsemble(BasePredictor):
    """A linear layer over the predictions of base predictors, fitted on validation predictions.

    Parameters
    ----------
    bases : sequence of (predictor, stream) or (predictor, tuple of streams)
        Each base and the stream name(s) it reads (``Stream`` values: ``"vis"``, ``"kin"`` …);
        a base with ``n_streams == 2`` takes a pair. All bases must share one ``lookahead``.
    bias : bool
        Whether the layer has an intercept (the paper's has none).
    fit_bases : bool
        Whether ``fit`` fits the bases first (on ``train``); off for bases fitted beforehand.
    name : str

    Attributes
    ----------
    streams : tuple of str
        The streams the ensemble reads, in first-use order: the columns ``step`` takes.
    coef_ : ndarray, shape (k,)
        α, β, … one weight per base.
    intercept_ : float
        0.0 unless ``bias``.
    n_fit_ : int
        Validation frames n the weights were fitted on (finite ψ[n + m] and finite forecasts).
    """

    requires_fit: ClassVar[bool] = True
    handles_missing: ClassVar[bool] = True
    gives_variance: ClassVar[bool] = False
    checks_observations: ClassVar[bool] = True  # refused before any base sees it

    def __init__(
        self,
        bases: Sequence[tuple[BasePredictor, str | Stream | Sequence[str | Stream]]],
        bias: bool = False,
        fit_bases: bool = True,
        name: str = "StackingEnsemble",
    ) -> None:
        parsed: list[tuple[BasePredictor, tuple[str, ...]]] = []
        for item in bases:
            if not (isinstance(item, tuple) and len(item) == 2):
                raise TypeError(
                    "StackingEnsemble takes (predictor, stream) pairs, e.g."
                    f" [(enc_vis, 'vis'), (enc_kin, 'kin')]; got {item!r}"
                )
            pred, streams = item
            keys = (
                (_stream_key(streams),)
                if isinstance(streams, (str, Stream))
                else tuple(_stream_key(s) for s in streams)
            )
            want = getattr(pred, "n_streams", 1)
            if len(keys) != want:
                raise ValueError(
                    f"{getattr(pred, 'name', pred)!r} reads {want} stream(s) but was given {keys}"
                )
            parsed.append((pred, keys))
        if not parsed:
            raise ValueError("StackingEnsemble needs at least one base predictor")
        looks = {int(p.lookahead) for p, _ in parsed}
        if len(looks) != 1:
            raise ValueError(f"the bases predict different lookaheads {sorted(looks)}; use one m")
        self.bases = parsed
        self.bias = bool(bias)
        self.fit_bases = bool(fit_bases)
        self.name = name
        self.lookahead = looks.pop()
        streams: list[str] = []
        for _, keys in parsed:
            streams += [k for k in keys if k not in streams]
        self.streams = tuple(streams)
        self.n_streams = len(self.streams)  # instance capability: the columns step takes
        self._idx = [np.array([self.streams.index(k) for k in keys]) for _, keys in parsed]
        self.coef_: NDArray[np.float64] | None = None
        self.intercept_ = 0.0
        self.n_fit_ = 0

    # -- checks ----------------------------------------------------------------------------
    def _check_series(self, series: Series) -> None:
        if not isinstance(series, Series):
            raise TypeError(f"{self.name}: expected a Series, got {type(series).__name__}")
        missing = [s for s in self.streams if s not in series.streams]
        if missing:
            raise ValueError(
                f"{self.name} reads streams {self.streams}; series {series.name!r} has"
                f" {series.streams} (missing {missing})"
            )

    def _select(self, series: Series, keys: tuple[str, ...]) -> Series:
        return series.select(*keys)

    # -- fitting ---------------------------------------------------------------------------
    def base_predictions(self, series: Series) -> NDArray[np.float64]:
        """Each base's ``predict_series`` on its stream(s), shape (N, k) (rad)."""
        return np.stack(
            [p.predict_series(self._select(series, keys)) for p, keys in self.bases], axis=1
        )

    def _fit(self, train: list[Series], val: list[Series] | None) -> None:
        if not val:
            raise ValueError(
                f"{self.name} fits its weights on the bases' predictions on the validation"
                " split (never on their training data): pass val"
            )
        if self.fit_bases:
            for p, keys in self.bases:
                p.fit([self._select(s, keys) for s in train], [self._select(s, keys) for s in val])
        rows, targets = [], []
        for s in val:
            if s.psi is None:
                raise ValueError(f"{self.name}: validation series {s.name!r} has no reference psi")
            rows.append(self.base_predictions(s))  # (N, k): row n holds the forecasts of ψ[n + m]
            targets.append(aligned_targets(s.psi, self.lookahead))  # (N,): ψ[n + m] at n
        P = np.concatenate(rows)  # (N, k)
        y = np.concatenate(targets)  # (N,)
        ok = np.isfinite(y) & np.all(np.isfinite(P), axis=1)
        if ok.sum() < P.shape[1] + int(self.bias):
            raise ValueError(
                f"{self.name}: only {int(ok.sum())} validation frames n have a finite reference"
                f" ψ[n + {self.lookahead}] and finite forecasts from every base;"
                f" need at least {P.shape[1] + int(self.bias)}"
            )
        A = P[ok]
        if self.bias:
            A = np.column_stack([A, np.ones(A.shape[0])])  # (n, k + 1)
        # min ‖A w − y‖²: the least-squares solution of a linear layer with MSE
        w, *_ = np.linalg.lstsq(A, y[ok], rcond=None)
        self.coef_ = w[: P.shape[1]].copy()
        self.intercept_ = float(w[-1]) if self.bias else 0.0
        self.n_fit_ = int(ok.sum())

    # -- inference -------------------------------------------------------------------------
    def _reset(self) -> None:
        for p, _ in self.bases:
            p.reset()

    def _step(self, z: float | ArrayLike) -> float:
        zz = np.atleast_1d(np.asarray(z, dtype=np.float64))
        if zz.shape != (self.n_streams,):
            raise ValueError(f"{self.name}.step takes {self.n_streams} values {self.streams}, got {zz.shape}")
        acc = self.intercept_
        coef = self.coef_
        assert coef is not None
        for j, ((p, keys), idx) in enumerate(zip(self.bases, self._idx)):
            zb = zz[idx[0]] if len(keys) == 1 else zz[idx]
            acc += coef[j] * p.step(zb)
        return acc

    def _predict_series(self, series: Series) -> NDArray[np.float64]:
        return self.base_predictions(series) @ self.coef_ + self.intercept_  # (N, k) @ (k,) -> (N,)

    def weights(self) -> dict[str, float]:
        """α, β, … by base name (and ``"bias"``)."""
        self._check_fitted()
        assert self.coef_ is not None
        d = {f"{getattr(p, 'name', 'base')}[{','.join(k)}]": float(c) for (p, k), c in zip(self.bases, self.coef_)}
        if self.bias:
            d["bias"] = self.intercept_
        return d

    def __repr__(self) -> str:
        inner = ", ".join(f"({getattr(p, 'name', p)!r}, {k})" for p, k in self.bases)
        return f"StackingEnsemble([{inner}], bias={self.bias})"
