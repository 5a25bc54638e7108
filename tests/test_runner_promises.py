"""The runner's promises, each checked against numbers derived here from the test sessions.

What this file proves about ``evaluation.runner.run_benchmark`` and the report rendered from
its results:

* **Scoring rule.** Every model of a run — one reading ψ_vis, one reading the kinaesthetic
  stream, a fusion of two streams, models of longer input windows — is scored on exactly the
  same (session, n) samples: n = W − 1 … N − 1 − m where ψ[n + m] is finite and every stream
  used in the run has had a finite observation at or before n (W the longest window of the
  run). The prediction made at n = W − 1 is scored, the one at W − 2 is not. A model that
  predicts NaN on one of those samples is skipped with the reason, not scored on fewer.
* **Split.** The parts are W + max(m) frames apart (the lookaheads the delay analysis adds
  included): in time mode, and with a separate test dataset (train / validation cut the same
  way); sessions too short for that gap fall back to whole sessions per part; in session mode
  every part holds whole sessions (no gap is needed inside a session), none in two parts.
* **No fitting on test data.** Wild values in the test frames (ψ, ψ_vis, q_arh), in the test
  part or in a separate test dataset, change nothing that is fitted: the kinaesthetic
  regressor, the FK calibration (through the streams it makes on the training and validation
  parts), any model's fitted parameters, the training ψ range of the normalised scores.
* **Derived numbers.** MSE, MAE, their normalised values (training part's ψ range), skill
  against persistence on the model's first stream and the same samples (per object too), the
  bootstrap intervals, the Diebold–Mariano test between the best learned and the best
  classical model, and the Model Confidence Set are those of the right errors; the report
  files show the rows' numbers.

Expected values come from a few lines of numpy on the test sessions (the scoring rule is
re-derived here, ``scored_mask`` is never called); the statistics are recomputed with the
functions of ``evaluation.metrics`` on those independently computed errors. To stay fast, only
classical filters and small deterministic predictors of this file run; one of them is of the
learned family so that the DM test has a pair, and a ridge regression stands in for the
kinaesthetic network (through the runner's ``_kin_factory``). The models the runner fitted are
read from the context it hands to ``default_specs``.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import evaluation.runner as runner
from estimators import BasePredictor
from estimators.interface import Series
from evaluation import Dataset, Session, metrics
from evaluation.registry import STREAM_INPUTS, Family, ModelSpec
from evaluation.report import write_report
from evaluation.runner import ROW_FIELDS, RunConfig, run_benchmark

FPS = 30.0
N = 600  # frames per session of the main dataset
DELAY_MS = 150.0  # recorded in the sessions: ceil(0.150 s · 30 fps) = m = 5, beyond the config's lookaheads
LOOKAHEADS = (1, 2)
M_RUN = (1, 2, 5)  # the config's lookaheads and the delay analysis' one
W = 25  # the longest input window of the run: Trend/vis below (the config's window is 20)
GAP = W + max(M_RUN)
LEARNED_M = (1, 5)  # under "quick", networks (here: the learned family) run at m = 1 and the delay's m
FAST = dict(preset="quick", lookaheads=LOOKAHEADS, bootstrap_reps=60, timing_steps=100, seed=0, split="time")
ALL = ("Persistence", "KalmanCV", "IMM", "IMMFusion", "Trend", "Spy", "Probe", "Gappy")
CHEAP = ("Persistence", "KalmanCV", "Trend", "Spy", "Probe")
TREND_GAIN = {"vis": 0.5, "kin": 0.3}
PROBE = {-2: 10.0, -1: 1.0}  # Probe's error at n = W - 2 and n = W - 1 (and 0.1 at n = N - 1 - m)


# -- independent derivations -------------------------------------------------------------------
def time_parts(n: int, gap: int) -> tuple[tuple[int, int], ...]:
    """Frames [start, stop) of train, val, test in time mode: 0.8 / 0.1 / 0.1 of the n − 2·gap
    frames left once the two gaps are out, the rounding to train."""
    usable = n - 2 * gap
    n_val = n_test = usable // 10
    n_train = usable - n_val - n_test
    return (0, n_train), (n_train + gap, n_train + gap + n_val), (n - n_test, n)


def train_val_parts(n: int, gap: int) -> tuple[tuple[int, int], ...]:
    """Frames of train and val when a separate dataset is the test set: the last 0.1 of the
    n − gap frames is validation."""
    n_val = (n - gap) // 10
    return (0, n - gap - n_val), (n - n_val, n)


def ffill(z: np.ndarray) -> np.ndarray:
    """The latest finite value at or before each frame (NaN before any): persistence."""
    out = np.full(len(z), np.nan)
    last = np.nan
    for n, v in enumerate(z):
        if np.isfinite(v):
            last = v
        out[n] = last
    return out


def trend(z: np.ndarray, gain: float) -> np.ndarray:
    """f[n] + gain·(f[n] − f[n − 1]) with f = ffill(z) (f[n] alone where f[n − 1] is NaN)."""
    f = ffill(z)
    prev = np.r_[np.nan, f[:-1]]
    return np.where(np.isnan(prev), f, f + gain * (f - prev))


def scored_frames(series: Series, window: int, m: int) -> np.ndarray:
    """The scoring rule by its words, for one test session with every stream of the run."""
    first_seen = max(int(np.flatnonzero(np.isfinite(c))[0]) for c in series.z.T)
    return np.array(
        [n for n in range(window - 1, len(series) - m) if n >= first_seen and np.isfinite(series.psi[n + m])],
        dtype=int,
    )


def frames(series: Series) -> np.ndarray:
    """The frame numbers of a part (t = frame / fps in every session here)."""
    return np.rint(series.t * FPS).astype(int)


def base_name(series: Series) -> str:
    return series.name.split("[")[0]


# -- data ----------------------------------------------------------------------------------------
def make_world(
    name: str, n_sessions: int, n: int, seed: int, *, test_start: int, delay_ms: float = DELAY_MS
) -> Dataset:
    """Move-and-hold ψ, ψ_vis with noise and 5 % dropouts, q_arh linear in ψ, two objects.

    Around ``test_start`` (the first test frame): session 1 has no ψ_vis for 40 frames (its
    streams are all seen only then), session 2 has frames without a reference ψ, the others
    see ψ_vis at the first test frame. Session 0 goes beyond the training range of ψ from
    0.86·n on (validation and test only).
    """
    rng = np.random.default_rng(seed)
    sessions = []
    for i in range(n_sessions):
        goals = np.repeat(rng.uniform(-0.8, 0.8, n // 60 + 1), 60)[:n]
        if i == 0:
            goals[int(0.86 * n) :] = 1.4
        psi = np.convolve(goals, np.ones(15) / 15, mode="same")
        q = 0.6 + 0.3 * np.outer(psi, rng.uniform(-1, 1, 16)) + rng.normal(0, 0.01, (n, 16))
        vis = psi + rng.normal(0, 0.01, n)
        vis[rng.random(n) < 0.05] = np.nan
        vis[test_start] = psi[test_start] + 0.005
        if i % 4 == 1:
            vis[test_start : test_start + 40] = np.nan
            vis[test_start + 40] = psi[test_start + 40]
        if i % 4 == 2:
            psi[test_start + 35 : test_start + 38] = np.nan
            psi[100:104] = np.nan
        sessions.append(
            Session(
                t=np.arange(n) / FPS,
                psi=psi,
                psi_vis=vis,
                q_arh=np.clip(q, 0.27, 1.1),
                object=("cuboid", "sphere")[i % 2],
                name=f"{name}{i}",
                meta={"delay_ms": delay_ms},
            )
        )
    return Dataset(name, FPS, tuple(sessions))


def poison(dataset: Dataset, start: int, seed: int = 99) -> Dataset:
    """The same dataset with wild ψ (+40 rad), ψ_vis and q_arh from frame ``start`` on."""
    rng = np.random.default_rng(seed)
    out = []
    for s in dataset.sessions:
        psi, vis, q = s.psi.copy(), s.psi_vis.copy(), s.q_arh.copy()
        k = len(s) - start
        psi[start:] += 40.0
        vis[start:] = rng.uniform(-30, 30, k)
        q[start:] = rng.uniform(-1.5, 1.5, (k, 16))
        out.append(dataclasses.replace(s, psi=psi, psi_vis=vis, q_arh=q))
    return Dataset(dataset.name, dataset.fps, tuple(out))


# -- predictors of this file ---------------------------------------------------------------------
class Trend(BasePredictor):
    """ψ̂[n + m] = f[n] + gain·(f[n] − f[n − 1]), f the latest finite observation: deterministic,
    run as a learned model with an input window of its own (no network is needed to test the
    runner)."""

    def __init__(self, lookahead: int, gain: float) -> None:
        self.lookahead, self.gain, self.name = lookahead, gain, "Trend"
        self._last = self._prev = math.nan

    def _reset(self) -> None:
        self._last = self._prev = math.nan

    def _step(self, z) -> float:
        self._prev = self._last
        if z == z:
            self._last = float(z)
        return self._last if self._prev != self._prev else self._last + self.gain * (self._last - self._prev)


@dataclass
class SpyLog:
    """What Spy was given: its fits (m, train, val) and the test series per m, by name."""

    fits: list[tuple[int, list[Series], list[Series]]] = field(default_factory=list)
    test: dict[int, dict[str, Series]] = field(default_factory=dict)


class Spy(BasePredictor):
    """Persistence of ψ_vis that reads every stream and records what it was given."""

    n_streams = 3

    def __init__(self, lookahead: int, log: SpyLog) -> None:
        self.lookahead, self.log, self.name = lookahead, log, "Spy"
        self._last = math.nan

    def _fit(self, train, val) -> None:
        self.log.fits.append((self.lookahead, list(train), list(val or [])))

    def _reset(self) -> None:
        self._last = math.nan

    def _step(self, z) -> float:
        if z[0] == z[0]:
            self._last = float(z[0])
        return self._last

    def _predict_series(self, series: Series) -> np.ndarray:
        self.log.test.setdefault(self.lookahead, {}).setdefault(series.name, series)  # (timing repeats test[0])
        return super()._predict_series(series)


class Probe(BasePredictor):
    """An instrument, not a predictor: from the reference ψ it predicts ψ[n + m] exactly but for
    known errors at n = W − 2, W − 1 and N − 1 − m, so its squared errors summed tell which of
    those frames were scored."""

    def __init__(self, lookahead: int) -> None:
        self.lookahead, self.name = lookahead, "Probe"

    def _reset(self) -> None:
        pass

    def _step(self, z) -> float:
        return 0.0  # (only the timing steps it)

    def _predict_series(self, series: Series) -> np.ndarray:
        m, n = self.lookahead, len(series)
        out = np.r_[series.psi[m:], np.zeros(m)]
        for k, err in PROBE.items():
            out[W + k] += err
        out[n - 1 - m] += 0.1
        return out


class Gappy(BasePredictor):
    """Persistence of ψ_vis that answers NaN at every 7th frame."""

    def __init__(self, lookahead: int) -> None:
        self.lookahead, self.name = lookahead, "Gappy"

    def _reset(self) -> None:
        pass

    def _step(self, z) -> float:
        return float(z)

    def _predict_series(self, series: Series) -> np.ndarray:
        out = ffill(series.z[:, 0])
        out[3::7] = np.nan
        return out


def extra_specs(log: SpyLog) -> list[ModelSpec]:
    return [
        ModelSpec("Trend", "vis", ("vis",), Family.LEARNED, W, lambda m, ctx: Trend(m, TREND_GAIN["vis"])),
        ModelSpec("Trend", "kin", ("kin",), Family.LEARNED, 12, lambda m, ctx: Trend(m, TREND_GAIN["kin"])),
        ModelSpec("Spy", "vis+kin+fk", ("vis", "kin", "fk"), Family.CLASSICAL, 1, lambda m, ctx: Spy(m, log)),
        ModelSpec("Probe", "vis", ("vis",), Family.CLASSICAL, 1, lambda m, ctx: Probe(m)),
        ModelSpec("Gappy", "vis", ("vis",), Family.CLASSICAL, 1, lambda m, ctx: Gappy(m)),
    ]


INPUTS = {**STREAM_INPUTS, "vis+kin+fk": ("vis", "kin", "fk")}


class RidgeKin:
    """ψ_kin = [q 1]·w by ridge regression on the frames with a finite ψ: the kinaesthetic
    regressor's fit / predict shape at a fraction of its cost. Keeps what it was fitted on."""

    def fit(self, q, psi, q_val=None, psi_val=None) -> RidgeKin:
        self.seen_ = [np.array(a, copy=True) if a is not None else None for a in (q, psi, q_val, psi_val)]
        ok = np.isfinite(psi)
        A = np.c_[q[ok], np.ones(ok.sum())]  # (n, 17)
        self.coef_ = np.linalg.solve(A.T @ A + 1e-3 * np.eye(A.shape[1]), A.T @ psi[ok])
        return self

    def predict(self, q) -> np.ndarray:
        return np.c_[q, np.ones(len(q))] @ self.coef_


