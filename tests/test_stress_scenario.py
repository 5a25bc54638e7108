"""The stress scenario of the synthetic world (``WorldConfig.scenario("stress")``, issue 14) and
the promise that the default world did not change when it came.

One quick stress dataset (3 objects × 2 sessions × 8 s at 60 fps) is made through the command
line and shared by the tests of this file; the statistics of the dropout process are checked on
a long draw of it alone (no rendering).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from evaluation import load_dataset
from evaluation.cli import main
from evaluation.synthetic import (
    STRESS_STYLE,
    CameraConfig,
    Scenario,
    WorldConfig,
    config_from_dict,
    config_to_dict,
    simulate_dataset,
)
from evaluation.synthetic.camera import draw_dropouts
from evaluation.synthetic.operator import intent_trajectory
from evaluation.synthetic.signals import burst_mask, dead_stop

#: Sum and sum of squares of every array of two sessions of
#: ``simulate_dataset(WorldConfig(), seed=0, quick=True, workers=1)``, and the count of NaN in it,
#: computed by the code before the stress scenario existed (commit 0104bb0). A session's seed is
#: its position in its kind, so the same two sessions come out of a world cut to them.
DEFAULT_FINGERPRINT: dict[str, tuple[float, float, int]] = {
    "cuboid_00.t": (964.0, 5152.044444444444, 0),
    "cuboid_00.psi": (80.5442029323643, 95.44861111007134, 0),
    "cuboid_00.q_dhg": (764.3871523953445, 508.65151881242326, 0),
    "cuboid_00.q_arh": (1255.6815369039523, 750.3213669627199, 0),
    "cuboid_00.psi_vis": (81.90709155311609, 94.49142089054497, 7),
    "mapping_00.t": (1505.0, 10050.055555555555, 0),
    "mapping_00.psi": (0.0, 0.0, 301),
    "mapping_00.q_dhg": (833.8367519445584, 507.431547358875, 0),
    "mapping_00.q_arh": (1292.9349093597634, 902.7301763901635, 0),
}


@pytest.fixture(scope="module")
def stress_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("stress") / "quick"
    args = ["simulate", str(out), "--scenario", "stress", "--quick", "--workers", "1"]
    assert main(args) == 0
    return out


@pytest.fixture(scope="module")
def stress(stress_dir: Path):
    return load_dataset(stress_dir)


def sudden_stops(psi: np.ndarray, fps: float) -> int:
    """Frames where |ψ̇| falls from above 100 °/s to below 20 °/s within two frames."""
    speed = np.degrees(np.abs(np.diff(psi))) * fps  # (N - 1,) deg/s between frames
    return int(np.sum((speed[:-2] > 100.0) & (speed[2:] < 20.0)))


def runs_of(mask: np.ndarray) -> np.ndarray:
    """Lengths of the runs of True in a boolean array."""
    edges = np.diff(np.r_[0, mask.astype(np.int8), 0])
    return np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)


# -- the default world ---------------------------------------------------------------------------
def test_the_default_world_is_unchanged() -> None:
    base = WorldConfig()
    assert WorldConfig.scenario("default") == base == WorldConfig.scenario(Scenario.DEFAULT)
    cut = dataclasses.replace(base, objects=base.objects[:1], task_sessions_per_object=1)
    ds = simulate_dataset(cut, seed=0, quick=True, workers=1, progress=False)
    got = {}
    for s in ds:
        for key in ("t", "psi", "q_dhg", "q_arh", "psi_vis"):
            a = getattr(s, key)
            if a is not None:
                got[f"{s.name}.{key}"] = (np.nansum(a), np.nansum(a * a), int(np.isnan(a).sum()))
    assert got.keys() == DEFAULT_FINGERPRINT.keys()
    for key, (total, squares, nans) in DEFAULT_FINGERPRINT.items():
        assert got[key][2] == nans, key
        assert got[key][0] == pytest.approx(total, rel=1e-12, abs=1e-12), key
        assert got[key][1] == pytest.approx(squares, rel=1e-12, abs=1e-12), key
    # and its abrupt stops: none (minimum-jerk arrivals, smoothed by the robot and the contacts)
    assert sudden_stops(ds[0].psi, ds.fps) == 0


# -- the named scenario and the command line ---------------------------------------------------
def test_the_command_writes_the_stress_world_and_says_so(stress_dir: Path, stress) -> None:
    manifest = json.loads((stress_dir / "dataset.json").read_text())
    assert manifest["name"] == "stress-quick" and manifest["fps"] == 60.0
    config = config_from_dict(WorldConfig, manifest["meta"]["config"])
    assert config == WorldConfig.scenario("stress").quick()
    assert config.camera.marker_error_fraction == 0.15 and config.camera.dropout_fraction == 0.10
    task = stress.where(kind="task")
    assert len(task) == 6 and {s.meta["style"] for s in task} == {"abrupt"}
    assert all(len(s) == 481 for s in task)  # 8 s at 60 fps


def test_every_scenario_is_offered_by_the_command(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["simulate", "--help"])
    text = capsys.readouterr().out
    assert all(s.value in text for s in Scenario)
    with pytest.raises(SystemExit):
        main(["simulate", "out", "--scenario", "calm"])


def test_a_scenario_and_a_world_table_are_not_both_taken(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = tmp_path / "w.toml"
    f.write_text("[world]\nfps = 60.0\n")
    out = tmp_path / "ds"
    assert main(["simulate", str(out), "--scenario", "stress", "--config", str(f)]) == 2
    assert "--scenario stress and the [world] table" in capsys.readouterr().err
    assert not out.exists()


def test_scenarios_round_trip_and_bad_settings_are_refused() -> None:
    stress = WorldConfig.scenario("stress")
    assert config_from_dict(WorldConfig, json.loads(json.dumps(config_to_dict(stress)))) == stress
    with pytest.raises(ValueError, match="default, stress"):
        WorldConfig.scenario("calm")
    for bad in (
        lambda: CameraConfig(marker_error_fraction=0.6),
        lambda: CameraConfig(marker_error_deg=(5.0, 3.0)),
        lambda: CameraConfig(dropout_fraction=1.0),
        lambda: CameraConfig(dropout_burst_max_s=0.0),
        lambda: dataclasses.replace(STRESS_STYLE, dead_stop_prob=1.5),
    ):
        with pytest.raises(ValueError):
            bad()


# -- what the stress world promises ------------------------------------------------------------
def test_the_marker_error_is_heavy_tailed(stress) -> None:
    err = np.concatenate([np.degrees(s.psi_vis - s.psi) for s in stress.where(kind="task")])
    err = err[np.isfinite(err)]  # deg
    share = stress.meta["config"]["camera"]["marker_error_fraction"]  # 0.15
    kurtosis = np.mean((err - err.mean()) ** 4) / np.var(err) ** 2
    assert kurtosis > 5.0  # a Gaussian's is 3; measured ~9
    # the gross errors are 3–10°: nearly all of them, and nothing else, lie beyond 3°
    assert np.mean(np.abs(err) > 3.0) == pytest.approx(share, abs=0.03)
    assert np.max(np.abs(err)) < 10.5
    core = err[np.abs(err) < 2.0]
    assert np.std(core) < 0.4  # the frames' own reading stays fine


def test_dropouts_come_in_bursts_of_the_configured_length() -> None:
    cam = WorldConfig.scenario("stress").camera
    fps = 60.0
    lost = draw_dropouts(cam, 600_000, fps, np.random.default_rng(3))
    runs = runs_of(lost)
    r = 1.0 / (cam.dropout_burst_s * fps)  # leaves the bad state with r a frame
    cap = int(round(cam.dropout_burst_max_s * fps))  # 30 frames
    mean_capped = (1.0 - (1.0 - r) ** cap) / r  # E[min(Geometric(r), cap)] = 11.1 frames
    assert runs.mean() == pytest.approx(mean_capped, rel=0.04)
    assert runs.max() == cap  # reached, never passed: the bursts are cut, never merged
    assert lost.mean() == pytest.approx(cam.dropout_fraction, abs=0.01)
    # bursts, not independent losses: a lost frame is mostly followed by another
    assert np.mean(lost[1:][lost[:-1]]) == pytest.approx(1.0 - 1.0 / mean_capped, abs=0.02)
    assert not burst_mask(100, 0.0, 5.0, 10, np.random.default_rng(0)).any()


def test_the_dataset_loses_the_marker_only_in_those_bursts(stress) -> None:
    cap = int(round(0.5 * stress.fps))
    runs = []
    for s in stress.where(kind="task"):
        assert s.meta["no_detection_fraction"] == s.meta["glare_fraction"] > 0
        runs.extend(runs_of(~np.isfinite(s.psi_vis)))
    assert max(runs) <= cap and np.mean(runs) > 4.0  # independent losses would average ~1


def test_moves_stop_dead(stress) -> None:
    # in the data: ψ's speed falls from > 100 °/s to < 20 °/s within two frames, in every session
    counts = [sudden_stops(s.psi, stress.fps) for s in stress.where(kind="task")]
    assert min(counts) >= 1 and sum(counts) >= 10
    # in the intent: at the end of each dead-stop move, ψ* stops from full speed in one step
    cfg = WorldConfig.scenario("stress").operator
    it = intent_trajectory(cfg, STRESS_STYLE, 60.0, 240.0, np.random.default_rng(1))
    speed = np.degrees(np.abs(np.diff(it.psi))) * 240.0  # (n - 1,) deg/s
    ends = np.searchsorted(it.t, it.goals[it.abrupt, 1])  # first sample at or after the stop
    ends = ends[(ends > 2) & (ends < len(speed) - 2)]
    assert len(ends) >= 15
    before, after = speed[ends - 2], speed[ends + 1]  # deg/s, 8 ms before and 4 ms after
    assert np.median(before) > 100.0 and np.median(after) < 10.0  # what is left is tremor
    assert np.all(after < 0.5 * before)


def test_the_dead_stop_profile() -> None:
    ramp = 0.6
    tau = np.linspace(0.0, 1.0, 100_001)
    s = dead_stop(tau, ramp)
    v = np.gradient(s, tau)
    assert s[0] == 0.0 and s[-1] == pytest.approx(1.0, abs=1e-12)
    assert v[1] == pytest.approx(0.0, abs=1e-6)  # starts from rest, smoothly
    assert np.all(np.diff(s) >= 0)
    assert v[-2] == pytest.approx(1.0 / (1.0 - ramp / 2.0), rel=1e-4)  # full speed at the goal
    assert dead_stop([1.5], ramp)[0] == 1.0  # and stopped after it
    # the speed is continuous where the ramp ends (it reaches its peak there and holds it)
    i = int(ramp * 100_000)
    assert v[i - 1] == pytest.approx(v[i + 1], rel=1e-3)
    with pytest.raises(ValueError):
        dead_stop(tau, 0.0)
    assert not math.isnan(float(dead_stop([0.3], 1.0)[0]))
