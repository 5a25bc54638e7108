"""Warnings where a number means little (evaluation.diagnostics): each one raised by a document
built to trigger it, with its exact code and subject, and none on a document like a healthy
default run. Documents are built by hand; thresholds are crossed by hand-chosen numbers on
either side."""

from __future__ import annotations

import copy
import json
import math

import pytest

from evaluation.diagnostics import CODES, diagnose

# model key -> MSE (rad²) and skill at every lookahead of the clean document; Encoder/kin is far
# worse than the best but outside the model confidence set, as it should be
MSE = {
    "Persistence/vis": 4.0e-4,
    "KalmanCV/vis": 1.5e-4,
    "IMM/vis": 1.0e-4,
    "Encoder/vis": 1.2e-4,
    "Encoder/kin": 5.0e-3,
}
LEARNED = ("Encoder/vis", "Encoder/kin")
MS = (1, 3)


def _row(key: str, m: int, obj: str = "all", *, mse: float | None = None, skill: float | None = None, n=5000):
    model, stream = key.split("/")
    mse = MSE[key] if mse is None else mse
    return {
        "model": model, "stream": stream, "family": "learned" if key in LEARNED else "classical",
        "object": obj, "lookahead": m, "mse": mse, "rmse_deg": math.degrees(math.sqrt(mse)), "n": n,
        "skill": 1 - mse / MSE["Persistence/vis"] if skill is None else skill,
        "mse_lo": 0.9 * mse, "mse_hi": 1.1 * mse,
    }  # fmt: skip


def clean_doc() -> dict:
    """Like a healthy default run: 5000 scored samples, 60 blocks, skills near 0.6, converged
    trainings that beat persistence, ψ moving much more than the noise, four balanced folds."""
    # skill is against persistence on the model's own stream: Encoder/kin's (0.3) against a
    # Persistence/kin that this document leaves out
    rows = [_row(k, m, skill=0.3 if k == "Encoder/kin" else None) for m in MS for k in MSE]
    rows.append(_row("Encoder/kin", 1, "cuboid", skill=-3.0, n=1200))  # a per-object row: not "all"
    stats = {
        str(m): {
            "n": 5000,
            "mcs": {
                "included": ["IMM/vis", "Encoder/vis", "KalmanCV/vis"],  # within 1.5x of the best
                "excluded": ["Persistence/vis", "Encoder/kin"],
                "pvalues": {k: 0.5 for k in MSE},
                "size": 0.05,
            },
            "best": "IMM/vis",
            "blocks": 60,
            "block_length": 80,
        }
        for m in MS
    }
    summary = {
        "steps": 3000, "epochs": 20, "stop_reason": "early_stopping", "best_step": 2100,
        "best_val_loss": 0.001, "converged": True, "val_mse": 1.0e-4, "val_mse_persistence": 2.0e-4,
    }  # fmt: skip
    folds = {
        "k": 4,
        "per_fold": [
            {
                "fold": i,
                "n": {str(m): 1250 for m in MS},
                "mse": {str(m): {k: v * (0.9 + 0.05 * i) for k, v in MSE.items()} for m in MS},
            }
            for i in range(4)
        ],
    }
    return {
        "version": "1",
        "dataset": {"fps": 30.0, "test_psi": {"range_rad": 1.2, "std_rad": 0.3, "frames": 5200}},
        "rows": rows,
        "statistics": stats,
        "streams": {
            "available": ["vis", "kin"],
            "used": ["vis", "kin"],
            "accuracy": {
                "vis": {"rmse_deg": 0.8, "missing_fraction": 0.1},
                "kin": {"rmse_deg": 2.5, "missing_fraction": 0.0},
            },
        },
        "training": {k: {str(m): dict(summary) for m in MS} for k in LEARNED},
        "folds": folds,
    }


def codes(doc) -> list[tuple[str, str]]:
    return [(w["code"], w["subject"]) for w in diagnose(doc)]


def only(doc, code: str) -> list[dict]:
    found = diagnose(doc)
    assert {w["code"] for w in found} <= {code}, found
    return found


