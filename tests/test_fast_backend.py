"""The fast filter backend (``estimators._fast``) and the motion models (``estimators._models``)
against references written here.

What this file proves:

* ``FastKalman.negative_log_likelihood`` — the objective every maximum-likelihood fit minimises,
  on both backends — is −Σ log N(y; 0, S) of a textbook joint Kalman update (numpy, every finite
  stream of a frame at once), frames without a measurement adding nothing, and it leaves the
  filter at the end of the series;
* ``FastIMM.negative_log_likelihood`` is −Σ log Σ_j c̄_j N(y_j; 0, S_j) of a plain IMM written
  here (Bar-Shalom, Li & Kirubarajan 2001, §11.6.6), from the prior, whatever the state before;
* the per-frame outputs of a step on a frame without measurements (NaN NIS and log-likelihood),
  ``reset`` back to the prior's forecast, and the attribute ``forecast`` equal to what a step
  returns;
* ``FastIMM`` refuses a mode whose F or Q is non-zero outside its declared d × d block, and
  modes without declared blocks run the full 3-D recursion with the same results;
* F, Q, the m-step forecast row and the mode chain of ``_models`` equal their closed forms
  (BLK 2001 eq. 6.3.2-4 and 6.3.3-4), and ``check_transition`` / ``coerce_enum`` refuse what
  they promise to refuse.

F, Q, the noise sum and the joint Kalman update of the references are those of
``tests/test_filter_references.py`` (expm of each model's generator, checked there against the
closed forms), never taken from ``_models``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_filter_references import kf_update, ref_F, ref_noise_sum, ref_Q

from estimators._fast import FastIMM, FastKalman, pack_f, pack_q, pack_state, unpack_state
from estimators._models import (
    Backend,
    MotionModel,
    check_transition,
    coerce_enum,
    forecast_row,
    markov_power,
    process_noise,
    transition_matrix,
)

DT = 1.0 / 30.0


def reference_kalman_nll(F, Q, r, x0, P0, zs):
    x, P, total = x0.copy(), P0.copy(), 0.0
    for row in zs:
        x, P = F @ x, F @ P @ F.T + Q
        if np.isfinite(row).any():
            x, P, _, ll = kf_update(x, P, row, np.asarray(r, dtype=float))
            total -= ll
    return total, x, P


def reference_imm_nll(Fs, Qs, M, r, x0, P0, mu0, zs):
    """A plain IMM: mix (ω_ij = M_ij μ_i / c̄_j), predict, update each mode; μ_j ∝ c̄_j L_j."""
    k = len(Fs)
    xs, Ps, mu = [x0.copy()] * k, [P0.copy()] * k, np.asarray(mu0, dtype=float)
    total = 0.0
    for row in zs:
        cbar = mu @ M
        omega = M * mu[:, None] / cbar[None, :]
        nx, nP, lls = [], [], []
        for j in range(k):
            xm = sum(omega[i, j] * xs[i] for i in range(k))
            Pm = sum(omega[i, j] * (Ps[i] + np.outer(xs[i] - xm, xs[i] - xm)) for i in range(k))
            x, P = Fs[j] @ xm, Fs[j] @ Pm @ Fs[j].T + Qs[j]
            ll = 0.0
            if np.isfinite(row).any():
                x, P, _, ll = kf_update(x, P, row, np.asarray(r, dtype=float))
            nx.append(x)
            nP.append(P)
            lls.append(ll)
        xs, Ps = nx, nP
        if np.isfinite(row).any():
            logs = np.log(cbar) + np.array(lls)
            top = logs.max()
            lse = top + math.log(np.exp(logs - top).sum())
            mu = np.exp(logs - lse)
            total -= lse
        else:
            mu = cbar
    return total


def observations(rng: np.random.Generator, n: int, k: int, noise: float = 0.02) -> np.ndarray:
    t = np.arange(n) * DT
    psi = 0.8 * np.sin(1.3 * t) + 0.3 * (t > n * DT / 2)
    z = psi[:, None] + rng.normal(0, noise, (n, k))
    z[rng.random((n, k)) < 0.2] = np.nan
    z[5:8] = np.nan  # a gap with no stream at all
    return z


def kalman(model: MotionModel, q: float, r, x0=None, p0=(1.0, 4.0, 9.0), m: int = 0) -> FastKalman:
    F, Q = ref_F(model, DT), ref_Q(model, DT, q)
    x0 = np.zeros(3) if x0 is None else np.asarray(x0, dtype=float)
    Fm = np.linalg.matrix_power(F, m)
    Qm = ref_noise_sum(F, Q, m)
    return FastKalman(pack_f(F), pack_q(Q), r, pack_state(x0, np.diag(p0)), tuple(Fm[0]), float(Qm[0, 0]))


MODES = (MotionModel.HOLD, MotionModel.CV, MotionModel.CA)
M3 = np.array([[0.90, 0.06, 0.04], [0.05, 0.90, 0.05], [0.03, 0.07, 0.90]])


def imm(r, dims=(1, 2, 3), mu0=(0.5, 0.3, 0.2), p0=(1.0, 4.0, 9.0), modes=MODES, M=M3, m: int = 0) -> FastIMM:
    qs = {MotionModel.HOLD: 1e-4, MotionModel.CV: 4.0, MotionModel.CA: 2.0}
    Fs = [ref_F(mo, DT) for mo in modes]
    Qs = [ref_Q(mo, DT, qs[mo]) for mo in modes]
    a = [tuple(np.linalg.matrix_power(F, m)[0]) for F in Fs]
    s0 = pack_state(np.zeros(3), np.diag(p0))
    return FastIMM([pack_f(F) for F in Fs], [pack_q(Q) for Q in Qs], M, np.linalg.matrix_power(M, m), r, s0,
                   mu0, a, [0.0] * len(modes), dims)


# -- the maximum-likelihood objectives ----------------------------------------------------------
@pytest.mark.parametrize("model", MODES)
@pytest.mark.parametrize("k", [1, 2])
def test_kalman_nll_is_the_joint_gaussian_objective(model: MotionModel, k: int) -> None:
    rng = np.random.default_rng(20 + k)
    zs = observations(rng, 120, k)
    r = [4e-4, 1e-3][:k]
    q = {MotionModel.HOLD: 1e-4, MotionModel.CV: 4.0, MotionModel.CA: 2.0}[model]
    x0, p0 = np.array([0.1, -0.2, 0.3]), (1.0, 4.0, 9.0)
    want, x_end, P_end = reference_kalman_nll(
        ref_F(model, DT), ref_Q(model, DT, q), r, x0, np.diag(p0), zs
    )
    eng = kalman(model, q, r, x0, p0)
    eng.step([0.5] * k)  # a state before the call, which the objective must not start from
    got = eng.negative_log_likelihood(zs)
    assert got == pytest.approx(want, rel=1e-10, abs=1e-9)
    x, P = unpack_state(eng.s)  # left at the end of the series
    np.testing.assert_allclose(x, x_end, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(P, P_end, rtol=1e-9, atol=1e-15)
    assert eng.negative_log_likelihood(np.full((4, k), np.nan)) == 0.0  # nothing observed


@pytest.mark.parametrize("k", [1, 2])
def test_imm_nll_is_the_mixture_objective(k: int) -> None:
    rng = np.random.default_rng(30 + k)
    zs = observations(rng, 120, k)
    r = [4e-4, 1e-3][:k]
    qs = {MotionModel.HOLD: 1e-4, MotionModel.CV: 4.0, MotionModel.CA: 2.0}
    Fs = [ref_F(mo, DT) for mo in MODES]
    Qs = [ref_Q(mo, DT, qs[mo]) for mo in MODES]
    mu0 = (0.5, 0.3, 0.2)
    want = reference_imm_nll(Fs, Qs, M3, r, np.zeros(3), np.diag([1.0, 4.0, 9.0]), mu0, zs)
    eng = imm(r, mu0=mu0)
    eng.step([0.7] * k)  # the objective starts from the prior, not from here
    got = eng.negative_log_likelihood(zs)
    assert got == pytest.approx(want, rel=1e-10)
    assert eng.negative_log_likelihood(np.full((3, k), np.nan)) == 0.0


# -- per-step outputs ---------------------------------------------------------------------------
def test_kalman_step_outputs_on_missing_and_present_frames() -> None:
    for k in (1, 2):
        eng = kalman(MotionModel.CV, 4.0, [4e-4, 1e-3][:k], x0=[0.2, 1.0, 0.0], m=3)
        # after reset: the prior's 3-step forecast ψ + 3 dt ψ̇
        Fm = np.linalg.matrix_power(ref_F(MotionModel.CV, DT), 3)
        assert eng.forecast == pytest.approx(0.2 + 3 * DT * 1.0)
        step = eng.step1 if k == 1 else eng.step
        for z in (math.nan, 0.25):
            out = step(z if k == 1 else [z] * k)
            assert eng.forecast == out
            x, P = unpack_state(eng.s)
            assert out == pytest.approx(Fm[0] @ x)
        assert math.isfinite(eng.nis) and math.isfinite(eng.log_likelihood)
        step(math.nan if k == 1 else [math.nan] * k)
        assert math.isnan(eng.nis) and math.isnan(eng.log_likelihood)
        eng.reset()
        assert eng.forecast == pytest.approx(0.2 + 3 * DT * 1.0)
        assert math.isnan(eng.nis) and math.isnan(eng.log_likelihood)


def test_imm_reset_and_forecast_attribute() -> None:
    eng = imm([4e-4], m=2)
    assert eng.forecast == 0.0 and math.isnan(eng.log_likelihood)
    out = eng.step([0.3])
    assert eng.forecast == out and out != 0.0 and math.isfinite(eng.log_likelihood)
    eng.reset()
    assert eng.forecast == 0.0 and math.isnan(eng.log_likelihood)
    assert eng.mu == pytest.approx([0.5, 0.3, 0.2])


# -- the blocks of an IMM's modes ---------------------------------------------------------------
# F's free entries are (f01, f02, f11, f12, f22), Q's upper triangle (q00, q01, q02, q11, q12, q22)
OUTSIDE = {1: ([0, 1, 2, 3, 4], [1, 2, 3, 4, 5]), 2: ([1, 3, 4], [2, 4, 5])}


@pytest.mark.parametrize("d", [1, 2])
def test_imm_refuses_a_mode_non_zero_outside_its_block(d: int) -> None:
    f_out, q_out = OUTSIDE[d]
    model = {1: MotionModel.HOLD, 2: MotionModel.CV}[d]
    base_f = list(pack_f(ref_F(model, DT)))
    base_q = list(pack_q(ref_Q(model, DT, 1.0)))
    for which, idx in [("f", i) for i in f_out] + [("q", i) for i in q_out]:
        f, q = list(base_f), list(base_q)
        (f if which == "f" else q)[idx] = 0.01
        with pytest.raises(ValueError, match="zero outside"):
            FastIMM([tuple(f)], [tuple(q)], np.eye(1), np.eye(1), [1e-3], pack_state(np.zeros(3), np.eye(3)),
                    [1.0], [(1.0, 0.0, 0.0)], [0.0], dims=[d])
    # inside the block is fine
    FastIMM([tuple(base_f)], [tuple(base_q)], np.eye(1), np.eye(1), [1e-3], pack_state(np.zeros(3), np.eye(3)),
            [1.0], [(1.0, 0.0, 0.0)], [0.0], dims=[d])


def test_imm_without_declared_blocks_runs_the_full_recursion_alike() -> None:
    rng = np.random.default_rng(40)
    zs = observations(rng, 80, 1)
    full = imm([4e-4], dims=None)
    blocks = imm([4e-4])
    assert full.dims == (3, 3, 3)
    for row in zs.tolist():
        assert full.step(row) == pytest.approx(blocks.step(row), abs=1e-12)
    np.testing.assert_allclose(full.mu, blocks.mu, atol=1e-12)


def test_a_mode_predicted_impossible_gets_no_weight_in_the_variance() -> None:
    # from a tiny prior variance, a 1 rad jump: S of CV (1.2e-6) is far below that of HOLD (1e-4),
    # so CV's likelihood ratio to HOLD underflows, is floored at float_info.min, and times
    # c̄ = 1e-300 that is 0: μ_CV = 0 exactly; at m = 0 the forecast's mode probabilities are μ
    M = np.array([[1.0, 1e-300], [1e-300, 1.0]])  # rows sum to 1 in float64
    eng = imm([1e-10], dims=(2, 1), mu0=(1e-300, 1.0), p0=(1e-8, 1e-8, 0.0),
              modes=(MotionModel.CV, MotionModel.HOLD), M=M)
    eng.step([1.0])
    assert eng.mu == [0.0, 1.0]
    _, P = unpack_state(eng.states[1])
    assert eng.forecast_variance() == pytest.approx(P[0, 0], rel=1e-12)  # the HOLD mode's alone
    assert eng.forecast == pytest.approx(eng.states[1][0], rel=1e-12)


def test_packing_layout() -> None:
    x = np.array([1.0, 2.0, 3.0])
    P = np.array([[11.0, 12.0, 13.0], [12.0, 22.0, 23.0], [13.0, 23.0, 33.0]])
    s = pack_state(x, P)
    assert s == (1.0, 2.0, 3.0, 11.0, 12.0, 13.0, 22.0, 23.0, 33.0)
    assert pack_state(x.reshape(1, 3), P) == s  # any shape of three entries
    xu, Pu = unpack_state(s)
    np.testing.assert_array_equal(xu, x)
    np.testing.assert_array_equal(Pu, P)
    F = np.array([[1.0, 0.1, 0.2], [0.0, 0.3, 0.4], [0.0, 0.0, 0.5]])
    assert pack_f(F) == (0.1, 0.2, 0.3, 0.4, 0.5)
    assert pack_q(P) == (11.0, 12.0, 13.0, 22.0, 23.0, 33.0)
    for i, j, v in [(0, 0, 2.0), (1, 0, 0.1), (2, 0, 0.1), (2, 1, 0.1)]:
        bad = F.copy()
        bad[i, j] = v
        with pytest.raises(ValueError, match=r"upper-triangular F with F\[0, 0\] = 1"):
            pack_f(bad)


# -- the motion models --------------------------------------------------------------------------
@pytest.mark.parametrize("model", MODES)
def test_models_equal_their_closed_forms(model: MotionModel) -> None:
    for dt in (DT, 0.1):
        np.testing.assert_allclose(transition_matrix(model, dt), ref_F(model, dt), rtol=0, atol=1e-15)
        np.testing.assert_allclose(
            process_noise(model, dt, 2.5), ref_Q(model, dt, 2.5), rtol=1e-12, atol=0
        )
    F, Q = ref_F(model, 0.1), ref_Q(model, 0.1, 2.5)
    for m in (0, 1, 4):
        a, qm = forecast_row(transition_matrix(model, 0.1), process_noise(model, 0.1, 2.5), m)
        Fm = np.linalg.matrix_power(F, m)
        Qm = ref_noise_sum(F, Q, m)
        np.testing.assert_allclose(a, Fm[0], rtol=1e-12, atol=1e-15)
        assert qm == pytest.approx(Qm[0, 0], rel=1e-12, abs=0)


def test_markov_power_and_transition_checks() -> None:
    np.testing.assert_allclose(markov_power(M3, 3), M3 @ M3 @ M3, rtol=1e-14)
    np.testing.assert_array_equal(markov_power(M3, 0), np.eye(3))
    check_transition(M3)
    check_transition(np.eye(2))  # 0 and 1 are probabilities
    for bad, words in [
        (np.ones((2, 3)) / 3, "square"),
        (np.ones(3) / 3, "square"),
        (np.array([[1.2, -0.2], [0.5, 0.5]]), r"\[0, 1\]"),
        (np.array([[0.6, 0.6, -0.2], [0.2, 0.3, 0.5], [0.1, 0.1, 0.8]]), r"\[0, 1\]"),  # only one < 0
        (np.array([[1.5, 0.0], [0.5, 0.5]]), r"\[0, 1\]"),  # only one > 1
        (np.array([[np.nan, 1.0], [0.5, 0.5]]), r"\[0, 1\]"),
        (np.array([[0.5, 0.4], [0.5, 0.5]]), "rows must sum to 1"),
        (np.array([[0.6, 0.5], [0.5, 0.5]]), "rows must sum to 1"),
        (np.array([[0.5, 0.5], [0.5, 0.5 + 1e-9]]), "rows must sum to 1"),
    ]:
        with pytest.raises(ValueError, match=words):
            check_transition(bad, "M")
    # columns summing to 1 with rows that do not: the convention is rows (P(i -> j))
    with pytest.raises(ValueError, match="rows"):
        check_transition(np.array([[0.9, 0.2], [0.1, 0.8]]))


def test_coerce_enum_accepts_members_and_values_and_names_the_options() -> None:
    assert coerce_enum("cv", MotionModel, "model") is MotionModel.CV
    assert coerce_enum(MotionModel.CA, MotionModel, "model") is MotionModel.CA
    assert coerce_enum("fast", Backend, "backend") is Backend.FAST
    with pytest.raises(ValueError, match=r"backend must be one of Backend.FAST \('fast'\), Backend.FILTERPY"):
        coerce_enum("gpu", Backend, "backend")
    assert [m.dim for m in MODES] == [1, 2, 3]
