"""MultiHorizonEncoderPredictor: one network for ψ̂[n + 1] … ψ̂[n + M], interpolated between.

1. Trained once, it is no worse at its own m than a single-m ``EncoderPredictor`` at that m
   (not beyond the single-m net's training noise, its spread over weight seeds) on a learnable
   signal, at m = 3 of M = 5 and at the short horizons m = 1, 3 of M = 24, where a loss on one
   shared scale of ψ let the far horizons drown the near ones; a network trained on wrong
   targets (shifted by a frame, every output on m = 1) is worse.
2. The parametrisation, by hand: the network sees the window relative to its last value over a
   power of two s, and learns the displacements ψ[n + h] − x_last over persistence's RMS error
   at h; a network whose outputs are 0 forecasts persistence, bit for bit, at every horizon.
   The paper encoder itself is unchanged (its parameter counts, its one output).
3. Horizons in seconds: at k / fps the forecast k exactly (checked against the torch forward of
   the window by hand), linear interpolation between, persistence at 0, continuity, clamping
   beyond M counted and flagged.
4. ``predict_series`` equals the ``step`` loop (with and without horizons, missing first frames
   and gaps); the numpy plan of an M-output head is the torch forward (float64, 1e-9); a save /
   load round trip; the training summary at the current lookahead (as the runner sets it on a
   copy); the predictor contract (``estimators.check_predictor``).
"""

from __future__ import annotations

import copy
import doctest
import functools
import json
import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from estimators import Series, check_predictor
from models import (
    EncoderConfig,
    EncoderPredictor,
    MultiHorizonEncoderPredictor,
    Preset,
    nearest_trained,
    preset_config,
)
from models import base as base_module
from models import multihorizon as multihorizon_module
from models.encoder import EncoderNet, NormPlacement, Pooling, fill_missing
from models.pipeline import sliding_targets, sliding_windows

torch.set_num_threads(1)

FPS = 30.0
M, LOOKAHEAD, R = 5, 3, 10
SMALL = EncoderConfig(key_dim=8, num_heads=2, num_blocks=1, mlp_units=(32,), dropout=0.0, mlp_dropout=0.0)
QUICK = preset_config(Preset.QUICK, "encoder", progress=False)  # 80 steps of 64


