"""The one predictor interface: how every model of ψ — filter or network — is driven.

A leaf module (it imports nothing of the project), so that ``kinematics``-free code, the
learned models and the evaluation can all depend on it. See ``docs/architecture.md``, "One predictor
interface".

A predictor takes, frame by frame, the observation(s) of the object angle ψ at frame n and
returns its estimate of ψ at frame n + m (m = ``lookahead``, in frames). Observations are NaN
where the sensor gave nothing (an ArUco marker not detected); a predictor must then still
answer (coasting on its state) and never raise.

What a predictor refuses (the predictors that declare ``checks_observations``, all the classical
ones): an observation that is ±inf or beyond ±``MAX_ABS_OBSERVATION`` rad raises ``ValueError``
naming it, and one that is not a real number (a str, None, a bool, a complex number) raises
``TypeError``; a fusion model's ``step`` also refuses anything but one value per stream
(``ValueError``). Nothing reaches the filter state before these checks, so a refused observation
leaves the state exactly as it was: the next good observation works as if the bad one had never
been sent. ``predict_series`` and ``fit`` refuse a ``Series`` holding such values the same way
(``fit`` also its reference ψ and non-finite time stamps).

Two ways to drive it, which must agree:

* ``step(z)`` — online, one frame at a time, after ``reset()`` at the start of a session. This is
  what a control loop pays for, and what the timing of the benchmark uses.
* ``predict_series(series)`` — offline, a whole session at once, possibly vectorised. It equals
  ``reset()`` followed by a loop of ``step`` over ``series.z`` (a contract test asserts this for
  every predictor).
"""

from __future__ import annotations

import abc
import enum
import numbers
import reprlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

try:  # Python >= 3.11
    from typing import Self
except ImportError:  # pragma: no cover - Python 3.10
    from typing_extensions import Self

__all__ = [
    "MAX_ABS_OBSERVATION",
    "BasePredictor",
    "NotFittedError",
    "Predictor",
    "Series",
    "Stream",
    "aligned_targets",
    "check_observation",
    "check_observations",
    "check_series_values",
]

#: The largest |ψ| (rad) accepted as an observation: about 160 000 turns. An unwrapped angle of a
#: real session stays far below it (a day of turning at 1 turn/s is 5.4e5 rad), so a larger value
#: is a unit or pipeline error or a sensor's sentinel (1e30, DBL_MAX); refusing it also keeps every
#: product a filter forms (z², z²/S with S >= 1e-12 rad²) far from overflow.
MAX_ABS_OBSERVATION = 1e6


class Stream(str, enum.Enum):
    """Where an observation stream of ψ comes from.

    ``VIS``: the ArUco markers (ψ_vis). ``KIN``: the learned kinaesthetic regressor on the
    Allegro joints. ``FK``: the FK-geometric estimator on the Allegro joints. ``BOTH``: a pair
    (ψ_vis, ψ_kin) for fusion models; it is a label for a two-column ``Series``, not a column.
    """

    VIS = "vis"
    KIN = "kin"
    FK = "fk"
    BOTH = "both"


class NotFittedError(RuntimeError):
    """A predictor that needs ``fit`` was used before it (like scikit-learn's)."""


def _refused(name: str, what: str, value: object) -> ValueError:
    return ValueError(
        f"{name}: {what} {reprlib.repr(value)} refused: ψ must be finite with |ψ| <= {MAX_ABS_OBSERVATION:g}"
        " rad (NaN means missing); the predictor's state is unchanged"
    )


def _scalar(z: object, name: str) -> float:
    """One real number as a float (NaN kept); TypeError for anything else, ValueError past the
    bound."""
    if isinstance(z, float):  # float and numpy.float64: the hot path
        v = float(z)
    elif isinstance(z, numbers.Real) and not isinstance(z, bool):  # int, numpy ints, float32
        try:
            v = float(z)
        except OverflowError:  # an int beyond the float range
            raise _refused(name, "observation", z) from None
    else:
        raise TypeError(
            f"{name}: an observation must be a real number in rad (NaN = missing), got"
            f" {type(z).__name__} {reprlib.repr(z)}"
        )
    if -MAX_ABS_OBSERVATION <= v <= MAX_ABS_OBSERVATION or v != v:
        return v
    raise _refused(name, "observation", z)


