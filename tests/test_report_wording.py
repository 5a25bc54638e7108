"""What the report says of a run's split and of an IMM's modes is the run's own, not a default:
a ``--test`` run splits its first dataset 0.9 / 0.1 (not 0.8 / 0.1 / 0.1), and the
mode-probability panel names the modes the predictor was configured with."""

from __future__ import annotations

from estimators import IMMConfig, IMMPredictor, MotionModel
from evaluation.report import _MODE_WORDS, _split_line
from evaluation.runner import RunConfig, run_benchmark
from tests.test_runner import FAST, make_dataset


def test_the_split_line_of_a_test_dataset_run() -> None:
    ds = {"split": "time", "gap": 22, "frames": {"train": 900, "val": 100, "test": 600}, "test_dataset": "day2"}
    line = _split_line(ds)
    assert "0.9 / 0.1" in line and "day2" in line and "0.8 / 0.1 / 0.1" not in line
    assert "0.8 / 0.1 / 0.1" in _split_line(ds | {"test_dataset": None})


def test_the_mode_panel_is_named_after_the_predictors_modes() -> None:
    from evaluation.registry import Family, ModelSpec

    cfg = IMMConfig(modes=(MotionModel.HOLD, MotionModel.DAMPED))
    spec = ModelSpec("IMM2", "vis", ("vis",), Family.CLASSICAL, 1, lambda m, ctx: IMMPredictor(config=cfg, lookahead=m))
    res = run_benchmark(make_dataset(seed=1), RunConfig(models=("IMM2",), **FAST), extra_specs=[spec])
    names = [tr.get("mode_names", {}).get("IMM2/vis") for tr in res.traces.values()]
    assert names and all(n == ["hold", "damped"] for n in names), names
    assert [_MODE_WORDS[n] for n in names[0]] == ["hold", "damped"]  # not "hold", "move"
