"""The report's warnings, end to end: data made to trigger each one, through ``run_benchmark``.

``tests/test_diagnostics.py`` checks each rule of ``evaluation.diagnostics`` on hand-built
documents; here the runner must record what those rules read, so that a recording with the
fault gets the warning and a clean one gets none.
"""

from __future__ import annotations

import numpy as np
import pytest

from estimators import BasePredictor
from evaluation import Dataset, Session
from evaluation.registry import Family, ModelSpec
from evaluation.runner import RunConfig, run_benchmark

FPS = 30.0
FAST = dict(preset="quick", lookaheads=(1, 3), bootstrap_reps=60, timing_steps=50, delay_ms=(30.0,), seed=0)
CLASSICAL = ("Persistence/vis", "KalmanCV/vis")


def moving(n: int, seed: int, obj: str = "cuboid", *, speed: float = 1.0, noise: float = 0.005) -> Session:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FPS
    psi = 0.6 * np.sin(speed * 0.9 * t + seed) + 0.3 * np.sin(speed * 2.1 * t)
    vis = psi + rng.normal(0, noise, n)
    return Session(t=t, psi=psi, psi_vis=vis, object=obj, name=f"s{seed}")


def codes(res, code: str) -> list[dict[str, str]]:
    return [w for w in res.warnings if w["code"] == code]


def long_dataset() -> Dataset:
    """The default world's size: 12 sessions of 1801 frames, three objects, ψ always moving."""
    return Dataset(
        "long", FPS, tuple(moving(1801, i, ("cuboid", "cylinder", "sphere")[i % 3]) for i in range(12))
    )


def test_a_clean_long_run_has_no_warning():
    res = run_benchmark(long_dataset(), RunConfig(models=CLASSICAL, **FAST))
    assert res.dataset["split"] == "time"
    assert res.warnings == []
    assert res.to_dict()["warnings"] == []


def test_a_short_recording_is_told_its_test_is_small():
    res = run_benchmark(Dataset("short", FPS, (moving(450, 1),)), RunConfig(models=CLASSICAL, **FAST))
    (w,) = codes(res, "too_few_test_samples")
    assert w["subject"] == "test" and "1000" in w["message"]
    n1 = next(r["n"] for r in res.rows if r["lookahead"] == 1 and r["object"] == "all")
    assert str(n1) in w["message"]


def test_a_static_test_part_is_flagged():
    sessions = []
    for i in range(12):
        s = moving(1801, i)
        psi = s.psi.copy()
        psi[1440:] = psi[1440]  # the test part (the last tenth and its gap) holds still
        vis = psi + np.random.default_rng(i).normal(0, 0.01, psi.size)
        sessions.append(Session(t=s.t, psi=psi, psi_vis=vis, object=s.object, name=s.name))
    res = run_benchmark(Dataset("still", FPS, tuple(sessions)), RunConfig(models=CLASSICAL, split="time", **FAST))
    assert codes(res, "static_test"), res.warnings
    assert res.dataset["test_psi"]["std_rad"] < 0.01
    # and the same data moving in its test part is not
    moving_run = run_benchmark(long_dataset(), RunConfig(models=CLASSICAL, split="time", **FAST))
    assert not codes(moving_run, "static_test")


def test_a_mostly_missing_stream_is_flagged():
    sessions = []
    for i in range(12):
        s = moving(1801, i)
        vis = s.psi_vis.copy()
        vis[np.random.default_rng(100 + i).random(vis.size) < 0.6] = np.nan
        vis[0] = s.psi[0]
        sessions.append(Session(t=s.t, psi=s.psi, psi_vis=vis, object=s.object, name=s.name))
    res = run_benchmark(Dataset("gappy", FPS, tuple(sessions)), RunConfig(models=CLASSICAL, **FAST))
    (w,) = codes(res, "stream_mostly_missing")
    assert w["subject"] == "vis"
    assert res.streams["accuracy"]["vis"]["missing_fraction"] == pytest.approx(0.6, abs=0.03)