def aligned_targets(psi: ArrayLike, lookahead: int) -> NDArray[np.float64]:
    """ψ[n + m] at index n (NaN past the end), shape (N,).

    The target a forecast made at frame n is judged against: the one alignment of the project,
    used by the scoring rule (``evaluation.scoring``) and by every model that fits on forecasts
    (``models.StackingEnsemble``).

    Parameters
    ----------
    psi : array_like, shape (N,)
        Reference ψ (rad; NaN = no reference).
    lookahead : int
        m ≥ 0, in frames.
    """
    psi = np.asarray(psi, dtype=np.float64)
    m = int(lookahead)
    if m < 0:
        raise ValueError(f"lookahead must be >= 0, got {lookahead}")
    out = np.full_like(psi, np.nan)
    if m < psi.shape[0]:
        out[: psi.shape[0] - m] = psi[m:]
    return out


def check_observation(z: object, name: str) -> float:
    """One frame's observation of one stream as a float: NaN (missing) or finite and in bounds.

    Parameters
    ----------
    z : float, int, numpy scalar, or a one-element array or sequence
        ψ in rad; NaN = missing.
    name : str
        The predictor's name, for the messages.

    Returns
    -------
    float
        z, NaN or with |z| <= ``MAX_ABS_OBSERVATION``.

    Raises
    ------
    TypeError
        If z is not a real number (a str, None, a bool, a complex number, ...).
    ValueError
        If z is ±inf or |z| > ``MAX_ABS_OBSERVATION``, or an array or sequence of more than one
        value.
    """
    if isinstance(z, (np.ndarray, list, tuple)):
        shape = np.shape(z) if isinstance(z, np.ndarray) else (len(z),)
        if int(np.prod(shape)) != 1:
            raise ValueError(
                f"{name}.step takes one value per frame (one stream), got {type(z).__name__} of shape {shape}"
            )
        z = z.reshape(-1)[0] if isinstance(z, np.ndarray) else z[0]
    return _scalar(z, name)


def check_observations(z: object, k: int, name: str) -> tuple[float, ...]:
    """One frame's observations of k streams as a tuple of floats, each checked as in
    ``check_observation`` (NaN = that stream is missing).

    Parameters
    ----------
    z : list, tuple or array of shape (k,)
        One ψ (rad) per stream, in the order of the predictor's streams.
    k : int
        The number of streams.
    name : str
        The predictor's name, for the messages.

    Raises
    ------
    TypeError
        If z is not a list, tuple or array (a str, None, ...), or a value is not a real number.
    ValueError
        If z does not hold exactly k values, or a value is ±inf or beyond the bound.
    """
    if type(z) is tuple and len(z) == k:  # the hot path: a tuple of in-bound floats, as given
        for v in z:
            if not (type(v) is float and -MAX_ABS_OBSERVATION <= v <= MAX_ABS_OBSERVATION):
                break
        else:
            return z
    if isinstance(z, np.ndarray):
        if z.shape != (k,):
            raise ValueError(f"{name}.step takes {k} values per frame, one per stream; got shape {z.shape}")
        items = z.tolist()
    elif isinstance(z, (list, tuple)):
        if len(z) != k:
            raise ValueError(f"{name}.step takes {k} values per frame, one per stream; got {len(z)}: {reprlib.repr(z)}")
        items = z
    elif isinstance(z, numbers.Real) and not isinstance(z, bool):
        raise ValueError(f"{name}.step takes {k} values per frame, one per stream; got one number {reprlib.repr(z)}")
    else:
        raise TypeError(
            f"{name}.step takes a list, tuple or array of {k} values (one per stream), got"
            f" {type(z).__name__} {reprlib.repr(z)}"
        )
    return tuple([_scalar(v, name) for v in items])


def check_series_values(series: Series, name: str, training: bool = False) -> None:
    """Refuse a series whose observations hold ±inf or values beyond ±``MAX_ABS_OBSERVATION``.

    Parameters
    ----------
    series : Series
    name : str
        The predictor's name, for the message.
    training : bool
        Also check what ``fit`` reads: the reference ψ (same rule, NaN = no reference) and the
        time stamps (finite).

    Raises
    ------
    ValueError
        Naming the series, the column, the frame and the value.
    """
    arrays = [("observation", series.z, series.streams)]
    if training and series.psi is not None:
        arrays.append(("reference psi", series.psi[:, None], ("psi",)))
    for what, a, cols in arrays:
        bad = ~(np.isnan(a) | (np.abs(a) <= MAX_ABS_OBSERVATION))  # (N, k)
        if bad.any():
            n, c = (int(i) for i in np.argwhere(bad)[0])
            raise _refused(name, f"series {series.name!r}, {cols[c]!r} frame {n}: {what}", float(a[n, c]))
    if training and not np.all(np.isfinite(series.t)):
        n = int(np.flatnonzero(~np.isfinite(series.t))[0])
        raise ValueError(f"{name}: series {series.name!r}: time stamp t[{n}] = {float(series.t[n])!r} is not finite")


