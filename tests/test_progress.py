"""Progress bars (``models.progress``): drawn on a terminal, silent everywhere else.

Every test runs the real thing in a fresh process — a training, a simulation, the command line
— with its stderr on a file, a pipe or a pseudo-terminal (``pty``), and reads what that stderr
received. Off a terminal nothing at all may arrive (a CI log must not fill with carriage
returns); on one the bar must show and be wiped when it ends; ``--quiet`` (or
``progress=False``) silences it even there; and a training gives the same bytes either way.
"""

from __future__ import annotations

import fcntl
import json
import os
import pty
import re
import struct
import subprocess
import sys
import termios
import threading
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
TIMEOUT_S = 300

# tqdm redraws a bar at most every 0.1 s; these runs are faster than that, so the environment
# asks it to draw every update (explicit arguments of the bar, disable among them, still win)
_ENV = {k: v for k, v in os.environ.items() if not k.startswith("TQDM_")}
_ENV.update(PYTHONPATH=str(ROOT), TQDM_MININTERVAL="0", TQDM_MINITERS="1")


# -- running a process with stderr on a file, a pipe or a terminal ------------------------------
def _on_terminal(argv: list[str]) -> tuple[int, str, str]:
    """Run ``argv`` with stderr on a pseudo-terminal of 100 columns (stdout on a pipe).

    Returns
    -------
    (returncode, stdout, what the terminal received)
    """
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))  # a terminal has a size
    proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=slave, env=_ENV, cwd=ROOT)
    os.close(slave)  # the child (and its workers) hold the other end now
    shown = bytearray()

    def drain() -> None:  # read as it comes, or a full terminal buffer would block the child
        while True:
            try:
                chunk = os.read(master, 65536)
            except OSError:  # EIO: every holder of the other end has closed it
                return
            if not chunk:
                return
            shown.extend(chunk)

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    try:
        out, _ = proc.communicate(timeout=TIMEOUT_S)
    finally:
        reader.join(timeout=30)
        os.close(master)
    return proc.returncode, out.decode(), shown.decode(errors="replace")


def _off_terminal(argv: list[str], where: Path | None = None) -> tuple[int, str, str]:
    """Run ``argv`` with stderr on a pipe, or on the file ``where`` (as a log would be)."""
    if where is None:
        r = subprocess.run(argv, stdin=subprocess.DEVNULL, capture_output=True, env=_ENV, cwd=ROOT, timeout=TIMEOUT_S)
        return r.returncode, r.stdout.decode(), r.stderr.decode()
    with where.open("wb") as err:
        r = subprocess.run(
            argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=err, env=_ENV, cwd=ROOT, timeout=TIMEOUT_S
        )
    return r.returncode, r.stdout.decode(), where.read_text(encoding="utf-8")


def _screen(shown: str) -> list[str]:
    """The lines a terminal is left showing: each carriage return sends the cursor back to the
    start of its line, so later text overwrites earlier text (tqdm draws no other controls)."""
    lines, col = [""], 0
    for ch in shown:
        if ch == "\n":
            lines.append("")
            col = 0
        elif ch == "\r":
            col = 0
        else:
            line = lines[-1].ljust(col)
            lines[-1] = line[:col] + ch + line[col + 1 :]
            col += 1
    return [line.rstrip() for line in lines if line.strip()]


def _no_bar(err: str, label: str) -> None:
    """Nothing of a bar in ``err``: no carriage return, no escape, no label, no elapsed time."""
    for sign in ("\r", "\x1b", label, "[00:"):
        assert sign not in err, f"{sign!r} reached a stream that is not a terminal: {err!r}"


def _result(stdout: str) -> Any:
    """The JSON line a driver prints last."""
    return json.loads(stdout.strip().splitlines()[-1])


# -- nothing heavy at import ---------------------------------------------------------------------
def test_the_command_line_imports_neither_torch_nor_tqdm_before_a_command_runs() -> None:
    """``teleop-intent --help`` stays fast: the bars' module is imported where a bar is made."""
    code = "import json, sys; import evaluation.cli; print(json.dumps(sorted({'torch', 'tqdm'} & set(sys.modules))))"
    rc, out, err = _off_terminal([sys.executable, "-c", code])
    assert rc == 0, err
    assert _result(out) == []


