"""The numpy inference plans (``models.inference``) compute the torch forward pass.

The reference is torch itself: the module path in float64 (a copy of the net in double, the
plan agrees to 1e-9) and in float32 (the net as it runs, the plan agrees to float32 rounding),
on windows drawn by hypothesis, for every norm placement, pooling and channel count, with the
layer norms' and the biases' parameters moved off their initial values so that no term of the
algebra vanishes by accident. The predictors' numpy steps equal their torch series paths to
1e-6 rad, missing frames and first frames included, and a weight change reaches the plan.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from estimators import Series
from models import EncoderPredictor, KinRegressor, MappingNet, TrainConfig
from models.encoder import EncoderConfig, EncoderNet, NormPlacement, Pooling
from models.inference import DensePlan
from models.mapping import Activation, MappingConfig

torch.set_num_threads(1)

FIT = TrainConfig(epochs=2, batch_size=64, lr=1e-3, threads=1, progress=False)


def _moved(net: torch.nn.Module, seed: int, size: float = 0.3) -> torch.nn.Module:
    """The net with every parameter moved by noise (layer-norm gains and biases included)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in net.parameters():
            p.add_(size * torch.randn(p.shape, generator=g))
    return net.eval()


def _torch_forward(net: EncoderNet, x: np.ndarray, dtype: torch.dtype) -> float:
    ref = copy.deepcopy(net).to(dtype).eval()
    with torch.inference_mode():
        t = torch.from_numpy(x.astype(np.float64)).to(dtype).reshape(1, *x.shape)  # (1, T, C)
        return float(ref.forward_modules(t))


CONFIGS = [
    EncoderConfig(num_blocks=2, key_dim=16),
    EncoderConfig(num_blocks=2, key_dim=16, norm=NormPlacement.POST),
    EncoderConfig(num_blocks=2, key_dim=16, pooling=Pooling.TIME),
    EncoderConfig(num_blocks=2, key_dim=8, channels=3),
    EncoderConfig(num_blocks=3, key_dim=4, channels=2, norm=NormPlacement.POST, pooling=Pooling.TIME),
    EncoderConfig(),  # the paper's: 4 blocks, 4 heads of 256, head 128
]


@pytest.mark.parametrize("cfg", CONFIGS, ids=lambda c: f"{c.norm.value}-{c.pooling.value}-C{c.channels}-D{c.key_dim}")
@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_the_encoder_plan_is_the_torch_forward(cfg: EncoderConfig, data) -> None:
    T = data.draw(st.integers(1, 24), label="T")
    seed = data.draw(st.integers(0, 10_000), label="seed")
    vals = data.draw(
        st.lists(st.floats(-2, 2, allow_nan=False, width=32), min_size=T * cfg.channels, max_size=T * cfg.channels)
    )
    x = np.asarray(vals, dtype=np.float32).reshape(T, cfg.channels)
    net = _moved(EncoderNet(T, cfg, torch.Generator().manual_seed(seed)), seed)
    y = net.numpy_plan()(x[:, 0] if cfg.channels == 1 else x)
    y64 = _torch_forward(net, x, torch.float64)
    y32 = _torch_forward(net, x, torch.float32)
    assert y == pytest.approx(y64, rel=1e-9, abs=1e-9)
    # Against the float32 forward the control loop would otherwise run: the plan is no further from
    # it than the exact (float64) function is, i.e. the gap is torch's own float32 rounding. A
    # fixed bound cannot say that: through three layer norms of a drawn network it reached 3.1e-5.
    assert abs(y - y32) <= abs(y64 - y32) + 1e-9 * (1 + abs(y))


def test_on_one_channel_the_blocks_are_one_constant_and_the_plan_knows_it() -> None:
    net = _moved(EncoderNet(6, EncoderConfig(num_blocks=3, key_dim=8), torch.Generator().manual_seed(2)), 2)
    x = np.linspace(-1, 1, 6, dtype=np.float32)
    ref = copy.deepcopy(net).double()
    with torch.inference_mode():
        enc = ref.encode(torch.from_numpy(x.astype(np.float64)).view(1, 6, 1))[0, :, 0].numpy()  # (T,)
    plan = net.numpy_plan()
    np.testing.assert_allclose(enc - x, plan.constant, rtol=1e-9, atol=1e-9)  # every frame shifted by K


def test_a_weight_change_rebuilds_the_plan() -> None:
    net = _moved(EncoderNet(5, EncoderConfig(num_blocks=1, key_dim=8), torch.Generator().manual_seed(3)), 3)
    x = np.array([0.1, 0.2, -0.3, 0.4, 0.0], dtype=np.float32)
    plan = net.numpy_plan()
    assert net.numpy_plan() is plan  # cached
    with torch.no_grad():
        net.blocks[0].norm2.bias.add_(0.5)  # in place: only the version counters know
    assert net.refresh_numpy_plan() is not plan
    assert net.numpy_plan()(x) == pytest.approx(_torch_forward(net, x[:, None], torch.float64), rel=1e-9)
    plan = net.numpy_plan()
    net.load_state_dict(_moved(copy.deepcopy(net), 9).state_dict())  # a load drops it at once
    assert net.numpy_plan() is not plan
    assert net.numpy_plan()(x) == pytest.approx(_torch_forward(net, x[:, None], torch.float64), rel=1e-9)
    plan = net.numpy_plan()
    net.train()
    net.eval()
    assert net.numpy_plan() is not plan


