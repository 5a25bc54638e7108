"""The report's section "Across the link's delay": the ``delay_trace`` section of the results
(every model scored at each frame's own delay from an RTT trace or a delay model) rendered into
``index.html``, ``report.md`` and ``figures/error_vs_delay.png``.

A real run on the small dataset of ``tests.test_runner`` gives the rest of the report; the
section itself is made by hand, with known numbers: an RMSE interval of exactly 0.9–1.1 × the
RMSE, a model without a result in one bin, models without variance (NaN coverage), a bin without
a confidence set, a NaN spike cost; a second one has an empty spike bin. Without the section the
report is the one it was before the section existed.
"""

from __future__ import annotations

import base64
import copy
import html as html_lib
import json
import math
import re
from pathlib import Path

import pytest

from evaluation.report import (
    _delay_trace,
    _delay_trace_colours,
    _delay_trace_figure,
    _delay_trace_panels,
    _lookahead_panels,
    write_report,
)
from evaluation.runner import Results, RunConfig, run_benchmark
from tests.test_runner import CLASSICAL, FAST, make_dataset

NAN = float("nan")
LABELS = ("≤ p50", "p50–p90", "p90–p99", "> p99")
Q = {"p50": 83.0, "p90": 120.0, "p95": 160.0, "p99": 400.0}


def _stats(rmse: float, over: float, cover: float = NAN, ratio: float = NAN, n: int = 100) -> dict:
    """One model's numbers on a set of frames, with the MSE interval of RMSE × 0.9 … 1.1."""
    rad = math.radians
    return {
        "n": n,
        "mse": rad(rmse) ** 2,
        "mse_lo": rad(0.9 * rmse) ** 2,
        "mse_hi": rad(1.1 * rmse) ** 2,
        "rmse_deg": rmse,
        "mae_deg": 0.8 * rmse,
        "over_threshold": over,
        "coverage95": cover,
        "sd_ratio": ratio,
    }


def _model(name, stream, family, how, overall, bins, spike_cost, **extra) -> dict:
    return {
        "model": name,
        "stream": stream,
        "family": family,
        "how": how,
        "trained": None,
        "max_lookahead": None,
        "clamped": None,
        **extra,
        "overall": overall,
        "bins": bins,
        "spike_cost_deg": spike_cost,
    }


