"""The benchmark runner: every model on the same data, scored the same way, timed the same way.

``run_benchmark(dataset, config)`` splits the dataset (``evaluation.splits``), builds the ψ
observation streams (``evaluation.streams``), fits every model of the run on the training part
(tuning on validation), predicts the test part, scores all models on the one common sample set
of the scoring rule (``evaluation.scoring``), adds the statistics (``evaluation.metrics``), the
delay analysis and the timing (``evaluation.timing``), and returns a ``Results`` object from
which the report is rendered (``evaluation.report``). Nothing here renders; nothing in the
report computes.
"""

from __future__ import annotations

import contextlib
import copy
import math
import re
import sys
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from estimators.interface import Series
from evaluation import metrics
from evaluation.dataset import Dataset, Session
from evaluation.registry import Family, ModelSpec, default_specs
from evaluation.scoring import aligned_targets, scored_mask
from evaluation.splits import Split, SplitMode, split_sessions, train_val_split
from evaluation.streams import StreamSet, build_streams
from evaluation.timing import machine_info, time_predictor

__all__ = [
    "RESULTS_VERSION",
    "TIMING_FIELDS",
    "Results",
    "RunConfig",
    "RunInterrupted",
    "run_benchmark",
    "without_timing",
]

#: Version of the ``results.json`` layout.
RESULTS_VERSION = "1"

_PRESETS = ("quick", "standard", "paper")


