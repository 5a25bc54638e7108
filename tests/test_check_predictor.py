"""The predictor contract (``estimators.check_predictor``) over every model the registry knows,
and the checker's own mutation checks.

1. Every model of ``evaluation.registry.default_specs`` — the filters on every stream, the
   encoders, the stacking ensembles (on bases fitted first, as the runner fits them) — is built as
   the registry builds it, at m = 3, and checked promise by promise (one test per model and
   promise). Each filter is checked on the filterpy backend too: the registry builds the fast
   one, the reference must keep the same contract.
2. Mutation checks: a small correct predictor passes, and each copy of it with one promise
   broken (step disagreeing with ``predict_series``, a reset that keeps the state, a refused
   value or series that changes the state, a save that loses a parameter, no
   ``NotFittedError`` …) makes ``check_predictor`` fail at that promise, naming it.
3. The checker itself: it leaves the caller's predictor alone, fits once for all its checks,
   refuses a bad ``atol``, and the examples of its docstring run.
"""

from __future__ import annotations

import copy
import doctest
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

import estimators
from estimators import (
    Backend,
    BasePredictor,
    KalmanPredictor,
    Persistence,
    Series,
    check_predictor,
    saving,
)
from estimators import checks as checks_module
from estimators.checks import Promise
from evaluation.registry import Family, ModelSpec, default_specs

torch.set_num_threads(1)

M = 3  # the lookahead (frames) every model is built at: one the predictions depend on
CONTEXT = {"preset": "quick", "seed": 0, "device": "cpu"}
SPECS: dict[str, ModelSpec] = {s.key: s for s in default_specs(dict(CONTEXT))[0]}
#: The filters of the registry once per class and configuration (a filter is the same predictor
#: on every stream), rebuilt on the filterpy backend.
FILTERPY = sorted(
    {s.name: k for k, s in reversed(SPECS.items()) if s.family is Family.CLASSICAL and s.name != "Persistence"}.values()
)
KEYS = [*SPECS, *(f"{k}@filterpy" for k in FILTERPY)]
PROMISES = [p.value for p in Promise]
#: The networks' batch (float32 torch) and step (numpy plan) differ by about 1e-7 rad.
NETWORK_ATOL = 1e-6