@dataclass(frozen=True)
class Series:
    """The observation stream(s) of one session, as a predictor sees them.

    Parameters
    ----------
    t : ndarray, shape (N,)
        Time stamps in s, strictly increasing.
    z : ndarray, shape (N, k)
        Observations of ψ in rad, one column per stream (NaN = missing at that frame). A 1-D
        array is taken as one column.
    streams : tuple of str
        The name of each column of ``z`` (``Stream`` values, e.g. ``("vis",)`` or
        ``("vis", "kin")``).
    psi : ndarray, shape (N,), optional
        The reference ψ in rad (NaN = no reference at that frame). Used only as a training
        target in ``fit``; a predictor never reads it in ``step`` or ``predict_series``.
    name, object : str
        Session name and object name, for messages and per-object results.
    """

    t: NDArray[np.float64]
    z: NDArray[np.float64]
    streams: tuple[str, ...] = (Stream.VIS.value,)
    psi: NDArray[np.float64] | None = None
    name: str = ""
    object: str = ""
    meta: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=np.float64)
        z = np.asarray(self.z, dtype=np.float64)
        if z.ndim == 1:
            z = z[:, None]  # (N,) -> (N, 1)
        if t.ndim != 1:
            raise ValueError(f"Series {self.name!r}: t must be 1-D, got shape {t.shape}")
        if z.ndim != 2 or z.shape[0] != t.shape[0]:
            raise ValueError(
                f"Series {self.name!r}: z must have shape (N, k) with N = len(t) = {t.shape[0]}, got {z.shape}"
            )
        streams = tuple(str(getattr(s, "value", s)) for s in self.streams)
        if len(streams) != z.shape[1]:
            raise ValueError(f"Series {self.name!r}: {z.shape[1]} columns in z but streams={streams}")
        psi = self.psi
        if psi is not None:
            psi = np.asarray(psi, dtype=np.float64)
            if psi.shape != t.shape:
                raise ValueError(f"Series {self.name!r}: psi must have shape {t.shape}, got {psi.shape}")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "z", z)
        object.__setattr__(self, "streams", streams)
        object.__setattr__(self, "psi", psi)

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def n_streams(self) -> int:
        """Number of observation columns k."""
        return int(self.z.shape[1])

    @property
    def dt(self) -> float:
        """The frame period in s (median of the time steps; 0 for fewer than 2 frames)."""
        if len(self) < 2:
            return 0.0
        return float(np.median(np.diff(self.t)))

    def column(self, stream: str | Stream) -> NDArray[np.float64]:
        """The observations of one stream, shape (N,).

        Raises
        ------
        KeyError
            If the series has no such stream (the message lists those it has).
        """
        key = str(getattr(stream, "value", stream))
        if key not in self.streams:
            raise KeyError(f"Series {self.name!r} has streams {self.streams}, not {key!r}")
        return self.z[:, self.streams.index(key)]

    def select(self, *streams: str | Stream) -> Series:
        """A series with only the given stream columns, in that order."""
        keys = tuple(str(getattr(s, "value", s)) for s in streams)
        z = np.stack([self.column(k) for k in keys], axis=1)  # (N, len(keys))
        return Series(self.t, z, keys, self.psi, self.name, self.object, self.meta)


@runtime_checkable
class Predictor(Protocol):
    """What the evaluation knows of a model of ψ (docs/architecture.md). Nothing else."""

    name: str
    lookahead: int

    def fit(self, train: Sequence[Series], val: Sequence[Series] | None = None) -> Self:
        """Learn from the training sessions (and tune on ``val``); return ``self``."""
        ...

    def reset(self) -> None:
        """Forget the per-session state (start of a new session)."""
        ...

    def step(self, z: float | ArrayLike) -> float:
        """Take the observation(s) at frame n (NaN = missing); return ψ̂[n + m] in rad."""
        ...

    def predict_series(self, series: Series) -> NDArray[np.float64]:
        """ψ̂[n + m] for every frame n of ``series``, shape (N,); equals a loop of ``step``."""
        ...


