"""Training state on disk: an interrupted training resumes to the same weights, bit for bit;
a state for another schedule or other data, or a damaged one, is refused; Ctrl-C through the
CLI says what was not finished, writes no report, and ``--resume`` completes the same run."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from evaluation import without_timing
from models import training
from models.resume import ResumeError, TrainingInterrupted, checkpointing, state_files
from models.training import TrainConfig, TrainData, train

ROOT = Path(__file__).resolve().parents[1]


def _data(seed: int = 0) -> TrainData:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(400, 5))
    y = np.tanh(x @ rng.normal(size=(5, 2)))
    xv = rng.normal(size=(80, 5))
    yv = np.tanh(xv @ rng.normal(size=(5, 2)))
    return TrainData(x, y, xv, yv)


def _net() -> nn.Module:
    torch.manual_seed(0)
    return nn.Sequential(nn.Linear(5, 16), nn.ReLU(), nn.Dropout(0.2), nn.Linear(16, 2))


CFG = TrainConfig(epochs=8, batch_size=32, lr=3e-3, patience=20, restore_best=True, progress=False)


def _weights(net: nn.Module) -> dict[str, np.ndarray]:
    return {k: v.detach().numpy().copy() for k, v in net.state_dict().items()}


def _interrupt_at(monkeypatch, epoch: int) -> None:
    """Ctrl-C arrives while the progress bar shows ``epoch`` (before that epoch's state is saved)."""
    orig = training._report_progress

    def report(bar, e, *a):
        orig(bar, e, *a)
        if e == epoch:
            raise KeyboardInterrupt

    monkeypatch.setattr(training, "_report_progress", report)


def test_resumed_training_equals_an_uninterrupted_one(tmp_path: Path, monkeypatch) -> None:
    net_a = _net()
    with checkpointing(tmp_path / "a"):
        res_a = train(net_a, _data(), CFG, label="net")

    net_b = _net()
    with monkeypatch.context() as mp:
        _interrupt_at(mp, 4)
        with checkpointing(tmp_path / "b"), pytest.raises(TrainingInterrupted) as info:
            train(net_b, _data(), CFG, label="net")
    exc = info.value
    assert isinstance(exc, KeyboardInterrupt)
    assert (exc.epochs_done, exc.epochs) == (3, 8)  # epoch 4 ran but its state was not saved
    assert "after 3 of 8 epochs" in str(exc) and str(exc.state) in str(exc)
    doc = json.loads(state_files(exc.state)[1].read_text())
    assert doc["loop"]["epoch"] == 3

    net_c = _net()  # a fresh process would start from a fresh network: the state overwrites it
    with checkpointing(tmp_path / "b", resume=True):
        res_c = train(net_c, _data(), CFG, label="net")
    wa, wc = _weights(net_a), _weights(net_c)
    assert wa.keys() == wc.keys()
    for k in wa:
        np.testing.assert_array_equal(wa[k], wc[k])  # bit for bit
    assert res_c.train_loss == res_a.train_loss and res_c.val_loss == res_a.val_loss
    assert res_c.best_epoch == res_a.best_epoch and res_c.epochs_run == 8


# step mode: batches span permutations (400 samples, batch 48), a cosine rate with warm-up, a
# weight average, patience and best weights, so every piece of the loop's state has to come back
STEP_CFG = TrainConfig(
    max_steps=90, eval_every=10, batch_size=48, lr=3e-3, lr_schedule="cosine", warmup_steps=15,
    ema_decay=0.9, patience=20, restore_best=True, progress=False,
)  # fmt: skip


def test_resumed_step_mode_training_equals_an_uninterrupted_one(tmp_path: Path, monkeypatch) -> None:
    net_a = _net()
    with checkpointing(tmp_path / "a"):
        res_a = train(net_a, _data(), STEP_CFG, label="net")
    doc = json.loads(state_files(tmp_path / "a" / "00-net")[1].read_text())
    assert doc["loop"]["step"] == 90 and doc["loop"]["check_steps"] == list(range(10, 100, 10))

    net_b = _net()
    with monkeypatch.context() as mp:
        _interrupt_at(mp, 50)  # the check after step 50: its state is not saved yet
        with checkpointing(tmp_path / "b"), pytest.raises(TrainingInterrupted) as info:
            train(net_b, _data(), STEP_CFG, label="net")
    exc = info.value
    assert (exc.done, exc.total, exc.unit) == (40, 90, "steps")
    assert "after 40 of 90 steps" in str(exc) and "state after step 40" in str(exc)
    doc = json.loads(state_files(exc.state)[1].read_text())
    assert doc["loop"]["step"] == 40 and doc["loop"]["check_steps"] == [10, 20, 30, 40]

    net_c = _net()
    with checkpointing(tmp_path / "b", resume=True):
        res_c = train(net_c, _data(), STEP_CFG, label="net")
    wa, wc = _weights(net_a), _weights(net_c)
    for k in wa:
        np.testing.assert_array_equal(wa[k], wc[k])  # bit for bit
    assert res_c.train_loss == res_a.train_loss and res_c.val_loss == res_a.val_loss
    assert (res_c.steps, res_c.best_step, res_c.check_steps) == (res_a.steps, res_a.best_step, res_a.check_steps)
    assert res_c.stop_reason == res_a.stop_reason


def test_a_step_mode_state_is_refused_for_another_step_schedule(tmp_path: Path) -> None:
    with checkpointing(tmp_path):
        train(_net(), _data(), STEP_CFG, label="net")
    for change in (dict(max_steps=120), dict(eval_every=5), dict(lr_schedule="onecycle", warmup_steps=0)):
        cfg = TrainConfig(**{**STEP_CFG.to_dict(), **change})
        with checkpointing(tmp_path, resume=True), pytest.raises(ResumeError, match="another schedule"):
            train(_net(), _data(), cfg, label="net")


def test_without_checkpointing_an_interrupt_still_says_how_far_it_got(monkeypatch) -> None:
    _interrupt_at(monkeypatch, 2)
    with pytest.raises(TrainingInterrupted) as info:
        train(_net(), _data(), CFG, label="net")
    assert info.value.epochs_done == 2 and info.value.state is None


def test_a_finished_state_is_not_trained_again(tmp_path: Path, monkeypatch) -> None:
    net_a = _net()
    with checkpointing(tmp_path):
        train(net_a, _data(), CFG, label="net")
    calls = []
    monkeypatch.setattr(training, "_report_progress", lambda bar, *a: calls.append(a))
    net_b = _net()
    with checkpointing(tmp_path, resume=True):
        res = train(net_b, _data(), CFG, label="net")
    assert calls == [] and res.epochs_run == 8
    for k, v in _weights(net_a).items():
        np.testing.assert_array_equal(v, _weights(net_b)[k])


def test_trainings_in_one_block_keep_separate_states(tmp_path: Path) -> None:
    with checkpointing(tmp_path):
        train(_net(), _data(0), CFG, label="same")
        train(_net(), _data(1), CFG, label="same")
    names = sorted(p.name for p in tmp_path.glob("*.state.json"))
    assert names == ["00-same.state.json", "01-same.state.json"]


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        (lambda: (TrainConfig(**{**CFG.to_dict(), "lr": 1e-3}), _data()), "another schedule"),
        (lambda: (CFG, _data(seed=5)), "other data"),
    ],
)
def test_resume_refuses_a_state_of_another_schedule_or_data(tmp_path: Path, change, needle) -> None:
    with checkpointing(tmp_path):
        train(_net(), _data(), CFG, label="net")
    cfg, data = change()
    with checkpointing(tmp_path, resume=True), pytest.raises(ResumeError, match=needle):
        train(_net(), data, cfg, label="net")