def sessions(seed: int, n: int, count: int) -> list[Series]:
    """Sessions of a smooth ψ seen by vis (noisy, 10 % missing), kin (biased) and fk (scaled):
    what the ensembles' bases are fitted on before the ensembles are checked."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        t = np.arange(n) / 30.0
        psi = 0.6 * np.sin(2 * np.pi * 0.3 * t + rng.uniform(0, 6))
        vis = psi + rng.normal(0, 0.01, n)
        vis[rng.random(n) < 0.1] = np.nan
        z = np.stack([vis, psi + 0.03 + rng.normal(0, 0.02, n), 0.98 * psi + rng.normal(0, 0.015, n)], axis=1)
        out.append(Series(t, z, ("vis", "kin", "fk"), psi, name=f"s{seed}.{i}"))
    return out


def filterpy_twin(pred: Any) -> Any:
    """The same filter (class, motion model, config, lookahead) on the filterpy backend."""
    kwargs: dict[str, Any] = {"lookahead": pred.lookahead, "backend": Backend.FILTERPY, "config": pred.config}
    if isinstance(pred, KalmanPredictor):
        kwargs["model"] = pred.model
    return type(pred)(**kwargs)


@pytest.fixture(scope="module")
def contract() -> Any:
    """``key -> {promise: check}``, built on first use: the model built as the registry builds
    it (an ensemble on its bases fitted on ``sessions``), its checks from ``check_predictor``."""
    train, val = sessions(1, 300, 2), sessions(2, 200, 1)
    fitted: dict[str, Any] = {}
    cache: dict[str, dict[str, Any]] = {}

    def base(key: str) -> Any:
        if key not in fitted:
            spec = SPECS[key]
            pred = spec.build(M, dict(CONTEXT))
            fitted[key] = pred.fit([s.select(*spec.inputs) for s in train], [s.select(*spec.inputs) for s in val])
        return fitted[key]

    def get(key: str) -> dict[str, Any]:
        if key not in cache:
            spec = SPECS[key.removesuffix("@filterpy")]
            pred = spec.build(M, {**CONTEXT, "bases": {b: base(b) for b in spec.bases}})
            if key.endswith("@filterpy"):
                pred = filterpy_twin(pred)
                assert pred.backend is Backend.FILTERPY
            atol = NETWORK_ATOL if spec.family is Family.LEARNED else 0.0
            cache[key] = {"pred": pred, **dict(check_predictor(pred, atol=atol, generate_only=True))}
        return cache[key]

    return get


# == 1. every model the registry knows keeps the contract ===========================================
def test_the_contract_covers_every_model_of_the_registry() -> None:
    families = {s.family for s in SPECS.values()}
    assert families == set(Family) and len(SPECS) >= 25
    assert any(s.bases for s in SPECS.values())  # the ensembles are there
    assert len(FILTERPY) == 7  # Kalman CV, CA, IMM, damped IMM, and the three fusion filters


@pytest.mark.parametrize("promise", PROMISES)
@pytest.mark.parametrize("key", KEYS)
def test_every_registry_model_keeps_the_predictor_contract(contract: Any, key: str, promise: str) -> None:
    checks = contract(key)
    reason = checks[promise]()
    if reason is not None:
        # every model of the registry checks its observations, handles NaN and can be saved: the
        # promises that may not apply are the forecast variance and horizons in seconds, which
        # only the filters give (the paper's networks are trained for one m)
        pred = checks["pred"]
        may_skip = {Promise.VARIANCE.value: pred.gives_variance, Promise.HORIZON.value: pred.takes_horizon}
        assert promise in may_skip and not may_skip[promise], reason
        pytest.skip(reason)


# == 2. mutation checks: a broken predictor fails at the promise it breaks ==========================
TAG = "teleop-intent-test-smoother/1"
#: rad/s: how the Smoother's forecast moves with the horizon.
DRIFT = 0.5


class Smoother(BasePredictor):
    """ψ̂ = s + offset_: s an exponential smoothing of the observations (weight max(alpha, 1/n)
    for the n-th finite one of the session: their mean at first), offset_ the mean of ψ − z over
    the training frames. Correct: it passes every check; each mutant below breaks one promise.

    ``predict_series`` is written apart from ``step`` (as a vectorised one would be), so that a
    broken ``reset`` or ``step`` does not reach it.
    """

    requires_fit = True
    checks_observations = True
    takes_horizon = True  # τ s ahead: the m-frame forecast plus DRIFT · (τ − m·dt)

    def __init__(self, alpha: float = 0.3, lookahead: int = 1, name: str = "Smoother") -> None:
        self.alpha, self.lookahead, self.name = alpha, lookahead, name
        self._s, self._n = math.nan, 0

    def _fit(self, train: list[Series], val: list[Series] | None) -> None:
        d = np.concatenate([s.psi - s.z[:, 0] for s in train])
        self.offset_ = float(np.nanmean(d))
        self.dt_ = train[0].dt

    def _ahead(self, tau: Any) -> Any:
        # frames beyond the lookahead, snapped to 0 within 1e-9 of a frame as the filters snap
        extra = np.asarray(tau) / self.dt_ - self.lookahead
        return DRIFT * self.dt_ * np.where(np.abs(extra) < 1e-9, 0.0, extra)

    def _step_at(self, z: Any, tau: float) -> float:
        return self._step(z) + float(self._ahead(tau))

    def _forecast_at(self, tau: float) -> float:
        return self._s + self.offset_ + float(self._ahead(tau))

    def _predict_series_at(self, series: Series, tau: np.ndarray) -> np.ndarray:
        return self._predict_series(series) + self._ahead(tau)

    def _reset(self) -> None:
        self._s, self._n = math.nan, 0

    def _update(self, z: float) -> None:
        self._n += 1
        a = max(self.alpha, 1.0 / self._n)
        self._s = z if self._n == 1 else self._s + a * (z - self._s)

    def _step(self, z: Any) -> float:
        z = float(z)
        if z == z:  # NaN: missing, the state coasts
            self._update(z)
        return self._s + self.offset_

    def _predict_series(self, series: Series) -> np.ndarray:
        s, n, out = math.nan, 0, np.empty(len(series))
        for i, z in enumerate(series.z[:, 0].tolist()):
            if z == z:
                n += 1
                s = z if n == 1 else s + max(self.alpha, 1.0 / n) * (z - s)
            out[i] = s + self.offset_
        self._s, self._n = s, n  # the state as after the last frame
        return out

    def save(self, path: Any) -> Path:
        fitted = {"offset_": self.offset_} if self._fitted else None
        doc = {"format": TAG, "class": type(self).__name__, "alpha": self.alpha, "lookahead": self.lookahead}
        doc.update(name=self.name, fitted=fitted)
        return saving.write_document(Path(path).with_suffix(".json"), doc)

    @classmethod
    def load(cls, path: Any) -> Smoother:
        return load_smoother(Path(path))


def load_smoother(path: Path) -> Smoother:
    doc = saving.read_document(path, TAG)
    pred = MUTANTS[doc["class"]](alpha=doc["alpha"], lookahead=doc["lookahead"], name=doc["name"])
    if doc["fitted"] is not None:
        pred.offset_ = doc["fitted"]["offset_"]
        pred._fitted = True
    return pred


class FitReturnsNone(Smoother):
    def fit(self, train, val=None):  # type: ignore[override]
        super().fit(train, val)  # and forgets to return self


class StepsWithoutNotFittedError(Smoother):
    def _check_fitted(self) -> None:  # no check: step runs into the missing offset_
        pass


class PredictsUnfitted(Smoother):
    offset_ = 0.0  # a default that makes it answer before fit, although requires_fit is True

    def _check_fitted(self) -> None:
        pass


class ResetKeepsTheState(Smoother):
    def _reset(self) -> None:  # forgets to clear s and n
        pass


class FitLeavesTheState(Smoother):
    def fit(self, train, val=None):  # type: ignore[override]
        super().fit(train, val)
        self._predict_series(train[-1])  # a last pass over the training data, its state kept
        return self


# (A reset that also wipes what fit learned is no mutant the contract can see: fit ends with a
# reset, so it equals a fit that learns nothing, which only a test of accuracy tells.)


class SeriesDisagreesWithStep(Smoother):
    def _predict_series(self, series: Series) -> np.ndarray:
        out = super()._predict_series(series)
        return out - self.offset_  # the vectorised path forgets the offset


class SeriesLeavesNoState(Smoother):
    def _predict_series(self, series: Series) -> np.ndarray:
        out = super()._predict_series(series)
        self._s, self._n = math.nan, 0  # the state is not that after the last frame
        return out


class NaNPoisonsTheState(Smoother):
    def _step(self, z: Any) -> float:
        self._update(float(z))  # no branch for a missing observation: s becomes NaN for good
        return self._s + self.offset_

    def _predict_series(self, series: Series) -> np.ndarray:
        return BasePredictor._predict_series(self, series)  # the step loop: the two stay equal


class RefusalChangesTheState(Smoother):
    def step(self, z: Any) -> float:
        # takes a float into the state before the base class checks it: a refused inf sticks
        if type(z) is float and z == z and self._fitted:
            self._update(z)
            self._taken = True
        return super().step(z)

    def _step(self, z: Any) -> float:
        if getattr(self, "_taken", False):
            self._taken = False
            return self._s + self.offset_
        return super()._step(z)


class RefusedSeriesChangesTheState(Smoother):
    def predict_series(self, series: Series) -> np.ndarray:
        self._reset()  # before the base class has checked the series (StackingEnsemble's bug)
        return super().predict_series(series)


class SeriesIgnoresTheHorizons(Smoother):
    def _predict_series_at(self, series: Series, tau: np.ndarray) -> np.ndarray:
        return self._predict_series(series)  # the lookahead's forecast, whatever the horizons


class RefusedHorizonChangesTheState(Smoother):
    def step(self, z: Any, horizon: Any = None) -> float:
        # takes the observation before the base class checks the horizon: it sticks on a refusal
        if horizon is not None and self._fitted and type(z) is float and z == z:
            self._update(z)
            self._taken = True
        return super().step(z, horizon)

    def _step(self, z: Any) -> float:
        if getattr(self, "_taken", False):
            self._taken = False
            return self._s + self.offset_
        return super()._step(z)


class RefusalWithoutName(Smoother):
    def step(self, z: Any) -> float:
        try:
            return super().step(z)
        except (ValueError, TypeError) as exc:
            raise type(exc)("bad observation") from None  # says what, not which predictor


class NegativeVariance(Smoother):
    gives_variance = True

    @property
    def forecast_variance(self) -> float:
        return -1.0 if self._n > 20 else 0.1


class SaveLosesAlpha(Smoother):
    def save(self, path: Any) -> Path:
        written = super().save(path)
        doc = json.loads(written.read_text())
        doc["alpha"] = 0.3  # the default, whatever it was
        written.write_text(json.dumps(doc))
        return written


class SaveLosesTheFit(Smoother):
    def save(self, path: Any) -> Path:
        written = super().save(path)
        doc = json.loads(written.read_text())
        doc["fitted"]["offset_"] = 0.0
        written.write_text(json.dumps(doc))
        return written


class SaveLosesTheName(Smoother):
    def save(self, path: Any) -> Path:
        written = super().save(path)
        doc = json.loads(written.read_text())
        doc["name"] = "Smoother"
        written.write_text(json.dumps(doc))
        return written


MUTANTS: dict[str, type[Smoother]] = {
    cls.__name__: cls
    for cls in (
        Smoother, FitReturnsNone, StepsWithoutNotFittedError, PredictsUnfitted, ResetKeepsTheState,
        FitLeavesTheState, SeriesDisagreesWithStep, SeriesLeavesNoState,
        NaNPoisonsTheState, RefusalChangesTheState, RefusedSeriesChangesTheState, RefusalWithoutName,
        NegativeVariance, SeriesIgnoresTheHorizons, RefusedHorizonChangesTheState, SaveLosesAlpha,
        SaveLosesTheFit, SaveLosesTheName,
    )
}  # fmt: skip

#: Each mutant, the promise it breaks, and words the message must hold.
BROKEN = [
    (FitReturnsNone, Promise.INTERFACE, "fit returned NoneType"),
    (StepsWithoutNotFittedError, Promise.BEFORE_FIT, "raised AttributeError"),
    (PredictsUnfitted, Promise.BEFORE_FIT, "did not raise NotFittedError"),
    (ResetKeepsTheState, Promise.RESET, "after another session and reset()"),
    (FitLeavesTheState, Promise.RESET, "the state fit left"),
    (SeriesDisagreesWithStep, Promise.STEP_EQUALS_PREDICT_SERIES, "differs from reset() and the step loop"),
    (SeriesLeavesNoState, Promise.STEP_EQUALS_PREDICT_SERIES, "after predict_series the next steps"),
    (NaNPoisonsTheState, Promise.MISSING, "after every stream had been observed"),
    (RefusalChangesTheState, Promise.REFUSED, "changed the state"),
    (RefusedSeriesChangesTheState, Promise.REFUSED, "after a refused predict_series"),
    (RefusalWithoutName, Promise.REFUSED, "without naming 'mine'"),
    (NegativeVariance, Promise.VARIANCE, "not a finite float > 0"),
    (SeriesIgnoresTheHorizons, Promise.HORIZON, "differs from the step loop with the same horizons"),
    (RefusedHorizonChangesTheState, Promise.HORIZON, "the steps after a refused horizon differ"),
    (SaveLosesAlpha, Promise.SAVE_LOAD, "its step at frame"),
    (SaveLosesTheFit, Promise.SAVE_LOAD, "its step at frame"),
    (SaveLosesTheName, Promise.SAVE_LOAD, "parameter 'name' is 'Smoother', the saved predictor's 'mine'"),
]


@pytest.fixture
def smoother_format(monkeypatch: pytest.MonkeyPatch) -> None:
    """``load_predictor`` opens the Smoothers' files for this test only (the registry is
    process-wide, and test_saving checks it holds exactly the project's formats)."""
    monkeypatch.setitem(saving._LOADERS, TAG, load_smoother)