@dataclass(frozen=True)
class RunConfig:
    """Settings of one benchmark run (written into ``results.json``).

    Attributes
    ----------
    preset : str
        ``quick`` (tests, a first look), ``standard`` (default), ``paper`` (Table 1 training).
    lookaheads : tuple of int
        The m values (frames) to evaluate; those the delay analysis needs are added.
    models : tuple of str
        Only these models (by name, ``Name`` or ``Name/stream``); empty = all.
    seed : int
        Seed of every random choice (splits, training, bootstrap).
    split : str
        ``time`` (chronological 0.8/0.1/0.1 inside each session, the paper's) or ``session``.
    window : int
        Lower bound of W, the scoring rule's window (frames); W is the larger of this and the
        longest input window of any model in the run. 20 = the paper's kinaesthetic window.
    bootstrap_reps : int
        Replications of the block bootstrap (intervals) and of the MCS.
    mcs_size : float
        Size of the Model Confidence Set test.
    delay_ms : tuple of float
        Round-trip delays for the delay analysis; empty = those recorded in the test sessions
        (``delay_ms`` in their metadata), else 76 and 100 ms (the paper's range).
    timing_steps : int
        Steps timed per model for the latency (after a warm-up of 50).
    device : str
        ``cpu`` or ``cuda`` for the networks.
    learned_lookaheads : tuple of int, optional
        The m at which the networks are trained (one training per network and m). Default:
        every m under ``paper``; m = 1 and the delay analysis' m otherwise, which keeps the
        ``standard`` run within its 5-minute budget on 2 cores (filters run at every m).
    """

    preset: str = "standard"
    lookaheads: tuple[int, ...] = (1, 2, 3, 5, 10)
    models: tuple[str, ...] = ()
    seed: int = 0
    split: str = "time"
    window: int = 20
    bootstrap_reps: int = 500
    mcs_size: float = 0.05
    delay_ms: tuple[float, ...] = ()
    timing_steps: int = 2000
    device: str = "cpu"
    learned_lookaheads: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        if self.preset not in _PRESETS:
            raise ValueError(f"preset {self.preset!r} is not one of {', '.join(_PRESETS)}")
        la = tuple(int(m) for m in self.lookaheads)
        if not la or any(m < 1 for m in la):
            raise ValueError(f"lookaheads must be integers >= 1, got {self.lookaheads}")
        object.__setattr__(self, "lookaheads", tuple(sorted(set(la))))
        SplitMode(self.split)
        if self.window < 1:
            raise ValueError(f"window must be >= 1, got {self.window}")
        if self.bootstrap_reps < 50:
            raise ValueError(f"bootstrap_reps must be >= 50, got {self.bootstrap_reps}")
        if not 0 < self.mcs_size < 1:
            raise ValueError(f"mcs_size must be in (0, 1), got {self.mcs_size}")
        if any(not (d > 0 and math.isfinite(d)) for d in self.delay_ms):
            raise ValueError(f"delay_ms must be positive, got {self.delay_ms}")
        if self.device not in ("cpu", "cuda"):
            raise ValueError(f"device must be 'cpu' or 'cuda', got {self.device!r}")
        object.__setattr__(self, "models", tuple(self.models))
        if self.learned_lookaheads is not None:
            object.__setattr__(self, "learned_lookaheads", tuple(sorted({int(m) for m in self.learned_lookaheads})))
        object.__setattr__(self, "delay_ms", tuple(float(d) for d in self.delay_ms))


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`run_benchmark`; ``str()`` says where it stopped and what is kept.

    Attributes
    ----------
    stage : str
        What was running (e.g. ``fitting EncoderPredictor/vis at m=3``).
    done, total : int
        Model fits finished, of those planned.
    training : str or None
        The interrupted training's own account (epochs done, saved state), if one was running.
    checkpoints : Path or None
        The folder of training states a ``--resume`` continues from.
    """

    def __init__(self, stage: str, done: int, total: int, training: str | None, checkpoints: Path | None) -> None:
        super().__init__(stage)
        self.stage, self.done, self.total = stage, done, total
        self.training, self.checkpoints = training, checkpoints

    def __str__(self) -> str:
        text = f"interrupted while {self.stage} ({self.done} of {self.total} model fits finished)"
        if self.training:
            text += f"; {self.training}"
        return text


@dataclass
class Results:
    """Everything a report shows. ``to_dict`` is the ``results.json`` content."""

    config: dict[str, Any]
    dataset: dict[str, Any]
    window: int
    machine: dict[str, Any]
    rows: list[dict[str, Any]]
    skipped: list[dict[str, str]] = field(default_factory=list)
    statistics: dict[str, Any] = field(default_factory=dict)
    delay: dict[str, Any] = field(default_factory=dict)
    streams: dict[str, Any] = field(default_factory=dict)
    sections: dict[str, Any] = field(default_factory=dict)
    traces: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "version": RESULTS_VERSION,
            "config": self.config,
            "dataset": self.dataset,
            "window": self.window,
            "machine": self.machine,
            "rows": self.rows,
            "skipped": self.skipped,
            "statistics": self.statistics,
            "delay": self.delay,
            "streams": self.streams,
            **self.sections,
            "wall_s": self.wall_s,
        }

    def table(self, lookahead: int, obj: str = "all") -> list[dict[str, Any]]:
        """Rows of one lookahead and object, best MSE first."""
        rows = [r for r in self.rows if r["lookahead"] == lookahead and r["object"] == obj]
        return sorted(rows, key=lambda r: r["mse"])


#: Fields of a row, in CSV column order (DESIGN.md, "Results format").
ROW_FIELDS = (
    "model", "stream", "family", "object", "lookahead", "mse", "mae", "mse_norm", "mae_norm",
    "rmse_deg", "n", "skill", "mse_lo", "mse_hi", "coverage95", "fit_s", "step_us_p50",
    "step_us_p99", "series_per_s", "params",
)  # fmt: skip

#: Keys of ``results.json`` that hold wall-clock measurements, wherever they appear: fit times
#: (s), step latencies (µs) and throughput of the models, the mapping models' time per call (µs),
#: the compute a step adds to a delay (ms), the simulation's and the whole run's time (s). They
#: change from run to run; nothing else does for the same seed and preset on the same machine.
#: ``machine`` (CPU, cores, versions) is not timing: it is kept, and it differs between machines.
TIMING_FIELDS = frozenset(
    {"fit_s", "step_us_p50", "step_us_p99", "series_per_s", "call_us", "compute_ms", "simulation_s", "wall_s"}
)


def without_timing(doc: Mapping[str, Any]) -> dict[str, Any]:
    """A ``results.json`` document without its timing fields, for comparing two runs.

    Parameters
    ----------
    doc : mapping
        A ``results.json`` document (``json.load`` of the file, or ``Results.to_dict()``).

    Returns
    -------
    dict
        A new document: every key of ``TIMING_FIELDS`` removed at every depth (in objects nested
        in objects and lists), everything else as it was; ``doc`` is left unchanged.

    Examples
    --------
    >>> without_timing({"rows": [{"model": "IMM", "mse": 1e-4, "fit_s": 0.3}], "wall_s": 12.0})
    {'rows': [{'model': 'IMM', 'mse': 0.0001}]}
    """
    if not isinstance(doc, Mapping):
        raise TypeError(f"without_timing needs a results.json document (a mapping), got {type(doc).__name__}")
    return _drop_timing(doc)


def _drop_timing(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {k: _drop_timing(v) for k, v in obj.items() if k not in TIMING_FIELDS}
    if isinstance(obj, (list, tuple)):
        return [_drop_timing(v) for v in obj]
    return copy.deepcopy(obj)  # a leaf: a JSON value, or an array of Results.to_dict()


class _Progress:
    """One line per stage on stderr, only on a terminal and when not quiet."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.t0 = time.perf_counter()

    def __call__(self, msg: str) -> None:
        if self.enabled:
            print(f"[{time.perf_counter() - self.t0:6.1f} s] {msg}", file=sys.stderr, flush=True)


