"""The benchmark runner: every model on the same data, scored the same way, timed the same way.

``run_benchmark(dataset, config)`` splits the dataset (``evaluation.splits``), builds the ψ
observation streams (``evaluation.streams``), fits every model of the run on the training part
(tuning on validation), predicts the test part, scores all models on the one common sample set
of the scoring rule (``evaluation.scoring``), adds the statistics (``evaluation.metrics``), the
delay analysis and the timing (``evaluation.timing``), and returns a ``Results`` object from
which the report is rendered (``evaluation.report``). Nothing here renders; nothing in the
report computes.

Beside the ψ models it compares the glove → Allegro mappings (``models.compare_mappings``) on
the mapping sessions (``meta["kind"] == "mapping"``, or no finite ψ anywhere) and takes the PCA
of the glove readings, for a glove of any width G. A dataset of mapping sessions alone gives
those two sections alone.
"""

from __future__ import annotations

import contextlib
import copy
import math
import re
import sys
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from estimators.interface import Series
from evaluation import metrics
from evaluation.dataset import Dataset, Session
from evaluation.presets import PRESET_NAMES
from evaluation.registry import Family, ModelSpec, default_specs
from evaluation.scoring import aligned_targets, scored_mask
from evaluation.splits import Split, SplitMode, rolling_origin_splits, split_sessions, train_val_split
from evaluation.streams import STREAM_SOURCES, StreamSet, build_streams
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
#: The furthest horizon (frames) a multi-horizon encoder of a delay-trace run is trained to: the
#: p99 delay's m, at most this (a spike beyond it is clamped, and counted).
MAX_MULTI_HORIZON = 60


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
        ``time`` (chronological 0.8/0.1/0.1 inside each session, the paper's), ``session``
        (whole sessions per part), ``cv`` (rolling origin: ``folds`` folds, every model refitted
        per fold, the folds' test predictions pooled) or ``auto`` (the default): ``time`` where
        its test part holds at least ``AUTO_MIN_SCORED`` scorable samples at the largest m,
        ``cv`` otherwise — the report says which and why.
    folds : int
        K, the folds of ``cv`` (each session cut in time into K + 1 blocks).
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
    fit_objective : str
        What the filters choose their parameters by (``estimators.FitObjective``):
        ``likelihood`` (default), the one-step innovations' likelihood, fitted once for every m;
        or ``forecast``, the m-step forecast error on the validation and training series,
        refitted at each lookahead m (the likelihood stage is reused). The report says which
        each filter used (``filter_fits``).
    rtt_trace : str, optional
        A measured RTT trace (``evaluation.delay.read_rtt_trace``: a CSV of times and RTTs, a
        bare RTT sample, ``ping`` output). Every test frame then meets its own delay and every
        model is also scored at it (``evaluation.delay_eval``, the ``delay_trace`` section);
        without ``delay_ms`` the fixed-lookahead delay analysis is at the trace's p50 and p95.
    rtt_time_column, rtt_column : str, optional
        The trace's time and RTT columns (default: found by name).
    rtt_model : str, optional
        A delay model instead of a trace (``RTTModel.from_string``, e.g.
        ``lognormal:shift=40,median=80,sigma=0.3,p_spike=0.02,spike_median=400,burst=0.7``).
    rtt_share : float
        The part of the RTT the prediction must cover, in (0, 1]: 1 (the default) is the whole
        round trip, as the fixed-delay analysis counts it (m = ⌈RTT · fps⌉); 0.5 one way.
    rtt_align : str
        ``cycle`` (default: the trace laid over each test session from a seeded random offset,
        repeated as needed) or ``wallclock`` (by absolute time; trace and sessions need it).
    error_threshold_deg : float
        The error (degrees) whose share of frames exceeding it the ``delay_trace`` section
        reports per model and delay bin. Default 5.
    """

    preset: str = "standard"
    lookaheads: tuple[int, ...] = (1, 2, 3, 5, 10)
    models: tuple[str, ...] = ()
    seed: int = 0
    split: str = "auto"
    folds: int = 5
    window: int = 20
    bootstrap_reps: int = 500
    mcs_size: float = 0.05
    delay_ms: tuple[float, ...] = ()
    timing_steps: int = 2000
    device: str = "cpu"
    learned_lookaheads: tuple[int, ...] | None = None
    fit_objective: str = "likelihood"
    rtt_trace: str | None = None
    rtt_time_column: str | None = None
    rtt_column: str | None = None
    rtt_model: str | None = None
    rtt_share: float = 1.0
    rtt_align: str = "cycle"
    error_threshold_deg: float = 5.0

    def __post_init__(self) -> None:
        if self.preset not in PRESET_NAMES:
            raise ValueError(f"preset {self.preset!r} is not one of {', '.join(PRESET_NAMES)}")
        la = tuple(int(m) for m in self.lookaheads)
        if not la or any(m < 1 for m in la):
            raise ValueError(f"lookaheads must be integers >= 1, got {self.lookaheads}")
        object.__setattr__(self, "lookaheads", tuple(sorted(set(la))))
        if self.split != "auto":
            SplitMode(self.split)
        if int(self.folds) != self.folds or self.folds < 2:
            raise ValueError(f"folds must be an integer >= 2, got {self.folds!r}")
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
        if self.fit_objective not in ("likelihood", "forecast"):
            raise ValueError(f"fit_objective must be 'likelihood' or 'forecast', got {self.fit_objective!r}")
        object.__setattr__(self, "models", tuple(self.models))
        if self.learned_lookaheads is not None:
            object.__setattr__(self, "learned_lookaheads", tuple(sorted({int(m) for m in self.learned_lookaheads})))
        object.__setattr__(self, "delay_ms", tuple(float(d) for d in self.delay_ms))
        if self.rtt_trace is not None and self.rtt_model is not None:
            raise ValueError("give an RTT trace (rtt_trace) or an RTT model (rtt_model), not both")
        if self.rtt_trace is not None:
            object.__setattr__(self, "rtt_trace", str(self.rtt_trace))
        elif self.rtt_time_column is not None or self.rtt_column is not None:
            raise ValueError("rtt_time_column / rtt_column name the columns of an rtt_trace; none is given")
        if self.rtt_model is not None:
            from evaluation.delay import RTTModel

            RTTModel.from_string(self.rtt_model)  # a bad one is said here, before anything runs
        share = self.rtt_share
        if isinstance(share, bool) or not isinstance(share, (int, float)) or not 0 < share <= 1:
            raise ValueError(f"rtt_share must be a number in (0, 1], got {share!r}")
        object.__setattr__(self, "rtt_share", float(share))
        if self.rtt_align not in ("cycle", "wallclock"):
            raise ValueError(f"rtt_align must be 'cycle' or 'wallclock', got {self.rtt_align!r}")
        thr = self.error_threshold_deg
        if isinstance(thr, bool) or not isinstance(thr, (int, float)) or not (0 < thr < 180):
            raise ValueError(f"error_threshold_deg must be a number of degrees in (0, 180), got {thr!r}")
        object.__setattr__(self, "error_threshold_deg", float(thr))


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
    #: The fitted predictors of the last fold, by (``Model/stream``, m): what ``--export``
    #: writes. Not part of ``results.json``.
    fitted: dict[tuple[str, int], Any] = field(default_factory=dict, repr=False)

    @property
    def warnings(self) -> list[dict[str, str]]:
        """The run's warnings (``evaluation.diagnostics``): where a number means little."""
        return list(self.sections.get("warnings", []))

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


#: Fields of a row, in CSV column order (docs/architecture.md, "Results format").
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
        in objects and lists), and the ``executor`` section (where the fits ran, how long the
        fitting took, which tasks were restarted); everything else as it was; ``doc`` is left
        unchanged. Two runs of the same seed and preset give the same document on any executor.

    Examples
    --------
    >>> without_timing({"rows": [{"model": "IMM", "mse": 1e-4, "fit_s": 0.3}], "wall_s": 12.0})
    {'rows': [{'model': 'IMM', 'mse': 0.0001}]}
    """
    if not isinstance(doc, Mapping):
        raise TypeError(f"without_timing needs a results.json document (a mapping), got {type(doc).__name__}")
    return _drop_timing({k: v for k, v in doc.items() if k != "executor"})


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


def _is_mapping(s: Session) -> bool:
    """A mapping session: declared one (``meta["kind"] == "mapping"``), or one without any finite
    reference ψ (e.g. static calibration pairs of glove and robot poses)."""
    return s.meta.get("kind", "task") == "mapping" or not np.isfinite(s.psi).any()


def _task_sessions(dataset: Dataset) -> list[Session]:
    """Sessions with a reference ψ somewhere (mapping sessions have none)."""
    return [s for s in dataset.sessions if not _is_mapping(s)]


def _mapping_sessions(dataset: Dataset) -> list[Session]:
    """The glove/Allegro pairs of the mapping comparison: the mapping sessions that have both
    arrays, or, where there are none, the task sessions that have both."""
    both = [s for s in dataset.sessions if s.q_dhg is not None and s.q_arh is not None]
    return [s for s in both if _is_mapping(s)] or [s for s in both if not _is_mapping(s)]


def _selected(specs: list[ModelSpec], names: Sequence[str]) -> list[ModelSpec]:
    if not names:
        return [s for s in specs if s.default]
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


@contextlib.contextmanager
def _quiet_bounds() -> Iterator[None]:
    """A filter's ``FitWarning`` is not printed: ``filter_fits`` records what it says (a bound
    hit: ``at_bound``, and the report warns ``fit_at_bound``; no data for the forecast objective:
    ``forecast_data`` ``"none"``)."""
    from estimators import FitWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FitWarning)
        yield


def _runs_at(spec: ModelSpec, m: int, learned_m: set[int]) -> bool:
    """Whether the run fits and scores ``spec`` at lookahead m: a network trained per m only at
    the learned lookaheads; a filter, and a network trained once for every m, at all of them."""
    return spec.family is not Family.LEARNED or spec.fit_once or m in learned_m


def _fits_per_lookahead(pred: Any) -> bool:
    """Whether ``pred``'s parameters depend on its lookahead (a filter fitted by forecast error)."""
    cfg = getattr(pred, "config", None)
    return getattr(getattr(cfg, "fit_objective", None), "value", None) == "forecast"