@dataclass
class Run:
    results: runner.Results
    fitted: dict[tuple[str, int], Any]  # the runner's fitted predictors, by (key, m)
    kin: list[RidgeKin]
    log: SpyLog


def run(dataset: Dataset, models: tuple[str, ...] = ALL, **kw: Any) -> Run:
    """One benchmark run with this file's models and the ridge kinaesthetic regressor."""
    test_dataset = kw.pop("test_dataset", None)
    log, kin = SpyLog(), []

    def kin_factory() -> RidgeKin:
        kin.append(RidgeKin())
        return kin[-1]

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(runner, "_kin_factory", lambda config: kin_factory)
        res = run_benchmark(
            dataset, RunConfig(models=models, **{**FAST, **kw}), test_dataset=test_dataset, extra_specs=extra_specs(log)
        )
    return Run(res, dict(res.fitted), kin, log)  # the final fit's predictors, by (key, m)


def scored_sessions(r: Run) -> list[Series]:
    """The test part as the runner scored it (every stream), in its order."""
    return list(r.log.test[1].values())


def predictions(r: Run, key: str, m: int, s: Series) -> np.ndarray:
    """ψ̂ of one model on one test session: computed here for this file's deterministic models,
    from the runner's fitted predictor for the filters."""
    name, stream = key.split("/")
    if name in ("Persistence", "Spy"):
        return ffill(s.column(INPUTS[stream][0]))
    if name == "Trend":
        return trend(s.column(stream), TREND_GAIN[stream])
    return r.fitted[(key, m)].predict_series(s.select(*INPUTS[stream]))