def _task_sessions(dataset: Dataset) -> list[Session]:
    """Sessions with a reference ψ somewhere (mapping sessions have none)."""
    return [s for s in dataset.sessions if s.meta.get("kind", "task") != "mapping" and np.isfinite(s.psi).any()]


def _selected(specs: list[ModelSpec], names: Sequence[str]) -> list[ModelSpec]:
    if not names:
        return specs
    known = {s.name for s in specs} | {s.key for s in specs}
    bad = [n for n in names if n not in known]
    if bad:
        raise ValueError(f"--models: unknown {', '.join(bad)}; valid: {', '.join(sorted({s.name for s in specs}))}")
    return [s for s in specs if s.name in names or s.key in names]


def _params(predictor: Any) -> int:
    n = getattr(predictor, "n_params", None)
    if callable(n):
        n = n()
    if n is not None:
        return int(n)
    return 0


def _delays(config: RunConfig, test: Sequence[Session]) -> tuple[list[float], str]:
    if config.delay_ms:
        return list(config.delay_ms), "--delay-ms"
    rec = sorted({float(s.meta["delay_ms"]) for s in test if isinstance(s.meta.get("delay_ms"), (int, float))})
    if rec:
        return rec, "recorded in the test sessions"
    return [76.25, 100.0], "the paper's range (no delay recorded in the data)"


def run_benchmark(
    dataset: Dataset,
    config: RunConfig | None = None,
    *,
    test_dataset: Dataset | None = None,
    progress: bool | Callable[[str], None] = False,
    extra_specs: Sequence[ModelSpec] = (),
    checkpoints: str | Path | None = None,
    resume: bool = False,
) -> Results:
    """Fit, score and time every model of the run on ``dataset``.

    Parameters
    ----------
    dataset : Dataset
        Sessions to split into train / validation / test (or train / validation only when
        ``test_dataset`` is given).
    config : RunConfig
    test_dataset : Dataset, optional
        Every session of it is test data; nothing of it is used for fitting.
    progress : bool or callable
        ``True`` prints stage lines to stderr; a callable receives them.
    extra_specs : sequence of ModelSpec
        Models of your own, run and scored like the built-in ones.
    checkpoints : path-like, optional
        A folder for the state of every network training (``models.resume``), saved after each
        epoch, one subfolder per fit.
    resume : bool
        Continue from the states in ``checkpoints``: finished trainings are not run again, an
        interrupted one goes on from its last epoch; the results are those of an uninterrupted
        run (but for timing).

    Returns
    -------
    Results

    Raises
    ------
    RunInterrupted
        On Ctrl-C (a ``KeyboardInterrupt``), saying what was not finished.
    """
    ckdir = Path(checkpoints) if checkpoints is not None else None
    if resume and ckdir is None:
        raise ValueError("resume needs a checkpoints folder")
    where = {"stage": "preparing the run", "done": 0, "total": 0}
    try:
        return _run(dataset, config, test_dataset, progress, extra_specs, ckdir, resume, where)
    except KeyboardInterrupt as exc:
        from models.resume import TrainingInterrupted

        training = str(exc) if isinstance(exc, TrainingInterrupted) else None
        raise RunInterrupted(where["stage"], where["done"], where["total"], training, ckdir) from None


