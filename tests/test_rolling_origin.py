"""Rolling-origin (expanding-window) evaluation: the folds' indices, pooled scoring, ``auto``.

The fold layout is re-derived here from its definition (K + 1 equal blocks, fold k tests on
block k and fits on what lies more than a gap before it); pooled scores are recomputed fold by
fold with filters fitted here on the fold's own parts, and compared with the runner's.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from estimators import KalmanPredictor, MotionModel, Persistence
from estimators.interface import Series
from evaluation import Dataset, Session, metrics
from evaluation.runner import RunConfig, run_benchmark
from evaluation.splits import SplitMode, rolling_origin_indices, rolling_origin_splits

FPS = 30.0


def blocks(n: int, k: int) -> list[tuple[int, int]]:
    """K + 1 blocks of n frames, block j = [round(j n / (K+1)), round((j+1) n / (K+1)))."""
    e = [round(j * n / (k + 1)) for j in range(k + 2)]
    return [(e[j], e[j + 1]) for j in range(k + 1)]


@pytest.mark.parametrize(("n", "k", "gap"), [(272, 5, 30), (750, 5, 30), (1801, 5, 30), (400, 3, 0), (97, 2, 7)])
def test_no_training_or_validation_sample_within_the_gap_of_a_test_sample(n, k, gap):
    folds = rolling_origin_indices(n, k, gap)
    assert len(folds) == k
    for j, (fold, block) in enumerate(zip(folds, blocks(n, k)[1:]), start=1):
        if fold is None:
            continue
        assert fold.test == block, f"fold {j} must test on block {j}"
        fit = set(range(*fold.train)) | set(range(*fold.val))
        test = set(range(*fold.test))
        assert fit and test and not fit & test
        # every fitting frame lies more than `gap` frames before every test frame
        assert max(fit) < min(test) - gap
        # and validation more than `gap` frames after training
        assert fold.val[0] - fold.train[1] >= gap
        assert fold.train[0] == 0  # the expanding window starts at the session's start
        assert fold.train[1] - fold.train[0] >= gap + 1 and fold.val[1] - fold.val[0] >= gap + 1
    kept = [f for f in folds if f is not None]
    assert kept, "at least the last fold fits these sizes"
    # the test blocks of the folds never overlap and are consecutive
    for a, b in itertools.pairwise(kept):
        assert a.test[1] <= b.test[0]
        assert b.train[1] >= a.train[1]  # expanding


def test_a_fold_too_short_for_its_gaps_is_left_out_and_the_rest_kept():
    # 272 frames, 6 blocks of ~45: folds 1 and 2 leave fewer than gap + 1 = 31 training frames
    folds = rolling_origin_indices(272, 5, 30)
    assert [f is None for f in folds] == [True, True, False, False, False]
    assert folds[2].train == (0, 45) and folds[2].val == (75, 106) and folds[2].test == (136, 181)


def test_the_test_part_starts_with_window_minus_one_frames_of_context_from_the_gap():
    plain = rolling_origin_indices(750, 5, 30)
    ctx = rolling_origin_indices(750, 5, 30, context=19)
    for a, b in zip(plain, ctx):
        assert b.train == a.train and b.val == a.val
        assert b.test == (a.test[0] - 19, a.test[1])
        assert b.test[0] > b.val[1] - 1  # the context frames were never fitted on
    with pytest.raises(ValueError, match="context"):
        rolling_origin_indices(750, 5, 30, context=31)


def test_validation_is_the_last_ninth_of_the_frames_before_the_gap():
    f = rolling_origin_indices(1801, 5, 30)[4]  # test block [1501, 1801)
    before = 1501 - 30
    n_val = math.ceil(before / 9)
    assert f.val == (before - n_val, before) and f.train == (0, before - n_val - 30)


def test_bad_fold_arguments_are_refused():
    with pytest.raises(ValueError, match="folds"):
        rolling_origin_indices(100, 1, 0)
    with pytest.raises(ValueError, match="too short"):
        rolling_origin_splits([session("s", 40, 0)], 5, window=20, lookahead=10)


# -- data ----------------------------------------------------------------------------------------
def session(name: str, n: int, seed: int, obj: str = "cuboid") -> Session:
    """A slowly turning angle (sum of sinusoids) seen with noise and 3 % dropouts."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FPS
    psi = 0.5 * np.sin(0.9 * t + seed) + 0.2 * np.sin(2.3 * t)
    vis = psi + rng.normal(0, 0.01, n)
    vis[rng.random(n) < 0.03] = np.nan
    return Session(t=t, psi=psi, psi_vis=vis, object=obj, name=name)


def scored(series_psi: np.ndarray, vis: np.ndarray, w: int, m: int) -> np.ndarray:
    """The scoring rule by its words, inside one test block."""
    first = int(np.flatnonzero(np.isfinite(vis))[0])
    return np.array(
        [n for n in range(w - 1, len(vis) - m) if n >= first and np.isfinite(series_psi[n + m])], dtype=int
    )


def as_series(s: Session, a: int, b: int) -> Series:
    return Series(t=s.t[a:b], z=s.psi_vis[a:b, None], streams=("vis",), psi=s.psi[a:b], name=s.name, object=s.object)