def _fit_summary(info: dict[str, Any]) -> dict[str, Any]:
    """The part of a filter's ``fit_info`` that the results keep: objective, data, bounds."""
    keep = (
        "objective", "forecast_data", "forecast_accepted", "forecast_mse", "forecast_mse_likelihood", "at_bound",
        "self_referenced",
    )  # fmt: skip
    return {k: info[k] for k in keep if k in info}


def _delays(config: RunConfig, test: Sequence[Session], src: Any = None) -> tuple[list[float], str]:
    if config.delay_ms:
        return list(config.delay_ms), "--delay-ms"
    if src is not None:  # a trace or a model: its p50 and p95 (of the share of the RTT covered)
        q = src.quantiles_ms()
        what = "RTT trace" if src.kind == "trace" else "RTT model"
        share = "" if src.share == 1.0 else f", x {src.share:g} of the round trip"
        return sorted({q["p50"], q["p95"]}), f"the {what}'s p50 and p95{share}"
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
    executor: Any = None,
    delay_source: Any = None,
    _gate: contextlib.AbstractContextManager[Any] | None = None,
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
    executor : SerialExecutor or DaskExecutor, optional
        Where the fits run (``evaluation.executor``); default: this process, one after the other.
        The results are the same on any executor (``without_timing``, and but for the
        ``executor`` section that describes it); the latency of every model is measured here,
        in this process, after the fits have returned. The caller owns (and closes) it.
    delay_source : DelaySource, optional
        The per-frame delays (``evaluation.delay_eval``), already loaded; default: read from
        ``config.rtt_trace`` / ``config.rtt_model`` (none: no ``delay_trace`` section).

    Returns
    -------
    Results
        On a dataset without ψ sessions (only mapping sessions: glove/robot pairs, e.g. static
        calibration poses, ``meta["kind"] == "mapping"`` or no finite ψ) the glove PCA and the
        mapping comparison alone: no rows, no statistics, ``dataset["mapping_only"]`` True.

    Raises
    ------
    RunInterrupted
        On Ctrl-C (a ``KeyboardInterrupt``), saying what was not finished.
    ValueError
        Without ψ sessions and without mapping sessions either (or with a ``test_dataset``), or
        if the sessions' gloves differ in width or channel names.
    """
    ckdir = Path(checkpoints) if checkpoints is not None else None
    if resume and ckdir is None:
        raise ValueError("resume needs a checkpoints folder")
    where = {"stage": "preparing the run", "done": 0, "total": 0}
    try:
        return _run(
            dataset, config, test_dataset, progress, extra_specs, ckdir, resume, where, executor, _gate, delay_source
        )
    except KeyboardInterrupt as exc:
        from models.resume import TrainingInterrupted

        training = str(exc) if isinstance(exc, TrainingInterrupted) else None
        raise RunInterrupted(where["stage"], where["done"], where["total"], training, ckdir) from None


def _task_store(checkpoints: tuple[Path | None, bool], name: str) -> Any:
    """The ``TrainingStore`` of one task's trainings (None without a checkpoints folder): the
    same folder ``_stage`` gives the stage of that name."""
    ckdir, resume = checkpoints
    if ckdir is None:
        return None
    from models.resume import TrainingStore

    return TrainingStore(ckdir / _stage_folder(name), resume)


def _stage_folder(name: str) -> str:
    """A stage's folder name under the checkpoints folder."""
    return re.sub(r"[^A-Za-z0-9_.=-]+", "_", name)


def _stage(ckdir: Path | None, name: str, resume: bool) -> contextlib.AbstractContextManager[Any]:
    """Checkpointing of the trainings in one stage of the run (nothing without a folder)."""
    if ckdir is None:
        return contextlib.nullcontext()
    from models.resume import checkpointing

    return checkpointing(ckdir / _stage_folder(name), resume=resume)


def _no_log(_msg: str) -> None:
    """The progress of a task on a worker: not shown (the runner says when it finishes)."""


def _executor_words(ex: Any) -> str:
    d = ex.describe()
    return f"{d['workers']} Dask worker(s)" + (f" at {d['scheduler']}" if d.get("scheduler") else "")


def _streams_task(
    split: Split, kin_factory: Any, checkpoints: tuple[Path | None, bool], name: str, log: Callable[[str], None]
) -> StreamSet:
    """A fold's observation streams (fitting the kinaesthetic regressor), as a task: its
    training's state goes to the stage ``name`` of the checkpoints folder."""
    ckdir, resume = checkpoints
    with _stage(ckdir, name, resume):
        return build_streams(split, kin_factory=kin_factory, log=log)


