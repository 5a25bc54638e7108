"""Benchmark of the predictors of ψ: per-step latency, series throughput, fit time, and the fast
backend against the filterpy reference (speed ratio and largest difference), in one process.

    python benchmarks/bench_estimators.py            # the full run (about a minute)
    python benchmarks/bench_estimators.py --quick    # a first look (a few seconds)
    python benchmarks/bench_estimators.py --json out.json
    python benchmarks/bench_estimators.py --only Damped     # just the rows whose name has "Damped"
    python benchmarks/bench_estimators.py --coast           # the coasting experiment (no timing)

Per-step latency is what a control loop pays: one stream (two for fusion), batch 1, one
``step(z)`` per frame after ``reset()``, timed call by call with ``time.perf_counter_ns`` on a
move-and-hold session with missing frames; p50 and p99 over the calls. Throughput is
``predict_series`` on one session. The data are synthetic (this script needs nothing else).

To add a model (e.g. a torch encoder), append an ``Entry`` to ``ENTRIES`` (or to the list given
to ``run``) with a factory ``(lookahead) -> predictor``; ``reference`` names the entry whose
outputs and speed it is compared with, if any.

``--coast`` runs the experiment of ``estimators.kalman``'s docstring instead: how far each
filter's forecast travels from the last observation through a dropout of k frames in the middle
of a turn (``coast``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from estimators import (
    Backend,
    IMMConfig,
    IMMFusion,
    IMMPredictor,
    KalmanConfig,
    KalmanFusion,
    KalmanPredictor,
    MotionModel,
    Persistence,
    Series,
)
from estimators.checks import turn_and_hold
from evaluation.timing import machine_info

DT = 1.0 / 30.0  # s, a 30 fps camera


@dataclass(frozen=True)
class Entry:
    """One predictor to time: a display name, a factory of it for lookahead m, and how it is fed.

    ``reference``: the name of the entry whose outputs and per-step time this one is compared
    with (the filterpy backend of the same estimator), or None.
    """

    name: str
    backend: str
    factory: Callable[[int], object]
    n_streams: int = 1
    reference: str | None = None


def _filters() -> list[Entry]:
    out = [Entry("Persistence", "-", lambda m: Persistence(lookahead=m))]
    specs: list[tuple[str, Callable[[int, Backend], object], int]] = [
        ("KalmanCV", lambda m, b: KalmanPredictor(MotionModel.CV, lookahead=m, backend=b), 1),
        ("KalmanCA", lambda m, b: KalmanPredictor(MotionModel.CA, lookahead=m, backend=b), 1),
        ("IMM", lambda m, b: IMMPredictor(lookahead=m, backend=b), 1),
        ("KalmanFusionCV", lambda m, b: KalmanFusion(MotionModel.CV, lookahead=m, backend=b), 2),
        ("IMMFusion", lambda m, b: IMMFusion(lookahead=m, backend=b), 2),
        ("KalmanDamped", lambda m, b: KalmanPredictor(MotionModel.DAMPED, lookahead=m, backend=b), 1),
        ("IMMDamped", lambda m, b: IMMPredictor(lookahead=m, backend=b, config=IMMConfig.damped()), 1),
        ("KalmanFusionDamped", lambda m, b: KalmanFusion(MotionModel.DAMPED, lookahead=m, backend=b), 2),
        ("IMMFusionDamped", lambda m, b: IMMFusion(lookahead=m, backend=b, config=IMMConfig.damped()), 2),
        # the robust (Huber) update, c = 3
        (
            "KalmanDampedRobust",
            lambda m, b: KalmanPredictor(MotionModel.DAMPED, lookahead=m, backend=b, config=KalmanConfig(robust=3.0)),
            1,
        ),
        ("IMMRobust", lambda m, b: IMMPredictor(lookahead=m, backend=b, config=IMMConfig(robust=3.0)), 1),
        (
            "IMMDampedRobust",
            lambda m, b: IMMPredictor(lookahead=m, backend=b, config=IMMConfig.damped(robust=3.0)),
            1,
        ),
        ("IMMFusionRobust", lambda m, b: IMMFusion(lookahead=m, backend=b, config=IMMConfig(robust=3.0)), 2),
    ]
    for name, make, k in specs:
        out.append(Entry(name, "filterpy", lambda m, make=make: make(m, Backend.FILTERPY), k))
        out.append(
            Entry(name, "fast", lambda m, make=make: make(m, Backend.FAST), k, reference=name)
        )
    return out


#: Everything the benchmark times, in table order. Learned models are appended here.
ENTRIES: list[Entry] = _filters()


# -- data -----------------------------------------------------------------------------------------
def move_and_hold(n: int, seed: int, p_missing: float = 0.05) -> Series:
    """A session of holds and minimum-jerk turns seen by two streams (vis σ 0.01, kin σ 0.02)."""
    rng = np.random.default_rng(seed)
    psi = turn_and_hold(rng, n, segment=(30, 70), turn=(0.4, 0.9))
    z = psi[:, None] + rng.normal(0.0, 1.0, (n, 2)) * np.array([0.01, 0.02])
    z[rng.random((n, 2)) < p_missing] = np.nan
    return Series(t=np.arange(n) * DT, z=z, streams=("vis", "kin"), psi=psi, name=f"s{seed}")


def for_streams(s: Series, k: int) -> Series:
    return s.select("vis", "kin") if k == 2 else s.select("vis")


# -- timing ---------------------------------------------------------------------------------------
@dataclass
class Row:
    name: str
    backend: str
    step_us_p50: float
    step_us_p99: float
    series_frames_per_s: float
    fit_s: float
    speedup_p50: float | None = None
    max_abs_diff: float | None = None


def time_steps(
    preds: Sequence[object], z: np.ndarray, warmup: int = 50, block: int = 100
) -> list[np.ndarray]:
    """Per-call latency of each predictor's ``step`` (µs) over the rows of z.

    Each predictor runs the whole series from a reset (after a warm-up), but in alternating
    blocks of ``block`` frames: a filterpy backend and its fast twin see the same load of a shared
    machine, and each block runs with its own code warm in the caches, as in a control loop that
    runs one predictor.
    """
    steps = [p.step for p in preds]  # type: ignore[attr-defined]
    for p, step in zip(preds, steps):
        p.reset()  # type: ignore[attr-defined]
        for v in z[:warmup]:
            step(v)
        p.reset()  # type: ignore[attr-defined]
    clock = time.perf_counter_ns
    out = np.empty((len(preds), len(z)))
    for start in range(0, len(z), block):
        for k, step in enumerate(steps):
            row = out[k]
            for i in range(start, min(start + block, len(z))):
                v = z[i]
                t0 = clock()
                step(v)
                row[i] = clock() - t0
    return list(out / 1e3)


def time_series(pred: object, s: Series, repeats: int) -> float:
    """``predict_series`` throughput in frames per second (best of ``repeats``)."""
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        pred.predict_series(s)  # type: ignore[attr-defined]
        best = min(best, time.perf_counter() - t0)
    return len(s) / best


def outputs(pred: object, s: Series) -> list[np.ndarray]:
    """Every output a filter gives per frame (forecast, variance, mode probabilities)."""
    trace = getattr(pred, "trace", None)
    if trace is None:
        return [pred.predict_series(s)]  # type: ignore[attr-defined]
    tr = trace(s)
    out = [tr.forecast, tr.forecast_variance]
    if tr.mode_probabilities is not None:
        out.append(tr.mode_probabilities)
    return out


def max_difference(a: Sequence[np.ndarray], b: Sequence[np.ndarray]) -> float:
    """max |a − b| over all outputs, relative to 1 + |b| (variances reach 10^2 at a start)."""
    worst = 0.0
    for x, y in zip(a, b):
        d = np.abs(x - y) / (1.0 + np.abs(y))
        worst = max(worst, float(np.nanmax(d)) if np.isfinite(d).any() else 0.0)
    return worst


def machine() -> dict[str, object]:
    """The machine (``evaluation.timing.machine_info``: CPU, cores, Python, numpy, platform)
    with the scipy and filterpy versions, and the load average over the last minute."""
    info = machine_info(("scipy", "filterpy"))
    info["load_average_1min"] = f"{os.getloadavg()[0]:.2f}" if hasattr(os, "getloadavg") else "?"
    return info


def run(
    entries: Sequence[Entry], lookahead: int, n_steps: int, n_train: int, train_frames: int,
    repeats: int,
) -> list[Row]:  # fmt: skip
    """Fit and time every entry; compare each with its reference."""
    train = [move_and_hold(train_frames, seed) for seed in range(n_train)]
    test = move_and_hold(n_steps, 1000)
    fitted: dict[int, object] = {}
    fit_s: dict[int, float] = {}
    for i, e in enumerate(entries):
        pred = e.factory(lookahead)
        t0 = time.perf_counter()
        pred.fit([for_streams(s, e.n_streams) for s in train])  # type: ignore[attr-defined]
        fit_s[i] = time.perf_counter() - t0
        fitted[i] = pred
    index = {e.name: i for i, e in enumerate(entries) if e.reference is None}
    # each entry timed together with the entries that name it as their reference
    groups: dict[int, list[int]] = {}
    for i, e in enumerate(entries):
        j = index.get(e.reference, i) if e.reference is not None else i
        groups.setdefault(j, []).append(i)
    latency: dict[int, np.ndarray] = {}
    for members in groups.values():
        e = entries[members[0]]
        s = for_streams(test, e.n_streams)
        z = s.z if e.n_streams == 2 else s.z[:, 0]
        for i, lat in zip(members, time_steps([fitted[i] for i in members], z)):
            latency[i] = lat
    rows: list[Row] = []
    outs: dict[int, list[np.ndarray]] = {}
    for i, e in enumerate(entries):
        s = for_streams(test, e.n_streams)
        lat = latency[i]
        row = Row(
            e.name, e.backend,
            float(np.percentile(lat, 50)), float(np.percentile(lat, 99)),
            time_series(fitted[i], s, repeats), fit_s[i],
        )  # fmt: skip
        outs[i] = outputs(fitted[i], s)
        j = index.get(e.reference) if e.reference is not None else None
        if j is not None:
            row.speedup_p50 = float(np.percentile(latency[j], 50)) / row.step_us_p50
            row.max_abs_diff = max_difference(outs[i], outs[j])
        rows.append(row)
    return rows


# -- coasting through a dropout ---------------------------------------------------------------------
#: The filters of the coasting experiment: name → factory (lookahead m). All are fitted but
#: those in ``COAST_UNFITTED``, which run on their documented defaults.
COAST_FILTERS: dict[str, Callable[[int], object]] = {
    "KalmanCV": lambda m: KalmanPredictor(MotionModel.CV, lookahead=m),
    "KalmanCA": lambda m: KalmanPredictor(MotionModel.CA, lookahead=m),
    "KalmanDamped": lambda m: KalmanPredictor(MotionModel.DAMPED, lookahead=m),
    "KalmanDamped0": lambda m: KalmanPredictor(MotionModel.DAMPED, lookahead=m),
    "IMM": lambda m: IMMPredictor(lookahead=m),
    "IMMDamped": lambda m: IMMPredictor(lookahead=m, config=IMMConfig.damped()),
}
COAST_UNFITTED = frozenset({"KalmanDamped0"})


def coast(
    gaps: Sequence[int] = (1, 5, 10, 30, 90), lookahead: int = 3, speed: float = 1.0, seeds: int = 20,
    n_train: int = 4, train_frames: int = 1500,
) -> tuple[list[str], dict[str, list[float]], dict[str, float]]:  # fmt: skip
    """How far each filter's forecast travels from the last observation through a dropout.

    Each filter is fitted on ``n_train`` move-and-hold sessions, then sees 30 frames of hold and
    a turn at ``speed`` rad/s (vis noise σ 0.01 rad) for 60 frames, after which the markers are
    lost; the forecast ψ̂[n + m] at the k-th missing frame is compared with the last true ψ
    observed. Mean |ψ̂ − ψ_last| (rad) over ``seeds`` noise draws.

    Returns
    -------
    names : list of str
        The filters, in table order.
    distance : dict
        name → the mean distance (rad) for each k in ``gaps``.
    tau : dict
        name → τ (s) of the filters with a DAMPED model or mode (fitted, or the default); the
        bound of the damped Kalman filter's distance is τ |ψ̇| ≈ τ × ``speed``.
    """
    train = [move_and_hold(train_frames, seed).select("vis") for seed in range(n_train)]
    fitted = {
        name: make(lookahead) if name in COAST_UNFITTED else make(lookahead).fit(train)  # type: ignore[attr-defined]
        for name, make in COAST_FILTERS.items()
    }
    k_max = max(gaps)
    t = np.arange(90 + k_max) * DT
    psi = np.where(t < 30 * DT, 0.0, speed * (t - 30 * DT))  # (N,): hold, then the turn
    last = float(psi[89])
    distance: dict[str, list[float]] = {name: [0.0] * len(gaps) for name in fitted}
    for seed in range(seeds):
        rng = np.random.default_rng(10_000 + seed)
        z = psi + rng.normal(0.0, 0.01, psi.size)
        z[90:] = np.nan  # the dropout
        s = Series(t=t, z=z[:, None], streams=("vis",), psi=psi)
        for name, pred in fitted.items():
            out = pred.predict_series(s)  # type: ignore[attr-defined]
            for i, k in enumerate(gaps):
                distance[name][i] += abs(float(out[89 + k]) - last) / seeds
    taus = {name: float(pred.tau) for name, pred in fitted.items() if getattr(pred, "tau", None)}  # type: ignore[attr-defined]
    return list(fitted), distance, taus


def coast_table(gaps: Sequence[int], names: Sequence[str], distance: dict, taus: dict, speed: float = 1.0) -> str:
    head = f"{'filter':14s} {'tau s':>6s} " + " ".join(f"{f'k={k}':>7s}" for k in gaps) + f" {'tau|v|':>7s}"
    lines = [head, "-" * len(head)]
    for name in names:
        tau = f"{taus[name]:6.2f}" if name in taus else f"{'-':>6s}"
        lim = f"{taus[name] * speed:7.2f}" if name in taus else f"{'-':>7s}"
        lines.append(f"{name:14s} {tau} " + " ".join(f"{d:7.3f}" for d in distance[name]) + f" {lim}")
    return "\n".join(lines)


def table(rows: Sequence[Row], info: dict[str, object], args: argparse.Namespace) -> str:
    head = (
        f"{'estimator':16s} {'backend':9s} {'step p50 µs':>12s} {'step p99 µs':>12s}"
        f" {'series frames/s':>16s} {'fit s':>7s} {'fast/filterpy':>14s} {'max |Δ| rel':>12s}"
    )
    lines = [
        f"machine: {info['cpu']} ({info['cores']} cores, load {info['load_average_1min']});"
        f" Python {info['python']}, numpy {info['numpy']}, scipy {info['scipy']},"
        f" filterpy {info['filterpy']}",
        f"lookahead m = {args.lookahead}; {args.steps} timed steps per estimator; fit on"
        f" {args.train} sessions x {args.train_frames} frames",
        head,
        "-" * len(head),
    ]
    for r in rows:
        speed = f"{r.speedup_p50:13.1f}x" if r.speedup_p50 is not None else f"{'':14s}"
        diff = f"{r.max_abs_diff:12.1e}" if r.max_abs_diff is not None else f"{'':12s}"
        lines.append(
            f"{r.name:16s} {r.backend:9s} {r.step_us_p50:12.1f} {r.step_us_p99:12.1f}"
            f" {r.series_frames_per_s:16,.0f} {r.fit_s:7.2f} {speed} {diff}"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="few steps, small training set")
    parser.add_argument("--lookahead", type=int, default=3, help="m, frames (default 3)")
    parser.add_argument("--steps", type=int, default=None, help="timed steps per estimator")
    parser.add_argument("--json", type=Path, default=None, help="also write the rows here")
    parser.add_argument("--only", default=None, help="only the entries whose name contains this")
    parser.add_argument("--coast", action="store_true", help="the coasting experiment instead of timing")
    parser.add_argument(
        "--with-models", action="store_true",
        help="then the learned models' table (benchmarks/bench_models.py) in the same process",
    )
    args = parser.parse_args(argv)
    if args.coast:
        gaps = (1, 5, 10, 30, 90, 300)
        names, distance, bound = coast(gaps, args.lookahead)
        print(f"forecast distance from the last observed psi (rad) after k missing frames; m = {args.lookahead},")
        print("a turn at 1 rad/s; mean of 20 noise draws; filters fitted on 4 move-and-hold sessions")
        print("(KalmanDamped0: the damped filter on its defaults, unfitted)")
        print(coast_table(gaps, names, distance, bound))
        return 0
    args.steps = args.steps or (300 if args.quick else 3000)
    args.train, args.train_frames = (3, 600) if args.quick else (10, 1500)
    entries = [e for e in ENTRIES if args.only is None or args.only in e.name]
    if not entries:
        parser.error(f"--only {args.only!r} matches none of {sorted({e.name for e in ENTRIES})}")
    rows = run(entries, args.lookahead, args.steps, args.train, args.train_frames,
               repeats=1 if args.quick else 3)  # fmt: skip
    info = machine()
    print(table(rows, info, args))
    if args.json is not None:
        args.json.write_text(
            json.dumps({"machine": info, "rows": [asdict(r) for r in rows]}, indent=2)
        )
    if args.with_models:  # the encoder and the whole paper pipeline, timed the same way
        import runpy

        bench_models = runpy.run_path(str(Path(__file__).with_name("bench_models.py")))
        print()
        bench_models["main"](["--steps", "500"] if args.quick else [])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
