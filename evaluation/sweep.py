"""Sweeps: the same benchmark over several seeds, datasets and presets, and the spread of its
numbers from seed to seed.

A learned model's error from one seed is one draw: its training's initial weights, batches
and dropout, the bootstrap of its intervals, all depend on the seed. A sweep runs one member
per seed × dataset × preset (``SweepMember``), each a whole run of ``run_benchmark`` with its
own report, and summarises each model's MSE at each lookahead over the seeds of a dataset and
preset: mean, standard deviation (ddof = 1), range, how often the model was in the member's
Model Confidence Set and how often it had the lowest MSE (``summarize``).

On a Dask executor (``evaluation.executor``) the members' tasks are all submitted at once,
one task graph for the whole sweep; every member's latencies are measured in this process
once every member's fits have finished, one member at a time, so that no fit competes with a
timing for the cores. Serially, one member after the other.

The sweep's folder holds ``members/LABEL/`` (each member's own report, written as soon as it
finishes; ``--resume`` skips those already there), and once every member has finished
``index.html``, ``report.md``, ``sweep.json`` (the plan, the summary, each member's rows),
``sweep.csv`` (one row per seed × dataset × preset × model × stream × m), ``results.csv`` (the
summary, one row per dataset × preset × model × stream × m) and ``figures/``.
"""

from __future__ import annotations

import csv
import io
import json
import math
import shutil
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.dataset import Dataset
from evaluation.runner import RunConfig, run_benchmark

__all__ = [
    "MEMBER_FIELDS",
    "SUMMARY_FIELDS",
    "SweepMember",
    "SweepResults",
    "leader_lines",
    "member_rows",
    "run_sweep",
    "summarize",
    "write_sweep_report",
]

#: Columns of ``sweep.csv``: one row per member × model × stream × m (object "all").
MEMBER_FIELDS = (
    "dataset", "preset", "seed", "model", "stream", "family", "lookahead", "mse", "mae", "rmse_deg",
    "skill", "n", "in_mcs", "led", "step_us_p50",
)  # fmt: skip

#: Columns of the summary (``results.csv``, ``sweep.json``): one row per dataset × preset ×
#: model × stream × m, over the seeds.
SUMMARY_FIELDS = (
    "dataset", "preset", "model", "stream", "family", "lookahead", "seeds", "mse_mean", "mse_std",
    "mse_min", "mse_max", "rmse_deg_mean", "skill_mean", "skill_std", "in_mcs", "led",
)  # fmt: skip


@dataclass(frozen=True)
class SweepMember:
    """One run of a sweep: a dataset (by its label), a preset and a seed."""

    dataset: str
    preset: str
    seed: int

    @property
    def label(self) -> str:
        """The member's folder name under ``members/``."""
        return f"{self.dataset}-{self.preset}-seed{self.seed}"


@dataclass
class SweepResults:
    """What a sweep's report shows (``sweep.json`` is ``to_dict``)."""

    members: list[SweepMember]
    configs: dict[str, dict[str, Any]]  # preset -> the RunConfig of its members (seed aside)
    datasets: dict[str, str]  # label -> where it came from
    rows: list[dict[str, Any]]  # member_rows of every member
    summary: list[dict[str, Any]]
    executor: dict[str, Any] = field(default_factory=dict)
    resumed: list[str] = field(default_factory=list)  # members taken from an earlier sweep
    wall_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": "sweep",
            "members": [asdict(m) | {"label": m.label} for m in self.members],
            "configs": self.configs,
            "datasets": self.datasets,
            "summary": self.summary,
            "rows": self.rows,
            "executor": self.executor,
            "resumed": self.resumed,
            "wall_s": self.wall_s,
        }


