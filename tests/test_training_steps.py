"""Step-budgeted training (``TrainConfig.max_steps``): exact step and check counting, patience
in checks, the best weights restored, the learning-rate schedules against hand computations
and torch's ``OneCycleLR``, epoch mode against an independent re-implementation of Table 1's
loop, a 600-frame series that the step budget learns and the old epoch schedule did not, and
``training_summary`` against values computed here from the windows."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from torch import nn

from estimators import Series
from models import (
    EncoderConfig,
    EncoderPredictor,
    KinConfig,
    KinRegressor,
    MappingConfig,
    MappingNet,
    Preset,
    TrainConfig,
    TrainData,
    load_checkpoint,
    preset_config,
    save_checkpoint,
    train,
)
from models.encoder import EncoderNet, kept_row_sums
from models.pipeline import MinMaxScaler
from models.training import ADAM_EPS, LRSchedule, StopReason, lr_at_step

torch.set_num_threads(1)

TINY_ENC = EncoderConfig(key_dim=4, num_heads=2, ff_dim=2, num_blocks=1, mlp_units=(8,))
STEPS = dict(threads=1, progress=False)


class _Recorder(nn.Module):
    """A linear model that keeps every training batch it sees (eval-mode calls are not kept)."""

    def __init__(self, d_in: int, d_out: int) -> None:
        super().__init__()
        self.lin = nn.Linear(d_in, d_out)
        self.batches: list[torch.Tensor] = []

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.training:
            self.batches.append(x.detach().clone())
        return self.lin(x)


def _indexed(n: int, n_val: int = 20, seed: int = 0) -> TrainData:
    """Samples whose first feature is their index 0..n−1 (min-max scaled to i / (n − 1))."""
    rng = np.random.default_rng(seed)
    x = np.column_stack([np.arange(n, dtype=float), rng.normal(size=n)])  # (n, 2)
    y = (x[:, 1:] * 0.5 + 0.1).copy()  # (n, 1)
    xv = np.column_stack([rng.uniform(0, n - 1, n_val), rng.normal(size=n_val)])
    return TrainData(x, y, xv, xv[:, 1:] * 0.5 + 0.1)


def _indices(batch: torch.Tensor, n: int) -> np.ndarray:
    return np.rint(batch[:, 0].numpy().astype(np.float64) * (n - 1)).astype(int)


def _weights(net: nn.Module) -> dict[str, np.ndarray]:
    return {k: v.detach().numpy().copy() for k, v in net.state_dict().items()}


# -- counting -----------------------------------------------------------------------------------
def test_max_steps_and_checks_are_counted_exactly():
    n, b = 100, 16
    net = _Recorder(2, 1)
    cfg = TrainConfig(max_steps=47, eval_every=10, batch_size=b, lr=1e-2, **STEPS)
    res = train(net, _indexed(n), cfg)
    assert len(net.batches) == res.steps == 47  # one forward pass per optimiser step
    assert res.check_steps == [10, 20, 30, 40, 47]  # every 10 steps and after the last
    assert len(res.train_loss) == len(res.val_loss) == 5
    assert res.stop_reason is StopReason.MAX_STEPS and not res.stopped_early
    assert res.batch_size == b and res.epochs == pytest.approx(47 * b / n)
    assert res.epochs_run == 47 * b // n
    # every batch is full, and the batches are a stream of permutations of the n samples
    assert all(batch.shape[0] == b for batch in net.batches)
    stream = np.concatenate([_indices(batch, n) for batch in net.batches])  # (47·16,)
    for k in range(stream.size // n):
        np.testing.assert_array_equal(np.sort(stream[k * n : (k + 1) * n]), np.arange(n))
    counts = np.bincount(stream, minlength=n)
    assert counts.max() - counts.min() <= 1  # every sample seen steps·b/n times, ± 1
    d = res.to_dict()
    assert json.loads(json.dumps(d, allow_nan=False)) == d
    assert (d["steps"], d["stop_reason"], d["batch_size"]) == (47, "max_steps", b)
    assert d["check_steps"] == [10, 20, 30, 40, 47]
    assert d["best_step"] == res.check_steps[int(np.argmin(res.val_loss))] and d["best_val_loss"] == min(res.val_loss)
    assert d["epochs"] == pytest.approx(47 * b / n) and d["converged"] == res.converged


def test_default_eval_every_is_a_twentieth_of_the_budget():
    assert TrainConfig(max_steps=400).check_every == 20
    assert TrainConfig(max_steps=7).check_every == 1
    assert TrainConfig(max_steps=400, eval_every=33).check_every == 33


def test_a_training_set_smaller_than_a_batch_uses_all_samples_each_step():
    n = 10
    net = _Recorder(2, 1)
    res = train(net, _indexed(n), TrainConfig(max_steps=6, eval_every=2, batch_size=32, lr=1e-2, **STEPS))
    assert res.batch_size == n and res.steps == 6 and res.epochs == pytest.approx(6.0)
    for batch in net.batches:
        np.testing.assert_array_equal(np.sort(_indices(batch, n)), np.arange(n))


def _opposite_data(seed: int = 1) -> TrainData:
    """Validation follows the opposite relation: it worsens as training learns."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, (200, 16))
    xv = rng.uniform(-1, 1, (100, 16))
    return TrainData(x, x[:, :1] * 2, xv, -xv[:, :1] * 2)


