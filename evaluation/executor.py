"""Where the runner's tasks run: in this process, one after the other, or on a Dask cluster.

The runner (``evaluation.runner``) expresses a run as tasks (``FitTask``: one model, one fold,
one lookahead) with explicit dependencies: the observation streams of a fold before the models
that read them, a filter's fit at the first lookahead before its copies at the others, the
bases of a stacking ensemble before the ensemble. It hands each task to an executor with the
handles of the tasks it depends on as arguments; the executor resolves them.

- ``SerialExecutor`` runs each task when it is submitted, in this process: the order of the
  run is the order of submission, exactly as without an executor.
- ``DaskExecutor`` submits each task to a ``dask.distributed`` cluster, the handles being Dask
  futures: a task starts once its dependencies have finished, on whichever worker is free,
  and the results of the tasks it depends on move between workers without passing through
  this process. ``DaskExecutor.local(n)`` starts a ``LocalCluster`` of n single-threaded
  worker processes on this machine; ``DaskExecutor.connect(address)`` uses an existing
  cluster (its scheduler's address, e.g. ``tcp://10.0.0.5:8786``).

Why Dask and not a process pool of the toolkit's own: the run is a graph, not a list (streams
→ fits → ensembles), and a sweep is many such graphs at once; Dask schedules a graph with
its dependencies, moves results between workers, retries the task of a worker that died, and
the same code runs on one laptop's cores or a cluster of many machines (``dask-scheduler`` /
``dask-worker``, or a batch system through dask-jobqueue). A ``concurrent.futures`` pool
would give the first machine only, and the retries and the graph would be ours to write.

Results do not depend on the executor: every task seeds its own random draws, reads only its
arguments, and its result is pooled by the runner in the serial order.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import sys
import threading
import uuid
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

__all__ = [
    "ClusterUnreachable",
    "DaskExecutor",
    "SerialExecutor",
    "TaskFailed",
    "make_executor",
]

#: How often a task may be on a worker that dies before the run gives it up (Dask's
#: ``distributed.scheduler.allowed-failures`` of the cluster the toolkit starts).
ALLOWED_FAILURES = 2

#: Seconds to wait for an existing cluster's scheduler before saying it cannot be reached.
CONNECT_TIMEOUT_S = 5.0


#: The toolkit's modules a task may import lazily; imported up front in every worker (and in
#: this process before a sweep's threads start), because two threads importing modules that
#: import each other can deadlock (a worker's communication thread unpickling a task's
#: argument while its task thread imports: ``_DeadlockError ... models.resume``).
WARM_MODULES = (
    "numpy", "scipy.optimize", "torch", "estimators", "kinematics", "models", "models.base", "models.checkpoint",
    "models.presets", "models.resume", "models.training", "models.encoder", "models.ensemble", "models.kin",
    "models.mapping", "models.paper", "models.pipeline", "evaluation.registry", "evaluation.runner",
    "evaluation.streams", "evaluation.timing", "evaluation.splits", "evaluation.scoring",
)  # fmt: skip


def warm_imports() -> None:
    """Import ``WARM_MODULES`` (those that exist) in this process, once."""
    import importlib

    for name in WARM_MODULES:
        try:
            importlib.import_module(name)
        except ImportError:  # an optional part (e.g. a package without pinocchio)
            pass


def _warm_plugin() -> Any:
    """A Dask worker plugin that runs ``warm_imports`` on every worker, also on the ones that
    replace a dead worker, before it runs any task."""
    from distributed.diagnostics.plugin import WorkerPlugin

    class WarmImports(WorkerPlugin):
        name = "teleop-intent-warm-imports"

        def setup(self, worker: Any) -> None:
            warm_imports()

    return WarmImports()


class ClusterUnreachable(ConnectionError):
    """The scheduler at the given address did not answer."""


class TaskFailed(RuntimeError):
    """A task could not be finished: its workers kept dying (more than ``ALLOWED_FAILURES``
    times), or the cluster went away. The message names the task."""


@dataclass
class _Done:
    """A serial task's handle: the value it returned."""

    value: Any = None
    key: str = ""


def _resolve(obj: Any) -> Any:
    """Replace the serial handles in the arguments of a task by their values."""
    if isinstance(obj, _Done):
        return obj.value
    if isinstance(obj, dict):
        return {k: _resolve(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)) and any(isinstance(v, (_Done, dict, list, tuple)) for v in obj):
        return type(obj)(_resolve(v) for v in obj)
    return obj


