"""The predictor contract as a check anyone can run: ``check_predictor(pred)``.

scikit-learn's ``check_estimator`` for this project's one predictor interface
(``estimators.interface``): it drives a predictor through the promises every model of ψ makes —
filter, network or ensemble — and fails with an ``AssertionError`` that names the promise and the
predictor. The promises (the values of :class:`Promise`):

``interface``
    The ``Predictor`` protocol (``name``, ``lookahead``, ``fit`` / ``reset`` / ``step`` /
    ``predict_series``), well-typed capability attributes, ``fit`` returning ``self``,
    ``predict_series`` returning one float per frame, refusing a series without its streams
    (``ValueError``), and neither ``fit`` nor ``predict_series`` writing into the series they read.
``before_fit``
    A predictor that declares ``requires_fit`` raises ``NotFittedError`` from ``step`` and
    ``predict_series`` before ``fit``; one that does not works before it, ``predict_series``
    equal to the ``step`` loop on its defaults.
``reset``
    ``reset()`` forgets the per-session state and keeps what ``fit`` learned: after a session
    and a reset, a step loop gives exactly what it gave on the state ``fit`` left.
``step_equals_predict_series``
    ``predict_series(s)`` equals ``reset()`` and a loop of ``step`` over ``s.z``, whatever state
    the predictor was in before, and leaves the state as after the last frame (the next steps
    agree with the loop's); also on a series shorter than any input window.
``missing``
    With ``handles_missing``: NaN observations (a frame, a gap longer than any window, a whole
    series) never raise, and every answer is finite once each stream has been observed once.
``refused``
    With ``checks_observations``: ±inf, values beyond ±``MAX_ABS_OBSERVATION``, non-numbers and a
    wrong number of values raise the documented ``ValueError`` / ``TypeError`` naming the
    predictor, and leave the state exactly as it was (the following steps equal those of a
    predictor never sent them); a series holding such a value is refused by ``predict_series``
    and ``fit`` (observations, reference ψ, time stamps, validation series), and a refused
    ``fit`` learns nothing.
``variance``
    With ``gives_variance``: ``forecast_variance`` is finite and > 0 after every step.
``horizon``
    With ``takes_horizon``: a horizon of m frames (m·dt s) everywhere gives what the lookahead
    gives; ``predict_series(series, horizons)`` equals the ``step(z, horizon=…)`` loop with the
    same varying horizons; ``forecast_at(m·dt)`` after a step equals that step's answer; a
    refused horizon (negative, NaN, ±inf) raises ``ValueError`` naming the predictor and leaves
    the state as it was. Without it, ``step(z, horizon=…)`` raises ``NotImplementedError``.
``save_load``
    Where the predictor has ``save``: ``estimators.load_predictor`` and the class's own ``load``
    give a new predictor of the same class, name, lookahead and parameters, in the state after
    ``reset()``, that predicts what the saved one did (``predict_series``, the ``step`` loop,
    the forecast variance); a predictor usable before ``fit`` round-trips unfitted too.

A network's or a composite's file opens through ``load_predictor``'s registry of formats
(``estimators.saving``), which the ``models`` package fills when it is imported; so this module
imports nothing of the project above ``estimators`` and checks any predictor all the same.
"""

from __future__ import annotations

import copy
import dataclasses
import enum
import math
import tempfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, Literal, overload

import numpy as np
from numpy.typing import NDArray

from estimators.interface import MAX_ABS_OBSERVATION, NotFittedError, Predictor, Series, Stream
from estimators.saving import load_predictor

__all__ = ["Promise", "check_predictor", "turn_and_hold"]


class Promise(str, enum.Enum):
    """The promises ``check_predictor`` checks, one check each (module docstring), in the order
    they run: each after those it builds on, so that a broken predictor fails at the promise it
    breaks (a reset that keeps the state fails ``reset``, not the ``step`` loop comparison)."""

    INTERFACE = "interface"
    BEFORE_FIT = "before_fit"
    RESET = "reset"
    STEP_EQUALS_PREDICT_SERIES = "step_equals_predict_series"
    MISSING = "missing"
    REFUSED = "refused"
    VARIANCE = "variance"
    HORIZON = "horizon"
    SAVE_LOAD = "save_load"


#: A check: runs one promise; returns None where it held, or the reason it does not apply.
Check = Callable[[], "str | None"]