def row_keys(res: runner.Results, m: int) -> list[str]:
    """Models with rows at m, in the runner's order."""
    return [f"{x['model']}/{x['stream']}" for x in res.rows if x["lookahead"] == m and x["object"] == "all"]


def row(res: runner.Results, key: str, m: int, obj: str = "all") -> dict[str, Any]:
    (x,) = [x for x in res.rows if f"{x['model']}/{x['stream']}" == key and x["lookahead"] == m and x["object"] == obj]
    return x


def expected_errors(r: Run) -> dict[int, dict[str, dict[str, np.ndarray]]]:
    """errors[m][key][object or "all"]: ψ̂[n] − ψ[n + m] on the scored frames, in session order."""
    out: dict[int, dict[str, dict[str, np.ndarray]]] = {}
    for m in M_RUN:
        out[m] = {}
        for key in row_keys(r.results, m):
            by: dict[str, list[np.ndarray]] = {"all": []}
            for s in scored_sessions(r):
                n = scored_frames(s, W, m)
                e = predictions(r, key, m, s)[n] - s.psi[n + m]
                by["all"].append(e)
                by.setdefault(s.object, []).append(e)
            out[m][key] = {o: np.concatenate(v) for o, v in by.items()}
    return out


def expected_labels(r: Run, m: int) -> dict[str, np.ndarray]:
    """labels[object or "all"]: the test session of each scored sample (a bootstrap block, a DM
    autocovariance never pairs samples of two sessions)."""
    by: dict[str, list[np.ndarray]] = {"all": []}
    for i, s in enumerate(scored_sessions(r)):
        lab = np.full(scored_frames(s, W, m).size, i)
        by["all"].append(lab)
        by.setdefault(s.object, []).append(lab)
    return {o: np.concatenate(v) for o, v in by.items()}