def _mapping_task(
    dataset: Dataset, config: RunConfig, checkpoints: tuple[Path | None, bool], log: Callable[[str], None]
) -> dict[str, Any] | None:
    """The glove-to-Allegro mapping comparison, as a task (independent of every fit)."""
    ckdir, resume = checkpoints
    with _stage(ckdir, "mapping", resume):
        return _mapping_section(dataset, config, log, mapping_only=False)


def _run_task(
    task: FitTask,
    streams: StreamSet,
    masks: list,
    context: Mapping[str, Any],
    first: FitResult | None,
    bases: Mapping[str, FitResult],
    checkpoints: tuple[Path | None, bool],
) -> FitResult:
    """``fit_task`` with its dependencies given as the ``FitResult`` of the tasks they are: the
    fit at the first m (of a fit-once filter) and the ensemble's bases."""
    return fit_task(
        task,
        streams,
        masks,
        context,
        first=(first.pred, first.fit_s) if first is not None and first.pred is not None else None,
        bases={b: r.pred for b, r in bases.items() if r.pred is not None},
        checkpoints=checkpoints,
    )


def _run(
    dataset: Dataset,
    config: RunConfig | None,
    test_dataset: Dataset | None,
    progress: bool | Callable[[str], None],
    extra_specs: Sequence[ModelSpec],
    ckdir: Path | None,
    resume: bool,
    where: dict[str, Any],
    executor: Any = None,
    gate: contextlib.AbstractContextManager[Any] | None = None,
    delay_source: Any = None,
) -> Results:
    from evaluation.executor import SerialExecutor

    ex = executor if executor is not None else SerialExecutor()
    config = config or RunConfig()
    log = progress if callable(progress) else _Progress(bool(progress))
    t_start = time.perf_counter()
    task = _task_sessions(dataset)
    _check_glove(dataset)
    if not task:
        if test_dataset is not None or not _mapping_sessions(dataset):
            raise ValueError(
                f"dataset {dataset.name!r} has no session with a finite reference psi"
                + ("" if _mapping_sessions(dataset) else " and no mapping session (q_dhg and q_arh) either")
                + (": a --test dataset needs psi sessions to train on" if test_dataset is not None else "")
            )
        return _mapping_only(dataset, config, log, ckdir, resume, where, t_start)
    test_task = _task_sessions(test_dataset) if test_dataset is not None else None
    if test_dataset is not None and not test_task:
        raise ValueError(f"--test dataset {test_dataset.name!r} has no session with a finite psi")
    fps = _frame_rate(dataset, test_dataset)
    context: dict[str, Any] = {
        "preset": config.preset,
        "seed": config.seed,
        "device": config.device,
        "fps": fps,
        "kin_factory": _kin_factory(config),
        "fit_objective": config.fit_objective,
    }
    from evaluation.delay_eval import load_delay_source, lookahead_of

    src = delay_source if delay_source is not None else load_delay_source(config)
    delays, delay_source_words = _delays(config, test_task if test_task is not None else task, src)
    delay_m = sorted({lookahead_of(d, fps) for d in delays})
    if src is not None:  # the verdict at the delay distribution's p50 and p95 needs their m
        dq = src.quantiles_ms()
        delay_m = sorted(set(delay_m) | {lookahead_of(dq["p50"], fps), lookahead_of(dq["p95"], fps)})
    lookaheads = tuple(sorted(set(config.lookaheads) | set(delay_m)))
    # the multi-horizon encoders: trained once, to the largest m, and at each frame's delay to the
    # p99 delay's m (at most MAX_MULTI_HORIZON); part of a default run only at each frame's delay
    context["max_lookahead"] = max(lookaheads)
    context["per_frame_delay"] = src is not None
    if src is not None:
        context["max_lookahead"] = max(max(lookaheads), min(MAX_MULTI_HORIZON, lookahead_of(dq["p99"], fps)))
    specs, missing = default_specs(context)
    specs = _selected(specs + list(extra_specs), config.models)
    skipped = [{"model": k, "stream": "-", "reason": v} for k, v in missing.items()]

    learned_m = (
        set(config.learned_lookaheads)
        if config.learned_lookaheads is not None
        else set(lookaheads)
        if config.preset == "paper"
        else {1, *delay_m}
    )
    W = max([config.window] + [s.window for s in specs])
    splits, split_reason = _make_splits(task, test_task, config, W, max(lookaheads))
    cv = splits[0].mode is SplitMode.CV
    log(f"split: {split_reason}")
    log(
        f"split ({splits[0].mode.value}): {_frames(splits, W)} frames; gap {splits[0].gap}; W = {W};"
        f" lookaheads {lookaheads}"
    )

    # the observation streams of every fold (the stream models are refitted per fold): tasks
    # the fits depend on; gathered here too, for the sample masks and the streams' summary
    checkpoints = (ckdir, resume)
    t_fits = time.perf_counter()
    if ex.parallel:
        log(f"fitting on {_executor_words(ex)}: the observation streams of {len(splits)} fold(s) first")
    stream_h = []
    for split in splits:
        where["stage"] = "building the observation streams (fitting the kinaesthetic regressor)"
        name = f"fold{split.fold}-streams" if cv else "streams"
        kin, say = context.get("kin_factory"), _no_log if ex.parallel else log
        stream_h.append(ex.submit(_streams_task, split, kin, checkpoints, name, say, key=name))
    mapping_h = None
    if ex.parallel:  # independent of everything else: it runs while the fits do
        mapping_h = ex.submit(_mapping_task, dataset, config, checkpoints, _no_log, key="mapping")
    try:
        fold_streams: list[StreamSet] = [ex.result(h) for h in stream_h]
    except BaseException:
        ex.cancel(stream_h + ([mapping_h] if mapping_h is not None else []))
        raise
    stream_skipped: dict[str, str] = {}
    for f, st in enumerate(fold_streams):
        for k, why in st.skipped.items():
            stream_skipped.setdefault(k, why if not cv else f"{why} (fold {splits[f].fold})")
    for k, why in stream_skipped.items():
        skipped.append({"model": "(stream)", "stream": k, "reason": why})
    avail = set.intersection(*(set(st.streams) for st in fold_streams))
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
    used = sorted({c for s in runnable for c in s.inputs}, key=list(STREAM_SOURCES).index)

    # the one common sample set per fold, test session and lookahead
    masks = [
        {m: [scored_mask(s.psi, s.select(*used).z, W, m) for s in st.test] for m in lookaheads} for st in fold_streams
    ]
    final = fold_streams[-1]  # the last fold: the most training data, the models that are exported
    psi_range = _train_range(final)

    plan = [spec for spec in runnable]
    per_fold_fits = sum(1 for m in lookaheads for spec in plan if _runs_at(spec, m, learned_m))
    total = per_fold_fits * len(splits)
    where["total"] = total
    outs: dict[tuple[int, str], list[_FoldOut]] = {}  # (m, key) -> one entry per fold
    failed: dict[tuple[int, str], str] = {}
    last_pred: dict[tuple[int, str], Any] = {}
    fit_times: dict[tuple[int, str], list[float]] = {}
    training: dict[str, dict[str, Any]] = {}
    ensembles: dict[str, dict[str, Any]] = {}  # m -> ensemble key -> its fitted weights (last fold)
    filter_fits: dict[str, dict[str, Any]] = {}  # key -> m -> how the filter was fitted (last fold)

    # the task graph: every (fold, m, model), with its edges to the fold's streams, to the
    # filter's fit at the first m (fit-once filters) and to the ensemble's bases at this m
    handles: dict[tuple[int, int, str], Any] = {}
    order: list[tuple[int, int, ModelSpec]] = []
    labels: dict[str, str] = {}
    first_m = lookaheads[0]
    k = 0
    try:
        for f, split in enumerate(splits):
            fold_tag = f"fold {split.fold}/{len(splits)} " if cv else ""
            for m in lookaheads:
                for spec in runnable:
                    if not _runs_at(spec, m, learned_m):
                        continue
                    k += 1
                    first = handles.get((f, first_m, spec.key)) if spec.fit_once and m != first_m else None
                    bases = {b: handles[(f, m, b)] for b in spec.bases if (f, m, b) in handles}
                    ftask = FitTask(spec, m, f, split.fold, cv)
                    if not ex.parallel:  # the task runs as it is submitted: say so first
                        at = f" (fold {split.fold})" if cv else ""
                        where.update(stage=f"fitting {spec.key} at m={m}{at}", done=k - 1)
                        once = first is not None and ex.result(first).pred is not None
                        doing = f"{spec.key} (fitted once)" if once else f"fitting {spec.key}"
                        log(f"[{k}/{total}] {fold_tag}m={m}: {doing}")
                    args = (ftask, stream_h[f], masks[f][m], context, first, bases, checkpoints)
                    h = ex.submit(_run_task, *args, key=ftask.stage)
                    handles[(f, m, spec.key)] = h
                    labels[str(getattr(h, "key", ""))] = f"{fold_tag}m={m}: {spec.key}"
                    order.append((f, m, spec))
        if ex.parallel:
            where["stage"] = f"fitting {total} tasks on {_executor_words(ex)}"
            for done, h in enumerate(ex.as_completed(list(handles.values())), 1):
                where["done"] = done
                log(f"[{done}/{total}] {labels.get(str(h.key), h.key)} finished")
        results_of = {key: ex.result(h) for key, h in handles.items()}
    except BaseException:
        ex.cancel(list(handles.values()) + ([mapping_h] if mapping_h is not None else []))
        raise
    fitting_s = time.perf_counter() - t_fits
    retried = ex.retried(list(handles.values()) + stream_h) if ex.parallel else {}
    for name, n in retried.items():
        log(f"task {name} was restarted {n} time(s): its worker died")

    fitted_final: dict[tuple[str, int], Any] = {}  # (key, m) -> fitted predictor of the last fold
    fold_preds: dict[str, list[dict[int, Any]]] = {}  # key -> per fold, m -> fitted predictor
    for f, m, spec in order:  # pooled in the serial order, whatever order they finished in
        res = results_of[(f, m, spec.key)]
        if (m, spec.key) in failed:  # failed in an earlier fold: no row, whatever this fold gave
            continue
        if res.pred is not None:
            if f == len(splits) - 1:
                fitted_final[(spec.key, m)] = res.pred
            info_fit = getattr(res.pred, "fit_info", None)
            if isinstance(info_fit, dict) and f == len(splits) - 1:
                filter_fits.setdefault(spec.key, {})[str(m)] = _fit_summary(info_fit)
        if res.failure is not None:
            failed[(m, spec.key)] = res.failure
            continue
        outs.setdefault((m, spec.key), []).append(res.out)
        if src is not None:  # the delay-trace scoring forecasts with every fold's fits
            fold_preds.setdefault(spec.key, [{} for _ in splits])[f][m] = res.pred
        fit_times.setdefault((m, spec.key), []).append(res.fit_s)
        last_pred[(m, spec.key)] = res.pred
        if res.training is not None:
            entry = training.setdefault(spec.key, {}).setdefault(str(m), {})
            entry.update(res.training)
            if cv:
                entry.setdefault("per_fold", []).append({"fold": splits[f].fold, **_fold_summary(res.training)})
        if f == len(splits) - 1 and res.weights is not None:  # a stacking ensemble's fitted weights
            ensembles.setdefault(str(m), {})[spec.key] = res.weights
    del results_of

    rows: list[dict[str, Any]] = []
    statistics: dict[str, Any] = {}
    traces: dict[str, Any] = {}
    fold_table: list[dict[str, Any]] = [
        {"fold": sp.fold, "sessions": len(sp.test), "test_frames": _frames([sp], W)["test"], "n": {}, "mse": {}}
        for sp in splits
    ]
    where.update(stage="scoring and timing", done=k)
    mapping = ex.result(mapping_h) if mapping_h is not None else None  # no worker busy while timing
    with gate if gate is not None else contextlib.nullcontext():  # (a sweep: once every member's fits are done)
        for m in lookaheads:
            errs: dict[str, NDArray[np.float64]] = {}
            segs: dict[str, NDArray[np.int64]] = {}
            per_obj: dict[str, dict[str, tuple[NDArray[np.float64], NDArray[np.int64]]]] = {}
            info: dict[str, dict[str, Any]] = {}
            for spec in runnable:
                key = (m, spec.key)
                if not _runs_at(spec, m, learned_m):
                    continue
                if key in failed or len(outs.get(key, [])) != len(splits):
                    reason = failed.get(key, f"not fitted in every fold at m={m}")
                    skipped.append({"model": spec.name, "stream": spec.stream, "reason": reason})
                    continue
                fo = outs[key]
                errs[spec.key] = np.concatenate([o.errors for o in fo])
                segs[spec.key] = np.concatenate([o.segments for o in fo])
                by_obj: dict[str, list[tuple[NDArray, NDArray]]] = {}
                for o in fo:
                    for obj, e, sg in o.by_object:
                        by_obj.setdefault(obj, []).append((e, sg))
                per_obj[spec.key] = {
                    obj: (np.concatenate([e for e, _ in v]), np.concatenate([sg for _, sg in v]))
                    for obj, v in by_obj.items()
                }
                for sp_i, o in enumerate(fo):
                    fold_table[sp_i]["n"][str(m)] = int(o.errors.size)
                    fold_table[sp_i]["mse"].setdefault(str(m), {})[spec.key] = float(np.mean(o.errors**2))
                trace = _trace(fo)
                if trace is not None:
                    tr = traces.setdefault(
                        str(m), {"session": trace["session"], "t": trace["t"], "psi": trace["psi"], "models": {}}
                    )
                    tr["models"][spec.key] = trace["yhat"]
                    if trace.get("modes") is not None:
                        tr.setdefault("modes", {})[spec.key] = trace["modes"]
                        tr.setdefault("mode_names", {})[spec.key] = trace.get("mode_names")
                pred = last_pred[key]
                test_series = [s.select(*spec.inputs) for s in final.test]
                timing = time_predictor(pred, test_series, max_steps=config.timing_steps)
                cov = math.nan
                if all(o.variance is not None for o in fo):
                    v = np.concatenate([o.variance for o in fo])
                    cov = metrics.coverage(np.zeros_like(errs[spec.key]), errs[spec.key], v)
                info[spec.key] = {
                    "spec": spec,
                    "fit_s": float(np.mean(fit_times[key])),
                    "timing": timing,
                    "params": _params(pred),
                    "coverage": cov,
                }
            rows += _rows_for(m, errs, segs, per_obj, info, psi_range, config)
            statistics[str(m)] = _statistics(m, errs, segs, info, config)

    delay_trace = None
    if src is not None:
        where.update(stage="scoring every model at each frame's delay", done=k)
        log(f"scoring at each frame's delay ({src.kind} {src.file or src.source.describe()})")
        delay_trace = _delay_trace(src, fold_streams, used, W, runnable, fold_preds, failed, statistics, rows,
                                   fps, learned_m & set(lookaheads), config)  # fmt: skip
    where.update(stage="comparing the glove-to-Allegro mappings", done=k)
    if mapping_h is None:  # serially: after the scoring, as it always ran
        mapping = ex.result(ex.submit(_mapping_task, dataset, config, checkpoints, log, key="mapping"))
    sections = {
        "pca": _glove_pca(dataset),
        "mapping": mapping,
        "learned_lookaheads": sorted(learned_m & set(lookaheads)),
        "ensembles": ensembles or None,
        "training": training or None,
        "filter_fits": filter_fits or None,
        "folds": {"k": len(splits), "requested": config.folds, "per_fold": fold_table} if cv else None,
        "delay_trace": delay_trace,
    }
    test_parts = [s for st in fold_streams for s in st.test]
    m_top = max(lookaheads)
    results = Results(
        config=asdict(config) | {"lookaheads_run": list(lookaheads)},
        dataset={
            "name": dataset.name,
            "fps": fps,
            "sessions": len(dataset),
            "task_sessions": len(task),
            "objects": sorted({s.object for s in task}),
            "split": splits[0].mode.value,
            "split_reason": split_reason,
            "folds": len(splits) if cv else None,
            "gap": splits[0].gap,
            "frames": _frames(splits, W),
            "test_dataset": None if test_dataset is None else test_dataset.name,
            "psi_train_range": psi_range,
            "final_test": [_final_test(s, W) for s in final.test],
            "test_psi": _test_psi(
                test_parts,
                [mk for fm in masks for mk in fm[m_top]],
                [_psi_bounds(st) for st in fold_streams for _ in st.test],
                m_top,
            ),
        },
        window=W,
        machine=machine_info(),
        rows=rows,
        skipped=skipped,
        statistics=statistics,
        delay=_delay_table(delays, delay_source_words, fps, rows),
        streams={
            "available": [k for k in final.streams if k in avail],
            "used": used,
            "skipped": stream_skipped,
            "fit_s": final.fit_s,
            "accuracy": _stream_accuracy(fold_streams),
        },
        traces=traces,
        sections={k: v for k, v in sections.items() if v is not None},
    )
    scored = {(f"{r['model']}/{r['stream']}", r["lookahead"]) for r in rows}
    results.fitted = {key: pred for key, pred in fitted_final.items() if key in scored}
    results.sections["executor"] = ex.describe() | {"fitting_wall_s": fitting_s} | (
        {"retried": retried} if retried else {}
    )
    results.wall_s = time.perf_counter() - t_start
    results.sections["warnings"] = _warnings(results)
    return results


