"""EncoderPredictor: learning, missing data, and ``predict_series`` = the ``step`` loop."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from estimators import BasePredictor, NotFittedError, Predictor, Series
from models import EncoderConfig, EncoderPredictor, Pooling, TrainConfig, fill_missing
from models.encoder import EncoderNet

torch.set_num_threads(1)

SMALL = EncoderConfig(key_dim=8, num_heads=2, ff_dim=4, num_blocks=1, mlp_units=(32,),
                      dropout=0.0, mlp_dropout=0.0)
SINE_FIT = TrainConfig(epochs=15, batch_size=64, lr=3e-3, patience=5, restore_best=True,
                       threads=1, progress=False)
FAST = TrainConfig(epochs=2, batch_size=64, lr=1e-2, threads=1, progress=False)


def sine(n, f=0.3, dt=0.02, phase=0.0):
    t = np.arange(n) * dt
    return t, np.sin(2 * np.pi * f * t + phase)


def series(z, psi=None, name="s"):
    t = np.arange(len(z)) * 0.02
    return Series(t, z, ("vis",), z if psi is None else psi, name=name)


def step_loop(pred, s):
    pred.reset()
    return np.array([pred.step(v) for v in s.z[:, 0]])


@pytest.fixture(scope="module")
def fitted():
    t, z = sine(1200)
    rng = np.random.default_rng(0)
    noisy = z + 0.01 * rng.standard_normal(z.shape)
    return EncoderPredictor(10, 2, SMALL, FAST).fit([series(noisy[:1000], z[:1000])])


def test_learns_a_noiseless_sine_one_step_ahead():
    t, z = sine(3000)
    train, val, test = series(z[:2000]), series(z[2000:2500]), series(z[2500:])
    enc = EncoderPredictor(10, 1, SMALL, SINE_FIT).fit([train], [val])
    pred = enc.predict_series(test)
    target = test.psi[1:]
    err = pred[:-1] - target  # ψ̂[n + 1] against ψ[n + 1]
    rmse = float(np.sqrt(np.mean(err[9:] ** 2)))
    persistence = float(np.sqrt(np.mean((test.psi[:-1] - target)[9:] ** 2)))
    assert rmse < 0.02, rmse
    assert rmse < 0.3 * persistence, (rmse, persistence)


@pytest.mark.slow
def test_paper_architecture_learns_the_sine():
    t, z = sine(3000)
    enc = EncoderPredictor(10, 1, EncoderConfig(), SINE_FIT).fit([series(z[:2400])], [series(z[2400:])])
    test = series(sine(600, phase=1.0)[1])
    err = enc.predict_series(test)[:-1] - test.psi[1:]
    assert float(np.sqrt(np.mean(err[9:] ** 2))) < 0.05


def test_predict_series_equals_the_step_loop_with_gaps(fitted):
    _, z = sine(300, phase=0.7)
    z = z.copy()
    z[[0, 1, 2]] = np.nan  # nothing observed at the start
    z[50:80] = np.nan  # a long gap, longer than the window
    z[120:123] = np.nan
    z[200::7] = np.nan
    s = series(z)
    batch = fitted.predict_series(s)
    loop = step_loop(fitted, s)
    assert np.all(np.isnan(batch[:3])) and np.all(np.isnan(loop[:3]))
    assert np.all(np.isfinite(batch[3:]))
    np.testing.assert_allclose(batch, loop, rtol=0, atol=1e-6, equal_nan=True)


def test_short_series_and_all_missing(fitted):
    _, z = sine(4)  # shorter than the window: padded with its first observation
    s = series(z)
    np.testing.assert_allclose(fitted.predict_series(s), step_loop(fitted, s), atol=1e-6)
    empty = series(np.full(6, np.nan), np.zeros(6))
    assert np.all(np.isnan(fitted.predict_series(empty)))
    assert np.all(np.isnan(step_loop(fitted, empty)))


def test_a_window_starting_before_the_first_observation_is_padded_with_it(fitted):
    r = fitted.window
    z = np.full(r + 3, np.nan)
    z[2:] = np.linspace(0.1, 0.5, r + 1)
    direct = np.concatenate([[z[2]] * (r - 1), z[2:3]])  # window at frame 2: first value ×r
    fitted.reset()
    for v in z[:3]:
        out = fitted.step(v)
    xs = fitted.x_scaler_.transform(direct).astype(np.float32)
    with torch.no_grad():
        y = float(fitted.net_(torch.from_numpy(xs).view(1, r, 1)))
    assert out == pytest.approx(float(fitted.y_scaler_.inverse_transform(y)), abs=1e-6)


def test_fill_missing():
    z = np.array([np.nan, np.nan, 1.0, np.nan, 3.0, np.nan])
    filled, seen = fill_missing(z)
    np.testing.assert_array_equal(filled, [1.0, 1.0, 1.0, 1.0, 3.0, 3.0])
    np.testing.assert_array_equal(seen, [False, False, True, True, True, True])
    filled, seen = fill_missing(np.full(3, np.nan))
    assert np.all(np.isnan(filled)) and not seen.any()


def test_training_windows_use_only_the_past():
    """A window ending before the first observation would hold backfilled future values: it
    is not a training sample; a window ending after it is, with the gap filled."""
    enc = EncoderPredictor(3, 1, SMALL, FAST)
    z = np.array([np.nan, np.nan, 1.0, 2.0, np.nan, 4.0, 5.0])
    psi = np.arange(7.0)
    x, y = enc._windows([series(z, psi)])
    # windows end at n = 2..5 (n + m ≤ 6): all have seen frame 2
    np.testing.assert_array_equal(x, [[1, 1, 1], [1, 1, 2], [1, 2, 2], [2, 2, 4]])
    np.testing.assert_array_equal(y, [3, 4, 5, 6])
    z[2] = np.nan
    x, y = enc._windows([series(z, psi)])
    np.testing.assert_array_equal(y, [4, 5, 6])  # the window ending at n = 2 saw nothing yet


def test_time_pooling_sees_only_the_window_mean():
    """Pooling over time collapses a univariate window to its mean (plus a constant): a rising
    and a falling window with the same mean get the same prediction — why it cannot learn."""
    net = EncoderNet(6, EncoderConfig(pooling=Pooling.TIME, dropout=0.0), torch.Generator().manual_seed(1)).eval()
    rising = torch.linspace(0, 1, 6).view(1, 6, 1)
    with torch.no_grad():
        a = net(rising)
        b = net(rising.flip(1))
    torch.testing.assert_close(a, b, rtol=0, atol=1e-6)
    chan = EncoderNet(6, EncoderConfig(dropout=0.0), torch.Generator().manual_seed(1)).eval()
    with torch.no_grad():
        assert not torch.allclose(chan(rising), chan(rising.flip(1)))


def test_interface_contract():
    enc = EncoderPredictor(20, 1, SMALL)
    assert isinstance(enc, Predictor) and isinstance(enc, BasePredictor)
    assert enc.requires_fit and enc.handles_missing and enc.n_streams == 1
    with pytest.raises(NotFittedError):
        enc.predict_series(series(np.zeros(30)))
    with pytest.raises(ValueError, match="window"):
        EncoderPredictor(0)
    two = Series(np.arange(5.0), np.zeros((5, 2)), ("vis", "kin"))
    with pytest.raises(ValueError, match="1 stream"):
        EncoderPredictor(2, 1, SMALL, FAST).fit([two])
    with pytest.raises(ValueError, match="no training window"):
        EncoderPredictor(20, 1, SMALL, FAST).fit([series(np.zeros(10))])


def test_stream_without_reference_is_its_own_target():
    _, z = sine(200)
    s = Series(np.arange(200) * 0.02, z, ("kin",))  # no psi: predict the stream itself
    enc = EncoderPredictor(5, 1, SMALL, FAST).fit([s])
    assert math.isfinite(enc.step(0.1))


def test_step_takes_a_one_element_array(fitted):
    fitted.reset()
    a = fitted.step(0.25)
    fitted.reset()
    assert fitted.step(np.array([0.25])) == a
    with pytest.raises(ValueError, match="one value"):
        fitted.step(np.array([0.1, 0.2]))


def test_eval_mode_with_autograd_reaches_the_parameters():
    net = EncoderNet(6, SMALL, torch.Generator().manual_seed(0)).eval()
    net(torch.randn(2, 6, 1)).sum().backward()  # not the (detached) inference plan
    assert net.out.weight.grad is not None and net.blocks[0].attn.q.weight.grad is not None