# -- the runs, once per module -------------------------------------------------------------------
PARTS = time_parts(N, GAP)  # ((0, 432), (462, 516), (546, 600))


@pytest.fixture(scope="module")
def world() -> Dataset:
    return make_world("main", 4, N, seed=1, test_start=PARTS[2][0])


@pytest.fixture(scope="module")
def main(world) -> Run:
    return run(world)


@pytest.fixture(scope="module")
def errors(main) -> dict[int, dict[str, dict[str, np.ndarray]]]:
    return expected_errors(main)


def test_the_data_can_tell_right_from_wrong(main) -> None:
    # what the other tests rely on: models of different windows and streams, a test session
    # whose streams are seen only late (a model's own streams would give it other samples),
    # frames without a reference, and sessions seen from their first test frame
    res = main.results
    assert res.window == W and res.config["lookaheads_run"] == list(M_RUN)
    assert res.streams["used"] == ["vis", "kin", "fk"]
    keys = row_keys(res, 1)
    assert {"Persistence/vis", "Persistence/kin", "IMMFusion/both", "Trend/vis", "Trend/kin", "Spy/vis+kin+fk"} <= set(
        keys
    )
    tests = scored_sessions(main)
    assert [base_name(s) for s in tests] == ["main0", "main1", "main2", "main3"]
    for s in tests:
        n = scored_frames(s, W, 1)
        kin_only = [k for k in range(W - 1, len(s) - 1) if np.isfinite(s.psi[k + 1])]
        if base_name(s) == "main1":
            assert n[0] == 40 and len(kin_only) > len(n) + 10
        else:
            assert n[0] == W - 1
    assert np.isnan(tests[2].psi).any()


