"""A run scored at each frame's delay (``--rtt-trace`` / ``--rtt-model``; issue 17).

The promise of item 3: with a constant trace whose delay is a whole number m of frames, the
delay-trace numbers are the fixed-lookahead numbers at m, exactly — the same targets, the same
sample set, the same predictions, for a filter, persistence, the fixed-m encoder (used at its
trained m) and the multi-horizon encoder; and the fixed-m rows of such a run equal those of a run
without a trace. Then the command line: the trace read and its fit printed before anything runs,
bad traces a one-line exit 2 naming file and row, the section in results.json.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from evaluation import save_dataset
from evaluation.cli import main
from evaluation.delay import RTTModel
from evaluation.runner import RunConfig, run_benchmark, without_timing
from tests.test_runner import FAST, make_dataset

MODELS = ("Persistence/vis", "KalmanCV/vis", "IMM/vis", "Encoder/vis", "EncoderMH/vis")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A run with a constant 100-ms trace (3 frames at 30 fps) and the same run without one."""
    f = tmp_path_factory.mktemp("trace") / "const.csv"
    f.write_text("time_s,rtt_ms\n" + "".join(f"{0.2 * i:.1f},100\n" for i in range(50)))
    ds = make_dataset(n=900)
    cfg = RunConfig(models=MODELS, **FAST)
    with_trace = run_benchmark(ds, replace(cfg, rtt_trace=str(f)))
    plain = run_benchmark(ds, cfg)
    return with_trace, plain


def _row(results, key, m):
    return next(
        r for r in results.rows
        if r["object"] == "all" and r["lookahead"] == m and f"{r['model']}/{r['stream']}" == key
    )  # fmt: skip


def test_a_constant_trace_reproduces_the_fixed_m_numbers_exactly(runs) -> None:
    res, _ = runs
    dt = res.sections["delay_trace"]
    assert dt["quantiles_ms"] == {"p50": 100.0, "p90": 100.0, "p95": 100.0, "p99": 100.0}
    keys = {f"{r['model']}/{r['stream']}" for r in dt["models"]}
    assert keys == set(MODELS)
    for r in dt["models"]:
        key = f"{r['model']}/{r['stream']}"
        row = _row(res, key, 3)
        o = r["overall"]
        assert o["n"] == row["n"] == dt["frames"]
        assert o["mse"] == row["mse"], key  # exactly: the same errors on the same samples
        assert o["mse_lo"] == row["mse_lo"] and o["mse_hi"] == row["mse_hi"], key
        assert o["rmse_deg"] == row["rmse_deg"], key
        if math.isnan(row["coverage95"]):
            assert math.isnan(o["coverage95"]), key
        else:
            assert o["coverage95"] == row["coverage95"], key
        assert r["bins"][0]["mse"] == row["mse"] and r["bins"][1:] == [None, None, None]
    how = {f"{r['model']}/{r['stream']}": r["how"] for r in dt["models"]}
    assert how["Encoder/vis"] == "nearest" and how["EncoderMH/vis"] == "horizon" and how["IMM/vis"] == "horizon"
    enc = next(r for r in dt["models"] if r["model"] == "Encoder")
    assert enc["trained"] == dt["trained_lookaheads"] == [1, 3]
    mh = next(r for r in dt["models"] if r["model"] == "EncoderMH")
    assert mh["clamped"] == 0 and mh["max_lookahead"] == 3  # max(lookaheads), the p99's m is 3
    best = min(dt["models"], key=lambda r: r["overall"]["mse"])
    assert dt["verdict"]["overall"] == f"{best['model']}/{best['stream']}" == res.statistics["3"]["best"]
    assert [e["lookahead"] for e in dt["verdict"]["fixed_m"]] == [3, 3]


