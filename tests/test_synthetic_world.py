"""The synthetic world: determinism, the dataset it writes, and the properties its model promises.

One quick dataset (3 objects × 2 sessions × 8 s, one mapping session, a 480×360 camera) is made
through the command line and shared by the tests of this file.
"""

from __future__ import annotations

import dataclasses
import json
import math
import zipfile
from pathlib import Path

import numpy as np
import pytest

from evaluation import load_dataset
from evaluation.cli import main
from evaluation.synthetic import (
    GENERATOR,
    LinkConfig,
    ObjectConfig,
    OperatorStyle,
    StyleConfig,
    World,
    WorldConfig,
    config_from_dict,
    simulate_dataset,
)
from evaluation.synthetic.config import CameraConfig, GloveConfig, OperatorConfig
from evaluation.synthetic.operator import intent_trajectory
from evaluation.synthetic.robot import arrived_index
from evaluation.synthetic.signals import first_order_lag, min_jerk, ou_process
from kinematics import FKAngleEstimator


@pytest.fixture(scope="module")
def quick_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("world") / "quick"
    assert main(["simulate", str(out), "--quick", "--seed", "7", "--workers", "1"]) == 0
    return out


@pytest.fixture(scope="module")
def quick(quick_dir: Path):
    return load_dataset(quick_dir)


def tiny(**kw) -> WorldConfig:
    """One object, one 3 s session, one 3 s mapping session, a 320×240 camera."""
    base = WorldConfig()
    return dataclasses.replace(
        base, objects=base.objects[:1], task_sessions_per_object=1, task_duration_s=3.0,
        mapping_sessions=1, mapping_duration_s=3.0, camera=base.camera.scaled(0.5), **kw,
    )


def npz_members(folder: Path) -> dict[str, bytes]:
    """The raw bytes of every array (.npy member) of every session file."""
    out = {}
    for f in sorted(folder.glob("*.npz")):
        with zipfile.ZipFile(f) as z:
            for name in sorted(z.namelist()):
                out[f"{f.name}/{name}"] = z.read(name)
    return out


# -- determinism ---------------------------------------------------------------------------------
def test_same_seed_gives_identical_bytes_whatever_the_worker_count(
    quick_dir: Path, tmp_path: Path
) -> None:
    again = tmp_path / "again"
    simulate_dataset(seed=7, out=again, quick=True, workers=2, progress=False)
    assert (quick_dir / "dataset.json").read_bytes() == (again / "dataset.json").read_bytes()
    a, b = npz_members(quick_dir), npz_members(again)
    assert a.keys() == b.keys() and len(a) > 0
    for key in a:
        assert a[key] == b[key], key
    for f in sorted(quick_dir.glob("*.npz")):
        with zipfile.ZipFile(f) as z:  # recent numpy writes fixed zip times: whole files match
            fixed_times = all(i.date_time == (1980, 1, 1, 0, 0, 0) for i in z.infolist())
        if fixed_times:
            assert f.read_bytes() == (again / f.name).read_bytes(), f.name


def test_different_seeds_give_different_data() -> None:
    d0 = simulate_dataset(tiny(), seed=0, workers=1, progress=False)
    d1 = simulate_dataset(tiny(), seed=1, workers=1, progress=False)
    for s0, s1 in zip(d0, d1):
        assert s0.name == s1.name
        assert not np.array_equal(s0.q_dhg, s1.q_dhg)
        assert not np.array_equal(s0.q_arh, s1.q_arh)
    assert not np.allclose(d0[0].psi, d1[0].psi)
    assert d0[0].meta["delay_ms"] != d1[0].meta["delay_ms"]


# -- the dataset -----------------------------------------------------------------------------------
def test_the_dataset_has_the_promised_shape_and_facts(quick, quick_dir: Path) -> None:
    manifest = json.loads((quick_dir / "dataset.json").read_text())
    assert manifest["meta"]["generator"] == GENERATOR and manifest["meta"]["seed"] == 7
    # the config in dataset.json is the whole world, and makes it again
    assert config_from_dict(WorldConfig, manifest["meta"]["config"]) == WorldConfig().quick()
    task, mapping = quick.where(kind="task"), quick.where(kind="mapping")
    assert len(task) == 6 and len(mapping) == 1
    assert sorted({s.object for s in task}) == ["cuboid", "cylinder", "sphere"]
    assert quick.fps == 30.0
    for s in task:
        assert len(s) == 241 and s.q_dhg.shape == (241, 11) and s.q_arh.shape == (241, 16)
        np.testing.assert_allclose(np.diff(s.t), 1 / 30)
        assert np.all(np.isfinite(s.psi))
        assert 76.0 <= s.meta["delay_ms"] <= 100.0
        assert s.meta["style"] in {st.value for st in OperatorStyle}
        missing = np.mean(np.isnan(s.psi_vis))
        assert s.meta["no_detection_fraction"] == pytest.approx(missing, abs=1e-4)
        assert s.meta["object"] == s.object
    m = mapping[0]
    assert np.all(np.isnan(m.psi)) and m.psi_vis is None and m.q_dhg.shape[1] == 11
    # the robot stays within its joint limits, the glove within its stops
    world = World(WorldConfig())
    for s in quick:
        assert np.all(s.q_arh >= world.allegro.lower) and np.all(s.q_arh <= world.allegro.upper)
        assert np.all(s.q_dhg >= world.hand.lower) and np.all(s.q_dhg <= world.hand.upper)


