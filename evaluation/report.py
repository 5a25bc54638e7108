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
from pathlib import Path
from typing import Any

import numpy as np

from evaluation._io import atomic_folder, refuse_non_empty
from evaluation.runner import ROW_FIELDS, Results

__all__ = ["PAPER_TABLE2", "jsonable", "verdict", "write_report"]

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


# -- figures -----------------------------------------------------------------------------------
#: How the mode-probability panel names an IMM's motion models (``estimators.MotionModel``).
_MODE_WORDS = {"hold": "hold", "cv": "move (CV)", "ca": "accelerate (CA)", "damped": "damped"}


def _figures(results: Results) -> dict[str, bytes]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"figure.dpi": 110, "axes.grid": True, "grid.alpha": 0.3, "font.size": 9})
    figs: dict[str, bytes] = {}

    def save(name: str, fig: Any) -> None:
        buf = io.BytesIO()
        fig.tight_layout()
        fig.savefig(buf, format="png")
        plt.close(fig)
        figs[name] = buf.getvalue()

    # MSE against lookahead, per model (the paper's ablation)
    rows = [r for r in results.rows if r["object"] == "all"]
    if rows:
        fig, ax = plt.subplots(figsize=(7.5, 4.2))
        keys = sorted({(r["model"], r["stream"]) for r in rows})
        for model, stream in keys:
            rs = sorted((r for r in rows if (r["model"], r["stream"]) == (model, stream)), key=lambda r: r["lookahead"])
            ms = [r["lookahead"] for r in rs]
            ax.plot(
                ms,
                [r["rmse_deg"] for r in rs],
                marker="o",
                ms=3,
                ls="-" if rs[0]["family"] == "learned" else "--",
                label=_tex(f"{model}/{stream}"),
            )
        ax.set_xlabel("lookahead m (frames)")
        ax.set_ylabel("test RMSE (deg)")
        ax.set_title("Error against lookahead")
        ax.legend(fontsize=6, ncol=3)
        save("error_vs_lookahead.png", fig)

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
    L += ["", "## Verdict", ""] + [f"- {_md(s)}" for s in ctx["verdict"]]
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
    L += ["", "## Figures", ""] + [f"![{_md(n)}](figures/{n})" for n in ctx["figure_names"]]
    return "\n".join(L) + "\n"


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
        "sections": results.sections,
        "figures": {n: base64.b64encode(b).decode("ascii") for n, b in figs.items()},
        "figure_names": list(figs),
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