def _stage(ckdir: Path | None, name: str, resume: bool) -> contextlib.AbstractContextManager[Any]:
    """Checkpointing of the trainings in one stage of the run (nothing without a folder)."""
    if ckdir is None:
        return contextlib.nullcontext()
    from models.resume import checkpointing

    return checkpointing(ckdir / re.sub(r"[^A-Za-z0-9_.=-]+", "_", name), resume=resume)


def _run(
    dataset: Dataset,
    config: RunConfig | None,
    test_dataset: Dataset | None,
    progress: bool | Callable[[str], None],
    extra_specs: Sequence[ModelSpec],
    ckdir: Path | None,
    resume: bool,
    where: dict[str, Any],
) -> Results:
    config = config or RunConfig()
    log = progress if callable(progress) else _Progress(bool(progress))
    t_start = time.perf_counter()
    fps = dataset.fps
    context: dict[str, Any] = {
        "preset": config.preset,
        "seed": config.seed,
        "device": config.device,
        "fps": fps,
        "fitted": {},
        "kin_factory": _kin_factory(config),
    }
    specs, missing = default_specs(context)
    specs = _selected(specs + list(extra_specs), config.models)
    skipped = [{"model": k, "stream": "-", "reason": v} for k, v in missing.items()]

    task = _task_sessions(dataset)
    if not task:
        raise ValueError(f"dataset {dataset.name!r} has no session with a finite reference psi")
    test_task = _task_sessions(test_dataset) if test_dataset is not None else None
    if test_dataset is not None and not test_task:
        raise ValueError(f"--test dataset {test_dataset.name!r} has no session with a finite psi")
    delays, delay_source = _delays(config, test_task if test_task is not None else task)
    delay_m = sorted({max(1, math.ceil(d / 1000.0 * fps - 1e-9)) for d in delays})
    lookaheads = tuple(sorted(set(config.lookaheads) | set(delay_m)))
    learned_m = (
        set(config.learned_lookaheads)
        if config.learned_lookaheads is not None
        else set(lookaheads)
        if config.preset == "paper"
        else {1, *delay_m}
    )
    W = max([config.window] + [s.window for s in specs])
    split = _make_split(task, test_task, config, W, max(lookaheads))
    log(f"split ({split.mode.value}): {split.summary()} frames; gap {split.gap}; W = {W}; lookaheads {lookaheads}")

    where["stage"] = "building the observation streams (fitting the kinaesthetic regressor)"
    with _stage(ckdir, "streams", resume):
        streams = build_streams(split, kin_factory=context.get("kin_factory"), log=log)
    for k, why in streams.skipped.items():
        skipped.append({"model": "(stream)", "stream": k, "reason": why})
    avail = set(streams.streams)
    runnable = []
    for spec in specs:
        lacking = [c for c in spec.inputs if c not in avail]
        if lacking:
            skipped.append(
                {"model": spec.name, "stream": spec.stream, "reason": f"stream {', '.join(lacking)} unavailable"}
            )
        else:
            runnable.append(spec)
    if not runnable:
        raise ValueError("no model can run on this dataset: " + "; ".join(s["reason"] for s in skipped))
    used = sorted({c for s in runnable for c in s.inputs}, key=("vis", "kin", "fk").index)

    # the one common sample set per test session and lookahead
    masks = {m: [scored_mask(s.psi, s.select(*used).z, W, m) for s in streams.test] for m in lookaheads}
    psi_range = _train_range(streams)

    rows: list[dict[str, Any]] = []
    statistics: dict[str, Any] = {}
    errors_at: dict[int, dict[str, NDArray[np.float64]]] = {}
    traces: dict[str, Any] = {}
    ensembles: dict[str, dict[str, Any]] = {}  # m -> ensemble key -> its fitted weights
    plan = [(m, spec) for m in lookaheads for spec in runnable if spec.family is not Family.LEARNED or m in learned_m]
    total = len(plan)
    where["total"] = total
    fitted_once: dict[str, tuple[Any, float]] = {}  # key -> (predictor fitted at the first m, its fit time)
    k = 0
    for m in lookaheads:
        errs: dict[str, NDArray[np.float64]] = {}
        per_obj_err: dict[str, dict[str, NDArray[np.float64]]] = {}
        info: dict[str, dict[str, Any]] = {}
        for spec in runnable:
            if spec.family is Family.LEARNED and m not in learned_m:
                continue
            where.update(stage=f"fitting {spec.key} at m={m}", done=k)
            k += 1
            doing = f"{spec.key} (fitted once)" if spec.key in fitted_once else f"fitting {spec.key}"
            log(f"[{k}/{total}] m={m}: {doing}")
            train = [s.select(*spec.inputs) for s in streams.train]
            val = [s.select(*spec.inputs) for s in streams.val]
            t0 = time.perf_counter()
            try:
                if spec.key in fitted_once:  # the same parameters at every m: a copy, not a refit
                    first, fit_s = fitted_once[spec.key]
                    pred = copy.deepcopy(first)
                    pred.lookahead = m
                else:
                    pred = spec.build(m, context)
                    with _stage(ckdir, f"{spec.key}-m{m}", resume):
                        pred.fit(train, val)
            except ValueError as exc:
                from models.resume import ResumeError

                if isinstance(exc, ResumeError):  # the user's --resume cannot go on: stop
                    raise
                skipped.append({"model": spec.name, "stream": spec.stream, "reason": f"fit failed at m={m}: {exc}"})
                continue
            except Exception as exc:  # a model that cannot be fitted is reported, not fatal
                skipped.append({"model": spec.name, "stream": spec.stream, "reason": f"fit failed at m={m}: {exc}"})
                continue
            if spec.key not in fitted_once:
                fit_s = time.perf_counter() - t0
                if spec.fit_once:
                    fitted_once[spec.key] = (pred, fit_s)
            context["fitted"][(spec.key, m)] = pred
            if getattr(pred, "coef_", None) is not None and callable(getattr(pred, "weights", None)):
                # a stacking ensemble: the weights it fitted, for the report to show
                ensembles.setdefault(str(m), {})[spec.key] = {"weights": pred.weights(), "n_fit": int(pred.n_fit_)}
            e_all, var_all, by_obj = [], [], {}
            ok = True
            for s, mask in zip(streams.test, masks[m]):
                series = s.select(*spec.inputs)
                yhat = pred.predict_series(series)
                target = aligned_targets(s.psi, m)
                e = (yhat - target)[mask]
                if not np.all(np.isfinite(e)):
                    skipped.append(
                        {
                            "model": spec.name,
                            "stream": spec.stream,
                            "reason": f"non-finite predictions on {int(np.sum(~np.isfinite(e)))}"
                            f" scored samples at m={m}",
                        }
                    )
                    ok = False
                    break
                e_all.append(e)
                by_obj.setdefault(s.object, []).append(e)
                if getattr(pred, "gives_variance", False):
                    var_all.append(_variance_series(pred, series)[mask])
                if s is streams.test[0]:
                    traces.setdefault(str(m), {"session": s.name, "t": s.t, "psi": s.psi, "models": {}})
                    traces[str(m)]["models"][spec.key] = yhat
                    if hasattr(pred, "mode_probabilities_series"):
                        traces[str(m)].setdefault("modes", {})[spec.key] = pred.mode_probabilities_series(series)
            if not ok:  # skipped: no trace of it either (the first session's was kept above)
                for part in ("models", "modes"):
                    traces.get(str(m), {}).get(part, {}).pop(spec.key, None)
                continue
            e_cat = np.concatenate(e_all)
            errs[spec.key] = e_cat
            per_obj_err[spec.key] = {o: np.concatenate(v) for o, v in by_obj.items()}
            timing = time_predictor(pred, streams.test[0].select(*spec.inputs), max_steps=config.timing_steps)
            cov = math.nan
            if var_all:
                v = np.concatenate(var_all)
                cov = metrics.coverage(np.zeros_like(e_cat), e_cat, v)
            info[spec.key] = {"spec": spec, "fit_s": fit_s, "timing": timing, "params": _params(pred), "coverage": cov}
        errors_at[m] = errs
        rows += _rows_for(m, errs, per_obj_err, info, psi_range, config)
        statistics[str(m)] = _statistics(m, errs, info, config)

    where.update(stage="comparing the glove-to-Allegro mappings", done=k)
    with _stage(ckdir, "mapping", resume):
        mapping = _mapping_section(dataset, config, log)
    sections = {
        "pca": _glove_pca(dataset),
        "mapping": mapping,
        "learned_lookaheads": sorted(learned_m & set(lookaheads)),
        "ensembles": ensembles or None,
    }
    results = Results(
        config=asdict(config) | {"lookaheads_run": list(lookaheads)},
        dataset={
            "name": dataset.name,
            "fps": fps,
            "sessions": len(dataset),
            "task_sessions": len(task),
            "objects": sorted({s.object for s in task}),
            "split": split.mode.value,
            "gap": split.gap,
            "frames": split.summary(),
            "test_dataset": None if test_dataset is None else test_dataset.name,
            "psi_train_range": psi_range,
        },
        window=W,
        machine=machine_info(),
        rows=rows,
        skipped=skipped,
        statistics=statistics,
        delay=_delay_table(delays, delay_source, fps, rows),
        streams={
            "available": list(streams.streams),
            "used": used,
            "skipped": streams.skipped,
            "fit_s": streams.fit_s,
            "accuracy": _stream_accuracy(streams),
        },
        traces=traces,
        sections={k: v for k, v in sections.items() if v is not None},
    )
    results.wall_s = time.perf_counter() - t_start
    return results


