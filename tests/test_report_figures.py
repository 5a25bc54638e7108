"""The two figures at the top of the report: accuracy against cost (RMSE at the delay's m against
step latency, with the Pareto front) and error against lookahead (one panel per stream).

The Pareto front is checked against fronts derived by hand on small made-up points and against
the definition applied pair by pair; the figures against a real run on the small dataset of
``tests.test_runner``: where they stand in ``index.html`` and ``report.md``, what they draw.
"""

from __future__ import annotations

import base64
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from evaluation.report import (
    _cost_caption,
    _cost_figure,
    _cost_panels,
    _cost_points,
    _lookahead_figure,
    _lookahead_panels,
    _stream_order,
    pareto_front,
    write_report,
)
from evaluation.runner import Results, RunConfig, run_benchmark
from tests.test_runner import CLASSICAL, FAST, make_dataset

NAN = float("nan")


# -- the Pareto front on hand-made points --------------------------------------------------------
def test_a_single_model_is_the_whole_front() -> None:
    assert pareto_front({"IMM/vis": (9.0, 1.2)}) == ["IMM/vis"]


def test_a_point_both_slower_and_less_accurate_is_dominated() -> None:
    # a is the fastest, b the most accurate; c is slower than b and less accurate than b
    pts = {"c": (3.0, 2.0), "a": (1.0, 3.0), "b": (2.0, 1.0)}
    assert pareto_front(pts) == ["a", "b"]  # cheapest first, whatever the input order


def test_a_slower_point_that_is_more_accurate_stays_on_the_front() -> None:
    # costs 1 < 2 < 4 with errors 5 > 3 > 1: each buys accuracy with time, none is dominated;
    # d (cost 3, error 4) is beaten by b (cost 2, error 3) on both
    pts = {"a": (1.0, 5.0), "b": (2.0, 3.0), "c": (4.0, 1.0), "d": (3.0, 4.0)}
    assert pareto_front(pts) == ["a", "b", "c"]


def test_ties_equally_fast_the_less_accurate_is_dominated() -> None:
    # same cost: b is as fast as a and more accurate, so a is dominated
    assert pareto_front({"a": (2.0, 3.0), "b": (2.0, 1.0)}) == ["b"]


def test_ties_equally_accurate_the_slower_is_dominated() -> None:
    # same error: a is as accurate as b and faster, so b is dominated
    assert pareto_front({"a": (1.0, 2.0), "b": (5.0, 2.0)}) == ["a"]


def test_ties_in_both_keep_both() -> None:
    # neither is better in anything: both on the front, by name; c is dominated by both
    assert pareto_front({"b": (1.0, 2.0), "a": (1.0, 2.0), "c": (1.0, 3.0)}) == ["a", "b"]


def test_a_point_without_timing_takes_no_part() -> None:
    # x would dominate everything if its (missing) cost counted; y has no score
    pts = {"a": (1.0, 3.0), "b": (2.0, 1.0), "x": (NAN, 0.1), "y": (0.5, NAN), "z": (math.inf, 0.2)}
    assert pareto_front(pts) == ["a", "b"]
    assert pareto_front({"x": (NAN, 0.1)}) == []


def test_the_front_is_what_the_definition_gives_pair_by_pair() -> None:
    rng = np.random.default_rng(3)
    for trial in range(200):
        n = int(rng.integers(1, 12))
        # few distinct values, so that ties in one or both coordinates are common
        pts = {f"p{i}": (float(rng.integers(1, 5)), float(rng.integers(1, 5))) for i in range(n)}

        def dominated(k: str) -> bool:
            c, e = pts[k]
            return any(c2 <= c and e2 <= e and (c2 < c or e2 < e) for c2, e2 in pts.values())

        want = sorted((k for k in pts if not dominated(k)), key=lambda k: (pts[k], k))
        assert pareto_front(pts) == want, (trial, pts)


# -- the points of the cost figure: RMSE and its interval in degrees, who has no timing ---------
def _row(model: str, stream: str, m: int, mse: float, lo: float, hi: float, us: float) -> dict:
    return {
        "model": model,
        "stream": stream,
        "family": "classical",
        "object": "all",
        "lookahead": m,
        "mse": mse,
        "mse_lo": lo,
        "mse_hi": hi,
        "step_us_p50": us,
    }


def _hand_results(rows: list[dict], delay_m: int = 3) -> Results:
    entry = {"delays_ms": [90.0], "delay_ms_min": 90.0, "delay_ms_max": 90.0, "lookahead": delay_m}
    return Results(
        config={},
        dataset={"fps": 30.0},
        window=20,
        machine={},
        rows=rows,
        delay={"source": "test", "fps": 30.0, "entries": [entry]},
        streams={"used": ["vis", "kin"]},
    )


