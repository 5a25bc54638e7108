"""Saving and loading predictors: the runner's copies of a fitted filter round-trip exactly, a
damaged or edited file is refused naming the key, and ``load_predictor`` opens each format by its
tag.

That every model of ``evaluation.registry.default_specs`` round-trips (built at one lookahead,
fitted, saved, loaded by ``load_predictor`` and by its class, and compared: class, name,
lookahead, parameters, ``predict_series``, the ``step`` loop, ``forecast_variance``) is the
contract's ``save_load`` check, tests/test_check_predictor.py. Here every model is fitted on small
synthetic series as the runner fits it (the ensembles on the bases fitted before them), and what
the contract does not build is round-tripped: a filter fitted at the first m and copied with
another ``lookahead``, as the runner reuses it, compared to 1e-12.
"""

from __future__ import annotations

import ast
import copy
import inspect
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

import estimators
from estimators import (
    BasePredictor,
    IMMFusion,
    IMMPredictor,
    KalmanFusion,
    KalmanPredictor,
    Persistence,
    Series,
    _filter_file,
    load_predictor,
    saving,
)
from evaluation.registry import Family, default_specs
from models import EncoderPredictor, KinConfig, KinRegressor, StackingEnsemble, preset_config

torch.set_num_threads(1)

ROOT = Path(__file__).resolve().parents[1]
FPS = 30.0
CONTEXT = {"preset": "quick", "seed": 0, "device": "cpu", "fps": FPS}
SPECS = {s.key: s for s in default_specs(dict(CONTEXT))[0]}
#: (key, m): the filters at two lookaheads (the second as the runner makes it: a copy with
#: ``lookahead`` set), the networks and ensembles at one.
CASES = [(k, m) for k, s in SPECS.items() for m in ((1, 3) if s.family is Family.CLASSICAL else (1,))]
#: The runner's copies: a filter fitted at m = 1 with ``lookahead`` set to 3 afterwards.
COPIES = [(k, m) for k, m in CASES if m != 1 and SPECS[k].fit_once]