def sines(seed: int, n: int) -> Series:
    """A noiseless sum of two sines of 0.8–1.6 Hz at 30 fps, observed as it is (rad)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FPS
    f, ph = rng.uniform(0.8, 1.6, 2), rng.uniform(0.0, 2 * np.pi, 2)
    psi = 0.5 * np.sin(2 * np.pi * f[0] * t + ph[0]) + 0.3 * np.sin(2 * np.pi * f[1] * t + ph[1])
    return Series(t, psi, ("vis",), psi, name=f"sines{seed}")


def with_gaps(s: Series, seed: int) -> Series:
    """``s`` with its first 3 frames, a 25-frame dropout and 10 % of its frames missing."""
    rng = np.random.default_rng(seed)
    z = s.z[:, 0].copy()
    z[:3] = np.nan
    z[40:65] = np.nan
    z[rng.random(z.size) < 0.1] = np.nan
    return Series(s.t, z, s.streams, s.psi, name=s.name + "-gaps")


TRAIN = [sines(i, 600) for i in range(3)]
VAL = [sines(10, 300)]
TEST = [sines(20 + i, 400) for i in range(2)]


def mse_at(pred: EncoderPredictor, m: int) -> float:
    """MSE (rad²) of ψ̂[n + m] over the test sessions, windows full (n >= r − 1)."""
    err = []
    for s in TEST:
        p = pred.predict_series(s)[R - 1 : -m]  # made at n = r − 1 … N − 1 − m
        err.append(p - s.psi[R - 1 + m :])
    return float(np.mean(np.concatenate(err) ** 2))


@pytest.fixture(scope="module")
def fitted() -> MultiHorizonEncoderPredictor:
    return MultiHorizonEncoderPredictor(R, M, LOOKAHEAD, SMALL, QUICK, fps=FPS).fit(TRAIN, VAL)


# -- 1. no worse than the single-m net at its own m ------------------------------------------
#: Both nets get the quick preset's schedule with 400 steps instead of 80: at 80 neither has
#: learned the signal (the single-m seeds spread by 60 %), and a net trained a frame off is not
#: yet told apart from the training noise.
SAME_BUDGET = preset_config(Preset.QUICK, "encoder", progress=False, max_steps=400, min_steps=200, eval_every=50)


class ShiftedTargets(MultiHorizonEncoderPredictor):
    """A broken multi-horizon target: output k trained on ψ[n + k + 1]."""

    def _windows(self, series):
        xs, ys = [], []
        for s in series:
            w, _ = sliding_windows(s.z[:, 0], self.window, self.max_lookahead + 1)
            xs.append(w)
            ys.append(sliding_targets(s.psi, self.window, self.max_lookahead + 1)[:, 1:])
        return np.concatenate(xs), np.concatenate(ys)


class AllOnOne(MultiHorizonEncoderPredictor):
    """A broken multi-horizon target: every output trained on ψ[n + 1]."""

    def _windows(self, series):
        x, y = super()._windows(series)
        return x, np.repeat(y[:, :1], y.shape[1], axis=1)


@functools.cache
def single_m_noise(m: int) -> tuple[float, ...]:
    """Test MSEs of the single-m encoder at m for weight seeds 0, 1, 2 (same data)."""
    return tuple(
        mse_at(EncoderPredictor(R, m, SMALL, replace(SAME_BUDGET, seed=s)).fit(TRAIN, VAL), m) for s in range(3)
    )


def within_training_noise(mse: float, single: tuple[float, ...]) -> tuple[bool, tuple[float, float]]:
    """Whether ``mse`` lies in the single-m seeds' range widened on each side by its own width
    (at least 20 % of their median): three seeds show the spread of the training noise, a fourth
    draw may fall a spread outside them."""
    lo, hi = min(single), max(single)
    width = max(hi - lo, 0.2 * float(np.median(single)))
    band = (lo - width, hi + width)
    return band[0] <= mse <= band[1], band


@pytest.mark.parametrize(
    ("cls", "max_lookahead", "ms"),
    [
        (MultiHorizonEncoderPredictor, M, (LOOKAHEAD,)),
        (MultiHorizonEncoderPredictor, 24, (1, 3)),  # short horizons of a long range: not neglected
        (ShiftedTargets, M, (LOOKAHEAD,)),
        (AllOnOne, M, (LOOKAHEAD,)),
    ],
    ids=lambda v: v.__name__ if isinstance(v, type) else str(v),
)
def test_the_multi_horizon_net_is_no_worse_than_the_single_m_net_at_its_own_m(cls, max_lookahead, ms) -> None:
    mh = cls(R, max_lookahead, 1, SMALL, SAME_BUDGET, fps=FPS).fit(TRAIN, VAL)
    for m in ms:
        mh.lookahead = m
        mse, single = mse_at(mh, m), single_m_noise(m)
        ok, band = within_training_noise(mse, single)
        persistence = float(np.mean(np.concatenate([s.psi[:-m] - s.psi[m:] for s in TEST]) ** 2))
        assert max(single) < 0.2 * persistence  # a learnable signal, learnt
        msg = f"{cls.__name__}, M = {max_lookahead}, m = {m}: test MSE {mse:.3g} rad², single-m seeds"
        msg += f" {np.round(single, 6)}, band {band}"
        if cls is MultiHorizonEncoderPredictor:
            assert mse <= band[1], msg  # better than the single-m net is no fault
        else:  # the broken targets: worse than the training noise
            assert not ok and mse > band[1], msg


def test_training_windows_have_all_M_targets_and_only_the_past() -> None:
    """Targets ψ[n + 1] … ψ[n + M]: a window with any of them missing is not a sample, nor is
    one ending before the first observation (its filled values would come from the future)."""
    mh = MultiHorizonEncoderPredictor(3, 2, 1, SMALL, QUICK)
    z = np.array([np.nan, np.nan, 1.0, 2.0, np.nan, 4.0, 5.0, 6.0, 7.0])
    psi = np.arange(9.0)
    psi[7] = np.nan
    t = np.arange(9) / FPS
    x, y = mh._windows([Series(t, z, ("vis",), psi)])
    # windows end at n = 2 … 6 (n + M ≤ 8); n = 5 and 6 need ψ[7]
    np.testing.assert_array_equal(x, [[1, 1, 1], [1, 1, 2], [1, 2, 2]])
    np.testing.assert_array_equal(y, [[3, 4], [4, 5], [5, 6]])
    z[2] = np.nan
    x, y = mh._windows([Series(t, z, ("vis",), psi)])
    np.testing.assert_array_equal(y, [[4, 5], [5, 6]])  # the window ending at n = 2 saw nothing yet
    np.testing.assert_array_equal(sliding_targets(psi, 3, 2)[:, 1], sliding_windows(psi, 3, 2)[1])


# -- 2. the parametrisation; the paper encoder is unchanged ---------------------------------------
def test_it_learns_relative_windows_and_displacements_scaled_by_persistence_error(monkeypatch) -> None:
    """What ``train`` is handed, by hand: inputs (window − x_last) / s, s the power of two nearest
    their RMS; targets ψ[n + h] − x_last over their RMS at each h (persistence's RMS error)."""
    seen = {}
    real_train = base_module.train

    def spy(net, data, cfg, **kwargs):
        seen["data"] = data
        return real_train(net, data, cfg, **kwargs)

    monkeypatch.setattr(base_module, "train", spy)
    train, val = [with_gaps(sines(1, 300), 1), sines(3, 200)], [sines(2, 150)]
    mh = MultiHorizonEncoderPredictor(R, M, 1, SMALL, QUICK, fps=FPS).fit(train, val)
    xs, ys = [], []
    for s in train:  # the windows by hand: filled, seen by their end, all M targets finite
        filled, ok = fill_missing(s.z[:, 0])
        for n in range(R - 1, len(s) - M):
            if ok[n]:
                xs.append(filled[n - R + 1 : n + 1])
                ys.append(s.psi[n + 1 : n + M + 1])
    x, y = np.array(xs), np.array(ys)  # (W, r), (W, M)
    rel, disp = x - x[:, -1:], y - x[:, -1:]
    rms_in = np.sqrt(np.mean(rel[:, :-1] ** 2))
    s_in = float(mh.x_scaler_.scale_)
    assert float(mh.x_scaler_.min_) == 0.0 and math.log2(s_in) == round(math.log2(rms_in))  # a power of two
    np.testing.assert_allclose(mh.y_scaler_.min_, 0.0, atol=0)
    np.testing.assert_allclose(mh.y_scaler_.scale_, np.sqrt(np.mean(disp**2, axis=0)), rtol=1e-12)
    sx, sy = seen["data"].fit_scalers()
    assert sx is mh.x_scaler_ and sy is mh.y_scaler_  # the scalers train used, not min-max ones
    np.testing.assert_allclose(sx.transform(seen["data"].x[..., 0]), rel / s_in, rtol=0, atol=1e-12)
    scaled = sy.transform(seen["data"].y)
    np.testing.assert_allclose(scaled, disp / mh.y_scaler_.scale_, rtol=1e-12)
    np.testing.assert_allclose(np.mean(scaled**2, axis=0), 1.0, rtol=1e-9)  # every horizon weighs alike
    assert 0.5 < rms_in / s_in < 2.0


def test_a_network_that_outputs_zero_forecasts_persistence(fitted) -> None:
    """Zero displacement is persistence: with the output layer zeroed, every forecast — any
    horizon, beyond M included, batch or step by step — is the last observation, bit for bit."""
    mh = copy.deepcopy(fitted)
    with torch.no_grad():
        mh.net_.out.weight.zero_()
        mh.net_.out.bias.zero_()
    s = with_gaps(TEST[0], 7)
    filled, ok = fill_missing(s.z[:, 0])
    last = np.where(ok, filled, np.nan)  # the last finite observation, NaN before the first
    tau = np.random.default_rng(8).uniform(0.0, 1.5 * M / FPS, len(s))
    for horizons in (None, tau):
        assert np.array_equal(mh.predict_series(s, horizons), last, equal_nan=True)
    mh.reset()
    steps = [mh.step(v, float(h)) for v, h in zip(s.z[:, 0], tau)]
    assert np.array_equal(steps, last, equal_nan=True)
    assert [mh.forecast_at(k / (2 * FPS)) for k in range(2 * M + 3)] == [last[-1]] * (2 * M + 3)


def test_the_paper_encoder_keeps_its_architecture() -> None:
    net = EncoderNet(R, EncoderConfig(), torch.Generator().manual_seed(0))
    assert sum(p.numel() for p in net.blocks[0].attn.parameters()) == 7169  # at C = 1, keras-io
    assert net.out.weight.shape == (1, 128) and EncoderPredictor(R, 1).n_params == 30281
    same = EncoderNet(R, EncoderConfig(), torch.Generator().manual_seed(0), outputs=1)
    assert all(torch.equal(a, b) for a, b in zip(net.state_dict().values(), same.state_dict().values()))
    assert "outputs" not in EncoderPredictor(R, 1).get_params()["config"]  # its checkpoints as before
    wide = EncoderNet(R, EncoderConfig(), torch.Generator().manual_seed(0), outputs=M)
    assert wide.out.weight.shape == (M, 128)
    with pytest.raises(ValueError, match="outputs"):
        EncoderNet(R, EncoderConfig(), outputs=0)


# -- 3. horizons ---------------------------------------------------------------------------------
def outputs_by_hand(pred: MultiHorizonEncoderPredictor, window: np.ndarray) -> np.ndarray:
    """The forecasts (rad) at h = 1 … M for a window (r,) of observations, by the torch modules
    in float64: the window's last value plus the displacements the net gives for the window
    relative to that value (over s), each times its horizon's scale."""
    s, scale = float(pred.x_scaler_.scale_), np.asarray(pred.y_scaler_.scale_)
    net = copy.deepcopy(pred.net_).double().eval()
    with torch.no_grad():
        x = torch.from_numpy((window - window[-1]) / s).view(1, -1, 1)  # (1, r, 1)
        return window[-1] + net.forward_modules(x)[0].numpy() * scale  # (M,)


def test_integer_horizons_give_the_outputs_and_fractions_interpolate(fitted) -> None:
    s = TEST[1]
    z = s.z[:, 0]
    fitted.reset()
    for v in z[:40]:
        fitted.step(v)
    y = outputs_by_hand(fitted, z[40 - R : 40])  # (M,)
    at = [fitted.forecast_at(k / FPS) for k in range(M + 1)]  # τ = k / fps: not exact in binary
    assert at[0] == z[39]  # h = 0: persistence, the window's last observation, exactly
    np.testing.assert_allclose(at[1:], y, rtol=0, atol=1e-6)  # float64 modules vs numpy plan
    for k in range(M):  # fractions: the line between outputs k and k + 1, by hand
        for w in (0.25, 0.5, 0.9):
            expect = (1 - w) * at[k] + w * at[k + 1]
            assert fitted.forecast_at((k + w) / FPS) == pytest.approx(expect, abs=1e-12)
    assert fitted.step(z[40]) == fitted.forecast_at(LOOKAHEAD / FPS)  # the default horizon: m
    assert fitted.forecast_at(LOOKAHEAD / FPS) == fitted.forecast_at(LOOKAHEAD / FPS * (1 + 1e-12))  # snapped
    assert fitted.n_clamped == 0


def test_the_forecast_is_continuous_in_the_horizon(fitted) -> None:
    fitted.reset()
    for v in TEST[0].z[:30, 0]:
        fitted.step(v)
    tau = np.linspace(0.0, M / FPS, 2001)
    f = np.array([fitted.forecast_at(t) for t in tau])
    slopes = np.abs(np.diff([fitted.forecast_at(k / FPS) for k in range(M + 1)]))  # rad per frame
    dh = (tau[1] - tau[0]) * FPS  # frames between grid points
    assert np.max(np.abs(np.diff(f))) <= slopes.max() * dh * (1 + 1e-6) + 1e-12  # no jump


def test_beyond_M_the_forecast_is_clamped_and_counted(fitted) -> None:
    fitted.reset()
    assert math.isnan(fitted.step(math.nan, horizon=1.0))  # nothing seen yet: NaN, still counted
    assert fitted.n_clamped == 1
    fitted.step(0.1)
    last = fitted.forecast_at(M / FPS)
    assert fitted.n_clamped == 1
    assert fitted.forecast_at(M / FPS + 0.01) == last and fitted.forecast_at(10.0) == last
    assert fitted.n_clamped == 3
    assert fitted.max_horizon_s == M / FPS
    far = MultiHorizonEncoderPredictor(R, 300, 1, fps=FPS)
    whole = np.arange(301) * (1.0 / FPS)  # τ = k·dt: k·dt / dt is not k in floats for k = 31, 62, …
    assert far.horizon_frames(whole).tolist() == list(range(301)) and not far.beyond_range(whole).any()
    assert fitted.beyond_range([0.0, M / FPS, M / FPS + 1e-3]).tolist() == [False, False, True]
    with pytest.raises(ValueError, match="horizons"):
        fitted.beyond_range([0.1, math.nan])
    fitted.reset()
    assert fitted.n_clamped == 0


def test_bad_horizons_and_parameters_are_refused(fitted) -> None:
    fitted.reset()
    fitted.step(0.2)
    state = fitted.forecast_at(0.05)
    for bad in (-0.01, math.nan, math.inf, 4000.0):
        with pytest.raises(ValueError, match="horizon"):
            fitted.step(0.3, horizon=bad)
        with pytest.raises(ValueError, match="horizon"):
            fitted.forecast_at(bad)
    with pytest.raises(TypeError, match="horizon"):
        fitted.step(0.3, horizon="0.1")
    assert fitted.forecast_at(0.05) == state  # a refused horizon leaves the window as it was
    with pytest.raises(ValueError, match="horizons"):
        fitted.predict_series(TEST[0], horizons=np.zeros(3))
    with pytest.raises(ValueError, match="horizon"):
        fitted.predict_series(TEST[0], horizons=-1.0)
    for kwargs in ({"max_lookahead": 0}, {"lookahead": 0}, {"lookahead": M + 1}, {"fps": 0.0}, {"fps": math.nan}):
        with pytest.raises(ValueError):
            MultiHorizonEncoderPredictor(R, **{"max_lookahead": M, **kwargs})
    with pytest.raises(ValueError, match="fps=60"):  # data at 60 fps, horizons counted at 30
        s = TRAIN[0]
        MultiHorizonEncoderPredictor(R, M, 1, SMALL, QUICK).fit([Series(s.t / 2, s.z, s.streams, s.psi)])


def test_nearest_trained() -> None:
    assert nearest_trained(0.1, 30.0, [1, 3, 5]) == 3
    assert nearest_trained(np.array([[0.0, 1.0]]), 30.0, [5, 1]).tolist() == [[1, 5]]
    with pytest.raises(ValueError):
        nearest_trained(-1.0, 30.0, [1])
    assert doctest.testmod(multihorizon_module, verbose=False).failed == 0


# -- 4. step loop, numpy plan, save / load, the contract ----------------------------------------
def test_predict_series_equals_the_step_loop_with_horizons_and_gaps(fitted) -> None:
    s = with_gaps(TEST[0], 3)
    rng = np.random.default_rng(4)
    tau = rng.uniform(0.0, 1.3 * M / FPS, len(s))  # fractions, some beyond M
    tau[::7] = np.arange(len(tau[::7])) % (M + 1) / FPS  # and integers, 0 … M
    for horizons in (None, tau, np.full(len(s), 0.07)):
        batch = fitted.predict_series(s, horizons)
        n_batch, after = fitted.n_clamped, fitted.forecast_at(0.1)
        fitted.reset()
        hs = np.broadcast_to(np.nan if horizons is None else horizons, (len(s),))
        loop = np.array([fitted.step(v, None if horizons is None else float(h)) for v, h in zip(s.z[:, 0], hs)])
        assert np.array_equal(np.isnan(batch), np.isnan(loop)) and np.isnan(loop[:3]).all()
        assert np.isfinite(loop[3:]).all()
        assert np.max(np.abs(batch - loop)[3:]) <= 1e-6  # rad
        assert n_batch == fitted.n_clamped  # clamps counted alike
        assert after == fitted.forecast_at(0.1)  # the same state left behind, bit for bit
    fitted.predict_series(s, tau)
    assert fitted.n_clamped == np.count_nonzero(fitted.beyond_range(tau)) > 0
    fitted.reset()
    assert np.isnan(fitted.predict_series(Series(s.t[:5], np.full(5, np.nan)), np.full(5, 0.1))).all()


CONFIGS = [
    EncoderConfig(num_blocks=2, key_dim=16, mlp_units=(32,)),
    EncoderConfig(num_blocks=2, key_dim=16, norm=NormPlacement.POST, mlp_units=(16, 8)),
    EncoderConfig(num_blocks=1, key_dim=8, pooling=Pooling.TIME, mlp_units=()),
    EncoderConfig(num_blocks=2, key_dim=8, channels=2, mlp_units=(16,)),
]


@pytest.mark.parametrize(
    "cfg", CONFIGS, ids=lambda c: f"{c.norm.value}-{c.pooling.value}-C{c.channels}-{len(c.mlp_units)}"
)
@settings(max_examples=15, deadline=None)
@given(data=st.data())
def test_the_numpy_plan_of_an_M_output_head_is_the_torch_forward(cfg: EncoderConfig, data) -> None:
    T = data.draw(st.integers(1, 16), label="T")
    outputs = data.draw(st.integers(2, 7), label="outputs")
    seed = data.draw(st.integers(0, 10_000), label="seed")
    x = np.asarray(
        data.draw(st.lists(st.floats(-2, 2, width=32), min_size=T * cfg.channels, max_size=T * cfg.channels))
    )
    x = x.reshape(T, cfg.channels)
    net = EncoderNet(T, cfg, torch.Generator().manual_seed(seed), outputs=outputs)
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():  # every parameter off its initial value: no term vanishes by accident
        for p in net.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=g))
    net.eval()
    plan = net.numpy_plan()
    y = plan.vector(x[:, 0] if cfg.channels == 1 else x)
    ref = copy.deepcopy(net).double().eval()
    with torch.inference_mode():
        y64 = ref.forward_modules(torch.from_numpy(x).view(1, T, cfg.channels))[0].numpy()
    assert y.shape == (outputs,)
    np.testing.assert_allclose(y, y64, rtol=1e-9, atol=1e-9)
    with pytest.raises(ValueError, match="vector"):
        plan(x[:, 0] if cfg.channels == 1 else x)  # one float of M outputs: refused


