"""What "the same results but for timing" means: :func:`evaluation.without_timing` removes the
wall-clock measurements of a results.json document at every depth and nothing else. (The runs
compared with it in two processes: ``tests/test_main_job.py``.)"""

from __future__ import annotations

import json

import pytest

from evaluation import without_timing


def test_without_timing_removes_the_timing_keys_at_every_depth_and_copies() -> None:
    doc = {
        "config": {"seed": 0, "models": ["IMM"]},
        "rows": [{"model": "IMM", "mse": 1e-4, "fit_s": 0.3, "step_us_p50": 4.0, "step_us_p99": 9.0}],
        "delay": {"entries": [{"lookahead": 3, "models": [{"mse": 2e-4, "compute_ms": 0.004}]}]},
        "mapping": {"rmse": {"MappingNet": 0.1}, "call_us": {"MappingNet": 30.0}, "fit_s": {"MappingNet": 1.0}},
        "machine": {"cpu": "x86", "cores": 2},
        "simulation_s": 20.0,
        "wall_s": 31.0,
    }
    before = json.dumps(doc, sort_keys=True)
    out = without_timing(doc)
    assert out == {
        "config": {"seed": 0, "models": ["IMM"]},
        "rows": [{"model": "IMM", "mse": 1e-4}],
        "delay": {"entries": [{"lookahead": 3, "models": [{"mse": 2e-4}]}]},
        "mapping": {"rmse": {"MappingNet": 0.1}},
        "machine": {"cpu": "x86", "cores": 2},  # where it ran is not a timing
    }
    assert json.dumps(doc, sort_keys=True) == before  # the document itself is left as it was
    out["config"]["models"].append("KalmanCV")
    assert doc["config"]["models"] == ["IMM"]  # a new object, not a view
    with pytest.raises(TypeError, match="mapping"):
        without_timing([doc])  # type: ignore[arg-type]