#: The frame period (s) of the data the check makes: 30 fps, the recordings' rate.
_DT = 1.0 / 30.0
#: The garbage ``step`` must refuse with ``ValueError`` (values) and ``TypeError`` (non-numbers);
#: the bound itself is an observation, the next float above it is not.
_REFUSED_VALUES: tuple[object, ...] = (
    math.inf, -math.inf, 1e300, -1e200, MAX_ABS_OBSERVATION * (1 + 1e-12), -2 * MAX_ABS_OBSERVATION, 10**400,
)  # fmt: skip
_WRONG_TYPES: tuple[object, ...] = ("0.5", "abc", None, True, 1j, b"1", object())


# -- data ----------------------------------------------------------------------------------------
def turn_and_hold(
    rng: np.random.Generator, n: int, segment: tuple[int, int] = (20, 45), turn: tuple[float, float] = (0.3, 0.8)
) -> np.ndarray:
    """ψ (rad, shape (n,)) of an operator who holds, turns, holds …: segments of
    ``segment`` frames (drawn uniformly), each turn a minimum-jerk move by ``turn`` rad (drawn
    uniformly, either way) kept within ±1.4 rad. The checks' sessions and the benchmarks' use it."""
    psi = np.empty(n)
    i, cur, moving = 0, 0.0, False
    while i < n:
        length = int(rng.integers(*segment))
        j = min(n, i + length)
        if moving:
            target = float(np.clip(cur + rng.choice([-1.0, 1.0]) * rng.uniform(*turn), -1.4, 1.4))
            u = np.arange(1, length + 1) / length
            psi[i:j] = (cur + (target - cur) * (10 * u**3 - 15 * u**4 + 6 * u**5))[: j - i]
            cur = target
        else:
            psi[i:j] = cur
        i, moving = j, not moving
    return psi


def _turn_and_hold(
    rng: np.random.Generator, n: int, streams: tuple[str, ...], name: str, lead: int = 0, gap: int = 0
) -> Series:
    """A session of :func:`turn_and_hold`, seen by each stream with its own bias (0.02 rad × j for
    column j) and noise (σ = 0.01 rad × (j + 1)), 10 % of each stream's frames NaN at random, the
    first ``lead`` frames and a ``gap`` of frames NaN in every stream."""
    psi = turn_and_hold(rng, n)
    k = len(streams)
    col = np.arange(k)
    z = psi[:, None] + 0.02 * col + rng.normal(0.0, 1.0, (n, k)) * 0.01 * (1 + col)  # (N, k)
    z[rng.random((n, k)) < 0.1] = np.nan
    z[:lead] = np.nan
    if gap:
        start = n // 3
        z[start : start + gap] = np.nan
    return Series(np.arange(n) * _DT, z, streams, psi, name=name, object="check")


def _streams_of(predictor: Any) -> tuple[str, ...]:
    """The stream names a predictor reads: its ``streams`` where it names them (an ensemble
    selects its columns by name), else the first ``n_streams`` of vis, kin, fk, then s3, s4 …"""
    k = int(getattr(predictor, "n_streams", 1))
    named = getattr(predictor, "streams", None)
    if isinstance(named, tuple) and len(named) == k and all(isinstance(s, str) for s in named):
        return named
    known = (Stream.VIS.value, Stream.KIN.value, Stream.FK.value)
    return tuple(known[j] if j < len(known) else f"s{j}" for j in range(k))


def _with(series: Series, z: NDArray[np.float64] | None = None, **changes: Any) -> Series:
    """A copy of ``series`` (its own arrays) with the given fields replaced."""
    return Series(
        changes.get("t", series.t.copy()),
        series.z.copy() if z is None else z,
        series.streams,
        changes.get("psi", None if series.psi is None else series.psi.copy()),
        series.name,
        series.object,
        dict(series.meta),
    )


def _rows(series: Series, k: int) -> list[Any]:
    """What ``step`` takes at each frame: a float for one stream, a tuple of k floats for more."""
    return series.z[:, 0].tolist() if k == 1 else [tuple(r) for r in series.z.tolist()]