def _make_split(task: list[Session], test_task: list[Session] | None, config: RunConfig, W: int, m_max: int) -> Split:
    if test_task is None:
        try:
            return split_sessions(task, config.split, window=W, lookahead=m_max, seed=config.seed)
        except ValueError as exc:
            if config.split != "time" or len(task) < 3:
                raise
            # sessions too short to cut in time: whole sessions per part instead (stated)
            warnings.warn(f"{exc}; splitting by whole sessions instead", RuntimeWarning, stacklevel=3)
            return split_sessions(task, "session", window=W, lookahead=m_max, seed=config.seed)
    # train/val from the first dataset (chronological 0.9 / 0.1 with the gap), test = all of the second
    train, val = train_val_split(task, window=W, lookahead=m_max)
    return Split(train, val, tuple(test_task), SplitMode.TIME, W + m_max)


def _train_range(streams: StreamSet) -> float:
    psi = np.concatenate([s.psi for s in streams.train])
    span = float(np.nanmax(psi) - np.nanmin(psi))
    return span if span > 0 else 1.0


def _variance_series(pred: Any, series: Series) -> NDArray[np.float64]:
    """The forecast variance after each step (the step loop; only filters give one)."""
    pred.reset()
    z = series.z if series.n_streams > 1 else series.z[:, 0]
    out = np.empty(len(series))
    for n in range(len(series)):
        pred.step(z[n])
        v = pred.forecast_variance
        out[n] = v() if callable(v) else v
    pred.reset()
    return out


