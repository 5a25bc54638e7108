"""The report of a run: ``index.html`` (self-contained), ``report.md``, ``results.json``,
``results.csv`` and ``figures/*.png``, rendered from a ``Results`` object.

Nothing is computed here that changes a number: the figures and tables show what the runner
measured. Every name that comes from a dataset or a config (dataset, session, object, model
names, reasons) is escaped wherever it goes: by Jinja2's autoescaping in the HTML, by ``_md``
in ``report.md`` (which viewers often render as HTML: no raw HTML, links, emphasis or table
breaks can come from a name) and by ``_tex`` in figure texts (a ``$`` would start matplotlib's
mathtext, and a malformed one would stop the report). The report folder is written under a
temporary name and moved into place; an existing non-empty folder is refused unless
``force``.

A run on a dataset without ψ sessions (only glove/robot pairs, ``dataset.mapping_only``) has no
rows: its report says so and holds the run's facts, the mapping comparison and the glove PCA
alone.
"""

from __future__ import annotations

import base64
import csv
import io
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from evaluation._io import atomic_folder, refuse_non_empty
from evaluation.runner import ROW_FIELDS, Results

__all__ = ["PAPER_TABLE2", "jsonable", "pareto_front", "verdict", "write_report"]

#: The paper's Table 2: test MSE / MAE on min-max normalised ψ at m = 1.
PAPER_TABLE2 = {
    "kin": {"label": "Kinaesthetic", "mse": 0.001619, "mae": 0.0144},
    "vis": {"label": "Visual", "mse": 0.006, "mae": 0.02},
    "both": {"label": "Ensemble", "mse": 0.000937, "mae": 0.008641},
}

#: Which of our rows stands for each line of the paper's Table 2.
PAPER_ROWS = {"vis": ("Encoder", "vis"), "kin": ("Encoder", "kin"), "both": ("StackingEnsemble", "both")}