def test_cost_points_are_rmse_in_degrees_at_the_delays_m_without_the_untimed() -> None:
    deg = math.pi / 180.0  # an MSE of deg² is an RMSE of 1°
    rows = [
        _row("A", "vis", 3, (2 * deg) ** 2, (1 * deg) ** 2, (4 * deg) ** 2, 5.0),
        _row("B", "vis", 3, (3 * deg) ** 2, (2 * deg) ** 2, (5 * deg) ** 2, NAN),  # no timing
        _row("C", "kin", 3, (1 * deg) ** 2, (0.5 * deg) ** 2, (2 * deg) ** 2, None),  # no timing (JSON null)
        _row("A", "vis", 1, (9 * deg) ** 2, (8 * deg) ** 2, (10 * deg) ** 2, 1.0),  # another m
    ]
    res = _hand_results(rows)
    points, untimed, unscored = _cost_points(res, 3)
    assert [p["key"] for p in points] == ["A/vis"]
    p = points[0]
    assert (p["us"], p["rmse"], p["lo"], p["hi"]) == pytest.approx((5.0, 2.0, 1.0, 4.0))
    assert untimed == ["C/kin", "B/vis"] and unscored == []  # best MSE first, as the tables list them
    (panel,) = _cost_panels(res)
    assert panel["m"] == 3 and [q["key"] for q in panel["front"]] == ["A/vis"]
    caption = _cost_caption([panel])
    assert "m = 3 (100 ms ahead" in caption
    assert "Not shown (no step timing): C/kin, B/vis." in caption


def test_without_a_delay_entry_the_cost_figure_is_at_the_smallest_m() -> None:
    res = _hand_results([_row("A", "vis", 2, 1e-4, 1e-5, 1e-3, 3.0), _row("A", "vis", 5, 1e-3, 1e-4, 1e-2, 3.0)])
    res = dataclasses.replace(res, delay={"entries": []})
    assert [p["m"] for p in _cost_panels(res)] == [2]


# -- the figures of a real run -----------------------------------------------------------------
@pytest.fixture(scope="module")
def run() -> tuple[Results, Path]:
    import tempfile

    res = run_benchmark(make_dataset(seed=2), RunConfig(models=CLASSICAL, **FAST))
    out = Path(tempfile.mkdtemp(prefix="report-figures-")) / "report"
    write_report(res, out)
    return res, out