def _rows_for(m, errs, per_obj_err, info, psi_range, config) -> list[dict[str, Any]]:
    rows = []
    for key, e in errs.items():
        spec: ModelSpec = info[key]["spec"]
        base_stream = spec.inputs[0]
        base_key = f"Persistence/{base_stream}"
        groups = {"all": e, **{o: v for o, v in sorted(per_obj_err[key].items())}}
        for obj, eo in groups.items():
            z = np.zeros_like(eo)
            mse_v = metrics.mse(z, eo)
            mae_v = metrics.mae(z, eo)
            base = errs.get(base_key)
            if base is not None:
                b = base if obj == "all" else per_obj_err[base_key][obj]
                sk = metrics.skill(mse_v, metrics.mse(np.zeros_like(b), b))
            else:
                sk = math.nan
            lo, hi = metrics.mse_interval(z, eo, reps=config.bootstrap_reps, seed=config.seed)
            t = info[key]["timing"]
            rows.append(
                {
                    "model": spec.name,
                    "stream": spec.stream,
                    "family": spec.family.value,
                    "object": obj,
                    "lookahead": m,
                    "mse": mse_v,
                    "mae": mae_v,
                    "mse_norm": metrics.normalised(mse_v, psi_range, 2),
                    "mae_norm": metrics.normalised(mae_v, psi_range, 1),
                    "rmse_deg": math.degrees(math.sqrt(mse_v)),
                    "n": int(eo.size),
                    "skill": sk,
                    "mse_lo": lo,
                    "mse_hi": hi,
                    "coverage95": info[key]["coverage"] if obj == "all" else math.nan,
                    "fit_s": info[key]["fit_s"],
                    "step_us_p50": t.step_us_p50,
                    "step_us_p99": t.step_us_p99,
                    "series_per_s": t.series_per_s,
                    "params": info[key]["params"],
                }
            )
    return rows


