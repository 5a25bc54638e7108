"""Numerical robustness and bad inputs of the classical predictors (Persistence; Kalman CV, CA and
HOLD; IMM; Kalman and IMM fusion), on both backends where there are two.

1. The state covariance stays symmetric positive definite on each model's own block (the IMM's:
   semi-definite, see ``assert_spd_blocks``) through holds, turns, ±π jumps, exactly constant
   stretches and NaN gaps of 300 and 1000 frames: over 10^6 frames for the fast CA filter (10^5
   for the other fast filters, 3 x 10^4 for the fast IMMs, see ``LONG``) and over 10^4 frames for
   filterpy (3000 for fusion, 1500 for its IMM at about 1 ms a step).
2. Gaps of 300 and 1000 NaN frames: every output finite, the forecast variance grows over the gap
   and stays finite, and the error is back to its pre-gap level 30 frames after it.
3. ±π steps of ψ and constant series, in ``step`` and in ``fit`` (which returns finite
   parameters on both: the documented choice).
4. Garbage: ±inf, |z| > ``MAX_ABS_OBSERVATION``, non-numbers and a wrong number of values raise
   ``ValueError`` / ``TypeError`` from ``step``, ``predict_series`` and ``fit``, and leave the
   state exactly as it was (``step``'s refusals here only for the filters the registry does not
   build: the contract, tests/test_check_predictor.py, checks them for every model it builds).
5. Hypothesis fuzzing of ``step`` and ``reset``: only those exceptions, where the policy says, and
   every accepted step gives a finite ψ̂ (Persistence: NaN until its first finite observation),
   equal to what the same accepted inputs alone give, and equal across the two backends.
6. The IMM's mode posteriors, formed in log space: equal to an 80-bit computation where every
   mode's likelihood underflows (linear space was wrong by up to 0.78 there), and the backends
   agree to 1e-9 at q < 0.1 x default with r <= 1e-4, outside the domain of
   test_estimators_equivalence.py.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from estimators import (
    MAX_ABS_OBSERVATION,
    Backend,
    IMMConfig,
    IMMFusion,
    IMMPredictor,
    KalmanFusion,
    KalmanPredictor,
    MotionModel,
    Persistence,
    Series,
)
from estimators._fitting import R_FLOOR
from estimators._models import DEFAULT_Q, process_noise, transition_matrix

DT = 1.0 / 30.0
M = 3  # lookahead (frames) of every predictor here

FACTORIES = {
    "Persistence": lambda b: Persistence(lookahead=M),
    "KalmanCV": lambda b: KalmanPredictor(MotionModel.CV, lookahead=M, backend=b),
    "KalmanCA": lambda b: KalmanPredictor(MotionModel.CA, lookahead=M, backend=b),
    "KalmanHOLD": lambda b: KalmanPredictor(MotionModel.HOLD, lookahead=M, backend=b),
    "IMM": lambda b: IMMPredictor(lookahead=M, backend=b),
    "KalmanFusionCV": lambda b: KalmanFusion(MotionModel.CV, lookahead=M, backend=b),
    "KalmanFusionCA": lambda b: KalmanFusion(MotionModel.CA, lookahead=M, backend=b),
    "IMMFusion": lambda b: IMMFusion(lookahead=M, backend=b),
}
FILTERS = [k for k in FACTORIES if k != "Persistence"]
CASES = [
    (name, backend)
    for name in FACTORIES
    for backend in ([Backend.FAST] if name == "Persistence" else [Backend.FAST, Backend.FILTERPY])
]
IDS = [f"{n}-{b.value}" for n, b in CASES]


def make(name: str, backend: Backend = Backend.FAST):
    return FACTORIES[name](backend)


def streams_of(pred) -> int:
    return pred.n_streams


# -- data ---------------------------------------------------------------------------------------
def scene(n: int, seed: int, gaps: tuple[int, ...] = (), jumps: int = 0, p_missing: float = 0.2):
    """ψ (n,) of holds (some seen without noise: exactly constant observations) and turns of
    0.3 … 1.5 rad/s, with ``jumps`` ±π steps, and observations z (n, 2) with σ = 0.01 / 0.02 rad,
    ``p_missing`` of the frames NaN at random and NaN gaps of the given lengths."""
    rng = np.random.default_rng(seed)
    lengths = rng.integers(30, 300, n // 30 + 2)
    vel = np.where(rng.random(lengths.size) < 0.5, 0.0, rng.uniform(0.3, 1.5, lengths.size))
    vel *= rng.choice([-1.0, 1.0], lengths.size)
    v = np.repeat(vel, lengths)[:n]  # rad/s, piecewise constant
    psi = 0.3 + np.cumsum(v) * DT
    seg = np.repeat(np.arange(lengths.size), lengths)[:n]
    for k in rng.choice(np.arange(50, n - 50), size=jumps, replace=False) if jumps else []:
        psi[k:] += rng.choice([-math.pi, math.pi])
    clean = (v == 0.0) & (seg % 3 == 0)  # a third of the holds: exactly constant observations
    z = psi[:, None] + rng.normal(0.0, 1.0, (n, 2)) * [0.01, 0.02] * ~clean[:, None]
    z[rng.random((n, 2)) < p_missing] = np.nan
    for g in gaps:  # in the first three quarters, so that the end of a run is observed
        start = int(rng.integers(0, max(1, 3 * n // 4 - g)))
        z[start : start + g] = np.nan
    return psi, z


def as_series(pred, psi: np.ndarray, z: np.ndarray, name: str = "s") -> Series:
    k = streams_of(pred)
    return Series(np.arange(len(psi)) * DT, z[:, :k], ("vis", "kin")[:k], psi, name=name)


def rows(pred, z: np.ndarray) -> list:
    """What step() takes at each frame: a float (one stream) or a pair."""
    return z[:, 0].tolist() if streams_of(pred) == 1 else [tuple(r) for r in z.tolist()]


# -- covariance checks --------------------------------------------------------------------------
def model_dims(pred) -> list[int]:
    """The size of the live block of [ψ, ψ̇, ψ̈] of each mode (one for a Kalman filter)."""
    if isinstance(pred, IMMPredictor):
        return [mode.dim for mode in pred.modes]
    return [pred.model.dim]


def assert_spd_blocks(P: np.ndarray, d: int, what: str, strict: bool = True) -> None:
    """P (c, 3, 3): symmetric to 1e-12 of its size and exactly 0 outside the leading d x d block;
    on that block positive definite (``strict``) or positive semi-definite.

    Definite: Sylvester's criterion on the correlation matrix C = D^-1/2 P D^-1/2 (diagonal > 0,
    leading minors of C > 1e-9, far above rounding; det C > 1e-9 bounds C's smallest eigenvalue
    below by 1e-10, so P's is > 0). Semi-definite: eigenvalues >= −1e-13 of the largest
    (rounding). An IMM's covariances are only semi-definite: a mode mixed from a HOLD mode
    (ψ̇ = ψ̈ = 0 exactly) when μ_HOLD ≈ 1 starts from a rank-1 P, and Q = q G G' adds rank 1, so
    its P is singular up to the weight of its own past, which may be below 1e-16 (both backends
    agree on it).
    """
    assert np.all(np.isfinite(P)), what
    scale = np.abs(P).max(axis=(1, 2))
    asym = np.abs(P - np.swapaxes(P, 1, 2)).max(axis=(1, 2))
    assert np.all(asym <= 1e-12 * scale), (what, float((asym / scale).max()))
    outside = P.copy()
    outside[:, :d, :d] = 0.0
    assert np.all(outside == 0.0), what
    block = P[:, :d, :d]
    if not strict:
        eig = np.linalg.eigvalsh(block)  # (c, d), ascending
        assert np.all(eig[:, 0] >= -1e-13 * eig[:, -1]), (what, float((eig[:, 0] / eig[:, -1]).min()))
        return
    diag = np.diagonal(block, axis1=1, axis2=2)  # (c, d)
    assert np.all(diag > 0), what
    sd = np.sqrt(diag)
    C = block / (sd[:, :, None] * sd[:, None, :])  # (c, d, d), unit diagonal
    if d >= 2:
        m2 = 1.0 - C[:, 0, 1] ** 2
        assert m2.min() > 1e-9, (what, float(m2.min()))
    if d == 3:
        c01, c02, c12 = C[:, 0, 1], C[:, 0, 2], C[:, 1, 2]
        m3 = 1.0 + 2.0 * c01 * c02 * c12 - c01**2 - c02**2 - c12**2
        assert m3.min() > 1e-9, (what, float(m3.min()))


def unpack(S: np.ndarray) -> np.ndarray:
    """Fast-backend states (c, 9) as covariances (c, 3, 3)."""
    return S[:, [3, 4, 5, 4, 6, 7, 5, 7, 8]].reshape(-1, 3, 3)


def test_the_pd_check_can_fail() -> None:
    """The checks above reject what they must: an asymmetric P, an indefinite one, a nearly
    singular one, a non-zero entry outside the block."""
    good = np.array([[[1.0, 0.5, 0.1], [0.5, 2.0, 0.3], [0.1, 0.3, 1.5]]])
    assert_spd_blocks(good, 3, "good")
    bad = [good + [[[0, 1e-9, 0], [0, 0, 0], [0, 0, 0]]], good * [[[1, 1, 1], [1, 1, 1], [1, 1, -1]]]]
    bad.append(np.array([[[1.0, 1.0 - 1e-12, 0], [1.0 - 1e-12, 1.0, 0], [0, 0, 1.0]]]))
    almost = np.array([[[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]])
    almost[0, 2, 2] = 1e-30
    for P in bad:
        with pytest.raises(AssertionError):
            assert_spd_blocks(P, 3, "bad")
    with pytest.raises(AssertionError):
        assert_spd_blocks(almost, 1, "outside the block")
    with pytest.raises(AssertionError):
        assert_spd_blocks(good * [[[1, 1, 1], [1, 1, 1], [1, 1, -1]]], 3, "indefinite", strict=False)


# -- 1. symmetric positive definite over long runs ----------------------------------------------
#: Frames per long run of the fast backend. CA, whose covariance is the worst conditioned (its
#: correlation matrix reaches an eigenvalue of 3e-4 after a 1000-frame gap), runs 10^6 frames; the
#: others 10^5 and the IMMs (five times the cost per step) 3 x 10^4, so that this file stays within
#: a minute on 2 cores (10^6 frames are about 5 s of CPU for a Kalman filter, 25 s for an IMM).
LONG = {
    "KalmanCA": 1_000_000,
    "KalmanCV": 100_000,
    "KalmanHOLD": 100_000,
    "KalmanFusionCA": 100_000,
    "IMM": 30_000,
    "IMMFusion": 30_000,
}


@pytest.mark.parametrize(
    "name", [pytest.param(k, marks=pytest.mark.slow) if v >= 1_000_000 else k for k, v in LONG.items()]
)
def test_fast_covariance_stays_spd_over_a_long_run(name: str) -> None:
    """Every frame's covariance of the fast backend (the state that ``P`` reads), checked in
    chunks of 10^5 frames, through holds, turns, ±π jumps, exactly constant stretches and ten
    gaps of 300 and 1000 frames; states, forecasts and variances finite throughout. The filter is
    driven through its engine (what ``step`` calls once the observation is checked)."""
    n = LONG[name]
    pred = make(name)
    psi, z = scene(n, seed=1, gaps=(300, 1000) * 5, jumps=max(3, n // 20_000))
    engine = pred._engine
    imm = isinstance(pred, IMMPredictor)
    step = engine.step if imm or streams_of(pred) == 2 else engine.step1
    zs = [(v,) for v in z[:, 0].tolist()] if imm and streams_of(pred) == 1 else rows(pred, z)
    out = np.empty(n)
    chunk = 100_000
    for lo in range(0, n, chunk):
        states: list = []
        keep = states.append
        for i, v in enumerate(zs[lo : lo + chunk]):
            out[lo + i] = step(v)
            keep(engine.states if imm else engine.s)
        S = np.asarray(states)  # (c, 9) or (c, r, 9): x, then the upper triangle of P (per mode)
        assert np.all(np.isfinite(S))
        if imm:
            for j, d in enumerate(model_dims(pred)):
                assert_spd_blocks(unpack(S[:, j]), d, f"{name} mode {j}", strict=False)
            mu = np.array(engine.mu)
            assert abs(mu.sum() - 1.0) < 1e-12 and np.all(mu > 0)
        else:
            assert_spd_blocks(unpack(S), model_dims(pred)[0], name)
    assert np.all(np.isfinite(out))
    assert 0 < pred.forecast_variance < math.inf
    P = pred.P  # the public accessor reads the same, symmetric P
    np.testing.assert_array_equal(P, P.T)
    # and nothing has degraded: over the last 1000 frames it gives what a fresh filter started
    # 5000 frames before the end gives (a filter forgets its start, and these frames have no gap)
    fresh = make(name)
    again = fresh.predict_series(as_series(fresh, psi[-5000:], z[-5000:]))
    np.testing.assert_allclose(out[-1000:], again[-1000:], rtol=1e-12, atol=1e-9)


#: Frames of the filterpy runs (a filterpy Kalman step costs about 70 µs, an IMM step 1 ms).
REF_FRAMES = {"KalmanFusionCV": 3000, "KalmanFusionCA": 3000, "IMM": 1500, "IMMFusion": 1500}


@pytest.mark.parametrize("name", FILTERS)
def test_filterpy_covariance_stays_spd_and_matches_fast(name: str) -> None:
    """The reference over 10^4 frames (fusion 3000, IMMs 1500) with a 1000-frame gap and ±π
    jumps: P symmetric positive definite at every frame (the IMM's and its modes': semi-definite,
    see ``assert_spd_blocks``), and the state at the end equal to the fast backend's."""
    imm = "IMM" in name
    n = REF_FRAMES.get(name, 10_000)
    psi, z = scene(n, seed=2, gaps=(1000,), jumps=3 if imm else 10)
    ref, fast = make(name, Backend.FILTERPY), make(name, Backend.FAST)
    Ps, mode_Ps = [], []
    for v in rows(ref, z):
        ref.step(v)
        fast.step(v)
        Ps.append(ref.P)
        if imm:
            mode_Ps.append(ref.mode_P)
    assert_spd_blocks(np.asarray(Ps), 3 if imm else model_dims(ref)[0], name, strict=not imm)
    if imm:
        mp = np.asarray(mode_Ps)  # (n, r, 3, 3)
        for j, d in enumerate(model_dims(ref)):
            assert_spd_blocks(mp[:, j], d, f"{name} mode {j}", strict=False)
    np.testing.assert_allclose(fast.x, ref.x, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(fast.P, ref.P, rtol=1e-9, atol=1e-12)
    assert fast.forecast == pytest.approx(ref.forecast, abs=1e-9)


# -- 2. long NaN gaps ---------------------------------------------------------------------------
def gap_series(pred, gap: int, seed: int = 3) -> tuple[Series, int, int]:
    """200 frames of a slow sinusoidal turn, a gap of ``gap`` NaN frames, 200 frames after."""
    n = 200 + gap + 200
    rng = np.random.default_rng(seed)
    psi = 0.5 * np.sin(np.arange(n) * DT)  # at most 0.5 rad/s
    z = psi[:, None] + rng.normal(0.0, 0.01, (n, 2))
    z[200 : 200 + gap] = np.nan
    return as_series(pred, psi, z), 200, 200 + gap


# filterpy's IMM (about 1 ms a step) runs only the 1000-frame gap
GAP_CASES = [
    (n, b, g) for n, b in CASES for g in (300, 1000) if not (g == 300 and "IMM" in n and b is Backend.FILTERPY)
]


@pytest.mark.parametrize(("name", "backend", "gap"), GAP_CASES, ids=[f"{n}-{b.value}-{g}" for n, b, g in GAP_CASES])
def test_a_long_gap_coasts_and_recovers(name: str, backend: Backend, gap: int) -> None:
    """Finite outputs; the variance grows at every frame of the gap, by orders of magnitude, and
    shrinks once the stream is back; the error is back to its pre-gap level 30 frames after the
    gap. The filterpy runs equal the fast ones (variance included: ~6e7 rad² for CA)."""
    pred = make(name, backend)
    s, start, end = gap_series(pred, gap)
    if pred.gives_variance:
        tr = pred.trace(s)
        out, var = tr.forecast, tr.forecast_variance
        assert np.all(np.isfinite(var)) and np.all(var > 0)
        inside = var[start + 5 : end]
        assert np.all(np.diff(inside) >= 0), "the variance must grow while nothing is seen"
        assert inside[-1] > 10 * var[start - 1]
        assert var[end + 30] < 0.1 * inside[-1]
        if backend is Backend.FILTERPY:
            fast = make(name).trace(s)
            np.testing.assert_allclose(out, fast.forecast, rtol=0, atol=1e-9)
            np.testing.assert_allclose(var, fast.forecast_variance, rtol=1e-9)
    else:
        out = pred.predict_series(s)
        np.testing.assert_array_equal(out[start:end], s.z[start - 1, 0])  # the last one held
    assert np.all(np.isfinite(out))
    err = np.abs(out[:-M] - s.psi[M:])
    before = err[start - 150 : start - M].max()  # the last 150 frames before the gap
    after = err[end + 30 : end + 180].max()  # from 30 frames after it on
    assert after < 2.0 * before + 0.01, (before, after)


# -- 3. ±π steps and constant series --------------------------------------------------------------
def jump_series(pred, seed: int = 4) -> tuple[Series, list[int]]:
    """0.3 rad for 150 frames, a +π step, 150 frames, a −π step back, 150 frames (σ = 0.01)."""
    n = 450
    rng = np.random.default_rng(seed)
    psi = np.full(n, 0.3)
    psi[150:300] += math.pi
    z = psi[:, None] + rng.normal(0.0, 0.01, (n, 2))
    return as_series(pred, psi, z), [150, 300]


@pytest.mark.parametrize(("name", "backend"), CASES, ids=IDS)
def test_a_pi_step_is_followed(name: str, backend: Backend) -> None:
    pred = make(name, backend)
    s, jumps = jump_series(pred)
    out = pred.predict_series(s)
    assert np.all(np.isfinite(out))
    assert np.abs(out).max() < 3 * math.pi  # overshoot (CA) but no blow-up
    err = np.abs(out[:-M] - s.psi[M:])
    for j, nxt in zip(jumps, [*jumps[1:], len(s)]):
        # within 40 frames of the step the forecast is back within 8 σ of ψ, and stays there
        assert err[j + 40 : nxt - M].max() < 0.08, (j, float(err[j + 40 : nxt - M].max()))
    if backend is Backend.FILTERPY:  # cross-check: the two backends agree across the steps
        np.testing.assert_allclose(out, make(name).predict_series(s), rtol=0, atol=1e-9)


@pytest.mark.parametrize(("name", "backend"), CASES, ids=IDS)
def test_a_constant_series_is_followed_exactly(name: str, backend: Backend) -> None:
    """ψ = 0.7 rad seen without noise (and with a NaN gap): ψ̂ converges to 0.7."""
    pred = make(name, backend)
    z = np.full((200, 2), 0.7)
    z[100:130] = np.nan
    s = as_series(pred, np.full(200, 0.7), z)
    out = pred.predict_series(s)
    assert np.all(np.isfinite(out))
    assert np.abs(out[60:] - 0.7).max() < 1e-3
    assert abs(out[-1] - 0.7) < 1e-4
    if pred.gives_variance:
        assert 0 < pred.forecast_variance < 1e-2


FIT_CASES = ["KalmanCV", "KalmanCA", "KalmanHOLD", "IMM", "KalmanFusionCV", "IMMFusion"]


def fit_series(pred, kind: str) -> Series:
    n = 400
    rng = np.random.default_rng(5)
    if kind.startswith("constant"):
        psi = np.full(n, 0.7)
        z = np.full((n, 2), 0.7)
    else:  # a ±π step, seen with noise
        psi = np.where((np.arange(n) >= 150) & (np.arange(n) < 300), 0.3 + math.pi, 0.3)
        z = psi[:, None] + rng.normal(0.0, 0.01, (n, 2))
    s = as_series(pred, psi, z)
    if kind.endswith("no reference"):
        s = Series(s.t, s.z, s.streams)
    return s


@pytest.mark.parametrize("kind", ["constant", "constant, no reference", "pi step"])
@pytest.mark.parametrize("name", FIT_CASES)
def test_fit_on_a_degenerate_series_gives_finite_parameters(name: str, kind: str) -> None:
    """The documented choice: fit does not raise on these; it returns finite parameters (a
    constant series pushes q to the lower edge of its search range) and a predictor that then
    follows the series."""
    pred = make(name)
    s = fit_series(pred, kind)
    assert pred.fit([s]) is pred
    q = np.atleast_1d(pred.q_)
    assert np.all(np.isfinite(q)) and np.all(q > 0)
    assert np.all(np.isfinite(pred.r_)) and np.all(pred.r_ >= R_FLOOR)
    assert math.isfinite(pred.nll_) and math.isfinite(pred.dt_)
    if isinstance(pred, IMMPredictor):
        Mx = pred.transition_matrix_
        assert np.all(np.isfinite(Mx)) and np.all(Mx > 0)
        np.testing.assert_allclose(Mx.sum(axis=1), 1.0, atol=1e-12)
    models = pred.modes if isinstance(pred, IMMPredictor) else (pred.model,)
    if kind.startswith("constant"):
        # nothing moves: every moving mode's q is pushed down by more than 2 decades
        for qj, mode in zip(q, models):
            assert qj < 1e-2 * DEFAULT_Q[mode], (mode, qj)
        if kind == "constant":
            np.testing.assert_array_equal(pred.r_, R_FLOOR)  # z equals its reference exactly
    out = pred.predict_series(s)
    assert np.all(np.isfinite(out)) and 0 < pred.forecast_variance < math.inf
    err = np.abs(out[:-M] - s.z[M:, 0])
    if kind.startswith("constant"):
        assert err[20:].max() < 1e-3
    else:
        # the step inflates the fitted q (the likelihood must explain a π jump), so the filter
        # is noisier after such a fit, but it follows: ψ̂ is not left at the old level
        assert np.median(err[170 : 300 - M]) < 0.1 * math.pi


# -- 4. garbage ---------------------------------------------------------------------------------
REFUSED_VALUES = [math.inf, -math.inf, 1e300, -1e200, 1e6 * (1 + 1e-12), -2e6, 10**400]
WRONG_TYPES = ["0.5", "abc", None, True, 1j, b"1", object()]


def good_and_bad(pred) -> tuple[list, list[tuple[object, type[Exception]]]]:
    """Good observations for ``pred`` and garbage with the exception each must raise."""
    rng = np.random.default_rng(6)
    psi = 0.5 * np.sin(np.arange(60) * DT * 3)
    z = psi[:, None] + rng.normal(0.0, 0.01, (60, 2))
    z[10:14] = np.nan
    good = rows(pred, z)
    bad: list[tuple[object, type[Exception]]] = []
    if streams_of(pred) == 1:
        bad += [(v, ValueError) for v in REFUSED_VALUES]
        bad += [(v, TypeError) for v in WRONG_TYPES]
        bad += [([0.1, 0.2], ValueError), (np.array([0.1, 0.2]), ValueError), ([], ValueError)]
    else:
        bad += [((0.1, v), ValueError) for v in REFUSED_VALUES]
        bad += [((v, 0.1), ValueError) for v in REFUSED_VALUES]
        bad += [((0.1, v), TypeError) for v in WRONG_TYPES]
        bad += [(v, TypeError) for v in ("ab", None, object())]
        bad += [(0.3, ValueError), ([0.1, 0.2, 0.3], ValueError), ([0.1], ValueError)]
        bad += [(np.zeros((1, 2)), ValueError), (np.array(["0.1", "0.2"]), TypeError)]
    return good, bad


#: The predictors of FACTORIES that the registry does not build. For every model of the registry,
#: on both backends, the same promise is the contract's "refused" check
#: (tests/test_check_predictor.py: the same garbage, its exceptions naming the predictor, every
#: output and forecast variance after it equal to a clean predictor's).
NOT_IN_REGISTRY = [(n, b) for n, b in CASES if n in ("KalmanHOLD", "KalmanFusionCA")]


@pytest.mark.parametrize(("name", "backend"), NOT_IN_REGISTRY, ids=[f"{n}-{b.value}" for n, b in NOT_IN_REGISTRY])
def test_garbage_is_refused_and_leaves_the_state_alone(name: str, backend: Backend) -> None:
    """Each refused observation raises the documented exception naming the value; a predictor
    that was sent garbage between its good observations gives exactly what a clean one gives,
    its x, P and forecast variance included."""
    pred, clean = make(name, backend), make(name, backend)
    good, bad = good_and_bad(pred)
    for i, v in enumerate(good):
        if i % 4 == 0:
            junk, exc = bad[(i // 4) % len(bad)]
            with pytest.raises(exc, match=name):
                pred.step(junk)
        assert pred.step(v) == clean.step(v), i
    for junk, exc in bad:  # every one, once the filter has a state
        with pytest.raises(exc, match=name):
            pred.step(junk)
    assert pred.step(good[-1]) == clean.step(good[-1])
    if pred.gives_variance:
        np.testing.assert_array_equal(pred.x, clean.x)
        np.testing.assert_array_equal(pred.P, clean.P)
        assert pred.forecast_variance == clean.forecast_variance
    if isinstance(pred, IMMPredictor):
        np.testing.assert_array_equal(pred.mode_probabilities, clean.mode_probabilities)


def test_refusals_name_the_value() -> None:
    pred = KalmanPredictor()
    with pytest.raises(ValueError, match=r"observation inf refused.*NaN means missing"):
        pred.step(math.inf)
    with pytest.raises(ValueError, match=r"-1e\+200"):
        pred.step(-1e200)
    with pytest.raises(TypeError, match="str '0.5'"):
        pred.step("0.5")
    with pytest.raises(TypeError, match="NoneType"):
        pred.step(None)
    with pytest.raises(ValueError, match="2 values per frame.*got 3"):
        KalmanFusion().step([0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match=r"observation -inf refused"):
        IMMFusion().step((0.1, -math.inf))


@pytest.mark.parametrize("name", list(FACTORIES))
def test_accepted_edge_values_give_finite_outputs(name: str) -> None:
    """The bound itself, subnormals, −0.0, ints and numpy scalars are observations; so is a
    one-element array for a one-stream predictor. A jump to ±1e6 rad and back is followed."""
    pred = make(name)
    one = streams_of(pred) == 1
    values = [
        0.0, -0.0, 5e-324, -5e-324, 1e-300, 3, np.float32(0.25), np.int64(-2), np.float64(0.1),
        MAX_ABS_OBSERVATION, -MAX_ABS_OBSERVATION, 0.1, math.nan, 0.1, 0.1,
    ]  # fmt: skip
    for v in values:
        out = pred.step(v if one else (v, v))
        assert math.isfinite(out), v
    if one:
        assert math.isfinite(pred.step(np.array([0.2]))) and math.isfinite(pred.step([0.2]))
    for _ in range(300):  # back to an ordinary angle: followed
        out = pred.step(0.2 if one else (0.2, 0.2))
    assert abs(out - 0.2) < 1e-3
    if pred.gives_variance:
        assert 0 < pred.forecast_variance < 1.0 and np.all(np.isfinite(pred.P))


@pytest.mark.parametrize("name", list(FACTORIES))
def test_series_with_garbage_are_refused_by_predict_series_and_fit(name: str) -> None:
    pred = make(name)
    psi, z = scene(200, seed=7)
    s = as_series(pred, psi, z)
    good = pred.predict_series(s)
    for bad in (math.inf, -math.inf, 1e300, -3e6):
        zz = z.copy()
        zz[57, streams_of(pred) - 1] = bad
        with pytest.raises(ValueError, match=re.escape(f"frame 57: observation {bad!r}")):
            pred.predict_series(as_series(pred, psi, zz))
        with pytest.raises(ValueError, match=re.escape(f"frame 57: observation {bad!r}")):
            pred.fit([s, as_series(pred, psi, zz)])
        ref = psi.copy()
        ref[12] = bad
        with pytest.raises(ValueError, match=re.escape(f"frame 12: reference psi {bad!r}")):
            pred.fit([as_series(pred, ref, z)])
    with pytest.raises(ValueError, match="time stamp"):
        pred.fit([Series(np.r_[s.t[:-1], np.inf], s.z, s.streams, s.psi)])
    with pytest.raises(ValueError, match="frame 0: observation inf"):  # val is checked too
        pred.fit([s], [as_series(pred, psi, np.full_like(z, np.inf))])
    # nothing was learned by the refused fits, and the state is what it was
    assert not hasattr(pred, "q_")
    np.testing.assert_array_equal(pred.predict_series(s), good)


# -- 5. fuzzing step and reset --------------------------------------------------------------------
SPECIAL = [
    math.nan, math.inf, -math.inf, 1e300, -1e300, 1e200, 1e6, -1e6, 1e6 + 1e-6, 5e-324, -5e-324,
    -0.0, 0.0, math.pi, -math.pi, 1e-300,
]  # fmt: skip
GARBAGE = ["0.5", "", None, True, False, 1j, b"0"]
RESET = "RESET"

real = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-4.0, 4.0),
    st.floats(-2e6, 2e6),
    st.sampled_from(SPECIAL),
    st.integers(-(10**7), 10**7),
)


def expected(v: object, k: int) -> type[Exception] | None:
    """The policy, written independently of the implementation: which exception ``step(v)``
    of a k-stream predictor raises (None: accepted)."""

    def scalar(x: object) -> type[Exception] | None:
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            return TypeError
        if isinstance(x, float) and math.isnan(x):
            return None
        return None if abs(x) <= MAX_ABS_OBSERVATION else ValueError

    if k == 1:
        if isinstance(v, list):
            return ValueError if len(v) != 1 else scalar(v[0])
        return scalar(v)
    if isinstance(v, tuple):
        if len(v) != k:
            return ValueError
        # each value is checked in turn, before any reaches the filter: the first bad one decides
        return next((e for e in map(scalar, v) if e is not None), None)
    return ValueError if isinstance(v, (int, float)) and not isinstance(v, bool) else TypeError


def actions(k: int) -> st.SearchStrategy[list]:
    scalar = st.one_of(real, real, real, st.sampled_from(GARBAGE))
    if k == 1:
        one = st.one_of(scalar, st.lists(real, min_size=0, max_size=3))
    else:
        one = st.one_of(
            st.tuples(scalar, scalar), st.tuples(real, real), st.tuples(real, real),
            st.tuples(real), st.tuples(real, real, real), scalar,
        )  # fmt: skip
    return st.lists(st.one_of(one, one, one, one, st.just(RESET)), min_size=1, max_size=40)


def run(pred, seq: list) -> list[float]:
    """Drive ``pred`` with ``seq`` (RESET = reset()), checking every outcome against the policy;
    return the accepted steps' outputs."""
    k = streams_of(pred)
    out = []
    seen = False  # a finite observation since the last reset (Persistence's NaN before that)
    for v in seq:
        if isinstance(v, str) and v == RESET:
            pred.reset()
            seen = False
            continue
        exc = expected(v, k)
        if exc is not None:
            with pytest.raises(exc):
                pred.step(v)
            continue
        got = pred.step(v)
        vals = v if isinstance(v, (tuple, list)) else [v]
        seen = seen or any(not math.isnan(float(x)) for x in vals)
        if isinstance(pred, Persistence) and not seen:
            assert math.isnan(got)
        else:
            assert math.isfinite(got), (v, got)
            if pred.gives_variance:
                assert 0 < pred.forecast_variance < math.inf
        out.append(got)
    return out


def accepted(seq: list, k: int) -> list:
    return [v for v in seq if (isinstance(v, str) and v == RESET) or expected(v, k) is None]


@pytest.mark.parametrize("name", list(FACTORIES))
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_fuzz_step_and_reset(name: str, data: st.DataObject) -> None:
    """Random sequences of floats (NaN, ±inf, huge, subnormal, −0.0), ints, garbage and resets:
    only the policy's exceptions, finite outputs, and the same outputs as the accepted inputs
    alone give (fast backend; and the filterpy reference agrees)."""
    pred = make(name)
    seq = data.draw(actions(streams_of(pred)))
    out = run(pred, seq)
    good = accepted(seq, streams_of(pred))
    np.testing.assert_array_equal(run(make(name), good), out)
    if name != "Persistence":
        ref = run(make(name, Backend.FILTERPY), good)
        # to 1e-9 of the largest |z| sent: the filters are linear in z, their rounding too
        sent = [abs(float(x)) for v in good if v != RESET for x in np.atleast_1d(v)]
        scale = 1.0 + max([x for x in sent if not math.isnan(x)] or [0.0])
        np.testing.assert_allclose(ref, out, rtol=0, atol=1e-9 * scale)


# -- 6. IMM mode posteriors in log space ----------------------------------------------------------
def small_noise_series(n: int, seed: int, r: float, k: int) -> Series:
    """Turns of 1 … 2 rad/s between holds seen with a tiny noise: the likelihood of at least one
    mode underflows at every turn."""
    rng = np.random.default_rng(seed)
    v = np.repeat(rng.choice([0.0, 1.5, -2.0], n // 20 + 1), 20)[:n]
    psi = np.cumsum(v) * DT
    z = psi[:, None] + rng.normal(0.0, math.sqrt(r), (n, k))
    return Series(np.arange(n) * DT, z, ("vis", "kin")[:k], psi)


@pytest.mark.parametrize("cls", [IMMPredictor, IMMFusion])
@settings(max_examples=4, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    q=st.floats(1e-3, 1e-1),
    r=st.floats(1e-5, 1e-4),
    p_stay=st.floats(0.5, 0.995),
    m=st.integers(0, 4),
)
def test_imm_backends_agree_where_likelihoods_underflow(
    cls: type, seed: int, q: float, r: float, p_stay: float, m: int
) -> None:
    """q at 0.001 … 0.1 of the default and r <= 1e-4, where test_estimators_equivalence.py stops
    (there the linear-space posteriors parted by up to 1.6e-3 when a likelihood went subnormal):
    with both backends in log space they agree to 1e-9. The exactness itself is checked against
    80-bit arithmetic in the next test."""
    k = 2 if cls is IMMFusion else 1
    s = small_noise_series(100, seed, r, k)
    cfg = IMMConfig(q=(9e-6 * q, 25.0 * q, 1.0 * q), r=r, p_stay=p_stay)
    fast, ref = (cls(lookahead=m, backend=b, config=cfg).trace(s) for b in Backend)
    np.testing.assert_allclose(fast.mode_probabilities, ref.mode_probabilities, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.forecast, ref.forecast, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.forecast_variance, ref.forecast_variance, rtol=1e-9, atol=1e-12)


def exact_posterior(pred: IMMPredictor, cfg: IMMConfig, z: float) -> tuple[np.ndarray, float]:
    """μ after one IMM cycle on the observation z, and log Σ_j c̄_j L_j, from the predictor's
    mode states written out in 80-bit long double (whose exponent reaches 1e-4951, so that no
    likelihood underflows here): an independent computation of BLK 2001, §11.6.6."""
    L = np.longdouble
    mu = np.asarray(pred.mode_probabilities, dtype=L)
    Mx = np.asarray(pred.M, dtype=L)
    xs, Ps = np.asarray(pred.mode_x, dtype=L), np.asarray(pred.mode_P, dtype=L)  # (r, 3), (r, 3, 3)
    cbar = mu @ Mx  # c̄_j = Σ_i μ_i M_ij
    lls = []
    for j, (mode, q) in enumerate(zip(cfg.modes, cfg.q)):
        w = Mx[:, j] * mu / cbar[j]  # ω_ij
        x0 = (w[:, None] * xs).sum(axis=0)
        P0 = sum(w[i] * (Ps[i] + np.outer(xs[i] - x0, xs[i] - x0)) for i in range(len(w)))
        F = transition_matrix(mode, cfg.dt).astype(L)
        Q = process_noise(mode, cfg.dt, q).astype(L)
        x, P = F @ x0, F @ P0 @ F.T + Q
        S = P[0, 0] + L(cfg.r)
        y = L(z) - x[0]
        lls.append(-(np.log(2 * L(math.pi) * S) + y * y / S) / 2)
    post = cbar * np.exp(np.array(lls))
    return (post / post.sum()).astype(np.float64), float(np.log(post.sum()))


@pytest.mark.parametrize("backend", list(Backend))
def test_imm_posterior_is_exact_where_every_likelihood_underflows(backend: Backend) -> None:
    """A hold, then a step of 6 … 7.5 mrad seen with r = 1e-8 (60 … 75 σ): the CV mode's
    log-likelihood runs from −585 to −919 and the HOLD mode's below −1500, so that in linear
    space L_CV is subnormal, then 0. The mode posteriors must still equal the exact ones (linear
    space gave errors of 7e-9 at −688 and 0.78 beyond −745, where it returned μ = c̄)."""
    cfg = IMMConfig(
        modes=(MotionModel.HOLD, MotionModel.CV), q=(1e-10, 1e-2), r=1e-8, transition=((0.9, 0.1), (0.1, 0.9))
    )
    for z in np.linspace(0.006, 0.0075, 7):
        pred = IMMPredictor(lookahead=1, backend=backend, config=cfg)
        for _ in range(30):
            pred.step(0.0)
        mu, ll = exact_posterior(pred, cfg, float(z))
        pred.step(float(z))
        np.testing.assert_allclose(pred.mode_probabilities, mu, rtol=0, atol=1e-12)
        assert pred.log_likelihood == pytest.approx(ll, rel=1e-12)
        assert mu[1] == pytest.approx(1.0, abs=1e-12)  # the turn is the CV mode's