def test_the_figure_files_exist_and_both_reports_show_them(run) -> None:
    _, out = run
    html = (out / "index.html").read_text(encoding="utf-8")
    md = (out / "report.md").read_text(encoding="utf-8")
    for name in ("accuracy_vs_cost.png", "error_vs_lookahead.png"):
        data = (out / "figures" / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n", name
        assert base64.b64encode(data).decode("ascii") in html, name  # the page is self-contained
        assert f"](figures/{name})" in md, name


def test_the_figures_stand_before_the_per_model_tables(run) -> None:
    _, out = run
    html = (out / "index.html").read_text(encoding="utf-8")
    md = (out / "report.md").read_text(encoding="utf-8")
    cost, lookahead = html.index('<section id="cost">'), html.index('<section id="ablation">')
    # the picture of the verdict at the delay's m comes first, after the warnings only
    verdict = html.index('<section id="verdict">')
    assert html.index("<main>") < cost < verdict < lookahead < html.index('<section id="tables">')
    assert html.find('<section id="warnings">') < cost
    cost, lookahead = md.index("## Accuracy against cost"), md.index("## Error against lookahead")
    assert cost < md.index("## Verdict") < lookahead < md.index("## m = 1 (")
    assert md.find("## Warnings") < cost
    assert md.count("](figures/accuracy_vs_cost.png)") == 1  # not again in the closing list


def test_one_panel_per_stream_and_the_legend_outside_every_panel(run) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res, _ = run
    streams = _stream_order(res, [r for r in res.rows if r["object"] == "all"])
    assert len(streams) >= 4  # the run has single and combined streams: a grid, not a row
    fig = _lookahead_figure(plt, _lookahead_panels(res), [3], 30.0)
    try:
        panels = [ax for ax in fig.axes if ax.axison]
        assert len(panels) == len(streams)
        assert [ax.get_title() for ax in panels] == [f"stream {s}" for s in streams]
        for ax, s in zip(panels, streams):  # each panel draws the models of its own stream
            models = {r["model"] for r in res.rows if r["stream"] == s and r["object"] == "all"}
            assert len(ax.get_lines()) == len(models) + 1  # and the dotted line at the delay's m
        fig.canvas.draw()
        (legend,) = fig.legends
        box = legend.get_window_extent()
        assert not any(box.overlaps(ax.get_window_extent()) for ax in panels)
        assert box.x1 <= fig.bbox.x1 + 1  # and inside the picture
    finally:
        plt.close(fig)


def test_the_cost_figure_draws_the_front_and_names_its_members(run) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.text import Text

    res, _ = run
    (panel,) = _cost_panels(res)
    assert panel["m"] == 3  # 90 ms at 30 fps
    keys = [f"{r['model']}/{r['stream']}" for r in res.table(3)]
    assert sorted(p["key"] for p in panel["points"]) == sorted(keys)
    front = pareto_front({p["key"]: (p["us"], p["rmse"]) for p in panel["points"]})
    fig = _cost_figure(plt, [panel], _stream_order(res, res.rows))
    try:
        (ax,) = [a for a in fig.axes if a.axison]
        assert ax.get_xscale() == "log"
        assert sorted(t.get_text() for t in ax.texts) == sorted(front)
        step = max(ax.get_lines(), key=lambda ln: len(ln.get_xdata()))  # the front's steps
        by_key = {p["key"]: p for p in panel["points"]}
        xs = [by_key[k]["us"] for k in front]
        assert list(step.get_xdata())[: len(front)] == pytest.approx(xs)
        fig.canvas.draw()
        box = ax.get_window_extent()
        boxes = [Text.get_window_extent(t) for t in ax.texts]  # the label, without its leader line
        for b in boxes:  # every label inside the axes, none on top of another
            assert box.contains(*b.p0) and box.contains(*b.p1)
        assert not any(a.overlaps(b) for i, a in enumerate(boxes) for b in boxes[i + 1 :])
        (legend,) = [a.get_legend() for a in fig.axes if a.get_legend()]
        assert not legend.get_window_extent().overlaps(box)
    finally:
        plt.close(fig)


def test_a_model_without_timing_is_left_out_and_named(run, tmp_path: Path) -> None:
    res, _ = run
    gone = res.table(3)[0]
    rows = [dict(r, step_us_p50=NAN) if r is gone else r for r in res.rows]
    out = write_report(dataclasses.replace(res, rows=rows), tmp_path / "r")
    key = f"{gone['model']}/{gone['stream']}"
    md = (out / "report.md").read_text(encoding="utf-8")
    caption = md[md.index("## Accuracy against cost") : md.index("## Error against lookahead")]
    assert "no step timing" in caption and key.replace("_", "\\_") in caption
    (panel,) = _cost_panels(dataclasses.replace(res, rows=rows))
    assert key not in {p["key"] for p in panel["points"]} and panel["missing"] == [key]


def test_warnings_are_grouped_by_code_in_the_order_they_first_appear() -> None:
    from evaluation.report import _warning_groups

    w = [
        {"code": "b", "subject": "IMM/vis", "message": "1"},
        {"code": "a", "subject": "test", "message": "2"},
        {"code": "b", "subject": "KalmanCV/fk", "message": "3"},
        {"code": "b", "subject": "IMM/vis", "message": "4"},  # the same subject at another m
    ]
    assert _warning_groups(w) == [
        {"code": "b", "count": 3, "subjects": "IMM/vis, KalmanCV/fk"},
        {"code": "a", "count": 1, "subjects": "test"},
    ]
    assert _warning_groups([]) == []


def test_the_page_lists_each_warning_code_once_and_every_sentence_below(run, tmp_path: Path) -> None:
    import copy

    res = copy.copy(run[0])
    res.sections = {**res.sections, "warnings": [
        {"code": "skill_below_minus_one", "subject": "KalmanCA/vis", "message": "first sentence"},
        {"code": "too_few_test_samples", "subject": "test", "message": "second sentence"},
        {"code": "skill_below_minus_one", "subject": "KalmanCV/fk", "message": "third sentence"},
    ]}  # fmt: skip
    html = (write_report(res, tmp_path / "r") / "index.html").read_text(encoding="utf-8")
    top = html[html.index('<section id="warnings">') : html.index("<details>")]
    assert top.count("<li>") == 2 and "<strong>skill_below_minus_one</strong> ×2: KalmanCA/vis, KalmanCV/fk" in top
    full = html[html.index("<details>") : html.index("</details>")]
    assert "All 3 warnings in full" in full and full.count("<li>") == 3
    for sentence in ("first sentence", "second sentence", "third sentence"):
        assert sentence in full