@dataclass(frozen=True)
class FitTask:
    """The runner's unit of work: fit one model (``spec``) on one fold's training part at one
    lookahead m, then score its predictions on that fold's test part.

    A task depends on two kinds of earlier tasks, by explicit edges: a filter fitted once
    (``ModelSpec.fit_once``) starts at every later m from a copy of its fit at the first m
    (``first``), and an ensemble stacks the fitted predictors of ``spec.bases`` at the same fold
    and m (``bases``). Everything else it reads is the fold's streams and sample masks.
    """

    spec: ModelSpec
    m: int
    fold: int  # index of the fold among the run's splits
    fold_label: int  # its number in the report (split.fold)
    cv: bool  # the run is rolling origin (the stage names and messages say which fold)

    @property
    def stage(self) -> str:
        """The checkpoint stage's name (unique in the run)."""
        return f"fold{self.fold_label}-{self.spec.key}-m{self.m}" if self.cv else f"{self.spec.key}-m{self.m}"


@dataclass
class FitResult:
    """What one ``FitTask`` produced: plain values for the runner to pool.

    ``pred`` is the fitted predictor (None if the fit failed); ``out`` its test errors (None on
    failure); ``failure`` the reason a row is missing (a failed fit, or non-finite predictions);
    ``training`` a network's training summary; ``weights`` a stacking ensemble's fitted weights.
    """

    pred: Any | None
    out: _FoldOut | None
    fit_s: float
    failure: str | None = None
    training: dict[str, Any] | None = None
    weights: dict[str, Any] | None = None


