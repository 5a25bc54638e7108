"""Runs and sweeps on a real Dask cluster: the same results as in this process, whatever the
executor; a worker that dies mid-fit has its task retried; a cluster that cannot be reached is
a one-line error.

The cluster is a real ``distributed.LocalCluster`` of two single-threaded worker processes,
started once for the module (about 2 s) and shut down after it.
"""

from __future__ import annotations

import json
import os
import signal
import statistics
import threading
import time

import pytest

from evaluation.cli import _seed_list, main
from evaluation.executor import DaskExecutor, SerialExecutor, TaskFailed, make_executor
from evaluation.registry import Family, ModelSpec
from evaluation.report import jsonable
from evaluation.runner import RunConfig, run_benchmark, without_timing
from evaluation.sweep import SweepMember, run_sweep
from tests.test_runner import FAST, make_dataset

# a filter fitted once (edges to its first m), a network, and a stacking of two filters (edges
# to its bases): every kind of edge of the task graph
MODELS = ("Persistence", "KalmanCV/vis", "IMM/vis", "Encoder/vis", "StackingEnsemble")


_HERE: dict[str, tuple] = {}


def _here() -> tuple[int, dict[str, str]]:
    import torch

    cores = str(len(os.sched_getaffinity(0)))
    return torch.get_num_threads(), {
        "OMP_NUM_THREADS": str(torch.get_num_threads()),
        "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS", cores),
    }


@pytest.fixture(scope="module")
def cluster():
    _HERE["at start"] = _here()  # this process's counts when the workers were started
    with DaskExecutor.local(2) as ex:
        yield ex


def _doc(results) -> str:
    return json.dumps(without_timing(results.to_dict()), sort_keys=True)


def test_the_serial_executor_runs_each_task_as_it_is_submitted() -> None:
    ex = SerialExecutor()
    seen = []
    a = ex.submit(lambda: seen.append("a") or 2)
    assert seen == ["a"]  # already run
    b = ex.submit(lambda x, d: x * d["k"], a, {"k": a})
    assert ex.result(b) == 4
    assert [ex.result(h) for h in ex.as_completed([a, b])] == [2, 4]
    with pytest.raises(ZeroDivisionError):  # raised where it happens, as without an executor
        ex.submit(lambda: 1 / 0)


def test_a_run_on_two_workers_equals_the_serial_run(cluster) -> None:
    ds = make_dataset(seed=3)
    config = RunConfig(models=MODELS, **(FAST | {"split": "cv", "folds": 2}))
    serial = run_benchmark(ds, config)
    parallel = run_benchmark(ds, config, executor=cluster)
    assert parallel.rows and {r["model"] for r in parallel.rows} >= {"KalmanCV", "Encoder"}
    assert _doc(parallel) == _doc(serial)
    assert serial.sections["executor"]["kind"] == "serial"
    assert parallel.sections["executor"]["kind"] == "dask"
    assert parallel.sections["executor"]["workers"] == 2
    # the fitted predictors came back from the workers: the exported models predict the same
    key = ("KalmanCV/vis", 2)
    assert parallel.fitted.keys() == serial.fitted.keys()
    assert parallel.fitted[key].q_ == serial.fitted[key].q_ and parallel.fitted[key].q_ > 0


def test_a_sweep_reports_the_mean_and_spread_its_members_give(cluster, tmp_path) -> None:
    ds = make_dataset(seed=4)
    config = RunConfig(models=("KalmanCV/vis", "Encoder/vis"), **FAST)
    members = [SweepMember("tiny", "quick", s) for s in (0, 1)]
    res = run_sweep(members, {"tiny": ds}, {"quick": config}, tmp_path, executor=cluster)
    # the independent computation: the members' own reports, read back from disk
    mse: dict[tuple[str, int], list[float]] = {}
    mcs: dict[tuple[str, int], int] = {}
    led: dict[tuple[str, int], int] = {}
    for mb in members:
        doc = json.loads((tmp_path / "members" / mb.label / "results.json").read_text())
        assert doc["config"]["seed"] == mb.seed
        rows = [r for r in doc["rows"] if r["object"] == "all"]
        for r in rows:
            key = (f"{r['model']}/{r['stream']}", r["lookahead"])
            mse.setdefault(key, []).append(r["mse"])
            inc = doc["statistics"][str(r["lookahead"])]["mcs"]["included"]
            mcs[key] = mcs.get(key, 0) + (key[0] in inc)
            best = min(x["mse"] for x in rows if x["lookahead"] == r["lookahead"])
            led[key] = led.get(key, 0) + (r["mse"] == best)
    assert {k for k, _ in mse} == {"KalmanCV/vis", "Encoder/vis"}
    summary = {(f"{r['model']}/{r['stream']}", r["lookahead"]): r for r in res.summary}
    assert summary.keys() == mse.keys()
    for key, vals in mse.items():
        assert summary[key]["seeds"] == 2
        assert summary[key]["mse_mean"] == pytest.approx(statistics.fmean(vals), rel=1e-12)
        assert summary[key]["mse_std"] == pytest.approx(statistics.stdev(vals), rel=1e-9, abs=1e-18)
        assert summary[key]["in_mcs"] == mcs[key]
        assert summary[key]["led"] == led[key]
    # the network's error moves with its seed; the filter's does not (it draws nothing)
    assert summary[("Encoder/vis", 1)]["mse_std"] > 0
    assert summary[("KalmanCV/vis", 1)]["mse_std"] == 0
    # the files: one sweep.csv row per member x model x m, the summary in results.csv and sweep.json
    lines = (tmp_path / "sweep.csv").read_text().splitlines()
    assert len(lines) == 1 + 2 * len(mse)
    doc = json.loads((tmp_path / "sweep.json").read_text())
    assert doc["summary"] == jsonable(res.summary)  # (NaN written as null)
    assert (tmp_path / "index.html").is_file() and (tmp_path / "report.md").is_file()
    assert any(p.name.startswith("spread-") for p in (tmp_path / "figures").iterdir())
    # --resume: finished members are read back, not run again, and give the same summary
    again = run_sweep(members, {"tiny": ds}, {"quick": config}, tmp_path, executor=SerialExecutor(), resume=True)
    assert again.resumed == [m.label for m in members]
    assert json.dumps(again.summary) == json.dumps(res.summary)