class Offset(BasePredictor):
    """The last observation plus a constant: far worse than persistence."""

    def __init__(self, lookahead: int, offset: float) -> None:
        self.lookahead, self.offset, self.name = lookahead, offset, "Offset"
        self._last = np.nan

    def _reset(self) -> None:
        self._last = np.nan

    def _step(self, z) -> float:
        if z == z:
            self._last = float(z)
        return self._last + self.offset


OFFSET = ModelSpec("Offset", "vis", ("vis",), Family.CLASSICAL, 1, lambda m, ctx: Offset(m, 0.5))


def test_a_model_far_worse_than_persistence_is_named():
    config = RunConfig(models=("Persistence/vis", "Offset/vis"), **FAST)
    res = run_benchmark(long_dataset(), config, extra_specs=[OFFSET])
    (w,) = codes(res, "skill_below_minus_one")
    assert w["subject"] == "Offset/vis"
    skill = next(
        r["skill"] for r in res.rows if r["model"] == "Offset" and r["lookahead"] == 1 and r["object"] == "all"
    )
    assert skill < -1 and f"{skill:.2f}" in w["message"]


def test_a_fold_that_decides_the_pooled_error_is_flagged():
    # one session: slow everywhere but in the last fold's block, where ψ turns fast
    n = 900
    t = np.arange(n) / FPS
    psi = 0.2 * np.sin(0.5 * t)
    fast = t >= t[750]
    psi[fast] += 0.8 * np.sin(9.0 * (t[fast] - t[750]))
    vis = psi + np.random.default_rng(0).normal(0, 0.002, n)
    ds = Dataset("burst", FPS, (Session(t=t, psi=psi, psi_vis=vis, object="cuboid", name="burst"),))
    res = run_benchmark(ds, RunConfig(models=CLASSICAL, split="cv", folds=5, **FAST))
    ws = codes(res, "fold_dominates")
    assert [w["subject"] for w in ws] == ["fold 5"], res.warnings
    per_fold = res.sections["folds"]["per_fold"]
    mse = [f["mse"]["1"]["Persistence/vis"] for f in per_fold]
    assert max(mse) == mse[-1] and mse[-1] > 10 * min(mse)


def test_a_test_part_beyond_the_training_range_is_flagged():
    # ψ keeps turning one way (an unwrapped spin): much of the last tenth lies beyond every training ψ
    sessions = []
    for i in range(12):
        s = moving(1801, i)
        psi = s.psi + 0.2 * s.t
        sessions.append(Session(t=s.t, psi=psi, psi_vis=psi + (s.psi_vis - s.psi), object=s.object, name=s.name))
    res = run_benchmark(Dataset("spin", FPS, tuple(sessions)), RunConfig(models=CLASSICAL, split="time", **FAST))
    (w,) = codes(res, "test_outside_training_range")
    # by hand: time split with the gap W + max m = 20 + 3; scored targets at m = 3 are the test
    # part's frames from its (W - 1 + 3)-th on
    n, gap, W, m = 1801, 23, 20, 3
    usable = n - 2 * gap
    n_test = n_val = usable // 10
    n_train = usable - n_val - n_test
    outside = total = 0
    for s in sessions:
        hi = s.psi[:n_train].max()
        targets = s.psi[n - n_test + W - 1 + m :]
        outside += int(np.sum(targets > hi))
        total += targets.size
    assert res.dataset["test_psi"]["frames"] == total
    assert res.dataset["test_psi"]["outside_train_fraction"] == pytest.approx(outside / total)
    assert outside / total > 0.5 and f"{100 * outside / total:.0f} %" in w["message"]
    clean = run_benchmark(long_dataset(), RunConfig(models=CLASSICAL, split="time", **FAST))
    assert clean.dataset["test_psi"]["outside_train_fraction"] < 0.1