def _waits(val_loss: list[float], min_delta: float = 0.0) -> list[int]:
    """Checks since the last new best, after each check (computed here, not by train)."""
    best, wait, out = math.inf, 0, []
    for v in val_loss:
        if v < best - min_delta:
            best, wait = v, 0
        else:
            wait += 1
        out.append(wait)
    return out


def test_patience_counts_validation_checks_and_min_steps_delays_it():
    cfg = TrainConfig(max_steps=2000, eval_every=5, batch_size=20, lr=1e-2, patience=3, restore_best=True, **STEPS)
    res = train(nn.Linear(16, 1), _opposite_data(), cfg)
    assert res.stop_reason is StopReason.PATIENCE and res.stopped_early and res.converged
    assert len(res.val_loss) == res.best_epoch + 1 + 3
    assert res.check_steps == [5 * (i + 1) for i in range(len(res.val_loss))]
    assert res.steps == res.check_steps[-1] and res.best_step == 5 * (res.best_epoch + 1)
    assert _waits(res.val_loss)[-1] == 3 and max(_waits(res.val_loss)[:-1]) < 3
    stopped_at = res.steps
    assert stopped_at < 120

    res = train(nn.Linear(16, 1), _opposite_data(), replace(cfg, min_steps=120))
    waits = _waits(res.val_loss)
    first = next(i for i, (w, s) in enumerate(zip(waits, res.check_steps)) if w >= 3 and s >= 120)
    assert len(res.val_loss) == first + 1  # the first check at or after min_steps with patience spent
    assert res.steps == 120 and res.stop_reason is StopReason.PATIENCE


def test_a_budget_cut_off_while_improving_is_not_converged():
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (300, 4))
    y = np.tanh(x @ rng.normal(size=(4, 1)))
    data = TrainData(x[:240], y[:240], x[240:], y[240:])
    cfg = TrainConfig(max_steps=40, eval_every=10, batch_size=32, lr=3e-3, patience=50, restore_best=True, **STEPS)
    res = train(nn.Linear(4, 1), data, cfg)
    assert res.stop_reason is StopReason.MAX_STEPS and res.best_step == 40 and not res.converged


# -- best weights -------------------------------------------------------------------------------
def _noisy_data(seed: int = 0, n: int = 40) -> TrainData:
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, (n, 6))
    y = np.sin(x[:, :1] * 2) + rng.normal(0, 0.5, (n, 1))  # few, noisy labels: the fit overfits
    xv = rng.uniform(-1, 1, (40, 6))
    return TrainData(x, y, xv, np.sin(xv[:, :1] * 2))


def _dropout_net() -> nn.Module:
    g = torch.Generator().manual_seed(0)
    net = nn.Sequential(nn.Linear(6, 32), nn.ReLU(), nn.Dropout(0.2), nn.Linear(32, 1))
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.3)
    return net


