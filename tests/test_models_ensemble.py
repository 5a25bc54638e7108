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

    def __init__(self, gain=1.0, offset=0.0, name="echo", lookahead=1):
        self.gain, self.offset, self.name, self.lookahead = gain, offset, name, lookahead
        self.fits = 0
        self.seen_train: list[str] = []

    def _fit(self, train, val):
        self.fits += 1
        self.seen_train = [s.name for s in train]

    def _reset(self):
        self.last = np.nan

    def _step(self, z):
        return self.gain * float(z) + self.offset


def two_stream(n, rng, name, alpha, beta, noise=0.0, m=1):
    """Streams a, b of white noise and a reference that they determine m frames later:
    ψ[n + m] = α a[n] + β b[n] (+ noise); ψ[0 … m−1] has no reference (NaN).

    White noise has no memory, so only the aligned pairs (forecast at n, ψ[n + m]) carry α, β:
    a fit against ψ[n] instead finds weights near 0."""
    a, b = rng.standard_normal(n), rng.standard_normal(n)
    psi = np.full(n, np.nan)
    psi[m:] = alpha * a[: n - m] + beta * b[: n - m] + noise * rng.standard_normal(n - m)
    return Series(np.arange(n) * 0.02, np.stack([a, b], axis=1), ("vis", "kin"), psi, name=name)


@pytest.mark.parametrize("m", [1, 3])
def test_recovers_known_weights_from_forecasts_aligned_with_their_targets(m):
    rng = np.random.default_rng(0)
    val = [two_stream(300, rng, "v0", 0.7, 0.4, m=m), two_stream(200, rng, "v1", 0.7, 0.4, m=m)]
    train = [two_stream(300, rng, "t0", -5.0, 9.0, m=m)]  # another relation: must not be used
    ens = StackingEnsemble([(Echo(lookahead=m), "vis"), (Echo(lookahead=m), "kin")]).fit(train, val)
    np.testing.assert_allclose(ens.coef_, [0.7, 0.4], atol=1e-12)
    # frames n = 0 … N − 1 − m of each session have a target ψ[n + m]
    assert ens.intercept_ == 0.0 and ens.n_fit_ == (300 - m) + (200 - m)
    biased = StackingEnsemble([(Echo(lookahead=m), "vis"), (Echo(lookahead=m), "kin")], bias=True)
    val_b = [Series(s.t, s.z, s.streams, s.psi + 0.25, name=s.name) for s in val]
    biased.fit(train, val_b)
    np.testing.assert_allclose([*biased.coef_, biased.intercept_], [0.7, 0.4, 0.25], atol=1e-12)
    assert set(biased.weights()) == {"echo[vis]", "echo[kin]", "bias"}


def test_a_missing_target_drops_the_forecast_made_m_frames_before_it():
    m = 2
    rng = np.random.default_rng(7)
    s = two_stream(120, rng, "v", 0.3, -0.6, m=m)
    psi = s.psi.copy()
    psi[50] = np.nan  # no reference at frame 50: the forecast made at n = 48 has no target
    z = s.z.copy()
    z[30, 1] = np.nan  # Echo forecasts NaN at n = 30: that row has no forecast
    val = [Series(s.t, z, s.streams, psi, name="v")]
    ens = StackingEnsemble([(Echo(lookahead=m), "vis"), (Echo(lookahead=m), "kin")]).fit(val, val)
    # rows n = 0 … 117 have a target slot; minus n = 48 (target NaN) and n = 30 (forecast NaN)
    assert ens.n_fit_ == 118 - 2
    np.testing.assert_allclose(ens.coef_, [0.3, -0.6], atol=1e-12)


def test_bases_are_fitted_on_train_and_weights_on_val():
    rng = np.random.default_rng(1)
    b1, b2 = Echo(2.0), Echo(-1.0)
    train = [two_stream(50, rng, "train", 1, 1)]
    val = [two_stream(80, rng, "val", 1, 1)]
    ens = StackingEnsemble([(b1, "vis"), (b2, "kin")]).fit(train, val)
    assert b1.fits == b2.fits == 1 and b1.seen_train == ["train"]
    # ψ[n + 1] = a[n] + b[n] = 0.5 (2 a[n]) − 1.0 (−b[n]): the weights act on the bases' outputs
    np.testing.assert_allclose(ens.coef_, [0.5, -1.0], atol=1e-12)
    with pytest.raises(ValueError, match="validation split"):
        StackingEnsemble([(Echo(), "vis")]).fit(train)
    pre = StackingEnsemble([(b1, "vis"), (b2, "kin")], fit_bases=False).fit(train, val)
    assert b1.fits == 1 and pre.coef_ is not None


def test_weights_of_two_filters_equal_least_squares_on_forecasts_and_targets_m_ahead():
    """Two Kalman CV filters (one per stream) at m = 5: the weights are the least-squares
    solution of [ψ̂_vis[n], ψ̂_kin[n]] · w ≈ ψ[n + 5], written out here by hand, and they beat
    the weights a fit against ψ[n] would give on data neither was fitted on."""
    from estimators import KalmanPredictor, MotionModel

    m = 5
    rng = np.random.default_rng(11)

    def session(n, name):
        t = np.arange(n) / 30.0
        psi = 0.6 * np.sin(2 * np.pi * 0.25 * t + rng.uniform(0, 6)) + 0.2 * np.sin(2 * np.pi * 0.7 * t)
        vis = psi + 0.01 * rng.standard_normal(n)
        kin = psi + 0.05 + 0.04 * rng.standard_normal(n)  # biased and noisier
        return Series(t, np.stack([vis, kin], axis=1), ("vis", "kin"), psi, name=name)

    train, val, test = [session(900, "tr")], [session(600, "va")], session(600, "te")
    kv, kk = KalmanPredictor(MotionModel.CV, lookahead=m), KalmanPredictor(MotionModel.CV, lookahead=m)
    ens = StackingEnsemble([(kv, "vis"), (kk, "kin")]).fit(train, val)

    P = np.stack([kv.predict_series(val[0].select("vis")), kk.predict_series(val[0].select("kin"))], axis=1)
    w_aligned, *_ = np.linalg.lstsq(P[:-m], val[0].psi[m:], rcond=None)  # forecast at n ~ ψ[n + m]
    w_same_n, *_ = np.linalg.lstsq(P, val[0].psi, rcond=None)  # forecast at n ~ ψ[n]: the wrong pairs
    np.testing.assert_allclose(ens.coef_, w_aligned, rtol=1e-10, atol=1e-12)
    assert ens.n_fit_ == 600 - m
    assert np.max(np.abs(w_aligned - w_same_n)) > 0.05  # the two fits are told apart

    Pt = np.stack([kv.predict_series(test.select("vis")), kk.predict_series(test.select("kin"))], axis=1)
    target = test.psi[m:]
    mse_aligned = np.mean((Pt[:-m] @ w_aligned - target) ** 2)
    mse_same_n = np.mean((Pt[:-m] @ w_same_n - target) ** 2)
    np.testing.assert_allclose(np.mean((ens.predict_series(test)[:-m] - target) ** 2), mse_aligned, rtol=1e-10)
    assert mse_aligned < mse_same_n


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
    np.testing.assert_allclose(whole, loop, rtol=0, atol=1e-6, equal_nan=True)  # numpy plans vs torch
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