def jsonable(obj: Any) -> Any:
    """Plain JSON values: NaN and inf become null, numpy values plain numbers/lists."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return jsonable(obj.item())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def _delay_label(entry: dict[str, Any]) -> str:
    lo, hi = entry["delay_ms_min"], entry["delay_ms_max"]
    return f"{lo:.1f} ms" if lo == hi else f"{lo:.1f}–{hi:.1f} ms ({len(entry['delays_ms'])} delays)"


#: Characters of a name that Markdown (or the HTML a viewer makes of it) would read as syntax.
_MD_ESCAPES = str.maketrans(
    {
        "&": "&amp;",
        "<": "&lt;",
        ">": "&gt;",
        "\\": "\\\\",
        "`": "\\`",
        "|": "\\|",
        "*": "\\*",
        "_": "\\_",
        "[": "\\[",
        "]": "\\]",
        "#": "\\#",
    }
)


def _md(value: Any) -> str:
    """``value`` as text for a line or a table cell of ``report.md``.

    Line breaks become spaces (a name cannot end a table row or start a heading); ``&``, ``<``
    and ``>`` become HTML entities (no tag, comment or autolink); ``\\ ` | * _ [ ] #`` are
    backslash-escaped (no code span, cell break, emphasis, link, image or heading).
    """
    return " ".join(str(value).splitlines()).translate(_MD_ESCAPES)


def _tex(value: Any) -> str:
    """``value`` as literal matplotlib text: ``$`` escaped so that it never starts mathtext."""
    return str(value).replace("$", r"\$")


def _fmt(v: Any, spec: str = ".4g") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if isinstance(v, float):
        return format(v, spec)
    return str(v)


def verdict(results: Results) -> list[str]:
    """Plain sentences drawn from the numbers only: who leads at each m, by how much, with its
    interval; which models the confidence set keeps; the DM test between the best learned and
    the best classical model."""
    lines = []
    for m_str, st in results.statistics.items():
        m = int(m_str)
        if not st:
            continue
        table = {f"{r['model']}/{r['stream']}": r for r in results.table(m)}
        best = table[st["best"]]
        ordered = sorted(table.values(), key=lambda r: r["mse"])
        runner_up = ordered[1] if len(ordered) > 1 else None
        s = (
            f"m = {m} ({m / results.dataset['fps'] * 1000:.0f} ms ahead): {st['best']} leads with RMSE"
            f" {best['rmse_deg']:.2f}° (MSE {best['mse']:.3g} rad², 95 % interval"
            f" {best['mse_lo']:.3g}–{best['mse_hi']:.3g})"
        )
        if runner_up is not None:
            gap = 100.0 * (runner_up["mse"] - best["mse"]) / runner_up["mse"]
            s += f", {gap:.1f} % lower MSE than {runner_up['model']}/{runner_up['stream']}"
        if math.isfinite(best.get("skill", math.nan)):
            s += f"; skill over persistence {best['skill']:.2f}"
        lines.append(s + ".")
        inc = st["mcs"]["included"]
        lines.append(
            f"m = {m}: the {100 * (1 - st['mcs']['size']):.0f} % model confidence set holds {len(inc)} of"
            f" {len(table)} models: {', '.join(inc)}."
        )
        if "dm" in st:
            dm = st["dm"]
            better = dm["first"] if dm["mean_diff"] < 0 else dm["second"]
            sig = "significant" if dm["pvalue"] < 0.05 else "not significant"
            lines.append(
                f"m = {m}: best learned {dm['first']} vs best classical {dm['second']}: {better} is more"
                f" accurate, DM (HLN) statistic {dm['statistic']:.2f}, p = {dm['pvalue']:.3g} ({sig} at 5 %)."
            )
    return lines


# -- accuracy against cost, error against lookahead ----------------------------------------------
def pareto_front(points: Mapping[str, tuple[float, float]]) -> list[str]:
    """The keys of the points that no other point dominates, cheapest first.

    Parameters
    ----------
    points : mapping of str to (float, float)
        ``key -> (cost, error)``: here a model's step latency p50 (µs) and its RMSE (deg).
        Lower is better in both.

    Returns
    -------
    list of str
        The non-dominated keys by increasing cost (ties by key). A point dominates another when
        it is no worse in both and strictly better in one: of two models equally fast, the less
        accurate is dominated, and of two equally accurate, the slower. Two points equal in
        both are kept together (neither is better). A point whose cost or error is not a finite
        number (a model without timing) takes no part: it is neither on the front nor does it
        push another off it.

    Examples
    --------
    >>> pareto_front({"a": (1.0, 3.0), "b": (2.0, 1.0), "c": (3.0, 2.0)})
    ['a', 'b']
    """
    finite = sorted(
        ((c, e, k) for k, (c, e) in points.items() if math.isfinite(c) and math.isfinite(e)),
        key=lambda p: (p[0], p[1], p[2]),
    )
    front: list[tuple[float, float, str]] = []
    for c, e, k in finite:
        # sorted by cost, then error: a point is kept if it is more accurate than every cheaper
        # (or equally cheap, listed earlier) point, or if it ties exactly with the last one kept
        if not front or e < front[-1][1] or (c, e) == front[-1][:2]:
            front.append((c, e, k))
    return [k for _, _, k in front]


def _cost_lookaheads(results: Results) -> list[int]:
    """The m the delay analysis needs (those that have rows); the smallest scored m otherwise."""
    have = {r["lookahead"] for r in results.rows if r["object"] == "all"}
    ms = sorted({int(e["lookahead"]) for e in results.delay.get("entries", []) if int(e["lookahead"]) in have})
    return ms or sorted(have)[:1]


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


def _rmse_deg(mse: Any) -> float:
    """RMSE (deg) of an MSE (rad²); an interval's ends map through it too (it is monotone)."""
    return math.degrees(math.sqrt(mse)) if _finite(mse) and mse >= 0 else math.nan


def _cost_points(results: Results, m: int) -> tuple[list[dict[str, Any]], list[str], list[str]]:
    """The points of the accuracy-against-cost panel at ``m``: one per model and stream, with
    its step latency p50 (µs), RMSE and the RMSE's 95 % interval (deg); then the names left out
    because they have no step timing, and those left out because they have no score."""
    points, untimed, unscored = [], [], []
    for r in results.table(m):
        key = f"{r['model']}/{r['stream']}"
        if not _finite(r.get("mse")):
            unscored.append(key)
            continue
        if not (_finite(r.get("step_us_p50")) and r["step_us_p50"] > 0):
            untimed.append(key)
            continue
        points.append(
            {
                "key": key,
                "stream": r["stream"],
                "family": r["family"],
                "us": float(r["step_us_p50"]),
                "rmse": _rmse_deg(r["mse"]),
                "lo": _rmse_deg(r.get("mse_lo")),
                "hi": _rmse_deg(r.get("mse_hi")),
            }
        )
    return points, untimed, unscored


def _delay_words(entry: dict[str, Any]) -> str:
    """The delays of one entry of the delay analysis, as a phrase: "the 95.0 ms delay"."""
    lo, hi = entry["delay_ms_min"], entry["delay_ms_max"]
    if lo == hi:
        return f"the {lo:.1f} ms delay"
    return f"the {len(entry['delays_ms'])} delays of {lo:.1f}–{hi:.1f} ms"


def _cost_panels(results: Results) -> list[dict[str, Any]]:
    """What the accuracy-against-cost figure and its caption show, one entry per delay m."""
    fps = results.dataset["fps"]
    delays = {int(e["lookahead"]): _delay_words(e) for e in results.delay.get("entries", [])}
    panels = []
    for m in _cost_lookaheads(results):
        points, missing, unscored = _cost_points(results, m)
        front = pareto_front({p["key"]: (p["us"], p["rmse"]) for p in points})
        by_key = {p["key"]: p for p in points}
        panels.append(
            {
                "m": m,
                "ms": m / fps * 1000,
                "delay": delays.get(m),
                "points": points,
                "front": [by_key[k] for k in front],
                "front_text": "; ".join(f"{k} ({by_key[k]['us']:.1f} µs, {by_key[k]['rmse']:.2f}°)" for k in front),
                "missing": missing,
                "unscored": unscored,
            }
        )
    return panels


def _stream_order(results: Results, rows: list[dict[str, Any]]) -> list[str]:
    """The streams of ``rows``: the observation streams in the run's order, then the combined ones
    (``both``, ``vis+fk``) in the order the rows first name them."""
    seen = list(dict.fromkeys(r["stream"] for r in rows))
    used = [s for s in results.streams.get("used", []) if s in seen]
    return used + [s for s in seen if s not in used]


def _lookahead_panels(results: Results) -> list[dict[str, Any]]:
    """One panel per stream: each model's RMSE and its 95 % interval (deg) against m."""
    rows = [r for r in results.rows if r["object"] == "all"]
    panels = []
    for stream in _stream_order(results, rows):
        series = []
        for model in sorted({r["model"] for r in rows if r["stream"] == stream}):
            rs = sorted((r for r in rows if (r["model"], r["stream"]) == (model, stream)), key=lambda r: r["lookahead"])
            series.append(
                {
                    "model": model,
                    "family": rs[0]["family"],
                    "m": [r["lookahead"] for r in rs],
                    "rmse": [_rmse_deg(r["mse"]) for r in rs],
                    "lo": [_rmse_deg(r.get("mse_lo")) for r in rs],
                    "hi": [_rmse_deg(r.get("mse_hi")) for r in rs],
                }
            )
        panels.append({"stream": stream, "series": series})
    return panels


def _cost_caption(panels: list[dict[str, Any]]) -> str:
    """What the accuracy-against-cost figure shows, its Pareto front in words and who is missing."""
    at = "; ".join(
        f"m = {p['m']} ({p['ms']:.0f} ms ahead" + (f", the lookahead of {p['delay']})" if p["delay"] else ")")
        for p in panels
    )
    s = (
        f"Test RMSE at {at} against the median time of one step, one point per model and stream (a model"
        " fed another stream is another predictor, with its own error and its own cost); the bar is the"
        " RMSE's 95 % interval (the square root of the MSE's). Lower left is better. The black steps are"
        " the Pareto front: the models that no other model beats in speed or accuracy without losing on"
        " the other, so each buys its accuracy at the least cost."
    )
    for p in panels:
        where = f" at m = {p['m']}" if len(panels) > 1 else ""
        if p["front_text"]:
            s += f" Front{where}, fastest first: {p['front_text']}."
        if p["missing"]:
            s += f" Not shown{where} (no step timing): {', '.join(p['missing'])}."
        if p["unscored"]:
            s += f" Not shown{where} (no score): {', '.join(p['unscored'])}."
    return s


#: How the error-against-lookahead figure is read.
_LOOKAHEAD_CAPTION = (
    "Test RMSE against the lookahead m, one panel per stream the models read (models with the same"
    " input side by side), one colour per model in every panel; dashed: classical filters, solid:"
    " learned models, each drawn at the m it was scored at; bands: 95 % intervals; dotted: the m of the"
    " link delay. The RMSE axis is logarithmic and the same in every panel."
)


#: Marker of each family in the accuracy-against-cost figure.
_FAMILY_MARKERS = {"classical": "o", "learned": "^"}


def _label_front(fig: Any, ax: Any, front: list[dict[str, Any]]) -> None:
    """Name each member of the Pareto front below and left of its point.

    Below and left of the front's steps lies no point and no part of the steps (a point there
    would dominate a member), so a label there hides no data, only perhaps an interval's bar;
    a label that would overlap one placed before is pushed further down, and the axes are
    widened until every label lies inside them.
    """
    from matplotlib.text import Text

    texts = [
        ax.annotate(
            _tex(p["key"]),
            (p["us"], p["rmse"]),
            xytext=(-6, -6),
            textcoords="offset points",
            ha="right",
            va="top",
            fontsize=7.5,
            bbox={"boxstyle": "square,pad=0.1", "fc": "white", "ec": "none", "alpha": 0.85},
            arrowprops={"arrowstyle": "-", "lw": 0.6, "color": "0.35", "shrinkA": 0, "shrinkB": 2},
            zorder=5,
        )
        for p in front
    ]

    def extent(t: Any, renderer: Any) -> Any:  # the text's own box, without its leader line
        return Text.get_window_extent(t, renderer)

    for _ in range(5):  # widening the axes moves the points: place again until all fit
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        placed: list[Any] = []
        for t in texts:
            dy = 0.0
            t.set_position((-6, -6))
            bb = extent(t, renderer)
            while any(bb.overlaps(q) for q in placed) and dy < 300:
                dy += 2.0
                t.set_position((-6, -6 - dy))
                bb = extent(t, renderer)
            placed.append(bb)
        box = ax.get_window_extent(renderer)
        out_x = max([0.0] + [box.x0 + 3 - b.x0 for b in placed])
        out_y = max([0.0] + [box.y0 + 3 - b.y0 for b in placed])
        if out_x <= 0 and out_y <= 0:
            return
        # lower the (log) limits by the share of the axes the labels stick out (at most 40 %)
        for lim, setter, out, size in (
            (ax.get_xlim(), ax.set_xlim, out_x, box.width),
            (ax.get_ylim(), ax.set_ylim, out_y, box.height),
        ):
            f = min(0.4, out / size)
            lo, hi = math.log10(lim[0]), math.log10(lim[1])
            setter(10 ** (lo - f / (1 - f) * (hi - lo)), lim[1])


def _plain_log_ticks(axis: Any) -> None:
    """Ticks at 1, 2 and 5 of each decade, written as plain numbers (0.5, 2, 10, not 10⁰)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    axis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    axis.set_minor_formatter(NullFormatter())


def _log_limits(values: list[float], low_room: float, high_room: float) -> tuple[float, float]:
    """Log-axis limits around the positive ``values``, with room below and above (a share of
    the decades they span, at least a third of a decade in all)."""
    v = [x for x in values if _finite(x) and x > 0]
    if not v:  # nothing a log axis can show (every RMSE 0): any decade will do
        return 0.1, 10.0
    lo, hi = math.log10(min(v)), math.log10(max(v))
    span = max(hi - lo, 1 / 3)
    return 10 ** (lo - low_room * span), 10 ** (hi + high_room * span)


def _cost_figure(plt: Any, panels: list[dict[str, Any]], stream_order: list[str]) -> Any:
    """RMSE (deg) against step latency p50 (µs, log), one point per model and stream, the RMSE's
    interval as a bar, the Pareto front as steps with its members named; one panel per delay m."""
    shown = {p["stream"] for panel in panels for p in panel["points"]}
    streams = [s for s in stream_order if s in shown]
    pts = [p for panel in panels for p in panel["points"]]
    # room on the left of the fastest and below the most accurate for the front's labels
    xlim = _log_limits([p["us"] for p in pts], 0.3, 0.12)
    ylim = _log_limits([v for p in pts for v in (p["lo"], p["hi"], p["rmse"])], 0.12, 0.05)
    colours = {s: plt.get_cmap("tab10")(i % 10) for i, s in enumerate(streams)}
    fig, axes = plt.subplots(1, len(panels), figsize=(9.4 if len(panels) == 1 else 4.8 * len(panels), 4.6), sharey=True)
    axes = np.atleast_1d(axes)
    for ax, panel in zip(axes, panels):
        on_front = {p["key"] for p in panel["front"]}
        for p in panel["points"]:
            front = p["key"] in on_front
            yerr = [[max(0.0, p["rmse"] - p["lo"])], [max(0.0, p["hi"] - p["rmse"])]] if _finite(p["lo"]) else None
            ax.errorbar(
                [p["us"]],
                [p["rmse"]],
                yerr=yerr,
                fmt=_FAMILY_MARKERS.get(p["family"], "s"),
                ms=6 if front else 4.5,
                color=colours[p["stream"]],
                mec="k" if front else colours[p["stream"]],
                mew=0.8,
                elinewidth=0.8,
                capsize=2,
                alpha=1.0 if front else 0.55,
                zorder=4 if front else 3,
            )
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlim(xlim)
        ax.set_ylim(ylim)
        _plain_log_ticks(ax.xaxis)
        _plain_log_ticks(ax.yaxis)
        if panel["front"]:
            xs = [p["us"] for p in panel["front"]]
            ys = [p["rmse"] for p in panel["front"]]
            # the best RMSE a latency budget buys: constant from one member to the next, on to
            # the right edge after the most accurate one
            ax.step(xs + [xlim[1]], ys + ys[-1:], where="post", color="k", lw=1.1, zorder=2)
        title = f"m = {panel['m']} ({panel['ms']:.0f} ms ahead)"
        if panel["delay"]:
            title += f"\nthe lookahead of {panel['delay']}"
        ax.set_title(_tex(title), fontsize=9)
        ax.set_xlabel("step latency p50 (µs, log)")
        ax.grid(True, which="both", alpha=0.25)
    axes[0].set_ylabel("test RMSE (deg, log)")
    handles = [
        plt.Line2D([], [], ls="", marker="s", ms=7, color=colours[s], label=_tex(f"stream {s}")) for s in streams
    ]
    families = sorted({p["family"] for panel in panels for p in panel["points"]})
    handles += [
        plt.Line2D([], [], ls="", marker=_FAMILY_MARKERS.get(f, "s"), ms=6, mfc="none", color="k", label=_tex(f))
        for f in families
    ]
    handles.append(plt.Line2D([], [], color="k", lw=1.1, marker="o", mfc="none", label="Pareto front"))
    axes[-1].legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False)
    fig.tight_layout()
    for ax, panel in zip(axes, panels):
        _label_front(fig, ax, panel["front"])
    return fig


def _model_order(series: Any) -> list[tuple[bool, str]]:
    """The models of ``series`` (dicts with ``model`` and ``family``) as (learned?, name):
    classical first, then learned, each by name — the order the figures give colours in."""
    return sorted({(s["family"] != "classical", s["model"]) for s in series})


def _model_colours(plt: Any, models: list[tuple[bool, str]]) -> dict[str, Any]:
    """One colour per model name, in the order of ``models`` (``_model_order``): the ten strong
    colours of tab20, then their light ones. The figures that draw a model in several panels
    or beside another figure give it the same colour."""
    cmap = plt.get_cmap("tab20")
    order = [*range(0, 20, 2), *range(1, 20, 2)]  # the ten strong colours, then their light ones
    return {name: cmap(order[i % 20]) for i, (_, name) in enumerate(models)}


def _lookahead_figure(plt: Any, panels: list[dict[str, Any]], delay_m: list[int], fps: float) -> Any:
    """RMSE (deg, log) against m, one panel per stream, intervals as bands; one colour per model
    in every panel, one legend for all of them in a free cell of the grid or below it."""
    models = _model_order(s for panel in panels for s in panel["series"])
    colours = _model_colours(plt, models)
    n = len(panels)
    ncols = min(3, n)
    nrows = math.ceil(n / ncols)
    free = nrows * ncols - n  # cells of the grid left empty: the legend goes there
    n_handles = len(models) + 3 + bool(delay_m)
    below = 0.0 if free else 0.12 + 0.18 * math.ceil(n_handles / 5)  # inches under the grid for the legend
    height = 2.7 * nrows + below
    fig, axes = plt.subplots(nrows, ncols, figsize=(9.4, height), sharex=True, sharey=True, squeeze=False)
    cells = list(axes.flat)
    for ax, panel in zip(cells, panels):
        for s in panel["series"]:
            c = colours[s["model"]]
            ls = "-" if s["family"] == "learned" else "--"
            ax.plot(s["m"], s["rmse"], marker="o", ms=3, lw=1.2, ls=ls, color=c)
            lo, hi = np.asarray(s["lo"], float), np.asarray(s["hi"], float)
            ok = np.isfinite(lo) & np.isfinite(hi)
            ax.fill_between(np.asarray(s["m"])[ok], lo[ok], hi[ok], color=c, alpha=0.13, lw=0)
        for m in delay_m:
            ax.axvline(m, color="0.3", ls=":", lw=1)
        ax.set_title(_tex(f"stream {panel['stream']}"), fontsize=9)
        ax.set_yscale("log")
        _plain_log_ticks(ax.yaxis)
        ax.grid(True, which="both", alpha=0.25)
    ms = sorted({m for panel in panels for s in panel["series"] for m in s["m"]})
    for i, ax in enumerate(cells[:n]):
        ax.set_xticks(ms)
        if i % ncols == 0:
            ax.set_ylabel("test RMSE (deg)")
        if i >= n - ncols:  # the lowest panel of its column
            ax.set_xlabel(f"lookahead m (frames of {1000 / fps:.0f} ms)")
            ax.xaxis.set_tick_params(labelbottom=True)
    for ax in cells[n:]:
        ax.axis("off")
    handles = [plt.Line2D([], [], color=colours[name], lw=1.6, label=_tex(name)) for _, name in models]
    handles += [
        plt.Line2D([], [], color="0.3", ls="--", lw=1.2, label="classical"),
        plt.Line2D([], [], color="0.3", ls="-", lw=1.2, label="learned"),
        plt.Rectangle((0, 0), 1, 1, color="0.3", alpha=0.2, lw=0, label="95 % interval"),
    ]
    if delay_m:
        handles.append(plt.Line2D([], [], color="0.3", ls=":", lw=1, label="the delay's m"))
    if free:
        fig.tight_layout()
        # centred on the empty cells together, so that a wide legend never reaches a panel
        boxes = [ax.get_position() for ax in cells[n:]]
        x0, y0 = min(b.x0 for b in boxes), min(b.y0 for b in boxes)
        x1, y1 = 1.0, max(b.y1 for b in boxes)  # on to the figure's edge: the legend is wide
        ncol = free * (2 if n_handles > 9 else 1)
        fig.legend(
            handles=handles,
            loc="center",
            bbox_to_anchor=(x0, y0, x1 - x0, y1 - y0),
            fontsize=8,
            frameon=False,
            ncol=ncol,
            handlelength=1.8,
            columnspacing=1.0,
        )
    else:
        fig.tight_layout(rect=(0, below / height, 1, 1))
        fig.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.5, 0.0), fontsize=8, frameon=False, ncol=5)
    return fig


# -- across the link's delay (the ``delay_trace`` section) ---------------------------------------
#: Marker of each stream in the error-against-delay figure (by the order of the streams): the
#: calibration panel draws every stream in one panel.
_STREAM_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")


def _num(v: Any) -> float:
    """``v`` as a float; NaN for anything that is not a number (None: a NaN or inf read back from JSON)."""
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan


def _ms(v: Any) -> str:
    """A delay in ms: whole milliseconds from 10 ms, one decimal below; "–" if it is not a number."""
    x = _num(v)
    if not math.isfinite(x):
        return "–"
    return f"{x:.0f}" if abs(x) >= 10 else f"{x:.1f}"


def _pct(v: Any) -> str:
    """A share as a percentage with one decimal ("–" if it is not a number)."""
    return _fmt(100 * _num(v), ".1f")


def _deg_interval(lo_mse: Any, hi_mse: Any, spec: str) -> str:
    """An MSE interval (rad²) as the RMSE interval (deg), "1.35–1.65"; "" if an end is missing."""
    lo, hi = _rmse_deg(lo_mse), _rmse_deg(hi_mse)
    return f"{lo:{spec}}–{hi:{spec}}" if math.isfinite(lo) and math.isfinite(hi) else ""


def _deg(v: Any, spec: str = ".2f") -> str:
    """An angle in degrees with its unit, "1.50°"; "–" if it is not a number."""
    x = _num(v)
    return f"{x:{spec}}°" if math.isfinite(x) else "–"


def _bin_range(b: Mapping[str, Any]) -> str:
    """A delay bin's range in ms: "≤ 83 ms", "83–120 ms", "> 400 ms" (an open end: 0 or inf)."""
    lo, hi = _num(b.get("lo_ms")), _num(b.get("hi_ms"))
    if math.isfinite(lo) and lo > 0 and not math.isfinite(hi):  # inf (or null in JSON): the spikes
        return f"> {_ms(lo)} ms"
    if math.isfinite(hi) and not (math.isfinite(lo) and lo > 0):
        return f"≤ {_ms(hi)} ms"
    if math.isfinite(lo) and math.isfinite(hi):
        return f"{_ms(lo)}–{_ms(hi)} ms"
    return "–"


def _dt_key(r: Mapping[str, Any]) -> str:
    return f"{r.get('model')}/{r.get('stream')}"


def _dt_source_lines(dt: Mapping[str, Any]) -> list[str]:
    """Where the delays came from and how they were used, in two plain sentences."""
    src = dt.get("source") or {}
    if src.get("kind") == "model":
        first = f"Delays drawn from the model {src.get('model') or '–'}, a fresh series for every test session."
        align = ""
    else:
        first = f"Delays from the RTT trace {src.get('file') or '(no file name)'}"
        s = src.get("summary")
        if s:
            span = f" over {_num(s.get('span_s')):.0f} s" if math.isfinite(_num(s.get("span_s"))) else ""
            first += (
                f": {_fmt(s.get('n'))} RTTs{span}, {_fmt(s.get('lost'))} lost; median {_ms(s.get('median_ms'))} ms,"
                f" p95 {_ms(s.get('p95_ms'))} ms, p99 {_ms(s.get('p99_ms'))} ms, max {_ms(s.get('max_ms'))} ms;"
                f" {_pct(s.get('share_over_5x'))} % of its samples over 5× the median"
            )
        first += "."
        if src.get("fitted"):
            first += f" The model fitted to it: {src['fitted']}."
        align = {
            "cycle": ", the trace laid out over each test session from an offset of its own",
            "wallclock": ", the RTT at each frame's wall-clock time",
        }.get(str(dt.get("align")), f", aligned by {dt.get('align')}")
    share = _num(dt.get("share"))
    words = {1.0: " (the round trip)", 0.5: " (one way)"}.get(share, "")
    d = dt.get("delay_ms_scored") or {}
    second = (
        f"Each frame n is scored against ψ(t_n + D_n), D_n = {_fmt(share, 'g')} × its RTT{words}{align};"
        f" {_fmt(dt.get('frames'))} frames scored, D from {_ms(d.get('min'))} to {_ms(d.get('max'))} ms"
        f" (median {_ms(d.get('median'))} ms, p95 {_ms(d.get('p95'))} ms)."
    )
    return [first, second]


def _mcs_words(results: Results) -> str:
    size = results.config.get("mcs_size")
    return f"the {100 * (1 - size):.0f} % model confidence set" if _finite(size) else "the model confidence set"


def _dt_verdict(results: Results, dt: Mapping[str, Any], bins: list[dict[str, str]]) -> tuple[list[str], list[str]]:
    """The verdict at each frame's own delay (overall, per bin) and the fixed-m verdict at the
    delay distribution's p50 and p95, as sentences."""
    models = list(dt.get("models") or [])
    by_key = {_dt_key(r): r for r in models}
    v = dt.get("verdict") or {}
    own: list[str] = []
    best = by_key.get(v.get("overall") or "")
    if best is None:
        own.append("No model was scored at the frames' own delays.")
    else:
        o = best.get("overall") or {}
        ci = _deg_interval(o.get("mse_lo"), o.get("mse_hi"), ".2f")
        s = (
            f"Over all {_fmt(dt.get('frames'))} frames, each at its own delay: {_dt_key(best)} leads with RMSE"
            f" {_deg(o.get('rmse_deg'))}" + (f" (95 % interval {ci}°)" if ci else "")
        )
        rest = [r for r in models if r is not best and _finite((r.get("overall") or {}).get("mse"))]
        if rest and _finite(o.get("mse")):
            second = min(rest, key=lambda r: r["overall"]["mse"])
            m2 = second["overall"]["mse"]
            if m2 > 0:
                s += f", {100 * (m2 - o['mse']) / m2:.1f} % lower MSE than {_dt_key(second)}"
        own.append(
            s
            + f"; {_pct(o.get('over_threshold'))} % of its frames off by more than {_fmt(_num(dt.get('threshold_deg')), 'g')}°."
        )
        inc = (dt.get("mcs") or {}).get("overall")
        if inc:
            own.append(
                f"{_mcs_words(results).capitalize()} over all frames holds {len(inc)} of {len(models)}: {', '.join(inc)}."
            )
    bests = list(v.get("bins") or [])
    for i, b in enumerate(bins):
        key = bests[i] if i < len(bests) else None
        r = by_key.get(key or "")
        where = f"{b['label']} ({b['range']}, {b['n']} frames)"
        st = (list(r.get("bins") or []) + [None] * len(bins))[i] if r else None
        if r is None or not st:
            own.append(f"{where}: no model scored." if b["n"] not in ("0", "–") else f"{where}: no scored frames.")
        else:
            own.append(f"{where}: {key} leads, RMSE {_deg(st.get('rmse_deg'))}.")
    fixed: list[str] = []
    fps = _num(dt.get("fps"))
    for f in v.get("fixed_m") or []:
        m = f.get("lookahead")
        ahead = f" ({m / fps * 1000:.0f} ms ahead)" if _finite(m) and math.isfinite(fps) and fps > 0 else ""
        s = f"At the delay's {f.get('quantile')}, {_ms(f.get('delay_ms'))} ms → m = {_fmt(m)}{ahead}: "
        if f.get("best"):
            s += f"{f['best']} leads, RMSE {_deg(f.get('rmse_deg'))}"
            if best is not None:
                same = f["best"] == _dt_key(best)
                s += (
                    "; the same leader as at each frame's own delay"
                    if same
                    else f"; at each frame's own delay {_dt_key(best)} leads"
                )
            s += "."
        else:
            s += "no fixed-lookahead result at this m."
        fixed.append(s)
    if not fixed:
        fixed.append("No fixed-lookahead verdict at the delay's quantiles.")
    return own, fixed


def _dt_notes(dt: Mapping[str, Any]) -> list[str]:
    """How the fixed-m networks meet a frame's delay, and where a multi-horizon network clamps."""
    models = list(dt.get("models") or [])
    fps = _num(dt.get("fps"))
    notes = []
    trained = [int(m) for m in dt.get("trained_lookaheads") or []]
    nearest = [_dt_key(r) for r in models if r.get("how") == "nearest"]
    if nearest:  # a run without fixed-m networks has nothing to say here
        ms = ", ".join(str(m) for m in trained) or "–"
        ahead = f" ({', '.join(f'{m / fps * 1000:.0f}' for m in trained)} ms ahead)" if trained and fps > 0 else ""
        who = f" ({', '.join(nearest)})"
        notes.append(
            f"Fixed-m networks{who} were trained at m = {ms}{ahead}: each frame is scored with the one"
            " trained for the m nearest its delay, so a delay beyond the largest is scored like any other"
            " frame, the price of a model that cannot look further."
        )
    for r in models:
        mh = r.get("max_lookahead")
        if r.get("how") == "horizon" and _finite(mh):
            ahead = f" ({mh / fps * 1000:.0f} ms)" if fps > 0 else ""
            c = r.get("clamped")
            tail = (
                f"on {_fmt(c)} of the {_fmt(dt.get('frames'))} frames the delay was longer and its forecast is the one at m = {mh}."
                if _finite(c) and c > 0
                else "no frame's delay was longer."
                if _finite(c)
                else "how many frames lay beyond is not known."
            )
            notes.append(f"{_dt_key(r)} forecasts at most m = {mh} ahead{ahead}: {tail}")
    return notes


def _dt_how(r: Mapping[str, Any], dt: Mapping[str, Any]) -> str:
    if r.get("how") == "nearest":
        ms = r.get("trained") or dt.get("trained_lookaheads") or []
        return f"nearest m of {', '.join(str(m) for m in ms)}" if ms else "nearest trained m"
    mh = r.get("max_lookahead")
    return f"any horizon up to m = {mh}" if _finite(mh) else "any horizon"


def _delay_trace(results: Results) -> dict[str, Any] | None:
    """What the section "Across the link's delay" shows (None without a ``delay_trace`` section):
    where the delays came from, the verdicts, the two tables, the figure's caption."""
    dt = results.sections.get("delay_trace")
    if not isinstance(dt, Mapping):
        return None
    bins = [
        {"label": str(b.get("label", f"bin {i + 1}")), "range": _bin_range(b), "n": _fmt(b.get("n"))}
        for i, b in enumerate(dt.get("bins") or [])
    ]
    nb = len(bins)
    ranking = dt.get("ranking") or {}
    mcs = dt.get("mcs") or {}
    rank_bins = list(ranking.get("bins") or []) + [[]] * nb
    mcs_bins = list(mcs.get("bins") or []) + [None] * nb
    mcs_all = set(mcs.get("overall") or [])
    error_rows, calib_rows = [], []
    for r in dt.get("models") or []:
        key = _dt_key(r)
        o = r.get("overall") or {}
        per = list(r.get("bins") or []) + [None] * nb
        ci = _deg_interval(o.get("mse_lo"), o.get("mse_hi"), ".3f")
        cells = [
            {
                "text": _fmt(_num(o.get("rmse_deg")), ".3f")
                + (f" ({ci})" if ci else "")
                + ("†" if key in mcs_all else ""),
                "mcs": key in mcs_all,
            }
        ]
        for i in range(nb):
            st, ranked, inc = per[i], rank_bins[i] or [], set(mcs_bins[i] or [])
            if not st:
                cells.append({"text": "–", "mcs": False})
                continue
            rank = f" ({ranked.index(key) + 1})" if key in ranked else ""
            cells.append(
                {
                    "text": f"{_fmt(_num(st.get('rmse_deg')), '.3f')}{rank}" + ("†" if key in inc else ""),
                    "mcs": key in inc,
                }
            )
        error_rows.append(
            {
                "model": key,
                "how": _dt_how(r, dt),
                "cells": cells,
                "spike_cost": _fmt(_num(r.get("spike_cost_deg")), "+.3f"),
            }
        )
        spike = per[nb - 1] if nb else None
        calib_rows.append(
            {
                "model": key,
                "over_all": _pct(o.get("over_threshold")),
                "over_spike": _pct((spike or {}).get("over_threshold")),
                "cover": [_pct(o.get("coverage95"))] + [_pct((per[i] or {}).get("coverage95")) for i in range(nb)],
                "sd_ratio": _fmt(_num(o.get("sd_ratio")), ".2f"),
            }
        )
    own, fixed = _dt_verdict(results, dt, bins)
    first, last = (bins[0]["label"], bins[-1]["label"]) if bins else ("–", "–")
    error_note = (
        f"RMSE (deg) in each bin, the model's rank there in brackets; †: in {_mcs_words(results)} of that"
        " bin (none in a bin with too few frames) and, under all frames, of all frames. All frames: the"
        " RMSE and its 95 % interval (the square root of the MSE's). Spike cost: the RMSE in"
        f" {last} minus the RMSE in {first}. Best over all frames first."
    )
    calib_note = (
        f"> {_fmt(_num(dt.get('threshold_deg')), 'g')}°: the share of frames whose error exceeds it."
        " cover95: the share of targets inside the model's 95 % prediction interval (– where the model"
        " gives no variance). Spread ratio: √(mean forecast variance) / RMSE over all frames (1: the"
        " variance matches the errors; below 1: the model is too sure of itself)."
    )
    skipped = [f"{s.get('model')}: {s.get('reason')}" for s in dt.get("skipped") or []]
    return {
        "source_lines": _dt_source_lines(dt),
        "own": own,
        "fixed": fixed,
        "notes": _dt_notes(dt),
        "bins": bins,
        "spike": bins[-1] if bins else {"label": "–", "range": "–", "n": "–"},
        "threshold": _fmt(_num(dt.get("threshold_deg")), "g"),
        "mcs_words": _mcs_words(results),
        "error_rows": error_rows,
        "calib_rows": calib_rows,
        "skipped": skipped,
        "caption": _DELAY_TRACE_CAPTION,
        "error_note": error_note,
        "calib_note": calib_note,
    }


#: How the error-against-delay figure is read.
_DELAY_TRACE_CAPTION = (
    "Test RMSE in each bin of the delay (the scored frames whose own delay D lies between the"
    " quantiles of D named below each bin, with their number n), one panel per stream the models read,"
    " one colour per model as in the figure of the error against lookahead; dashed: classical filters,"
    " solid: learned models; bands: 95 % intervals; a gap: no frames in the bin. The RMSE axis is"
    " logarithmic and the same in every panel. The calibration panel: the share of targets inside the"
    " 95 % prediction interval of the models that give a forecast variance, by bin, one marker per"
    " stream; dotted: the nominal 0.95 (below it the interval is too narrow)."
)


def _delay_trace_panels(results: Results) -> tuple[list[dict[str, Any]], list[dict[str, Any]], list[str]]:
    """The error-against-delay figure's panels: one per stream, each model's RMSE (deg) and its
    interval per delay bin; the calibration series (the models with a coverage in some bin);
    the x labels of the bins."""
    dt = results.sections.get("delay_trace") or {}
    models = list(dt.get("models") or [])
    bins = list(dt.get("bins") or [])
    labels = [f"{_bin_range(b)}\nn = {_fmt(b.get('n'))}" for b in bins]
    panels, calib = [], []
    for stream in _stream_order(results, models):
        series = []
        for r in sorted((r for r in models if r.get("stream") == stream), key=lambda r: str(r.get("model"))):
            per = (list(r.get("bins") or []) + [None] * len(bins))[: len(bins)]
            series.append(
                {
                    "model": r["model"],
                    "family": r.get("family"),
                    "rmse": [_num((st or {}).get("rmse_deg")) for st in per],
                    "lo": [_rmse_deg((st or {}).get("mse_lo")) for st in per],
                    "hi": [_rmse_deg((st or {}).get("mse_hi")) for st in per],
                }
            )
            cover = [_num((st or {}).get("coverage95")) for st in per]
            if any(math.isfinite(c) for c in cover):
                calib.append({"model": r["model"], "family": r.get("family"), "stream": stream, "cover": cover})
        panels.append({"stream": stream, "series": series})
    return panels, calib, labels


def _delay_trace_colours(plt: Any, lookahead: list[dict[str, Any]], panels: list[dict[str, Any]]) -> dict[str, Any]:
    """Each model's colour in the error-against-delay figure: the one it has in the error-against-
    lookahead figure (``lookahead``: that figure's panels), then, for a model scored only across
    the delay, the next ones."""
    order = _model_order(s for p in lookahead for s in p["series"])
    named = {name for _, name in order}
    order += [k for k in _model_order(s for p in panels for s in p["series"]) if k[1] not in named]
    return _model_colours(plt, order)


def _delay_trace_figure(
    plt: Any,
    panels: list[dict[str, Any]],
    calib: list[dict[str, Any]],
    labels: list[str],
    colours: Mapping[str, Any],
) -> Any:
    """RMSE (deg, log) per delay bin, one panel per stream, intervals as bands, one colour per
    model (``colours``); then the calibration panel: the 95 % coverage per bin of the models that
    give a variance, with the nominal 0.95. One legend for all, in a free cell of the grid if it
    fits there without touching a panel, else below the grid."""
    streams = [p["stream"] for p in panels]
    markers = {s: _STREAM_MARKERS[i % len(_STREAM_MARKERS)] for i, s in enumerate(streams)}
    n = len(panels) + bool(calib)
    ncols = min(3, n)
    nrows = math.ceil(n / ncols)
    free = nrows * ncols - n
    height = 2.9 * nrows
    fig, axes = plt.subplots(nrows, ncols, figsize=(9.4, height), squeeze=False)
    cells = list(axes.flat)
    x = np.arange(len(labels), dtype=float)
    ylim = _log_limits([v for p in panels for s in p["series"] for v in (*s["rmse"], *s["lo"], *s["hi"])], 0.08, 0.08)
    models = _model_order(s for p in panels for s in p["series"])
    for ax, panel in zip(cells, panels):
        for s in panel["series"]:
            c = colours.get(s["model"], "0.4")
            ls = "-" if s["family"] == "learned" else "--"
            ax.plot(x, s["rmse"], marker=markers[panel["stream"]], ms=3.5, lw=1.2, ls=ls, color=c)
            lo, hi = np.asarray(s["lo"], float), np.asarray(s["hi"], float)
            ok = np.isfinite(lo) & np.isfinite(hi) & (lo > 0)
            if ok.any():  # contiguous bins only: a band never bridges a bin without an interval
                ax.fill_between(x, np.where(ok, lo, 1.0), np.where(ok, hi, 1.0), where=ok, color=c, alpha=0.13, lw=0)
        ax.set_title(_tex(f"stream {panel['stream']}"), fontsize=9)
        ax.set_yscale("log")
        ax.set_ylim(ylim)
        _plain_log_ticks(ax.yaxis)
        ax.set_ylabel("test RMSE (deg)")
    if calib:
        ax = cells[len(panels)]
        for s in calib:
            ls = "-" if s["family"] == "learned" else "--"
            ax.plot(
                x, s["cover"], marker=markers[s["stream"]], ms=3.5, lw=1.2, ls=ls, color=colours.get(s["model"], "0.4")
            )
        ax.axhline(0.95, color="0.3", ls=":", lw=1)
        ax.set_ylim(0, 1.04)
        ax.set_title("calibration: 95 % interval coverage", fontsize=9)
        ax.set_ylabel("share inside the interval")
    for ax in cells[:n]:
        ax.set_xticks(x, [_tex(lab) for lab in labels], fontsize=7)
        ax.set_xlim(-0.3, len(labels) - 0.7)
        ax.grid(True, which="both", alpha=0.25)
        ax.set_xlabel("delay D of the frame", fontsize=8)
    for ax in cells[n:]:
        ax.axis("off")
    handles = [plt.Line2D([], [], color=colours.get(name, "0.4"), lw=1.6, label=_tex(name)) for _, name in models]
    handles += [
        plt.Line2D([], [], color="0.3", ls="--", lw=1.2, label="classical"),
        plt.Line2D([], [], color="0.3", ls="-", lw=1.2, label="learned"),
        plt.Rectangle((0, 0), 1, 1, color="0.3", alpha=0.2, lw=0, label="95 % interval"),
    ]
    calib_streams = list(dict.fromkeys(s["stream"] for s in calib))
    if len(calib_streams) > 1:  # which line of the calibration panel is which stream
        handles += [
            plt.Line2D([], [], ls="", marker=markers[s], ms=5, color="0.3", label=_tex(f"stream {s}"))
            for s in calib_streams
        ]
    if calib:
        handles.append(plt.Line2D([], [], color="0.3", ls=":", lw=1, label="nominal 0.95"))
    panels_on = cells[:n]
    if free:
        fig.tight_layout()
        boxes = [ax.get_position() for ax in cells[n:]]
        x0, y0 = min(b.x0 for b in boxes), min(b.y0 for b in boxes)
        y1 = max(b.y1 for b in boxes)
        legend = fig.legend(
            handles=handles,
            loc="center",
            bbox_to_anchor=(x0, y0, 1.0 - x0, y1 - y0),
            fontsize=8,
            frameon=False,
            ncol=free * (2 if len(handles) > 9 else 1),
            handlelength=1.8,
            columnspacing=1.0,
        )
        fig.canvas.draw()
        box = legend.get_window_extent()
        inside = fig.bbox.x0 - 1 <= box.x0 and box.x1 <= fig.bbox.x1 + 1 and fig.bbox.y0 - 1 <= box.y0
        if inside and not any(box.overlaps(ax.get_tightbbox()) for ax in panels_on):
            return fig
        legend.remove()  # too big for the free cells: below the grid instead
    rows = math.ceil(len(handles) / 5)
    below = 0.12 + 0.18 * rows
    fig.set_size_inches(9.4, height + below)
    fig.tight_layout(rect=(0, below / (height + below), 1, 1))
    fig.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.5, 0.0), fontsize=8, frameon=False, ncol=5)
    return fig


# -- figures -----------------------------------------------------------------------------------
#: How the mode-probability panel names an IMM's motion models (``estimators.MotionModel``).
_MODE_WORDS = {"hold": "hold", "cv": "move (CV)", "ca": "accelerate (CA)", "damped": "damped"}


def _figures(results: Results) -> dict[str, bytes]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"figure.dpi": 110, "axes.grid": True, "grid.alpha": 0.3, "font.size": 9})
    figs: dict[str, bytes] = {}

    def save(name: str, fig: Any, tight: bool = True) -> None:
        buf = io.BytesIO()
        if tight:  # the figures that place their own legends have laid themselves out
            fig.tight_layout()
        fig.savefig(buf, format="png")
        plt.close(fig)
        figs[name] = buf.getvalue()

    # the two figures a reader looks at first: what each model's accuracy costs at the delay's
    # m, and how its error grows with the lookahead, one panel per stream
    cost = _cost_panels(results)
    if any(p["points"] for p in cost):
        streams = _stream_order(results, [r for r in results.rows if r["object"] == "all"])
        save("accuracy_vs_cost.png", _cost_figure(plt, cost, streams), tight=False)
    panels = _lookahead_panels(results)
    if panels:
        fig = _lookahead_figure(plt, panels, [p["m"] for p in cost], results.dataset["fps"])
        save("error_vs_lookahead.png", fig, tight=False)
    # across the link's time-varying delay: each model's error by delay bin, with the colour it
    # has in the lookahead figure (a model only scored here gets one after those)
    dt_panels, dt_calib, dt_labels = _delay_trace_panels(results)
    if any(p["series"] for p in dt_panels) and dt_labels:
        colours = _delay_trace_colours(plt, panels, dt_panels)
        fig = _delay_trace_figure(plt, dt_panels, dt_calib, dt_labels, colours)
        save("error_vs_delay.png", fig, tight=False)

    # trajectories of the leading models and IMM mode probabilities
    # show the lookahead that compensates the link delay (else the smallest one)
    delay_m = [str(e["lookahead"]) for e in results.delay.get("entries", []) if str(e["lookahead"]) in results.traces]
    m_show = delay_m[0] if delay_m else (str(min(results.statistics, key=int)) if results.statistics else None)
    tr = results.traces.get(m_show) if m_show else None
    if tr is not None:
        m = int(m_show)
        leaders = [f"{r['model']}/{r['stream']}" for r in results.table(m)[:3]]
        if "Persistence/vis" in tr["models"] and "Persistence/vis" not in leaders:
            leaders.append("Persistence/vis")
        modes = tr.get("modes", {})
        mode_key = next((k for k in ("IMM/vis", "IMM/fk", "IMM/kin") if k in modes), next(iter(modes), None))
        nrows = 2 if mode_key else 1
        fig, axes = plt.subplots(
            nrows,
            1,
            figsize=(8, 4.8 if nrows == 2 else 3.2),
            sharex=True,
            gridspec_kw={"height_ratios": [3, 1][:nrows]},
        )
        axes = np.atleast_1d(axes)
        t, psi = np.asarray(tr["t"]), np.asarray(tr["psi"])
        axes[0].plot(t, np.degrees(psi), color="k", lw=1.6, label="ψ (reference)")
        for key in leaders:
            yhat = np.asarray(tr["models"][key])
            # the prediction made at n is of psi[n + m]: plot it at t[n + m]
            axes[0].plot(t[m:], np.degrees(yhat[: len(t) - m]), lw=0.9, label=_tex(f"{key} (m={m})"))
        axes[0].set_ylabel("ψ (deg)")
        axes[0].set_title(_tex(f"Test session {tr['session']}: reference and predictions"))
        axes[0].legend(fontsize=7, loc="upper right")
        if mode_key:
            p = np.asarray(modes[mode_key])
            names = (tr.get("mode_names") or {}).get(mode_key) or [f"mode {j}" for j in range(p.shape[1])]
            labels = [_MODE_WORDS.get(n, n) for n in names][: p.shape[1]]  # the predictor's own modes
            axes[1].stackplot(t, p.T, labels=labels, alpha=0.8)
            axes[1].set_ylim(0, 1)
            axes[1].set_ylabel("P(mode)")
            axes[1].set_title(_tex(f"{mode_key}: mode probabilities"), fontsize=8)
            axes[1].legend(fontsize=6, loc="upper right", ncol=3)
        axes[-1].set_xlabel("t (s)")
        save("trajectories.png", fig)

    # mapping RMSE per joint
    mp = results.sections.get("mapping")
    if mp and mp.get("per_joint_rmse"):
        fig, ax = plt.subplots(figsize=(8, 3.4))
        names = list(mp["per_joint_rmse"])
        width = 0.8 / max(1, len(names))
        for i, name in enumerate(names):
            v = np.asarray(mp["per_joint_rmse"][name])
            ax.bar(np.arange(v.size) + i * width, v, width, label=_tex(f"{name} ({mp['rmse'][name]:.3f} rad)"))
        ax.axhspan(0.0873, 0.0933, color="grey", alpha=0.2, label="paper: 0.087–0.093 rad overall")
        ax.set_xticks(np.arange(16) + 0.4 - width / 2, [f"{j}" for j in range(16)])
        ax.set_xlabel("Allegro joint")
        ax.set_ylabel("RMSE (rad)")
        ax.set_title("Glove → Allegro mapping: held-out RMSE per joint")
        ax.legend(fontsize=7)
        save("mapping_rmse.png", fig)

    pca = results.sections.get("pca")
    if pca and pca.get("explained"):
        ev = np.asarray(pca["explained"])
        fig, ax = plt.subplots(figsize=(5.5, 3.2))
        ks = np.arange(1, ev.size + 1)
        ax.bar(ks, ev, color="tab:blue", alpha=0.7, label="per component")
        ax.plot(ks, np.cumsum(ev), "o-", color="tab:red", ms=3, label="cumulative")
        ax.axvline(pca["knee"], color="grey", ls=":", label=f"knee: {pca['knee']}")
        ax.set_xlabel("principal component")
        ax.set_ylabel("explained variance ratio")
        ax.set_title(f"Glove readings ({pca.get('channels', ev.size)} channels): PCA")
        ax.legend(fontsize=7)
        save("glove_pca.png", fig)
    return figs


# -- tables ------------------------------------------------------------------------------------
def _ensemble_lines(results: Results) -> list[str]:
    """One line per stacking ensemble and m: its weight on each base, and how many frames fixed them."""
    lines = []
    for m, by_key in sorted(results.sections.get("ensembles", {}).items(), key=lambda kv: int(kv[0])):
        for key, e in by_key.items():
            w = ", ".join(f"{name} {v:.3f}" for name, v in e["weights"].items())
            lines.append(f"{key} at m = {m}: {w} ({e['n_fit']} validation frames)")
    return lines


def _paper_table(results: Results) -> list[dict[str, str]]:
    m = 1 if "1" in results.statistics else None
    out = []
    for key, paper in PAPER_TABLE2.items():
        model, stream = PAPER_ROWS[key]
        ours = next(
            (
                r
                for r in results.rows
                if r["lookahead"] == m and r["object"] == "all" and r["model"] == model and r["stream"] == stream
            ),
            None,
        )
        out.append(
            {
                "label": paper["label"],
                "ours_model": f"{model}/{stream}",
                "paper_mse": _fmt(paper["mse"]),
                "paper_mae": _fmt(paper["mae"]),
                "ours_mse": _fmt(ours["mse_norm"]) if ours else "not run",
                "ours_mae": _fmt(ours["mae_norm"]) if ours else "not run",
            }
        )
    return out


def _model_rows(results: Results, m: int, obj: str = "all") -> list[dict[str, str]]:
    st = results.statistics.get(str(m), {})
    inc = set(st.get("mcs", {}).get("included", []))
    out = []
    for r in results.table(m, obj):
        key = f"{r['model']}/{r['stream']}"
        out.append(
            {
                "model": key,
                "family": r["family"],
                "rmse_deg": _fmt(r["rmse_deg"], ".3f"),
                "mse": _fmt(r["mse"]),
                "ci": f"{_fmt(r['mse_lo'])}–{_fmt(r['mse_hi'])}",
                "mae": _fmt(r["mae"]),
                "mse_norm": _fmt(r["mse_norm"]),
                "mae_norm": _fmt(r["mae_norm"]),
                "skill": _fmt(r["skill"], ".3f"),
                "coverage": _fmt(r["coverage95"], ".3f"),
                "n": str(r["n"]),
                "mcs": "✓" if key in inc else "",
            }
        )
    return out


def _warning_lines(results: Results) -> list[dict[str, str]]:
    """The run's warnings, as the report lists them (code, subject, sentence)."""
    return [
        {"code": str(w.get("code", "")), "subject": str(w.get("subject", "")), "message": str(w.get("message", ""))}
        for w in results.warnings
    ]


def _warning_groups(warnings: list[dict[str, str]]) -> list[dict[str, Any]]:
    """One line per warning code, in the order the codes first appear: how many, and about what.

    A run on short data raises the same warning for many models; grouped, the list fits on the
    first screen above the figures, and the sentences stay one click below it.
    """
    groups: dict[str, list[str]] = {}
    for w in warnings:
        subjects = groups.setdefault(w["code"], [])
        if w["subject"] not in subjects:
            subjects.append(w["subject"])
    counts = {code: sum(w["code"] == code for w in warnings) for code in groups}
    return [{"code": c, "count": counts[c], "subjects": ", ".join(s)} for c, s in groups.items()]


def _fold_table(results: Results, top: int = 6) -> dict[str, Any] | None:
    """Rolling origin: per fold, its test frames, its scored samples and the RMSE (deg) of the
    best models at the smallest m — so a reader sees whether one fold decides everything."""
    folds = results.sections.get("folds")
    if not folds:
        return None
    m = min((int(k) for k in results.statistics if results.statistics[k]), default=None)
    if m is None:
        return None
    keys = [f"{r['model']}/{r['stream']}" for r in results.table(m)][:top]
    rows = []
    for f in folds["per_fold"]:
        mse = f["mse"].get(str(m), {})
        rows.append(
            {
                "fold": str(f["fold"]),
                "frames": str(f["test_frames"]),
                "n": str(f["n"].get(str(m), 0)),
                "cells": [_fmt(math.degrees(math.sqrt(mse[k])), ".3f") if k in mse else "–" for k in keys],
            }
        )
    return {"m": m, "keys": keys, "rows": rows, "k": folds["k"], "requested": folds.get("requested", folds["k"])}


def _training_rows(results: Results) -> list[dict[str, str]]:
    """How far each network trained: steps, epochs, why it stopped, its validation MSE beside
    persistence's on the same windows."""
    out = []
    for key, by_m in sorted(results.sections.get("training", {}).items()):
        for m, t in sorted(by_m.items(), key=lambda kv: int(kv[0])):
            vm, vp = t.get("val_mse"), t.get("val_mse_persistence")
            out.append(
                {
                    "model": key,
                    "m": m,
                    "steps": _fmt(t.get("steps")),
                    "epochs": _fmt(t.get("epochs"), ".1f"),
                    "stop": str(t.get("stop_reason", "–")),
                    "best_val": _fmt(t.get("best_val_loss"), ".3g"),
                    "val_rmse": _fmt(math.degrees(math.sqrt(vm)), ".3f") if isinstance(vm, (int, float)) else "–",
                    "pers_rmse": _fmt(math.degrees(math.sqrt(vp)), ".3f") if isinstance(vp, (int, float)) else "–",
                    "converged": "yes" if t.get("converged") else "no",
                }
            )
    return out


def executor_line(ex: dict[str, Any] | None) -> str:
    """Where a run's fits ran and how long the fitting took (its ``executor`` section)."""
    if not ex:
        return "this process, one fit after the other"
    where = (
        "this process, one fit after the other"
        if ex.get("kind") == "serial"
        else f"{ex.get('workers', '?')} Dask worker(s)" + (f" at {ex['scheduler']}" if ex.get("scheduler") else "")
    )
    took = f", fitting {ex['fitting_wall_s']:.1f} s" if isinstance(ex.get("fitting_wall_s"), (int, float)) else ""
    again = ex.get("retried") or {}
    said = f"; restarted after a worker died: {', '.join(f'{k} ({n}×)' for k, n in again.items())}" if again else ""
    return where + took + said


def _objective_line(results: Results) -> str:
    """What the filters' parameters were chosen by, from each filter's own fit record."""
    used: dict[str, set[str]] = {}
    for key, by_m in (results.sections.get("filter_fits") or {}).items():
        for fit in by_m.values():
            used.setdefault(str(fit.get("objective", "?")), set()).add(key.split("/")[0])
    if not used:
        return str(results.config.get("fit_objective", "likelihood"))
    words = {
        "likelihood": "the likelihood of the one-step innovations (one fit for every m)",
        "forecast": "the m-step forecast error (a fit per m)",
    }
    if len(used) == 1:
        return words.get(next(iter(used)), next(iter(used)))
    return "; ".join(f"{words.get(o, o)}: {', '.join(sorted(names))}" for o, names in sorted(used.items()))


def _split_line(ds: dict[str, Any]) -> str:
    if ds["split"] == "cv":
        text = f"cv (rolling origin, {ds.get('folds')} folds), gap {ds['gap']} frames; test frames over all folds {ds['frames']['test']}"
    elif ds["split"] == "time" and ds.get("test_dataset"):  # --test: train / val 0.9 / 0.1
        text = (
            f"time: each session of the first dataset cut 0.9 / 0.1 into train / validation, all of"
            f" {ds['test_dataset']} test; gap {ds['gap']} frames; frames per part {ds['frames']}"
        )
    elif ds["split"] == "time":
        text = f"time (0.8 / 0.1 / 0.1), gap {ds['gap']} frames; frames per part {ds['frames']}"
    else:
        text = f"{ds['split']}, gap {ds['gap']} frames; frames per part {ds['frames']}"
    reason = ds.get("split_reason")
    return f"{text} — {reason}" if reason else text


def _timing_rows(results: Results) -> list[dict[str, str]]:
    m = min((r["lookahead"] for r in results.rows), default=None)
    out = []
    for r in sorted(
        (r for r in results.rows if r["lookahead"] == m and r["object"] == "all"), key=lambda r: r["step_us_p50"]
    ):
        out.append(
            {
                "model": f"{r['model']}/{r['stream']}",
                "fit_s": _fmt(r["fit_s"], ".2f"),
                "p50": _fmt(r["step_us_p50"], ".1f"),
                "p99": _fmt(r["step_us_p99"], ".1f"),
                "throughput": _fmt(r["series_per_s"], ".0f"),
                "params": str(r["params"]),
            }
        )
    return out


def _mapping_lines(results: Results) -> list[str]:
    """The mapping comparison in sentences: the glove, the split, what was dropped or skipped,
    each mapping's held-out RMSE (best first) and its skill against the baseline."""
    mp = results.sections.get("mapping")
    if not mp:
        return []
    lines = []
    g = mp.get("channels")
    if g is not None:
        names = mp.get("glove_joints")
        named = f" ({', '.join(names[:3])}{' …' if len(names) > 3 else ''})" if names else ""
        lines.append(f"Glove: {g} channels{named}; robot: the Allegro's 16 joints.")
    if mp.get("split_reason"):
        lines.append(f"Split of the pairs: {mp['split_reason']}.")
    dropped = mp.get("dropped") or {}
    if any(dropped.values()):
        parts = ", ".join(f"{v} {k}" for k, v in dropped.items() if v)
        lines.append(f"Frames dropped (a dropout row of NaN in the glove or the robot joints): {parts}.")
    n = max((v for v in mp.get("n", {}).values()), default=0)
    ranked = sorted(mp.get("rmse", {}).items(), key=lambda kv: kv[1])
    if ranked:
        lines.append(
            f"Held-out RMSE over all 16 joints and {n} test pairs: "
            + ", ".join(f"{name} {_fmt(v, '.4f')} rad" for name, v in ranked)
            + "."
        )
    base = mp.get("baseline")
    skill = {k: v for k, v in (mp.get("skill") or {}).items() if k != base and v is not None}
    if base and skill:
        lines.append(
            f"Skill against {base} (the training pairs' mean pose for every glove reading), 1 − MSE / MSE({base})"
            " on the same pairs: "
            + ", ".join(f"{name} {_fmt(v, '.3f')}" for name, v in sorted(skill.items(), key=lambda kv: -kv[1]))
            + " (0: no better than the mean pose; 1: perfect)."
        )
    for name, why in (mp.get("skipped") or {}).items():
        lines.append(f"{name} not run: {why}.")
    return lines


def _pca_line(results: Results) -> str | None:
    """The glove PCA in one sentence, at min(6, G) components of its G channels."""
    pca = results.sections.get("pca")
    if not pca:
        return None
    g = pca.get("channels", len(pca.get("explained", [])))
    k = min(6, pca.get("components", len(pca.get("explained", []))))
    return (
        f"{100 * pca['cumulative_at_6']:.1f} % of the variance of the glove's {g} channels lies in {k} principal"
        f" components (knee at the {pca['knee']}{_ordinal(pca['knee'])}; the paper: about 98 % in 6 of the Dexmo's 11,"
        f" knee at the 6th), over {pca['frames']} frames."
    )


def _ordinal(k: int) -> str:
    return "th" if 10 <= k % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(k % 10, "th")


#: The figures ``report.md`` shows under the verdict rather than in its closing list.
_TOP_FIGURES = ("accuracy_vs_cost.png", "error_vs_lookahead.png", "error_vs_delay.png")


def _markdown(ctx: dict[str, Any]) -> str:
    """``report.md``: every value that is not fixed text goes through ``_md``."""

    def row(*cells: Any) -> str:
        return "| " + " | ".join(_md(c) for c in cells) + " |"

    L = [f"# teleop-intent report: {_md(ctx['dataset']['name'])}", ""]
    L += [f"- {_md(k)}: {_md(v)}" for k, v in ctx["summary"]]
    if ctx["warnings"]:
        L += ["", "## Warnings", ""]
        L += [f"- **{_md(w['code'])}** ({_md(w['subject'])}): {_md(w['message'])}" for w in ctx["warnings"]]
    if ctx["mapping_only"]:
        L += ["", "## Only the mapping was compared", "", _md(ctx["mapping_only_line"])]
        L += _markdown_mapping(ctx)
        L += ["", "## Figures", ""] + [f"![{_md(n)}](figures/{n})" for n in ctx["figure_names"]]
        return "\n".join(L) + "\n"
    if "accuracy_vs_cost.png" in ctx["figure_names"]:
        L += ["", "## Accuracy against cost", "", "![accuracy against cost](figures/accuracy_vs_cost.png)", ""]
        L += [_md(ctx["cost_caption"])]
    L += ["", "## Verdict", ""] + [f"- {_md(s)}" for s in ctx["verdict"]]
    if "error_vs_lookahead.png" in ctx["figure_names"]:
        L += ["", "## Error against lookahead", "", "![error against lookahead](figures/error_vs_lookahead.png)", ""]
        L += [_md(ctx["lookahead_caption"])]
    L += _markdown_delay_trace(ctx)
    L += [
        "",
        "## Paper's Table 2 beside ours (test MSE / MAE on min-max normalised ψ, m = 1)",
        "",
        "| | model here | paper MSE | ours MSE | paper MAE | ours MAE |",
        "|---|---|---|---|---|---|",
    ]
    L += [
        row(r["label"], r["ours_model"], r["paper_mse"], r["ours_mse"], r["paper_mae"], r["ours_mae"])
        for r in ctx["paper"]
    ]
    if ctx["ensembles"]:
        L += ["", "Stacking weights (least squares on the bases' validation forecasts made at n against ψ[n + m]):", ""]
        L += [f"- {_md(e)}" for e in ctx["ensembles"]]
    for block in ctx["tables"]:
        L += [
            "",
            f"## m = {block['m']} ({block['ms']:.0f} ms ahead), all objects",
            "",
            "| model | RMSE (deg) | MSE (rad²) | 95 % CI | MAE (rad) | MSE norm | MAE norm | skill | cover95 | n | in MCS |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        L += [
            row(
                r["model"],
                r["rmse_deg"],
                r["mse"],
                r["ci"],
                r["mae"],
                r["mse_norm"],
                r["mae_norm"],
                r["skill"],
                r["coverage"],
                r["n"],
                r["mcs"],
            )
            for r in block["rows"]
        ]
    ft = ctx["folds"]
    if ft:
        L += [
            "",
            f"## Rolling-origin folds ({ft['k']} of {ft['requested']} fit): RMSE (deg) per fold at m = {ft['m']}",
            "",
            row("fold", "test frames", "n", *ft["keys"]),
            "|" + "---|" * (3 + len(ft["keys"])),
        ]
        L += [row(r["fold"], r["frames"], r["n"], *r["cells"]) for r in ft["rows"]]
    if ctx["training"]:
        L += [
            "",
            "## Training of the networks (validation RMSE beside persistence's on the same windows)",
            "",
            "| model | m | steps | epochs | stopped | best val loss | val RMSE (deg) | persistence (deg) | converged |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        L += [
            row(r["model"], r["m"], r["steps"], r["epochs"], r["stop"], r["best_val"], r["val_rmse"], r["pers_rmse"], r["converged"])
            for r in ctx["training"]
        ]
    L += [
        "",
        "## Timing (per step through `step`, batch 1, one thread)",
        "",
        "| model | fit (s) | p50 (µs) | p99 (µs) | frames/s (series) | params |",
        "|---|---|---|---|---|---|",
    ]
    L += [row(r["model"], r["fit_s"], r["p50"], r["p99"], r["throughput"], r["params"]) for r in ctx["timing"]]
    L += ["", "## Delay analysis", ""]
    for e in ctx["delay"]["entries"]:
        top = e["models"][:3]
        L.append(
            f"- {_md(_delay_label(e))} → m = {e['lookahead']}: "
            + "; ".join(
                _md(f"{x['model']}/{x['stream']} RMSE {x['rmse_deg']:.2f}° for {x['compute_ms']:.3f} ms of compute")
                for x in top
            )
        )
    L += _markdown_mapping(ctx)
    if ctx["skipped"]:
        L += ["", "## Skipped", ""] + [
            f"- {_md(s['model'])} ({_md(s['stream'])}): {_md(s['reason'])}" for s in ctx["skipped"]
        ]
    rest = [n for n in ctx["figure_names"] if n not in _TOP_FIGURES]  # the top ones are shown above
    if rest:
        L += ["", "## Figures", ""] + [f"![{_md(n)}](figures/{n})" for n in rest]
    return "\n".join(L) + "\n"


def _markdown_delay_trace(ctx: dict[str, Any]) -> list[str]:
    """The section "Across the link's delay" of ``report.md`` (nothing without a delay trace)."""
    dt = ctx["delay_trace"]
    if not dt:
        return []

    def row(*cells: Any) -> str:
        return "| " + " | ".join(_md(c) for c in cells) + " |"

    bins = dt["bins"]
    heads = [f"{b['label']}: {b['range']}, n = {b['n']}" for b in bins]
    L = ["", "## Across the link's delay", "", " ".join(_md(s) for s in dt["source_lines"])]
    L += ["", "**At each frame's own delay**", ""] + [f"- {_md(s)}" for s in dt["own"]]
    L += ["", "**At one fixed delay (the fixed-lookahead evaluation)**", ""] + [f"- {_md(s)}" for s in dt["fixed"]]
    for s in dt["notes"]:
        L += ["", _md(s)]
    if "error_vs_delay.png" in ctx["figure_names"]:
        L += ["", "![error against delay](figures/error_vs_delay.png)", "", _md(dt["caption"])]
    if dt["error_rows"]:
        L += ["", "### Errors by delay", "", _md(dt["error_note"]), ""]
        L += [row("model", "how", "all frames: RMSE (deg), 95 % interval", *heads, "spike cost (deg)")]
        L += ["|" + "---|" * (4 + len(bins))]
        L += [row(r["model"], r["how"], *(c["text"] for c in r["cells"]), r["spike_cost"]) for r in dt["error_rows"]]
        L += ["", "### Large errors and calibration by delay", "", _md(dt["calib_note"]), ""]
        L += [
            row(
                "model",
                f"> {dt['threshold']}°, all frames (%)",
                f"> {dt['threshold']}°, {dt['spike']['label']} (%)",
                "cover95, all frames (%)",
                *(f"cover95, {h}" for h in heads),
                "spread ratio",
            )
        ]
        L += ["|" + "---|" * (5 + len(bins))]
        L += [row(r["model"], r["over_all"], r["over_spike"], *r["cover"], r["sd_ratio"]) for r in dt["calib_rows"]]
    if dt["skipped"]:
        L += ["", "Not scored across the delay:", ""] + [f"- {_md(s)}" for s in dt["skipped"]]
    return L


def _markdown_mapping(ctx: dict[str, Any]) -> list[str]:
    """The mapping comparison and the glove PCA of ``report.md``."""
    L: list[str] = []
    mp = ctx["mapping"]
    if mp:
        L += ["", "## Glove → Allegro mapping", ""] + [f"- {_md(x)}" for x in ctx["mapping_lines"]]
        L += ["", "| mapping | RMSE (rad) | skill | per call (µs) | test pairs |", "|---|---|---|---|---|"]
        L += [
            "| " + " | ".join(_md(c) for c in (r["name"], r["rmse"], r["skill"], r["call_us"], r["n"])) + " |"
            for r in ctx["mapping_rows"]
        ]
        L += ["", "The paper's MappingNet reached 0.087–0.093 rad over all joints."]
    if ctx["pca_line"]:
        L += ["", "## Glove synergies (PCA)", "", _md(ctx["pca_line"])]
    return L


def _mapping_rows(results: Results) -> list[dict[str, str]]:
    mp = results.sections.get("mapping") or {}
    return [
        {
            "name": name,
            "rmse": _fmt(v, ".4f"),
            "skill": _fmt((mp.get("skill") or {}).get(name), ".3f"),
            "call_us": _fmt(mp.get("call_us", {}).get(name), ".1f"),
            "n": _fmt(mp.get("n", {}).get(name)),
        }
        for name, v in mp.get("rmse", {}).items()
    ]


def _mapping_only_summary(results: Results) -> list[tuple[str, str]]:
    """The run's facts when it compared the mapping alone (no ψ, so no split of ψ, no window)."""
    ds = results.dataset
    mp = results.sections.get("mapping") or {}
    return [
        (
            "dataset",
            f"{ds['name']} — {ds.get('mapping_sessions', ds['sessions'])} mapping sessions of {ds['sessions']},"
            " no session with a reference ψ",
        ),
        ("scope", ds.get("split_reason") or "only the mapping was compared"),
        ("mapping split", mp.get("split_reason", "–")),
        ("preset / seed", f"{results.config['preset']} / {results.config['seed']}"),
        (
            "machine",
            f"{results.machine.get('cpu')} ({results.machine.get('cores')} cores), Python {results.machine.get('python')}",
        ),
        ("wall time", f"{results.wall_s:.1f} s"),
    ]


def _context(results: Results, figs: dict[str, bytes]) -> dict[str, Any]:
    ds = results.dataset
    fps = ds["fps"]
    mapping_only = bool(ds.get("mapping_only"))
    common = {
        "dataset": ds,
        "mapping_only": mapping_only,
        "mapping_only_line": (
            "The dataset has no session with a finite reference ψ (only glove/robot pose pairs), so there is"
            " nothing to predict ψ from or to score it against: no ψ predictor was fitted or scored, and"
            " only the glove → Allegro mapping (and the glove's PCA) was compared."
        ),
        "mapping": results.sections.get("mapping"),
        "mapping_lines": _mapping_lines(results),
        "mapping_rows": _mapping_rows(results),
        "pca_line": _pca_line(results),
        "warnings": _warning_lines(results),
        "warning_groups": _warning_groups(_warning_lines(results)),
        "sections": results.sections,
        "figures": {n: base64.b64encode(b).decode("ascii") for n, b in figs.items()},
        "figure_names": list(figs),
        "cost_caption": _cost_caption(_cost_panels(results)) if results.rows else "",
        "lookahead_caption": _LOOKAHEAD_CAPTION,
        "delay_trace": None if mapping_only else _delay_trace(results),
        "machine": results.machine,
    }
    if mapping_only:  # the ψ parts of the report are empty: nothing was predicted or scored
        empty: dict[str, Any] = {"verdict": [], "paper": [], "ensembles": [], "folds": None, "training": []}
        empty |= {"tables": [], "per_object": [], "per_object_m": None, "timing": [], "delay": results.delay}
        empty |= {"delay_labels": [], "skipped": results.skipped, "stream_acc": []}
        return common | empty | {"summary": _mapping_only_summary(results)}
    summary = [
        (
            "dataset",
            f"{ds['name']} — {ds['task_sessions']} task sessions of {ds['sessions']}, objects {', '.join(ds['objects'])}, {fps:g} fps",
        ),
        ("split", _split_line(ds)),
        ("test data", ds["test_dataset"] or "the test part of the same dataset"),
        ("scoring window W", f"{results.window} frames (every model scored on the same samples)"),
        ("preset / seed", f"{results.config['preset']} / {results.config['seed']}"),
        ("lookaheads", ", ".join(str(m) for m in results.config["lookaheads_run"])),
        ("filters fitted by", _objective_line(results)),
        ("streams", ", ".join(results.streams["used"])),
        ("ψ range (train)", f"{math.degrees(ds['psi_train_range']):.1f}° (the min-max scale of the normalised scores)"),
        (
            "machine",
            f"{results.machine.get('cpu')} ({results.machine.get('cores')} cores), Python {results.machine.get('python')}",
        ),
        ("wall time", f"{results.wall_s:.1f} s"),
        ("fitted on", executor_line(results.sections.get("executor"))),
    ]
    tables = [
        {"m": int(m), "ms": int(m) / fps * 1000, "rows": _model_rows(results, int(m))}
        for m in sorted(results.statistics, key=int)
    ]
    objects = [o for o in ds["objects"] if any(r["object"] == o for r in results.rows)]
    m0 = min((int(m) for m in results.statistics), default=1)
    per_object = [{"object": o, "rows": _model_rows(results, m0, o)} for o in objects]
    stream_acc = [
        {"stream": k, "rmse_deg": _fmt(v["rmse_deg"], ".2f"), "missing": _fmt(100 * v["missing_fraction"], ".1f")}
        for k, v in results.streams.get("accuracy", {}).items()
    ]
    return common | {
        "summary": summary,
        "verdict": verdict(results),
        "paper": _paper_table(results),
        "ensembles": _ensemble_lines(results),
        "folds": _fold_table(results),
        "training": _training_rows(results),
        "tables": tables,
        "per_object": per_object,
        "per_object_m": m0,
        "timing": _timing_rows(results),
        "delay": results.delay,
        "delay_labels": [_delay_label(e) for e in results.delay.get("entries", [])],
        "skipped": results.skipped,
        "stream_acc": stream_acc,
    }


def write_report(results: Results, out: str | Path, *, force: bool = False) -> Path:
    """Write the report folder ``out``; return its path.

    Raises
    ------
    FileExistsError
        If ``out`` exists and is not empty, unless ``force``.
    """
    import jinja2

    out = Path(out)
    refuse_non_empty(out, force, "pass --force to replace it")
    figs = _figures(results)
    ctx = _context(results, figs)
    env = jinja2.Environment(
        loader=jinja2.PackageLoader("evaluation", "templates"),
        autoescape=jinja2.select_autoescape(["html", "j2"], default=True),
        undefined=jinja2.StrictUndefined,
    )
    html = env.get_template("report.html.j2").render(**ctx)
    with atomic_folder(out) as tmp:
        (tmp / "figures").mkdir()
        for name, data in figs.items():
            (tmp / "figures" / name).write_bytes(data)
        (tmp / "index.html").write_text(html, encoding="utf-8")
        (tmp / "report.md").write_text(_markdown(ctx), encoding="utf-8")
        (tmp / "results.json").write_text(
            json.dumps(jsonable(results.to_dict()), indent=1, allow_nan=False) + "\n", encoding="utf-8"
        )
        with open(tmp / "results.csv", "w", newline="", encoding="utf-8") as fh:
            w = csv.DictWriter(fh, fieldnames=list(ROW_FIELDS))
            w.writeheader()
            for r in results.rows:
                w.writerow(
                    {k: ("" if (isinstance(r[k], float) and not math.isfinite(r[k])) else r[k]) for k in ROW_FIELDS}
                )
    return out
