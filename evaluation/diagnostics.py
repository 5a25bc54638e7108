"""Warnings where a number of a results document means little (docs/architecture.md, "Layout and
who may import whom": the diagnostics are the evaluation's).

``diagnose(doc)`` reads a ``results.json`` document (``Results.to_dict()``, or the file read
back) and returns plain-language warnings: too few test samples, a test in which ψ hardly moves,
a model confidence set that cannot separate models, a fold that decides the pooled score, a
stream that is mostly missing, trainings that did not converge or never beat persistence,
models far worse than persistence; at each frame's delay (the ``delay_trace`` section): a
delay bin with few frames, a network asked for delays beyond its training; and of the glove →
Allegro mapping comparison (the
``mapping`` section): too few test pairs, a learned mapping that does not beat the mean pose, a
split by sessions that fitted the mappings on one recording. It is a pure function: it reads the document, computes
nothing that the runner did not record, and changes nothing.

Every warning is ``{"code", "subject", "message"}``: ``code`` one of ``CODES``; ``subject`` what
it is about — ``"test"`` (the test data as a whole, one warning per lookahead where the
lookahead matters), ``"fold k"``, a stream name (``"vis"``) or a model key (``"Model/stream"``,
one warning per model naming all its lookaheads), ``"mapping"`` (the mapping comparison as a
whole) or a mapping's name (``"RidgeMapping"``); ``message`` one sentence with the numbers.
The order is stable: by code in ``CODES`` order, then by lookahead, then by subject (sorted).

Sections the document lacks (a run without folds, an older runner) and values that are missing,
``None`` or not finite are skipped, never guessed.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

__all__ = [
    "BUDGET_STOP_REASONS",
    "CODES",
    "FOLD_ERROR_SHARE",
    "FOLD_SAMPLE_FACTOR",
    "MAX_BEYOND_FRACTION",
    "MAX_MISSING_FRACTION",
    "MAX_OUTSIDE_TRAIN_FRACTION",
    "MCS_MSE_RATIO",
    "MIN_BLOCKS",
    "MIN_DELAY_BIN_FRAMES",
    "MIN_MAPPING_TEST_PAIRS",
    "MIN_MAPPING_TRAIN_SESSIONS",
    "MIN_SKILL",
    "MIN_TEST_SAMPLES",
    "STATIC_NOISE_RATIO",
    "STILL_IMPROVING_FRACTION",
    "diagnose",
]

#: Fewer scored test samples than this at a lookahead: errors and rankings rest on little data.
MIN_TEST_SAMPLES = 1000
#: Fewer independent blocks than this in the block bootstrap / MCS at a lookahead: the intervals
#: and the model confidence set have next to no power (ten blocks ≈ ten observations).
MIN_BLOCKS = 10
#: The test is static when the standard deviation of ψ over its scored frames is below this
#: many times the observation noise (the RMSE of the best stream against ψ), or ψ is constant.
STATIC_NOISE_RATIO = 1.0
#: More than this share of the scored test targets outside the training part's ψ range: the
#: min-max scaled networks must extrapolate there.
MAX_OUTSIDE_TRAIN_FRACTION = 0.1
#: A stream missing in more than this fraction of the test frames.
MAX_MISSING_FRACTION = 0.5
#: Skill (1 − MSE / MSE of persistence) below this: more than twice persistence's MSE.
MIN_SKILL = -1.0
#: The MCS lacks power when it keeps a model whose MSE is more than this many times the best's.
MCS_MSE_RATIO = 10.0
#: A fold dominates a model's pooled score when it holds more than this share of the model's
#: pooled squared error …
FOLD_ERROR_SHARE = 0.5
#: … while holding fewer than ``FOLD_SAMPLE_FACTOR / K`` of the pooled samples (K folds).
FOLD_SAMPLE_FACTOR = 1.5
#: Fewer held-out glove/Allegro pairs than this: the mapping RMSEs rest on little data. With
#: errors roughly Gaussian and n independent poses, an MSE estimate has a relative standard error
#: of about √(2/n) (a per-joint RMSE about √(1/(2n))): at 100 pairs ±14 % on the MSE, ±7 % on the
#: RMSE; at 30 pairs ±26 % and ±13 % — as large as the gaps between the mappings. Static pairs of
#: one recording are not independent either, so this is a floor, not a comfort.
MIN_MAPPING_TEST_PAIRS = 100
#: Fewer training sessions than this in a mapping split by sessions: the mappings saw one
#: recording (one person, one donning of the glove), so the held-out score measures how one
#: recording's calibration carries over to another, not what a mapping fitted on several learns.
MIN_MAPPING_TRAIN_SESSIONS = 2
#: Stop reasons meaning "the budget ran out" rather than early stopping on validation: the values
#: of ``models.training.StopReason.MAX_STEPS`` (step mode) and ``.EPOCHS`` (epoch mode).
BUDGET_STOP_REASONS = frozenset({"max_steps", "epochs"})
#: Without an explicit ``converged`` flag, a training that ran out of budget is taken as still
#: improving when its best validation loss came in the last (1 − this) of its steps.
STILL_IMPROVING_FRACTION = 0.9

#: Fewer scored frames than this in a delay bin of the ``delay_trace`` section: the bin's errors,
#: ranking and coverage rest on a handful of bursts (spikes come in runs, so the frames of a bin
#: are far from independent).
MIN_DELAY_BIN_FRAMES = 100
#: More than this share of the scored frames met a delay beyond the horizons a network was
#: trained for (a fixed-m network more than half a frame beyond its largest m; a multi-horizon
#: network's clamped frames).
MAX_BEYOND_FRACTION = 0.01

#: The warning codes, in the order ``diagnose`` returns them.
CODES = (
    "too_few_test_samples",  # fewer than MIN_TEST_SAMPLES scored test samples at a lookahead
    "static_test",  # the test ψ moves less than the observation noise
    "test_outside_training_range",  # many test targets outside the training ψ range
    "mcs_without_power",  # the model confidence set keeps far worse models, or has few blocks
    "fold_dominates",  # one fold holds most of a model's pooled squared error
    "stream_mostly_missing",  # a stream missing in most test frames
    "not_converged",  # a training ran out of budget while still improving
    "not_better_than_persistence",  # a training never beat persistence on validation
    "skill_below_minus_one",  # a model with over twice persistence's MSE
    "mapping_few_test_pairs",  # fewer than MIN_MAPPING_TEST_PAIRS held-out glove/Allegro pairs
    "mapping_not_better_than_mean",  # a learned mapping's held-out MSE not below MeanPose's
    "mapping_few_training_sessions",  # mapping split by sessions, fewer than MIN_MAPPING_TRAIN_SESSIONS to train
    "fit_at_bound",  # a filter parameter fitted onto an edge of its search
    "delay_bin_thin",  # a delay bin with fewer than MIN_DELAY_BIN_FRAMES scored frames, or none
    "horizon_beyond_training",  # a network asked for delays beyond the horizons it was trained for
)

_Warning = dict[str, str]


def diagnose(doc: Mapping[str, Any]) -> list[dict[str, str]]:
    """Warnings about numbers of a results document that mean little.

    Parameters
    ----------
    doc : mapping
        A ``results.json`` document. Read: ``rows``; ``statistics[str(m)]`` (``n``, ``best``,
        ``mcs.included``, ``blocks``, ``block_length``); ``dataset.test_psi`` (``range_rad``,
        ``std_rad``, ``frames``); ``streams.accuracy[k]`` (``rmse_deg``, ``missing_fraction``)
        and ``streams.used``; ``training["Model/stream"][str(m)]`` (``steps``, ``epochs``,
        ``stop_reason``, ``best_step``, ``converged``, ``val_mse``, ``val_mse_persistence``, and
        under rolling origin ``per_fold``: the same for each fold's training);
        ``folds`` (``k``, ``per_fold[i]``: ``fold``, ``n[str(m)]``, ``mse[str(m)][key]``).
        ``mapping`` (``n``, ``rmse``, ``skill``, ``baseline``, ``learned``, ``split``,
        ``split_sessions``); ``filter_fits["Model/stream"][str(m)]["at_bound"]`` (the filter
        parameters fitted onto an edge of their search); ``delay_trace`` (``bins[i]``: ``label``,
        ``n``, ``segments``, ``possible``; ``models[j]``: ``model``, ``stream``, ``how``, ``trained``,
        ``max_lookahead``, ``beyond_trained``; ``frames``). Any of them may be missing.

    Returns
    -------
    list of dict
        ``{"code", "subject", "message"}`` each, in the module's stable order; empty when
        nothing is wrong.
    """
    if not isinstance(doc, Mapping):
        raise TypeError(f"diagnose needs a results.json document (a mapping), got {type(doc).__name__}")
    out: list[_Warning] = []
    out += _too_few_test_samples(doc)
    out += _static_test(doc)
    out += _test_outside_training_range(doc)
    out += _mcs_without_power(doc)
    out += _fold_dominates(doc)
    out += _stream_mostly_missing(doc)
    out += _not_converged(doc)
    out += _not_better_than_persistence(doc)
    out += _skill_below_minus_one(doc)
    out += _mapping_few_test_pairs(doc)
    out += _mapping_not_better_than_mean(doc)
    out += _mapping_few_training_sessions(doc)
    out += _fit_at_bound(doc)
    out += _delay_bin_thin(doc)
    out += _horizon_beyond_training(doc)
    return out


# -- reading the document ------------------------------------------------------------------------
def _num(x: Any) -> float | None:
    """``x`` as a finite float, or None (missing, None, bool, text, NaN, inf)."""
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
        return None
    f = float(x)
    return f if math.isfinite(f) else None


def _map(x: Any) -> Mapping[str, Any]:
    return x if isinstance(x, Mapping) else {}


def _seq(x: Any) -> Sequence[Any]:
    return x if isinstance(x, (list, tuple)) else ()


def _m(x: Any) -> int | None:
    """A lookahead (int ≥ 1) from a row's value or a ``str(m)`` key, else None."""
    if isinstance(x, bool):
        return None
    if isinstance(x, numbers.Integral):
        m = int(x)
    elif isinstance(x, str) and x.strip().isdigit():
        m = int(x)
    else:
        return None
    return m if m >= 1 else None


def _rows_all(doc: Mapping[str, Any]) -> dict[int, dict[str, Mapping[str, Any]]]:
    """Rows of object ``all``: lookahead → model key → row."""
    out: dict[int, dict[str, Mapping[str, Any]]] = {}
    for r in _seq(doc.get("rows")):
        r = _map(r)
        m = _m(r.get("lookahead"))
        if m is None or r.get("object", "all") != "all" or "model" not in r:
            continue
        out.setdefault(m, {})[_key(r)] = r
    return out


def _key(row: Mapping[str, Any]) -> str:
    return f"{row.get('model')}/{row.get('stream')}"


def _statistics(doc: Mapping[str, Any]) -> dict[int, Mapping[str, Any]]:
    out = {}
    for k, v in _map(doc.get("statistics")).items():
        m = _m(k)
        if m is not None and isinstance(v, Mapping):
            out[m] = v
    return dict(sorted(out.items()))


def _join(items: Iterable[str]) -> str:
    """``a``, ``a and b``, ``a, b and c``."""
    items = list(items)
    if len(items) <= 1:
        return "".join(items)
    return ", ".join(items[:-1]) + " and " + items[-1]


def _ms(ms: Iterable[int]) -> str:
    return "m = " + ", ".join(str(m) for m in ms)


def _few(names: Sequence[str], most: int = 3) -> str:
    more = len(names) - most
    return _join([*names[:most], f"{more} more"]) if more > 0 else _join(names)


def _w(code: str, subject: str, message: str) -> _Warning:
    return {"code": code, "subject": subject, "message": message}


# -- the checks ----------------------------------------------------------------------------------
def _too_few_test_samples(doc: Mapping[str, Any]) -> list[_Warning]:
    stats, rows = _statistics(doc), _rows_all(doc)
    n_at: dict[int, int] = {}
    for m in sorted(set(stats) | set(rows)):
        n = _num(stats.get(m, {}).get("n"))
        if n is None:
            ns = [_num(r.get("n")) for r in rows.get(m, {}).values()]
            ns = [v for v in ns if v is not None]
            n = max(ns) if ns else None
        if n is not None:
            n_at[m] = int(n)
    low = {m: n for m, n in n_at.items() if n < MIN_TEST_SAMPLES}
    if not low:
        return []
    counts = _join(f"{n} at m = {m}" for m, n in low.items())
    return [
        _w(
            "too_few_test_samples",
            "test",
            f"The test scores fewer than {MIN_TEST_SAMPLES} samples ({counts}), so its errors,"
            " intervals and rankings rest on little data.",
        )
    ]


def _static_test(doc: Mapping[str, Any]) -> list[_Warning]:
    psi = _map(_map(doc.get("dataset")).get("test_psi"))
    std, span = _num(psi.get("std_rad")), _num(psi.get("range_rad"))
    if std is None:
        return []
    streams = _map(doc.get("streams"))
    acc = _map(streams.get("accuracy"))
    used = [k for k in _seq(streams.get("used")) if k in acc] or list(acc)
    noise = {k: _num(_map(acc[k]).get("rmse_deg")) for k in used}
    noise = {k: v for k, v in noise.items() if v is not None}
    if not noise:
        return []
    best = min(sorted(noise), key=noise.__getitem__)
    noise_rad = math.radians(noise[best])
    if not (std < STATIC_NOISE_RATIO * noise_rad or span == 0.0 or std == 0.0):
        return []
    frames = _num(psi.get("frames"))
    over = f" over {int(frames)} scored frames" if frames is not None else ""
    spans = f", range {math.degrees(span):.3g} deg" if span is not None else ""
    return [
        _w(
            "static_test",
            "test",
            f"The test psi hardly moves (standard deviation {math.degrees(std):.3g} deg{spans}{over})"
            f" against an observation noise of {noise[best]:.3g} deg RMSE on the best stream, {best},"
            " so the rankings reflect noise rather than motion.",
        )
    ]


def _test_outside_training_range(doc: Mapping[str, Any]) -> list[_Warning]:
    frac = _num(_map(_map(doc.get("dataset")).get("test_psi")).get("outside_train_fraction"))
    if frac is None or frac <= MAX_OUTSIDE_TRAIN_FRACTION:
        return []
    learned = sorted({_key(r) for r in _seq(doc.get("rows")) if _map(r).get("family") == "learned"})
    who = f" — {', '.join(learned)} among them" if learned else ""
    return [
        _w(
            "test_outside_training_range",
            "test",
            f"{100 * frac:.0f} % of the scored test targets lie outside the psi range of the training data they"
            f" were predicted from, so models fitted on that range (min-max scaled networks{who}) extrapolate there.",
        )
    ]


def _mcs_without_power(doc: Mapping[str, Any]) -> list[_Warning]:
    rows = _rows_all(doc)
    out = []
    for m, st in _statistics(doc).items():
        mse = {k: _num(r.get("mse")) for k, r in rows.get(m, {}).items()}
        mse = {k: v for k, v in mse.items() if v is not None}
        included = [k for k in _seq(_map(st.get("mcs")).get("included")) if isinstance(k, str)]
        best = st.get("best") if st.get("best") in mse else (min(sorted(mse), key=mse.__getitem__) if mse else None)
        far: list[tuple[float, str]] = []
        if best is not None and mse[best] > 0:
            far = sorted(
                ((mse[k] / mse[best], k) for k in included if k in mse and mse[k] > MCS_MSE_RATIO * mse[best]),
                key=lambda p: (-p[0], p[1]),
            )
        blocks, length = _num(st.get("blocks")), _num(st.get("block_length"))
        few_blocks = blocks is not None and blocks < MIN_BLOCKS
        if not far and not few_blocks:
            continue
        of = f" of {int(length)} frames" if length is not None else ""
        had = f"{int(blocks)} independent blocks{of}" if blocks is not None else None
        if far:
            names = _few([f"{k} ({r:.0f}x)" for r, k in far])
            if had is None:
                why = "so"
            elif few_blocks:
                why = f"with only {had} (fewer than {MIN_BLOCKS})"
            else:
                why = f"with {had}"
            msg = (
                f"At m = {m} the model confidence set keeps {len(far)} model{'s' if len(far) > 1 else ''}"
                f" with over {MCS_MSE_RATIO:g} times the MSE of the best, {best} ({mse[best]:.3g} rad²):"
                f" {names}; {why} the test cannot separate them."
            )
        else:
            msg = (
                f"At m = {m} the block bootstrap and the model confidence set had only {had} (fewer than"
                f" {MIN_BLOCKS}), so the intervals are unreliable and the test cannot separate the models."
            )
        out.append(_w("mcs_without_power", "test", msg))
    return out + _delay_mcs_without_power(doc)


def _delay_mcs_without_power(doc: Mapping[str, Any]) -> list[_Warning]:
    """The same check on the model confidence sets of the ``delay_trace`` section (all frames,
    then each delay bin)."""
    dt = _map(doc.get("delay_trace"))
    mcs = _map(dt.get("mcs"))
    labels = [_map(b).get("label") for b in _seq(dt.get("bins"))]
    sets = [("at each frame's delay", None, mcs.get("overall"))]
    sets += [(f"delay bin {lab}", i, inc) for i, (lab, inc) in enumerate(zip(labels, _seq(mcs.get("bins"))))]
    out = []
    for subject, b, included in sets:
        mse: dict[str, float] = {}
        for r in _seq(dt.get("models")):
            r = _map(r)
            per_bin = _seq(r.get("bins"))
            st = _map(r.get("overall")) if b is None else _map(per_bin[b] if b < len(per_bin) else None)
            v = _num(st.get("mse"))
            if v is not None:
                mse[_key(r)] = v
        keep = [k for k in _seq(included) if isinstance(k, str) and k in mse]
        if not mse or not keep:
            continue
        best = min(sorted(mse), key=mse.__getitem__)
        if mse[best] <= 0:
            continue
        far = sorted(((mse[k] / mse[best], k) for k in keep if mse[k] > MCS_MSE_RATIO * mse[best]),
                     key=lambda p: (-p[0], p[1]))  # fmt: skip
        if far:
            names = _few([f"{k} ({r:.0f}x)" for r, k in far])
            out.append(
                _w(
                    "mcs_without_power",
                    subject,
                    f"{'At each frame' + chr(39) + 's delay' if b is None else 'In the ' + subject} the model"
                    f" confidence set keeps {len(far)}"
                    f" model{'s' if len(far) > 1 else ''} with over {MCS_MSE_RATIO:g} times the MSE of the best,"
                    f" {best} ({mse[best]:.3g} rad²): {names}; its frames are too few or too correlated"
                    " for the test to separate them.",
                )
            )
    return out


def _fold_dominates(doc: Mapping[str, Any]) -> list[_Warning]:
    folds = _map(doc.get("folds"))
    per_fold = [_map(f) for f in _seq(folds.get("per_fold"))]
    k = _num(folds.get("k")) or float(len(per_fold))
    if k < 2 or len(per_fold) < 2:
        return []
    stats = _statistics(doc)
    labels = [f.get("fold", i) for i, f in enumerate(per_fold)]
    ms = sorted({m for f in per_fold for m in (_m(x) for x in _map(f.get("n"))) if m is not None})
    # fold index -> [(m, key, error share, sample share)]
    hits: dict[int, list[tuple[int, str, float, float]]] = {}
    for m in ms:
        n = [_num(_map(f.get("n")).get(str(m))) or 0.0 for f in per_fold]
        total_n = sum(n)
        if total_n <= 0:
            continue
        mse = [_map(_map(f.get("mse")).get(str(m))) for f in per_fold]
        keys = sorted({key for per in mse for key in per})
        for key in keys:
            se = []
            for i in range(len(per_fold)):
                v = _num(mse[i].get(key))
                if v is None and n[i] > 0:
                    break
                se.append(n[i] * (v or 0.0))  # the fold's summed squared error, rad²
            else:
                total = sum(se)
                if total <= 0:
                    continue
                for i, e in enumerate(se):
                    share, samples = e / total, n[i] / total_n
                    if share > FOLD_ERROR_SHARE and samples < FOLD_SAMPLE_FACTOR / k:
                        hits.setdefault(i, []).append((m, key, share, samples))
    out = []
    for i in sorted(hits):
        found = hits[i]
        best_hits = [h for h in found if stats.get(h[0], {}).get("best") == h[1]]
        lead = best_hits[0] if best_hits else max(found, key=lambda h: (h[2], -h[0]))
        m, key, share, samples = lead
        tag = " (the best model there)" if best_hits else ""
        others = sorted({h[1] for h in found} - {key})
        also = ""
        if others:
            at = sorted({h[0] for h in found if h[1] != key})
            also = (
                f", and more than {FOLD_ERROR_SHARE:.0%} of it for {len(others)} other"
                f" model{'s' if len(others) > 1 else ''} at {_ms(at)}"
            )
        out.append(
            _w(
                "fold_dominates",
                f"fold {labels[i]}",
                f"Fold {labels[i]} holds {samples:.0%} of the scored samples at m = {m} but {share:.0%}"
                f" of the pooled squared error of {key}{tag}{also}, so a few hard samples in it decide"
                " the pooled scores.",
            )
        )
    return out


def _stream_mostly_missing(doc: Mapping[str, Any]) -> list[_Warning]:
    acc = _map(_map(doc.get("streams")).get("accuracy"))
    out = []
    for k in sorted(acc):
        frac = _num(_map(acc[k]).get("missing_fraction"))
        if frac is not None and frac > MAX_MISSING_FRACTION:
            out.append(
                _w(
                    "stream_mostly_missing",
                    str(k),
                    f"The {k} stream is missing in {frac:.0%} of the test frames (more than"
                    f" {MAX_MISSING_FRACTION:.0%}), so models on it mostly predict without a fresh"
                    " observation.",
                )
            )
    return out


def _fit_at_bound(doc: Mapping[str, Any]) -> list[_Warning]:
    out = []
    for key, by_m in sorted(_map(doc.get("filter_fits")).items()):
        hits: dict[str, list[int]] = {}
        for mk, fit in _map(by_m).items():
            m = _m(mk)
            bound = _map(fit).get("at_bound") if isinstance(fit, Mapping) else None
            if m is None or not isinstance(bound, list):
                continue
            for name in bound:
                hits.setdefault(str(name), []).append(m)
        if hits:
            parts = [f"{name} at m = {', '.join(str(m) for m in sorted(ms))}" for name, ms in sorted(hits.items())]
            out.append(
                _w(
                    "fit_at_bound",
                    str(key),
                    f"The fit of {key} ended on the edge of its search range for {'; '.join(parts)}:"
                    " the value in use is that edge, not an estimate, and the optimum may lie beyond it"
                    " (a degenerate training series, or a model that does not suit the data).",
                )
            )
    return out


def _trainings(doc: Mapping[str, Any]) -> dict[str, dict[int, Mapping[str, Any]]]:
    out: dict[str, dict[int, Mapping[str, Any]]] = {}
    for key, by_m in _map(doc.get("training")).items():
        for mk, summary in _map(by_m).items():
            m = _m(mk)
            if m is not None and isinstance(summary, Mapping):
                out.setdefault(str(key), {})[m] = summary
    return {k: dict(sorted(v.items())) for k, v in sorted(out.items())}


def _still_improving(s: Mapping[str, Any]) -> bool:
    if isinstance(s.get("converged"), bool):
        return not s["converged"]
    steps, best = _num(s.get("steps")), _num(s.get("best_step"))
    return (
        s.get("stop_reason") in BUDGET_STOP_REASONS
        and steps is not None
        and best is not None
        and best >= STILL_IMPROVING_FRACTION * steps
    )


def _parts(summary: Mapping[str, Any]) -> list[Mapping[str, Any]]:
    """A training summary and, under rolling origin, the summaries of its folds' trainings."""
    return [summary, *(p for p in _seq(summary.get("per_fold")) if isinstance(p, Mapping))]


def _not_converged(doc: Mapping[str, Any]) -> list[_Warning]:
    out = []
    for key, by_m in _trainings(doc).items():
        bad = {m: [p for p in _parts(s) if _still_improving(p)] for m, s in by_m.items()}
        bad = {m: ps for m, ps in bad.items() if ps}
        if not bad:
            continue
        m0, (s, *_) = next(iter(bad.items()))
        facts = []
        if _num(s.get("steps")) is not None:
            facts.append(f"{int(s['steps'])} steps")
        if _num(s.get("epochs")) is not None:
            facts.append(f"{s['epochs']:.3g} epochs")
        if isinstance(s.get("stop_reason"), str):
            facts.append(f"stop reason {s['stop_reason']}")
        if _num(s.get("best_step")) is not None:
            facts.append(f"best validation loss at step {int(s['best_step'])}")
        detail = f" ({', '.join(facts)}{' at m = ' + str(m0) if len(bad) > 1 else ''})" if facts else ""
        folds = sorted({str(p["fold"]) for ps in bad.values() for p in ps if "fold" in p})
        where = f" (in fold{'s' if len(folds) > 1 else ''} {_join(folds)})" if folds else ""
        out.append(
            _w(
                "not_converged",
                key,
                f"The training of {key} at {_ms(bad)}{where} ended before it converged{detail}, so"
                " more training may change its scores.",
            )
        )
    return out


def _not_better_than_persistence(doc: Mapping[str, Any]) -> list[_Warning]:
    out = []
    for key, by_m in _trainings(doc).items():
        bad = {}
        for m, summary in by_m.items():
            for s in _parts(summary):  # the first of its trainings (folds) that did not beat it
                v, p = _num(s.get("val_mse")), _num(s.get("val_mse_persistence"))
                if v is not None and p is not None and v >= p:
                    bad[m] = (v, p)
                    break
        if not bad:
            continue
        pairs = _join(f"{v:.3g} vs {p:.3g} at m = {m}" for m, (v, p) in bad.items())
        out.append(
            _w(
                "not_better_than_persistence",
                key,
                f"{key} never beat persistence on the validation data (validation MSE {pairs}),"
                " so it learned nothing that repeating the last observation does not give.",
            )
        )
    return out


def _skill_below_minus_one(doc: Mapping[str, Any]) -> list[_Warning]:
    by_key: dict[str, list[tuple[int, float]]] = {}
    for m, rows in sorted(_rows_all(doc).items()):
        for key, r in rows.items():
            s = _num(r.get("skill"))
            if s is not None and s < MIN_SKILL:
                by_key.setdefault(key, []).append((m, s))
    out = []
    for key in sorted(by_key):
        found = by_key[key]
        skills = _join(f"{s:.2f} at m = {m}" for m, s in found)
        worst = min(s for _, s in found)
        out.append(
            _w(
                "skill_below_minus_one",
                key,
                f"{key} has skill {skills} (below {MIN_SKILL:g}): its MSE is up to {1 - worst:.1f} times"
                " that of persistence on the same stream and samples, a sign of a failed fit or a"
                " broken input.",
            )
        )
    return out


# -- the glove → Allegro mapping -----------------------------------------------------------------
def _mapping_n(mp: Mapping[str, Any]) -> int | None:
    """The held-out pairs of the mapping comparison (every mapping is scored on the same ones)."""
    ns = [v for v in (_num(x) for x in _map(mp.get("n")).values()) if v is not None]
    return int(max(ns)) if ns else None


def _mapping_few_test_pairs(doc: Mapping[str, Any]) -> list[_Warning]:
    mp = _map(doc.get("mapping"))
    n = _mapping_n(mp)
    if n is None or n >= MIN_MAPPING_TEST_PAIRS:
        return []
    parts = _seq(_map(mp.get("split_sessions")).get("test"))
    of = (
        f" from {len(parts)} test session{'s' if len(parts) != 1 else ''}"
        if mp.get("split") == "session" and parts
        else ""
    )
    return [
        _w(
            "mapping_few_test_pairs",
            "mapping",
            f"The mapping comparison is scored on {n} held-out glove/Allegro pairs{of} (fewer than"
            f" {MIN_MAPPING_TEST_PAIRS}), so each RMSE is known to about ±{100 * math.sqrt(1 / (2 * n)):.0f} %"
            " at best and close mappings cannot be told apart.",
        )
    ]


def _mapping_not_better_than_mean(doc: Mapping[str, Any]) -> list[_Warning]:
    mp = _map(doc.get("mapping"))
    rmse = _map(mp.get("rmse"))
    base = mp.get("baseline")
    if not isinstance(base, str) or _num(rmse.get(base)) is None:
        return []
    r0 = _num(rmse[base])
    n = _mapping_n(mp)
    on = f" on the same {n} test pairs" if n is not None else " on the same test pairs"
    out = []
    for name in sorted({str(k) for k in _seq(mp.get("learned")) if k != base}):
        r = _num(rmse.get(name))
        if r is None or r0 is None or r < r0:
            continue
        sk = _num(_map(mp.get("skill")).get(name))
        skill = f", skill {sk:.2f}" if sk is not None else ""
        out.append(
            _w(
                "mapping_not_better_than_mean",
                name,
                f"{name}'s held-out RMSE ({r:.3g} rad{skill}) is not below {base}'s ({r0:.3g} rad){on}, so it"
                " learned nothing from the glove that the training pairs' mean pose does not give.",
            )
        )
    return out


def _mapping_few_training_sessions(doc: Mapping[str, Any]) -> list[_Warning]:
    mp = _map(doc.get("mapping"))
    parts = _map(mp.get("split_sessions"))
    train = [str(x) for x in _seq(parts.get("train"))]
    if mp.get("split") != "session" or "train" not in parts or len(train) >= MIN_MAPPING_TRAIN_SESSIONS:
        return []
    n_val, n_test = len(_seq(parts.get("val"))), len(_seq(parts.get("test")))
    which = f", {train[0]}," if len(train) == 1 else ""
    return [
        _w(
            "mapping_few_training_sessions",
            "mapping",
            f"The mappings were fitted on {len(train)} session{which} in a split by sessions ({len(train)} train,"
            f" {n_val} validation, {n_test} test; fewer than {MIN_MAPPING_TRAIN_SESSIONS} to train), so they saw one"
            " recording, and the held-out scores say how its calibration carries over to another, not what several"
            " would teach.",
        )
    ]


def _delay_bin_thin(doc: Mapping[str, Any]) -> list[_Warning]:
    dt = _map(doc.get("delay_trace"))
    out = []
    for b in _seq(dt.get("bins")):
        b = _map(b)
        n, label = _num(b.get("n")), b.get("label")
        if n is None or label is None or n >= MIN_DELAY_BIN_FRAMES or b.get("possible") is False:
            continue  # (a bin the distribution puts no delay in is empty by construction)
        seg = _num(b.get("segments"))
        where = f" from {int(seg)} test session(s)" if seg else ""
        if n == 0:
            msg = (
                f"No scored frame met a delay in the bin {label}: the test part is too short to meet"
                " those delays, and no model is evaluated there."
            )
        else:
            msg = (
                f"The delay bin {label} holds {int(n)} scored frames{where} (fewer than"
                f" {MIN_DELAY_BIN_FRAMES}): its errors, ranking and coverage rest on a few bursts of"
                " delay; a longer test part, or more sessions, would meet more."
            )
        out.append(_w("delay_bin_thin", f"delay bin {label}", msg))
    return out


def _horizon_beyond_training(doc: Mapping[str, Any]) -> list[_Warning]:
    dt = _map(doc.get("delay_trace"))
    frames = _num(dt.get("frames"))
    if not frames:
        return []
    out = []
    for r in _seq(dt.get("models")):
        r = _map(r)
        k = _num(r.get("beyond_trained"))
        if k is None or k / frames <= MAX_BEYOND_FRACTION:
            continue
        share = f"{100 * k / frames:.1f} %"
        if r.get("max_lookahead") is not None:
            msg = (
                f"{share} of the scored frames ({int(k)}) met a delay beyond the {r.get('max_lookahead')}"
                " frames it was trained to forecast: its output there is clamped to that horizon."
            )
        else:
            trained = ", ".join(str(m) for m in _seq(r.get("trained")))
            msg = (
                f"{share} of the scored frames ({int(k)}) met a delay beyond the lookaheads it was trained"
                f" for (m = {trained}): there it forecasts its largest m, not the frame's delay."
            )
        out.append(_w("horizon_beyond_training", _key(r), msg))
    return sorted(out, key=lambda w: w["subject"])