# -- (a) the first scored frame -------------------------------------------------------------------
def probe_sse(tests: list[Series], m: int) -> float:
    """Probe's summed squared error if the rule is followed: its errors at W − 2, W − 1 and
    N − 1 − m count where those frames are scored."""
    sse = 0.0
    for s in tests:
        n = set(scored_frames(s, W, m).tolist())
        sse += sum(err**2 for k, err in PROBE.items() if W + k in n) + (0.01 if len(s) - 1 - m in n else 0.0)
    return sse


@pytest.mark.parametrize("m", M_RUN)
def test_scoring_starts_at_frame_W_minus_1(main, m) -> None:
    tests = scored_sessions(main)
    want = probe_sse(tests, m)
    # three sessions see every stream from their first test frame: n = W - 1 scored there
    assert want == pytest.approx(3 * 1.0 + 4 * 0.01, abs=1e-12)
    got = row(main.results, "Probe/vis", m)
    assert got["mse"] * got["n"] == pytest.approx(want, abs=1e-9)


# -- (b) one sample set for every model ------------------------------------------------------------
@pytest.mark.parametrize("m", M_RUN)
def test_every_model_is_scored_on_the_same_samples(main, errors, m) -> None:
    res = main.results
    tests = scored_sessions(main)
    want_n = {"all": sum(len(scored_frames(s, W, m)) for s in tests)}
    for obj in ("cuboid", "sphere"):
        want_n[obj] = sum(len(scored_frames(s, W, m)) for s in tests if s.object == obj)
    keys = row_keys(res, m)
    assert len(keys) == (15 if m in LEARNED_M else 13)
    for key in keys:
        for obj, e in errors[m][key].items():
            x = row(res, key, m, obj)
            assert x["n"] == want_n[obj] == e.size, (key, obj)
            # exact: only the right samples give this number
            assert x["mse"] == pytest.approx(float(np.mean(e**2)), rel=1e-12, abs=0), (key, obj)
            assert x["mae"] == pytest.approx(float(np.mean(np.abs(e))), rel=1e-12, abs=0), (key, obj)
            assert x["rmse_deg"] == pytest.approx(math.degrees(math.sqrt(np.mean(e**2))), rel=1e-12)


def test_the_statistics_are_on_the_common_samples(main) -> None:
    tests = scored_sessions(main)
    for m in M_RUN:
        assert main.results.statistics[str(m)]["n"] == sum(len(scored_frames(s, W, m)) for s in tests)


def test_a_model_with_nan_on_scored_samples_is_skipped_not_scored_on_fewer(main) -> None:
    res = main.results
    assert not [x for x in res.rows if x["model"] == "Gappy"]
    reasons = [s["reason"] for s in res.skipped if s["model"] == "Gappy"]
    assert len(reasons) == len(M_RUN) and all("non-finite predictions" in why for why in reasons)


# -- (c) the gap between the parts ------------------------------------------------------------------
def assert_parts(r: Run, dataset: Dataset, want: dict[str, tuple[int, int]], tests: Dataset | None = None) -> None:
    """Every fit saw train / val at exactly the frames ``want``, and the test part is ``want``'s
    (or, with a separate test dataset, its whole sessions)."""
    orig = {s.name: s for s in dataset.sessions}
    assert r.log.fits
    for _m, train, val in r.log.fits:
        for part, series in (("train", train), ("val", val)):
            assert sorted(base_name(s) for s in series) == sorted(orig), part
            a, b = want[part]
            for s in series:
                np.testing.assert_array_equal(frames(s), np.arange(a, b))
                np.testing.assert_array_equal(s.psi, orig[base_name(s)].psi[a:b])
    test_orig = {s.name: s for s in (tests or dataset).sessions}
    for s in scored_sessions(r):
        a, b = want["test"] if tests is None else (0, len(test_orig[base_name(s)]))
        np.testing.assert_array_equal(frames(s), np.arange(a, b))
        np.testing.assert_array_equal(s.psi, test_orig[base_name(s)].psi[a:b])