def test_restored_weights_are_the_weights_at_best_step():
    cfg = TrainConfig(max_steps=300, eval_every=10, batch_size=16, lr=2e-2, restore_best=True, **STEPS)
    net = _dropout_net()
    res = train(net, _noisy_data(), cfg)
    assert 0 < res.best_epoch < len(res.val_loss) - 1  # the best check is neither first nor last
    assert res.restored_best and res.best_val_loss == min(res.val_loss)
    assert res.best_step == res.check_steps[res.best_epoch]
    # cut off by the budget, but the last tenth of the checks (3 of 30) brought no new best
    assert res.stop_reason is StopReason.MAX_STEPS
    assert res.converged == (len(res.val_loss) - 1 - res.best_epoch >= 3)
    # an independent route to the weights at best_step: the same training stopped there (a
    # constant rate, so the steps up to best_step are the same ones)
    again = _dropout_net()
    train(again, _noisy_data(), replace(cfg, max_steps=res.best_step, restore_best=False))
    for k, v in _weights(again).items():
        np.testing.assert_array_equal(_weights(net)[k], v)
    last = _dropout_net()
    train(last, _noisy_data(), replace(cfg, restore_best=False))
    assert any(not np.array_equal(v, _weights(net)[k]) for k, v in _weights(last).items())


def test_how_often_validation_is_checked_does_not_change_the_path():
    cfg = TrainConfig(max_steps=60, batch_size=16, lr=2e-2, **STEPS)
    a, b = _dropout_net(), _dropout_net()
    train(a, _noisy_data(), replace(cfg, eval_every=7))
    train(b, _noisy_data(), replace(cfg, eval_every=60))
    for k, v in _weights(a).items():
        np.testing.assert_array_equal(v, _weights(b)[k])


def test_same_seed_same_weights_in_step_mode():
    cfg = TrainConfig(max_steps=50, eval_every=10, batch_size=16, lr=2e-2, lr_schedule="cosine", seed=4, **STEPS)
    a, b = _dropout_net(), _dropout_net()
    train(a, _noisy_data(), cfg)
    train(b, _noisy_data(), cfg)
    c = _dropout_net()
    train(c, _noisy_data(), replace(cfg, seed=5))
    for k, v in _weights(a).items():
        np.testing.assert_array_equal(v, _weights(b)[k])
    assert any(not np.array_equal(v, _weights(c)[k]) for k, v in _weights(a).items())


# -- learning-rate schedules --------------------------------------------------------------------
def test_cosine_and_constant_schedules_follow_the_formula():
    T, W, lr = 100, 10, 0.01
    cos = TrainConfig(max_steps=T, warmup_steps=W, lr=lr, lr_schedule="cosine")
    const = replace(cos, lr_schedule=LRSchedule.CONSTANT)
    for t in range(T):
        warm = lr * (t + 1) / W
        assert lr_at_step(const, t) == pytest.approx(warm if t < W else lr, rel=1e-12)
        expected = warm if t < W else lr * (1 + math.cos(math.pi * (t - W) / (T - W))) / 2
        assert lr_at_step(cos, t) == pytest.approx(expected, rel=1e-12, abs=1e-15)
    assert lr_at_step(cos, W - 1) == lr_at_step(cos, W) == pytest.approx(lr)  # peak after warm-up
    assert lr_at_step(cos, 55) == pytest.approx(lr / 2)  # halfway down the cosine
    assert lr_at_step(replace(cos, warmup_steps=0), 0) == lr
    with pytest.raises(ValueError, match=r"\[0, 100\)"):
        lr_at_step(cos, T)
    with pytest.raises(ValueError, match="epoch mode"):
        lr_at_step(TrainConfig(), 0)


@pytest.mark.parametrize("T", [1, 4, 10, 37, 200])
def test_onecycle_is_torchs_onecycle_lr(T: int):
    cfg = TrainConfig(max_steps=T, lr=3e-3, lr_schedule="onecycle")
    p = nn.Parameter(torch.zeros(1))
    opt = torch.optim.Adam([p], lr=3e-3)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=3e-3, total_steps=T)
    expected = []
    for _ in range(T):
        expected.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert [lr_at_step(cfg, t) for t in range(T)] == pytest.approx(expected, rel=1e-9)