def _statistics(m: int, errs: dict[str, NDArray], info: dict, config: RunConfig) -> dict[str, Any]:
    if not errs:
        return {}
    keys = list(errs)
    L = np.stack([errs[k] ** 2 for k in keys], axis=1)  # (n, k) squared errors, same samples
    out: dict[str, Any] = {"n": int(L.shape[0])}
    mcs = metrics.model_confidence_set(L, keys, size=config.mcs_size, reps=config.bootstrap_reps, seed=config.seed)
    out["mcs"] = {
        "included": list(mcs.included),
        "excluded": list(mcs.excluded),
        "pvalues": mcs.pvalues,
        "size": mcs.size,
    }
    mse_of = {k: float(np.mean(errs[k] ** 2)) for k in keys}
    out["best"] = min(mse_of, key=mse_of.get)
    fam = {k: info[k]["spec"].family for k in keys}
    best_l = min((k for k in keys if fam[k] is Family.LEARNED), key=mse_of.get, default=None)
    best_c = min((k for k in keys if fam[k] is Family.CLASSICAL), key=mse_of.get, default=None)
    out["best_learned"], out["best_classical"] = best_l, best_c
    if best_l and best_c:
        dm = metrics.diebold_mariano(errs[best_l], errs[best_c], horizon=m)
        out["dm"] = {"first": best_l, "second": best_c, **asdict(dm)}
    return out