def test_time_split_leaves_W_plus_max_m_frames_between_parts(main, world) -> None:
    res = main.results
    assert res.dataset["split"] == "time" and res.dataset["gap"] == GAP == 30
    (a, b), (c, d), (e, f) = PARTS
    assert c - b == GAP and e - d == GAP  # frames left out between consecutive parts
    assert_parts(main, world, dict(zip(("train", "val", "test"), PARTS)))
    assert res.dataset["frames"] == {"train": 4 * (b - a), "val": 4 * (d - c), "test": 4 * (f - e)}


def whole_session_parts(r: Run, dataset: Dataset) -> list[set[str]]:
    """The session names of train, val and test, each part's sessions whole and unchanged."""
    orig = {s.name: s for s in dataset.sessions}
    names = []
    fits = [(tr, va) for _m, tr, va in r.log.fits]
    for part in ([s for tr, _ in fits for s in tr], [s for _, va in fits for s in va], scored_sessions(r)):
        for s in part:
            o = orig[s.name]
            np.testing.assert_array_equal(frames(s), np.arange(len(o)))
            np.testing.assert_array_equal(s.psi, o.psi)
        names.append({s.name for s in part})
    return names


def test_session_split_keeps_sessions_whole() -> None:
    ds = make_world("whole", 6, 300, seed=3, test_start=0)
    r = run(ds, CHEAP, split="session")
    res = r.results
    # whole sessions per part: no gap inside a session is needed, none is applied
    assert res.dataset["split"] == "session" and res.dataset["gap"] == 0
    train, val, test = whole_session_parts(r, ds)
    assert train and val and test and not (train & val or train & test or val & test)
    assert train | val | test == {s.name for s in ds.sessions}
    assert {s.object for s in scored_sessions(r)} == {"cuboid", "sphere"}  # stratified by object
    for m in M_RUN:  # the scoring rule holds in whole test sessions too
        x = row(res, "Probe/vis", m)
        assert x["mse"] * x["n"] == pytest.approx(probe_sse(scored_sessions(r), m), abs=1e-9)
        assert x["n"] == sum(len(scored_frames(s, W, m)) for s in scored_sessions(r))


def test_sessions_too_short_for_the_gap_fall_back_to_whole_sessions() -> None:
    n = 350
    # a gap from a smaller lookahead would still cut these sessions in time; W + max(m) cannot
    for gap in (W + min(M_RUN), W + max(LOOKAHEADS)):
        assert min(b - a for a, b in time_parts(n, gap)) > gap
    assert min(b - a for a, b in time_parts(n, GAP)) <= GAP
    ds = make_world("short", 6, n, seed=4, test_start=0)
    with pytest.warns(RuntimeWarning, match="whole sessions"):
        r = run(ds, CHEAP)
    assert r.results.dataset["split"] == "session" and r.results.dataset["gap"] == 0
    train, val, test = whole_session_parts(r, ds)
    assert train and val and test and not (train & val or train & test or val & test)


DEV_DELAY_MS = 90.0  # m = 3 in the training dataset: the delays of the test sessions (m = 5) count


@pytest.fixture(scope="module")
def dev() -> Dataset:
    return make_world("dev", 4, N, seed=5, test_start=0, delay_ms=DEV_DELAY_MS)


@pytest.fixture(scope="module")
def other() -> Dataset:
    return make_world("other", 2, 400, seed=6, test_start=0)


@pytest.fixture(scope="module")
def with_test(dev, other) -> Run:
    return run(dev, CHEAP, test_dataset=other)


def test_separate_test_dataset_split_has_the_same_gap(with_test, dev, other) -> None:
    res = with_test.results
    assert res.dataset["test_dataset"] == "other" and res.config["lookaheads_run"] == list(M_RUN)
    assert res.dataset["gap"] == GAP
    (a, b), (c, d) = train_val_parts(N, GAP)
    assert c - b == GAP
    assert_parts(with_test, dev, {"train": (a, b), "val": (c, d)}, tests=other)
    for m in M_RUN:
        x = row(res, "Probe/vis", m)
        assert x["mse"] * x["n"] == pytest.approx(probe_sse(scored_sessions(with_test), m), abs=1e-9)