def fit_task(
    task: FitTask,
    streams: StreamSet,
    masks: list,
    context: Mapping[str, Any],
    *,
    first: tuple[Any, float] | None = None,
    bases: Mapping[str, Any] | None = None,
    checkpoints: tuple[Path | None, bool] = (None, False),
) -> FitResult:
    """Run one task (``FitTask``): fit, predict the fold's test sessions, summarise.

    ``context`` holds the run's settings a builder reads (``evaluation.registry``); ``first``
    is (the predictor fitted at the first m, its fit time) of a ``fit_once`` spec, ``bases`` the
    fitted predictors of ``task.spec.bases`` at this fold and m, and ``checkpoints`` (folder,
    resume) where trainings save their state (the stage is entered here, in whatever process
    runs the task). A model that cannot be fitted is a ``failure``, not an exception, except a
    ``ResumeError`` (the user's ``--resume`` cannot go on), which is raised.
    """
    spec, m = task.spec, task.m
    train = [s.select(*spec.inputs) for s in streams.train]
    val = [s.select(*spec.inputs) for s in streams.val]
    where_fold = f" (fold {task.fold_label})" if task.cv else ""
    t0 = time.perf_counter()
    try:
        if first is not None:  # the same parameters at every m: a copy, not a refit
            pred, fit_s = copy.deepcopy(first[0]), first[1]
            pred.lookahead = m
            if _fits_per_lookahead(pred):  # the forecast objective: refit at this m
                with _quiet_bounds():  # (the likelihood stage is reused from the copy)
                    pred.fit(train, val)
                fit_s = time.perf_counter() - t0
        else:
            pred = spec.build(m, {**context, "bases": dict(bases or {})})
            store = _task_store(checkpoints, task.stage)
            if store is not None and hasattr(pred, "training_store"):  # a network: told where, explicitly
                pred.training_store = store
            from models.resume import active

            with active(store), _quiet_bounds():  # (and any training nested inside the fit)
                pred.fit(train, val)
            if store is not None and hasattr(pred, "training_store"):
                pred.training_store = None
            fit_s = time.perf_counter() - t0
    except Exception as exc:  # a model that cannot be fitted is reported, not fatal
        from models.resume import ResumeError

        if isinstance(exc, ResumeError):
            raise
        return FitResult(None, None, time.perf_counter() - t0, f"fit failed at m={m}{where_fold}: {exc}")
    out = _predict_fold(pred, spec, streams, masks, m, task.fold)
    if isinstance(out, str):
        return FitResult(pred, None, fit_s, out + where_fold)
    training = None
    summary = getattr(pred, "training_summary", None)
    if callable(summary) and spec.family is Family.LEARNED:
        try:
            training = summary()
        except Exception:  # a model without a training record has no summary
            training = None
    weights = None
    if getattr(pred, "coef_", None) is not None and callable(getattr(pred, "weights", None)):
        weights = {"weights": pred.weights(), "n_fit": int(pred.n_fit_)}
    return FitResult(pred, out, fit_s, training=training, weights=weights)