def test_a_worker_killed_during_a_task_has_it_retried_with_the_same_results(cluster) -> None:
    ds = make_dataset(seed=6)
    config = RunConfig(models=("KalmanCV/vis", "Encoder/vis"), **FAST)
    undisturbed = run_benchmark(ds, config)
    pids = cluster.worker_pids()
    box: dict = {}

    def run() -> None:
        try:
            box["results"] = run_benchmark(ds, config, executor=cluster)
        except BaseException as exc:  # pragma: no cover - reported below
            box["error"] = exc

    th = threading.Thread(target=run)
    th.start()
    victim = None
    deadline = time.monotonic() + 120
    while victim is None and time.monotonic() < deadline and th.is_alive():
        for addr, keys in cluster.client.processing().items():
            if any("Encoder" in str(k) for k in keys) and addr in pids:
                victim = pids[addr]
                break
        time.sleep(0.05)
    assert victim is not None, "no worker was seen fitting the network"
    os.kill(victim, signal.SIGKILL)  # the worker process dies mid-fit
    th.join(300)
    assert "error" not in box, box.get("error")
    results = box["results"]
    assert any("Encoder" in k for k in results.sections["executor"]["retried"])
    assert _doc(results) == _doc(undisturbed)


def test_a_task_whose_worker_always_dies_fails_naming_it(cluster) -> None:
    from estimators import Persistence

    class Dies(Persistence):  # defined here, so that the workers get it by value
        def _fit(self, train, val) -> None:
            os._exit(1)

    spec = ModelSpec("Dies", "vis", ("vis",), Family.CLASSICAL, 1, lambda m, ctx: Dies(m))
    config = RunConfig(models=("Dies",), **FAST)
    with pytest.raises(TaskFailed, match=r"task Dies/vis-m1 was lost with its worker 3 times"):
        run_benchmark(make_dataset(seed=2), config, extra_specs=[spec], executor=cluster)
    # the cluster is whole again for whoever uses it next
    deadline = time.monotonic() + 30
    while len(cluster.worker_pids()) < 2 and time.monotonic() < deadline:
        time.sleep(0.2)
    assert len(cluster.worker_pids()) == 2


def test_an_unreachable_scheduler_is_a_one_line_error_with_exit_2(tmp_path, capsys) -> None:
    t0 = time.monotonic()
    code = main(["run", "--preset", "quick", "--scheduler", "tcp://127.0.0.1:9", "--out", str(tmp_path / "r")])
    took = time.monotonic() - t0
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith("teleop-intent: error: --scheduler: no Dask scheduler answered")
    assert took < 15
    assert not (tmp_path / "r").exists() and not (tmp_path / "r.training").exists()  # nothing written


def test_the_executor_of_the_options_and_the_environment(monkeypatch) -> None:
    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    assert isinstance(make_executor(), SerialExecutor)
    with pytest.raises(ValueError, match="not both"):
        make_executor(2, "tcp://127.0.0.1:9")
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", "tcp://127.0.0.1:9")
    from evaluation.executor import ClusterUnreachable

    with pytest.raises(ClusterUnreachable, match="127.0.0.1:9"):
        make_executor()


@pytest.mark.parametrize(
    ("text", "seeds"), [("0-4", (0, 1, 2, 3, 4)), ("0,1,2", (0, 1, 2)), ("3,0-1,1", (3, 0, 1)), ("7", (7,))]
)
def test_seed_lists(text, seeds) -> None:
    assert _seed_list(text, "--seeds") == seeds


@pytest.mark.parametrize("text", ["", "a", "4-2", "-1", "1-x"])
def test_bad_seed_lists_are_refused(text) -> None:
    from evaluation.cli import CLIError

    with pytest.raises(CLIError, match="--seeds"):
        _seed_list(text, "--seeds")


def _thread_counts():
    import torch

    return torch.get_num_threads(), {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")}


def test_a_local_worker_computes_with_the_thread_counts_of_this_process(cluster) -> None:
    """Dask's workers would run OpenBLAS and torch on one thread each; a product split over
    another number of threads may round differently (a standard run's ridge mapping did, in its
    last bit), so the workers get this process's counts."""
    threads, env = cluster.client.submit(_thread_counts, pure=False).result()
    assert (threads, env) == _HERE["at start"]