def at_fps(s: Series, fps: float) -> Series:
    return Series(np.arange(len(s)) / fps, s.z, s.streams, s.psi, name=s.name)


def test_save_load_round_trip(fitted, tmp_path) -> None:
    mine = MultiHorizonEncoderPredictor(8, 4, 2, SMALL, QUICK, fps=25.0, name="mh25")  # none a default
    mine.fit([at_fps(s, 25.0) for s in TRAIN[:2]], [at_fps(VAL[0], 25.0)])
    path = mine.save(tmp_path / "mh")
    loaded = MultiHorizonEncoderPredictor.load(path)
    assert loaded.get_params() == mine.get_params() and loaded.name == "mh25"
    assert (loaded.window, loaded.max_lookahead, loaded.lookahead, loaded.fps) == (8, 4, 2, 25.0)
    assert loaded.x_scaler_.to_dict() == mine.x_scaler_.to_dict() and loaded.x_scaler_.to_dict()["scalar"]
    assert loaded.y_scaler_.to_dict() == mine.y_scaler_.to_dict()  # the 4 horizons' scales
    assert len(loaded.y_scaler_.to_dict()["scale"]) == 4
    s = at_fps(with_gaps(TEST[1], 6), 25.0)
    tau = np.linspace(0.0, 0.2, len(s))
    assert np.array_equal(loaded.predict_series(s, tau), mine.predict_series(s, tau), equal_nan=True)
    assert np.array_equal(loaded.predict_series(s), mine.predict_series(s), equal_nan=True)
    assert isinstance(EncoderPredictor.load(path), MultiHorizonEncoderPredictor)  # a subclass
    paper = EncoderPredictor(R, 1, SMALL, QUICK).fit(TRAIN[:1], VAL).save(tmp_path / "enc")
    with pytest.raises(ValueError, match="not a MultiHorizonEncoderPredictor"):
        MultiHorizonEncoderPredictor.load(paper)
    doc = json.loads(path.read_text())  # a checkpoint of the shared-scale parametrisation: refused
    doc["scalers"]["y"] = doc["scalers"]["x"]
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="one scale per horizon"):
        MultiHorizonEncoderPredictor.load(path)
    summary = fitted.training_summary()
    assert summary["max_lookahead"] == M and len(summary["val_mse_by_horizon"]) == M
    assert summary["val_mse"] == summary["val_mse_by_horizon"][LOOKAHEAD - 1]
    assert summary["val_mse"] < summary["val_mse_persistence"]
    assert loaded.training_summary()["val_mse_by_horizon"] is None  # training is not in a checkpoint