@dataclass
class _FoldOut:
    """One model's test predictions in one fold: errors on the scored samples, pooled later."""

    errors: NDArray[np.float64]  # (n,) over the fold's test sessions, in order
    segments: NDArray[np.int64]  # (n,) a label per (fold, test session): no bootstrap block spans two
    by_object: list[tuple[str, NDArray[np.float64], NDArray[np.int64]]]
    variance: NDArray[np.float64] | None
    trace: dict[str, Any]  # the first test session's full prediction, for the figures


def _predict_fold(pred: Any, spec: ModelSpec, streams: StreamSet, masks: list, m: int, fold: int) -> _FoldOut | str:
    """Predict every test session of a fold; the errors on the scored samples (or why not)."""
    e_all, s_all, v_all, by_obj = [], [], [], []
    trace: dict[str, Any] = {}
    for i, (s, mask) in enumerate(zip(streams.test, masks)):
        series = s.select(*spec.inputs)
        yhat = pred.predict_series(series)
        e = (yhat - aligned_targets(s.psi, m))[mask]
        if not np.all(np.isfinite(e)):
            return f"non-finite predictions on {int(np.sum(~np.isfinite(e)))} scored samples at m={m}"
        label = np.full(e.size, fold * 100_000 + i, dtype=np.int64)
        e_all.append(e)
        s_all.append(label)
        by_obj.append((s.object, e, label))
        if getattr(pred, "gives_variance", False):
            v_all.append(_variance_series(pred, series)[mask])
        if i == 0:
            trace = {"session": s.name, "t": s.t, "psi": s.psi, "yhat": yhat}
            if hasattr(pred, "mode_probabilities_series"):
                trace["modes"] = pred.mode_probabilities_series(series)
                modes = getattr(getattr(pred, "config", None), "modes", None)  # the modes, in order
                trace["mode_names"] = [getattr(md, "value", str(md)) for md in modes] if modes else None
    return _FoldOut(
        errors=np.concatenate(e_all),
        segments=np.concatenate(s_all),
        by_object=by_obj,
        variance=np.concatenate(v_all) if v_all else None,
        trace=trace,
    )


def _base_name(name: str) -> str:
    return name.split("[", 1)[0]


def _trace(folds: list[_FoldOut]) -> dict[str, Any] | None:
    """The first test session's predictions; under rolling origin, the test blocks of that
    session in every fold, one after another (a NaN frame between blocks breaks the lines)."""
    parts = [o.trace for o in folds if o.trace]
    if not parts:
        return None
    base = _base_name(parts[0]["session"])
    parts = [p for p in parts if _base_name(p["session"]) == base]
    if len(parts) == 1:
        return parts[0]
    out: dict[str, list[Any]] = {"t": [], "psi": [], "yhat": [], "modes": []}
    for i, p in enumerate(parts):
        if i:  # one NaN frame half-way between two blocks
            out["t"].append(np.array([(out["t"][-1][-1] + p["t"][0]) / 2]))
            out["psi"].append(np.array([np.nan]))
            out["yhat"].append(np.array([np.nan]))
            if p.get("modes") is not None:
                out["modes"].append(np.full((1, p["modes"].shape[1]), np.nan))
        out["t"].append(p["t"])
        out["psi"].append(p["psi"])
        out["yhat"].append(p["yhat"])
        if p.get("modes") is not None:
            out["modes"].append(p["modes"])
    return {
        "session": base,
        "t": np.concatenate(out["t"]),
        "psi": np.concatenate(out["psi"]),
        "yhat": np.concatenate(out["yhat"]),
        "modes": np.concatenate(out["modes"]) if out["modes"] else None,
        "mode_names": parts[0].get("mode_names"),
    }


def _final_test(s: Series, W: int) -> dict[str, Any]:
    """Where the last fold's test part of one session lies (s): what ``predict --start/--stop``
    needs to reproduce the exported models' scores on it."""
    return {
        "session": _base_name(s.name),
        "t_start": float(s.t[0]),
        "t_stop": float(s.t[-1]),
        "scored_from": float(s.t[min(W - 1, len(s) - 1)]),
    }


def _fold_summary(doc: Mapping[str, Any]) -> dict[str, Any]:
    keep = ("steps", "stop_reason", "converged", "val_mse", "val_mse_persistence")
    return {k: doc.get(k) for k in keep}


def _frames(splits: Sequence[Split], W: int) -> dict[str, int]:
    """Frames per part: train and validation of the last fold, the test frames of every fold
    (under rolling origin without the W − 1 frames of input context each test part starts with)."""
    last = splits[-1].summary()
    context = sum(W - 1 for sp in splits for _ in sp.test) if splits[0].mode is SplitMode.CV else 0
    return {"train": last["train"], "val": last["val"], "test": sum(sp.summary()["test"] for sp in splits) - context}


def _test_psi(
    parts: Sequence[Series], masks: Sequence[NDArray[np.bool_]], bounds: Sequence[tuple[float, float]], m: int
) -> dict[str, Any]:
    """How much ψ moves in the test part: over the scored targets at the largest m, the largest
    range inside one test session (or block), the spread about each one's own mean, and the
    share of targets outside the ψ range of the training part they were predicted from (min-max
    scaled networks extrapolate there)."""
    ranges, dev, frames, outside = [], [], 0, 0
    for s, mask, (lo, hi) in zip(parts, masks, bounds):
        target = aligned_targets(s.psi, m)[mask]
        if target.size == 0:
            continue
        frames += int(target.size)
        outside += int(np.sum((target < lo) | (target > hi)))
        ranges.append(float(np.ptp(target)))
        dev.append(target - target.mean())
    if not frames:
        return {"range_rad": math.nan, "std_rad": math.nan, "frames": 0, "outside_train_fraction": math.nan}
    return {
        "range_rad": max(ranges),
        "std_rad": float(np.sqrt(np.mean(np.concatenate(dev) ** 2))),
        "frames": frames,
        "outside_train_fraction": outside / frames,
    }


def _psi_bounds(streams: StreamSet) -> tuple[float, float]:
    """(min, max) of the reference ψ over a fold's training part."""
    psi = np.concatenate([s.psi for s in streams.train])
    return float(np.nanmin(psi)), float(np.nanmax(psi))


def _frame_rate(dataset: Dataset, test_dataset: Dataset | None) -> float:
    """The one frame rate of the run's ψ sessions (train and test alike); refused if they differ.

    Mapping sessions are left out: they are pairs of glove and robot poses, not time series on
    the run's frame clock (static calibration pairs may carry any increasing ``t``).
    """
    from evaluation.resample import check_frame_rates

    groups = {dataset.name: _task_sessions(dataset)}
    declared = {dataset.name: dataset.fps}
    if test_dataset is not None:
        name = f"--test {test_dataset.name}" if test_dataset.name != dataset.name else "--test"
        groups[name] = _task_sessions(test_dataset)
        declared[name] = test_dataset.fps
    return float(check_frame_rates(groups, declared))


