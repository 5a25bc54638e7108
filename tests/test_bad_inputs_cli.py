"""Bad input through the command line and the configuration reader: every user error is exit
code 2 and one line naming the file, field or option (a traceback only with --debug); a TOML
configuration file is checked key by key; fuzzed configuration files only ever raise
ConfigError."""

from __future__ import annotations

import string
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from evaluation.cli import main
from evaluation.config import MAX_CONFIG_BYTES, ConfigError, read_config
from evaluation.runner import RunConfig
from evaluation.synthetic import WorldConfig


def _one_line_error(capsys, *needles: str) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("teleop-intent: error: "), err
    for n in needles:
        assert n in err, (n, err)
    return err


# -- configuration files -----------------------------------------------------------------------
def test_a_valid_file_sets_run_and_world_fields(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text(
        '[run]\npreset = "quick"\nlookaheads = [3, 1]\nmcs_size = 0.1\n'
        "[world]\ntask_duration_s = 12\n[world.camera]\nnoise_std = 4\n"
    )
    cfg = read_config(f)
    assert cfg.run == {"preset": "quick", "lookaheads": (1, 3), "mcs_size": 0.1}
    assert RunConfig(**cfg.run).lookaheads == (1, 3)
    assert cfg.world.task_duration_s == 12.0 and isinstance(cfg.world.task_duration_s, float)
    assert cfg.world.camera.noise_std == 4.0
    assert cfg.world.camera.width == WorldConfig().camera.width  # the rest of the component kept
    assert cfg.world.link == WorldConfig().link


@pytest.mark.parametrize(
    ("text", "needles"),
    [
        ("[run]\nlookahed = [1]\n", ["[run]", "unknown key 'lookahed'", "valid keys: preset, lookaheads"]),
        ('[run]\nseed = "3"\n', ["[run].seed", "must be an integer", "str '3'"]),
        ("[run]\nseed = true\n", ["[run].seed", "must be an integer"]),
        ("[run]\nseed = 1.5\n", ["[run].seed", "must be an integer"]),
        ('[run]\npreset = "fast"\n', ["[run]", "'fast'", "quick, standard, paper"]),
        ("[run]\nlookaheads = 3\n", ["[run].lookaheads", "an array of an integer"]),
        ("[run]\nlookaheads = [1, 0]\n", ["[run]", "lookaheads must be integers >= 1"]),
        ("[run]\nbootstrap_reps = 10\n", ["[run]", "bootstrap_reps must be >= 50"]),
        ("[run]\nmcs_size = inf\n", ["[run].mcs_size", "finite"]),
        ("[run]\nmcs_size = nan\n", ["[run].mcs_size", "finite"]),
        ('[run]\ndevice = "tpu"\n', ["[run]", "device must be 'cpu' or 'cuda'"]),
        ("[world]\ncamera = 3\n", ["[world].camera", "must be a table (CameraConfig)"]),
        ("[world.camera]\nwidth = 1.5\n", ["[world].camera.width", "must be an integer"]),
        ("[world.camera]\nfocal = 1.5\n", ["[world].camera", "unknown key 'focal'", "focal_px"]),
        ('[world]\nobjects = [{name = "a"}]\n', ["[world].objects[0]", "missing key 'shape'", "'cuboid'"]),
        ('[[world.objects]]\nname = "a"\nshape = "cube"\n', ["[world].objects[0].shape", "'cube'", "'cylinder'"]),
        ("[world.link]\ndelay_ms = [1.0]\n", ["[world].link.delay_ms", "array of 2 values"]),
        ("[world]\nfps = -3\n", ["[world]", "fps must be in (0, 1000]"]),
        ("[world.operator]\nstyles = [1]\n", ["[world].operator.styles[0]", "must be a table"]),
        ("x = 1\n", ["unknown table or key 'x'", "valid tables: [run], [world]"]),
        ("run = 1\n", ["'run' must be a table"]),
        ("[run\n", ["not valid TOML"]),
        ("a = 'b' c\n", ["not valid TOML"]),
    ],
)
def test_a_bad_file_names_file_table_and_key(tmp_path: Path, text: str, needles: list[str]) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as info:
        read_config(f)
    msg = str(info.value)
    assert msg.startswith(str(f)), msg
    for n in needles:
        assert n in msg, (n, msg)


def test_not_utf8_too_large_and_missing_files(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_bytes(b"[run]\nseed = 1\n# \xff\xfe\n")
    with pytest.raises(ConfigError, match="not UTF-8"):
        read_config(f)
    f.write_bytes(b"#" * (MAX_CONFIG_BYTES + 1))
    with pytest.raises(ConfigError, match="too large"):
        read_config(f)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        read_config(tmp_path / "none.toml")
    with pytest.raises(FileNotFoundError):
        read_config(tmp_path)  # a folder


_keys = st.sampled_from(
    ["run", "world", "preset", "seed", "lookaheads", "camera", "width", "objects", "name", "shape", "x", "link"]
)
_scalars = st.one_of(
    st.booleans(),
    st.integers(-(2**63), 2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(string.printable, max_size=8),
)
_values = st.recursive(
    _scalars,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(_keys, inner, max_size=4),
    max_leaves=12,
)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return {"nan": "nan", "inf": "inf", "-inf": "-inf"}.get(repr(v), repr(v))
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n").replace("\r", "\\r") + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(a) for a in v) + "]"
    return "{" + ", ".join(f"{k} = {_toml_value(a)}" for k, a in v.items()) + "}"


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(doc=st.dictionaries(_keys, _values, max_size=3))
def test_fuzzed_config_files_raise_only_config_error(tmp_path: Path, doc) -> None:
    f = tmp_path / "fuzz.toml"
    f.write_text("\n".join(f"{k} = {_toml_value(v)}" for k, v in doc.items()) + "\n", encoding="utf-8")
    try:
        cfg = read_config(f)
    except ConfigError as exc:
        assert str(exc).startswith(str(f))
    else:  # whatever was accepted builds
        RunConfig(**cfg.run)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=200))