def _set_row(doc, key: str, m: int, **values) -> None:
    for r in doc["rows"]:
        if f"{r['model']}/{r['stream']}" == key and r["lookahead"] == m and r["object"] == "all":
            r.update(values)


# -- the clean run -------------------------------------------------------------------------------
def test_a_healthy_run_gets_no_warning() -> None:
    assert diagnose(clean_doc()) == []


def test_missing_sections_and_values_are_tolerated() -> None:
    assert diagnose({}) == []
    doc = clean_doc()
    for key in ("training", "folds", "statistics"):
        doc.pop(key)
    doc["dataset"].pop("test_psi")
    assert diagnose(doc) == []
    doc = clean_doc()
    doc["training"]["Encoder/vis"]["1"] = {"val_mse": None, "val_mse_persistence": math.nan}
    doc["streams"]["accuracy"]["vis"] = {"rmse_deg": None}
    doc["statistics"]["1"] = {}
    assert diagnose(doc) == []


def test_a_json_round_trip_gives_the_same_warnings() -> None:
    doc = clean_doc()
    doc["streams"]["accuracy"]["kin"]["missing_fraction"] = 0.9
    _set_row(doc, "Encoder/kin", 3, skill=-4.0)
    assert diagnose(json.loads(json.dumps(doc))) == diagnose(doc) != []


def test_a_warning_is_code_subject_and_one_sentence() -> None:
    doc = clean_doc()
    doc["streams"]["accuracy"]["vis"]["missing_fraction"] = 0.75
    (w,) = diagnose(doc)
    assert set(w) == {"code", "subject", "message"}
    assert w["message"].endswith(".") and w["message"].count(". ") == 0 and "75%" in w["message"]


# -- too_few_test_samples ------------------------------------------------------------------------
@pytest.mark.parametrize(("n", "warned"), [(999, True), (1000, False)])
def test_too_few_test_samples(n: int, warned: bool) -> None:
    doc = clean_doc()
    doc["statistics"]["3"]["n"] = n
    found = diagnose(doc)
    if warned:
        assert codes(doc) == [("too_few_test_samples", "test")]
        assert f"{n} at m = 3" in found[0]["message"] and "1000" in found[0]["message"]
    else:
        assert found == []


def test_too_few_test_samples_falls_back_on_the_rows_count() -> None:
    doc = clean_doc()
    for st in doc["statistics"].values():
        st.pop("n")
    for r in doc["rows"]:
        if r["lookahead"] == 1:
            r["n"] = 640
    (w,) = only(doc, "too_few_test_samples")
    assert "640 at m = 1" in w["message"] and "m = 3" not in w["message"]


# -- static_test ---------------------------------------------------------------------------------
# the best stream (vis) has 0.8 deg RMSE = 0.8 · π / 180 = 0.013963 rad
@pytest.mark.parametrize(("std", "warned"), [(0.0139, True), (0.0140, False)])
def test_static_test_against_the_best_streams_noise(std: float, warned: bool) -> None:
    doc = clean_doc()
    doc["dataset"]["test_psi"].update(std_rad=std, range_rad=0.05)
    found = diagnose(doc)
    if warned:
        assert codes(doc) == [("static_test", "test")]
        assert "vis" in found[0]["message"] and "0.8 deg" in found[0]["message"]
    else:
        assert found == []


def test_static_test_uses_the_best_stream_not_the_worst() -> None:
    # 0.02 rad = 1.15 deg: above vis's 0.8 deg noise, below kin's 2.5 deg: not static
    doc = clean_doc()
    doc["dataset"]["test_psi"]["std_rad"] = 0.02
    assert diagnose(doc) == []


def test_static_test_counts_only_the_streams_the_run_used() -> None:
    # an fk stream with 0.1 deg noise was available but no model used it: the noise is still
    # vis's 0.8 deg, and 0.01 rad = 0.57 deg is below it
    doc = clean_doc()
    doc["streams"]["accuracy"] = {"fk": {"rmse_deg": 0.1, "missing_fraction": 0.0}, **doc["streams"]["accuracy"]}
    doc["dataset"]["test_psi"]["std_rad"] = 0.01
    (w,) = only(doc, "static_test")
    assert "best stream, vis" in w["message"]