def test_the_fixed_m_rows_do_not_change_with_a_trace(runs) -> None:
    res, plain = runs
    a, b = without_timing(res.to_dict()), without_timing(plain.to_dict())
    # the multi-horizon encoder, named, runs without a trace too (M = the largest m, here also the
    # trace's p99 m); every row and statistic is the same, the trace adds its section
    assert a["rows"] == b["rows"] and a["statistics"] == b["statistics"]
    assert {r["lookahead"] for r in a["rows"] if r["model"] == "EncoderMH"} == {1, 2, 3}  # trained once, every m
    assert "delay_trace" in a and "delay_trace" not in b  # (results.json holds the sections at the top)
    same = set(a) - {"delay_trace", "config", "delay", "executor", "warnings"}
    assert same == set(b) - {"config", "delay", "executor", "warnings"}
    assert {k: a[k] for k in same} == {k: b[k] for k in same}
    # the warnings: those of the fixed-m run, and only the delay section's besides
    delay_subjects = ("delay bin", "at each frame's delay")
    ours = [w for w in a["warnings"] if w["code"] not in ("delay_bin_thin", "horizon_beyond_training")
            and not w["subject"].startswith(delay_subjects)]  # fmt: skip
    assert ours == b["warnings"]
    # the fixed-m delay analysis is at the trace's p50 and p95 (100 ms) instead of the recorded 90 ms
    assert a["delay"]["source"] == "the RTT trace's p50 and p95" and a["delay"]["entries"][0]["lookahead"] == 3


def test_a_varying_trace_scores_every_model_on_the_same_frames_by_bin() -> None:
    ds = make_dataset(n=900)
    model = "lognormal:shift=30,median=60,sigma=0.4,p_spike=0.05,spike_median=500,burst=0.6"
    res = run_benchmark(ds, RunConfig(models=MODELS[:3], rtt_model=model, **FAST))
    dt = res.sections["delay_trace"]
    q = RTTModel.from_string(model).quantile(np.array([0.5, 0.9, 0.99]))
    assert [dt["quantiles_ms"][k] for k in ("p50", "p90", "p99")] == pytest.approx(q, rel=1e-12)
    ns = [b["n"] for b in dt["bins"]]
    assert sum(ns) == dt["frames"] and all(n > 0 for n in ns[:3])
    for r in dt["models"]:
        assert r["overall"]["n"] == dt["frames"]
        assert [None if b is None else b["n"] for b in r["bins"]] == [n or None for n in ns]
    # persistence's error grows with the delay: the furthest bin with frames is its worst
    pers = next(r for r in dt["models"] if r["model"] == "Persistence")
    rm = [b["rmse_deg"] for b in pers["bins"] if b]
    assert rm[-1] == max(rm) > rm[0]
    if pers["bins"][-1] is None:  # (a short test part may meet no spike)
        assert math.isnan(pers["spike_cost_deg"])
    else:
        assert pers["spike_cost_deg"] == pers["bins"][-1]["rmse_deg"] - pers["bins"][0]["rmse_deg"] > 0
    assert res.config["rtt_model"] == model and dt["source"]["model"] == RTTModel.from_string(model).describe()


# -- the command line ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("ds") / "tiny"
    save_dataset(make_dataset(n=900), d)
    return d


def test_evaluate_with_a_trace_prints_its_fit_and_writes_the_section(dataset_dir, tmp_path, capsys) -> None:
    rng = np.random.default_rng(1)
    rtt = 40 + rng.lognormal(np.log(50), 0.3, 600)
    rtt[rng.random(600) < 0.03] = 900.0
    f = tmp_path / "ping.csv"
    f.write_text("t,rtt_ms\n" + "".join(f"{0.1 * i:.1f},{v:.1f}\n" for i, v in enumerate(rtt)))
    out = tmp_path / "rep"
    code = main(["evaluate", str(dataset_dir), "--out", str(out), "--preset", "quick", "--split", "time",
                 "--models", "Persistence/vis,KalmanCV/vis", "--lookahead", "1", "--rtt-trace", str(f),
                 "--error-threshold-deg", "2", "--quiet"])  # fmt: skip
    printed = capsys.readouterr().out
    assert code == 0
    assert f"RTT trace {f}: 600 RTTs" in printed
    fitted = next(line for line in printed.splitlines() if "fitted: " in line).split("fitted: ", 1)[1]
    RTTModel.from_string(fitted)  # the printed fit can be given back as --rtt-model
    doc = json.loads((out / "results.json").read_text())
    dt = doc["delay_trace"]  # (results.json holds the sections at the top)
    assert dt["source"]["file"] == str(f) and dt["source"]["fitted"] == fitted
    assert dt["threshold_deg"] == 2.0 and doc["config"]["rtt_trace"] == str(f)
    assert {f"{r['model']}/{r['stream']}" for r in dt["models"]} == {"Persistence/vis", "KalmanCV/vis"}