# -- (d) nothing fitted sees test data -------------------------------------------------------------
def fitted_state(pred: Any) -> dict[str, Any]:
    """The learned attributes (scikit-learn style: trailing underscore)."""
    return {k: v for k, v in vars(pred).items() if k.endswith("_") and not k.startswith("_")}


def assert_same(a: Any, b: Any, where: str) -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{i}]")
    elif a is None or isinstance(a, str):
        assert a == b, where
    else:
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=where)


def assert_nothing_fitted_changed(clean: Run, poisoned: Run) -> None:
    # the kinaesthetic regressor: the same frames, the same weights
    assert len(clean.kin) == len(poisoned.kin) == 1
    assert_same(clean.kin[0].seen_, poisoned.kin[0].seen_, "kin fit data")
    assert_same(clean.kin[0].coef_, poisoned.kin[0].coef_, "kin weights")
    # the streams on train and val (vis, and kin and fk as their fitted models make them)
    assert len(clean.log.fits) == len(poisoned.log.fits)
    for (m1, tr1, va1), (m2, tr2, va2) in zip(clean.log.fits, poisoned.log.fits):
        assert m1 == m2
        for s1, s2 in zip(tr1 + va1, tr2 + va2):
            assert s1.name == s2.name and s1.streams == s2.streams == ("vis", "kin", "fk")
            assert_same(s1.z, s2.z, f"{s1.name} streams at m={m1}")
            assert_same(s1.psi, s2.psi, f"{s1.name} psi")
    # every model's fitted parameters (the poisoned run may run fewer models)
    assert poisoned.fitted and poisoned.fitted.keys() <= clean.fitted.keys()
    for key in poisoned.fitted:
        assert_same(fitted_state(clean.fitted[key]), fitted_state(poisoned.fitted[key]), str(key))
    assert clean.results.dataset["psi_train_range"] == poisoned.results.dataset["psi_train_range"]
    # and the poison did reach the test data
    a = row(clean.results, "Persistence/vis", 1)["mse"]
    b = row(poisoned.results, "Persistence/vis", 1)["mse"]
    assert b > 100 * a


def test_wild_test_frames_change_nothing_that_is_fitted(main, world) -> None:
    # every kind of fitted model but the single-stream IMM (whose machinery IMMFusion shares)
    models = ("Persistence", "KalmanCV", "IMMFusion", "Trend", "Spy", "Probe")
    assert_nothing_fitted_changed(main, run(poison(world, PARTS[2][0]), models))


def test_a_wild_test_dataset_changes_nothing_that_is_fitted(with_test, dev, other) -> None:
    assert_nothing_fitted_changed(with_test, run(dev, CHEAP, test_dataset=poison(other, 0)))


# -- (e) every derived number from the right errors ------------------------------------------------
def test_normalised_scores_use_the_training_range(main, world) -> None:
    a, b = PARTS[0]
    train_psi = np.concatenate([s.psi[a:b] for s in world.sessions])
    span = float(np.nanmax(train_psi) - np.nanmin(train_psi))
    every = np.concatenate([s.psi for s in world.sessions])
    assert np.nanmax(every) - np.nanmin(every) > 1.2 * span  # the whole data's range would differ
    assert main.results.dataset["psi_train_range"] == pytest.approx(span, rel=1e-12)
    for x in main.results.rows:
        assert x["mse_norm"] == pytest.approx(x["mse"] / span**2, rel=1e-12)
        assert x["mae_norm"] == pytest.approx(x["mae"] / span, rel=1e-12)


@pytest.mark.parametrize("m", M_RUN)
def test_skill_is_against_persistence_on_the_same_stream_and_samples(main, errors, m) -> None:
    for key in row_keys(main.results, m):
        base = f"Persistence/{INPUTS[key.split('/')[1]][0]}"
        for obj, e in errors[m][key].items():
            b = errors[m][base][obj]
            want = 1.0 - np.mean(e**2) / np.mean(b**2)
            assert row(main.results, key, m, obj)["skill"] == pytest.approx(want, rel=1e-12, abs=1e-14), (key, obj)


@pytest.mark.parametrize("m", M_RUN)
def test_intervals_are_bootstrapped_from_the_models_errors(main, errors, m) -> None:
    labels = expected_labels(main, m)
    for key in row_keys(main.results, m):
        for obj, e in errors[m][key].items():
            lo, hi = metrics.mse_interval(
                np.zeros_like(e), e, reps=FAST["bootstrap_reps"], seed=FAST["seed"], segments=labels[obj]
            )
            x = row(main.results, key, m, obj)
            assert (x["mse_lo"], x["mse_hi"]) == pytest.approx((lo, hi), rel=1e-12, abs=1e-15), (key, obj)


