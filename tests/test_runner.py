"""The benchmark runner on a small hand-made dataset: same samples for every model, skill of
persistence 0, nothing of a --test dataset used for fitting, the report files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from estimators import BasePredictor, Persistence
from evaluation import Dataset, Session
from evaluation.registry import Family, ModelSpec
from evaluation.report import write_report
from evaluation.runner import ROW_FIELDS, RunConfig, run_benchmark


def make_dataset(name: str = "tiny", n_sessions: int = 4, seed: int = 0, n: int = 600) -> Dataset:
    rng = np.random.default_rng(seed)
    sessions = []
    for i in range(n_sessions):
        t = np.arange(n) / 30.0
        goals = np.repeat(rng.uniform(-0.8, 0.8, n // 60 + 1), 60)[:n]
        psi = np.convolve(goals, np.ones(15) / 15, mode="same")
        vis = psi + rng.normal(0, 0.01, n)
        vis[rng.random(n) < 0.05] = np.nan
        q = 0.6 + 0.3 * np.outer(psi, rng.uniform(-1, 1, 16)) + rng.normal(0, 0.01, (n, 16))
        sessions.append(
            Session(
                t=t,
                psi=psi,
                psi_vis=vis,
                q_arh=np.clip(q, 0.27, 1.1),
                object=("cuboid", "sphere")[i % 2],
                name=f"{name}{i}",
                meta={"delay_ms": 90.0},
            )
        )
    return Dataset(name, 30.0, tuple(sessions))


FAST = dict(preset="quick", lookaheads=(1, 2), bootstrap_reps=60, timing_steps=100, split="time")
CLASSICAL = ("Persistence", "KalmanCV", "IMM", "IMMFusion")


class Spy(BasePredictor):
    """Persistence that records the sessions it was fitted on."""

    seen: list[str] = []

    def __init__(self, lookahead: int) -> None:
        self.lookahead = lookahead
        self.name = "Spy"
        self._inner = Persistence(lookahead)

    def _fit(self, train, val) -> None:
        Spy.seen += [s.name for s in train] + [s.name for s in (val or [])]

    def _reset(self) -> None:
        self._inner.reset()

    def _step(self, z) -> float:
        return self._inner.step(z)


SPY = ModelSpec("Spy", "vis", ("vis",), Family.CLASSICAL, 1, lambda m, ctx: Spy(m))


@pytest.fixture(scope="module")
def results():
    return run_benchmark(make_dataset(), RunConfig(models=CLASSICAL, **FAST))


def test_every_model_is_scored_on_the_same_samples(results) -> None:
    for m in (1, 2, 3):  # 3 = ceil(90 ms at 30 fps), added by the delay analysis
        for obj in ("all", "cuboid", "sphere"):
            ns = {r["n"] for r in results.rows if r["lookahead"] == m and r["object"] == obj}
            assert len(ns) == 1 and ns.pop() > 50


def test_persistence_has_zero_skill_and_rows_are_complete(results) -> None:
    pers = [r for r in results.rows if r["model"] == "Persistence"]
    assert pers and all(r["skill"] == 0.0 for r in pers)
    for r in results.rows:
        assert set(ROW_FIELDS) <= set(r)
        assert r["mse_lo"] <= r["mse"] <= r["mse_hi"]
        assert r["mse_norm"] == pytest.approx(r["mse"] / results.dataset["psi_train_range"] ** 2)
    assert results.window == 20
    assert results.config["lookaheads_run"] == [1, 2, 3]
    # the IMM beats persistence on this move-and-hold data
    imm = next(r for r in results.table(1) if r["model"] == "IMM" and r["stream"] == "vis")
    assert imm["skill"] > 0.2


def test_statistics_and_delay(results) -> None:
    st = results.statistics["1"]
    assert st["best"] in st["mcs"]["included"]
    assert results.delay["entries"][0]["lookahead"] == 3
    assert results.delay["source"] == "recorded in the test sessions"


def test_test_dataset_is_never_used_for_fitting() -> None:
    Spy.seen = []
    other = make_dataset("other", n_sessions=2, seed=5)
    res = run_benchmark(
        make_dataset(),
        RunConfig(models=("Spy", "Persistence"), **FAST),
        test_dataset=other,
        extra_specs=[SPY],
    )
    assert Spy.seen and not any(name.startswith("other") for name in Spy.seen)
    assert res.dataset["test_dataset"] == "other"
    assert {r["n"] for r in res.rows if r["object"] == "all" and r["lookahead"] == 1}


def test_unknown_model_names_are_refused() -> None:
    with pytest.raises(ValueError, match="valid"):
        run_benchmark(make_dataset(), RunConfig(models=("NoSuchModel",), **FAST))


def test_config_is_validated() -> None:
    with pytest.raises(ValueError, match="preset"):
        RunConfig(preset="fast")
    with pytest.raises(ValueError, match="lookaheads"):
        RunConfig(lookaheads=(0,))


def test_report_files_and_escaping(results, tmp_path: Path) -> None:
    out = write_report(results, tmp_path / "report")
    for f in ("index.html", "report.md", "results.json", "results.csv"):
        assert (out / f).is_file()
    assert list((out / "figures").glob("*.png"))
    doc = json.loads((out / "results.json").read_text())
    assert doc["version"] == "1" and doc["window"] == 20 and doc["rows"]
    with pytest.raises(FileExistsError, match="force"):
        write_report(results, out)
    write_report(results, out, force=True)


def test_html_escapes_names_from_the_dataset(tmp_path: Path) -> None:
    ds = make_dataset("<script>alert(1)</script>", n_sessions=2)
    res = run_benchmark(ds, RunConfig(models=("Persistence",), **FAST))
    html = (write_report(res, tmp_path / "r") / "index.html").read_text()
    assert "<script>alert(1)</script>" not in html
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in html


class LateNaN(BasePredictor):
    """Persistence, but NaN throughout every session after the first one it is run on."""

    def __init__(self, lookahead: int) -> None:
        self.lookahead, self.name = lookahead, "LateNaN"
        self._inner, self._first = Persistence(lookahead), None

    def _reset(self) -> None:
        self._inner.reset()

    def _predict_series(self, series):
        self._first = self._first or series.name
        out = self._inner.predict_series(series)
        return out if series.name == self._first else np.full_like(out, np.nan)

    def _step(self, z) -> float:
        return self._inner.step(z)


def test_a_model_skipped_for_nan_in_a_later_session_leaves_no_row_and_no_trace() -> None:
    spec = ModelSpec("LateNaN", "vis", ("vis",), Family.CLASSICAL, 1, lambda m, ctx: LateNaN(m))
    res = run_benchmark(make_dataset(), RunConfig(models=("Persistence", "LateNaN"), **FAST), extra_specs=[spec])
    assert not [r for r in res.rows if r["model"] == "LateNaN"]
    assert any(s["model"] == "LateNaN" and "non-finite" in s["reason"] for s in res.skipped)
    assert all("Persistence/vis" in tr["models"] for tr in res.traces.values())
    assert all("LateNaN/vis" not in tr["models"] for tr in res.traces.values())  # the figure draws scored models only


def _without_delay(ds: Dataset) -> Dataset:
    return Dataset(ds.name, ds.fps, tuple(Session(t=s.t, psi=s.psi, psi_vis=s.psi_vis, object=s.object,
                                                  name=s.name) for s in ds.sessions))  # fmt: skip


def test_delays_from_the_option_else_recorded_else_the_papers_range() -> None:
    quick = dict(FAST, models=("Persistence",))
    opt = run_benchmark(make_dataset(), RunConfig(delay_ms=(50.0, 120.0), **quick))
    assert opt.delay["source"] == "--delay-ms"  # over the 90 ms the sessions record
    # m = ceil(D · 30 fps): 50 ms -> 2 frames, 120 ms -> 4 frames
    assert [(e["lookahead"], e["delays_ms"]) for e in opt.delay["entries"]] == [(2, [50.0]), (4, [120.0])]
    assert opt.config["lookaheads_run"] == [1, 2, 4]
    none = run_benchmark(_without_delay(make_dataset()), RunConfig(**quick))
    assert none.delay["source"].startswith("the paper's range")
    # 76.25 ms and 100 ms at 30 fps are both 3 frames ahead (2.2875 and 3.0, rounded up)
    assert [(e["lookahead"], e["delays_ms"]) for e in none.delay["entries"]] == [(3, [76.25, 100.0])]


def test_a_constant_training_reference_normalises_by_one() -> None:
    ds = make_dataset()
    flat = []
    for s in ds.sessions:
        psi = s.psi.copy()
        psi[: int(0.8 * len(psi))] = 0.3  # the training part (the first 80 %) holds still
        flat.append(Session(t=s.t, psi=psi, psi_vis=s.psi_vis, object=s.object, name=s.name, meta=s.meta))
    res = run_benchmark(Dataset("flat", ds.fps, tuple(flat)), RunConfig(**dict(FAST, models=("Persistence",))))
    assert res.dataset["psi_train_range"] == 1.0  # a zero range would divide by zero
    r = res.table(1)[0]
    assert r["mse_norm"] == r["mse"] and r["mae_norm"] == r["mae"]