def member_rows(member: SweepMember, doc: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The rows of ``sweep.csv`` of one member, from its ``results.json`` document.

    ``in_mcs`` is whether the model was in the member's Model Confidence Set at that m; ``led``
    whether it had the lowest test MSE there (ties: every one of them).
    """
    rows = [r for r in doc.get("rows", []) if r.get("object") == "all"]
    best: dict[int, float] = {}
    for r in rows:
        best[r["lookahead"]] = min(best.get(r["lookahead"], math.inf), r["mse"])
    out = []
    for r in rows:
        m = r["lookahead"]
        key = f"{r['model']}/{r['stream']}"
        included = doc.get("statistics", {}).get(str(m), {}).get("mcs", {}).get("included", [])
        out.append(
            {
                "dataset": member.dataset,
                "preset": member.preset,
                "seed": member.seed,
                "model": r["model"],
                "stream": r["stream"],
                "family": r["family"],
                "lookahead": m,
                "mse": r["mse"],
                "mae": r["mae"],
                "rmse_deg": r["rmse_deg"],
                "skill": r["skill"],
                "n": r["n"],
                "in_mcs": key in included,
                "led": r["mse"] == best[m],
                "step_us_p50": r.get("step_us_p50"),
            }
        )
    return out


def summarize(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Each model's numbers over the seeds of one dataset and preset, at each m.

    ``mse_std`` and ``skill_std`` are sample standard deviations (ddof = 1; NaN with one
    seed); ``in_mcs`` and ``led`` count the seeds in which the model was in the confidence set
    and had the lowest MSE. A model missing from some members (a failed fit) has fewer
    ``seeds``. Sorted by dataset, preset, m, then mean MSE.
    """
    groups: dict[tuple, list[Mapping[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["dataset"], r["preset"], r["model"], r["stream"], r["lookahead"]), []).append(r)
    out = []
    for (ds, preset, model, stream, m), rs in groups.items():
        mse = np.array([r["mse"] for r in rs], dtype=float)
        skill = np.array([np.nan if r["skill"] is None else r["skill"] for r in rs], dtype=float)
        rmse = np.array([r["rmse_deg"] for r in rs], dtype=float)
        two = mse.size > 1
        out.append(
            {
                "dataset": ds,
                "preset": preset,
                "model": model,
                "stream": stream,
                "family": rs[0]["family"],
                "lookahead": m,
                "seeds": int(mse.size),
                "mse_mean": float(np.mean(mse)),
                "mse_std": float(np.std(mse, ddof=1)) if two else math.nan,
                "mse_min": float(np.min(mse)),
                "mse_max": float(np.max(mse)),
                "rmse_deg_mean": float(np.mean(rmse)),
                "skill_mean": float(np.nanmean(skill)) if np.isfinite(skill).any() else math.nan,
                "skill_std": float(np.nanstd(skill, ddof=1)) if np.isfinite(skill).sum() > 1 else math.nan,
                "in_mcs": int(sum(bool(r["in_mcs"]) for r in rs)),
                "led": int(sum(bool(r["led"]) for r in rs)),
            }
        )
    out.sort(key=lambda r: (r["dataset"], r["preset"], r["lookahead"], r["mse_mean"]))
    return out


class _Gate:
    """Holds every member's scoring until the fits of all running members are done, then lets
    them score (and time, and write their reports) one at a time."""

    def __init__(self, members: int) -> None:
        self._left = members
        self._cond = threading.Condition()
        self.lock = threading.Lock()

    def arrive(self) -> None:
        with self._cond:
            self._left -= 1
            self._cond.notify_all()

    def wait(self) -> None:
        with self._cond:
            self._cond.wait_for(lambda: self._left <= 0)


class _MemberGate:
    """One member's passage through the ``_Gate`` (``run_benchmark``'s scoring block)."""

    def __init__(self, gate: _Gate) -> None:
        self.gate = gate
        self.arrived = False

    def arrive(self) -> None:
        if not self.arrived:
            self.arrived = True
            self.gate.arrive()

    def __enter__(self) -> None:
        self.arrive()
        self.gate.wait()
        self.gate.lock.acquire()

    def __exit__(self, *exc: Any) -> None:
        self.gate.lock.release()


def _read_member(folder: Path) -> dict[str, Any] | None:
    """A finished member's ``results.json`` (None if it is not there or not complete)."""
    try:
        return json.loads((folder / "results.json").read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return None


def run_sweep(
    members: Sequence[SweepMember],
    datasets: Mapping[Any, Dataset],
    configs: Mapping[str, RunConfig],
    out: str | Path,
    *,
    executor: Any = None,
    resume: bool = False,
    progress: Callable[[str], None] | None = None,
    task_progress: bool = False,
    sources: Mapping[str, str] | None = None,
) -> SweepResults:
    """Run every member (skipping, with ``resume``, those whose report is in ``out/members``)
    and write the sweep's report to ``out``.

    Parameters
    ----------
    members : sequence of SweepMember
    datasets : mapping
        Dataset label -> the dataset (``SweepMember.dataset`` names one); a key (label, preset)
        gives that preset's members their own dataset (the simulated world of ``quick`` is
        shorter than the others').
    configs : mapping
        Preset -> the RunConfig of its members; each member's is this one with its seed.
    out : path-like
        The sweep's folder (made if missing; the caller has checked it may be written).
    executor : SerialExecutor or DaskExecutor, optional
        Where the fits run (default: serially, here). The caller owns it.
    resume : bool
        Members already finished in ``out`` (their ``results.json`` present) are not run again.
    progress : callable, optional
        Receives one line per member started and finished.
    task_progress : bool
        Also pass it each task's line (serially only: in parallel the members' lines would
        interleave).
    sources : mapping, optional
        Dataset label -> where it came from (for the report).

    Raises
    ------
    evaluation.executor.TaskFailed
        If a member could not be finished; the members that did are kept, the sweep's own
        report is not written.
    KeyboardInterrupt
        On Ctrl-C, saying how many members finished (kept for ``--resume``).
    """
    from evaluation.executor import SerialExecutor
    from evaluation.report import write_report

    t0 = time.perf_counter()
    out = Path(out)
    say = progress or (lambda _msg: None)
    ex = executor if executor is not None else SerialExecutor()
    folder = out / "members"
    folder.mkdir(parents=True, exist_ok=True)
    docs: dict[str, dict[str, Any]] = {}
    resumed = []
    for mb in members:
        doc = _read_member(folder / mb.label) if resume else None
        if doc is not None:
            docs[mb.label] = doc
            resumed.append(mb.label)
    todo = [mb for mb in members if mb.label not in docs]
    if resumed:
        say(f"{len(resumed)} of {len(members)} members already finished in {folder}: not run again")
    locks = {"report": threading.Lock()}  # in parallel: the gate's, so no report is drawn during a timing
    errors: list[tuple[SweepMember, BaseException]] = []

    def run_member(mb: SweepMember, gate: _MemberGate | None, member_progress: Any) -> None:
        config = _with_seed(configs[mb.preset], mb.seed)
        ck = folder / f"{mb.label}.training"
        again = resume and ck.is_dir()
        try:
            ds = datasets[(mb.dataset, mb.preset)] if (mb.dataset, mb.preset) in datasets else datasets[mb.dataset]
            results = run_benchmark(
                ds, config, progress=member_progress, checkpoints=ck, resume=again,
                executor=ex, _gate=gate,
            )  # fmt: skip
        finally:
            if gate is not None:
                gate.arrive()
        for name, n in (results.sections.get("executor", {}).get("retried") or {}).items():
            say(f"member {mb.label}: task {name} was restarted {n} time(s) after its worker died")
        with locks["report"]:
            write_report(results, folder / mb.label, force=True)
        shutil.rmtree(ck, ignore_errors=True)
        docs[mb.label] = _read_member(folder / mb.label) or {}
        say(f"member {mb.label} finished ({len(docs)}/{len(members)})")

    if not ex.parallel:
        for i, mb in enumerate(todo, 1):
            say(f"member {i}/{len(todo)}: {mb.label}")
            prefix = _prefixed(progress, mb.label) if task_progress else None
            try:
                run_member(mb, None, prefix if prefix is not None else False)
            except KeyboardInterrupt:
                raise KeyboardInterrupt(_interrupted(len(docs), len(members), folder)) from None
    else:
        from evaluation.executor import warm_imports

        warm_imports()  # before the threads: concurrent first imports of modules can deadlock
        import evaluation.report  # noqa: F401  (the reports are written from the threads)

        gate = _Gate(len(todo))
        locks["report"] = gate.lock
        threads = []
        for mb in todo:

            def target(mb: SweepMember = mb) -> None:
                try:
                    run_member(mb, _MemberGate(gate), False)
                except BaseException as exc:  # pooled: the main thread raises the first
                    errors.append((mb, exc))

            th = threading.Thread(target=target, name=f"sweep-{mb.label}", daemon=True)
            threads.append(th)
        say(f"{len(todo)} members on {ex.describe()['workers']} Dask worker(s), one task graph")
        for th in threads:
            th.start()
        try:
            for th in threads:
                while th.is_alive():
                    th.join(0.2)
        except KeyboardInterrupt:
            ex.close()  # the futures of every member go with the client
            raise KeyboardInterrupt(_interrupted(len(docs), len(members), folder)) from None
    if errors:
        mb, exc = errors[0]
        from evaluation.executor import TaskFailed

        if isinstance(exc, TaskFailed):
            raise TaskFailed(
                f"member {mb.label}: {exc}; {len(docs)} of {len(members)} members finished and are kept in"
                f" {folder}: run the same command with --resume to continue"
            ) from None
        raise exc

    rows = [r for mb in members for r in member_rows(mb, docs[mb.label])]
    results = SweepResults(
        members=list(members),
        configs={p: asdict(c) for p, c in configs.items()},
        datasets=dict(sources or {str(k): str(k) for k in datasets}),
        rows=rows,
        summary=summarize(rows),
        executor=ex.describe(),
        resumed=resumed,
    )
    results.wall_s = time.perf_counter() - t0
    write_sweep_report(results, out)
    return results


def _with_seed(config: RunConfig, seed: int) -> RunConfig:
    from dataclasses import replace

    return replace(config, seed=int(seed))


def _prefixed(progress: Callable[[str], None] | None, label: str) -> Callable[[str], None] | None:
    if progress is None:
        return None
    return lambda msg: progress(f"{label}: {msg}")


def _interrupted(done: int, total: int, folder: Path) -> str:
    return (
        f"interrupted: {done} of {total} members finished and are kept in {folder} (the sweep's own report"
        " is not written); run the same command with --resume to continue"
    )


# -- the report --------------------------------------------------------------------------------
def _fmt(v: Any, spec: str = ".3g") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return format(v, spec)


def _groups(results: SweepResults) -> list[tuple[str, str]]:
    return sorted({(r["dataset"], r["preset"]) for r in results.summary})


def _show_m(results: SweepResults) -> list[int]:
    return sorted({r["lookahead"] for r in results.summary})


def _figures(results: SweepResults) -> dict[str, bytes]:
    """Per dataset × preset and m: each model's MSE in every seed (dots) and their mean (bar)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figs: dict[str, bytes] = {}
    for ds, preset in _groups(results):
        for m in _show_m(results):
            summ = [r for r in results.summary if (r["dataset"], r["preset"], r["lookahead"]) == (ds, preset, m)]
            if not summ:
                continue
            summ = summ[:16]  # the 16 best by mean MSE
            keys = [f"{r['model']}/{r['stream']}" for r in summ]
            fig, ax = plt.subplots(figsize=(7.5, 0.28 * len(keys) + 1.2))
            for i, r in enumerate(summ):
                vals = [
                    x["mse"] for x in results.rows
                    if (x["dataset"], x["preset"], x["lookahead"], x["model"], x["stream"])
                    == (ds, preset, m, r["model"], r["stream"])
                ]  # fmt: skip
                colour = "#d9730d" if r["family"] == "learned" else "#1f6feb"  # networks: their seed matters
                ax.scatter(vals, [i] * len(vals), s=12, color=colour, alpha=0.7, zorder=3)
                ax.plot([r["mse_min"], r["mse_max"]], [i, i], color="#8ba3c7", lw=1, zorder=2)
                ax.scatter([r["mse_mean"]], [i], marker="|", s=120, color="#0f2540", zorder=4)
            ax.set_yticks(range(len(keys)), [k.replace("_", r"\_") for k in keys], fontsize=7)
            ax.invert_yaxis()
            ax.set_xscale("log")
            ax.set_xlabel("test MSE (rad²), one dot per seed (orange: learned, blue: classical); bar: mean")
            ax.set_title(f"{ds}, {preset}, m = {m}: seed-to-seed spread", fontsize=9)
            ax.grid(True, alpha=0.3)
            buf = io.BytesIO()
            fig.tight_layout()
            fig.savefig(buf, format="png", dpi=110)
            plt.close(fig)
            figs[f"spread-{ds}-{preset}-m{m}.png"] = buf.getvalue()
    return figs


def _table_rows(results: SweepResults, ds: str, preset: str, m: int) -> list[dict[str, str]]:
    out = []
    for r in results.summary:
        if (r["dataset"], r["preset"], r["lookahead"]) != (ds, preset, m):
            continue
        cv = r["mse_std"] / r["mse_mean"] if r["mse_mean"] > 0 and math.isfinite(r["mse_std"]) else math.nan
        out.append(
            {
                "model": f"{r['model']}/{r['stream']}",
                "mse": f"{_fmt(r['mse_mean'])} ± {_fmt(r['mse_std'], '.2g')}",
                "cv": _fmt(100 * cv, ".0f") + (" %" if math.isfinite(cv) else ""),
                "range": f"{_fmt(r['mse_min'])} – {_fmt(r['mse_max'])}",
                "rmse": _fmt(r["rmse_deg_mean"], ".3f"),
                "skill": f"{_fmt(r['skill_mean'], '.3f')} ± {_fmt(r['skill_std'], '.2g')}",
                "mcs": f"{r['in_mcs']}/{r['seeds']}",
                "led": f"{r['led']}/{r['seeds']}",
            }
        )
    return out


def leader_lines(results: SweepResults) -> list[str]:
    """One sentence per dataset × preset and m: who leads on average, and how stable that is."""
    lines = []
    for ds, preset in _groups(results):
        for m in _show_m(results):
            summ = [r for r in results.summary if (r["dataset"], r["preset"], r["lookahead"]) == (ds, preset, m)]
            if not summ:
                continue
            top = summ[0]
            n = top["seeds"]
            leaders = sorted(summ, key=lambda r: -r["led"])
            most = leaders[0]
            lines.append(
                f"{ds}, {preset}, m = {m}: lowest mean MSE {top['model']}/{top['stream']}"
                f" ({_fmt(top['mse_mean'])} ± {_fmt(top['mse_std'], '.2g')} rad² over {n} seed(s));"
                f" led in {most['led']} of {most['seeds']} seeds: {most['model']}/{most['stream']}"
            )
    return lines


def write_sweep_report(results: SweepResults, out: str | Path) -> Path:
    """Write the sweep's own files into ``out`` (beside ``members/``); return ``out``."""
    import jinja2

    from evaluation.report import jsonable

    out = Path(out)
    figs = _figures(results)
    tables = [
        {"dataset": ds, "preset": preset, "m": m, "rows": _table_rows(results, ds, preset, m),
         "figure": f"spread-{ds}-{preset}-m{m}.png"}
        for ds, preset in _groups(results) for m in _show_m(results)
    ]  # fmt: skip
    seeds = sorted({mb.seed for mb in results.members})
    ctx = {
        "members": [
            {
                "label": mb.label,
                "dataset": mb.dataset,
                "preset": mb.preset,
                "seed": mb.seed,
                "resumed": mb.label in results.resumed,
            }
            for mb in results.members
        ],
        "seeds": seeds,
        "datasets": results.datasets,
        "presets": sorted(results.configs),
        "tables": [t for t in tables if t["rows"]],
        "leaders": leader_lines(results),
        "executor": results.executor,
        "wall_s": results.wall_s,
    }
    env = jinja2.Environment(
        loader=jinja2.PackageLoader("evaluation", "templates"),
        autoescape=jinja2.select_autoescape(["html", "j2"], default=True),
        undefined=jinja2.StrictUndefined,
    )
    (out / "figures").mkdir(parents=True, exist_ok=True)
    for name, data in figs.items():
        (out / "figures" / name).write_bytes(data)
    (out / "index.html").write_text(env.get_template("sweep.html.j2").render(**ctx), encoding="utf-8")
    (out / "report.md").write_text(_markdown(ctx), encoding="utf-8")
    (out / "sweep.json").write_text(
        json.dumps(jsonable(results.to_dict()), indent=1, allow_nan=False) + "\n", encoding="utf-8"
    )
    for name, fields, rows in (
        ("sweep.csv", MEMBER_FIELDS, results.rows),
        ("results.csv", SUMMARY_FIELDS, results.summary),
    ):
        with open(out / name, "w", newline="", encoding="utf-8") as fh:
            w = csv.DictWriter(fh, fieldnames=list(fields))
            w.writeheader()
            for r in rows:
                w.writerow({k: ("" if isinstance(r[k], float) and not math.isfinite(r[k]) else r[k]) for k in fields})
    return out


def _markdown(ctx: Mapping[str, Any]) -> str:
    lines = [
        "# teleop-intent sweep: the seed-to-seed spread",
        "",
        f"{len(ctx['members'])} runs: seeds {', '.join(map(str, ctx['seeds']))} ×"
        f" datasets {', '.join(ctx['datasets'])} × presets {', '.join(ctx['presets'])};"
        f" fitted on {ctx['executor'].get('kind', '?')} ({ctx['executor'].get('workers', 1)} worker(s)),"
        f" {ctx['wall_s']:.0f} s.",
        "",
        "Each member's own report is in `members/LABEL/`. MSE is mean ± standard deviation over the seeds"
        " (ddof = 1); *in MCS* and *led* count the seeds in which the model was in that run's Model"
        " Confidence Set and had its lowest MSE.",
        "",
    ]
    lines += [f"- {s}" for s in ctx["leaders"]]
    for t in ctx["tables"]:
        lines += [
            "",
            f"## {t['dataset']}, {t['preset']}, m = {t['m']}",
            "",
            f"![spread](figures/{t['figure']})",
            "",
            "| model | MSE (rad²) mean ± sd | sd/mean | range | RMSE (deg) | skill | in MCS | led |",
            "|---|---:|---:|---:|---:|---:|---:|---:|",
        ]
        lines += [
            f"| {r['model']} | {r['mse']} | {r['cv']} | {r['range']} | {r['rmse']} | {r['skill']} | {r['mcs']} |"
            f" {r['led']} |"
            for r in t["rows"]
        ]
    lines += ["", "## Members", ""]
    for m in ctx["members"]:
        again = " (from an earlier, resumed sweep)" if m["resumed"] else ""
        lines.append(f"- [{m['label']}](members/{m['label']}/report.md){again}")
    return "\n".join(lines) + "\n"