def test_glove_pca_has_its_knee_at_the_sixth_component(quick) -> None:
    g = np.concatenate([s.q_dhg for s in quick.where(kind="task")])
    g = g - g.mean(axis=0)
    var = np.linalg.svd(g, compute_uv=False) ** 2
    frac = var / var.sum()
    cum = np.cumsum(frac)
    knee = int(np.argmax(frac[:-1] / frac[1:])) + 1  # the largest drop between components
    assert knee == 6, frac.round(4)
    assert 0.965 <= cum[5] <= 0.995, cum.round(4)
    assert cum[4] < 0.96  # five are not enough


def test_psi_vis_on_clean_frames_is_within_half_a_degree(quick) -> None:
    errs = []
    for s in quick.where(kind="task"):
        speed = np.abs(np.gradient(s.psi, s.t))
        ok = np.isfinite(s.psi_vis) & (speed < 0.2)
        errs.append(np.degrees(s.psi_vis[ok] - s.psi[ok]))
    e = np.concatenate(errs)
    assert e.size > 300
    assert np.mean(np.abs(e)) < 0.5 and np.median(np.abs(e)) < 0.3


def test_psi_comes_from_the_fingertips_but_fk_is_not_perfect(quick) -> None:
    task = quick.where(kind="task")
    train = [s.slice(0, 200) for s in task]
    est = FKAngleEstimator().fit(
        np.concatenate([s.q_arh for s in train]),
        np.concatenate([s.psi for s in train]),
        np.concatenate([[s.object] * len(s) for s in train]),
    )
    residual = np.concatenate([np.degrees(est.predict(s.q_arh, s.object) - s.psi) for s in task])
    rmse = float(np.sqrt(np.mean(residual**2)))
    assert 0.2 < rmse < 6.0, rmse  # good, not perfect: slip, compliance, calibration offsets
    psi = np.degrees(np.concatenate([s.psi for s in task]))
    assert psi.min() > -90 and psi.max() < 90 and psi.max() - psi.min() > 60
    # no jumps: at most ~5 rad/s between frames (a brisk operator's fastest moves)
    assert max(np.max(np.abs(np.diff(np.degrees(s.psi)))) for s in task) < 10.0


def test_the_robot_follows_the_glove_after_the_link_delay(quick) -> None:
    world = World(WorldConfig())
    for s in quick.where(kind="task")[:3]:
        command = world.truth(s.q_dhg)  # what the glove asked for at each frame
        # the lag that best aligns command and robot, in frames: the delay plus the joints' lag
        errs = [np.mean((command[: len(s) - k] - s.q_arh[k:]) ** 2) for k in range(8)]
        expected = (s.meta["delay_ms"] / 1000 + WorldConfig().robot.time_constant_s) * 30
        assert abs(int(np.argmin(errs)) - expected) <= 1.0, (errs, expected)


def test_mapping_pairs_have_the_stated_noise_floor() -> None:
    # mapping sessions have no camera: two of 60 s cost next to nothing
    cfg = dataclasses.replace(WorldConfig(), task_sessions_per_object=0, mapping_sessions=2)
    train, test = simulate_dataset(cfg, seed=4, workers=1, progress=False)
    world = World(cfg)
    floor = np.sqrt(np.mean((world.truth(test.q_dhg) - test.q_arh) ** 2))
    assert 0.075 < floor < 0.095  # the inconsistency of 0.085 rad, a little clipped at the limits
    X = np.c_[train.q_dhg, np.ones(len(train))]
    W, *_ = np.linalg.lstsq(X, train.q_arh, rcond=None)
    ridge = np.sqrt(np.mean((np.c_[test.q_dhg, np.ones(len(test))] @ W - test.q_arh) ** 2))
    assert floor * 1.1 < ridge < 0.2  # the map is nonlinear: a linear one stays above the floor