#: ``split = "auto"`` keeps the time split where its test part holds at least this many scored
#: samples at the largest lookahead; below it, rolling origin scores more of the recording.
AUTO_MIN_SCORED = 1000


def _scorable(sessions: Sequence[Session], W: int, m: int) -> int:
    """Samples the scoring rule can score in these sessions at lookahead m (by ψ alone)."""
    return int(sum(np.sum(np.isfinite(s.psi[W - 1 + m :])) for s in sessions))


def _make_splits(
    task: list[Session], test_task: list[Session] | None, config: RunConfig, W: int, m_max: int
) -> tuple[list[Split], str]:
    """The run's folds (one for ``time`` and ``session``) and a sentence saying why."""
    mode = config.split
    if test_task is not None:
        if mode in ("cv", "session"):
            raise ValueError(f"split {mode!r} cannot be used with a --test dataset (all of it is the test part)")
        # train/val from the first dataset (chronological 0.9 / 0.1 with the gap), test = all of the second
        train, val = train_val_split(task, window=W, lookahead=m_max)
        split = Split(train, val, tuple(test_task), SplitMode.TIME, W + m_max)
        return [split], "time: the test part is the --test dataset"
    if mode == "cv":
        folds = rolling_origin_splits(task, config.folds, window=W, lookahead=m_max)
        return folds, f"cv: rolling origin, {len(folds)} of {config.folds} folds fit (--split cv)"
    if mode == "session":
        split = split_sessions(task, "session", window=W, lookahead=m_max, seed=config.seed)
        return [split], "session (--split session)"
    try:
        split = split_sessions(task, "time", window=W, lookahead=m_max, seed=config.seed)
        time_error = None
    except ValueError as exc:
        split, time_error = None, exc
    if mode == "time":
        if split is not None:
            return [split], "time (--split time)"
        if len(task) < 3:
            raise time_error  # type: ignore[misc]
        # sessions too short to cut in time: whole sessions per part instead (stated)
        warnings.warn(f"{time_error}; splitting by whole sessions instead", RuntimeWarning, stacklevel=4)
        return [split_sessions(task, "session", window=W, lookahead=m_max, seed=config.seed)], (
            f"session: {time_error}"
        )
    # auto
    if split is not None:
        n = _scorable(split.test, W, m_max)
        if n >= AUTO_MIN_SCORED:
            return [split], (
                f"time (auto): its test part holds {n} scorable samples at m = {m_max} (>= {AUTO_MIN_SCORED})"
            )
        why = f"the time split's test part would hold only {n} scorable samples at m = {m_max} (< {AUTO_MIN_SCORED})"
    else:
        why = f"the time split does not fit ({time_error})"
    try:
        folds = rolling_origin_splits(task, config.folds, window=W, lookahead=m_max)
    except ValueError as exc:
        if len(task) < 3:
            raise ValueError(f"{why}, and {exc}") from None
        return [split_sessions(task, "session", window=W, lookahead=m_max, seed=config.seed)], (
            f"session (auto): {why}, and {exc}"
        )
    n_cv = sum(_scorable(sp.test, W, m_max) for sp in folds)
    return folds, (
        f"cv (auto): rolling origin over {len(folds)} of {config.folds} folds, {n_cv} scorable test samples"
        f" at m = {m_max}, because {why}"
    )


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


def _rows_for(m, errs, segs, per_obj, info, psi_range, config) -> list[dict[str, Any]]:
    """One row per model and object (and ``all``); ``segs[key]`` labels each error's fold and
    session, ``per_obj[key][obj]`` = (errors, labels) of one object."""
    rows = []
    for key, e in errs.items():
        spec: ModelSpec = info[key]["spec"]
        base_stream = spec.inputs[0]
        base_key = f"Persistence/{base_stream}"
        groups = {"all": (e, segs[key]), **dict(sorted(per_obj[key].items()))}
        for obj, (eo, seg) in groups.items():
            z = np.zeros_like(eo)
            mse_v = metrics.mse(z, eo)
            mae_v = metrics.mae(z, eo)
            base = errs.get(base_key)
            if base is not None:
                b = base if obj == "all" else per_obj[base_key][obj][0]
                sk = metrics.skill(mse_v, metrics.mse(np.zeros_like(b), b))
            else:
                sk = math.nan
            lo, hi = metrics.mse_interval(z, eo, reps=config.bootstrap_reps, seed=config.seed, segments=seg)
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


def _statistics(
    m: int, errs: dict[str, NDArray], segs: dict[str, NDArray], info: dict, config: RunConfig
) -> dict[str, Any]:
    if not errs:
        return {}
    keys = list(errs)
    L = np.stack([errs[k] ** 2 for k in keys], axis=1)  # (n, k) squared errors, same samples
    seg = segs[keys[0]]  # the same samples, so the same labels, for every model
    out: dict[str, Any] = {"n": int(L.shape[0]), "segments": int(np.unique(seg).size)}
    mcs = metrics.model_confidence_set(
        L, keys, size=config.mcs_size, reps=config.bootstrap_reps, seed=config.seed, segments=seg
    )
    out["blocks"], out["block_length"] = mcs.blocks, mcs.block_length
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
        dm = metrics.diebold_mariano(errs[best_l], errs[best_c], horizon=m, segments=seg)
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


def _delay_trace(
    src: Any,
    fold_streams: Sequence[StreamSet],
    used: Sequence[str],
    W: int,
    runnable: Sequence[ModelSpec],
    fold_preds: Mapping[str, list[dict[int, Any]]],
    failed: Mapping[tuple[int, str], str],
    statistics: Mapping[str, Any],
    rows: Sequence[Mapping[str, Any]],
    fps: float,
    trained: set[int],
    config: RunConfig,
) -> dict[str, Any]:
    """The ``delay_trace`` section (``evaluation.delay_eval``): every model with a row, with its
    fits of every fold at every lookahead it was scored at."""
    from evaluation.delay_eval import score_at_delays

    models = []
    for spec in runnable:
        fits = fold_preds.get(spec.key)
        if not fits:
            continue
        fits = [{m: p for m, p in per.items() if (m, spec.key) not in failed} for per in fits]
        if not all(fits):
            continue
        if spec.fit_once and not any(_fits_per_lookahead(p) for per in fits for p in per.values()):
            fits = [{min(per): per[min(per)]} for per in fits]  # one fit serves every m: forecast once
        models.append((spec, fits))
    fixed_best = {}
    for m_text, st in statistics.items():
        best = st.get("best") if isinstance(st, Mapping) else None
        row = next((r for r in rows if r["lookahead"] == int(m_text) and r["object"] == "all"
                    and f"{r['model']}/{r['stream']}" == best), None)  # fmt: skip
        if row is not None:
            fixed_best[int(m_text)] = (best, row["rmse_deg"])
    return score_at_delays(
        src,
        [st.test for st in fold_streams],
        used,
        W,
        models,
        fps=fps,
        seed=config.seed,
        reps=config.bootstrap_reps,
        mcs_size=config.mcs_size,
        threshold_deg=config.error_threshold_deg,
        trained=sorted(trained),
        fixed_best=fixed_best,
    )