def _delay_table(delays: list[float], source: str, fps: float, rows: list[dict]) -> dict[str, Any]:
    """One entry per lookahead m = ceil(D · fps) that the delays D need, with every model's
    error there (best first) and the compute its step adds."""
    by_m: dict[int, list[float]] = {}
    for d in delays:
        by_m.setdefault(max(1, math.ceil(d / 1000.0 * fps - 1e-9)), []).append(d)
    entries = []
    for m, ds in sorted(by_m.items()):
        at = sorted((r for r in rows if r["lookahead"] == m and r["object"] == "all"), key=lambda r: r["mse"])
        entries.append(
            {
                "delays_ms": sorted(ds),
                "delay_ms_min": min(ds),
                "delay_ms_max": max(ds),
                "lookahead": m,
                "models": [
                    {
                        "model": r["model"],
                        "stream": r["stream"],
                        "mse": r["mse"],
                        "rmse_deg": r["rmse_deg"],
                        "step_us_p50": r["step_us_p50"],
                        "compute_ms": r["step_us_p50"] / 1000.0,
                    }
                    for r in at
                ],
            }
        )
    return {"source": source, "fps": fps, "entries": entries}


def _stream_accuracy(streams: StreamSet) -> dict[str, Any]:
    """RMSE (deg) of each observation stream against ψ on the test part (same frame)."""
    out = {}
    for k in streams.streams:
        e = np.concatenate([s.column(k) - s.psi for s in streams.test])
        e = e[np.isfinite(e)]
        z = np.concatenate([s.column(k) for s in streams.test])
        out[k] = {
            "rmse_deg": float(math.degrees(math.sqrt(np.mean(e**2)))) if e.size else math.nan,
            "missing_fraction": float(np.mean(~np.isfinite(z))),
        }
    return out


def _kin_factory(config: RunConfig) -> Callable[[], Any] | None:
    """Makes the paper's kinaesthetic regressor with the preset's schedule (None without torch)."""
    try:
        from models import KinRegressor, Preset, preset_config
    except ImportError:  # pragma: no cover - the models are part of the project
        return None

    class _Kin:
        def __init__(self) -> None:
            cfg = preset_config(Preset(config.preset), "kin", seed=config.seed, progress=False, device=config.device)
            self.model = KinRegressor(train_config=cfg)

        def fit(self, q, psi, q_val=None, psi_val=None):
            self.model.fit(q, psi, None if q_val is None else (q_val, psi_val))
            return self

        def predict(self, q):
            return self.model.predict(q)

    return _Kin


def _glove_pca(dataset: Dataset) -> dict[str, Any] | None:
    """Explained variance of the glove readings over every session that has them."""
    g = [s.q_dhg for s in dataset.sessions if s.q_dhg is not None]
    if not g:
        return None
    frac = metrics.explained_variance(np.concatenate(g))
    cum = np.cumsum(frac)
    return {
        "explained": frac.tolist(),
        "knee": metrics.knee(frac),
        "cumulative_at_6": float(cum[min(5, cum.size - 1)]),
        "frames": int(sum(len(x) for x in g)),
    }


def _mapping_section(dataset: Dataset, config: RunConfig, log: Callable[[str], None]) -> dict[str, Any] | None:
    """MappingNet, ridge and the fingertip retargeter on the same held-out glove/Allegro pairs."""
    pairs = [
        s for s in dataset.sessions if s.meta.get("kind") == "mapping" and s.q_dhg is not None and s.q_arh is not None
    ]
    if not pairs:
        pairs = [s for s in _task_sessions(dataset) if s.q_dhg is not None and s.q_arh is not None]
    if not pairs:
        return None
    try:
        from models import compare_mappings
    except ImportError:  # pragma: no cover
        return None
    log(f"glove -> Allegro mapping: MappingNet, ridge, retargeter on {len(pairs)} sessions")
    split = split_sessions(pairs, "time", window=1, lookahead=0, seed=config.seed)
    scores = compare_mappings(list(split.train), list(split.test), list(split.val), preset=config.preset)
    return {
        "sessions": [s.name for s in pairs],
        "rmse": {sc.name: sc.rmse for sc in scores},
        "per_joint_rmse": {sc.name: [float(v) for v in sc.rmse_joint] for sc in scores},
        "call_us": {sc.name: sc.us_per_frame for sc in scores},
        "fit_s": {sc.name: sc.fit_s for sc in scores},
        "n": {sc.name: sc.n for sc in scores},
    }
