"""Deploying fitted predictors: the export folder, ``predict_session`` on a session, the CSV,
and the ``predict`` command round trip (export, predict, compare with the model in memory)."""

from __future__ import annotations

import copy
import csv
import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from estimators import IMMFusion, IMMPredictor, KalmanPredictor, MotionModel, Persistence, Series
from evaluation import Session, save_dataset
from evaluation.cli import main
from evaluation.deploy import (
    FrameRateWarning,
    export_predictors,
    find_exported,
    predict_session,
    read_export,
    write_predictions,
)
from models import EncoderPredictor, StackingEnsemble, preset_config

torch.set_num_threads(1)

FPS = 30.0


def make_session(seed: int, n: int, name: str, fps: float = FPS) -> Session:
    """A session with psi_vis and the kin and fk streams precomputed as extra arrays."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fps
    psi = 0.6 * np.sin(2 * np.pi * 0.3 * t + rng.uniform(0, 6)) + 0.2 * np.sin(2 * np.pi * 0.9 * t)
    vis = psi + rng.normal(0, 0.01, n)
    vis[rng.random(n) < 0.1] = np.nan
    kin = psi + 0.03 + rng.normal(0, 0.02, n)
    fk = 0.98 * psi + rng.normal(0, 0.015, n)
    return Session(t=t, psi=psi, psi_vis=vis, object="cuboid", name=name, extra={"psi_kin": kin, "psi_fk": fk})


def as_series(s: Session) -> Series:
    z = np.stack([s.psi_vis, s.extra["psi_kin"], s.extra["psi_fk"]], axis=1)  # (N, 3)
    return Series(s.t, z, ("vis", "kin", "fk"), s.psi, s.name, s.object)


TRAIN = [as_series(make_session(k, 300, f"train{k}")) for k in (1, 2)]
VAL = [as_series(make_session(3, 200, "val"))]
TEST = make_session(4, 150, "test")


@pytest.fixture(scope="module")
def fitted() -> dict[tuple[str, int], Any]:
    """A run's ``context["fitted"]``: filters at m = 1 and 3, an encoder and a stacking ensemble."""

    def fit(pred: Any, *cols: str) -> Any:
        return pred.fit([s.select(*cols) for s in TRAIN], [s.select(*cols) for s in VAL])

    out: dict[tuple[str, int], Any] = {
        ("Persistence/vis", 1): fit(Persistence(lookahead=1), "vis"),
        ("KalmanCV/vis", 1): fit(KalmanPredictor(MotionModel.CV, lookahead=1), "vis"),
        ("IMM/kin", 1): fit(IMMPredictor(lookahead=1), "kin"),
        ("IMMFusion/vis+fk", 1): fit(IMMFusion(lookahead=1), "vis", "fk"),
    }
    k3 = copy.deepcopy(out[("KalmanCV/vis", 1)])
    k3.lookahead = 3
    out[("KalmanCV/vis", 3)] = k3
    cfg = preset_config("quick", "encoder", seed=0, progress=False)
    out[("Encoder/vis", 1)] = fit(EncoderPredictor(window=10, lookahead=1, train_config=cfg), "vis")
    ens = StackingEnsemble(
        [(out[("Encoder/vis", 1)], "vis"), (out[("IMM/kin", 1)], "kin")], fit_bases=False, name="Stack"
    )
    out[("Stack/both", 1)] = fit(ens, "vis", "kin")
    return out


INPUTS = {"Persistence/vis": ("vis",), "KalmanCV/vis": ("vis",), "IMM/kin": ("kin",), "IMMFusion/vis+fk": ("vis", "fk"),
          "Encoder/vis": ("vis",), "Stack/both": ("vis", "kin")}  # fmt: skip
MSE = {("KalmanCV/vis", 3): 2.5e-4, ("Encoder/vis", 1): 1e-4, ("IMM/kin", 1): float("nan")}