class SerialExecutor:
    """Run every task in this process at the moment it is submitted (the default).

    Examples
    --------
    >>> ex = SerialExecutor()
    >>> a = ex.submit(sum, [1, 2])
    >>> ex.result(ex.submit(lambda x, y: x * y, a, 10))
    30
    """

    parallel = False

    def submit(self, fn: Callable[..., Any], *args: Any, key: str = "") -> _Done:
        """Run ``fn(*args)`` now (handles among ``args`` replaced by their values); what it
        raises is raised here, as without an executor."""
        return _Done(fn(*_resolve(args)), key=key)

    def result(self, handle: _Done) -> Any:
        return _resolve(handle)

    def as_completed(self, handles: Iterable[_Done]) -> Iterator[_Done]:
        yield from handles

    def cancel(self, handles: Iterable[Any]) -> None:
        """Nothing to cancel: every task has run."""

    def retried(self, handles: Iterable[Any]) -> dict[str, int]:
        return {}

    def describe(self) -> dict[str, Any]:
        return {"kind": "serial", "workers": 1}

    def close(self) -> None:
        pass

    def __enter__(self) -> SerialExecutor:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


@dataclass
class DaskExecutor:
    """Run the tasks on a ``dask.distributed`` cluster (``client``); the cluster, if given, was
    started for this executor and is shut down with it.

    Use ``DaskExecutor.local(n)`` or ``DaskExecutor.connect(address)`` (or ``make_executor``),
    as a context manager, so that the cluster is closed also on errors and on Ctrl-C.
    """

    client: Any
    cluster: Any = None
    address: str | None = None

    parallel = True

    @classmethod
    def local(cls, workers: int) -> DaskExecutor:
        """A ``LocalCluster`` of ``workers`` worker processes of one thread each (one task at a
        time per process), without a dashboard.

        The numerical libraries inside a worker (OpenBLAS, OpenMP in torch) get the thread
        counts they have in this process, not Dask's default of one: a matrix product split
        over another number of threads may round differently in its last bit, and the results
        of a run must not depend on where it ran (``_numerical_threads``).
        """
        if int(workers) != workers or workers < 1:
            raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
        import dask
        from distributed import Client, LocalCluster

        settings = {
            "distributed.scheduler.allowed-failures": ALLOWED_FAILURES,
            "distributed.nanny.pre-spawn-environ": _numerical_threads(),
        }
        saved = dict(os.environ)  # Dask's nanny writes the workers' variables into this process's
        with dask.config.set(settings), _environment_kept(saved), _workers_ignore_ctrl_c():
            cluster = LocalCluster(
                n_workers=int(workers),
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                silence_logs=logging.CRITICAL,
            )
            try:
                client = Client(cluster)
                client.register_plugin(_warm_plugin())
            except BaseException:
                cluster.close()
                raise
        return cls(client, cluster)

    @classmethod
    def connect(cls, address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> DaskExecutor:
        """The cluster whose scheduler listens at ``address``; ``ClusterUnreachable`` if it does
        not answer within ``timeout_s`` seconds."""
        from distributed import Client

        logging.getLogger("distributed").setLevel(logging.CRITICAL)
        try:
            client = Client(address, timeout=f"{timeout_s}s")
        except (OSError, TimeoutError, ValueError) as exc:
            why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise ClusterUnreachable(
                f"no Dask scheduler answered at {address} within {timeout_s:g} s ({why})"
            ) from None
        try:
            client.register_plugin(_warm_plugin())
        except BaseException:
            client.close()
            raise
        return cls(client, None, address)

    def submit(self, fn: Callable[..., Any], *args: Any, key: str = "") -> Any:
        """``fn(*args)`` on the cluster once the futures among ``args`` have finished."""
        name = f"{key or getattr(fn, '__name__', 'task')}-{uuid.uuid4().hex[:8]}"
        return self.client.submit(fn, *args, key=name, pure=False)

    def result(self, handle: Any) -> Any:
        from distributed import KilledWorker

        try:
            return handle.result()
        except KilledWorker as exc:
            raise TaskFailed(
                f"task {_task_name(handle.key)} was lost with its worker {ALLOWED_FAILURES + 1} times"
                f" (a worker process died while running it: out of memory, or killed): {exc}"
            ) from None

    def as_completed(self, handles: Iterable[Any]) -> Iterator[Any]:
        from distributed import as_completed

        yield from as_completed(list(handles))

    def cancel(self, handles: Iterable[Any]) -> None:
        try:
            self.client.cancel(list(handles), force=True)
        except Exception:  # the cluster may already be gone
            pass

    def retried(self, handles: Iterable[Any]) -> dict[str, int]:
        """The tasks among ``handles`` that were restarted on another worker because theirs died,
        and how often (the scheduler's count of the task's lost workers)."""
        keys = [h.key for h in handles]

        def lost(dask_scheduler: Any, keys: list[str] = keys) -> dict[str, int]:
            out = {}
            for k in keys:
                ts = dask_scheduler.tasks.get(k)
                if ts is not None and ts.suspicious:
                    out[k] = int(ts.suspicious)
            return out

        try:
            found = self.client.run_on_scheduler(lost)
        except Exception:  # a scheduler that cannot run code (locked down): unknown, not zero
            return {}
        return {_task_name(k): n for k, n in found.items()}

    def worker_pids(self) -> dict[str, int]:
        """Each worker's process id (for tests that make one die)."""
        return self.client.run(os.getpid)

    def describe(self) -> dict[str, Any]:
        workers = len(self.client.scheduler_info(n_workers=-1).get("workers", {}))
        doc: dict[str, Any] = {"kind": "dask", "workers": workers}
        if self.address:
            doc["scheduler"] = self.address
        else:
            doc["cluster"] = "LocalCluster (one thread per worker process)"
        return doc

    def close(self) -> None:
        """Close the client and the cluster this executor started (once; again is a no-op)."""
        client, cluster, self.client, self.cluster = self.client, self.cluster, None, None
        if client is None:
            return
        try:
            client.close()
        finally:
            if cluster is not None:
                cluster.close()

    def __enter__(self) -> DaskExecutor:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


@contextlib.contextmanager
def _workers_ignore_ctrl_c() -> Iterator[None]:
    """Ctrl-C is this process's to handle: the worker processes started inside this block
    inherit SIGINT ignored (a terminal sends it to the whole process group), so they do not
    each print a traceback; this process cancels their tasks and shuts them down."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, before)


@contextlib.contextmanager
def _environment_kept(saved: dict[str, str]) -> Iterator[None]:
    """Restore this process's environment to ``saved`` on leaving."""
    try:
        yield
    finally:
        for k in set(os.environ) - set(saved):
            del os.environ[k]
        os.environ.update(saved)


def _numerical_threads() -> dict[str, Any]:
    """The environment of the local workers: this process's numerical thread settings.

    Dask starts its workers with ``OMP_NUM_THREADS=MKL_NUM_THREADS=OPENBLAS_NUM_THREADS=1``;
    here each is what this process has (the variable if set, else the libraries' default of
    one thread per core; ``OMP_NUM_THREADS`` and ``MKL_NUM_THREADS``, which torch reads, are torch's current count where
    torch is loaded), so that a worker computes exactly what a serial run computes.
    """
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    env: dict[str, Any] = {"MALLOC_TRIM_THRESHOLD_": 65536}
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        env[name] = os.environ.get(name, str(cores))
    torch = sys.modules.get("torch")
    if torch is not None:  # torch's count may have been set at run time (torch.set_num_threads)
        env["OMP_NUM_THREADS"] = env["MKL_NUM_THREADS"] = str(torch.get_num_threads())  # (torch reads both)
    return env


def _task_name(key: Any) -> str:
    """A task's name without the executor's unique suffix."""
    text = str(key)
    head, _, tail = text.rpartition("-")
    return head if head and len(tail) == 8 else text


def make_executor(workers: int | None = None, scheduler: str | None = None) -> SerialExecutor | DaskExecutor:
    """The executor of the command line's ``--workers N`` / ``--scheduler ADDRESS``.

    ``scheduler`` (or, without ``workers``, the environment's ``DASK_SCHEDULER_ADDRESS``)
    connects to an existing cluster; ``workers`` starts a local one; neither: serial.
    """
    if workers is not None and scheduler is not None:
        raise ValueError("give --workers (a cluster on this machine) or --scheduler (an existing one), not both")
    if scheduler is None and workers is None:
        scheduler = os.environ.get("DASK_SCHEDULER_ADDRESS") or None
    if scheduler is not None:
        return DaskExecutor.connect(scheduler)
    if workers is not None:
        return DaskExecutor.local(workers)
    return SerialExecutor()