def hand_section(*, spike_empty: bool = False, fk: bool = True) -> dict:
    """A ``delay_trace`` section with known values (best overall first, as the runner orders them).

    IMM/vis gives variance in every bin; KalmanCV/kin has no result in p90–p99 and no coverage in
    the spike bin; the networks give no variance; Persistence/fk has a NaN spike cost. The spike
    bin has no confidence set. With ``spike_empty`` no frame lies beyond p99.
    """
    S = _stats
    models = [
        _model(
            "IMM", "vis", "classical", "horizon",
            S(1.5, 0.02, 0.94, 0.9, 1200),
            [S(1.0, 0.0, 0.96), S(1.4, 0.01, 0.95), S(2.2, 0.05, 0.9), S(4.0, 0.3, 0.7)],
            3.0,
        ),
        _model(
            "EncoderMH", "vis", "learned", "horizon",
            S(1.8, 0.03),
            [S(1.2, 0.0), S(1.5, 0.01), S(2.0, 0.04), S(6.5, 0.45)],
            5.3,
            max_lookahead=12, clamped=37,
        ),
        _model(
            "KalmanCV", "kin", "classical", "horizon",
            S(2.5, 0.06, 0.91, 0.8),
            [S(2.0, 0.02, 0.93), S(2.6, 0.05, 0.92), None, S(5.0, 0.35, NAN)],
            3.0,
        ),
        _model(
            "Encoder", "vis", "learned", "nearest",
            S(3.0, 0.1),
            [S(2.5, 0.05), S(3.1, 0.08), S(3.5, 0.12), S(9.0, 0.6)],
            6.5,
            trained=[1, 3],
        ),
        _model(
            "Persistence", "fk", "classical", "horizon",
            S(6.0, 0.4),
            [S(5.0, 0.3), S(6.0, 0.4), S(7.0, 0.5), S(12.0, 0.8)],
            NAN,
        ),
    ]  # fmt: skip
    if not fk:
        models = [m for m in models if m["stream"] != "fk"]
    ns = [600, 400, 150, 50]
    if spike_empty:
        ns[3] = 0
        for m in models:
            m["bins"][3] = None
            m["spike_cost_deg"] = NAN
    keys = [f"{m['model']}/{m['stream']}" for m in models]
    ranking_bins = []
    for b in range(4):
        have = [m for m in models if m["bins"][b]]
        ranking_bins.append([f"{m['model']}/{m['stream']}" for m in sorted(have, key=lambda m: m["bins"][b]["mse"])])
    mcs_bins = [["IMM/vis"], ["IMM/vis", "EncoderMH/vis"], ["EncoderMH/vis", "IMM/vis", "Encoder/vis"], None]
    edges = [0.0, Q["p50"], Q["p90"], Q["p99"], math.inf]
    return {
        "source": {
            "kind": "trace",
            "file": "traces/<b>at&t</b>|drive_1.csv",
            "model": None,
            "fitted": "lognormal:shift=54,median=80,sigma=0.3,p_spike=0.02,spike_median=400,burst=0.7",
            "summary": {
                "n": 18064,
                "lost": 238,
                "span_s": 3720.0,
                "step_s": 0.2,
                "min_ms": 31.0,
                "median_ms": 83.5,
                "p90_ms": 103.0,
                "p95_ms": 160.0,
                "p99_ms": 785.0,
                "max_ms": 4778.0,
                "share_over_2x": 0.04,
                "share_over_5x": 0.0123,
            },
        },
        "share": 1.0,
        "align": "cycle",
        "fps": 30.0,
        "threshold_deg": 5.0,
        "quantiles_ms": dict(Q),
        "bins": [
            {"label": LABELS[b], "lo_ms": edges[b], "hi_ms": edges[b + 1], "n": ns[b], "segments": 4} for b in range(4)
        ],
        "frames": sum(ns),
        "delay_ms_scored": {"min": 31.0, "median": 83.0, "p95": 160.0, "max": 4778.0},
        "trained_lookaheads": [1, 3],
        "models": models,
        "ranking": {"overall": keys, "bins": ranking_bins},
        "mcs": {"overall": ["IMM/vis", "EncoderMH/vis"], "bins": mcs_bins},
        "verdict": {
            "overall": "IMM/vis",
            "bins": [r[0] if r else None for r in ranking_bins],
            "fixed_m": [
                {"quantile": "p50", "delay_ms": 83.0, "lookahead": 3, "best": "IMM/vis", "rmse_deg": 1.2},
                {"quantile": "p95", "delay_ms": 160.0, "lookahead": 5, "best": "KalmanCA/vis", "rmse_deg": 2.5},
            ],
        },
        "skipped": [],
    }


def with_section(res: Results, section: dict | None) -> Results:
    out = copy.copy(res)
    out.sections = {k: v for k, v in res.sections.items() if k != "delay_trace"}
    if section is not None:
        out.sections["delay_trace"] = section
    return out


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> dict:
    res = run_benchmark(make_dataset(seed=2), RunConfig(models=CLASSICAL, **FAST))
    base = tmp_path_factory.mktemp("delay-trace")
    plain = write_report(res, base / "plain")
    traced = write_report(with_section(res, hand_section()), base / "traced")
    return {"res": res, "plain": plain, "traced": traced, "base": base}


def _read(out: Path) -> tuple[str, str]:
    return (out / "index.html").read_text(encoding="utf-8"), (out / "report.md").read_text(encoding="utf-8")


def _html_section(html: str) -> str:
    start = html.index('<section id="delay-trace">')
    return html[start : html.index("</section>", start) + len("</section>")]


def _md_section(md: str) -> str:
    start = md.index("## Across the link's delay")
    return md[start : md.index("\n## ", start + 3)]