@pytest.mark.parametrize("damage", ["json", "tensors", "truncate"])
def test_a_damaged_state_is_a_clear_error(tmp_path: Path, damage: str) -> None:
    with checkpointing(tmp_path):
        train(_net(), _data(), CFG, label="net")
    tensors, meta = state_files(tmp_path / "00-net")
    if damage == "json":
        meta.write_text("{not json")
    elif damage == "tensors":
        b = bytearray(tensors.read_bytes())
        b[-10] ^= 0xFF
        tensors.write_bytes(bytes(b))
    else:
        tensors.write_bytes(tensors.read_bytes()[:50])
    with checkpointing(tmp_path, resume=True), pytest.raises(ResumeError) as info:
        train(_net(), _data(), CFG, label="net")
    assert str(tmp_path) in str(info.value)


# -- through the command line: a real SIGINT ----------------------------------------------------
_DRIVER = """
import os, signal, sys
# a process started in the background by a non-interactive shell (make, CI) inherits SIGINT
# ignored, and Python then installs no handler: restore the one a terminal's Ctrl-C meets
signal.signal(signal.SIGINT, signal.default_int_handler)
import models.training as t
n = {"updates": 0}
orig = t._report_progress
def report(bar, e, *a):
    orig(bar, e, *a)
    n["updates"] += 1
    if n["updates"] == int(os.environ["INTERRUPT_AT"]):
        os.kill(os.getpid(), signal.SIGINT)  # the signal Ctrl-C sends
t._report_progress = report
from evaluation.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _cli(args: list[str], interrupt_at: int = 0) -> subprocess.CompletedProcess:
    env = {**os.environ, "INTERRUPT_AT": str(interrupt_at), "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-c", _DRIVER, *args], capture_output=True, text=True, env=env, timeout=300, cwd=ROOT
    )


@pytest.mark.slow
def test_sigint_mid_training_then_resume_gives_the_uninterrupted_results(tmp_path: Path) -> None:
    from evaluation.dataset import save_dataset
    from tests.test_runner import make_dataset

    ds = tmp_path / "ds"
    save_dataset(make_dataset(n=900), ds)
    common = ["evaluate", str(ds), "--models", "Encoder/vis,IMM/vis", "--lookahead", "1", "--quiet"]
    # quick, a step budget too: standard's 4000 steps a fit, over the folds of a 900-frame
    # dataset, would outlast the 300 s that one call may take here
    common += ["--seed", "3", "--preset", "quick"]

    ref = _cli([*common, "--out", str(tmp_path / "ref")])
    assert ref.returncode == 0, ref.stderr
    assert not (tmp_path / "ref.training").exists()  # removed once the report is written

    out = tmp_path / "report"
    cut = _cli([*common, "--out", str(out)], interrupt_at=5)
    assert cut.returncode == 130, cut.stderr
    err = cut.stderr.strip().splitlines()
    assert "interrupted while" in err[0] and "model fits finished" in err[0] and "steps" in err[0]
    assert "--resume" in err[-1] and "not written" in err[-1]
    assert not out.exists()  # no report, not even a half one
    folder = tmp_path / "report.training"
    assert (folder / "run.json").is_file() and list(folder.rglob("*.state.json"))
    assert not list(folder.rglob("*.tmp"))  # no half-written state

    again = _cli([*common, "--out", str(out)])  # without --resume: refused, nothing lost
    assert again.returncode == 2 and "--resume" in again.stderr and folder.exists()

    other = _cli([*common[:-2], "--preset", "standard", "--out", str(out), "--resume"])
    assert other.returncode == 2 and "another run" in other.stderr

    done = _cli([*common, "--out", str(out), "--resume"])
    assert done.returncode == 0, done.stderr
    a = json.loads((tmp_path / "ref" / "results.json").read_text())
    b = json.loads((out / "results.json").read_text())
    assert without_timing(a) == without_timing(b)
    assert not folder.exists()