BAD = [
    ("empty.csv", "", "empty"),
    ("negative.csv", "t,rtt_ms\n0,80\n0.1,-5\n", "line 3"),
    ("nan.csv", "t,rtt_ms\n0,80\n0.1,nan\n0.2,81\n", "line 3"),
    ("absurd.csv", "t,rtt_ms\n0,80\n0.1,75000\n", "line 3"),
    ("backwards.csv", "t,rtt_ms\n0,80\n0.2,81\n0.1,82\n", "line 4"),
    ("words.txt", "no numbers here\nat all\n", "words.txt"),
]


@pytest.mark.parametrize("name, text, where", BAD, ids=[b[0] for b in BAD])
@pytest.mark.parametrize("command", ["run", "evaluate"])
def test_a_bad_trace_is_one_line_exit_2_naming_file_and_row(
    command, name, text, where, dataset_dir, tmp_path, capsys
) -> None:
    f = tmp_path / name
    f.write_text(text)
    args = [command] + ([str(dataset_dir)] if command == "evaluate" else [])
    code = main(args + ["--out", str(tmp_path / "rep"), "--preset", "quick", "--rtt-trace", str(f)])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and err.startswith("teleop-intent: error: --rtt-trace: ")
    assert str(f) in err and where in err
    assert not (tmp_path / "rep").exists()  # said before anything was written or simulated


@pytest.mark.parametrize(
    "extra, words",
    [
        (["--rtt-trace", "T", "--rtt-model", "lognormal:median=80,sigma=0.3"], "give one of them"),
        (["--rtt-model", "lognormal:median=80,sigmaa=0.3"], "sigmaa"),
        (["--rtt-trace", "T", "--rtt-share", "0"], "rtt_share"),
        (["--rtt-trace", "T", "--rtt-align", "wallclock"], "absolute"),
        (["--rtt-trace", "MISSING"], "MISSING"),
        (["--rtt-column", "rtt"], "rtt_trace"),
    ],
)
def test_bad_delay_options_exit_2(extra, words, tmp_path, capsys) -> None:
    f = tmp_path / "t.csv"
    f.write_text("t,rtt_ms\n0,80\n0.1,82\n")
    extra = [str(f) if a == "T" else str(tmp_path / "nope.csv") if a == "MISSING" else a for a in extra]
    words = str(tmp_path / "nope.csv") if words == "MISSING" else words
    code = main(["run", "--out", str(tmp_path / "rep"), "--preset", "quick"] + extra)
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and words in err, err
    assert not (tmp_path / "rep").exists()


def test_the_multi_horizon_encoder_joins_a_default_run_only_at_each_frames_delay() -> None:
    from evaluation.registry import default_specs
    from evaluation.runner import _selected

    plain, _ = default_specs({"preset": "quick", "max_lookahead": 10})
    trace, _ = default_specs({"preset": "quick", "max_lookahead": 10, "per_frame_delay": True})
    mh = {"EncoderMH/vis", "EncoderMH/kin"}
    assert not mh & {s.key for s in _selected(plain, ())}  # a run without a trace: as before
    assert mh <= {s.key for s in _selected(trace, ())}
    assert {s.key for s in _selected(plain, ("EncoderMH/vis",))} == {"EncoderMH/vis"}  # named, it runs
    built = next(s for s in trace if s.key == "EncoderMH/vis").build(3, {"fps": 30.0})
    assert built.max_lookahead == 10 and built.lookahead == 3 and built.fps == 30.0