@pytest.mark.parametrize("m", LEARNED_M)
def test_dm_compares_the_best_learned_with_the_best_classical(main, errors, m) -> None:
    mse = {k: float(np.mean(v["all"] ** 2)) for k, v in errors[m].items()}
    learned = [k for k in mse if k.startswith("Trend/")]
    best_l = min(learned, key=mse.get)
    best_c = min((k for k in mse if k not in learned), key=mse.get)
    want = metrics.diebold_mariano(
        errors[m][best_l]["all"], errors[m][best_c]["all"], horizon=m, segments=expected_labels(main, m)["all"]
    )
    st = main.results.statistics[str(m)]
    assert (st["best_learned"], st["best_classical"]) == (best_l, best_c)
    dm = st["dm"]
    assert (dm["first"], dm["second"], dm["n"], dm["horizon"]) == (best_l, best_c, want.n, m)
    for k in ("statistic", "pvalue", "mean_diff"):
        assert dm[k] == pytest.approx(getattr(want, k), rel=1e-12, abs=1e-15), k
    assert st["best"] == min(mse, key=mse.get)


def test_no_dm_where_no_learned_model_ran(main) -> None:
    assert "dm" not in main.results.statistics["2"]


@pytest.mark.parametrize("m", M_RUN)
def test_mcs_is_computed_on_every_models_squared_errors(main, errors, m) -> None:
    keys = row_keys(main.results, m)
    L = np.stack([errors[m][k]["all"] ** 2 for k in keys], axis=1)  # (n, k)
    want = metrics.model_confidence_set(
        L, keys, size=RunConfig().mcs_size, reps=FAST["bootstrap_reps"], seed=FAST["seed"],
        segments=expected_labels(main, m)["all"],
    )  # fmt: skip
    got = main.results.statistics[str(m)]["mcs"]
    assert got["included"] == list(want.included) and got["excluded"] == list(want.excluded)
    assert got["pvalues"] == pytest.approx(want.pvalues, rel=1e-12, abs=1e-15)


def _csv_value(cell: str, value: Any) -> Any:
    if isinstance(value, str):
        return cell
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return int(cell)
    return math.nan if cell == "" else float(cell)


def test_the_report_shows_the_rows_numbers(main, tmp_path: Path) -> None:
    res = main.results
    out = write_report(res, tmp_path / "report")
    # results.csv: the rows, in order, every field
    with open(out / "results.csv", newline="", encoding="utf-8") as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == len(res.rows)
    for cells, x in zip(table, res.rows):
        assert list(cells) == list(ROW_FIELDS)
        for k in ROW_FIELDS:
            got = _csv_value(cells[k], x[k])
            assert got == x[k] or (isinstance(got, float) and math.isnan(got) and math.isnan(x[k])), k
    # results.json: the same rows (NaN as null)
    doc = json.loads((out / "results.json").read_text(encoding="utf-8"))
    for got, x in zip(doc["rows"], res.rows, strict=True):
        assert got == {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in x.items()}
    # report.md and index.html: each model's line of the m = 1 table
    md = (out / "report.md").read_text(encoding="utf-8")
    html = (out / "index.html").read_text(encoding="utf-8")
    section = md.split("## m = 1 ")[1].split("\n## ")[0]
    for key in ("IMM/vis", "Persistence/kin", "Trend/vis"):
        x = row(res, key, 1)
        cells = [
            key,
            f"{x['rmse_deg']:.3f}",
            f"{x['mse']:.4g}",
            f"{x['mse_lo']:.4g}–{x['mse_hi']:.4g}",
            f"{x['mae']:.4g}",
            f"{x['mse_norm']:.4g}",
            f"{x['mae_norm']:.4g}",
            f"{x['skill']:.3f}",
        ]
        cover = "–" if math.isnan(x["coverage95"]) else f"{x['coverage95']:.3f}"
        line = next(ln for ln in section.splitlines() if ln.startswith(f"| {key} |"))
        assert [c.strip() for c in line.strip().strip("|").split("|")][:10] == [*cells, cover, str(x["n"])]
        for c in cells[1:]:
            assert c in html, (key, c)