def _stream_accuracy(folds: Sequence[StreamSet]) -> dict[str, Any]:
    """RMSE (deg) of each observation stream against ψ on the test part (same frame), over the
    test blocks of every fold."""
    out = {}
    common = set.intersection(*(set(st.streams) for st in folds))
    for k in [c for c in folds[-1].streams if c in common]:
        test = [s for st in folds for s in st.test]
        e = np.concatenate([s.column(k) - s.psi for s in test])
        e = e[np.isfinite(e)]
        z = np.concatenate([s.column(k) for s in test])
        out[k] = {
            "rmse_deg": float(math.degrees(math.sqrt(np.mean(e**2)))) if e.size else math.nan,
            "missing_fraction": float(np.mean(~np.isfinite(z))),
        }
    return out


def _warnings(results: Results) -> list[dict[str, str]]:
    """The diagnostics of the finished run (``evaluation.diagnostics``), on its document."""
    from evaluation.diagnostics import diagnose

    return diagnose(results.to_dict())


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


def _check_glove(dataset: Dataset) -> None:
    """ValueError before any fitting if the sessions' gloves differ (width G, or channel names
    where sessions give them): the glove PCA and the mapping comparison pool them."""
    gloved = [s for s in dataset.sessions if s.q_dhg is not None]
    if not gloved:
        return
    from models.mapping import glove_layout

    try:
        glove_layout(gloved)
    except ValueError as exc:
        raise ValueError(f"dataset {dataset.name!r}: {exc}") from None


def _glove_pca(dataset: Dataset) -> dict[str, Any] | None:
    """Explained variance of the glove readings over every session that has them (frames where
    the glove was read: a row of NaN, a dropout, is left out), over its G channels."""
    g = [s.q_dhg[~np.isnan(s.q_dhg).any(axis=1)] for s in dataset.sessions if s.q_dhg is not None]
    frames = int(sum(len(x) for x in g))
    if frames < 2:
        return None
    frac = metrics.explained_variance(np.concatenate(g))  # (min(frames, G),)
    cum = np.cumsum(frac)
    return {
        "explained": frac.tolist(),
        "knee": metrics.knee(frac) if frac.size >= 2 else 1,
        "cumulative_at_6": float(cum[min(5, cum.size - 1)]),  # at min(6, components)
        "components": int(frac.size),
        "channels": int(g[0].shape[1]),
        "frames": frames,
    }


def _mapping_split(pairs: list[Session], config: RunConfig, mapping_only: bool) -> tuple[Split, str, str]:
    """The mapping comparison's split, its name and a sentence saying why.

    In a run with ψ sessions the mapping sessions are cut in time (0.8 / 0.1 / 0.1 of each one's
    frames, as ever). A dataset of mapping sessions alone (static calibration pairs, often of
    several people or recordings) is split by whole sessions where it has at least 3, so that
    the test pairs come from recordings no model was fitted on; with fewer, by frames.
    """
    if mapping_only and len(pairs) >= 3:
        split = split_sessions(pairs, "session", window=1, lookahead=0, seed=config.seed)
        why = (
            f"held-out sessions: {len(split.train)} train, {len(split.val)} validation, {len(split.test)} test"
            f" of {len(pairs)} mapping sessions (no pair of a test session was fitted on)"
        )
        return split, "session", why
    split = split_sessions(pairs, "time", window=1, lookahead=0, seed=config.seed)
    why = "frames: each mapping session cut in time, 0.8 / 0.1 / 0.1 of its frames (gap 1)" + (
        f" — {len(pairs)} session(s), fewer than the 3 a split by sessions needs" if mapping_only else ""
    )
    return split, "frames", why


def _mapping_section(
    dataset: Dataset, config: RunConfig, log: Callable[[str], None], *, mapping_only: bool
) -> dict[str, Any] | None:
    """MappingNet, ridge, the fingertip retargeter and the mean-pose baseline on the same held-out
    glove/Allegro pairs, with each one's skill against the baseline (1 − MSE / MSE(MeanPose)).

    Besides the scores, the section records what the diagnostics read: ``baseline`` and
    ``learned`` (the names of the baseline and of the mappings fitted to the glove) and
    ``split_sessions`` (the names of the sessions, or session parts, of each part of the split).
    """
    pairs = _mapping_sessions(dataset)
    if not pairs:
        return None
    try:
        from models import compare_mappings
    except ImportError:  # pragma: no cover
        return None
    log(f"glove -> Allegro mapping: MappingNet, ridge, retargeter, mean pose on {len(pairs)} sessions")
    split, mode, why = _mapping_split(pairs, config, mapping_only)
    scores = compare_mappings(list(split.train), list(split.test), list(split.val), preset=config.preset)
    return {
        "sessions": [s.name for s in pairs],
        "rmse": {sc.name: sc.rmse for sc in scores},
        "skill": dict(scores.skill),
        "baseline": scores.baseline,
        "learned": list(scores.learned),
        "per_joint_rmse": {sc.name: [float(v) for v in sc.rmse_joint] for sc in scores},
        "call_us": {sc.name: sc.us_per_frame for sc in scores},
        "fit_s": {sc.name: sc.fit_s for sc in scores},
        "n": {sc.name: sc.n for sc in scores},
        "channels": scores.channels,
        "glove_joints": list(scores.glove_joints) if scores.glove_joints else None,
        "skipped": scores.skipped,
        "dropped": scores.dropped,
        "split": mode,
        "split_reason": why,
        "split_sessions": {part: [x.name for x in getattr(split, part)] for part in ("train", "val", "test")},
    }


def _mapping_only(
    dataset: Dataset,
    config: RunConfig,
    log: Callable[[str], None],
    ckdir: Path | None,
    resume: bool,
    where: dict[str, Any],
    t_start: float,
) -> Results:
    """The results of a dataset without ψ sessions: the glove PCA and the mapping comparison
    alone (no rows, no statistics, no delay analysis), saying so."""
    fps = dataset.fps  # declared: mapping pairs need no frame clock
    reason = "no session has a finite reference psi: only the glove-to-Allegro mapping was compared"
    log(reason)
    where.update(stage="comparing the glove-to-Allegro mappings")
    with _stage(ckdir, "mapping", resume):
        mapping = _mapping_section(dataset, config, log, mapping_only=True)
    sections = {"pca": _glove_pca(dataset), "mapping": mapping}
    results = Results(
        config=asdict(config) | {"lookaheads_run": list(config.lookaheads)},
        dataset={
            "name": dataset.name,
            "fps": fps,
            "sessions": len(dataset),
            "task_sessions": 0,
            "mapping_sessions": len(_mapping_sessions(dataset)),
            "mapping_only": True,
            "objects": [],
            "split": "none",
            "split_reason": reason,
            "folds": None,
            "gap": 0,
            "frames": {"train": 0, "val": 0, "test": 0},
            "test_dataset": None,
            "psi_train_range": math.nan,
            "final_test": [],
            "test_psi": {"range_rad": math.nan, "std_rad": math.nan, "frames": 0, "outside_train_fraction": math.nan},
        },
        window=config.window,
        machine=machine_info(),
        rows=[],
        skipped=[],
        statistics={},
        delay={"source": "none (no psi sessions)", "fps": fps, "entries": []},
        streams={"available": [], "used": [], "skipped": {}, "fit_s": {}, "accuracy": {}},
        sections={k: v for k, v in sections.items() if v is not None},
    )
    results.wall_s = time.perf_counter() - t_start
    results.sections["warnings"] = _warnings(results)
    return results