class _Gain(nn.Module):
    """ŷ = w·x with one weight w: Adam's steps can be followed by hand."""

    def __init__(self, w0: float) -> None:
        super().__init__()
        self.w = nn.Parameter(torch.tensor([w0]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.w  # (B, 1)


def _adam_by_hand(x, y, w, lrs):
    """w after full-batch Adam steps on mean((w·x − y)²), step t at learning rate lrs[t]."""
    b1, b2 = 0.9, 0.999
    m = v = 0.0
    for t, lr in enumerate(lrs, start=1):
        g = 2.0 * np.mean(x * (w * x - y))  # dL/dw
        m = b1 * m + (1 - b1) * g
        v = b2 * v + (1 - b2) * g * g
        w -= lr * (m / (1 - b1**t)) / (np.sqrt(v / (1 - b2**t)) + ADAM_EPS)
    return w


@pytest.mark.parametrize("schedule", ["constant", "cosine", "onecycle"])
def test_each_step_uses_its_scheduled_learning_rate(schedule: str):
    x = np.array([0.0, 0.5, 1.0])  # already in [0, 1]: min-max scaling leaves x and y as they are
    y = x.copy()
    T, lr, w0 = 12, 0.3, -3.0
    warm = 3 if schedule != "onecycle" else 0
    cfg = TrainConfig(max_steps=T, batch_size=3, lr=lr, lr_schedule=schedule, warmup_steps=warm, **STEPS)
    # the rates computed here, not by lr_at_step
    if schedule == "onecycle":
        lrs = []
        for t in range(T):
            p = nn.Parameter(torch.zeros(1))
            opt = torch.optim.Adam([p], lr=lr)
            s = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=T)
            for _ in range(t):
                opt.step()
                s.step()
            lrs.append(opt.param_groups[0]["lr"])
    else:
        lrs = [lr * (t + 1) / warm for t in range(warm)]
        for t in range(warm, T):
            lrs.append(lr if schedule == "constant" else lr * (1 + math.cos(math.pi * (t - warm) / (T - warm))) / 2)
    net = _Gain(w0)
    train(net, TrainData(x[:, None], y[:, None]), cfg)  # one full batch per step
    assert net.w.item() == pytest.approx(_adam_by_hand(x, y, w0, lrs), abs=1e-5)
    shifted = _adam_by_hand(x, y, w0, lrs[1:] + lrs[-1:])  # each rate one step early
    assert abs(shifted - _adam_by_hand(x, y, w0, lrs)) > 1e-3  # ... which the check above would see


def test_the_weight_average_is_returned_and_validated():
    x = np.array([0.0, 0.5, 1.0])
    y = x.copy()
    T, lr, w0, d = 12, 0.3, -3.0, 0.6
    cfg = TrainConfig(max_steps=T, batch_size=3, lr=lr, ema_decay=d, **STEPS)
    net = _Gain(w0)
    train(net, TrainData(x[:, None], y[:, None]), cfg)
    avg = w0  # the average computed here from the iterates of Adam by hand
    for t in range(1, T + 1):
        w_t = _adam_by_hand(x, y, w0, [lr] * t)
        dt = min(d, (1 + t) / (10 + t))
        avg = dt * avg + (1 - dt) * w_t
    assert net.w.item() == pytest.approx(avg, abs=1e-5)
    assert abs(avg - _adam_by_hand(x, y, w0, [lr] * T)) > 1e-2  # ... which is not the last iterate

    # with validation (and no restore), the last check's loss is that of the returned average
    xv = np.array([0.2, 0.9])
    net = _Gain(w0)
    res = train(net, TrainData(x[:, None], y[:, None], xv[:, None], xv[:, None]), replace(cfg, eval_every=4))
    w = net.w.item()
    assert res.val_loss[-1] == pytest.approx(float(np.mean((w * xv - xv) ** 2)), rel=1e-5)


# -- epoch mode ---------------------------------------------------------------------------------
def _table1_by_hand(net: nn.Module, data: TrainData, epochs: int, batch: int, lr: float, seed: int):
    """Table 1's loop written out here: shuffle from seed + 1, dropout from seed + 2, Adam (ε of
    Keras), MSE, the last batch of an epoch holds the rest; validation after every epoch."""
    sx, sy = MinMaxScaler(allow_constant=True).fit(data.x), MinMaxScaler(allow_constant=True).fit(data.y)
    x = torch.as_tensor(sx.transform(data.x), dtype=torch.float32)
    y = torch.as_tensor(sy.transform(data.y), dtype=torch.float32)
    xv = torch.as_tensor(sx.transform(data.x_val), dtype=torch.float32)
    yv = torch.as_tensor(sy.transform(data.y_val), dtype=torch.float32)
    val = []
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed + 2)
        g = torch.Generator().manual_seed(seed + 1)
        opt = torch.optim.Adam(net.parameters(), lr=lr, eps=ADAM_EPS, fused=True)
        for _ in range(epochs):
            net.train()
            order = torch.randperm(x.shape[0], generator=g)
            for a in range(0, x.shape[0], batch):
                idx = order[a : a + batch]
                loss = torch.mean((net(x[idx]) - y[idx]) ** 2)
                opt.zero_grad()
                loss.backward()
                opt.step()
            net.eval()
            with torch.no_grad():
                val.append(float(torch.mean((net(xv) - yv) ** 2)))
    return val