class BasePredictor(abc.ABC):
    """Common checks for the project's predictors (sktime-style: public method checks, private
    method computes).

    Subclasses implement ``_fit``, ``_reset``, ``_step`` and may override ``_predict_series``
    with a vectorised version (the default loops over ``_step``). They declare their
    capabilities as class attributes:

    ``n_streams``
        How many observation columns ``step`` takes (1, or 2 for fusion models).
    ``requires_fit``
        Whether ``step`` may be called before ``fit`` (filters have working defaults).
    ``handles_missing``
        Whether NaN observations are accepted (all of the project's predictors: yes).
    ``gives_variance``
        Whether ``forecast_variance`` is available after each ``step``.
    ``checks_observations``
        Whether ``step``, ``predict_series`` and ``fit`` refuse what is not an observation of
        an angle before the algorithm sees it (module docstring: ±inf and |z| >
        ``MAX_ABS_OBSERVATION`` raise ``ValueError``, non-numbers ``TypeError``, a fusion
        model's wrong number of values ``ValueError``), so that ``_step`` receives a float (one
        stream) or a tuple of ``n_streams`` floats, NaN or in bounds. The classical predictors
        do; the default (False) leaves any check to the subclass.
    """

    n_streams: ClassVar[int] = 1
    requires_fit: ClassVar[bool] = False
    handles_missing: ClassVar[bool] = True
    gives_variance: ClassVar[bool] = False
    checks_observations: ClassVar[bool] = False

    name: str = "predictor"
    lookahead: int = 1

    _fitted: bool = False

    # -- public API: checks here, algorithms in the private methods ---------------------------
    def fit(self, train: Sequence[Series], val: Sequence[Series] | None = None) -> Self:
        """Learn from ``train`` (and tune on ``val``, never on test data); return ``self``.

        Sets the learned attributes (ending in ``_``) and resets the per-session state.
        """
        train = list(train)
        if not train:
            raise ValueError(f"{self.name}: fit needs at least one training series")
        for s in [*train, *(val or [])]:
            self._check_series(s)
            if self.checks_observations:
                check_series_values(s, self.name, training=True)
        self._fit(train, list(val) if val is not None else None)
        self._fitted = True
        self.reset()
        return self

    def reset(self) -> None:
        """Forget the per-session state; the learned parameters are kept."""
        self._check_fitted()
        self._reset()

    def step(self, z: float | ArrayLike) -> float:
        """Take the observation(s) at frame n; return ψ̂[n + m] (rad).

        Changes the per-session state (the filter state or the input window), unless the
        observation is refused (``checks_observations``: ``ValueError`` / ``TypeError``, the state
        unchanged); ``NotFittedError`` before a required ``fit``.
        """
        if not self._fitted and self.requires_fit:
            self._check_fitted()
        if self.checks_observations:
            k = self.n_streams
            if k != 1:
                z = check_observations(z, k, self.name)
            elif not (type(z) is float and -MAX_ABS_OBSERVATION <= z <= MAX_ABS_OBSERVATION):
                z = check_observation(z, self.name)  # (a finite float in bounds needs nothing)
        return float(self._step(z))

    def predict_series(self, series: Series) -> NDArray[np.float64]:
        """Reset, then predict ψ̂[n + m] for every frame n of ``series``; shape (N,).

        Leaves the per-session state as after the last frame of ``series``.
        """
        self._check_fitted()
        self._check_series(series)
        return self._predict_series(series)

    # -- to implement -----------------------------------------------------------------------
    def _fit(self, train: list[Series], val: list[Series] | None) -> None:  # noqa: B027
        """Learn parameters; the default learns nothing."""

    @abc.abstractmethod
    def _reset(self) -> None: ...

    @abc.abstractmethod
    def _step(self, z: float | ArrayLike) -> float: ...

    def _predict_series(self, series: Series) -> NDArray[np.float64]:
        self._reset()
        z = series.z if self.n_streams > 1 else series.z[:, 0]
        out = np.empty(len(series))
        for n in range(len(series)):
            out[n] = self._step(z[n])
        return out

    # -- checks ------------------------------------------------------------------------------
    def _check_fitted(self) -> None:
        if self.requires_fit and not self._fitted:
            raise NotFittedError(f"{self.name} is not fitted yet: call fit(train, val) first")

    def _check_series(self, series: Series) -> None:
        if not isinstance(series, Series):
            raise TypeError(f"{self.name}: expected a Series, got {type(series).__name__}")
        if series.n_streams != self.n_streams:
            raise ValueError(
                f"{self.name} takes {self.n_streams} stream(s) per frame; series"
                f" {series.name!r} has {series.n_streams} ({', '.join(series.streams)})"
            )
        if self.checks_observations:
            check_series_values(series, self.name)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, lookahead={self.lookahead})"
