"""The one training function, the presets and the checkpoints."""

from __future__ import annotations

import json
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
from models.checkpoint import FORMAT, checkpoint_paths
from models.kin import KinMLP
from models.training import ADAM_EPS, ScalingMode

torch.set_num_threads(1)

FAST = TrainConfig(epochs=3, batch_size=32, lr=1e-2, threads=1, progress=False)
TINY_ENC = EncoderConfig(key_dim=4, num_heads=2, ff_dim=2, num_blocks=1, mlp_units=(8,))


def kin_data(n=300, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-1, 1, (n, 16))
    return q, np.sin(q[:, 0]) + 0.5 * q[:, 3]


def sine_series(n=400, phase=0.0, name="s"):
    t = np.arange(n) * 0.02
    z = np.sin(2 * np.pi * 0.4 * t + phase)
    return Series(t, z, ("vis",), z, name=name)


# -- train --------------------------------------------------------------------------------------
def test_same_seed_same_weights_bit_for_bit():
    q, psi = kin_data()
    a = KinRegressor(KinConfig((8,)), replace(FAST, seed=3)).fit(q, psi)
    b = KinRegressor(KinConfig((8,)), replace(FAST, seed=3)).fit(q, psi)
    c = KinRegressor(KinConfig((8,)), replace(FAST, seed=4)).fit(q, psi)
    for k, v in a.net_.state_dict().items():
        assert torch.equal(v, b.net_.state_dict()[k]), k
    assert any(not torch.equal(v, c.net_.state_dict()[k]) for k, v in a.net_.state_dict().items())


def test_same_seed_same_weights_with_dropout():
    """Dropout draws from a forked global generator seeded by the config: reproducible, and
    the caller's global random state is left untouched."""
    tr = [sine_series()]
    cfg = replace(TINY_ENC, dropout=0.3, mlp_dropout=0.3)
    state = torch.random.get_rng_state()
    a = EncoderPredictor(8, 1, cfg, FAST).fit(tr)
    assert torch.equal(state, torch.random.get_rng_state())
    b = EncoderPredictor(8, 1, cfg, FAST).fit(tr)
    for k, v in a.net_.state_dict().items():
        assert torch.equal(v, b.net_.state_dict()[k]), k


def test_scalers_are_fitted_on_training_data_only():
    q, psi = kin_data()
    qv, pv = q * 10.0, psi * 10.0 + 5.0  # validation far outside the training range
    kin = KinRegressor(KinConfig((8,)), FAST).fit(q, psi, val=(qv, pv))
    np.testing.assert_array_equal(kin.x_scaler_.min_, q.min(axis=0))
    np.testing.assert_array_equal(kin.x_scaler_.scale_, q.max(axis=0) - q.min(axis=0))
    np.testing.assert_array_equal(kin.y_scaler_.min_, psi.min())
    assert kin.train_result_.n_val == len(pv)

    tr = [sine_series()]
    va = Series(tr[0].t, tr[0].z[:, 0] * 4 + 3, ("vis",), tr[0].psi * 4 + 3)
    enc = EncoderPredictor(8, 1, TINY_ENC, FAST).fit(tr, [va])
    z = tr[0].z[:, 0]
    assert float(enc.x_scaler_.min_) == z.min()
    assert float(enc.x_scaler_.scale_) == z.max() - z.min()
    assert enc.y_scaler_ is enc.x_scaler_  # one scale for the window and its target


def test_early_stopping_restores_the_best_weights():
    rng = np.random.default_rng(1)
    x = rng.uniform(-1, 1, (200, 16))
    y = x[:, :1] * 2
    xv = rng.uniform(-1, 1, (100, 16))
    yv = -xv[:, :1] * 2  # the opposite relation: validation gets worse as training learns
    net = KinMLP(KinConfig((16,)), torch.Generator().manual_seed(0))
    cfg = TrainConfig(epochs=40, batch_size=20, lr=1e-2, patience=3, restore_best=True,
                      threads=1, progress=False)
    res = train(net, TrainData(x, y, xv, yv), cfg)
    assert res.stopped_early and res.epochs_run < 40
    assert res.epochs_run == res.best_epoch + 1 + cfg.patience
    assert res.restored_best
    # the restored weights give the best validation loss that was recorded
    xs = torch.as_tensor(res.x_scaler.transform(xv), dtype=torch.float32)
    ys = torch.as_tensor(res.y_scaler.transform(yv), dtype=torch.float32)
    with torch.no_grad():
        loss = float(torch.mean((net(xs) - ys) ** 2))
    assert loss == pytest.approx(min(res.val_loss), rel=1e-5)


def test_no_early_stopping_runs_every_epoch_and_keeps_the_last_weights():
    q, psi = kin_data()
    kin = KinRegressor(KinConfig((8,)), replace(FAST, epochs=5))
    res = kin.fit(q[:200], psi[:200], val=(q[200:], psi[200:])).train_result_
    assert res.epochs_run == 5 and not res.stopped_early and not res.restored_best
    assert len(res.train_loss) == len(res.val_loss) == 5