def test_the_summary_reports_the_validation_mse_at_the_current_lookahead(fitted) -> None:
    """The runner scores a fitted copy at each m by setting its lookahead: its summary's val_mse
    and val_mse_persistence are then those at m, which are (by hand) the MSEs on the validation
    windows of the forecast and of the last observation m frames ahead."""
    v = VAL[0]
    n = np.arange(R - 1, len(v) - M)  # the validation windows' last frames (all M targets exist)
    for m in (1, 2, M, LOOKAHEAD):
        mh = copy.deepcopy(fitted)
        mh.lookahead = m
        summary = mh.training_summary()
        forecast = mh.predict_series(v)[n]
        assert summary["val_mse"] == pytest.approx(np.mean((forecast - v.psi[n + m]) ** 2), rel=1e-9)
        assert summary["val_mse_persistence"] == pytest.approx(np.mean((v.z[n, 0] - v.psi[n + m]) ** 2), rel=1e-12)
        assert (summary["val_mse"], summary["val_mse_persistence"]) == (mh.val_mse_, mh.val_mse_persistence_)
        assert summary["val_mse_by_horizon"] == fitted.val_mse_by_horizon_  # all M, whatever m
    assert fitted.training_summary()["val_mse"] == fitted.val_mse_by_horizon_[LOOKAHEAD - 1]


def test_the_predictor_contract() -> None:
    outcome = check_predictor(MultiHorizonEncoderPredictor(R, M, LOOKAHEAD, SMALL, QUICK, fps=FPS), atol=1e-6)
    assert {k: why for k, why in outcome.items() if why is not None} == {
        "variance": "it declares gives_variance = False"
    }
