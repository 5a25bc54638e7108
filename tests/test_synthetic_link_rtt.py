"""The synthetic world's link with ``LinkConfig.rtt``: packet delays from an RTT model or trace.

What this file proves:

* with ``rtt`` an RTT model string, the pooled packet delays of a simulated quick world follow
  the model: their quantiles 0.5 and 0.9 lie within a distribution-free band around
  ``RTTModel.quantile`` derived from the number of independent model samples, and the share of
  spikes is the model's; each session gets its own series, and its metadata (median, p95, max,
  the rtt string) are those of its packet delays;
* with ``rtt`` a trace file written here, every packet delay is a value of the trace — the very
  delays the robot is driven by — (a constant 120 ms trace: exactly 0.120 s; a two-level trace:
  both levels, half the time each) and ``meta["delay_ms"]`` is their median;
* the default world (``rtt == ""``) draws exactly what it drew before the field existed (a
  uniform delay, then the OU jitter, nothing more), its metadata have the same keys as before
  and no ``link_rtt``, and ``delay_ms`` is the uniform draw of the session's link stream;
* a bad model string is refused when the config is made, a missing or bad trace file when the
  world is simulated (before any worker starts, and before ``teleop-intent simulate`` writes
  anything), each with a one-line message naming the problem or the file;
* the same seed gives the same delays, another seed others;
* ``[world.link] rtt = ...`` in a configuration file sets it (and a bad one is a ConfigError);
* ``import evaluation.synthetic`` (and an ``rtt`` model) imports no torch.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

import evaluation.synthetic.world as world_module
from evaluation.config import ConfigError, read_config
from evaluation.dataset import Dataset
from evaluation.delay import RTTModel, TraceError
from evaluation.synthetic import (
    LinkConfig,
    SessionKind,
    WorkerStartError,
    WorldConfig,
    config_from_dict,
    config_to_dict,
    simulate_dataset,
)
from evaluation.synthetic.robot import draw_link
from evaluation.synthetic.signals import ou_process
from evaluation.synthetic.world import session_seeds, session_specs

#: A model without time correlation (rho 0, independent spikes: ``burst`` defaults to
#: ``p_spike``), one sample per 50 ms held over 12 packets at 240 Hz: its samples are
#: independent, so a session of 8 s has 161 of them. The spike threshold is 3 × 80 = 240 ms.
MODEL = "lognormal:shift=40,median=80,sigma=0.3,p_spike=0.05,spike_median=400,step=0.05"
STEP_S = 0.05
P_SPIKE = 0.05
SPIKE_MS = 240.0

#: The keys of a task session's metadata in the default world, in order, as they were before
#: ``LinkConfig.rtt`` existed.
DEFAULT_TASK_KEYS = [
    "kind", "object", "shape", "style", "delay_ms", "delay_jitter_ms", "calibration_offset_deg",
    "no_detection_fraction", "occluded_fraction", "glare_fraction", "marker_error_fraction",
    "slip_deg_max", "tremor_hz", "goals", "duration_s",
]  # fmt: skip
LINK_KEYS = ("delay_p95_ms", "delay_max_ms", "link_rtt")


def tiny(rtt: str = "") -> WorldConfig:
    """One object, two 3 s task sessions, no mapping session, a 320×240 camera."""
    base = WorldConfig()
    return dataclasses.replace(
        base,
        objects=base.objects[:1],
        task_sessions_per_object=2,
        task_duration_s=3.0,
        mapping_sessions=0,
        camera=base.camera.scaled(0.5),
        link=LinkConfig(rtt=rtt),
    )


def simulate_capturing(
    config: WorldConfig, seed: int
) -> tuple[Dataset, list[NDArray[np.float64]], list[NDArray[np.float64]]]:
    """Simulate in this process (``workers=1``), keeping each task session's packet delays as
    ``draw_link`` drew them and as ``robot_response`` was given them."""
    drawn: list[NDArray[np.float64]] = []
    driven: list[NDArray[np.float64]] = []
    real_draw, real_robot = world_module.draw_link, world_module.robot_response

    def draw(*args, **kwargs):
        link = real_draw(*args, **kwargs)
        drawn.append(np.array(link.packet_delay_s))
        return link

    def robot(cfg, command, t, packet_delay_s, *args, **kwargs):
        driven.append(np.array(packet_delay_s))
        return real_robot(cfg, command, t, packet_delay_s, *args, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(world_module, "draw_link", draw)
        mp.setattr(world_module, "robot_response", robot)
        ds = simulate_dataset(config, seed=seed, workers=1, progress=False)
    return ds, drawn, driven


def task_sessions(ds: Dataset) -> list:
    return [s for s in ds if s.meta["kind"] == SessionKind.TASK.value]


def write_trace(path: Path, t: NDArray[np.float64], rtt_ms: NDArray[np.float64]) -> Path:
    lines = ["t,rtt_ms", *(f"{a:.3f},{b:g}" for a, b in zip(t, rtt_ms))]
    path.write_text("\n".join(lines) + "\n")
    return path


# -- an RTT model ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def model_world():
    cfg = dataclasses.replace(WorldConfig().quick(), link=LinkConfig(rtt=MODEL))
    return simulate_capturing(cfg, seed=3)


def test_packet_delays_of_a_model_follow_the_model(model_world) -> None:
    ds, drawn, driven = model_world
    tasks = task_sessions(ds)
    assert len(drawn) == len(tasks) == 6
    model = RTTModel.from_string(MODEL)
    # independent model samples: one per STEP_S from each session's first packet to its last
    n_samples = sum(math.floor((d.size - 1) / 240.0 / STEP_S + 1e-9) + 1 for d in drawn)
    assert n_samples == 6 * 161
    pooled_ms = np.concatenate(drawn) * 1000.0
    for q in (0.5, 0.9):
        # the empirical q-quantile of n iid values falls below Q(q − δ) only if at least n·q of
        # them do, a Binomial(n, q − δ) count: with δ = 4·√(q(1 − q)/n) that is a 4σ excursion
        # (each sample is held over 12 packets, which weights them alike)
        delta = 4.0 * math.sqrt(q * (1.0 - q) / n_samples)
        lo, hi = model.quantile([q - delta, q + delta])
        got = float(np.quantile(pooled_ms, q))
        assert lo <= got <= hi, (q, lo, got, hi)
    # the spikes pass through: their share is the model's, within 4σ of a binomial share
    share = float(np.mean(pooled_ms > SPIKE_MS))
    assert abs(share - P_SPIKE) <= 4.0 * math.sqrt(P_SPIKE * (1.0 - P_SPIKE) / n_samples), share
    # the robot is driven by these delays
    assert all(np.array_equal(a, b) for a, b in zip(drawn, driven))


def test_each_session_of_a_model_world_has_its_own_series(model_world) -> None:
    _, drawn, _ = model_world
    for a, b in itertools.combinations(drawn, 2):
        assert not np.array_equal(a, b)
        assert np.mean(a == b) < 0.2  # not the same series either, just shifted or cut


def test_a_model_world_says_its_link_in_the_metadata(model_world) -> None:
    ds, drawn, _ = model_world
    for s, d in zip(task_sessions(ds), drawn):
        ms = d * 1000.0
        assert s.meta["link_rtt"] == MODEL
        assert s.meta["delay_ms"] == round(float(np.median(ms)), 3)
        assert s.meta["delay_p95_ms"] == round(float(np.percentile(ms, 95)), 3)
        assert s.meta["delay_max_ms"] == round(float(np.max(ms)), 3)
        assert s.meta["delay_ms"] <= s.meta["delay_p95_ms"] <= s.meta["delay_max_ms"]
        assert list(s.meta)[:9] == DEFAULT_TASK_KEYS[:6] + list(LINK_KEYS)
    mapping = [s for s in ds if s.meta["kind"] == SessionKind.MAPPING.value]
    assert mapping and all(not set(LINK_KEYS) & set(s.meta) for s in mapping)  # no link there


# -- an RTT trace ----------------------------------------------------------------------------------
def test_a_constant_trace_gives_exactly_its_delay(tmp_path: Path) -> None:
    t = np.arange(50) * 0.1
    trace = write_trace(tmp_path / "constant.csv", t, np.full(t.size, 120.0))
    ds, drawn, driven = simulate_capturing(tiny(str(trace)), seed=0)
    assert len(drawn) == 2
    for s, d, r in zip(task_sessions(ds), drawn, driven):
        assert d.size == 3 * 240 + 1
        assert np.all(d == 0.120) and np.all(r == 0.120)  # what the robot meets too
        assert s.meta["delay_ms"] == 120.0
        assert s.meta["delay_p95_ms"] == 120.0 and s.meta["delay_max_ms"] == 120.0
        assert s.meta["delay_jitter_ms"] == 0.0
        assert s.meta["link_rtt"] == str(trace)


def test_a_two_level_trace_gives_its_values_half_the_time_each(tmp_path: Path) -> None:
    # 60 ms for 0.5 s, then 180 ms for 0.5 s: period 1 s (span 0.9 s + one step of 0.1 s)
    t = np.arange(10) * 0.1
    rtt = np.where(t < 0.45, 60.0, 180.0)
    trace = write_trace(tmp_path / "two_levels.csv", t, rtt)
    levels = {60.0 / 1000.0, 180.0 / 1000.0}
    ds, drawn, driven = simulate_capturing(tiny(str(trace)), seed=1)
    for s, d, r in zip(task_sessions(ds), drawn, driven):
        assert set(np.unique(d).tolist()) == levels  # every delay a value of the trace, both met
        assert np.array_equal(d, r)
        # 3 s at 240 Hz cover three whole periods (360 packets at each level) plus one packet
        assert abs(int(np.sum(d == 0.18)) - 360.5) <= 2.5
        assert s.meta["delay_ms"] == round(float(np.median(d)) * 1000.0, 3)
        assert s.meta["delay_ms"] in (60.0, 120.0, 180.0)
        assert s.meta["delay_p95_ms"] == 180.0 and s.meta["delay_max_ms"] == 180.0
    # cycled from a random offset per session: the two sessions start at different phases
    assert not np.array_equal(drawn[0], drawn[1])


# -- the default world -----------------------------------------------------------------------------
def test_the_default_link_draws_what_it_drew_before() -> None:
    n, dt = 500, 1.0 / 240.0
    a, b = np.random.default_rng(42), np.random.default_rng(42)
    link = draw_link(LinkConfig(), n, dt, a)
    d = float(b.uniform(76.0, 100.0)) / 1000.0  # the draws of the link before rtt existed
    jitter = ou_process(n, dt, 0.3, 0.004, b)[:, 0]
    assert link.delay_s == d
    assert np.array_equal(link.packet_delay_s, np.maximum(d + jitter, 1e-3))
    assert a.random() == b.random()  # and nothing more: the streams are where they were


def test_the_default_world_metadata_are_unchanged() -> None:
    cfg = tiny()
    ds = simulate_dataset(cfg, seed=0, workers=1, progress=False)
    seeds = session_seeds(0, session_specs(cfg))
    for s, seed in zip(task_sessions(ds), seeds):
        assert list(s.meta) == DEFAULT_TASK_KEYS  # no link_rtt, no delay_p95_ms, no delay_max_ms
        # the session's link stream is its 4th of 9 (world.py); its first draw is the delay
        r_link = np.random.default_rng(seed.spawn(9)[3])
        assert s.meta["delay_ms"] == round(float(r_link.uniform(76.0, 100.0)), 3)
        assert 76.0 <= s.meta["delay_ms"] <= 100.0
        assert 0.0 < s.meta["delay_jitter_ms"] < 12.0  # 4 ms OU jitter, seen over 3 s
    assert config_to_dict(cfg)["link"]["rtt"] == ""


# -- bad values ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("rtt", "needles"),
    [
        ("lognormal:median=80", ["rtt", "needs sigma"]),
        ("lognormal:median=80,sigma=0.3,bogus=1", ["rtt", "unknown key 'bogus'"]),
        ("lognormal:median=80,sigma=9", ["rtt", "sigma", "(0, 5]"]),
        ("lognormal:median=80,sigma=x", ["rtt", "sigma", "not a number"]),
        ("lognormal", ["rtt", "must start with 'lognormal:'"]),
        ("   ", ["rtt must be", "path of an RTT trace file"]),
        (3, ["rtt must be a string"]),
    ],
)
def test_a_bad_rtt_is_refused_when_the_config_is_made(rtt, needles: list[str]) -> None:
    with pytest.raises(ValueError) as info:
        LinkConfig(rtt=rtt)
    msg = str(info.value)
    assert "\n" not in msg
    for n in needles:
        assert n in msg, (n, msg)


def test_a_missing_trace_file_is_said_before_any_worker_starts(tmp_path: Path) -> None:
    missing = tmp_path / "no_such_trace.csv"
    cfg = tiny(str(missing))  # a path is not read when the config is made
    with pytest.raises(TraceError) as info:
        simulate_dataset(cfg, seed=0, workers=2, progress=False)
    assert not isinstance(info.value, WorkerStartError)
    msg = str(info.value)
    assert str(missing) in msg and "cannot read the file" in msg and "\n" not in msg
    with pytest.raises(TraceError, match="no_such_trace.csv"):
        draw_link(cfg.link, 10, 1.0 / 240.0, np.random.default_rng(0))


def test_a_bad_trace_file_names_the_file_and_the_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad_trace.csv"
    bad.write_text("t,rtt_ms\n0.0,80\n0.1,-5\n0.2,90\n")  # line 3: a negative RTT
    with pytest.raises(TraceError) as info:
        simulate_dataset(tiny(str(bad)), seed=0, workers=1, progress=False)
    msg = str(info.value)
    assert msg.startswith(f"{bad}: line 3: ") and "negative" in msg and "\n" not in msg


def test_the_command_line_says_a_missing_trace_in_one_line(tmp_path: Path, capsys) -> None:
    from evaluation.cli import main

    missing = tmp_path / "gone.csv"
    f = tmp_path / "c.toml"
    f.write_text(f"[world.link]\nrtt = '{missing}'\n")
    assert main(["simulate", str(tmp_path / "out"), "--quick", "--config", str(f)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"teleop-intent: error: {missing}: cannot read the file (") and "\n" not in err
    assert not (tmp_path / "out").exists()


# -- seeds -----------------------------------------------------------------------------------------
def test_the_same_seed_gives_the_same_delays_another_seed_others() -> None:
    cfg = tiny(MODEL)
    ds_a, a, _ = simulate_capturing(cfg, seed=5)
    ds_b, b, _ = simulate_capturing(cfg, seed=5)
    ds_c, c, _ = simulate_capturing(cfg, seed=6)
    assert len(a) == len(b) == len(c) == 2
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert [s.meta for s in ds_a] == [s.meta for s in ds_b]
    assert all(not np.array_equal(x, z) for x, z in zip(a, c))
    assert [s.meta["delay_max_ms"] for s in ds_a] != [s.meta["delay_max_ms"] for s in ds_c]


# -- configuration files ---------------------------------------------------------------------------
def test_a_config_file_sets_the_link_rtt(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text(f'[world.link]\nrtt = "{MODEL}"\n')
    world = read_config(f).world
    assert world.link == LinkConfig(rtt=MODEL)  # the rest of the link kept at its defaults
    assert world.link.rtt_is_model
    assert dataclasses.replace(world, link=LinkConfig()) == WorldConfig()
    again = config_from_dict(WorldConfig, config_to_dict(world))  # as dataset.json keeps it
    assert again == world and again.link.rtt == MODEL

    trace = tmp_path / "trace.csv"  # a trace path need not exist until the world is simulated
    f.write_text(f"[world.link]\nrtt = '{trace}'\n")
    link = read_config(f).world.link
    assert link.rtt == str(trace) and not link.rtt_is_model

    f.write_text('[world.link]\nrtt = "lognormal:median=80"\n')
    with pytest.raises(ConfigError) as info:
        read_config(f)
    msg = str(info.value)
    assert msg.startswith(f"{f}: [world].link: ") and "needs sigma" in msg
    f.write_text("[world.link]\nrtt = 80\n")
    with pytest.raises(ConfigError, match=r"\[world\]\.link\.rtt: must be a string"):
        read_config(f)


def test_the_synthetic_world_imports_no_torch() -> None:
    code = (
        "import sys\n"
        "import evaluation.synthetic as s\n"
        f"s.LinkConfig(rtt={MODEL!r})\n"
        "assert 'torch' not in sys.modules, 'torch imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).resolve().parents[1])