@pytest.fixture(scope="module")
def export(fitted, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("export") / "models"
    export_predictors(fitted, out, {"fps": FPS, "mse": MSE, "dataset": "synthetic", "split": "time"})
    return out


def in_memory(pred: Any, key: str, s: Session = TEST) -> tuple[np.ndarray, np.ndarray]:
    series = as_series(s).select(*INPUTS[key])
    yhat = pred.predict_series(series)
    var = pred.trace(series).forecast_variance if hasattr(pred, "trace") else np.full(len(series), np.nan)
    return yhat, var


def read_csv(path: Path) -> tuple[list[str], list[str], np.ndarray]:
    lines = path.read_text(encoding="utf-8").splitlines()
    comments = [ln for ln in lines if ln.startswith("#")]
    rows = list(csv.reader(ln for ln in lines if not ln.startswith("#")))
    return comments, rows[0], np.array([[float(v) for v in r] for r in rows[1:]])


# == export ==========================================================================================
def test_the_export_holds_one_part_per_model_and_a_manifest_naming_each(fitted, export: Path) -> None:
    doc = json.loads((export / "manifest.json").read_text())
    assert doc["format"] == "teleop-intent-export/1" and doc["dataset"] == "synthetic"
    assert doc["run"] == {"split": "time"}
    entries = {(e["model"], e["lookahead"]): e for e in doc["models"]}
    assert set(entries) == set(fitted)
    for (key, m), e in entries.items():
        pred = fitted[(key, m)]
        assert e["name"] + "/" + e["stream"] == key and e["streams"] == list(INPUTS[key])
        assert e["fps"] == FPS and e["class"] == type(pred).__name__
        assert "/" not in e["file"] and "+" not in e["file"] and (export / e["file"]).exists()
        expected = MSE.get((key, m))
        assert e["test_mse"] == (expected if expected is not None and np.isfinite(expected) else None)
    assert entries[("KalmanCV/vis", 3)]["file"] == "KalmanCV_vis_m3.json"
    assert entries[("IMMFusion/vis+fk", 1)]["file"] == "IMMFusion_vis_fk_m1.json"
    assert entries[("Encoder/vis", 1)]["format"] == "teleop-intent-checkpoint/1"
    assert (export / "Encoder_vis_m1.safetensors").is_file()
    assert (export / entries[("Stack/both", 1)]["file"] / "manifest.json").is_file()
    assert [(e.model, e.lookahead) for e in read_export(export)] == [
        (e["model"], e["lookahead"]) for e in doc["models"]
    ]


def test_export_refuses_a_non_empty_folder_and_a_missing_frame_rate(fitted, export: Path, tmp_path: Path) -> None:
    with pytest.raises(FileExistsError):
        export_predictors(fitted, export, {"fps": FPS})
    with pytest.raises(ValueError, match="fps"):
        export_predictors(fitted, tmp_path / "x", {})
    with pytest.raises(ValueError, match="lookahead|predicts"):
        export_predictors({("KalmanCV/vis", 2): fitted[("KalmanCV/vis", 1)]}, tmp_path / "y", {"fps": FPS})


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda d: d["models"][0].update(file="../../etc/passwd"), "models[0].file"),
        (lambda d: d["models"][0].pop("streams"), "models[0].streams"),
        (lambda d: d["models"][0].update(lookahead="1"), "models[0].lookahead"),
        (lambda d: d["models"][0].update(fps=float("nan")), "models[0].fps"),
        (lambda d: d["models"][0].update(seed=3), "models[0].seed"),
        (lambda d: d.update(format="teleop-intent-export/0"), "format"),
        (lambda d: d.pop("versions"), "versions"),
    ],
)
def test_an_edited_export_manifest_is_refused_naming_the_key(export: Path, tmp_path: Path, edit, field: str) -> None:
    import shutil

    copy_ = tmp_path / "exp"
    shutil.copytree(export, copy_)
    doc = json.loads((copy_ / "manifest.json").read_text())
    edit(doc)
    (copy_ / "manifest.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError) as err:
        read_export(copy_)
    assert str(copy_ / "manifest.json") in str(err.value) and f": {field}" in str(err.value), str(err.value)


# == predict_session ===================================================================================
def test_predict_session_equals_the_model_in_memory(fitted, export: Path) -> None:
    for (key, m), pred in fitted.items():
        entry = find_exported(export, key, m)
        p = predict_session(entry, TEST)
        yhat, var = in_memory(pred, key)
        tol = 1e-6 if key in ("Encoder/vis", "Stack/both") else 1e-12
        np.testing.assert_allclose(p.psi_hat, yhat, rtol=0, atol=tol, equal_nan=True)
        np.testing.assert_array_equal(p.t, TEST.t)
        assert p.streams == INPUTS[key] and p.lookahead == m and p.fps == FPS and p.model == key
        if pred.gives_variance:
            assert p.has_variance
            np.testing.assert_allclose(p.variance, var, rtol=0, atol=1e-12)
        else:
            assert not p.has_variance and np.all(np.isnan(p.variance))


def test_predict_session_on_a_saved_file_needs_its_streams_unless_the_model_knows_them(fitted, tmp_path: Path) -> None:
    path = fitted[("IMMFusion/vis+fk", 1)].save(tmp_path / "f")
    with pytest.raises(ValueError, match="say which session stream"):
        predict_session(path, TEST)
    p = predict_session(path, TEST, streams=["vis", "fk"])
    np.testing.assert_array_equal(p.psi_hat, in_memory(fitted[("IMMFusion/vis+fk", 1)], "IMMFusion/vis+fk")[0])
    assert p.fps == pytest.approx(FPS, rel=1e-9)  # from the filter's dt
    folder = fitted[("Stack/both", 1)].save(tmp_path / "ens")
    assert predict_session(folder, TEST).streams == ("vis", "kin")  # an ensemble knows its streams
    with pytest.raises(ValueError, match=r"reads streams \['vis', 'kin'\]"):
        predict_session(folder, TEST, streams=["kin", "vis"])


def test_a_session_without_a_stream_the_model_reads_is_refused_naming_it(export: Path) -> None:
    bare = Session(t=TEST.t, psi=TEST.psi, psi_vis=TEST.psi_vis, name="bare")
    for key, stream in (("IMM/kin", "kin"), ("IMMFusion/vis+fk", "fk"), ("Stack/both", "kin")):
        with pytest.raises(ValueError, match=rf"stream '{stream}' is not in session 'bare'.*'psi_{stream}'"):
            predict_session(find_exported(export, key), bare)
    blind = Session(t=TEST.t, psi=TEST.psi, name="blind", extra={"psi_kin": TEST.extra["psi_kin"]})
    with pytest.raises(ValueError, match="session 'blind' has no psi_vis"):
        predict_session(find_exported(export, "Persistence/vis"), blind)
    odd = Session(t=TEST.t, psi=TEST.psi, psi_vis=TEST.psi_vis, name="odd", extra={"psi_kin": np.zeros(3)})
    with pytest.raises(ValueError, match="psi_kin"):
        predict_session(find_exported(export, "IMM/kin"), odd)


def test_a_session_at_another_frame_rate_warns(export: Path) -> None:
    slow = make_session(4, 150, "slow", fps=25.0)
    with pytest.warns(FrameRateWarning, match=r"25 fps.*30 fps"):
        predict_session(find_exported(export, "KalmanCV/vis", 1), slow)
    close = make_session(4, 150, "close", fps=30.2)  # 0.7 %: no warning
    with warnings.catch_warnings():
        warnings.simplefilter("error", FrameRateWarning)
        predict_session(find_exported(export, "KalmanCV/vis", 1), close)


def test_find_exported_says_what_the_export_holds(export: Path) -> None:
    with pytest.raises(ValueError, match=r"pick one \(--lookahead M\)"):
        find_exported(export, "KalmanCV/vis")
    with pytest.raises(ValueError, match=r"no model 'KalmanCA/vis'.*KalmanCV/vis \(m=3\)"):
        find_exported(export, "KalmanCA/vis")
    with pytest.raises(ValueError, match="holds several models"):
        find_exported(export)


# == the CSV =========================================================================================
def test_write_predictions_writes_a_comment_the_columns_and_full_precision(tmp_path: Path) -> None:
    t, y, v = np.array([0.0, 1 / 3]), np.array([np.nan, 0.1 + 0.2]), np.array([np.nan, 1e-5 / 3])
    path = write_predictions(tmp_path / "p.csv", t, y, v, model="IMM/vis", lookahead=3, fps=30.0)
    comments, header, table = read_csv(path)
    assert "model IMM/vis" in comments[0] and "lookahead 3 frames (100 ms)" in comments[0] and "fps 30" in comments[0]
    assert header == ["t", "psi_hat", "psi_hat_var"]
    np.testing.assert_array_equal(table, np.stack([t, y, v], axis=1))
    write_predictions(tmp_path / "q.csv", t, y, np.full(2, np.nan), model="Encoder/vis", lookahead=1, fps=None)
    comments, header, _ = read_csv(tmp_path / "q.csv")
    assert header == ["t", "psi_hat"] and "fps unknown" in comments[0]


# == the predict command ===============================================================================
def test_predict_round_trip_on_an_exported_model(fitted, export: Path, tmp_path: Path, capsys) -> None:
    session = tmp_path / "test.npz"
    TEST.to_npz(session)
    cases = [("KalmanCV/vis", 3, ["--lookahead", "3"]), ("Encoder/vis", 1, []), ("IMMFusion/vis+fk", 1, [])]
    for key, m, extra in cases:
        out = tmp_path / f"{key.replace('/', '_')}.csv"
        rc = main(["predict", str(export), str(session), "--model", key, *extra, "--out", str(out)])
        assert rc == 0, capsys.readouterr().err
        comments, header, table = read_csv(out)
        assert f"model {key}" in comments[0] and f"lookahead {m} frames" in comments[0] and "fps 30" in comments[0]
        yhat, var = in_memory(fitted[(key, m)], key)
        np.testing.assert_array_equal(table[:, 0], TEST.t)
        tol = 1e-6 if key == "Encoder/vis" else 1e-12
        np.testing.assert_allclose(table[:, 1], yhat, rtol=0, atol=tol, equal_nan=True)
        if fitted[(key, m)].gives_variance:
            assert header == ["t", "psi_hat", "psi_hat_var"]
            np.testing.assert_allclose(table[:, 2], var, rtol=0, atol=1e-12)
        else:
            assert header == ["t", "psi_hat"]
        assert f"wrote {out}" in capsys.readouterr().out


def test_predict_picks_a_session_of_a_dataset_folder_and_opens_a_saved_file(
    fitted, export: Path, tmp_path: Path
) -> None:
    save_dataset([make_session(9, 120, "other"), TEST], tmp_path / "ds", name="ds", fps=FPS)
    out = tmp_path / "stack.csv"
    assert (
        main(
            [
                "predict",
                str(export),
                str(tmp_path / "ds"),
                "--session",
                "test",
                "--model",
                "Stack/both",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    np.testing.assert_allclose(
        read_csv(out)[2][:, 1], in_memory(fitted[("Stack/both", 1)], "Stack/both")[0], atol=1e-6, equal_nan=True
    )
    saved = fitted[("IMM/kin", 1)].save(tmp_path / "imm")
    npz = tmp_path / "s.npz"
    TEST.to_npz(npz)
    assert main(["predict", str(saved), str(npz), "--streams", "kin", "--out", str(tmp_path / "imm.csv")]) == 0
    np.testing.assert_array_equal(
        read_csv(tmp_path / "imm.csv")[2][:, 1], in_memory(fitted[("IMM/kin", 1)], "IMM/kin")[0]
    )


def test_predict_user_errors_exit_2_with_one_line(export: Path, tmp_path: Path, capsys) -> None:
    npz = tmp_path / "s.npz"
    TEST.to_npz(npz)
    Session(t=TEST.t, psi=TEST.psi, psi_vis=TEST.psi_vis, name="bare").to_npz(tmp_path / "bare.npz")
    save_dataset([make_session(9, 120, "a"), make_session(8, 120, "b")], tmp_path / "ds", name="ds", fps=FPS)
    (tmp_path / "taken.csv").write_text("mine")
    out = ["--out", str(tmp_path / "p.csv")]
    cases = [
        (["predict", str(export), str(npz), "--model", "KalmanCA/vis", *out], "KalmanCA/vis"),
        (["predict", str(export), str(npz), "--model", "KalmanCV/vis", *out], "--lookahead"),
        (["predict", str(export), str(npz), *out], "--model"),
        (["predict", str(export), str(tmp_path / "bare.npz"), "--model", "IMM/kin", *out], "stream 'kin'"),
        (["predict", str(export), str(tmp_path / "ds"), "--model", "IMM/kin", *out], "--session"),
        (
            ["predict", str(export), str(tmp_path / "ds"), "--session", "c", "--model", "IMM/kin", *out],
            "no session 'c'",
        ),
        (["predict", str(export), str(npz), "--model", "IMM/kin", "--out", str(tmp_path / "taken.csv")], "--force"),
        (["predict", str(export), str(npz), "--model", "IMM/kin", "--out", str(tmp_path / "p.txt")], ".csv"),
        (["predict", str(tmp_path / "nothing.json"), str(npz), *out], "nothing"),
        (["predict", str(export / "KalmanCV_vis_m1.json"), str(npz), "--model", "KalmanCV/vis", *out], "export folder"),
    ]
    for argv, words in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and words in err and err.startswith("teleop-intent: error:"), (argv, err)
    assert (tmp_path / "taken.csv").read_text() == "mine" and not (tmp_path / "p.csv").exists()


def test_predict_warns_on_stderr_when_the_frame_rate_differs(export: Path, tmp_path: Path, capsys) -> None:
    npz = tmp_path / "slow.npz"
    make_session(4, 150, "slow", fps=24.0).to_npz(npz)
    assert main(["predict", str(export), str(npz), "--model", "IMM/kin", "--out", str(tmp_path / "p.csv")]) == 0
    err = capsys.readouterr().err
    assert "teleop-intent: warning: session 'slow' runs at 24 fps, IMM/kin was fitted at 30 fps" in err