def test_the_correct_predictor_keeps_every_promise(smoother_format: None) -> None:
    outcome = check_predictor(Smoother(alpha=0.2, lookahead=2, name="mine"))
    assert outcome == {p: None for p in PROMISES if p != "variance"} | {
        "variance": "it declares gives_variance = False"
    }


@pytest.mark.parametrize(("cls", "promise", "words"), BROKEN, ids=[c.__name__ for c, _, _ in BROKEN])
def test_a_broken_predictor_fails_at_the_promise_it_breaks(
    smoother_format: None, cls: type, promise: Promise, words: str
) -> None:
    pred = cls(alpha=0.2, lookahead=2, name="mine")
    with pytest.raises(AssertionError) as err:
        check_predictor(pred)
    msg = str(err.value)
    assert msg.startswith(f"check_predictor: {cls.__name__} 'mine' breaks the promise {promise.value!r}: "), msg
    assert words in msg, msg
    # and run alone, the check of that promise fails the same way
    one = dict(check_predictor(pred, generate_only=True))[promise.value]
    with pytest.raises(AssertionError, match=f"breaks the promise {promise.value!r}"):
        one()


def test_a_predictor_without_the_protocol_or_with_bad_capabilities_fails_the_interface() -> None:
    class NoStep:
        name, lookahead = "nostep", 1

        def fit(self, train, val=None):
            return self

        def reset(self):
            pass

        def predict_series(self, series):
            return np.zeros(len(series))

    with pytest.raises(AssertionError, match="'interface': it lacks part of the Predictor protocol"):
        check_predictor(NoStep())
    odd = Persistence(lookahead=1)
    odd.gives_variance = 1  # type: ignore[misc]
    with pytest.raises(AssertionError, match="'interface': the capability gives_variance must be a bool"):
        check_predictor(odd)