def test_random_bytes_as_a_config_file_raise_only_config_error(tmp_path: Path, data: bytes) -> None:
    f = tmp_path / "fuzz.toml"
    f.write_bytes(data)
    try:
        read_config(f)
    except ConfigError:
        pass


def test_config_through_the_cli_and_options_override_it(tmp_path: Path, capsys, monkeypatch) -> None:
    f = tmp_path / "c.toml"
    f.write_text("[run]\nsead = 1\n")
    assert main(["run", "--config", str(f), "--out", str(tmp_path / "o")]) == 2
    _one_line_error(capsys, str(f), "unknown key 'sead'")
    assert not (tmp_path / "o").exists() and not (tmp_path / "o.training").exists()
    assert main(["simulate", str(tmp_path / "ds"), "--config", str(f)]) == 2
    _one_line_error(capsys, "unknown key 'sead'")

    from evaluation import cli

    f.write_text('[run]\npreset = "quick"\nseed = 4\nlookaheads = [2]\n')
    args = cli.build_parser().parse_args(["evaluate", "x", "--config", str(f), "--seed", "9"])
    cfg = cli._run_config(args, cli._config_file(args))
    assert (cfg.preset, cfg.seed, cfg.lookaheads) == ("quick", 9, (2,))
    assert cfg.bootstrap_reps == 200  # the quick preset's statistics, the file setting none
    f.write_text('[run]\npreset = "quick"\nbootstrap_reps = 999\n')
    cfg = cli._run_config(args, cli._config_file(args))
    assert cfg.bootstrap_reps == 999


# -- the command line: exit code 2 and one line per user error ---------------------------------
def test_every_user_error_is_one_line_with_exit_2(tmp_path: Path, capsys) -> None:
    from evaluation.dataset import save_dataset
    from tests.test_runner import make_dataset

    ds = tmp_path / "ds"
    save_dataset(make_dataset(n_sessions=2, n=300), ds)
    out = str(tmp_path / "o")
    cases = [
        (["evaluate", str(ds), "--lookahead", "1,x", "--out", out], ["--lookahead"]),
        (["evaluate", str(ds), "--lookahead", "0", "--out", out], ["--lookahead", ">= 1"]),
        (["evaluate", str(ds), "--delay-ms", "-5", "--out", out], ["--delay-ms"]),
        (["evaluate", str(ds), "--models", "Nope", "--out", out, "--quiet"], ["--models", "Nope", "valid"]),
        (["evaluate", str(tmp_path / "missing"), "--out", out], ["missing"]),
        (["evaluate", str(ds), "--out", out, "--resume"], ["--resume", "no interrupted run"]),
        (["evaluate", str(ds), "--out", out, "--config", str(tmp_path / "no.toml")], ["--config", "no.toml"]),
        (["info", str(tmp_path / "junk.npz")], ["junk.npz"]),
        (["fk", "--q", "1,2"], ["--q", "16"]),
        (["fk", "--q", "a,b"], ["--q"]),
        (["extract-video", str(tmp_path / "none.avi"), "--out", str(tmp_path / "x.csv")], ["none.avi"]),
        (["extract-video", str(tmp_path / "none.avi"), "--out", str(tmp_path / "x.txt")], ["--out", ".csv"]),
        (["simulate", str(ds)], [str(ds), "--force"]),
    ]
    (tmp_path / "junk.npz").write_bytes(b"PK\x03\x04 not a zip at all")
    for argv, needles in cases:
        assert main(argv) == 2, argv
        _one_line_error(capsys, *needles)
    assert not Path(out).exists()