# -- training --------------------------------------------------------------------------------
_TRAIN = """
import hashlib, json, sys
import numpy as np
import torch
from torch import nn
from models.training import TrainConfig, TrainData, train

rng = np.random.default_rng(0)
x, xv, w = rng.normal(size=(200, 4)), rng.normal(size=(50, 4)), rng.normal(size=(4, 1))
data = TrainData(x, np.tanh(x @ w), xv, np.tanh(xv @ w))
digest = hashlib.sha256()
schedules = {
    "probe-epochs": dict(epochs=6, batch_size=32),
    "probe-steps": dict(max_steps=40, eval_every=10, batch_size=32),
}
for label, kw in schedules.items():
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(4, 8), nn.ReLU(), nn.Dropout(0.2), nn.Linear(8, 1))
    res = train(net, data, TrainConfig(lr=1e-2, threads=1, progress=sys.argv[1] == "on", **kw), label=label)
    for v in net.state_dict().values():
        digest.update(v.numpy().tobytes())
    digest.update(repr((res.train_loss, res.val_loss)).encode())
print(json.dumps({"digest": digest.hexdigest()}))
"""


@pytest.fixture(scope="module")
def trainings(tmp_path_factory) -> dict[str, tuple[int, str, str]]:
    """The same two trainings (epoch mode, step mode) run three ways."""
    log = tmp_path_factory.mktemp("training") / "stderr.log"
    cmd = [sys.executable, "-c", _TRAIN]
    return {
        "log": _off_terminal([*cmd, "on"], log),
        "terminal": _on_terminal([*cmd, "on"]),
        "terminal, progress off": _on_terminal([*cmd, "off"]),
    }


def test_training_writes_nothing_to_a_log(trainings) -> None:
    rc, _out, err = trainings["log"]
    assert rc == 0, err
    assert err == ""


def test_training_shows_its_bar_on_a_terminal_and_wipes_it(trainings) -> None:
    rc, _out, shown = trainings["terminal"]
    assert rc == 0, shown
    # epoch mode: 6 epochs, then step mode: 40 steps, each with the latest losses
    assert "probe-epochs" in shown and "6/6" in shown and "epoch/s" in shown
    assert "probe-steps" in shown and "40/40" in shown and "step/s" in shown
    assert "loss " in shown and " val " in shown
    assert not any("probe" in line for line in _screen(shown)), _screen(shown)  # wiped when done


def test_progress_off_draws_nothing_even_on_a_terminal(trainings) -> None:
    rc, _out, shown = trainings["terminal, progress off"]
    assert rc == 0, shown
    assert shown == ""


def test_the_bar_leaves_the_training_bit_identical(trainings) -> None:
    digests = {how: _result(out)["digest"] for how, (_rc, out, _err) in trainings.items()}
    assert len(set(digests.values())) == 1, digests


# -- simulation --------------------------------------------------------------------------------
_WORLD = """[world]
task_sessions_per_object = 1
task_duration_s = 2.0
mapping_sessions = 1
mapping_duration_s = 2.0
[world.camera]
width = 320
height = 240
"""
FRAMES = 244  # 3 task sessions and 1 mapping session of 61 frames

# the real command line in a fresh process; it says last whether torch was imported
_CLI = """
import json, sys
import evaluation.ingest.bags as bags
bags._PROGRESS_EVERY_S = 0.0  # a line for every message, so that a small bag shows some
from evaluation.cli import main
rc = main(sys.argv[1:])
print(json.dumps({"rc": rc, "torch": "torch" in sys.modules}))
"""


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-c", _CLI, *args]


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("world") / "tiny.toml"
    path.write_text(_WORLD, encoding="utf-8")
    return path


def test_simulate_writes_nothing_to_a_pipe(world: Path, tmp_path: Path) -> None:
    # two workers: the frames they render are reported through a queue, never by themselves
    rc, out, err = _off_terminal(_cli("simulate", str(tmp_path / "ds"), "--config", str(world), "--workers", "2"))
    assert rc == 0, err
    assert err == ""
    assert _result(out) == {"rc": 0, "torch": False}  # no bar, so no models (and no torch) imported