def test_a_constant_test_psi_is_static_even_without_noise() -> None:
    doc = clean_doc()
    doc["dataset"]["test_psi"].update(std_rad=0.0, range_rad=0.0)
    for k in ("vis", "kin"):
        doc["streams"]["accuracy"][k]["rmse_deg"] = 0.0
    assert codes(doc) == [("static_test", "test")]


# -- test_outside_training_range -------------------------------------------------------------------
@pytest.mark.parametrize(("frac", "warned"), [(0.11, True), (0.10, False), (None, False)])
def test_test_targets_outside_the_training_range(frac, warned: bool) -> None:
    doc = clean_doc()
    doc["dataset"]["test_psi"]["outside_train_fraction"] = frac
    found = diagnose(doc)
    if warned:
        assert codes(doc) == [("test_outside_training_range", "test")]
        assert "11 %" in found[0]["message"] and "Encoder/kin, Encoder/vis" in found[0]["message"]
    else:
        assert found == []


# -- mcs_without_power ---------------------------------------------------------------------------
@pytest.mark.parametrize(("ratio", "warned"), [(20.0, True), (9.9, False)])
def test_mcs_keeping_a_model_ten_times_worse_than_the_best(ratio: float, warned: bool) -> None:
    doc = clean_doc()
    _set_row(doc, "Encoder/kin", 3, mse=ratio * MSE["IMM/vis"])
    doc["statistics"]["3"]["mcs"]["included"].append("Encoder/kin")
    found = diagnose(doc)
    if warned:
        assert codes(doc) == [("mcs_without_power", "test")]
        msg = found[0]["message"]
        assert "m = 3" in msg and "Encoder/kin (20x)" in msg and "IMM/vis" in msg
        assert "60 independent blocks of 80 frames" in msg
    else:
        assert found == []


def test_mcs_excluding_the_far_model_is_fine() -> None:
    doc = clean_doc()  # Encoder/kin is 50x the best but excluded
    assert MSE["Encoder/kin"] / MSE["IMM/vis"] == pytest.approx(50.0)
    assert diagnose(doc) == []


@pytest.mark.parametrize(("blocks", "warned"), [(9, True), (10, False)])
def test_too_few_independent_blocks(blocks: int, warned: bool) -> None:
    doc = clean_doc()
    doc["statistics"]["1"].update(blocks=blocks, block_length=500)
    found = diagnose(doc)
    if warned:
        assert codes(doc) == [("mcs_without_power", "test")]
        assert "m = 1" in found[0]["message"] and "9 independent blocks of 500 frames" in found[0]["message"]
    else:
        assert found == []


def test_one_mcs_warning_per_lookahead_in_order() -> None:
    doc = clean_doc()
    for m in ("3", "1"):
        doc["statistics"][m]["blocks"] = 4
    found = diagnose(doc)
    assert codes(doc) == [("mcs_without_power", "test")] * 2
    assert found[0]["message"].startswith("At m = 1") and found[1]["message"].startswith("At m = 3")


# -- fold_dominates ------------------------------------------------------------------------------
def _hard_fold(doc, n2: int, factor: float) -> None:
    """Fold 2 holds n2 of the 5000 samples at every m, its errors ``factor`` times the others'."""
    rest = (5000 - n2) // 3
    for i, f in enumerate(doc["folds"]["per_fold"]):
        f["n"] = {str(m): n2 if i == 2 else rest for m in MS}
        f["mse"] = {str(m): {k: v * (factor if i == 2 else 1.0) for k, v in MSE.items()} for m in MS}


def test_a_small_fold_holding_most_of_the_error_is_named_once() -> None:
    # n = 1500, 1500, 500, 1500; fold 2's MSE 10x: its squared error 500·10 / (4500 + 5000) = 52.6 %
    # of the pooled error with 10 % of the samples (< 1.5 / 4 = 37.5 %), for every model and m
    doc = clean_doc()
    _hard_fold(doc, 500, 10.0)
    found = diagnose(doc)
    assert codes(doc) == [("fold_dominates", "fold 2")]
    msg = found[0]["message"]
    assert "10% of the scored samples at m = 1" in msg and "53%" in msg
    assert "IMM/vis (the best model there)" in msg and "4 other models at m = 1, 3" in msg


