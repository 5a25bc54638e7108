"""What a model costs in the control loop: per-step latency, series throughput, machine facts.

Latency is measured through ``step`` on one stream, batch 1, one thread — what a control loop
pays — after a warm-up, with ``time.perf_counter_ns`` around each call. Throughput is frames
per second of ``predict_series`` over a whole session. Both are measured on test data after
scoring, never during it, so timing cannot change a score.
"""

from __future__ import annotations

import importlib
import os
import platform
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass

import numpy as np

from estimators.interface import Predictor, Series

__all__ = ["StepTiming", "cpu_name", "machine_info", "one_thread", "time_predictor"]


@dataclass(frozen=True)
class StepTiming:
    """Latency and throughput of one predictor."""

    step_us_p50: float  # µs per step, median
    step_us_p99: float  # µs per step, 99th percentile
    series_per_s: float  # frames per second through predict_series
    steps: int  # steps timed (after warm-up)

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def cpu_name() -> str:
    """The CPU's model name (from /proc/cpuinfo on Linux; ``platform`` elsewhere)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_info(packages: Sequence[str] = ("torch",)) -> dict[str, object]:
    """Facts about the machine a timing was taken on (a results file's ``machine``, the
    benchmarks' first line).

    Parameters
    ----------
    packages : sequence of str
        Packages whose versions are recorded after numpy's (imported to read ``__version__``;
        one that cannot be imported is left out). Default: torch, which the networks run on.

    Returns
    -------
    dict
        ``cpu`` (its model name), ``cores`` (logical), ``python``, ``numpy``, ``platform``, then
        one key per package.
    """
    info: dict[str, object] = {
        "cpu": cpu_name(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "platform": platform.platform(),
    }
    for name in packages:
        try:
            info[name] = importlib.import_module(name).__version__
        except ImportError:  # pragma: no cover - every package named is a dependency
            pass
    return info


@contextmanager
def one_thread() -> Iterator[None]:
    """Run the block with torch on one intra-op thread (restored afterwards)."""
    try:
        import torch
    except ImportError:  # pragma: no cover
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


#: At most this many passes over the sessions to reach ``warmup + max_steps`` steps.
MAX_PASSES = 20


def time_predictor(
    predictor: Predictor,
    series: Series | Sequence[Series],
    *,
    max_steps: int = 2000,
    warmup: int = 50,
    clock: Callable[[], int] = time.perf_counter_ns,
) -> StepTiming:
    """Time ``step`` frame by frame and ``predict_series`` over ``series``.

    Parameters
    ----------
    predictor : Predictor
        A fitted predictor; its per-session state is reset before and after.
    series : Series or sequence of Series
        The session(s) to replay, one after the other (a reset at the start of each, as at the
        start of a session), until ``warmup + max_steps`` frames are stepped; short sessions (a
        rolling-origin test block) are replayed again, up to ``MAX_PASSES`` passes in all.
        ``predict_series`` is timed on the longest one.
    max_steps, warmup : int
        Steps timed, and steps run untimed first.
    """
    parts = [series] if isinstance(series, Series) else list(series)
    if not parts:
        raise ValueError("time_predictor needs at least one series")
    streams = [p.z if p.n_streams > 1 else p.z[:, 0] for p in parts]
    need = warmup + max_steps
    with one_thread():
        times = []
        k = 0
        for _ in range(MAX_PASSES):
            for z in streams:
                predictor.reset()
                for zk in z[: need - k]:
                    t0 = clock()
                    predictor.step(zk)
                    dt = clock() - t0
                    if k >= warmup:
                        times.append(dt)
                    k += 1
            if k >= need:
                break
        longest = max(parts, key=len)
        t0 = time.perf_counter()
        predictor.predict_series(longest)
        elapsed = time.perf_counter() - t0
        predictor.reset()
        series = longest
    times = np.asarray(times, dtype=np.float64)
    us = times / 1e3
    return StepTiming(
        step_us_p50=float(np.percentile(us, 50)) if us.size else float("nan"),
        step_us_p99=float(np.percentile(us, 99)) if us.size else float("nan"),
        series_per_s=float(len(series) / elapsed) if elapsed > 0 else float("inf"),
        steps=int(us.size),
    )