def _series(n: int, seed: int, gaps: bool) -> Series:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 30.0
    psi = 0.6 * np.sin(0.8 * t) + 0.2 * np.sin(2.1 * t + 1)
    z = psi + 0.01 * rng.standard_normal(n)
    if gaps:
        z[:3] = np.nan  # before the first observation: NaN predictions
        z[rng.random(n) < 0.1] = np.nan
        z[50:70] = np.nan  # a dropout
    return Series(t, z, ("vis",), psi)


@pytest.mark.parametrize("r", [1, 10, 20])
def test_the_encoder_step_equals_its_torch_series_path(r: int) -> None:
    enc = EncoderPredictor(r, 2, train_config=FIT).fit([_series(600, 0, gaps=False)])
    test = _series(300, 1, gaps=True)
    series = enc.predict_series(test)  # torch, batched
    enc.reset()
    steps = np.array([enc.step(v) for v in test.z[:, 0]])  # numpy plan
    assert np.array_equal(np.isnan(series), np.isnan(steps)) and np.isnan(steps[:3]).all()
    ok = ~np.isnan(series)
    assert np.max(np.abs(steps[ok] - series[ok])) <= 1e-6  # rad


def test_an_encoders_in_place_weight_change_reaches_step_at_reset() -> None:
    enc = EncoderPredictor(8, 1, train_config=FIT).fit([_series(400, 2, gaps=False)])
    z = _series(60, 3, gaps=False).z[:, 0]
    enc.step(z[0])  # the plan is built and in use
    with torch.no_grad():
        enc.net_.out.bias.add_(0.25)  # the scaled output moves by 0.25
    enc.reset()
    steps = np.array([enc.step(v) for v in z])
    series = enc.predict_series(Series(np.arange(60) / 30.0, z, ("vis",), None))
    assert np.max(np.abs(steps - series)) <= 1e-6


def test_the_kinaesthetic_regressor_and_the_mapping_in_numpy() -> None:
    rng = np.random.default_rng(4)
    q = rng.uniform(-1, 1, (300, 16))
    kin = KinRegressor(train_config=FIT).fit(q, q[:, 0] - 0.5 * q[:, 3])
    np.testing.assert_allclose([kin.predict_one(v) for v in q[:50]], kin.predict(q[:50]), rtol=0, atol=1e-6)
    g, y = rng.uniform(0, 1, (300, 11)), rng.uniform(-1, 1, (300, 16))
    for act in (Activation.TANH, Activation.RELU):
        mp = MappingNet(config=MappingConfig(activation=act), train_config=FIT).fit(g, y)
        one = np.array([mp.predict_one(v) for v in g[:50]])
        np.testing.assert_allclose(one, mp.predict(g[:50]), rtol=0, atol=1e-6)
        # refitted: a new network, a new plan
        mp.fit(g[::-1], y)
        np.testing.assert_allclose(mp.predict_one(g[0]), mp.predict(g[:1])[0], rtol=0, atol=1e-6)


def test_a_dense_plan_with_its_scalers_folded_in() -> None:
    rng = np.random.default_rng(5)
    layers = [(rng.normal(size=(4, 3)), rng.normal(size=4)), (rng.normal(size=(2, 4)), rng.normal(size=2))]
    plan = DensePlan(layers, "tanh")
    lo, sc, olo, osc = rng.normal(size=3), rng.uniform(0.5, 2, 3), rng.normal(size=2), rng.uniform(0.5, 2, 2)
    v = rng.normal(size=3)
    by_hand = np.tanh(layers[0][0] @ ((v - lo) / sc) + layers[0][1])
    by_hand = (layers[1][0] @ by_hand + layers[1][1]) * osc + olo
    np.testing.assert_allclose(plan.scaled(lo, sc, olo, osc)(v), by_hand, rtol=1e-12)
    np.testing.assert_allclose(plan.first_bias_shifted(0.7)(v), plan(v + 0.7), rtol=1e-12)


def test_a_copied_or_pickled_predictor_steps_as_the_original() -> None:
    """A plan's buffers are views of each other; a copy (deepcopy, pickle: how the runner's
    workers receive and return models) must compile its own, not share or break them."""
    import pickle

    enc = EncoderPredictor(6, 1, train_config=FIT).fit([_series(300, 6, gaps=False)])
    z = _series(40, 7, gaps=True).z[:, 0]
    enc.reset()
    enc.step(z[0])  # the plan is built and has run
    copies = (copy.deepcopy(enc), pickle.loads(pickle.dumps(enc)))  # copied mid-session, no reset
    want = np.array([enc.step(v) for v in z[1:]])
    for other in copies:
        got = np.array([other.step(v) for v in z[1:]])
        np.testing.assert_array_equal(got, want)
    kin = KinRegressor(train_config=FIT).fit(np.eye(16).repeat(20, axis=0), np.arange(320) / 320.0)
    q = np.linspace(0, 1, 16)
    one = kin.predict_one(q)
    assert pickle.loads(pickle.dumps(kin)).predict_one(q) == one and copy.deepcopy(kin).predict_one(q) == one