def test_early_stopping_without_validation_warns_and_runs_all_epochs():
    q, psi = kin_data()
    with pytest.warns(RuntimeWarning, match="validation"):
        kin = KinRegressor(KinConfig((8,)), replace(FAST, patience=1, restore_best=True)).fit(q, psi)
    assert kin.train_result_.epochs_run == FAST.epochs


class _Gain(nn.Module):
    """ŷ = w·x with one weight w: a model whose Adam steps can be followed by hand."""

    def __init__(self, w0: float) -> None:
        super().__init__()
        self.w = nn.Parameter(torch.tensor([w0]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.w  # (B, 1)


def _adam_by_hand(x, y, w, steps, lr, clip):
    """w after ``steps`` full-batch Adam steps on mean((w·x − y)²), the gradient clipped to
    norm ``clip`` first as torch's ``clip_grad_norm_`` does (× clip / (|g| + 1e-6), at most 1)."""
    b1, b2 = 0.9, 0.999  # Adam's defaults; ε is Keras' (ADAM_EPS)
    m = v = 0.0
    for t in range(1, steps + 1):
        g = 2.0 * np.mean(x * (w * x - y))  # dL/dw
        if clip is not None:
            g *= min(1.0, clip / (abs(g) + 1e-6))
        m = b1 * m + (1 - b1) * g
        v = b2 * v + (1 - b2) * g * g
        w -= lr * (m / (1 - b1**t)) / (np.sqrt(v / (1 - b2**t)) + ADAM_EPS)
    return w


def test_gradient_clipping_changes_adams_steps_as_computed_by_hand():
    # Adam divides by the root of its running mean of squared gradients (β2 = 0.999: a long
    # memory), so it ignores a constant scale of the gradient but not clipping, which changes the
    # gradients' sizes relative to each other. Unclipped, the large gradients far from the optimum
    # w = 1 stay in that mean while the gradient shrinks, so the steps shrink; clipped to a norm
    # below every gradient's, each gradient has norm c and each step is lr·c/(c + ε) ≈ lr.
    x = np.array([0.0, 0.5, 1.0])  # already in [0, 1]: min-max scaling leaves x and y as they are
    y = x.copy()
    w0, steps, lr, clip = -3.0, 15, 0.2, 0.05
    learned = {}
    for c in (None, clip):
        net = _Gain(w0)
        cfg = TrainConfig(epochs=steps, batch_size=3, lr=lr, grad_clip=c, threads=1, progress=False)
        train(net, TrainData(x[:, None], y[:, None]), cfg)  # one full batch per epoch: one step
        learned[c] = net.w.item()
        assert learned[c] == pytest.approx(_adam_by_hand(x, y, w0, steps, lr, c), abs=1e-6)
    assert learned[clip] == pytest.approx(w0 + steps * lr, abs=1e-4)  # 15 steps of lr
    assert learned[None] < learned[clip] - 0.15  # unclipped: shorter steps, not as far


def test_threads_are_restored_and_cuda_is_refused_clearly():
    q, psi = kin_data(64)
    torch.set_num_threads(1)
    KinRegressor(KinConfig((4,)), replace(FAST, threads=2)).fit(q, psi)
    assert torch.get_num_threads() == 1
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="cuda"):
            KinRegressor(KinConfig((4,)), replace(FAST, device="cuda")).fit(q, psi)


def test_train_data_refuses_nan_and_mismatched_shapes():
    with pytest.raises(ValueError, match="finite"):
        TrainData(np.array([[np.nan]]), np.array([[1.0]]))
    with pytest.raises(ValueError, match="same N"):
        TrainData(np.zeros((3, 2)), np.zeros((2, 1)))
    with pytest.raises(ValueError, match="both"):
        TrainData(np.zeros((3, 2)), np.zeros((3, 1)), x_val=np.zeros((1, 2)))
    with pytest.raises(ValueError, match="constant"):
        TrainData(np.ones((3, 2)), np.ones((3, 1)), scaling=ScalingMode.SHARED).fit_scalers()


# -- presets ------------------------------------------------------------------------------------
def test_paper_preset_is_table_1():
    for kind in ("mapping", "kin", "encoder"):
        cfg = preset_config(Preset.PAPER, kind)
        assert (cfg.epochs, cfg.batch_size, cfg.lr) == (200, 16, 1e-4)
        assert cfg.patience is None and not cfg.restore_best and cfg.grad_clip is None
        assert cfg.stride == 1


def test_presets_are_cheaper_in_order_and_errors_list_the_options():
    n_world = 17_000  # training samples of the default world, where paper's 200 epochs cost the most
    for kind in ("mapping", "kin", "encoder"):
        q, s, p = (preset_config(x, kind) for x in ("quick", "standard", "paper"))
        assert q.step_mode and s.step_mode and not p.step_mode  # quick, standard: budgets of steps
        cost = [q.max_steps * q.batch_size, s.max_steps * s.batch_size, p.epochs * n_world]  # samples
        assert cost == sorted(cost)
        assert q.max_steps < s.max_steps and q.min_steps <= s.min_steps
        for c in (q, s):  # early stopping on validation, the best (averaged) weights kept
            assert c.patience is not None and c.restore_best and 0 < c.min_steps < c.max_steps
    assert preset_config("standard", "kin", seed=5).seed == 5
    with pytest.raises(ValueError, match="quick, standard, paper"):
        preset_config("fast", "kin")
    with pytest.raises(ValueError, match="mapping, kin, encoder"):
        preset_config("quick", "lstm")


# -- checkpoints --------------------------------------------------------------------------------
def fitted_models():
    q, psi = kin_data()
    rng = np.random.default_rng(2)
    g = rng.uniform(0, 1, (200, 11))
    a = np.tanh(g @ rng.uniform(-1, 1, (11, 16)))
    return {
        "kin": (KinRegressor(KinConfig((8,)), FAST).fit(q, psi), q[:20]),
        "map": (MappingNet(MappingConfig(hidden=6), FAST).fit(g, a), g[:20]),
        "enc": (EncoderPredictor(8, 2, TINY_ENC, FAST).fit([sine_series()]), sine_series(120)),
    }


def predict(model, x):
    return model.predict_series(x) if isinstance(model, EncoderPredictor) else model.predict(x)


def test_checkpoint_round_trip_reproduces_predictions_exactly(tmp_path):
    for key, (model, x) in fitted_models().items():
        path = save_checkpoint(model, tmp_path / key)
        weights, meta = checkpoint_paths(tmp_path / key)
        assert path == meta and weights.is_file()
        doc = json.loads(meta.read_text())
        assert doc["format"] == FORMAT and doc["arch"] == model.arch
        assert {"torch", "teleop-intent", "safetensors"} <= set(doc["versions"])
        assert doc["train"]["epochs_run"] == FAST.epochs
        loaded = load_checkpoint(tmp_path / key)
        assert type(loaded) is type(model) and loaded.get_params() == model.get_params()
        np.testing.assert_array_equal(predict(loaded, x), predict(model, x))
        again = type(model).load(meta)  # by class, through the JSON path
        np.testing.assert_array_equal(predict(again, x), predict(model, x))
    assert not list(tmp_path.glob(".*tmp"))  # no temporary file left behind


def test_encoder_checkpoint_keeps_window_lookahead_and_name(tmp_path):
    model, x = fitted_models()["enc"]
    model.name = "Encoder[vis]"
    model.save(tmp_path / "e.safetensors")
    loaded = EncoderPredictor.load(tmp_path / "e")
    assert (loaded.window, loaded.lookahead, loaded.name) == (8, 2, "Encoder[vis]")
    assert loaded.config == model.config
    loaded.reset()
    steps = np.array([loaded.step(v) for v in x.z[:, 0]])
    np.testing.assert_allclose(steps, model.predict_series(x), atol=1e-6, equal_nan=True)


def test_mismatched_checkpoints_are_refused_clearly(tmp_path):
    models = fitted_models()
    kin, _ = models["kin"]
    enc, _ = models["enc"]
    kin.save(tmp_path / "kin")
    enc.save(tmp_path / "enc")
    with pytest.raises(ValueError, match="holds a KinRegressor.*not a EncoderPredictor"):
        EncoderPredictor.load(tmp_path / "kin")
    with pytest.raises(ValueError, match="window: checkpoint 8, model 20"):
        load_checkpoint(tmp_path / "enc", expect=EncoderPredictor(20, 2, TINY_ENC))
    with pytest.raises(ValueError, match="config.key_dim: checkpoint 4, model 256"):
        load_checkpoint(tmp_path / "enc", expect=EncoderPredictor(8, 2))
    # weights of another save beside this JSON
    (tmp_path / "kin.safetensors").replace(tmp_path / "enc.safetensors")
    with pytest.raises(ValueError, match="SHA-256"):
        load_checkpoint(tmp_path / "enc")


def test_checkpoint_whose_weights_do_not_fit_its_architecture(tmp_path):
    kin, _ = fitted_models()["kin"]
    kin.save(tmp_path / "k")
    meta = tmp_path / "k.json"
    doc = json.loads(meta.read_text())
    doc["params"]["config"]["hidden"] = [9]  # claims another width than the weights have
    meta.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=r"do not fit a KinRegressor.*shape mismatches"):
        load_checkpoint(tmp_path / "k")
    doc["format"] = "something-else"
    meta.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="not a teleop-intent-checkpoint/1"):
        load_checkpoint(tmp_path / "k")
    doc.update(format=FORMAT, arch="LSTM")
    meta.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="unknown architecture 'LSTM'; known: EncoderPredictor"):
        load_checkpoint(tmp_path / "k")
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "absent")


def test_unfitted_model_cannot_be_saved(tmp_path):
    with pytest.raises(RuntimeError, match="not fitted"):
        save_checkpoint(KinRegressor(), tmp_path / "x")


def test_kin_predict_one_equals_predict():
    q, psi = kin_data()
    kin = KinRegressor(KinConfig((8,)), FAST).fit(q, psi)
    batch = kin.predict(q[:10])
    assert [kin.predict_one(row) for row in q[:10]] == pytest.approx(batch.tolist(), abs=1e-6)
    assert kin.predict(q[0]).shape == ()
