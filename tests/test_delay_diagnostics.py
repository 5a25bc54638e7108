"""The warnings of a run scored at each frame's delay (``evaluation.diagnostics``, the
``delay_trace`` section), on hand-made documents."""

from __future__ import annotations

from evaluation.diagnostics import MAX_BEYOND_FRACTION, MIN_DELAY_BIN_FRAMES, diagnose


def _model(name, overall_mse, bin_mse, **kw):
    return {
        "model": name,
        "stream": "vis",
        "overall": {"mse": overall_mse},
        "bins": [None if v is None else {"mse": v} for v in bin_mse],
        **kw,
    }


def _doc(ns=(600, 300, 90, 10), models=None, mcs=None, frames=1000):
    labels = ("≤ p50", "p50–p90", "p90–p99", "> p99")
    return {
        "delay_trace": {
            "frames": frames,
            "bins": [{"label": lab, "n": n, "segments": 2} for lab, n in zip(labels, ns)],
            "models": models or [],
            "mcs": mcs or {"overall": None, "bins": [None] * 4},
        }
    }


def _of(doc, code):
    return [w for w in diagnose(doc) if w["code"] == code]


def test_thin_and_empty_delay_bins() -> None:
    w = _of(_doc(ns=(600, 300, MIN_DELAY_BIN_FRAMES - 1, 0)), "delay_bin_thin")
    assert [x["subject"] for x in w] == ["delay bin p90–p99", "delay bin > p99"]
    assert f"holds {MIN_DELAY_BIN_FRAMES - 1} scored frames from 2 test session(s)" in w[0]["message"]
    assert w[1]["message"].startswith("No scored frame met a delay in the bin > p99")
    assert _of(_doc(ns=(600, 300, MIN_DELAY_BIN_FRAMES, MIN_DELAY_BIN_FRAMES)), "delay_bin_thin") == []
    assert _of({}, "delay_bin_thin") == []  # a run without a trace: nothing to say
    doc = _doc(ns=(900, 0, 0, 0))  # a constant trace: the upper bins cannot hold a delay
    for b in doc["delay_trace"]["bins"][1:]:
        b["possible"] = False
    assert _of(doc, "delay_bin_thin") == []


def test_networks_asked_beyond_their_training() -> None:
    over = int(MAX_BEYOND_FRACTION * 1000) + 1  # just above the share
    models = [
        _model("Encoder", 1e-3, [1e-3] * 4, how="nearest", trained=[1, 3], beyond_trained=over),
        _model("EncoderMH", 1e-3, [1e-3] * 4, how="horizon", max_lookahead=24, beyond_trained=over),
        _model("Encoder2", 1e-3, [1e-3] * 4, how="nearest", trained=[1, 3], beyond_trained=over - 1),
        _model("IMM", 1e-3, [1e-3] * 4, how="horizon", beyond_trained=None),
    ]
    w = _of(_doc(models=models), "horizon_beyond_training")
    assert [x["subject"] for x in w] == ["Encoder/vis", "EncoderMH/vis"]
    assert f"{100 * over / 1000:.1f} % of the scored frames ({over})" in w[0]["message"]
    assert "(m = 1, 3)" in w[0]["message"] and "beyond the 24 frames" in w[1]["message"]


def test_delay_mcs_that_keeps_far_worse_models() -> None:
    models = [
        _model("A", 1e-4, [1e-4, 1e-4, 2e-4, None]),
        # 30x A in the first bin, but outside its confidence set: nothing to say; 25x A in the
        # second, inside it: the set cannot separate them
        _model("B", 5e-4, [3e-3, 2.5e-3, 5e-4, None]),
    ]
    mcs = {"overall": ["A", "B"], "bins": [["A/vis"], ["A/vis", "B/vis"], ["A/vis"], None]}
    mcs["overall"] = ["A/vis", "B/vis"]
    w = _of(_doc(models=models, mcs=mcs), "mcs_without_power")
    assert [x["subject"] for x in w] == ["delay bin p50–p90"]
    assert w[0]["message"].startswith("In the delay bin p50–p90 the model confidence set keeps 1 model")
    assert "B/vis (25x)" in w[0]["message"]
    # B at 11x overall: the overall set is flagged too
    models[1]["overall"]["mse"] = 1.1e-3
    subjects = [x["subject"] for x in _of(_doc(models=models, mcs=mcs), "mcs_without_power")]
    assert subjects == ["at each frame's delay", "delay bin p50–p90"]