def series_set(seed: int, n: int, count: int, name: str) -> list[Series]:
    """Sessions of a smooth ψ seen by three streams: vis (noisy, 10 % missing), kin (biased),
    fk (scaled)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        t = np.arange(n) / FPS
        psi = 0.6 * np.sin(2 * np.pi * 0.3 * t + rng.uniform(0, 6)) + 0.2 * np.sin(
            2 * np.pi * 0.9 * t + rng.uniform(0, 6)
        )
        vis = psi + rng.normal(0, 0.01, n)
        vis[rng.random(n) < 0.1] = np.nan
        kin = psi + 0.03 + rng.normal(0, 0.02, n)
        fk = 0.98 * psi + rng.normal(0, 0.015, n)
        z = np.stack([vis, kin, fk], axis=1)  # (N, 3)
        out.append(Series(t, z, ("vis", "kin", "fk"), psi, name=f"{name}{i}", object="cuboid"))
    return out


TRAIN = series_set(1, 300, 2, "train")
VAL = series_set(2, 200, 1, "val")
TEST = series_set(3, 150, 1, "test")


@pytest.fixture(scope="module")
def run() -> dict[tuple[str, int], Any]:
    """Every registry model fitted as the runner fits it, by (key, m); an ensemble gets its
    fitted bases as ``context["bases"]``."""
    fitted: dict[tuple[str, int], Any] = {}
    for m in (1, 3):
        for spec in SPECS.values():
            if (spec.key, m) not in CASES:
                continue
            if m != 1 and spec.fit_once:  # the runner's copy of the model fitted at the first m
                pred = copy.deepcopy(fitted[(spec.key, 1)])
                pred.lookahead = m
            else:
                pred = spec.build(m, {**CONTEXT, "bases": {b: fitted[(b, m)] for b in spec.bases}})
                pred.fit([s.select(*spec.inputs) for s in TRAIN], [s.select(*spec.inputs) for s in VAL])
            fitted[(spec.key, m)] = pred
    return fitted


def holds_network(pred: Any) -> bool:
    return isinstance(pred, EncoderPredictor) or any(holds_network(p) for p, _ in getattr(pred, "bases", ()))


def step_outputs(pred: Any, series: Series) -> tuple[np.ndarray, np.ndarray]:
    """ψ̂ and (where the model has one) the forecast variance after each ``step``."""
    pred.reset()
    z = series.z if series.n_streams > 1 else series.z[:, 0]
    out, var = np.empty(len(series)), np.full(len(series), np.nan)
    for n in range(len(series)):
        out[n] = pred.step(z[n])
        if pred.gives_variance:
            var[n] = pred.forecast_variance
    return out, var


def same(a: np.ndarray, b: np.ndarray, tol: float) -> None:
    np.testing.assert_allclose(b, a, rtol=0, atol=tol, equal_nan=True)


# == 1. the runner's copies of a fitted filter round-trip ==========================================
def test_the_cases_cover_every_model_of_the_registry_and_every_filter_class() -> None:
    assert {k for k, _ in CASES} == set(SPECS) and len(SPECS) >= 20
    # every class of estimators that implements the predictor interface has a filter format
    found = {
        obj
        for mod in (estimators.persistence, estimators.kalman, estimators.imm, estimators.fusion)
        for _, obj in inspect.getmembers(mod, inspect.isclass)
        if issubclass(obj, BasePredictor) and obj is not BasePredictor and obj.__module__.startswith("estimators")
    }
    assert found == {Persistence, KalmanPredictor, KalmanFusion, IMMPredictor, IMMFusion}
    assert set(_filter_file._CLASSES.values()) == found


@pytest.mark.parametrize(("key", "m"), COPIES, ids=[f"{k}-m{m}" for k, m in COPIES])
def test_a_loaded_copy_predicts_what_it_did_before_saving(run, tmp_path: Path, key: str, m: int) -> None:
    pred = run[(key, m)]
    inputs = SPECS[key].inputs
    series = [s.select(*inputs) for s in TEST]
    before = [pred.predict_series(s) for s in series]
    steps = [step_outputs(pred, s) for s in series]
    path = pred.save(tmp_path / "saved")
    tol = 1e-6 if holds_network(pred) else 1e-12
    for loaded in (load_predictor(path), type(pred).load(path)):
        assert type(loaded) is type(pred) and loaded is not pred
        assert loaded.name == pred.name and loaded.lookahead == m
        for attr in ("config", "backend", "model", "dt", "bias", "fit_bases", "streams", "window"):
            if hasattr(pred, attr):
                assert getattr(loaded, attr) == getattr(pred, attr), attr
        for s, b, (st, var) in zip(series, before, steps):
            same(b, loaded.predict_series(s), tol)
            st2, var2 = step_outputs(loaded, s)
            same(st, st2, tol)
            if pred.gives_variance:
                assert np.all(np.isfinite(var))
                same(var, var2, tol)
            assert np.isfinite(b).sum() > len(s) // 2  # a real forecast, not NaN everywhere


def test_an_unfitted_filter_round_trips_on_its_configured_defaults(tmp_path: Path) -> None:
    from estimators import IMMConfig, KalmanConfig

    s = TEST[0]
    for pred, cols in (
        (KalmanPredictor("ca", lookahead=2, config=KalmanConfig(dt=0.04, q=3.0, r=(1e-3,)), name="Mine"), ("vis",)),
        (IMMFusion(lookahead=4, backend="filterpy", config=IMMConfig(p_stay=0.9, mu0=(0.5, 0.3, 0.2))), ("vis", "kin")),
        (Persistence(lookahead=5), ("vis",)),
    ):
        path = pred.save(tmp_path / type(pred).__name__)
        assert json.loads(path.read_text())["fitted"] is None
        loaded = load_predictor(path)
        assert loaded.name == pred.name and loaded.lookahead == pred.lookahead
        if hasattr(pred, "config"):
            assert loaded.config == pred.config
        same(pred.predict_series(s.select(*cols)), loaded.predict_series(s.select(*cols)), 1e-12)


def test_an_ensemble_with_an_intercept_and_a_filter_on_the_reference_backend_round_trips(run, tmp_path: Path) -> None:
    imm = IMMPredictor(lookahead=2, backend="filterpy").fit([s.select("kin") for s in TRAIN])
    kca = copy.deepcopy(run[("KalmanCA/vis", 3)])
    kca.lookahead = 2
    ens = StackingEnsemble([(kca, "vis"), (imm, "kin"), (Persistence(2), "fk")], bias=True, name="Biased")
    ens.fit_bases = False
    ens.fit(TRAIN, VAL)
    assert ens.intercept_ != 0.0
    s = TEST[0]
    before, (st, _) = ens.predict_series(s), step_outputs(ens, s)
    loaded = load_predictor(ens.save(tmp_path / "biased"))
    assert loaded.bias and not loaded.fit_bases and loaded.intercept_ == ens.intercept_
    assert [type(p) for p, _ in loaded.bases] == [KalmanPredictor, IMMPredictor, Persistence]
    assert loaded.bases[1][0].backend == imm.backend
    same(before, loaded.predict_series(s), 1e-12)
    same(st, step_outputs(loaded, s)[0], 1e-12)


def test_the_filter_file_holds_config_fitted_attributes_lookahead_dt_and_versions(run, tmp_path: Path) -> None:
    for key in ("IMM/vis", "KalmanCA/kin", "KalmanFusion/both", "Persistence/fk"):
        pred = run[(key, 3)]
        doc = json.loads(pred.save(tmp_path / "f").read_text())
        assert doc["format"] == "teleop-intent-filter/1" and doc["class"] == type(pred).__name__
        assert doc["lookahead"] == 3 and doc["name"] == pred.name
        assert set(doc["versions"]) == {"teleop-intent", "numpy"} and doc["versions"]["numpy"] == np.__version__
        public = sorted(k for k in vars(pred) if k.endswith("_") and not k.startswith("_"))
        assert sorted(doc["fitted"]) == public  # every fitted attribute, none left out
        for k in public:
            np.testing.assert_array_equal(
                np.asarray(doc["fitted"][k], dtype=float), np.asarray(getattr(pred, k), dtype=float)
            )
        if isinstance(pred, Persistence):
            assert doc["config"] is None and doc["dt"] is None
        else:
            assert doc["dt"] == pred.dt_ == pred.dt and doc["config"]["p0"] == list(pred.config.p0)


def test_a_filter_that_gained_an_unknown_fitted_attribute_is_not_saved_without_it(run, tmp_path: Path) -> None:
    pred = copy.deepcopy(run[("KalmanCV/vis", 1)])
    pred.bias_ = 0.1
    with pytest.raises(TypeError, match="bias_"):
        pred.save(tmp_path / "k")


# == 2. a damaged or edited file is refused, naming the file and the key =========================
NAN = float("nan")


def _set(path: tuple, value: Any):
    def edit(doc: dict) -> None:
        d = doc
        for p in path[:-1]:
            d = d[p]
        d[path[-1]] = value

    return edit


def _pop(*path: Any):
    def edit(doc: dict) -> None:
        d = doc
        for p in path[:-1]:
            d = d[p]
        del d[path[-1]]

    return edit


def _nan_first(*path: Any):
    def edit(doc: dict) -> None:
        d = doc
        for p in path:
            d = d[p]
        while isinstance(d[0], list):
            d = d[0]
        d[0] = NAN

    return edit


FILTER_EDITS = [
    # (model, what, edit, the key the message must name)
    ("KalmanCV/vis", "missing key", _pop("lookahead"), "lookahead"),
    ("KalmanCV/vis", "missing fitted attribute", _pop("fitted", "q_"), "fitted.q_"),
    ("KalmanCV/vis", "missing config field", _pop("config", "p0"), "config.p0"),
    ("KalmanCV/vis", "missing versions entry", _pop("versions", "numpy"), "versions.numpy"),
    ("KalmanCV/vis", "extra key", _set(("comment",), "hand-edited"), "comment"),
    ("KalmanCV/vis", "extra fitted attribute", _set(("fitted", "bias_"), 0.1), "fitted.bias_"),
    ("KalmanCV/vis", "extra config field", _set(("config", "gain"), 2.0), "config.gain"),
    ("KalmanCV/vis", "wrong type: lookahead a string", _set(("lookahead",), "3"), "lookahead"),
    ("KalmanCV/vis", "wrong type: lookahead a bool", _set(("lookahead",), True), "lookahead"),
    ("KalmanCV/vis", "wrong type: r_ a string", _set(("fitted", "r_"), "1e-4"), "fitted.r_"),
    ("KalmanCV/vis", "wrong type: q_ a list", _set(("fitted", "q_"), [12.0]), "fitted.q_"),
    (
        "KalmanCV/vis",
        "wrong type: config int field a float",
        _set(("config", "max_fit_frames"), 10.5),
        "config.max_fit_frames",
    ),
    ("KalmanCV/vis", "wrong type: config tuple field a number", _set(("config", "p0"), 1.0), "config.p0"),
    ("KalmanCV/vis", "wrong type: fitted a list", _set(("fitted",), [1, 2]), "fitted"),
    ("KalmanCV/vis", "unknown motion model", _set(("arguments", "model"), "jerk"), "arguments.model"),
    ("KalmanCV/vis", "unknown backend", _set(("arguments", "backend"), "gpu"), "arguments.backend"),
    ("KalmanCV/vis", "NaN array entry", _nan_first("fitted", "r_"), "fitted.r_"),
    ("KalmanCV/vis", "NaN scalar", _set(("fitted", "dt_"), NAN), "fitted.dt_"),
    ("KalmanCV/vis", "inf scalar", _set(("fitted", "q_"), math.inf), "fitted.q_"),
    ("KalmanCV/vis", "NaN in the config", _set(("config", "p0"), [1.0, NAN, 100.0]), "config.p0[1]"),
    ("KalmanCV/vis", "wrong shape", _set(("fitted", "r_"), [1e-4, 1e-4]), "fitted.r_"),
    ("KalmanCV/vis", "negative variance", _set(("fitted", "r_"), [-1e-4]), "fitted.r_"),
    ("KalmanCV/vis", "wrong format tag", _set(("format",), "teleop-intent-filter/2"), "format"),
    ("KalmanCV/vis", "unknown class", _set(("class",), "os.system"), "class"),
    ("KalmanCV/vis", "a network's class", _set(("class",), "EncoderPredictor"), "class"),
    ("KalmanCV/vis", "dt that contradicts dt_", _set(("dt",), 0.05), "dt"),
    ("KalmanCV/vis", "a lookahead that would hang the load", _set(("lookahead",), 10**12), "lookahead"),
    ("KalmanFusion/both", "one R for two streams", _set(("fitted", "r_"), [1e-4]), "fitted.r_"),
    (
        "IMM/vis",
        "transition rows not summing to 1",
        _set(("fitted", "transition_matrix_"), [[0.5] * 3] * 3),
        "fitted.transition_matrix_",
    ),
    (
        "IMM/vis",
        "NaN in the transition matrix",
        _nan_first("fitted", "transition_matrix_"),
        "fitted.transition_matrix_",
    ),
    ("IMM/vis", "q_ of the wrong shape", _set(("fitted", "q_"), [1.0, 2.0]), "fitted.q_"),
    ("IMM/vis", "unknown mode", _set(("config", "modes"), ["hold", "jerk", "ca"]), "config.modes[1]"),
    ("IMM/vis", "a Kalman argument in an IMM", _set(("arguments", "model"), "cv"), "arguments.model"),
    ("Persistence/vis", "a config where there is none", _set(("config",), {"dt": 0.1}), "config"),
    ("Persistence/vis", "a fitted attribute it does not have", _set(("fitted",), {"q_": 1.0}), "fitted.q_"),
]


@pytest.mark.parametrize(("key", "what", "edit", "field"), FILTER_EDITS, ids=[e[1] + "-" + e[0] for e in FILTER_EDITS])
def test_an_edited_filter_file_is_refused_naming_the_key(run, tmp_path: Path, key, what, edit, field) -> None:
    pred = run[(key, 1)]
    path = pred.save(tmp_path / "f")
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))  # NaN and inf as the JSON literals Python reads back
    for load in (load_predictor, type(pred).load):
        with pytest.raises(ValueError) as err:
            load(path)
        msg = str(err.value)
        assert str(path) in msg and f": {field}:" in msg, msg


@pytest.mark.parametrize("text", ["", "[1, 2]", '"teleop-intent-filter/1"', "{", '{"format": 7}', "{}", "\xff\xfe"])
def test_a_file_that_is_not_a_description_is_refused_naming_it(tmp_path: Path, text: str) -> None:
    path = tmp_path / "f.json"
    path.write_bytes(text.encode("latin-1"))
    for load in (load_predictor, KalmanPredictor.load):
        with pytest.raises(ValueError) as err:
            load(path)
        assert str(path) in str(err.value)


def test_loading_a_filter_as_another_class_is_refused(run, tmp_path: Path) -> None:
    path = run[("IMM/vis", 1)].save(tmp_path / "imm")
    with pytest.raises(ValueError, match=r": class: the file holds the class IMMPredictor, not KalmanPredictor"):
        KalmanPredictor.load(path)
    fusion = run[("KalmanFusion/both", 1)].save(tmp_path / "kf")
    assert type(KalmanPredictor.load(fusion)) is KalmanFusion  # a subclass is one


COMPOSITE_EDITS = [
    ("missing key", _pop("fitted"), "fitted"),
    ("missing weight", _pop("fitted", "coef_"), "fitted.coef_"),
    ("extra key", _set(("note",), 1), "note"),
    ("extra key of a base", _set(("bases", 0, "seed"), 1), "bases[0].seed"),
    ("wrong type", _set(("arguments", "bias"), "no"), "arguments.bias"),
    ("wrong type of the streams", _set(("streams",), "vis,kin"), "streams"),
    ("NaN weight", _nan_first("fitted", "coef_"), "fitted.coef_"),
    ("wrong number of weights", _set(("fitted", "coef_"), [0.5]), "fitted.coef_"),
    ("an intercept without bias", _set(("fitted", "intercept_"), 0.2), "fitted.intercept_"),
    ("wrong format tag", _set(("format",), "teleop-intent-composite/9"), "format"),
    ("unknown class", _set(("class",), "PaperPipeline"), "class"),
    ("a base outside the folder", _set(("bases", 0, "file"), "../elsewhere.json"), "bases[0].file"),
    ("a base at an absolute path", _set(("bases", 0, "file"), "/etc/passwd"), "bases[0].file"),
    ("the folder itself as a base", _set(("bases", 0, "file"), "."), "bases[0].file"),
    ("a base of another lookahead", _set(("lookahead",), 2), "bases[0]"),
    ("a base of another class", _set(("bases", 0, "class"), "IMMPredictor"), "bases[0]"),
    ("streams out of order", _set(("streams",), ["kin", "vis"]), "streams"),
    ("no bases", _set(("bases",), []), "bases"),
]


@pytest.mark.parametrize(("what", "edit", "field"), COMPOSITE_EDITS, ids=[e[0] for e in COMPOSITE_EDITS])
def test_an_edited_composite_manifest_is_refused_naming_the_key(run, tmp_path: Path, what, edit, field) -> None:
    folder = run[("StackingMixed/both", 1)].save(tmp_path / "ens")
    manifest = folder / "manifest.json"
    doc = json.loads(manifest.read_text())
    edit(doc)
    manifest.write_text(json.dumps(doc))
    for load in (load_predictor, StackingEnsemble.load):
        with pytest.raises(ValueError) as err:
            load(folder)
        msg = str(err.value)
        assert str(manifest) in msg and f": {field}" in msg, msg


def test_a_damaged_base_of_a_composite_is_refused_naming_its_file_and_key(run, tmp_path: Path) -> None:
    folder = run[("StackingMixed/both", 1)].save(tmp_path / "ens")
    doc = json.loads((folder / "manifest.json").read_text())
    base = next(folder / b["file"] for b in doc["bases"] if b["class"] == "IMMPredictor")
    d = json.loads(base.read_text())
    d["fitted"]["r_"] = [NAN]
    base.write_text(json.dumps(d))
    with pytest.raises(ValueError, match=rf"{base}: fitted\.r_:"):
        load_predictor(folder)
    (folder / doc["bases"][0]["file"]).unlink()
    with pytest.raises(FileNotFoundError):
        load_predictor(folder)


def test_saving_a_composite_replaces_only_a_composite(run, tmp_path: Path) -> None:
    ens = run[("StackingEnsemble/both", 1)]
    folder = ens.save(tmp_path / "ens")
    ens.save(folder)  # a saved composite may be replaced
    assert type(load_predictor(folder)) is StackingEnsemble
    other = tmp_path / "notes"
    other.mkdir()
    (other / "a.txt").write_text("mine")
    with pytest.raises(FileExistsError):
        ens.save(other)
    assert (other / "a.txt").read_text() == "mine"


# == 3. load_predictor opens each format by its tag ==================================================
def test_load_predictor_dispatches_on_the_format_tag(run, tmp_path: Path) -> None:
    kf = run[("KalmanCV/vis", 1)].save(tmp_path / "kf")
    assert kf.name == "kf.json"
    enc = run[("Encoder/vis", 1)].save(tmp_path / "enc")
    ens = run[("StackingEnsemble/both", 1)].save(tmp_path / "ens")
    cases = {
        kf: KalmanPredictor,
        tmp_path / "kf": KalmanPredictor,  # without its suffix
        enc: EncoderPredictor,
        tmp_path / "enc": EncoderPredictor,
        tmp_path / "enc.safetensors": EncoderPredictor,
        ens: StackingEnsemble,
        ens / "manifest.json": StackingEnsemble,
    }
    for path, cls in cases.items():
        assert type(load_predictor(path)) is cls, path
        assert (
            saving.format_of(path)
            == {
                KalmanPredictor: "teleop-intent-filter/1",
                EncoderPredictor: "teleop-intent-checkpoint/1",
                StackingEnsemble: "teleop-intent-composite/1",
            }[cls]
        )


def test_an_unknown_tag_a_missing_file_and_a_network_that_is_no_predictor_are_refused(tmp_path: Path) -> None:
    odd = tmp_path / "odd.json"
    odd.write_text(json.dumps({"format": "teleop-intent-nothing/1", "class": "KalmanPredictor"}))
    with pytest.raises(
        ValueError,
        match=r"odd\.json: format: unknown format 'teleop-intent-nothing/1'; known: .*teleop-intent-filter/1",
    ):
        load_predictor(odd)
    with pytest.raises(FileNotFoundError):
        load_predictor(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="manifest.json"):
        load_predictor(tmp_path / "empty")
    rng = np.random.default_rng(0)
    q, psi = rng.normal(size=(300, 16)), rng.normal(size=300)
    cfg = preset_config("quick", "kin", seed=0, progress=False)
    kin = KinRegressor(config=KinConfig(), train_config=cfg).fit(q, psi, val=(q[:50], psi[:50]))
    path = kin.save(tmp_path / "kin")
    with pytest.raises(ValueError, match=r"kin\.json: arch: a KinRegressor is not a predictor"):
        load_predictor(path)


def test_every_tag_the_models_package_registers_is_in_the_fixed_provider_table() -> None:
    import models  # noqa: F401

    formats = saving.registered_formats()
    assert set(saving.FORMAT_PROVIDERS) <= set(formats)
    assert set(formats) == {*saving.FORMAT_PROVIDERS, _filter_file.FORMAT}
    with pytest.raises(ValueError, match="has a loader already"):
        saving.register_format(_filter_file.FORMAT, lambda p: None)


def test_estimators_never_imports_models_or_evaluation() -> None:
    """The import rule (docs/architecture.md): in estimators' sources no import statement names an upper
    package; the registry is the one way a network or composite reaches ``load_predictor``."""
    bad = []
    for f in sorted((ROOT / "estimators").rglob("*.py")):
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module or ""]
            bad += [f"{f.name}:{node.lineno} {n}" for n in names if n.split(".")[0] in ("models", "evaluation")]
    assert not bad, bad


def test_load_predictor_imports_models_only_for_a_tag_that_needs_it(run, tmp_path: Path) -> None:
    kf = run[("IMM/vis", 1)].save(tmp_path / "imm")
    enc = run[("Encoder/vis", 1)].save(tmp_path / "enc")
    code = f"""
import sys
import estimators
p = estimators.load_predictor({str(kf)!r})
assert type(p).__name__ == "IMMPredictor"
assert "models" not in sys.modules and "torch" not in sys.modules, "a filter needs neither"
q = estimators.load_predictor({str(enc)!r})
assert type(q).__name__ == "EncoderPredictor" and "models" in sys.modules
print("ok")
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr
