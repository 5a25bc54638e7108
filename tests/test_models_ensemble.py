"""StackingEnsemble and the paper pipeline."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from estimators import BasePredictor, Series
from models import (
    EncoderConfig,
    EncoderPredictor,
    PaperPipeline,
    Preset,
    StackingEnsemble,
    TrainConfig,
    fit_paper_pipeline,
)

torch.set_num_threads(1)

TINY = EncoderConfig(key_dim=4, num_heads=2, ff_dim=2, num_blocks=1, mlp_units=(16,),
                     dropout=0.0, mlp_dropout=0.0)
FAST = TrainConfig(epochs=2, batch_size=64, lr=1e-2, threads=1, progress=False)


class Echo(BasePredictor):
    """ψ̂[n + m] = gain · z[n] + offset, learning nothing but how often it was fitted."""

    def __init__(self, gain=1.0, offset=0.0, name="echo"):
        self.gain, self.offset, self.name, self.lookahead = gain, offset, name, 1
        self.fits = 0
        self.seen_train: list[str] = []

    def _fit(self, train, val):
        self.fits += 1
        self.seen_train = [s.name for s in train]

    def _reset(self):
        self.last = np.nan

    def _step(self, z):
        return self.gain * float(z) + self.offset


def two_stream(n, rng, name, alpha, beta, noise=0.0):
    a, b = rng.standard_normal(n), rng.standard_normal(n)
    psi = alpha * a + beta * b + noise * rng.standard_normal(n)
    return Series(np.arange(n) * 0.02, np.stack([a, b], axis=1), ("vis", "kin"), psi, name=name)


def test_recovers_known_weights_from_synthetic_predictions():
    rng = np.random.default_rng(0)
    val = [two_stream(300, rng, "v0", 0.7, 0.4), two_stream(200, rng, "v1", 0.7, 0.4)]
    train = [two_stream(300, rng, "t0", -5.0, 9.0)]  # another relation: must not be used
    ens = StackingEnsemble([(Echo(), "vis"), (Echo(), "kin")]).fit(train, val)
    np.testing.assert_allclose(ens.coef_, [0.7, 0.4], atol=1e-12)
    assert ens.intercept_ == 0.0 and ens.n_fit_ == 500
    biased = StackingEnsemble([(Echo(), "vis"), (Echo(), "kin")], bias=True)
    val_b = [Series(s.t, s.z, s.streams, s.psi + 0.25, name=s.name) for s in val]
    biased.fit(train, val_b)
    np.testing.assert_allclose([*biased.coef_, biased.intercept_], [0.7, 0.4, 0.25], atol=1e-12)
    assert set(biased.weights()) == {"echo[vis]", "echo[kin]", "bias"}


def test_bases_are_fitted_on_train_and_weights_on_val():
    rng = np.random.default_rng(1)
    b1, b2 = Echo(2.0), Echo(-1.0)
    train = [two_stream(50, rng, "train", 1, 1)]
    val = [two_stream(80, rng, "val", 1, 1)]
    ens = StackingEnsemble([(b1, "vis"), (b2, "kin")]).fit(train, val)
    assert b1.fits == b2.fits == 1 and b1.seen_train == ["train"]
    np.testing.assert_allclose(ens.coef_, [0.5, -1.0], atol=1e-12)  # on the bases' outputs
    with pytest.raises(ValueError, match="validation split"):
        StackingEnsemble([(Echo(), "vis")]).fit(train)
    pre = StackingEnsemble([(b1, "vis"), (b2, "kin")], fit_bases=False).fit(train, val)
    assert b1.fits == 1 and pre.coef_ is not None


def test_predict_series_equals_the_step_loop_and_streams_are_picked_by_name():
    rng = np.random.default_rng(2)
    val = [two_stream(100, rng, "v", 0.3, 0.6)]
    ens = StackingEnsemble([(Echo(1.0, 0.1), "kin"), (Echo(2.0), "vis")]).fit(val, val)
    assert ens.streams == ("kin", "vis") and ens.n_streams == 2
    s = two_stream(60, rng, "s", 1, 1)
    swapped = s.select("kin", "vis")
    ens.reset()
    loop = np.array([ens.step(row) for row in swapped.z])  # step takes ens.streams order
    np.testing.assert_allclose(ens.predict_series(s), loop, atol=1e-12)
    np.testing.assert_allclose(ens.predict_series(swapped), loop, atol=1e-12)
    with pytest.raises(ValueError, match="missing"):
        ens.predict_series(Series(s.t, s.z[:, 0], ("vis",)))


def test_input_errors():
    with pytest.raises(TypeError, match="pairs"):
        StackingEnsemble([Echo()])
    e = Echo()
    e.lookahead = 3
    with pytest.raises(ValueError, match="lookaheads"):
        StackingEnsemble([(Echo(), "vis"), (e, "kin")])
    with pytest.raises(ValueError, match="reads 1 stream"):
        StackingEnsemble([(Echo(), ("vis", "kin"))])


def test_ensemble_of_encoders_equals_its_step_loop():
    t = np.arange(600) * 0.02
    a = np.sin(2 * np.pi * 0.3 * t)
    z = np.stack([a + 0.01 * np.sin(37 * t), a], axis=1)
    z[100:110, 0] = np.nan
    s = Series(t, z, ("vis", "kin"), a)
    e1, e2 = EncoderPredictor(6, 1, TINY, FAST), EncoderPredictor(9, 1, TINY, FAST)
    ens = StackingEnsemble([(e1, "vis"), (e2, "kin")])
    ens.fit([Series(t[:400], z[:400], s.streams, a[:400])], [Series(t[400:], z[400:], s.streams, a[400:])])
    ens.reset()
    loop = np.array([ens.step(row) for row in z])
    np.testing.assert_allclose(ens.predict_series(s), loop, atol=1e-5, equal_nan=True)



# -- the paper pipeline ---------------------------------------------------------------------
def fake_sessions(rng, n_sessions=3, n=260):
    """Sessions with a ψ that the Allegro joints determine (ψ = q₀ − q₅) and a noisy ψ_vis."""
    out = []
    for i in range(n_sessions):
        t = np.arange(n) / 30
        q = 0.4 + 0.3 * np.sin(t[:, None] * rng.uniform(0.5, 2, 16) + rng.uniform(0, 6, 16))
        psi = q[:, 0] - q[:, 5]
        vis = psi + 0.01 * rng.standard_normal(n)
        vis[rng.random(n) < 0.05] = np.nan
        out.append(SimpleNamespace(t=t, psi=psi, psi_vis=vis, q_arh=q, name=f"s{i}", object="cuboid"))
    return out


def test_paper_pipeline_trains_and_its_step_equals_the_series():
    rng = np.random.default_rng(3)
    train, val = fake_sessions(rng), fake_sessions(rng, 1)
    pipe = fit_paper_pipeline(train, val, Preset.QUICK, encoder_config=TINY, progress=False,
                              window_vis=5, window_kin=8)
    assert isinstance(pipe, PaperPipeline)
    assert set(pipe.fit_s) >= {"KinRegressor", "Encoder[vis]", "Encoder[kin]"}
    assert pipe.encoder_vis.window == 5 and pipe.encoder_kin.window == 8
    test = fake_sessions(rng, 1)[0]
    s = pipe.series(test)
    assert s.streams == ("vis", "kin") and s.z.shape == (260, 2)
    np.testing.assert_allclose(s.z[:, 1], pipe.kin.predict(test.q_arh))
    whole = pipe.predict_session(test)
    pipe.reset()
    loop = np.array([pipe.step(v, q) for v, q in zip(test.psi_vis, test.q_arh)])
    np.testing.assert_allclose(whole, loop, atol=1e-5, equal_nan=True)
    assert set(pipe.predictors()) == {"Encoder[vis]", "Encoder[kin]", "StackingEnsemble"}


def test_paper_pipeline_needs_the_arrays():
    rng = np.random.default_rng(4)
    bad = fake_sessions(rng, 1)
    bad[0].q_arh = None
    with pytest.raises(ValueError, match="no q_arh"):
        fit_paper_pipeline(bad, bad, Preset.QUICK, progress=False)


def test_one_line_ensemble_of_filters_and_an_encoder():
    """Any predictors of the common interface stack: here the project's filters and an
    encoder, each reading its own stream."""
    from estimators import KalmanPredictor, Persistence

    t = np.arange(500) * 0.02
    psi = np.sin(2 * np.pi * 0.3 * t)
    rng = np.random.default_rng(5)
    z = np.stack([psi + 0.02 * rng.standard_normal(500), psi + 0.05 * rng.standard_normal(500)], axis=1)
    z[200:205, 0] = np.nan
    s = Series(t, z, ("vis", "kin"), psi)
    ens = StackingEnsemble([(Persistence(), "vis"), (KalmanPredictor(), "kin"),
                            (EncoderPredictor(6, 1, TINY, FAST), "vis")])
    ens.fit([Series(t[:350], z[:350], s.streams, psi[:350])], [Series(t[350:], z[350:], s.streams, psi[350:])])
    assert ens.coef_.shape == (3,)
    ens.reset()
    loop = np.array([ens.step(row) for row in z])
    np.testing.assert_allclose(ens.predict_series(s), loop, atol=1e-5, equal_nan=True)