def test_a_small_fold_under_half_of_the_error_is_fine() -> None:
    # fold 2's MSE 8x: 500·8 / (4500 + 4000) = 47 %
    doc = clean_doc()
    _hard_fold(doc, 500, 8.0)
    assert diagnose(doc) == []


@pytest.mark.parametrize(("n2", "warned"), [(1800, True), (1900, False)])
def test_a_fold_dominates_only_while_holding_few_samples(n2: int, warned: bool) -> None:
    # n2 / 5000 = 36 % (< 37.5 %) or 38 % (not); fold 2's MSE 5x gives it well over half the error
    doc = clean_doc()
    _hard_fold(doc, n2, 5.0)
    assert codes(doc) == ([("fold_dominates", "fold 2")] if warned else [])


def test_folds_name_the_model_it_concerns_when_not_the_best() -> None:
    # only Encoder/kin at m = 3 has a hard fold 1 (10 % of samples, 20x MSE: 500·20 / (4500 + 10000) = 69 %)
    doc = clean_doc()
    for i, f in enumerate(doc["folds"]["per_fold"]):
        f["n"] = {str(m): 500 if i == 1 else 1500 for m in MS}
        f["mse"] = {str(m): dict(MSE) for m in MS}
    doc["folds"]["per_fold"][1]["mse"]["3"]["Encoder/kin"] = 20 * MSE["Encoder/kin"]
    (w,) = only(doc, "fold_dominates")
    assert w["subject"] == "fold 1"
    assert "Encoder/kin" in w["message"] and "69%" in w["message"] and "best model" not in w["message"]
    assert "other model" not in w["message"]


# -- stream_mostly_missing -----------------------------------------------------------------------
@pytest.mark.parametrize(("frac", "warned"), [(0.6, True), (0.5, False)])
def test_stream_mostly_missing(frac: float, warned: bool) -> None:
    doc = clean_doc()
    doc["streams"]["accuracy"]["vis"]["missing_fraction"] = frac
    found = diagnose(doc)
    if warned:
        assert codes(doc) == [("stream_mostly_missing", "vis")]
        assert "60%" in found[0]["message"]
    else:
        assert found == []


# -- not_converged -------------------------------------------------------------------------------
def test_not_converged_when_the_flag_says_so() -> None:
    doc = clean_doc()
    for m in ("1", "3"):
        doc["training"]["Encoder/vis"][m].update(converged=False, stop_reason="max_steps", best_step=3000)
    (w,) = only(doc, "not_converged")
    assert w["subject"] == "Encoder/vis"
    assert "m = 1, 3" in w["message"] and "3000 steps" in w["message"] and "max_steps" in w["message"]


@pytest.mark.parametrize(
    ("reason", "best_step", "warned"),
    [("max_steps", 2990, True), ("epochs", 2990, True), ("max_steps", 1500, False), ("patience", 2990, False)],
)
def test_not_converged_inferred_from_the_budget_without_a_flag(reason: str, best_step: int, warned: bool) -> None:
    # without a flag: the budget ran out (step or epoch mode) with the best loss in the last 10 %
    # of the 3000 steps (from step 2700 on); early stopping on patience is convergence
    doc = clean_doc()
    s = doc["training"]["Encoder/kin"]["3"]
    s.pop("converged")
    s.update(stop_reason=reason, best_step=best_step)
    assert codes(doc) == ([("not_converged", "Encoder/kin")] if warned else [])


def test_an_explicit_converged_flag_wins_over_the_stop_reason() -> None:
    doc = clean_doc()
    doc["training"]["Encoder/kin"]["1"].update(stop_reason="max_steps", best_step=3000, converged=True)
    assert diagnose(doc) == []


def test_not_converged_in_one_fold_of_a_rolling_origin_run() -> None:
    doc = clean_doc()
    s = doc["training"]["Encoder/kin"]["1"]
    s["per_fold"] = [{"fold": i, **s, "converged": i != 2} for i in range(4)]
    (w,) = only(doc, "not_converged")
    assert w["subject"] == "Encoder/kin" and "m = 1 (in fold 2)" in w["message"]