def test_debug_shows_the_traceback(tmp_path: Path) -> None:
    from evaluation.dataset import DatasetError

    with pytest.raises(DatasetError):
        main(["--debug", "info", str(tmp_path / "missing")])


def test_extract_video_of_a_truncated_file_keeps_the_frames_read(tmp_path: Path, capsys) -> None:
    import cv2

    from evaluation.dataset import Session
    from tests.test_bad_inputs_files import marker_frame

    video = tmp_path / "cut.avi"
    vw = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (320, 240), isColor=False)
    for k in range(30):
        vw.write(marker_frame(2.0 * k, k))
    vw.release()
    video.write_bytes(video.read_bytes()[: int(video.stat().st_size * 0.6)])
    out = tmp_path / "cut.csv"
    assert main(["extract-video", str(video), "--out", str(out), "--smooth", "1"]) == 0
    captured = capsys.readouterr()
    notes = [line for line in captured.err.splitlines() if line.startswith("note:")]
    assert len(notes) == 1 and str(video) in notes[0] and "frames read are kept" in notes[0]
    assert "Warning" not in captured.err  # said once, in words, not as a Python warning
    s = Session.from_csv(out)
    assert 5 <= len(s) < 30
    np.testing.assert_allclose(np.degrees(s.psi_vis[:5]), [0.0, 2.0, 4.0, 6.0, 8.0], atol=0.5)


@pytest.mark.parametrize("value", [0.0, 0.3])
def test_networks_refuse_a_constant_training_series_with_a_clear_message(value: float) -> None:
    from estimators.interface import Series
    from models import EncoderPredictor, TrainConfig

    t = np.arange(300) / 30.0
    psi = np.full(300, value)
    s = Series(t=t, z=psi[:, None], psi=psi, streams=("vis",), object="a", name="flat")
    enc = EncoderPredictor(window=10, lookahead=1, train_config=TrainConfig(epochs=1, progress=False))
    with pytest.raises(ValueError, match="constant") as info:
        enc.fit([s], [s])
    assert "zero range" in str(info.value)


def test_a_dataset_of_short_sessions_still_gets_intervals() -> None:
    """Two sessions of 300 frames leave a few dozen scored samples per part: too few for the
    Politis-White estimate of the block length, which then falls back to n^(1/3)."""
    import math

    from evaluation.metrics import _block_length, mse_interval
    from evaluation.runner import run_benchmark
    from tests.test_runner import make_dataset

    rng = np.random.default_rng(0)
    for n in (2, 3, 5, 8, 12):
        e = rng.normal(size=n)
        assert 1 <= _block_length(e**2) <= max(1, n // 3)
        lo, hi = mse_interval(e, np.zeros(n), reps=100)
        assert math.isfinite(lo) and lo <= float(np.mean(e**2)) <= hi
    res = run_benchmark(
        make_dataset(n_sessions=2, n=300),
        RunConfig(models=("Persistence", "KalmanCV"), lookaheads=(1,), bootstrap_reps=60, timing_steps=50),
    )
    rows = [r for r in res.rows if r["object"] == "all"]
    assert rows and all(math.isfinite(r["mse_lo"]) and r["mse_lo"] <= r["mse"] <= r["mse_hi"] for r in rows)


def test_an_encoder_refuses_inf_and_huge_observations_and_keeps_its_state() -> None:
    from estimators.interface import MAX_ABS_OBSERVATION, Series
    from models import EncoderPredictor, TrainConfig

    t = np.arange(400) / 30.0
    psi = 0.5 * np.sin(2 * t)
    s = Series(t=t, z=psi[:, None], psi=psi, streams=("vis",), object="a", name="sine")
    enc = EncoderPredictor(window=10, lookahead=1, train_config=TrainConfig(epochs=1, progress=False)).fit([s], [s])

    def run(garbage: bool) -> list[float]:
        enc.reset()
        out = []
        for k, z in enumerate(psi[:30]):
            if garbage and k == 15:
                for bad in (np.inf, -np.inf, 10 * MAX_ABS_OBSERVATION):
                    with pytest.raises(ValueError, match="refused"):
                        enc.step(bad)
                for bad in ("0.1", None):
                    with pytest.raises(TypeError):
                        enc.step(bad)
            out.append(enc.step(float(z)))
        return out

    clean, dirty = run(False), run(True)
    assert np.all(np.isfinite(clean)) and clean == dirty  # a refused value never reached the window
    bad = Series(t=t, z=np.where(t > 5, np.inf, psi)[:, None], psi=psi, streams=("vis",), object="a", name="bad")
    with pytest.raises(ValueError, match="bad"):
        enc.predict_series(bad)
