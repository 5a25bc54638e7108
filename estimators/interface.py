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

**A horizon in seconds.** A predictor that declares ``takes_horizon`` (the classical ones) also
forecasts any horizon τ >= 0 s, not only its ``lookahead`` of m frames: ``step(z, horizon=τ)``
returns ψ̂(t_n + τ) for that frame, ``predict_series(series, horizons)`` takes one τ per frame
(shape (N,), and equals the ``step`` loop with the same horizons), and ``forecast_at(τ)`` /
``forecast_variance_at(τ)`` give the forecast from the current state without changing it. A
horizon must be a finite real number in [0, ``MAX_HORIZON``] s (``ValueError`` naming the
predictor otherwise, ``TypeError`` for a non-number; the state is unchanged); a predictor without
the capability raises ``NotImplementedError`` when given one. ``horizon=None`` (the default) is
the lookahead, exactly as before.
"""

from __future__ import annotations

import abc
import enum
import math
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
    "MAX_HORIZON",
    "BasePredictor",
    "NotFittedError",
    "Predictor",
    "Series",
    "Stream",
    "aligned_targets",
    "check_horizon",
    "check_horizons",
    "check_observation",
    "check_observations",
    "check_series_values",
]

#: The largest |ψ| (rad) accepted as an observation: about 160 000 turns. An unwrapped angle of a
#: real session stays far below it (a day of turning at 1 turn/s is 5.4e5 rad), so a larger value
#: is a unit or pipeline error or a sensor's sentinel (1e30, DBL_MAX); refusing it also keeps every
#: product a filter forms (z², z²/S with S >= 1e-12 rad²) far from overflow.
MAX_ABS_OBSERVATION = 1e6

#: The longest forecast horizon (s) accepted: one hour. A teleoperation link's delay is well below
#: a second; a larger value is a unit error (ms or µs given as s) or a sentinel, and refusing it
#: keeps a filter's k-frame forecast (k = τ / dt) finite and cheap.
MAX_HORIZON = 3600.0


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


def check_horizon(horizon: object, name: str) -> float:
    """A forecast horizon as a float τ (s), checked: a real number in [0, ``MAX_HORIZON``].

    Raises
    ------
    TypeError
        If it is not a real number (a str, a bool, an array of several values, ...).
    ValueError
        If it is NaN, ±inf, negative or beyond ``MAX_HORIZON`` (naming the predictor).
    """
    if type(horizon) is float and 0.0 <= horizon <= MAX_HORIZON:  # the hot path
        return horizon
    if isinstance(horizon, numbers.Real) and not isinstance(horizon, bool):
        try:
            tau = float(horizon)
        except OverflowError:
            tau = math.inf
        if 0.0 <= tau <= MAX_HORIZON:
            return tau
        raise ValueError(
            f"{name}: horizon {reprlib.repr(horizon)} refused: a forecast horizon must be a finite"
            f" number of seconds in [0, {MAX_HORIZON:g}] (None = the lookahead)"
        )
    raise TypeError(
        f"{name}: a horizon must be a real number of seconds (None = the lookahead), got"
        f" {type(horizon).__name__} {reprlib.repr(horizon)}"
    )


def check_horizons(horizons: object, n: int, name: str) -> NDArray[np.float64]:
    """One forecast horizon per frame as a float array τ (s), shape (n,), each checked as in
    ``check_horizon``.

    Raises
    ------
    ValueError
        If ``horizons`` is not n real numbers (wrong shape or length, not numbers), or one is
        NaN, ±inf, negative or beyond ``MAX_HORIZON`` (naming the predictor and the frame).
    """
    try:
        tau = np.asarray(horizons, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(
            f"{name}: horizons must be an array of {n} numbers of seconds, one per frame; got"
            f" {type(horizons).__name__} {reprlib.repr(horizons)}"
        ) from None
    if isinstance(horizons, (str, bytes)) or tau.shape != (n,):
        raise ValueError(
            f"{name}: horizons must have shape ({n},), one horizon (s) per frame of the series; got shape {tau.shape}"
        )
    bad = ~((tau >= 0.0) & (tau <= MAX_HORIZON))  # NaN fails both
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"{name}: horizons[{i}] = {float(tau[i])!r} refused: a forecast horizon must be a"
            f" finite number of seconds in [0, {MAX_HORIZON:g}]"
        )
    return tau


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
    ``takes_horizon``
        Whether ``step(z, horizon)``, ``predict_series(series, horizons)``, ``forecast_at`` (and,
        with ``gives_variance``, ``forecast_variance_at``) forecast a horizon in seconds (module
        docstring). Such a subclass implements ``_step_at``, ``_forecast_at`` (and
        ``_forecast_variance_at``) and may override ``_predict_series_at``; the public methods
        check the horizon first. The default (False) refuses a horizon
        (``NotImplementedError``).
    """

    n_streams: ClassVar[int] = 1
    requires_fit: ClassVar[bool] = False
    handles_missing: ClassVar[bool] = True
    gives_variance: ClassVar[bool] = False
    checks_observations: ClassVar[bool] = False
    takes_horizon: ClassVar[bool] = False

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

    def step(self, z: float | ArrayLike, horizon: float | None = None) -> float:
        """Take the observation(s) at frame n; return ψ̂[n + m] (rad), or, given ``horizon`` τ
        (s; ``takes_horizon``), ψ̂ τ seconds after frame n.

        Changes the per-session state (the filter state or the input window), unless the
        observation or the horizon is refused (``checks_observations``: ``ValueError`` /
        ``TypeError``, the state unchanged; a horizon: ``check_horizon``, and
        ``NotImplementedError`` without ``takes_horizon``); ``NotFittedError`` before a
        required ``fit``. The forecast attributes a predictor has (``forecast``,
        ``forecast_variance``) then describe the returned forecast.
        """
        if not self._fitted and self.requires_fit:
            self._check_fitted()
        if horizon is not None:
            horizon = self._check_horizon(horizon)
        if self.checks_observations:
            k = self.n_streams
            if k != 1:
                z = check_observations(z, k, self.name)
            elif not (type(z) is float and -MAX_ABS_OBSERVATION <= z <= MAX_ABS_OBSERVATION):
                z = check_observation(z, self.name)  # (a finite float in bounds needs nothing)
        if horizon is None:
            return float(self._step(z))
        return float(self._step_at(z, horizon))

    def predict_series(self, series: Series, horizons: ArrayLike | None = None) -> NDArray[np.float64]:
        """Reset, then predict ψ̂[n + m] for every frame n of ``series``; shape (N,). Given
        ``horizons`` (shape (N,), s; ``takes_horizon``), ψ̂ horizons[n] seconds after frame n,
        equal to the ``step`` loop with the same horizons.

        Leaves the per-session state as after the last frame of ``series``.

        Raises
        ------
        ValueError
            A horizon that is not finite and in [0, ``MAX_HORIZON``], or not one per frame
            (``check_horizons``); ``NotImplementedError`` without ``takes_horizon``.
        """
        self._check_fitted()
        self._check_series(series)
        if horizons is None:
            return self._predict_series(series)
        self._check_takes_horizon()
        tau = check_horizons(horizons, len(series), self.name)
        return self._predict_series_at(series, tau)

    def forecast_at(self, tau: float) -> float:
        """ψ̂ (rad) τ seconds after the last frame stepped (after ``reset``: after the start of
        the session, from the prior), from the current state, which it does not change.

        At τ = m dt it is the m-step forecast (``forecast`` after a ``step`` with no horizon).
        Needs ``takes_horizon`` (``NotImplementedError`` otherwise); τ is checked as in
        ``check_horizon``.
        """
        self._check_fitted()
        return float(self._forecast_at(self._check_horizon(tau)))

    def forecast_variance_at(self, tau: float) -> float:
        """The variance (rad²) of ``forecast_at(tau)``; the state is not changed.

        Needs ``takes_horizon`` and ``gives_variance`` (``NotImplementedError`` otherwise).
        """
        self._check_fitted()
        tau = self._check_horizon(tau)
        if not self.gives_variance:
            raise NotImplementedError(f"{self.name} gives no variance (gives_variance = False)")
        return float(self._forecast_variance_at(tau))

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

    def _step_at(self, z: float | ArrayLike, tau: float) -> float:
        """``_step`` with the forecast τ seconds ahead (``takes_horizon``; τ checked)."""
        raise NotImplementedError(f"{type(self).__name__} declares takes_horizon but has no _step_at")

    def _predict_series_at(self, series: Series, tau: NDArray[np.float64]) -> NDArray[np.float64]:
        """``_predict_series`` with one checked horizon per frame; the default loops ``_step_at``."""
        self._reset()
        z = series.z if self.n_streams > 1 else series.z[:, 0]
        out = np.empty(len(series))
        for n, t in enumerate(tau.tolist()):
            out[n] = self._step_at(z[n], t)
        return out

    def _forecast_at(self, tau: float) -> float:
        raise NotImplementedError(f"{type(self).__name__} declares takes_horizon but has no _forecast_at")

    def _forecast_variance_at(self, tau: float) -> float:
        raise NotImplementedError(f"{type(self).__name__} declares gives_variance but has no _forecast_variance_at")

    # -- checks ------------------------------------------------------------------------------
    def _check_takes_horizon(self) -> None:
        if not self.takes_horizon:
            raise NotImplementedError(
                f"{self.name} forecasts only its lookahead of {self.lookahead} frame(s): it does not"
                " take a horizon in seconds (takes_horizon = False); pass horizon=None"
            )

    def _check_horizon(self, horizon: object) -> float:
        self._check_takes_horizon()
        return check_horizon(horizon, self.name)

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