def _html_tables(section: str) -> list[list[list[str]]]:
    """The section's tables as rows of cell texts (tags stripped, entities read)."""
    tables = []
    for t in re.findall(r"<table>(.*?)</table>", section, flags=re.S):
        rows = []
        for tr in re.findall(r"<tr[^>]*>(.*?)</tr>", t, flags=re.S):
            cells = re.findall(r"<t[dh][^>]*>(.*?)</t[dh]>", tr, flags=re.S)
            rows.append([html_lib.unescape(re.sub(r"<br>", " / ", re.sub(r"<(?!br>)[^>]+>", "", c))) for c in cells])
        tables.append(rows)
    return tables


def _md_tables(section: str) -> list[list[list[str]]]:
    tables, cur = [], None
    for line in section.splitlines():
        if line.startswith("|"):
            if cur is None:
                cur = []
                tables.append(cur)
            if not line.startswith("|---"):
                # the cells as a viewer shows them: HTML entities read (">" is written "&gt;")
                cur.append([html_lib.unescape(c.strip()) for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]])
        else:
            cur = None
    return tables


def _by_model(table: list[list[str]]) -> dict[str, list[str]]:
    return {r[0]: r[1:] for r in table[1:]}


# -- where the section stands and what it holds -------------------------------------------------
def test_the_section_and_its_figure_stand_after_the_lookahead_figure(run) -> None:
    html, md = _read(run["traced"])
    data = (run["traced"] / "figures" / "error_vs_delay.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert base64.b64encode(data).decode("ascii") in _html_section(html)  # embedded in the section
    at = html.index('<section id="delay-trace">')
    assert html.index('<section id="verdict">') < html.index('<section id="ablation">') < at
    assert at < html.index('<section id="run">') < html.index('<section id="tables">')
    assert html.count("<h2>Across the link's delay</h2>") == 1
    at = md.index("## Across the link's delay")
    assert md.index("## Verdict") < md.index("## Error against lookahead") < at < md.index("## Paper's Table 2")
    assert md.count("](figures/error_vs_delay.png)") == 1  # in the section, not again in the closing list
    assert "](figures/error_vs_delay.png)" in _md_section(md)


def test_the_sentences_say_where_the_delays_came_from(run) -> None:
    html, md = _read(run["traced"])
    sec = html_lib.unescape(re.sub(r"<[^>]+>", "", _html_section(html)))
    for text in (
        "Delays from the RTT trace traces/<b>at&t</b>|drive_1.csv: 18064 RTTs over 3720 s, 238 lost;"
        " median 84 ms, p95 160 ms, p99 785 ms, max 4778 ms; 1.2 % of its samples over 5× the median.",
        "The model fitted to it: lognormal:shift=54,median=80,sigma=0.3,p_spike=0.02,spike_median=400,burst=0.7.",
        "D_n = 1 × its RTT (the round trip), the trace laid out over each test session from an offset of its own;"
        " 1200 frames scored, D from 31 to 4778 ms (median 83 ms, p95 160 ms).",
    ):
        assert text in sec, text
    # a file name is text in both outputs, never markup
    assert "<b>at&t</b>" not in html and "&lt;b&gt;at&amp;t&lt;/b&gt;" in html
    assert r"traces/&lt;b&gt;at&amp;t&lt;/b&gt;\|drive\_1.csv" in _md_section(md)


def test_a_delay_model_is_named_instead_of_a_trace(run) -> None:
    sec = hand_section()
    sec["source"] = {
        "kind": "model",
        "file": None,
        "model": "lognormal:shift=40,median=80",
        "fitted": None,
        "summary": None,
    }
    sec["share"] = 0.5
    ctx = _delay_trace(with_section(run["res"], sec))
    first, second = ctx["source_lines"]
    assert first == "Delays drawn from the model lognormal:shift=40,median=80, a fresh series for every test session."
    assert "D_n = 0.5 × its RTT (one way);" in second and "trace" not in second
    # without a fixed-m network there is nothing to say of the m the networks were trained at
    sec["models"] = [m for m in sec["models"] if m["how"] != "nearest"]
    assert not any("Fixed-m" in s for s in _delay_trace(with_section(run["res"], sec))["notes"])


def test_the_verdicts_at_each_frames_delay_and_at_one_fixed_delay(run) -> None:
    html, md = _read(run["traced"])
    ctx = _delay_trace(with_section(run["res"], hand_section()))
    own, fixed = ctx["own"], ctx["fixed"]
    assert own[0] == (
        "Over all 1200 frames, each at its own delay: IMM/vis leads with RMSE 1.50° (95 % interval 1.35–1.65°),"
        " 30.6 % lower MSE than EncoderMH/vis; 2.0 % of its frames off by more than 5°."
    )  # 1 − 1.5² / 1.8² = 0.306
    assert own[1] == "The 95 % model confidence set over all frames holds 2 of 5: IMM/vis, EncoderMH/vis."
    assert own[2:] == [
        "≤ p50 (≤ 83 ms, 600 frames): IMM/vis leads, RMSE 1.00°.",
        "p50–p90 (83–120 ms, 400 frames): IMM/vis leads, RMSE 1.40°.",
        "p90–p99 (120–400 ms, 150 frames): EncoderMH/vis leads, RMSE 2.00°.",
        "> p99 (> 400 ms, 50 frames): IMM/vis leads, RMSE 4.00°.",
    ]
    assert fixed == [
        "At the delay's p50, 83 ms → m = 3 (100 ms ahead): IMM/vis leads, RMSE 1.20°; the same leader as at each"
        " frame's own delay.",
        "At the delay's p95, 160 ms → m = 5 (167 ms ahead): KalmanCA/vis leads, RMSE 2.50°; at each frame's own"
        " delay IMM/vis leads.",
    ]
    notes = ctx["notes"]
    assert any(
        s.startswith("Fixed-m networks (Encoder/vis) were trained at m = 1, 3 (33, 100 ms ahead)") for s in notes
    )
    assert "EncoderMH/vis forecasts at most m = 12 ahead (400 ms): on 37 of the 1200 frames" in " ".join(notes)
    # both outputs carry every sentence, side by side in the page
    sec_h, sec_m = html_lib.unescape(_html_section(html)), _md_section(md)
    for s in own + fixed + notes:
        assert f"<li>{s}</li>" in sec_h or f'<p class="note">{s}</p>' in sec_h, s
    assert sec_h.index("At each frame's own delay") < sec_h.index("At one fixed delay") < sec_h.index("<table>")
    assert '<div class="grid">' in sec_h
    assert "- The 95 % model confidence set over all frames holds 2 of 5: IMM/vis, EncoderMH/vis." in sec_m
    assert "- p90–p99 (120–400 ms, 150 frames): EncoderMH/vis leads, RMSE 2.00°." in sec_m


#: The errors table as it must read: RMSE per bin with the rank there, † in the bin's MCS.
ERRORS = {
    "IMM/vis": ["any horizon", "1.500 (1.350–1.650)†",
                "1.000 (1)†", "1.400 (1)†", "2.200 (2)†", "4.000 (1)", "+3.000"],
    "EncoderMH/vis": ["any horizon up to m = 12", "1.800 (1.620–1.980)†",
                      "1.200 (2)", "1.500 (2)†", "2.000 (1)†", "6.500 (3)", "+5.300"],
    "KalmanCV/kin": ["any horizon", "2.500 (2.250–2.750)",
                     "2.000 (3)", "2.600 (3)", "–", "5.000 (2)", "+3.000"],
    "Encoder/vis": ["nearest m of 1, 3", "3.000 (2.700–3.300)",
                    "2.500 (4)", "3.100 (4)", "3.500 (3)†", "9.000 (4)", "+6.500"],
    "Persistence/fk": ["any horizon", "6.000 (5.400–6.600)",
                       "5.000 (5)", "6.000 (5)", "7.000 (4)", "12.000 (5)", "–"],
}  # fmt: skip
#: The second table: share over 5° overall and in the spike bin, 95 % coverage overall and per bin.
CALIBRATION = {
    "IMM/vis": ["2.0", "30.0", "94.0", "96.0", "95.0", "90.0", "70.0", "0.90"],
    "EncoderMH/vis": ["3.0", "45.0", "–", "–", "–", "–", "–", "–"],
    "KalmanCV/kin": ["6.0", "35.0", "91.0", "93.0", "92.0", "–", "–", "0.80"],
    "Encoder/vis": ["10.0", "60.0", "–", "–", "–", "–", "–", "–"],
    "Persistence/fk": ["40.0", "80.0", "–", "–", "–", "–", "–", "–"],
}


def test_the_error_table_shows_the_hand_values_in_both_outputs(run) -> None:
    html, md = _read(run["traced"])
    (errors, _), (errors_md, _) = _html_tables(_html_section(html)), _md_tables(_md_section(md))
    assert errors[0] == [
        "model", "how", "all frames / RMSE (deg), 95 % interval",
        "≤ p50 / ≤ 83 ms / n = 600", "p50–p90 / 83–120 ms / n = 400", "p90–p99 / 120–400 ms / n = 150",
        "> p99 / > 400 ms / n = 50", "spike cost (deg)",
    ]  # fmt: skip
    assert list(_by_model(errors)) == list(ERRORS)  # best overall first
    assert _by_model(errors) == ERRORS
    assert errors_md[0][3:7] == ["≤ p50: ≤ 83 ms, n = 600", "p50–p90: 83–120 ms, n = 400",
                                 "p90–p99: 120–400 ms, n = 150", "> p99: > 400 ms, n = 50"]  # fmt: skip
    assert {k.replace("\\_", "_"): v for k, v in _by_model(errors_md).items()} == ERRORS
    # the members of a bin's confidence set are bold in the page
    sec = _html_section(html)
    assert "<td><strong>2.200 (2)†</strong></td>" in sec and "<td>4.000 (1)</td>" in sec


def test_the_calibration_table_shows_the_hand_values_in_both_outputs(run) -> None:
    html, md = _read(run["traced"])
    (_, calib), (_, calib_md) = _html_tables(_html_section(html)), _md_tables(_md_section(md))
    assert calib[0][:4] == ["model", "> 5° / all frames (%)", "> 5° / > p99 (%)", "cover95 (%) / all frames"]
    assert calib[0][4:8] == [
        f"cover95 (%) / {lab} / {r}" for lab, r in zip(LABELS, ("≤ 83 ms", "83–120 ms", "120–400 ms", "> 400 ms"))
    ]
    assert _by_model(calib) == CALIBRATION
    assert _by_model(calib_md) == CALIBRATION


def test_nan_and_none_render_as_a_dash_and_never_as_nan(run) -> None:
    html, md = _read(run["traced"])
    for text in (re.sub(r'src="data:[^"]*"', "", _html_section(html)), _md_section(md)):
        assert "nan" not in text.lower().replace("nanmedian", "") and "None" not in text and "inf" not in text
    sec = hand_section()
    sec["models"][0]["overall"] |= {"rmse_deg": NAN, "mse": NAN, "mse_lo": None, "mse_hi": NAN, "over_threshold": None}
    sec["quantiles_ms"]["p99"] = NAN
    sec["bins"][3]["lo_ms"] = NAN
    sec["verdict"]["fixed_m"][1] |= {"best": None, "rmse_deg": NAN, "delay_ms": None}
    ctx = _delay_trace(with_section(run["res"], sec))
    assert ctx["error_rows"][0]["cells"][0]["text"] == "–†"
    assert ctx["calib_rows"][0]["over_all"] == "–"
    assert ctx["bins"][3]["range"] == "–"
    # no gap to the runner-up without an MSE, no interval without its ends
    assert ctx["own"][0] == (
        "Over all 1200 frames, each at its own delay: IMM/vis leads with RMSE –; – % of its frames off by more than 5°."
    )
    assert ctx["fixed"][1] == "At the delay's p95, – ms → m = 5 (167 ms ahead): no fixed-lookahead result at this m."


def test_without_the_section_the_report_is_unchanged(run) -> None:
    """The section adds one block to each output and one figure, and changes nothing else (the
    report of a run without it is byte for byte the one from before the section existed: checked
    against that version's output when the section was added)."""
    plain_html, plain_md = _read(run["plain"])
    html, md = _read(run["traced"])
    assert "delay-trace" not in plain_html and "Across the link" not in plain_md
    assert html.replace(_html_section(html) + "\n\n", "") == plain_html
    assert md.replace("\n" + _md_section(md), "", 1) == plain_md
    # where the section goes in, the report without it reads as it did before there was one: the
    # lookahead figure's section, two empty lines, the run's section (and in report.md the
    # lookahead caption, one empty line, the paper's table)
    assert '</figcaption></figure>\n</section>\n\n\n<section id="run">' in plain_html
    caption = plain_md.index("## Error against lookahead")
    assert re.match(r"## Error against lookahead\n\n!\[[^\n]*\n\n[^\n]+\n\n## Paper's Table 2", plain_md[caption:])
    assert not (run["plain"] / "figures" / "error_vs_delay.png").exists()
    for f in (run["plain"] / "figures").iterdir():  # the other figures are the same pictures
        assert f.read_bytes() == (run["traced"] / "figures" / f.name).read_bytes(), f.name
    assert sorted(p.name for p in (run["traced"] / "figures").iterdir()) == sorted(
        [p.name for p in (run["plain"] / "figures").iterdir()] + ["error_vs_delay.png"]
    )


def test_read_back_from_results_json_the_section_reads_the_same(run, tmp_path: Path) -> None:
    """In results.json NaN and inf are null: rendered from there the section says the same."""
    doc = json.loads((run["traced"] / "results.json").read_text(encoding="utf-8"))
    sec = doc["delay_trace"]
    assert sec["bins"][3]["hi_ms"] is None and sec["models"][1]["overall"]["coverage95"] is None
    again = write_report(with_section(run["res"], sec), tmp_path / "r")
    html, md = _read(again)
    assert _html_section(html) == _html_section(_read(run["traced"])[0])
    assert _md_section(md) == _md_section(_read(run["traced"])[1])


def test_an_empty_spike_bin(run, tmp_path: Path) -> None:
    out = write_report(with_section(run["res"], hand_section(spike_empty=True, fk=False)), tmp_path / "r")
    html, md = _read(out)
    errors, calib = _html_tables(_html_section(html))
    assert errors[0][6] == "> p99 / > 400 ms / n = 0"
    assert [r[-2:] for r in errors[1:]] == [["–", "–"]] * 4  # no RMSE in the bin, no spike cost
    assert [r[2] for r in calib[1:]] == ["–"] * 4 and _by_model(calib)["IMM/vis"][6] == "–"
    assert "> p99 (> 400 ms, 0 frames): no scored frames." in html_lib.unescape(_html_section(html))
    assert (out / "figures" / "error_vs_delay.png").exists() and "](figures/error_vs_delay.png)" in md


def test_skipped_models_are_named_and_a_section_without_models_says_so(run, tmp_path: Path) -> None:
    sec = hand_section()
    sec["skipped"] = [{"model": "Odd/vis", "reason": "non-finite forecasts on 3 scored frames"}]
    said = _delay_trace(with_section(run["res"], sec))["skipped"]
    assert said == ["Odd/vis: non-finite forecasts on 3 scored frames"]
    sec |= {"models": [], "ranking": {"overall": [], "bins": [[]] * 4}, "mcs": {"overall": None, "bins": [None] * 4}}
    sec["verdict"] |= {"overall": None, "bins": [None] * 4}
    out = write_report(with_section(run["res"], sec), tmp_path / "r")
    html, md = _read(out)
    section = html_lib.unescape(_html_section(html))
    assert "No model was scored at the frames' own delays." in section and "<table>" not in section
    assert "Not scored across the delay: Odd/vis: non-finite forecasts on 3 scored frames." in section
    assert not (out / "figures" / "error_vs_delay.png").exists() and "error_vs_delay" not in md


# -- the figure --------------------------------------------------------------------------------
def _draw(res: Results):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels, calib, labels = _delay_trace_panels(res)
    colours = _delay_trace_colours(plt, _lookahead_panels(res), panels)
    return plt, _delay_trace_figure(plt, panels, calib, labels, colours), colours


def _crowded() -> dict:
    """The hand section with eight more networks of long names: too many for the free cells."""
    sec = hand_section()
    for i in range(8):
        sec["models"].append(copy.deepcopy(sec["models"][3]) | {"model": f"StackingEnsembleVariant{i}"})
    return sec


@pytest.mark.parametrize(
    "case",
    ["legend-in-a-free-cell", "legend-below", "crowded-legend-below"],
)
def test_the_figure_has_a_panel_per_stream_and_a_calibration_panel(run, case: str) -> None:
    fk = case != "legend-below"
    sec = _crowded() if case.startswith("crowded") else hand_section(fk=fk)
    res = with_section(run["res"], sec)
    plt, fig, colours = _draw(res)
    try:
        axes = [ax for ax in fig.axes if ax.axison]
        streams = ["vis", "kin", "fk"] if fk else ["vis", "kin"]  # the run's order of its streams
        titles = [f"stream {s}" for s in streams] + ["calibration: 95 % interval coverage"]
        assert [ax.get_title() for ax in axes] == titles
        models = {s: [m for m in sec["models"] if m["stream"] == s] for s in streams}
        for ax, s in zip(axes, streams):
            assert ax.get_yscale() == "log"
            lines = ax.get_lines()
            assert len(lines) == len(models[s])  # one line per model, by name
            for line, m in zip(lines, sorted(models[s], key=lambda m: m["model"])):
                want = [b["rmse_deg"] if b else NAN for b in m["bins"]]  # a gap where the bin has none
                assert list(line.get_ydata()) == pytest.approx(want, nan_ok=True)
                assert line.get_linestyle() == ("-" if m["family"] == "learned" else "--")
                assert line.get_color() == colours[m["model"]]
            labels = [t.get_text() for t in ax.get_xticklabels()]
            assert labels == ["≤ 83 ms\nn = 600", "83–120 ms\nn = 400", "120–400 ms\nn = 150", "> 400 ms\nn = 50"]
        calib = axes[-1]
        cover = [ln for ln in calib.get_lines() if len(ln.get_xdata()) == 4]
        assert [y for ln in cover for y in ln.get_ydata()] == pytest.approx(
            [0.96, 0.95, 0.9, 0.7, 0.93, 0.92, NAN, NAN], nan_ok=True
        )  # IMM/vis and KalmanCV/kin, the models that give variance; none of the others
        assert [ln.get_color() for ln in cover] == [colours["IMM"], colours["KalmanCV"]]
        assert [ln.get_marker() for ln in cover] == ["o", "s"]  # by stream: vis, kin
        assert any(list(ln.get_ydata()) == [0.95, 0.95] for ln in calib.get_lines())  # the nominal level
        assert calib.get_yscale() == "linear" and calib.get_ylim()[1] <= 1.05
        assert len({ax.get_ylim() for ax in axes[:-1]}) == 1  # the same RMSE axis in every panel
        fig.canvas.draw()
        (legend,) = fig.legends
        box = legend.get_window_extent()
        assert not any(box.overlaps(ax.get_window_extent()) for ax in axes)
        assert fig.bbox.x0 - 1 <= box.x0 and box.x1 <= fig.bbox.x1 + 1 and box.y0 >= fig.bbox.y0 - 1
        names = [t.get_text() for t in legend.get_texts()]
        # classical first, then learned, each by name
        models = ["IMM", "KalmanCV", "Persistence", "Encoder", "EncoderMH"]
        if not fk:
            models.remove("Persistence")
        if case.startswith("crowded"):
            models += [f"StackingEnsembleVariant{i}" for i in range(8)]
        assert names[: len(models) + 1] == [*models, "classical"]
        if case != "legend-in-a-free-cell":  # below the grid
            assert box.y1 <= min(ax.get_window_extent().y0 for ax in axes)
        assert "nominal 0.95" in names
    finally:
        plt.close(fig)


def test_a_model_has_the_colour_it_has_in_the_lookahead_figure(run) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from evaluation.report import _lookahead_figure

    res = with_section(run["res"], hand_section())
    _, fig, colours = _draw(res)
    plt.close(fig)
    fig = _lookahead_figure(plt, _lookahead_panels(res), [3], 30.0)
    try:
        (legend,) = fig.legends
        seen = {
            t.get_text(): h.get_color()
            for t, h in zip(legend.get_texts(), legend.legend_handles)
            if isinstance(h, matplotlib.lines.Line2D)
        }
        for name in ("IMM", "KalmanCV", "Persistence"):
            assert colours[name] == seen[name], name
        assert colours["Encoder"] not in seen.values()  # one scored only across the delay gets its own
    finally:
        plt.close(fig)