@pytest.mark.parametrize("workers", ["1", "2"])
def test_simulate_shows_its_bar_on_a_terminal_and_wipes_it(world: Path, tmp_path: Path, workers: str) -> None:
    rc, out, shown = _on_terminal(_cli("simulate", str(tmp_path / "ds"), "--config", str(world), "--workers", workers))
    assert rc == 0, shown
    assert "simulate:" in shown and f"{FRAMES}/{FRAMES}" in shown and "frame/s" in shown
    counts = {int(n) for n in re.findall(rf"(\d+)/{FRAMES} ", shown)}
    assert counts & set(range(1, FRAMES)), counts  # it moved as the frames came, not only at the end
    assert not any("simulate" in line for line in _screen(shown)), _screen(shown)
    assert f"{FRAMES} frames" in out  # the command's own summary, on stdout as before


def test_simulate_quiet_draws_nothing_on_a_terminal(world: Path, tmp_path: Path) -> None:
    rc, out, shown = _on_terminal(
        _cli("simulate", str(tmp_path / "ds"), "--config", str(world), "--workers", "1", "--quiet")
    )
    assert rc == 0, shown
    assert shown == ""
    assert _result(out)["torch"] is False


_SIMULATE = """
import json, sys
from pathlib import Path
from evaluation.config import read_config
from evaluation.synthetic import simulate_dataset
kw = {"default": {}, "true": {"progress": True}}[sys.argv[2]]
simulate_dataset(read_config(Path(sys.argv[1])).world, seed=0, workers=1, **kw)
print(json.dumps({"torch": "torch" in sys.modules}))
"""


@pytest.mark.parametrize("arg", ["default", "true"])
def test_simulate_dataset_writes_nothing_to_a_log(world: Path, tmp_path: Path, arg: str) -> None:
    """The library call: a bar asked for (or the default) still stays off a file."""
    rc, out, err = _off_terminal([sys.executable, "-c", _SIMULATE, str(world), arg], tmp_path / "stderr.log")
    assert rc == 0, err
    _no_bar(err, "simulate")
    assert err == ""
    assert _result(out) == {"torch": False}


# -- reading a bag (info, import) ----------------------------------------------------------------
@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    """A ROS 1 bag of 40 ``std_msgs/Float64`` messages on ``/psi``, 30 Hz."""
    pytest.importorskip("rosbags")
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    f64 = ts.types["std_msgs/msg/Float64"]
    path = tmp_path_factory.mktemp("bag") / "probe.bag"
    with Writer(path) as w:
        conn = w.add_connection("/psi", f64.__msgtype__, typestore=ts)
        for k in range(40):
            w.write(conn, 10**12 + k * 33_333_333, ts.serialize_ros1(f64(data=0.01 * k), f64.__msgtype__))
    return path


def _reading(command: str, bag: Path, out: Path) -> list[str]:
    if command == "info":
        return _cli("info", str(bag), "--json")
    return _cli("import", str(bag), "--out", str(out), "--psi", "/psi", "--fps", "30")


@pytest.mark.parametrize("command", ["info", "import"])
def test_reading_a_bag_writes_no_bar_to_a_pipe(bag: Path, tmp_path: Path, command: str) -> None:
    rc, out, err = _off_terminal(_reading(command, bag, tmp_path / "s.npz"))
    assert rc == 0, err
    _no_bar(err, "reading")  # (import says its notes on stderr: those are not a bar)
    assert _result(out) == {"rc": 0, "torch": False}


@pytest.mark.parametrize("command", ["info", "import"])
def test_reading_a_bag_shows_its_progress_on_a_terminal(bag: Path, tmp_path: Path, command: str) -> None:
    rc, _out, shown = _on_terminal(_reading(command, bag, tmp_path / "s.npz"))
    assert rc == 0, shown
    assert "reading probe.bag: 40/40 messages [00:" in shown  # the importer's line, as the bar's text
    assert not any("reading" in line for line in _screen(shown)), _screen(shown)


def test_reading_a_bag_quiet_draws_nothing_on_a_terminal(bag: Path) -> None:
    rc, out, shown = _on_terminal([*_reading("info", bag, bag), "--quiet"])
    assert rc == 0, shown
    assert shown == ""
    assert json.loads(out.strip().rsplit("\n", 1)[0])["messages"] == 40  # the summary itself, unchanged