def test_progress_callback_sees_every_frame() -> None:
    seen = []
    ds = simulate_dataset(
        tiny(), seed=3, workers=1, progress=lambda done, total: seen.append((done, total))
    )
    total = sum(len(s) for s in ds)
    assert seen[-1] == (total, total)
    assert all(b == total for _, b in seen) and [a for a, _ in seen] == sorted(a for a, _ in seen)


# -- components --------------------------------------------------------------------------------
def test_intent_is_move_and_wait_within_range_with_tremor() -> None:
    cfg = OperatorConfig()
    style = cfg.styles[1]
    it = intent_trajectory(cfg, style, 60.0, 240.0, np.random.default_rng(0))
    reach = cfg.goal_range_deg * style.range_scale
    widest = reach * (1 + 3 * style.overshoot_frac) + 2 * cfg.correction_deg
    assert np.all(np.abs(np.degrees(it.goals[:, 2])) <= widest)
    slow = np.convolve(it.psi, np.ones(48) / 48, mode="same")  # 0.2 s average: without the tremor
    speed = np.abs(np.gradient(slow, it.t))[48:-48]
    assert np.mean(speed < 0.1) > 0.3  # a good part of the time is spent waiting
    assert np.percentile(speed, 99) > 1.0  # and the moves are brisk
    # tremor: the spectrum above 5 Hz peaks at the session's tremor frequency, in 8-12 Hz
    x = it.psi - np.convolve(it.psi, np.ones(25) / 25, mode="same")
    f = np.fft.rfftfreq(len(x), 1 / 240)
    p = np.abs(np.fft.rfft(x * np.hanning(len(x)))) ** 2
    band = f > 5
    peak = f[band][np.argmax(p[band])]
    assert 7.5 <= peak <= 12.5 and abs(peak - it.tremor_hz) < 1.5


def test_signals_are_exact() -> None:
    assert min_jerk([0.0, 0.5, 1.0]).tolist() == [0.0, 0.5, 1.0]
    u = np.r_[np.zeros(5), np.ones(400)]
    y = first_order_lag(u, 0.01, 0.1)
    assert y[0] == 0.0 and y[-1] == pytest.approx(1.0, abs=1e-12)
    # one time constant after the step, exact for a zero-order hold
    assert y[5 + 10] == pytest.approx(1 - math.exp(-1.1), rel=1e-9)
    x = ou_process(200_000, 0.01, 0.5, 2.0, np.random.default_rng(0))[:, 0]
    assert x.std() == pytest.approx(2.0, rel=0.05)
    assert np.corrcoef(x[:-50], x[50:])[0, 1] == pytest.approx(math.exp(-1.0), abs=0.05)


def test_the_robot_keeps_the_newest_packet_that_has_arrived() -> None:
    t = np.arange(6) * 0.01
    delay = np.array([0.025, 0.04, 0.005, 0.02, 0.02, 0.02])  # packet 2 overtakes packet 1
    idx = arrived_index(t, delay)
    # arrivals: p0 .025, p1 .05, p2 .025, p3 .05, p4 .06, p5 .07
    assert idx.tolist() == [0, 0, 0, 2, 2, 3]


@pytest.mark.parametrize(
    "make",
    [
        lambda: LinkConfig(delay_ms=(100.0, 76.0)),
        lambda: CameraConfig(width=10),
        lambda: CameraConfig(hand_marker_id=1, object_marker_id=1),
        lambda: GloveConfig(task_synergy_std=(0.1,)),
        lambda: StyleConfig(OperatorStyle.BRISK, 1.0, 2.0, 0.1, 0.1, 0.1, 0.1, 1.0),
        lambda: ObjectConfig("cube 2", "cuboid", 0.05, 0.9, 0.6, 0.0, 0.2, 2.0, 0.03),
        lambda: WorldConfig(fps=30.0, sim_rate_hz=100.0),
        lambda: WorldConfig(task_sessions_per_object=0, mapping_sessions=0),
    ],
)
def test_bad_configs_are_refused(make) -> None:
    with pytest.raises(ValueError):
        make()


def test_quick_config_round_trips_through_json() -> None:
    cfg = WorldConfig().quick()
    from evaluation.synthetic import config_to_dict

    assert config_from_dict(WorldConfig, json.loads(json.dumps(config_to_dict(cfg)))) == cfg
    with pytest.raises(ValueError, match="unknown field"):
        config_from_dict(WorldConfig, {**config_to_dict(cfg), "colour": "blue"})