def test_epoch_mode_is_table_1s_loop_bit_for_bit():
    data = _noisy_data(n=120)
    cfg = TrainConfig(epochs=7, batch_size=16, lr=1e-2, seed=2, **STEPS)  # 120 samples: 8 batches, the last of 8
    a, b = _dropout_net(), _dropout_net()
    res = train(a, data, cfg)
    val = _table1_by_hand(b, data, 7, 16, 1e-2, 2)
    for k, v in _weights(a).items():
        np.testing.assert_array_equal(v, _weights(b)[k])
    assert res.val_loss == pytest.approx(val, rel=1e-5)  # validated after every epoch
    assert res.steps == 7 * 8 and res.check_steps == [8 * (e + 1) for e in range(7)]
    assert res.stop_reason is StopReason.EPOCHS and res.epochs == 7.0 and res.batch_size == 16
    assert res.best_step == 8 * (res.best_epoch + 1)


def test_paper_preset_is_epoch_mode():
    for kind in ("mapping", "kin", "encoder"):
        cfg = preset_config(Preset.PAPER, kind)
        assert cfg.max_steps is None and not cfg.step_mode and cfg.epochs == 200
        assert cfg.lr_schedule is LRSchedule.CONSTANT and cfg.warmup_steps == 0


# -- configuration ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        (dict(max_steps=0), "max_steps must be an integer >= 1"),
        (dict(max_steps=2.5), "max_steps must be an integer >= 1"),
        (dict(max_steps=10, min_steps=20), r"min_steps \(20\) must not exceed max_steps \(10\)"),
        (dict(max_steps=10, min_steps=-1), "min_steps must be an integer >= 0"),
        (dict(max_steps=10, eval_every=0), "eval_every must be None or an integer >= 1"),
        (dict(max_steps=10, lr_schedule="linear"), "lr_schedule must be one of constant, cosine, onecycle"),
        (dict(max_steps=10, warmup_steps=10), r"warmup_steps \(10\) must be below max_steps \(10\)"),
        (dict(max_steps=10, warmup_steps=-2), "warmup_steps must be an integer >= 0"),
        (dict(max_steps=10, warmup_steps=2, lr_schedule="onecycle"), "warmup_steps must be 0 with"),
        (dict(eval_every=5), "eval_every=5 apply to step mode only; set max_steps"),
        (dict(lr_schedule="cosine", min_steps=3), "min_steps=3, lr_schedule=.*step mode only"),
        (dict(epochs=None), "epochs must be an integer >= 1"),
    ],
)
def test_step_fields_are_validated(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        TrainConfig(**kwargs)


def test_step_config_round_trips_and_has_no_epochs():
    cfg = TrainConfig(max_steps=300, min_steps=100, eval_every=25, lr_schedule="onecycle", epochs=50)
    assert cfg.epochs is None and cfg.lr_schedule is LRSchedule.ONECYCLE
    d = cfg.to_dict()
    assert json.loads(json.dumps(d)) == d and d["lr_schedule"] == "onecycle"
    assert TrainConfig.from_dict(d) == cfg


# -- the encoder's collapsed blocks (step mode) ---------------------------------------------------
def _encoder_net(norm: str, pooling: str, **cfg) -> EncoderNet:
    net = EncoderNet(10, EncoderConfig(norm=norm, pooling=pooling, **cfg), torch.Generator().manual_seed(1))
    g = torch.Generator().manual_seed(2)
    with torch.no_grad():  # biases away from their zero start, so that every block does something
        for name, p in net.named_parameters():
            if name.endswith("bias"):
                p.add_(torch.randn(p.shape, generator=g) * 0.3)
    return net.train()


def _out_and_grads(net: EncoderNet, x: torch.Tensor, collapsed: bool, seed: int = 5):
    net.collapsed_training = collapsed
    net.zero_grad()
    torch.manual_seed(seed)
    out = net(x)  # (B, 1)
    torch.mean((out - 0.3) ** 2).backward()
    grads = {k: (p.grad.clone() if p.grad is not None else torch.zeros_like(p)) for k, p in net.named_parameters()}
    return out.detach(), grads


@pytest.mark.parametrize("norm", ["pre", "post"])
@pytest.mark.parametrize("pooling", ["channels", "time"])
def test_collapsed_blocks_equal_the_modules_from_the_same_random_state(norm: str, pooling: str):
    net = _encoder_net(norm, pooling)
    for b in net.blocks:  # the one dropout drawn another way (a binomial per row): off here
        b.attn.dropout = 0.0
    x = torch.rand(32, 10, 1, generator=torch.Generator().manual_seed(3))
    a, ga = _out_and_grads(net, x, collapsed=False)
    b, gb = _out_and_grads(net, x, collapsed=True)
    torch.testing.assert_close(b, a, rtol=0, atol=1e-6)
    for k in ga:
        torch.testing.assert_close(gb[k], ga[k], rtol=1e-4, atol=2e-5, msg=k)
    c, _ = _out_and_grads(net, x, collapsed=True, seed=6)
    assert not torch.allclose(c, b)  # ... and the dropout masks did act


def test_kept_row_sums_are_binomial():
    T, p = 10, 0.25
    torch.manual_seed(0)
    rows = kept_row_sums(3000, 4, T, p)  # (3000, 4, 10)
    assert rows.shape == (3000, 4, T)
    k = rows.double() * T * (1 - p)
    np.testing.assert_allclose(k.numpy(), np.rint(k.numpy()), atol=1e-5)  # K / (T(1 − p)), K whole
    counts = np.bincount(np.rint(k.numpy()).astype(int).ravel(), minlength=T + 1)
    pmf = np.array([math.comb(T, j) * (1 - p) ** j * p ** (T - j) for j in range(T + 1)])
    expected = pmf * counts.sum()
    big = expected > 5  # chi-square over the cells with enough expected counts
    chi2 = float(np.sum((counts[big] - expected[big]) ** 2 / expected[big]))
    assert chi2 < 30.0  # df ≤ 10: P(χ² > 30) < 0.001


@pytest.mark.parametrize("norm", ["pre", "post"])
def test_collapsed_blocks_give_the_modules_output_distribution(norm: str):
    net = _encoder_net(norm, "channels")
    x = torch.rand(1, 10, 1, generator=torch.Generator().manual_seed(3)).expand(20000, 10, 1).contiguous()
    with torch.no_grad():
        torch.manual_seed(0)
        net.collapsed_training = False
        a = net(x)[:, 0].double()  # 20 000 dropout draws for one window
        net.collapsed_training = True
        b = net(x)[:, 0].double()
    se = math.sqrt((a.var() + b.var()) / 20000)
    assert abs(float(a.mean() - b.mean())) < 4 * se
    assert float(b.std() / a.std()) == pytest.approx(1.0, abs=0.03)


def test_only_a_step_budget_trains_the_encoder_through_the_collapsed_blocks():
    tr, va, _ = _slow_sines(200)
    step = EncoderPredictor(8, 1, TINY_ENC, TrainConfig(max_steps=3, batch_size=32, **STEPS)).fit([tr], [va])
    epoch = EncoderPredictor(8, 1, TINY_ENC, TrainConfig(epochs=1, batch_size=32, **STEPS)).fit([tr], [va])
    assert step.net_.collapsed_training and not epoch.net_.collapsed_training


# -- a small recording --------------------------------------------------------------------------
def _slow_sines(n: int = 600, seed: int = 0) -> tuple[Series, Series, Series]:
    """Three sinusoids of 0.4–1.7 Hz (the speeds of a hand closing on an object; rad) with small
    noise at 30 frames/s, split 0.8 / 0.1 / 0.1 in time: train, validation, test."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 30.0
    psi = 0.5 * np.sin(2 * np.pi * 0.4 * t) + 0.3 * np.sin(2 * np.pi * 0.9 * t + 1.0)
    psi += 0.15 * np.sin(2 * np.pi * 1.7 * t + 2.0)
    z = psi + rng.normal(0, 0.002, n)
    a, b = int(0.8 * n), int(0.9 * n)
    parts = (slice(0, a), slice(a, b), slice(b, n))
    return tuple(Series(t[s], z[s], ("vis",), psi[s], name=f"part{i}") for i, s in enumerate(parts))


def _rmse_vs_persistence(enc: EncoderPredictor, test: Series) -> tuple[float, float]:
    m, r = enc.lookahead, enc.window
    pred = enc.predict_series(test)
    n = np.arange(r - 1, len(test) - m)  # frames with a full window and a target
    target = test.psi[n + m]
    return (float(np.sqrt(np.mean((pred[n] - target) ** 2))), float(np.sqrt(np.mean((test.z[n, 0] - target) ** 2))))


OLD_STANDARD = TrainConfig(epochs=20, batch_size=128, lr=2e-3, patience=4, restore_best=True, grad_clip=1.0, stride=4)


#: A step budget of a few seconds (400 steps of 128, ≈ 110 epochs of the 470 training windows)
SMALL_BUDGET = TrainConfig(
    max_steps=400, eval_every=20, batch_size=128, lr=3e-3, lr_schedule="cosine", ema_decay=0.99,
    restore_best=True, grad_clip=1.0, **STEPS,
)  # fmt: skip


@pytest.mark.parametrize(
    ("cfg", "ratio"),
    [
        pytest.param(SMALL_BUDGET, 0.8, id="400-steps"),
        pytest.param(preset_config("standard", "encoder", progress=False), 0.5, id="standard", marks=pytest.mark.slow),
    ],
)
def test_a_600_frame_recording_is_learned_under_a_step_budget(cfg: TrainConfig, ratio: float):
    tr, va, te = _slow_sines()
    old = EncoderPredictor(10, 1, train_config=replace(OLD_STANDARD, progress=False, threads=1)).fit([tr], [va])
    old_rmse, persistence = _rmse_vs_persistence(old, te)
    assert old_rmse > persistence  # the epoch schedule: a few steps on 600 frames, worse than persistence
    assert old.training_summary()["steps"] <= 20
    enc = EncoderPredictor(10, 1, train_config=cfg).fit([tr], [va])
    rmse, _ = _rmse_vs_persistence(enc, te)
    assert rmse < ratio * persistence
    s = enc.training_summary()
    assert s["steps"] >= cfg.min_steps and s["epochs"] > 100
    assert s["val_mse"] < s["val_mse_persistence"]


# -- training_summary ---------------------------------------------------------------------------
def _val_windows_by_hand(series: list[Series], r: int, m: int):
    """(frame index lists, last finite observation, target) of every validation window, from
    the raw observations: a window ends at n ≥ r − 1, has a finite target ψ[n + m] and a finite
    observation at or before n."""
    out = []
    for s in series:
        z = s.z[:, 0]
        for n in range(r - 1, len(s) - m):
            seen = np.flatnonzero(np.isfinite(z[: n + 1]))
            if seen.size == 0 or not np.isfinite(s.psi[n + m]):
                continue
            out.append((s.name, n, z[seen[-1]], s.psi[n + m]))
    return out


def test_encoder_training_summary_against_hand_computations():
    rng = np.random.default_rng(5)

    def series(n, phase, name):
        t = np.arange(n) / 30.0
        psi = np.sin(2 * np.pi * 0.3 * t + phase)
        z = psi + rng.normal(0, 0.01, n)
        z[rng.random(n) < 0.15] = np.nan  # missing observations: persistence holds the last one
        z[:4] = np.nan  # a session that starts unobserved
        psi[rng.random(n) < 0.05] = np.nan  # frames without a reference
        return Series(t, z, ("vis",), psi, name=name)

    train_s = [series(300, 0.0, "a"), series(250, 1.0, "b")]
    val_s = [series(90, 2.0, "v1"), series(70, 3.0, "v2")]
    r, m = 8, 2
    cfg = TrainConfig(
        max_steps=60, eval_every=15, batch_size=32, lr=3e-3, patience=3, restore_best=True, stride=2, **STEPS
    )
    enc = EncoderPredictor(r, m, TINY_ENC, cfg).fit(train_s, val_s)
    s = enc.training_summary()
    assert json.loads(json.dumps(s, allow_nan=False)) == s  # JSON-able as it is

    n_train = len(_val_windows_by_hand(train_s, r, m))  # the same rule makes the training windows
    assert s["n_train"] == len(range(0, n_train, 2)) and s["batch_size"] == 32
    assert s["steps"] == enc.train_result_.steps and s["epochs"] == pytest.approx(s["steps"] * 32 / s["n_train"])
    assert s["stop_reason"] == enc.train_result_.stop_reason.value
    assert s["best_step"] == enc.train_result_.check_steps[int(np.argmin(enc.train_result_.val_loss))]

    wins = _val_windows_by_hand(val_s, r, m)
    assert s["n_val"] == len(wins)
    last = np.array([w[2] for w in wins])
    target = np.array([w[3] for w in wins])
    assert s["val_mse_persistence"] == pytest.approx(np.mean((last - target) ** 2), rel=1e-12)
    pred = {sr.name: enc.predict_series(sr) for sr in val_s}  # ψ̂[n + m] made at frame n
    forecast = np.array([pred[name][n] for name, n, _, _ in wins])
    assert s["val_mse"] == pytest.approx(np.mean((forecast - target) ** 2), rel=1e-5)
    # restored best weights: the final forecasts' MSE is the best check's, unscaled
    scale2 = float(enc.x_scaler_.scale_) ** 2
    assert s["val_mse"] == pytest.approx(s["best_val_loss"] * scale2, rel=1e-4)


def test_summary_without_validation_and_in_epoch_mode():
    rng = np.random.default_rng(0)
    q = rng.uniform(-1, 1, (200, 16))
    psi = np.sin(q[:, 0])
    cfg = TrainConfig(max_steps=25, eval_every=10, batch_size=64, lr=1e-2, **STEPS)
    kin = KinRegressor(KinConfig((8,)), cfg).fit(q, psi)
    s = kin.training_summary()
    assert s["stop_reason"] == "no_validation" and s["best_val_loss"] is None and not s["converged"]
    assert s["steps"] == s["best_step"] == 25 and s["epochs"] == pytest.approx(25 * 64 / 200)
    assert "val_mse" not in s

    g = rng.uniform(0, 1, (90, 11))
    a = np.tanh(g @ rng.uniform(-1, 1, (11, 16)))
    net = MappingNet(MappingConfig(hidden=6), TrainConfig(epochs=3, batch_size=32, lr=1e-2, **STEPS))
    s = net.fit(g[:70], a[:70], val=(g[70:], a[70:])).training_summary()
    assert s["steps"] == 3 * 3 and s["epochs"] == 3.0 and s["stop_reason"] == "epochs"  # ⌈70 / 32⌉ = 3
    assert s["best_val_loss"] == min(net.train_result_.val_loss)


def test_summary_of_an_unfitted_or_loaded_model(tmp_path):
    with pytest.raises(RuntimeError, match="not fitted"):
        EncoderPredictor(8, 1, TINY_ENC).training_summary()
    tr, va, _ = _slow_sines(300)
    cfg = TrainConfig(max_steps=10, batch_size=32, lr=1e-2, **STEPS)
    enc = EncoderPredictor(8, 1, TINY_ENC, cfg).fit([tr], [va])
    assert enc.training_summary()["val_mse"] is not None
    save_checkpoint(enc, tmp_path / "e")
    loaded = load_checkpoint(tmp_path / "e")
    s = loaded.training_summary()
    assert set(s) == set(enc.training_summary()) and all(v is None for v in s.values())
