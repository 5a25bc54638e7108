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

``save(path)`` writes a folder (format ``teleop-intent-composite/1``): ``manifest.json`` and one
saved part per base, each in the base's own format (a filter's JSON, a network's checkpoint, a
composite's folder)::

    {
      "format": "teleop-intent-composite/1",
      "class": "StackingEnsemble",
      "name": "StackingEnsemble",
      "lookahead": 1,
      "streams": ["vis", "kin"],
      "arguments": {"bias": false, "fit_bases": false},
      "fitted": {"coef_": [0.61, 0.40], "intercept_": 0.0, "n_fit_": 171},   # null: not fitted
      "bases": [
        {"name": "Encoder", "class": "EncoderPredictor", "streams": ["vis"], "file": "base0_Encoder.json"},
        {"name": "Encoder", "class": "EncoderPredictor", "streams": ["kin"], "file": "base1_Encoder.json"}
      ],
      "versions": {"teleop-intent": "0.1.0", "numpy": "2.2.6"}
    }

``StackingEnsemble.load`` (and ``estimators.load_predictor``) checks every key as the other
formats do (``ValueError`` naming the file and the key), opens each base through
``estimators.load_predictor`` (a base's file must lie inside the folder) and refuses a base whose
class, name or lookahead differs from the manifest's.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from estimators import saving
from estimators.interface import BasePredictor, Series, Stream, aligned_targets, check_series_values
from estimators.saving import MANIFEST, array, check_keys, confined, fault, integer, number, string

try:  # Python >= 3.11
    from typing import Self
except ImportError:  # pragma: no cover - Python 3.10
    from typing_extensions import Self

__all__ = ["FORMAT", "StackingEnsemble", "load_composite"]

#: The format tag of a saved composite predictor's ``manifest.json``.
FORMAT = "teleop-intent-composite/1"
#: The most bases a saved composite may list.
MAX_BASES = 64
#: The keys of a composite's manifest, in the order they are written.
_KEYS = ("format", "class", "name", "lookahead", "streams", "arguments", "fitted", "bases", "versions")
_BASE_KEYS = ("name", "class", "streams", "file")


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
        self._cols = [tuple(self.streams.index(k) for k in keys) for _, keys in parsed]  # per base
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
        # BasePredictor's value check, on the columns the ensemble reads: a series holding ±inf
        # is refused here, before any base runs over it (a base refusing it would do so after
        # the bases before it had run and changed their state)
        if self.checks_observations:
            check_series_values(series.select(*self.streams), self.name)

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
        if type(z) is tuple and len(z) == self.n_streams:  # checked floats (BasePredictor.step)
            zz: Any = z
        else:
            zz = tuple(np.atleast_1d(np.asarray(z, dtype=np.float64)).tolist())
            if len(zz) != self.n_streams:
                raise ValueError(f"{self.name}.step takes {self.n_streams} values {self.streams}, got {len(zz)}")
        acc = self.intercept_
        coef = self.coef_
        assert coef is not None
        for j, ((p, _keys), cols) in enumerate(zip(self.bases, self._cols)):
            # one stream: a float (the base's fast path); several: an array of them
            zb = zz[cols[0]] if len(cols) == 1 else np.array([zz[c] for c in cols])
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

    # -- saving ----------------------------------------------------------------------------
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the ensemble as a folder: ``manifest.json`` and one saved part per base.

        The folder is built under a temporary name beside ``path`` and renamed into place; an
        existing ``path`` is replaced only if it is empty or a saved composite.

        Returns
        -------
        Path
            The folder (what ``load`` and ``estimators.load_predictor`` open).

        Raises
        ------
        TypeError
            If a base cannot be saved (it has no ``save``).
        FileExistsError
            If ``path`` is a file, or a non-empty folder that is not a saved composite.
        """
        folder = Path(path)
        _check_replaceable(folder)
        for p, _ in self.bases:
            if not callable(getattr(p, "save", None)):
                raise TypeError(f"{self.name}: base {getattr(p, 'name', p)!r} ({type(p).__name__}) cannot be saved")
        with saving.atomic_folder(folder) as tmp:
            entries = []
            for j, (p, keys) in enumerate(self.bases):
                written = Path(p.save(tmp / f"base{j}_{_safe(str(p.name))}"))
                entries.append(
                    {"name": str(p.name), "class": type(p).__name__, "streams": list(keys),
                     "file": written.relative_to(tmp).as_posix()}
                )  # fmt: skip
            fitted = None
            if self._fitted and self.coef_ is not None:
                fitted = {
                    "coef_": [float(c) for c in self.coef_],
                    "intercept_": float(self.intercept_),
                    "n_fit_": int(self.n_fit_),
                }
            doc = {
                "format": FORMAT,
                "class": type(self).__name__,
                "name": str(self.name),
                "lookahead": int(self.lookahead),
                "streams": list(self.streams),
                "arguments": {"bias": self.bias, "fit_bases": self.fit_bases},
                "fitted": fitted,
                "bases": entries,
                "versions": saving.versions(),
            }
            saving.write_document(tmp / MANIFEST, doc)
        return folder

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Self:
        """Read a folder written by ``save`` (module docstring); see :func:`load_composite`."""
        return load_composite(path, expect=cls)  # type: ignore[return-value]

    def __repr__(self) -> str:
        inner = ", ".join(f"({getattr(p, 'name', p)!r}, {k})" for p, k in self.bases)
        return f"StackingEnsemble([{inner}], bias={self.bias})"


#: Class name in a manifest → class. The only classes a composite's manifest can produce.
_CLASSES: dict[str, type[StackingEnsemble]] = {"StackingEnsemble": StackingEnsemble}


def _safe(name: str) -> str:
    keep = "".join(c if c.isalnum() or c in "-_" else "_" for c in name)
    return keep[:60] or "base"


def _check_replaceable(folder: Path) -> None:
    if folder.is_file() or folder.is_symlink():
        raise FileExistsError(f"{folder} exists and is not a folder")
    if folder.is_dir() and any(folder.iterdir()):
        try:
            saving.read_document(folder / MANIFEST, FORMAT)
        except (ValueError, FileNotFoundError):
            raise FileExistsError(f"{folder} exists, is not empty and is not a saved composite predictor") from None


def _streams(value: Any, file: Path, key: str) -> tuple[str, ...]:
    if not isinstance(value, list) or not value or not all(isinstance(v, str) and v for v in value):
        raise fault(file, key, "a non-empty list of stream names", value)
    return tuple(value)


def load_composite(path: str | os.PathLike[str], expect: type[StackingEnsemble] | None = None) -> StackingEnsemble:
    """Read a composite predictor's folder written by ``StackingEnsemble.save``.

    Parameters
    ----------
    path : path-like
        The folder (or its ``manifest.json``).
    expect : class, optional
        The manifest must hold this class (or a subclass).

    Raises
    ------
    FileNotFoundError
        If the folder, its manifest or a base's file is missing.
    ValueError
        For any fault in the manifest or a base (the message names the file and the key).
    """
    folder = Path(path)
    if folder.name == MANIFEST and folder.is_file():
        folder = folder.parent
    file = folder / MANIFEST
    doc = saving.read_document(file, FORMAT)
    check_keys(doc, dict.fromkeys(_KEYS), file)
    kind = string(doc["class"], file, "class")
    if kind not in _CLASSES:
        raise ValueError(f"{file}: class: unknown composite class {kind!r}; known: {', '.join(sorted(_CLASSES))}")
    cls = _CLASSES[kind]
    if expect is not None and not issubclass(cls, expect):
        raise ValueError(f"{file}: class: the folder holds a {kind}, not a {expect.__name__}")
    name = string(doc["name"], file, "name")
    m = integer(doc["lookahead"], file, "lookahead", lo=0)
    streams = _streams(doc["streams"], file, "streams")
    args = doc["arguments"]
    if not isinstance(args, dict):
        raise fault(file, "arguments", "an object with keys ['bias', 'fit_bases']", args)
    check_keys(args, dict.fromkeys(("bias", "fit_bases")), file, "arguments")
    for key in ("bias", "fit_bases"):
        if not isinstance(args[key], bool):
            raise fault(file, f"arguments.{key}", "true or false", args[key])
    saving.check_versions(doc["versions"], file)
    entries = doc["bases"]
    if not isinstance(entries, list) or not 1 <= len(entries) <= MAX_BASES:
        raise fault(file, "bases", f"a list of 1 to {MAX_BASES} bases", entries)
    bases = []
    for j, entry in enumerate(entries):
        where = f"bases[{j}]"
        if not isinstance(entry, dict):
            raise fault(file, where, f"an object with keys {list(_BASE_KEYS)}", entry)
        check_keys(entry, dict.fromkeys(_BASE_KEYS), file, where)
        base_name = string(entry["name"], file, f"{where}.name")
        base_class = string(entry["class"], file, f"{where}.class")
        keys = _streams(entry["streams"], file, f"{where}.streams")
        part = confined(folder, entry["file"], file, f"{where}.file")
        pred = saving.load_predictor(part)
        if type(pred).__name__ != base_class or pred.name != base_name:
            raise ValueError(
                f"{file}: {where}: the manifest lists a {base_class} {base_name!r}, {part} holds a"
                f" {type(pred).__name__} {pred.name!r}"
            )
        if int(pred.lookahead) != m:
            raise ValueError(f"{file}: {where}: {part} predicts m = {pred.lookahead} frames ahead, manifest m = {m}")
        bases.append((pred, keys))
    try:
        ens = cls(bases, bias=args["bias"], fit_bases=args["fit_bases"], name=name)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{file}: bases: do not make a {kind} ({exc})") from None
    if ens.streams != streams:
        raise ValueError(f"{file}: streams: {list(streams)}, but the bases read {list(ens.streams)} (first-use order)")
    fitted = doc["fitted"]
    if fitted is not None:
        if not isinstance(fitted, dict):
            raise fault(file, "fitted", "null or an object with keys ['coef_', 'intercept_', 'n_fit_']", fitted)
        check_keys(fitted, dict.fromkeys(("coef_", "intercept_", "n_fit_")), file, "fitted")
        coef = array(fitted["coef_"], file, "fitted.coef_", (len(bases),))
        intercept = number(fitted["intercept_"], file, "fitted.intercept_")
        if not ens.bias and intercept != 0.0:
            raise ValueError(f"{file}: fitted.intercept_: {intercept!r}, but an ensemble without bias has none (0)")
        ens.coef_ = coef
        ens.intercept_ = intercept
        ens.n_fit_ = integer(fitted["n_fit_"], file, "fitted.n_fit_", lo=0)
        ens._fitted = True
        ens.reset()
    return ens
