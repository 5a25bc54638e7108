"""The command line: subcommands run, user errors exit 2 with one line naming the problem."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from evaluation import Session, save_dataset
from evaluation.cli import main


def test_info_on_a_dataset(tmp_path: Path, capsys) -> None:
    s = Session(t=np.arange(10) / 30, psi=np.zeros(10), psi_vis=np.r_[np.nan, np.zeros(9)], name="a")
    save_dataset([s], tmp_path / "ds", name="tiny")
    assert main(["info", str(tmp_path / "ds"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["name"] == "tiny" and out["sessions"][0]["vis_nan"] == 0.1


def test_user_error_is_one_line_and_exit_2(tmp_path: Path, capsys) -> None:
    (tmp_path / "dataset.json").write_text('{"fps": 30, "sessions": ["../x.npz"]}')
    assert main(["info", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "dataset.json" in err and "sessions[0]" in err and "leaves the dataset folder" in err


def test_fk_prints_fingertips(capsys) -> None:
    assert main(["fk", "--q", ",".join(["0.3"] * 16)]) == 0
    out = capsys.readouterr().out
    assert "thumb" in out and "index" in out
    assert main(["fk", "--q", "1,2"]) == 2


def test_python_dash_m_evaluation_is_the_same_command() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "evaluation", "--help"], capture_output=True, text=True, check=True
    )
    assert "teleop-intent" in r.stdout and "info" in r.stdout
