"""The runner's unit of work (``FitTask`` / ``fit_task``) is a function of its inputs alone.

Run outside the runner on the same split, streams and sample masks, a task gives exactly the
errors the runner scored; an ensemble receives its bases by its declared edges
(``ModelSpec.bases``) and fails, as a row, without them; a failed fit is a ``FitResult``
failure, not an exception.
"""

from __future__ import annotations

import numpy as np
import pytest

from estimators import KalmanPredictor, MotionModel
from evaluation.registry import Family, ModelSpec, default_specs
from evaluation.runner import FitTask, RunConfig, _make_splits, _task_sessions, fit_task, run_benchmark
from evaluation.scoring import scored_mask
from evaluation.streams import build_streams
from models import StackingEnsemble
from tests.test_runner import FAST, make_dataset

KALMAN = ModelSpec(
    "KalmanCV", "vis", ("vis",), Family.CLASSICAL, 1, lambda m, ctx: KalmanPredictor(MotionModel.CV, lookahead=m)
)


def _fold(ds, config: RunConfig, W: int, m_max: int):
    task = _task_sessions(ds)
    (split,), _ = _make_splits(task, None, config, W, m_max)
    streams = build_streams(split)
    return split, streams


def test_a_task_run_by_itself_gives_the_runners_errors_exactly() -> None:
    ds = make_dataset(seed=5)
    config = RunConfig(models=("KalmanCV/vis",), **FAST)
    res = run_benchmark(ds, config)
    m = 2
    (row,) = [r for r in res.rows if r["model"] == "KalmanCV" and r["lookahead"] == m and r["object"] == "all"]
    W = res.window
    split, streams = _fold(ds, config, W, max(res.config["lookaheads_run"]))
    masks = [scored_mask(s.psi, s.select("vis").z, W, m) for s in streams.test]
    out = fit_task(FitTask(KALMAN, m, 0, split.fold, False), streams, masks, {})
    assert out.failure is None and out.pred is not None
    assert float(np.mean(out.out.errors**2)) == row["mse"]


def test_an_ensemble_gets_its_bases_by_its_edges_and_fails_as_a_row_without_them() -> None:

    specs = {s.key: s for s in default_specs({"preset": "quick"})[0]}
    assert specs["StackingEnsemble/both"].bases == ("Encoder/vis", "Encoder/kin")
    assert specs["StackingMixed/both"].bases == ("Encoder/vis", "Encoder/kin", "IMM/vis", "IMM/kin")
    with pytest.raises(ValueError, match="needs Encoder/vis fitted at m=1"):
        specs["StackingEnsemble/both"].build(1, {"bases": {}})
    # a stacking of two filters on vis, through fit_task: with its bases, and without
    stack = ModelSpec(
        "Stack",
        "vis",
        ("vis",),
        Family.LEARNED,
        1,
        lambda m, ctx: StackingEnsemble(
            [(ctx["bases"]["KalmanCV/vis"], "vis"), (ctx["bases"]["KalmanCA/vis"], "vis")], fit_bases=False
        ),
        bases=("KalmanCV/vis", "KalmanCA/vis"),
    )
    ds = make_dataset(seed=6)
    split, streams = _fold(ds, RunConfig(**FAST), 20, 2)
    masks = [scored_mask(s.psi, s.select("vis").z, 20, 1) for s in streams.test]
    train = [s.select("vis") for s in streams.train]
    val = [s.select("vis") for s in streams.val]
    bases = {
        "KalmanCV/vis": KalmanPredictor(MotionModel.CV, 1).fit(train, val),
        "KalmanCA/vis": KalmanPredictor(MotionModel.CA, 1).fit(train, val),
    }
    ok = fit_task(FitTask(stack, 1, 0, split.fold, False), streams, masks, {}, bases=bases)
    assert ok.failure is None and ok.weights is not None and ok.pred.bases[0][0] is bases["KalmanCV/vis"]
    one = {"KalmanCV/vis": bases["KalmanCV/vis"]}
    missing = fit_task(FitTask(stack, 1, 0, split.fold, False), streams, masks, {}, bases=one)
    assert missing.pred is None and "KalmanCA/vis" in missing.failure


def test_a_failed_fit_is_a_result_not_an_exception() -> None:
    class Broken(KalmanPredictor):
        def _fit(self, train, val):
            raise RuntimeError("no")

    spec = ModelSpec("Broken", "vis", ("vis",), Family.CLASSICAL, 1, lambda m, ctx: Broken(MotionModel.CV, m))
    ds = make_dataset(seed=7)
    split, streams = _fold(ds, RunConfig(**FAST), 20, 2)
    res = fit_task(FitTask(spec, 1, 0, split.fold, True), streams, [], {})
    assert res.pred is None and res.out is None
    assert res.failure == f"fit failed at m=1 (fold {split.fold}): no"


def test_a_task_tells_its_network_where_to_save_its_training_state(tmp_path) -> None:
    """No ``checkpointing`` block around it: the task hands the store to the network itself."""
    from models import EncoderPredictor, Preset, preset_config
    from models.resume import _CONTEXT, state_files

    cfg = preset_config(Preset.QUICK, "encoder", seed=0, progress=False)
    spec = ModelSpec(
        "Encoder",
        "vis",
        ("vis",),
        Family.LEARNED,
        5,
        lambda m, ctx: EncoderPredictor(window=5, lookahead=m, train_config=cfg),
    )
    ds = make_dataset(seed=8)
    split, streams = _fold(ds, RunConfig(**FAST), 20, 2)
    masks = [scored_mask(s.psi, s.select("vis").z, 20, 1) for s in streams.test]
    assert _CONTEXT.get() is None
    task = FitTask(spec, 1, 0, split.fold, False)
    res = fit_task(task, streams, masks, {}, checkpoints=(tmp_path, False))
    assert res.failure is None
    (meta,) = (tmp_path / "Encoder_vis-m1").glob("00-*.state.json")  # the task's stage, its first training
    tensors, _ = state_files(meta.with_name(meta.name.removesuffix(".state.json")))
    assert tensors.is_file()
    assert res.pred.training_store is None  # not kept on the fitted model
    # resumed from that state: the finished training is not run again and gives the same weights
    again = fit_task(task, streams, masks, {}, checkpoints=(tmp_path, True))
    np.testing.assert_array_equal(again.out.errors, res.out.errors)


def test_a_network_given_a_store_saves_there_without_any_block(tmp_path) -> None:
    from models import EncoderPredictor, Preset, preset_config
    from models.resume import _CONTEXT, TrainingStore

    ds = make_dataset(seed=9)
    split, streams = _fold(ds, RunConfig(**FAST), 20, 2)
    pred = EncoderPredictor(window=5, lookahead=1, train_config=preset_config(Preset.QUICK, "encoder", progress=False))
    pred.training_store = TrainingStore(tmp_path / "explicit")
    assert _CONTEXT.get() is None
    pred.fit([s.select("vis") for s in streams.train], [s.select("vis") for s in streams.val])
    assert len(list((tmp_path / "explicit").glob("00-*.state.json"))) == 1
    assert pred.training_store.count == 1