# -- not_better_than_persistence -----------------------------------------------------------------
@pytest.mark.parametrize(("val", "warned"), [(2.0e-4, True), (1.99e-4, False)])
def test_not_better_than_persistence(val: float, warned: bool) -> None:
    doc = clean_doc()  # persistence's validation MSE is 2e-4
    for m in ("1", "3"):
        doc["training"]["Encoder/kin"][m]["val_mse"] = val
    found = diagnose(doc)
    if warned:
        assert codes(doc) == [("not_better_than_persistence", "Encoder/kin")]
        assert "0.0002 vs 0.0002 at m = 1" in found[0]["message"] and "m = 3" in found[0]["message"]
    else:
        assert found == []


def test_not_better_than_persistence_in_one_fold() -> None:
    doc = clean_doc()
    s = doc["training"]["Encoder/vis"]["3"]
    s["per_fold"] = [{"fold": i, **s} for i in range(3)]
    s["per_fold"][1]["val_mse"] = 5.0e-4  # persistence 2e-4
    (w,) = only(doc, "not_better_than_persistence")
    assert w["subject"] == "Encoder/vis" and "0.0005 vs 0.0002 at m = 3" in w["message"]


# -- skill_below_minus_one -----------------------------------------------------------------------
@pytest.mark.parametrize(("skill", "warned"), [(-1.01, True), (-1.0, False)])
def test_skill_below_minus_one_boundary(skill: float, warned: bool) -> None:
    doc = clean_doc()
    _set_row(doc, "KalmanCV/vis", 1, skill=skill)
    assert codes(doc) == ([("skill_below_minus_one", "KalmanCV/vis")] if warned else [])


def test_skill_below_minus_one_names_model_lookaheads_and_skills_once() -> None:
    doc = clean_doc()
    _set_row(doc, "KalmanCV/vis", 1, skill=-1.5)
    _set_row(doc, "KalmanCV/vis", 3, skill=-2.0)
    (w,) = only(doc, "skill_below_minus_one")
    assert w["subject"] == "KalmanCV/vis"
    # skill −2 is an MSE 1 − (−2) = 3 times persistence's
    assert "-1.50 at m = 1 and -2.00 at m = 3" in w["message"] and "3.0 times" in w["message"]


# -- order ---------------------------------------------------------------------------------------
def test_every_code_at_once_in_the_documented_order() -> None:
    doc = clean_doc()
    doc["statistics"]["1"]["n"] = 10
    doc["dataset"]["test_psi"]["std_rad"] = 0.001
    doc["statistics"]["3"]["blocks"] = 2
    _hard_fold(doc, 500, 10.0)
    doc["streams"]["accuracy"]["kin"]["missing_fraction"] = 0.9
    doc["streams"]["accuracy"]["vis"]["missing_fraction"] = 0.8
    doc["dataset"]["test_psi"]["outside_train_fraction"] = 0.5
    doc["training"]["Encoder/vis"]["1"]["converged"] = False
    doc["training"]["Encoder/kin"]["1"]["val_mse"] = 1.0
    _set_row(doc, "Encoder/kin", 1, skill=-9.0)
    _set_row(doc, "Encoder/vis", 3, skill=-2.0)
    assert codes(doc) == [
        ("too_few_test_samples", "test"),
        ("static_test", "test"),
        ("test_outside_training_range", "test"),
        ("mcs_without_power", "test"),
        ("fold_dominates", "fold 2"),
        ("stream_mostly_missing", "kin"),
        ("stream_mostly_missing", "vis"),
        ("not_converged", "Encoder/vis"),
        ("not_better_than_persistence", "Encoder/kin"),
        ("skill_below_minus_one", "Encoder/kin"),
        ("skill_below_minus_one", "Encoder/vis"),
    ]
    assert [c for c, _ in codes(doc)] == sorted((c for c, _ in codes(doc)), key=CODES.index)
    before = copy.deepcopy(doc)
    diagnose(doc)
    assert doc == before  # a pure function: the document is left as it was