# -- comparisons ---------------------------------------------------------------------------------
def _same(a: Any, b: Any, atol: float = 0.0) -> bool:
    """Equal arrays of floats, NaN where the other is NaN, to ``atol`` (0: bit for bit)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != b.shape or not np.array_equal(np.isnan(a), np.isnan(b)):
        return False
    ok = ~np.isnan(a)
    return bool(np.all(a[ok] == b[ok])) if atol == 0.0 else bool(np.all(np.abs(a[ok] - b[ok]) <= atol))


def _where(a: Any, b: Any, atol: float = 0.0) -> str:
    """Where two output arrays first differ (by more than ``atol``), for a message."""
    a, b = np.atleast_1d(np.asarray(a, dtype=np.float64)), np.atleast_1d(np.asarray(b, dtype=np.float64))
    if a.shape != b.shape:
        return f"shapes {a.shape} and {b.shape}"
    with np.errstate(invalid="ignore"):
        diff = (np.isnan(a) != np.isnan(b)) | (np.abs(a - b) > atol)
    bad = np.flatnonzero(diff)
    if not bad.size:
        return "no frame"
    n = int(bad[0])
    return f"frame {n}: {float(a[n])!r} and {float(b[n])!r} ({bad.size} of {a.size} frames differ)"


def _plain(value: Any) -> bool:
    """A parameter value compared after a round trip: a number, string, enum, array, or a tuple
    or frozen dataclass (a config) of such."""
    if value is None or isinstance(value, (bool, int, float, str, enum.Enum, np.ndarray)):
        return True
    if isinstance(value, tuple):
        return all(_plain(v) for v in value)
    return dataclasses.is_dataclass(value) and not isinstance(value, type) and value.__dataclass_params__.frozen  # type: ignore[attr-defined]


def _equal(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and _same(a, b)
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b))
    return bool(type(a) is type(b) and a == b)


def _parameters(predictor: Any) -> dict[str, Any]:
    """The predictor's parameters as a round trip must keep them: ``name``, ``lookahead``, and
    each public attribute that is not learned (no trailing ``_``) and holds a plain value."""
    out = {k: v for k, v in vars(predictor).items() if not k.startswith("_") and not k.endswith("_") and _plain(v)}
    out["name"], out["lookahead"] = predictor.name, predictor.lookahead
    return out


# -- the checks ----------------------------------------------------------------------------------
class _Checker:
    """The state the checks of one ``check_predictor`` call share: a private copy of the
    predictor as given, the data, and (made on first use) one fitted copy, from which each check
    takes copies of its own."""

    def __init__(
        self,
        predictor: Any,
        train: Sequence[Series] | None,
        val: Sequence[Series] | None,
        series: Series | None,
        atol: float,
    ) -> None:
        if not (isinstance(atol, (int, float)) and math.isfinite(atol) and atol >= 0):
            raise ValueError(f"atol must be a finite number >= 0 (rad), got {atol!r}")
        try:
            self.original = copy.deepcopy(predictor)
        except Exception as exc:
            raise TypeError(
                f"check_predictor works on copies of the predictor; {type(predictor).__name__} cannot be"
                f" deep-copied ({type(exc).__name__}: {exc})"
            ) from exc
        self.atol = float(atol)
        self.label = f"{type(predictor).__name__} {getattr(predictor, 'name', '?')!r}"
        self.k = getattr(predictor, "n_streams", 1)
        streams = _streams_of(predictor) if train is None else tuple(train[0].streams)
        # fixed seeds: the check is deterministic, and its sessions do not depend on each other
        if train is None:
            rng = np.random.default_rng(1)
            train = [_turn_and_hold(rng, 300, streams, f"train{i}") for i in range(2)]
            if val is None:
                val = [_turn_and_hold(rng, 200, streams, "val0")]
        self.train = [_with(s) for s in train]
        self.val = None if val is None else [_with(s) for s in val]
        self._train_copy = [_with(s) for s in self.train]  # to tell whether fit wrote into them
        rng = np.random.default_rng(2)
        # a gap of 30 frames (1 s), longer than any of the project's input windows (r <= 20)
        self.series = _with(series) if series is not None else _turn_and_hold(rng, 150, streams, "check", 3, 30)
        self.tail = _turn_and_hold(rng, 40, self.series.streams, "tail")
        # another session, 0.7 rad away: what a predictor's state holds before a reset
        other = _turn_and_hold(rng, 50, self.series.streams, "other")
        self.other = _with(other, other.z + 0.7)
        self._fitted: Any = None

    # -- helpers -----------------------------------------------------------------------------
    def fail(self, promise: Promise, detail: str) -> AssertionError:
        return AssertionError(f"check_predictor: {self.label} breaks the promise {promise.value!r}: {detail}")

    def fitted(self) -> Any:
        """A fitted copy, new at each call (the one fit is made on the first call and kept)."""
        if self._fitted is None:
            pred = copy.deepcopy(self.original)
            returned = pred.fit(self.train, self.val)
            if returned is not pred:
                raise self.fail(Promise.INTERFACE, f"fit returned {type(returned).__name__}, not the predictor itself")
            self._fitted = pred
        return copy.deepcopy(self._fitted)

    def loop(self, pred: Any, series: Series) -> NDArray[np.float64]:
        """The outputs of ``step`` over the frames of ``series``, from the current state."""
        return np.array([pred.step(v) for v in _rows(series, self.k)], dtype=np.float64)

    def agree(self, promise: Promise, a: Any, b: Any, what: str, atol: float | None = None) -> None:
        """``a`` and ``b`` equal (to ``self.atol``, or ``atol``), else the promise is broken."""
        tol = self.atol if atol is None else atol
        if not _same(a, b, tol):
            raise self.fail(promise, f"{what}, at {_where(a, b, tol)}")

    def refuses(self, promise: Promise, what: str, exc: type[Exception], call: Callable[..., Any], *args: Any) -> None:
        """``call(*args)`` raises ``exc`` naming the predictor, else the promise is broken."""
        name = str(self.original.name)
        try:
            call(*args)
        except exc as err:
            if name not in str(err):
                raise self.fail(promise, f"{what} raised {type(err).__name__} without naming {name!r}: {err}") from err
            return
        except Exception as err:
            raise self.fail(promise, f"{what} raised {type(err).__name__} ({err}), not {exc.__name__}") from err
        raise self.fail(promise, f"{what} was accepted; it must raise {exc.__name__}")

    def wrong_streams(self) -> Series:
        """A series without the predictor's streams: two columns for a one-stream predictor,
        its streams but the last for one of more."""
        s = self.series
        if self.k == 1:
            return Series(s.t, np.stack([s.z[:, 0], s.z[:, 0]], axis=1), ("wrong0", "wrong1"), s.psi, name="wrong")
        return s.select(*s.streams[:-1])

    def garbage(self) -> list[tuple[Any, type[Exception]]]:
        """What ``step`` must refuse, with the exception each raises (``estimators.interface``)."""
        k = self.k
        if k == 1:
            bad: list[tuple[Any, type[Exception]]] = [(v, ValueError) for v in _REFUSED_VALUES]
            bad += [(v, TypeError) for v in _WRONG_TYPES]
            return bad + [([0.1, 0.2], ValueError), (np.array([0.1, 0.2]), ValueError), ([], ValueError)]
        ok = (0.1,) * k
        # a bad value first and last: every value is checked before any reaches the state
        bad = [(ok[:j] + (v,) + ok[j + 1 :], ValueError) for v in _REFUSED_VALUES for j in (0, k - 1)]
        bad += [(ok[:-1] + (v,), TypeError) for v in _WRONG_TYPES]
        bad += [(v, TypeError) for v in ("ab", None, object())]
        bad += [(0.3, ValueError), ((0.1,) * (k + 1), ValueError), ((0.1,) * (k - 1), ValueError)]
        return bad + [(np.zeros((1, k)), ValueError), (np.array(["0.1"] * k), TypeError)]

    # -- the promises --------------------------------------------------------------------------
    def interface(self) -> str | None:
        P = Promise.INTERFACE
        pred = self.original
        if not isinstance(pred, Predictor):
            raise self.fail(
                P, "it lacks part of the Predictor protocol (name, lookahead, fit, reset, step, predict_series)"
            )
        if not (isinstance(pred.name, str) and pred.name):
            raise self.fail(P, f"name must be a non-empty str, got {pred.name!r}")
        m = pred.lookahead
        if not (isinstance(m, int) and not isinstance(m, bool) and m >= 0):
            raise self.fail(P, f"lookahead must be an int >= 0, got {m!r}")
        if not (isinstance(self.k, int) and not isinstance(self.k, bool) and self.k >= 1):
            raise self.fail(P, f"n_streams must be an int >= 1, got {self.k!r}")
        for flag in ("requires_fit", "handles_missing", "gives_variance", "checks_observations"):
            v = getattr(pred, flag, False)
            if not isinstance(v, bool):
                raise self.fail(P, f"the capability {flag} must be a bool, got {v!r}")
        fitted = self.fitted()  # fit returned self (checked there)
        for s, was in zip(self.train, self._train_copy):
            if not (_same(s.t, was.t) and _same(s.z, was.z) and (s.psi is None or _same(s.psi, was.psi))):
                raise self.fail(P, f"fit wrote into its training series {s.name!r}")
        z = self.series.z.copy()
        out = fitted.predict_series(self.series)
        if not _same(self.series.z, z):
            raise self.fail(P, "predict_series wrote into the series it was given")
        n = len(self.series)
        if not (isinstance(out, np.ndarray) and out.shape == (n,) and out.dtype == np.float64):
            got = f"{type(out).__name__} {getattr(out, 'dtype', '')} {getattr(out, 'shape', '')}"
            raise self.fail(P, f"predict_series must return a float64 array of shape ({n},), got {got}")
        wrong = self.wrong_streams()
        try:
            fitted.predict_series(wrong)
        except ValueError:
            return None
        raise self.fail(P, f"predict_series took a series of streams {wrong.streams} without ValueError")

    def before_fit(self) -> str | None:
        P = Promise.BEFORE_FIT
        pred = copy.deepcopy(self.original)
        if getattr(pred, "requires_fit", False):
            z = 0.1 if self.k == 1 else (0.1,) * self.k
            for what, call, arg in (("step", pred.step, z), ("predict_series", pred.predict_series, self.series)):
                try:
                    call(arg)
                except NotFittedError:
                    continue
                except Exception as exc:
                    raise self.fail(
                        P, f"{what} before fit raised {type(exc).__name__} ({exc}), not NotFittedError"
                    ) from exc
                raise self.fail(
                    P,
                    f"{what} before fit did not raise NotFittedError although requires_fit is True (pass the"
                    " predictor unfitted: the check fits a copy itself)",
                )
            return None
        out = pred.predict_series(self.series)
        pred.reset()
        self.agree(
            P,
            out,
            self.loop(pred, self.series),
            "before fit (requires_fit is False), predict_series differs from the step loop",
        )
        return None

    def step_equals_predict_series(self) -> str | None:
        P = Promise.STEP_EQUALS_PREDICT_SERIES
        pred, ref = self.fitted(), self.fitted()
        self.loop(pred, self.other)  # a session in progress: predict_series must start afresh
        out = pred.predict_series(self.series)
        ref.reset()
        self.agree(
            P,
            out,
            self.loop(ref, self.series),
            "predict_series (after another session's steps) differs from reset() and the step loop",
        )
        # predict_series leaves the state as after the last frame: the next steps agree
        self.agree(
            P,
            self.loop(pred, self.tail),
            self.loop(ref, self.tail),
            "after predict_series the next steps differ from those after the step loop",
        )
        s = self.series
        short = Series(s.t[3:7], s.z[3:7], s.streams, None if s.psi is None else s.psi[3:7], name="short")
        out = pred.predict_series(short)
        pred.reset()
        self.agree(P, out, self.loop(pred, short), "on a 4-frame series predict_series differs from the step loop")
        return None

    def reset(self) -> str | None:
        P = Promise.RESET
        pred = self.fitted()
        first = self.loop(pred, self.series)  # from the state fit left, which is that after reset()
        self.loop(pred, self.other)
        pred.reset()
        again = self.loop(pred, self.series)
        self.agree(
            P,
            again,
            first,
            "a step loop after another session and reset() differs from the one on the state fit left",
            atol=0.0,
        )
        return None

    def missing(self) -> str | None:
        P = Promise.MISSING
        if not getattr(self.original, "handles_missing", True):
            return "it declares handles_missing = False"
        pred = self.fitted()
        blank = _with(self.series, np.full_like(self.series.z, np.nan))
        try:
            v = pred.step(math.nan if self.k == 1 else (math.nan,) * self.k)
            out = pred.predict_series(self.series)
            empty = pred.predict_series(blank)
            pred.reset()
            loop = self.loop(pred, blank)
        except Exception as exc:
            raise self.fail(P, f"a missing observation (NaN) raised {type(exc).__name__}: {exc}") from exc
        if not isinstance(v, float):
            raise self.fail(P, f"step(NaN) returned {type(v).__name__}, not a float")
        self.agree(P, empty, loop, "on a series of NaN only, predict_series differs from the step loop")
        seen = np.all(np.cumsum(np.isfinite(self.series.z), axis=0) > 0, axis=1)  # (N,): every stream seen by n
        bad = np.flatnonzero(seen & ~np.isfinite(out))
        if bad.size:
            raise self.fail(
                P,
                f"output {out[bad[0]]!r} at frame {bad[0]}, after every stream had been observed (NaN dropouts"
                f" and a 30-frame gap): {bad.size} frames non-finite",
            )
        return None

    def refused(self) -> str | None:
        P = Promise.REFUSED
        if not getattr(self.original, "checks_observations", False):
            return "it declares checks_observations = False (it promises no refusals)"
        pred, clean = self.fitted(), self.fitted()
        variance = bool(getattr(pred, "gives_variance", False))
        good, bad = _rows(self.series, self.k), self.garbage()

        def step_both(v: Any, n: int, after: str) -> None:
            self.agree(
                P,
                pred.step(v),
                clean.step(v),
                f"after {after}, step at frame {n} differs from that of a predictor never sent the refused"
                " value(s): the refusal changed the state",
                atol=0.0,
            )
            if variance:
                self.agree(
                    P,
                    pred.forecast_variance,
                    clean.forecast_variance,
                    f"after {after}, forecast_variance at frame {n} differs",
                    atol=0.0,
                )

        for n, v in enumerate(good):
            if n % 4 == 0:
                junk, exc = bad[(n // 4) % len(bad)]
                self.refuses(P, f"step({junk!r})", exc, pred.step, junk)
                step_both(v, n, f"step({junk!r})")
            else:
                step_both(v, n, "the good steps between refused ones")
        for junk, exc in bad:  # every one, on the state of a whole session
            self.refuses(P, f"step({junk!r})", exc, pred.step, junk)
        step_both(good[-1], len(good), "every refused value once")

        # a series holding garbage: refused by predict_series, the state untouched
        s, mid = self.series, len(self.series) // 2
        for value in (math.inf, -math.inf, 1e300, -2 * MAX_ABS_OBSERVATION):
            z = s.z.copy()
            z[mid, self.k - 1] = value
            self.refuses(
                P,
                f"predict_series of a series with {value!r} at frame {mid}",
                ValueError,
                pred.predict_series,
                _with(s, z),
            )
        step_both(good[0], 0, "a refused predict_series")

        # and by fit, which then has learned nothing
        learner = self.fitted()
        before = learner.predict_series(s)
        tr = self.train[0]
        z = tr.z.copy()
        z[5, 0] = math.inf
        t = tr.t.copy()
        t[-1] = math.inf
        cases = [
            ("an observation", [_with(tr, z), *self.train[1:]], self.val),
            ("a time stamp", [_with(tr, t=t)], self.val),
        ]
        if tr.psi is not None:
            psi = tr.psi.copy()
            psi[7] = math.inf
            cases.append(("the reference psi", [_with(tr, psi=psi)], self.val))
        if self.val:
            inf_val = [_with(self.val[0], np.full_like(self.val[0].z, math.inf))]
            cases.append(("a validation series", self.train, inf_val))
        for what, train, val in cases:
            self.refuses(P, f"fit with inf in {what}", ValueError, learner.fit, train, val)
        self.agree(P, learner.predict_series(s), before, "a refused fit changed what the predictor predicts", atol=0.0)
        return None

    def variance(self) -> str | None:
        P = Promise.VARIANCE
        if not getattr(self.original, "gives_variance", False):
            return "it declares gives_variance = False"
        pred = self.fitted()
        for n, v in enumerate(_rows(self.series, self.k)):
            pred.step(v)
            var = pred.forecast_variance
            if not (isinstance(var, float) and math.isfinite(var) and var > 0):
                raise self.fail(P, f"forecast_variance after the step at frame {n} is {var!r}, not a finite float > 0")
        return None

    def horizon(self) -> str | None:
        P = Promise.HORIZON
        pred = self.fitted()
        rows = _rows(self.series, self.k)
        if not getattr(self.original, "takes_horizon", False):
            try:
                pred.step(rows[0], horizon=0.1)
            except NotImplementedError:
                return "it declares takes_horizon = False"
            raise self.fail(P, "step(z, horizon=0.1) without takes_horizon did not raise NotImplementedError")
        n, dt, m = len(self.series), self.series.dt, int(pred.lookahead)
        self.agree(
            P,
            pred.predict_series(self.series, np.full(n, m * dt)),
            pred.predict_series(self.series),
            f"predict_series with every horizon {m} frames ({m * dt:.6g} s) differs from the lookahead's",
        )
        # varying horizons, whole frames, fractions and 0 among them: the batch equals the loop
        h = np.random.default_rng(7).uniform(0.0, (m + 2) * dt, n)
        h[::4], h[1::7] = m * dt, 0.0
        out = pred.predict_series(self.series, h)
        pred.reset()
        loop = np.array([pred.step(v, horizon=float(hn)) for v, hn in zip(rows, h)], dtype=np.float64)
        self.agree(P, out, loop, "predict_series(series, horizons) differs from the step loop with the same horizons")
        if callable(getattr(pred, "forecast_at", None)):
            pred.reset()
            for k, v in enumerate(rows):
                y, f = pred.step(v), pred.forecast_at(m * dt)
                if not _same(y, f, self.atol):
                    raise self.fail(P, f"forecast_at({m * dt:.6g}) after frame {k} is {f!r}, step gave {y!r}")
        # a refused horizon changes nothing: the steps after it equal a predictor never sent it
        ref, pred = self.fitted(), self.fitted()
        ref.reset(), pred.reset()
        half = len(rows) // 2
        self.loop(ref, Series(self.series.t[:half], self.series.z[:half], self.series.streams, name="first half"))
        self.loop(pred, Series(self.series.t[:half], self.series.z[:half], self.series.streams, name="first half"))
        z = 0.123 if self.k == 1 else (0.123,) * self.k  # a value the steps after never see
        for bad in (-dt, math.nan, math.inf):
            self.refuses(P, f"step(z, horizon={bad!r})", ValueError, pred.step, z, bad)
        rest = Series(self.series.t[half:], self.series.z[half:], self.series.streams, name="second half")
        self.agree(P, self.loop(pred, rest), self.loop(ref, rest), "the steps after a refused horizon differ", atol=0.0)
        return None

    def save_load(self) -> str | None:
        P = Promise.SAVE_LOAD
        if not callable(getattr(self.original, "save", None)):
            return "it has no save method"
        cases = [("fitted", self.fitted())]
        if not getattr(self.original, "requires_fit", False):  # usable unfitted: saved unfitted too
            cases.append(("unfitted", copy.deepcopy(self.original)))
        for state, pred in cases:
            with tempfile.TemporaryDirectory(prefix="check_predictor.") as tmp:
                path = pred.save(Path(tmp) / "saved")
                loaders: list[tuple[str, Callable[[Any], Any]]] = [("estimators.load_predictor", load_predictor)]
                if callable(getattr(type(pred), "load", None)):
                    loaders.append((f"{type(pred).__name__}.load", type(pred).load))
                for how, load in loaders:
                    try:
                        loaded = load(path)
                    except Exception as exc:
                        raise self.fail(
                            P, f"{how} cannot open what save wrote ({state}): {type(exc).__name__}: {exc}"
                        ) from exc
                    self.same_predictor(pred, loaded, f"{how} of the {state} predictor")
        return None

    def same_predictor(self, pred: Any, loaded: Any, how: str) -> None:
        """``loaded`` is a new predictor equal to ``pred``, in the state after ``reset()``."""
        P = Promise.SAVE_LOAD
        if type(loaded) is not type(pred) or loaded is pred:
            raise self.fail(P, f"{how} gave a {type(loaded).__name__}, not a new {type(pred).__name__}")
        variance = bool(getattr(pred, "gives_variance", False))
        pred.reset()
        # the loaded one is not reset first: it must start as after reset()
        for n, v in enumerate(_rows(self.series, self.k)):
            self.agree(
                P, loaded.step(v), pred.step(v), f"{how}: its step at frame {n} differs from the saved predictor's"
            )
            if variance:
                x = pred.forecast_variance
                self.agree(
                    P,
                    loaded.forecast_variance,
                    x,
                    f"{how}: forecast_variance after the step at frame {n} differs from the saved predictor's",
                    atol=self.atol * max(1.0, abs(x)),
                )
        pred.reset()
        loaded.reset()
        mine, theirs = _parameters(pred), _parameters(loaded)
        for key in sorted(set(mine) | set(theirs)):
            if not (key in mine and key in theirs and _equal(mine[key], theirs[key])):
                got, want = theirs.get(key, "<missing>"), mine.get(key, "<missing>")
                raise self.fail(P, f"{how}: parameter {key!r} is {got!r}, the saved predictor's {want!r}")
        self.agree(
            P,
            loaded.predict_series(self.series),
            pred.predict_series(self.series),
            f"{how}: predict_series differs from the saved predictor's",
        )

    def checks(self) -> list[tuple[str, Check]]:
        runs = {
            Promise.INTERFACE: self.interface,
            Promise.BEFORE_FIT: self.before_fit,
            Promise.RESET: self.reset,
            Promise.STEP_EQUALS_PREDICT_SERIES: self.step_equals_predict_series,
            Promise.MISSING: self.missing,
            Promise.REFUSED: self.refused,
            Promise.VARIANCE: self.variance,
            Promise.HORIZON: self.horizon,
            Promise.SAVE_LOAD: self.save_load,
        }
        return [(p.value, self._guarded(p, runs[p])) for p in Promise]

    def _guarded(self, promise: Promise, run: Callable[[], str | None]) -> Check:
        """``run``, with any other exception turned into an ``AssertionError`` naming the promise
        (a predictor that raises where it must answer breaks the promise), chained as its cause."""

        def check() -> str | None:
            try:
                return run()
            except AssertionError as exc:
                if str(exc).startswith("check_predictor:"):
                    raise
                raise self.fail(promise, str(exc)) from exc
            except Exception as exc:
                raise self.fail(promise, f"{type(exc).__name__}: {exc}") from exc

        check.__name__ = check.__qualname__ = f"check_{promise.value}"
        return check


@overload
def check_predictor(
    predictor: Any,
    train: Sequence[Series] | None = ...,
    val: Sequence[Series] | None = ...,
    *,
    series: Series | None = ...,
    atol: float = ...,
    generate_only: Literal[False] = ...,
) -> dict[str, str | None]: ...


@overload
def check_predictor(
    predictor: Any,
    train: Sequence[Series] | None = ...,
    val: Sequence[Series] | None = ...,
    *,
    series: Series | None = ...,
    atol: float = ...,
    generate_only: Literal[True],
) -> Iterator[tuple[str, Check]]: ...


def check_predictor(
    predictor: Any,
    train: Sequence[Series] | None = None,
    val: Sequence[Series] | None = None,
    *,
    series: Series | None = None,
    atol: float = 0.0,
    generate_only: bool = False,
) -> dict[str, str | None] | Iterator[tuple[str, Check]]:
    """Check that a predictor keeps the promises of the predictor interface.

    Runs one check per :class:`Promise` (module docstring) and raises at the first broken
    promise. Every check works on deep copies: ``predictor`` is copied once on the call and is
    never fitted, stepped, reset or saved itself. The checks fit one copy once (on the first check
    that needs it) and take copies of that fitted copy.

    Parameters
    ----------
    predictor : Predictor
        The predictor, **unfitted**, as its constructor (or a registry's ``build``) gives it: the
        check fits a copy itself, and checks on another that a predictor with ``requires_fit``
        refuses to predict before ``fit``. An ensemble may hold fitted bases.
    train, val : sequence of Series, optional
        What ``fit(train, val)`` learns from. By default the check makes its own: two training
        sessions of 300 frames and one validation session of 200 at 30 fps, of holds and
        minimum-jerk turns of ψ (rad), each stream with its own bias and noise and 10 % of its
        frames NaN, with the predictor's stream names (its ``streams``, else vis, kin, fk …).
    series : Series, optional
        The session the checks predict (default: 150 frames as above whose first 3 frames and a
        gap of 30 are NaN in every stream; its streams are those of ``train``).
    atol : float
        Tolerance (rad) between two ways of computing the same forecast — ``predict_series`` and
        the ``step`` loop, a predictor and its loaded copy. The default 0 asks for equality bit
        for bit, which the filters give; a network that runs its batch in float32 torch and its
        step in a numpy plan needs about 1e-6. Comparisons along one code path (a reset, a
        refused value) are always exact.
    generate_only : bool
        Return the checks instead of running them: an iterator of ``(name, check)`` pairs, one
        per promise, in the order of :class:`Promise`; ``check()`` runs that promise alone
        (raising ``AssertionError``) and returns None, or the reason it does not apply. The
        pairs share one fitted copy. For ``pytest.mark.parametrize``, one test per promise.

    Returns
    -------
    dict of str to (str or None)
        Each promise's name (``Promise`` value) → None where it held, or the reason it does not
        apply to this predictor (e.g. ``'it declares gives_variance = False'``). With
        ``generate_only``: the iterator described there.

    Raises
    ------
    AssertionError
        At the first broken promise; the message names the predictor and the promise, e.g.
        ``check_predictor: KalmanPredictor 'KalmanCV' breaks the promise 'reset': ...``. An
        exception the predictor raised where it must answer is chained as its cause.
    TypeError
        If ``predictor`` cannot be deep-copied.
    ValueError
        If ``atol`` is negative or not finite.

    See Also
    --------
    estimators.interface : the promises, as the interface states them.

    Examples
    --------
    >>> from estimators import KalmanPredictor, Persistence, check_predictor
    >>> outcome = check_predictor(KalmanPredictor(lookahead=3))
    >>> [name for name, why in outcome.items() if why is not None]   # all apply to a filter
    []
    >>> check_predictor(Persistence(lookahead=3))["variance"]
    'it declares gives_variance = False'

    One check at a time, e.g. to parametrize a test:

    >>> for name, check in check_predictor(Persistence(), generate_only=True):
    ...     reason = check()   # raises AssertionError where the promise is broken
    """
    checker = _Checker(predictor, train, val, series, atol)
    if generate_only:
        return iter(checker.checks())
    return {name: check() for name, check in checker.checks()}