# == 3. the checker itself ===========================================================================
def test_the_callers_predictor_is_left_alone() -> None:
    pred = KalmanPredictor(lookahead=2)
    s = Series(np.arange(20) / 30.0, np.linspace(0.0, 0.5, 20))
    before = copy.deepcopy(pred).predict_series(s)
    for _ in range(5):
        pred.step(0.4)  # a session in progress
    x = pred.x.copy()
    check_predictor(pred)
    assert not hasattr(pred, "q_")  # not fitted
    np.testing.assert_array_equal(pred.x, x)  # its session's state as it was
    np.testing.assert_array_equal(pred.predict_series(s), before)


def test_the_checks_share_one_fit_and_the_data_given() -> None:
    class Counting(Smoother):
        fits = 0

        def _fit(self, train, val):
            type(self).fits += 1
            assert [s.name for s in train] == ["a", "b"] and val is None
            super()._fit(train, val)

    t = np.arange(100) / 30.0
    train = [Series(t, np.sin(t + k), ("kin",), np.sin(t + k), name=n) for k, n in ((0, "a"), (1, "b"))]
    pairs = list(check_predictor(Counting(), train, generate_only=True))
    assert [name for name, _ in pairs] == PROMISES and Counting.fits == 0  # nothing run yet
    for _, check in pairs[:-1]:  # (save_load: a Counting has no file format)
        check()
    assert Counting.fits == 1


def test_bad_arguments_are_refused() -> None:
    for atol in (-1e-6, math.inf, math.nan):
        with pytest.raises(ValueError, match="atol"):
            check_predictor(Persistence(), atol=atol)

    class Uncopyable(Persistence):
        def __deepcopy__(self, memo):
            raise RuntimeError("holds a device handle")

    with pytest.raises(TypeError, match="deep-copied"):
        check_predictor(Uncopyable())


def test_the_docstring_examples_run() -> None:
    result = doctest.testmod(checks_module, raise_on_error=False)
    assert result.attempted >= 4 and result.failed == 0
    assert estimators.check_predictor is check_predictor and "check_predictor" in estimators.__all__