CONFIG = dict(
    preset="quick", lookaheads=(1, 3), models=("Persistence/vis", "KalmanCV/vis"), bootstrap_reps=60,
    timing_steps=50, delay_ms=(30.0,), seed=0,
)  # fmt: skip


def test_pooled_scores_equal_an_independent_per_fold_computation():
    sessions = (session("a", 700, 1), session("b", 640, 2, "sphere"))
    ds = Dataset("short", FPS, sessions)
    res = run_benchmark(ds, RunConfig(split="cv", folds=4, **CONFIG))
    assert res.dataset["split"] == "cv" and res.dataset["folds"] == 4
    W, m_max = 20, 3
    gap = W + m_max
    for m in (1, 3):
        pooled: dict[str, list[np.ndarray]] = {"Persistence/vis": [], "KalmanCV/vis": []}
        per_fold = []
        for k in range(4):
            fold_err: dict[str, list[np.ndarray]] = {"Persistence/vis": [], "KalmanCV/vis": []}
            idx = [rolling_origin_indices(len(s), 4, gap, context=W - 1)[k] for s in sessions]
            train = [as_series(s, *f.train) for s, f in zip(sessions, idx)]
            val = [as_series(s, *f.val) for s, f in zip(sessions, idx)]
            models = {
                "Persistence/vis": Persistence(lookahead=m).fit(train, val),
                "KalmanCV/vis": KalmanPredictor(MotionModel.CV, lookahead=m).fit(train, val),
            }
            for s, f in zip(sessions, idx):
                test = as_series(s, *f.test)
                rows = scored(test.psi, test.z[:, 0], W, m)
                for key, model in models.items():
                    e = model.predict_series(test)[rows] - test.psi[rows + m]
                    fold_err[key].append(e)
                    pooled[key].append(e)
            per_fold.append({key: float(np.mean(np.concatenate(v) ** 2)) for key, v in fold_err.items()})
        for key, parts in pooled.items():
            e = np.concatenate(parts)
            row = next(
                r for r in res.rows
                if f"{r['model']}/{r['stream']}" == key and r["lookahead"] == m and r["object"] == "all"
            )  # fmt: skip
            assert row["n"] == e.size
            assert row["mse"] == pytest.approx(float(np.mean(e**2)), rel=1e-9)
        table = res.sections["folds"]["per_fold"]
        assert [f["fold"] for f in table] == [1, 2, 3, 4]
        for mine, theirs in zip(per_fold, table):
            for key, v in mine.items():
                assert theirs["mse"][str(m)][key] == pytest.approx(v, rel=1e-9)


def test_pooled_intervals_never_resample_across_a_fold_or_session():
    sessions = (session("a", 700, 1),)
    res = run_benchmark(Dataset("one", FPS, sessions), RunConfig(split="cv", folds=4, **CONFIG))
    st = res.statistics["1"]
    # one session, four folds: four segments, and at least one block in each
    assert st["segments"] == 4
    assert st["blocks"] >= 4


def test_auto_picks_cv_on_a_short_single_session_and_time_on_a_long_dataset():
    short = run_benchmark(Dataset("short", FPS, (session("a", 750, 3),)), RunConfig(**CONFIG))
    assert short.dataset["split"] == "cv"
    assert "auto" in short.dataset["split_reason"] and "1000" in short.dataset["split_reason"]
    # the default world's size: 12 task sessions of 1801 frames (3 objects)
    long = Dataset(
        "long", FPS, tuple(session(f"s{i}", 1801, i, ("cuboid", "cylinder", "sphere")[i % 3]) for i in range(12))
    )
    res = run_benchmark(long, RunConfig(**{**CONFIG, "models": ("Persistence/vis",)}))
    assert res.dataset["split"] == "time"
    assert "folds" not in res.sections
    # cv covers most of a short session; time would test a tenth of it
    n_cv = next(r["n"] for r in short.rows if r["lookahead"] == 3 and r["object"] == "all")
    assert n_cv > 0.8 * 750


def test_cv_refused_with_a_separate_test_dataset():
    ds = Dataset("a", FPS, (session("a", 700, 1),))
    with pytest.raises(ValueError, match="--test"):
        run_benchmark(ds, RunConfig(split="cv", **CONFIG), test_dataset=Dataset("b", FPS, (session("b", 300, 2),)))


def test_split_mode_values():
    assert SplitMode("cv") is SplitMode.CV
    with pytest.raises(ValueError, match="folds"):
        RunConfig(folds=1)
    assert metrics.segment_blocks([0, 0, 1, 1, 1, 1, 1], 2).tolist() == [0, 0, 1, 1, 2, 2, 2]


def test_a_test_dataset_at_another_frame_rate_is_refused_naming_both_rates():
    from evaluation.resample import FrameRateError

    ds = Dataset("a", FPS, (session("a", 700, 1),))
    t60 = np.arange(600) / 60.0
    other = Session(t=t60, psi=np.sin(t60), psi_vis=np.sin(t60), object="cuboid", name="b60")
    with pytest.raises(FrameRateError, match=r"30.*60|60.*30") as info:
        run_benchmark(ds, RunConfig(**CONFIG), test_dataset=Dataset("b", 60.0, (other,)))
    assert "resample" in str(info.value) and "b60" in str(info.value)
