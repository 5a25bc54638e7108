"""Fitted predictors that leave the report: export a run's models, apply a saved one to a session.

docs/architecture.md, "Saving and deploying a predictor". ``export_predictors`` writes every fitted predictor
of a run (``teleop-intent run --export DIR``) into one folder::

    DIR/
      manifest.json                 format teleop-intent-export/1: one entry per model (below)
      KalmanCV_vis_m1.json          a filter (estimators: teleop-intent-filter/1)
      Encoder_vis_m1.json           a network's checkpoint (models: teleop-intent-checkpoint/1)
      Encoder_vis_m1.safetensors
      StackingEnsemble_both_m1/     a composite's folder (models: teleop-intent-composite/1)

and each entry of ``manifest.json`` says what a control loop needs to run the model::

    {"model": "KalmanCV/vis", "name": "KalmanCV", "stream": "vis", "streams": ["vis"],
     "lookahead": 1, "fps": 30.0, "test_mse": 1.2e-05, "class": "KalmanPredictor",
     "format": "teleop-intent-filter/1", "file": "KalmanCV_vis_m1.json"}

``streams`` are the observation columns the model reads, in order (``["vis", "kin"]`` for a
fusion or stacking model); ``test_mse`` is the run's MSE on its test part (rad², all objects;
null where the model was not scored). Beside ``models`` the manifest holds ``format``
(``teleop-intent-export/1``), ``dataset``, ``run`` (facts of the run such as its split) and
``versions``.

``predict_session`` applies a saved predictor (a file or folder, or an entry of an export's
manifest) to one session and returns ψ̂[n + m] for every frame n, with its variance where the
model gives one. The input ``Series`` is built as the runner builds it
(``evaluation.streams.session_series``): ``vis`` is the session's ``psi_vis``. The ``kin`` and
``fk`` streams are made from ``q_arh`` by the kinaesthetic regressor and the FK calibration that
a run fits on its training part; those are not part of a saved predictor, so a session must carry
such a stream precomputed, as an extra array ``psi_kin`` / ``psi_fk`` of shape (N,) in its
``.npz`` (``psi_<stream>``, named like ``psi_vis``). A stream the session lacks is refused with a
message naming it. ``write_predictions`` writes the result as CSV.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from estimators import saving
from estimators.interface import Predictor, Series
from estimators.saving import MANIFEST, check_keys, confined, fault, integer, number, string
from evaluation._io import atomic_file, atomic_folder, refuse_non_empty
from evaluation.dataset import Session
from evaluation.registry import STREAM_INPUTS
from evaluation.streams import session_series

__all__ = [
    "EXPORT_FORMAT",
    "ExportedModel",
    "FrameRateWarning",
    "Prediction",
    "export_predictors",
    "find_exported",
    "predict_session",
    "read_export",
    "session_inputs",
    "write_predictions",
]

#: The format tag of an export folder's ``manifest.json``.
EXPORT_FORMAT = "teleop-intent-export/1"
#: The most models one export's manifest may list.
MAX_MODELS = 10_000
#: How far (relative) a session's frame rate may be from the model's before a warning.
FPS_TOLERANCE = 0.01
_ENTRY_KEYS = ("model", "name", "stream", "streams", "lookahead", "fps", "test_mse", "class", "format", "file")
_KEYS = ("format", "dataset", "run", "models", "versions")


class FrameRateWarning(UserWarning):
    """A session's frame rate differs from the one its predictor was fitted at by more than 1 %."""


@dataclass(frozen=True)
class ExportedModel:
    """One entry of an export folder's ``manifest.json`` (module docstring).

    Attributes
    ----------
    folder : Path
        The export folder.
    model : str
        ``"Model/stream"``, as in the report (``"KalmanCV/vis"``).
    name, stream : str
        The two parts of ``model``.
    streams : tuple of str
        The observation columns the predictor reads, in order.
    lookahead : int
        m, frames.
    fps : float
        The frame rate (Hz) of the data it was fitted on.
    test_mse : float
        The run's test MSE (rad²), NaN where it was not scored.
    cls, format, file : str
        The predictor's class, its saved format and its file or folder (relative to ``folder``).
    """

    folder: Path
    model: str
    name: str
    stream: str
    streams: tuple[str, ...]
    lookahead: int
    fps: float
    test_mse: float
    cls: str
    format: str
    file: str

    @property
    def path(self) -> Path:
        """The saved predictor (what ``estimators.load_predictor`` opens)."""
        return self.folder / self.file

    def load(self) -> Predictor:
        """The saved predictor, loaded (``estimators.load_predictor``)."""
        return saving.load_predictor(self.path)


@dataclass(frozen=True)
class Prediction:
    """What ``predict_session`` returns.

    Attributes
    ----------
    t : ndarray, shape (N,)
        Time of each frame n, s.
    psi_hat : ndarray, shape (N,)
        ψ̂[n + m], the forecast made at frame n of ψ m frames later, rad (NaN where the model
        makes none, e.g. before a first observation).
    variance : ndarray, shape (N,)
        Its variance, rad²; NaN everywhere for a model that gives none.
    model : str
        The model (``"Model/stream"`` from an export, else the predictor's name).
    cls : str
        The predictor's class.
    streams : tuple of str
        The session's columns it read, in order.
    lookahead : int
        m, frames.
    fps : float or None
        The frame rate the model was fitted at (None where unknown: a network saved by itself).
    session : str
        The session's name.
    """

    t: NDArray[np.float64]
    psi_hat: NDArray[np.float64]
    variance: NDArray[np.float64]
    model: str
    cls: str
    streams: tuple[str, ...]
    lookahead: int
    fps: float | None
    session: str

    @property
    def has_variance(self) -> bool:
        """Whether the model gives a variance (some entry of ``variance`` is finite)."""
        return bool(np.any(np.isfinite(self.variance)))


# -- export -------------------------------------------------------------------------------------
def _safe(text: str) -> str:
    keep = "".join(c if c.isalnum() or c in "-_" else "_" for c in text)
    return keep[:80] or "model"


def _inputs(key: str, pred: Any, given: Mapping[str, Sequence[str]]) -> tuple[str, ...]:
    """The stream columns the model of ``key`` reads, in order."""
    if key in given:
        return tuple(str(s) for s in given[key])
    if getattr(pred, "streams", None):
        return tuple(pred.streams)
    label = key.split("/", 1)[1] if "/" in key else ""
    if label in STREAM_INPUTS:
        return STREAM_INPUTS[label]
    raise ValueError(f"{key}: cannot tell which streams it reads; give info['inputs'][{key!r}]")


def _test_mse(mse: Mapping[Any, Any], key: str, m: int) -> float | None:
    v = mse.get((key, m), mse.get(key))
    if v is None or isinstance(v, bool) or not isinstance(v, (int, float, np.floating)):
        return None
    return float(v) if math.isfinite(float(v)) else None


def _scalar(v: Any) -> bool:
    return v is None or isinstance(v, (str, bool, int)) or (isinstance(v, float) and math.isfinite(v))


def export_predictors(
    fitted: Mapping[Any, Predictor],
    out_dir: str | os.PathLike[str],
    info: Mapping[str, Any],
    *,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Save every fitted predictor of a run into ``out_dir``, with a ``manifest.json``.

    Parameters
    ----------
    fitted : mapping
        ``(key, m) → predictor`` with key ``"Model/stream"``, as the runner keeps them
        (those of the final fold); a plain key ``"Model/stream"`` takes m from the predictor.
    out_dir : path-like
        The folder to write (built under a temporary name and renamed into place).
    info : mapping
        ``fps`` (the run's frame rate, Hz; required), and optionally ``mse`` (``(key, m) →``
        the model's test MSE over all objects, rad²), ``dataset`` (its name), ``inputs``
        (``key → stream columns``, for a key whose stream label is not in
        ``evaluation.registry.STREAM_INPUTS``); any other entry that is a plain JSON value
        (e.g. ``split``, ``seed``) is kept under the manifest's ``run``.
    overwrite : bool
        Replace a non-empty ``out_dir``.

    Returns
    -------
    dict
        The manifest written to ``out_dir / "manifest.json"``.

    Raises
    ------
    FileExistsError
        If ``out_dir`` is not empty and ``overwrite`` is False.
    ValueError
        If ``info`` has no positive ``fps``, a key is not ``"Model/stream"``, or a predictor's
        lookahead or number of streams contradicts its key.
    TypeError
        If a predictor cannot be saved.
    """
    out = Path(out_dir)
    fps = info.get("fps")
    if not (isinstance(fps, (int, float)) and not isinstance(fps, bool) and math.isfinite(fps) and fps > 0):
        raise ValueError(f"export_predictors: info['fps'] must be the run's frame rate (Hz > 0), got {fps!r}")
    mse = dict(info.get("mse", {}))
    given = dict(info.get("inputs", {}))
    dataset = info.get("dataset")
    if dataset is not None and not isinstance(dataset, str):
        raise ValueError(f"export_predictors: info['dataset'] must be a name, got {dataset!r}")
    run = {k: v for k, v in info.items() if k not in ("fps", "mse", "inputs", "dataset") and _scalar(v)}
    items = []
    for k, pred in fitted.items():
        key, m = (k[0], int(k[1])) if isinstance(k, tuple) else (str(k), int(pred.lookahead))
        if not isinstance(key, str) or key.count("/") != 1 or not all(key.split("/")):
            raise ValueError(f"export_predictors: {k!r}: the key must be 'Model/stream'")
        if int(pred.lookahead) != m:
            raise ValueError(f"export_predictors: {key} at m = {m} predicts {pred.lookahead} frames ahead")
        if not callable(getattr(pred, "save", None)):
            raise TypeError(f"export_predictors: {key}: a {type(pred).__name__} cannot be saved")
        streams = _inputs(key, pred, given)
        if len(streams) != int(getattr(pred, "n_streams", 1)):
            raise ValueError(f"export_predictors: {key} reads {pred.n_streams} stream(s), not {streams}")  # type: ignore[attr-defined]
        items.append((key, m, pred, streams))
    items.sort(key=lambda it: (it[0], it[1]))
    refuse_non_empty(out, overwrite, "pass overwrite=True (CLI: --force)")
    with atomic_folder(out) as tmp:
        entries = []
        used: set[str] = set()
        for key, m, pred, streams in items:
            stem = f"{_safe(key)}_m{m}"
            n = 2
            while stem.lower() in used:  # "A/b_c" and "A_b/c" would share a name
                stem, n = f"{_safe(key)}_m{m}_{n}", n + 1
            used.add(stem.lower())
            written = Path(pred.save(tmp / stem))  # type: ignore[attr-defined]
            name, stream = key.split("/")
            entries.append(
                {
                    "model": key,
                    "name": name,
                    "stream": stream,
                    "streams": list(streams),
                    "lookahead": m,
                    "fps": float(fps),
                    "test_mse": _test_mse(mse, key, m),
                    "class": type(pred).__name__,
                    "format": saving.format_of(written),
                    "file": written.relative_to(tmp).as_posix(),
                }
            )
        doc = {
            "format": EXPORT_FORMAT,
            "dataset": dataset,
            "run": run,
            "models": entries,
            "versions": saving.versions(),
        }
        saving.write_document(tmp / MANIFEST, doc)
    return doc


def read_export(folder: str | os.PathLike[str]) -> list[ExportedModel]:
    """The entries of an export folder's ``manifest.json``, every key checked.

    Raises
    ------
    FileNotFoundError
        If there is no manifest.
    ValueError
        If it is not an export manifest or any entry is faulty (naming the file and the key,
        e.g. ``models[2].file`` for a file outside the folder).
    """
    folder = Path(folder)
    file = folder / MANIFEST
    doc = saving.read_document(file, EXPORT_FORMAT)
    check_keys(doc, dict.fromkeys(_KEYS), file)
    if doc["dataset"] is not None:
        string(doc["dataset"], file, "dataset")
    if not isinstance(doc["run"], dict):
        raise fault(file, "run", "an object", doc["run"])
    versions = doc["versions"]
    if not isinstance(versions, dict) or not all(isinstance(v, str) for v in versions.values()):
        raise fault(file, "versions", "an object of version strings", versions)
    models = doc["models"]
    if not isinstance(models, list) or len(models) > MAX_MODELS:
        raise fault(file, "models", f"a list of at most {MAX_MODELS} entries", models)
    out = []
    for j, e in enumerate(models):
        where = f"models[{j}]"
        if not isinstance(e, dict):
            raise fault(file, where, "an object", e)
        check_keys(e, dict.fromkeys(_ENTRY_KEYS), file, where)
        streams = e["streams"]
        if not isinstance(streams, list) or not streams or not all(isinstance(s, str) and s for s in streams):
            raise fault(file, f"{where}.streams", "a non-empty list of stream names", streams)
        key = string(e["model"], file, f"{where}.model")
        name, stream = string(e["name"], file, f"{where}.name"), string(e["stream"], file, f"{where}.stream")
        if key != f"{name}/{stream}":
            raise ValueError(f"{file}: {where}.model: {key!r} is not name/stream = {name}/{stream}")
        confined(folder, e["file"], file, f"{where}.file")
        out.append(
            ExportedModel(
                folder=folder,
                model=key,
                name=name,
                stream=stream,
                streams=tuple(streams),
                lookahead=integer(e["lookahead"], file, f"{where}.lookahead"),
                fps=number(e["fps"], file, f"{where}.fps", positive=True),
                test_mse=number(e["test_mse"], file, f"{where}.test_mse", allow_null=True),
                cls=string(e["class"], file, f"{where}.class"),
                format=string(e["format"], file, f"{where}.format"),
                file=e["file"],
            )
        )
    return out


def is_export(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is an export folder (its ``manifest.json`` has the export format tag)."""
    p = Path(path)
    if not (p / MANIFEST).is_file():
        return False
    try:
        return saving.read_document(p / MANIFEST)["format"] == EXPORT_FORMAT
    except ValueError:
        return False


def find_exported(
    folder: str | os.PathLike[str], model: str | None = None, lookahead: int | None = None
) -> ExportedModel:
    """The entry of an export folder for ``model`` (``"Model/stream"``) and ``lookahead``.

    Either may be left out where only one entry fits.

    Raises
    ------
    ValueError
        If no entry or several fit; the message lists the models (and lookaheads) there are.
    """
    entries = read_export(folder)
    fits = [
        e for e in entries if (model is None or e.model == model) and (lookahead is None or e.lookahead == lookahead)
    ]
    if len(fits) == 1:
        return fits[0]
    listing = ", ".join(sorted({f"{e.model} (m={e.lookahead})" for e in entries})) or "none"
    if not fits:
        want = " ".join(x for x in (model and repr(model), lookahead is not None and f"at m={lookahead}") if x)
        raise ValueError(f"{Path(folder) / MANIFEST}: no model {want}; the export holds {listing}")
    if model is None and len({e.model for e in fits}) > 1:
        raise ValueError(
            f"{Path(folder) / MANIFEST}: holds several models; pick one (--model NAME/stream) of {listing}"
        )
    ms = sorted(e.lookahead for e in fits)
    raise ValueError(
        f"{Path(folder) / MANIFEST}: {fits[0].model} is there at lookaheads {ms}; pick one (--lookahead M)"
    )


# -- predicting ---------------------------------------------------------------------------------
def session_inputs(session: Session, streams: Sequence[str]) -> Series:
    """The ``Series`` of the given stream columns of one session, in that order.

    ``vis`` is the session's ``psi_vis``; any other stream ``s`` is the session's extra array
    ``psi_<s>`` of shape (N,) (module docstring).

    Raises
    ------
    ValueError
        Naming the stream a session lacks (or holds in a bad shape or with inf).
    """
    columns: dict[str, NDArray[np.float64]] = {}
    n = len(session)
    for key in streams:
        if key == "vis":
            if session.psi_vis is None:
                raise ValueError(f"session {session.name!r} has no psi_vis, the 'vis' stream the model reads")
            continue
        array = session.extra.get(f"psi_{key}")
        if array is None:
            what = {"kin": "kinaesthetic regressor", "fk": "FK-geometric calibration"}.get(key, "stream model")
            raise ValueError(
                f"stream {key!r} is not in session {session.name!r}: the model reads it, and a saved predictor"
                f" holds no {what} to make it; store the stream in the session's .npz as an array"
                f" 'psi_{key}' of shape ({n},) (rad, NaN = missing)"
            )
        a = np.asarray(array)
        if a.dtype.kind not in "fiu" or a.shape != (n,) or np.any(np.isinf(a)):
            raise ValueError(
                f"session {session.name!r}: psi_{key} (stream {key!r}) must be ({n},) numbers in rad, no inf;"
                f" got dtype {a.dtype}, shape {a.shape}"
            )
        columns[key] = a.astype(np.float64)
    return session_series(session, columns).select(*streams)


def _model_fps(pred: Any) -> float | None:
    """The frame rate a loaded predictor was fitted at, where it knows (a filter's dt)."""
    dt = getattr(pred, "dt", None)
    if isinstance(dt, float) and dt > 0:
        return 1.0 / dt
    for base, _ in getattr(pred, "bases", ()):
        fps = _model_fps(base)
        if fps is not None:
            return fps
    return None


def _variance(pred: Any, series: Series) -> NDArray[np.float64]:
    """The forecast variance of each frame (the filters' trace); NaN for a model with none."""
    if not getattr(pred, "gives_variance", False):
        return np.full(len(series), np.nan)
    if callable(getattr(pred, "trace", None)):
        return np.asarray(pred.trace(series).forecast_variance, dtype=np.float64)
    from evaluation.runner import _variance_series  # a model with a variance but no trace: the step loop

    return _variance_series(pred, series)


def predict_session(
    model: str | os.PathLike[str] | ExportedModel | Predictor,
    session: Session,
    streams: Sequence[str] | None = None,
) -> Prediction:
    """ψ̂[n + m] (and its variance) for every frame of ``session`` by a saved predictor.

    Parameters
    ----------
    model : path, ExportedModel or Predictor
        A saved predictor (a filter's JSON, a network's checkpoint, a composite's folder), an
        export folder holding one model, an entry of an export's manifest
        (``find_exported``), or a predictor in memory.
    session : Session
    streams : sequence of str, optional
        The session's columns the model reads, in order (``["vis"]``, ``["vis", "kin"]``).
        Taken from the export's manifest or the model (a stacking ensemble knows its streams)
        where they say; needed for a filter or network saved by itself.

    Returns
    -------
    Prediction
        ``t``, ``psi_hat`` and ``variance`` (NaN where the model gives none), with the model's
        name, streams, lookahead and frame rate.

    Warns
    -----
    FrameRateWarning
        If the session's frame rate differs from the model's by more than 1 %: a lookahead of m
        frames is then another time ahead, and a filter's motion model assumes its own period.

    Raises
    ------
    ValueError
        If the model cannot be loaded, its streams are not known or contradict ``streams``, or
        the session lacks one of them (the message names it).
    """
    entry: ExportedModel | None = None
    if isinstance(model, ExportedModel):
        entry = model
    elif not isinstance(model, Predictor) and is_export(model):
        entry = find_exported(model)
    if entry is not None:
        pred = entry.load()
        label, known, fps = entry.model, entry.streams, entry.fps
        if type(pred).__name__ != entry.cls or int(pred.lookahead) != entry.lookahead:
            raise ValueError(
                f"{entry.path}: holds a {type(pred).__name__} at m = {pred.lookahead}; the export's manifest"
                f" lists a {entry.cls} at m = {entry.lookahead}"
            )
    else:
        pred = model if isinstance(model, Predictor) else saving.load_predictor(model)
        known = tuple(getattr(pred, "streams", ()) or ())
        label, fps = str(pred.name), _model_fps(pred)
    want = tuple(str(getattr(s, "value", s)) for s in streams) if streams is not None else None
    if want is not None and known and want != tuple(known):
        raise ValueError(f"{label} reads streams {list(known)}; {list(want)} were asked for")
    use = tuple(known) or want
    if not use:
        k = int(getattr(pred, "n_streams", 1))
        raise ValueError(
            f"{label}: say which session stream(s) it reads ({k} of vis, kin, fk; CLI: --streams"
            f" {'vis' if k == 1 else 'vis,kin'}); a saved {type(pred).__name__} alone does not record them"
        )
    if len(use) != int(getattr(pred, "n_streams", 1)):
        raise ValueError(f"{label} reads {pred.n_streams} stream(s), not {list(use)}")  # type: ignore[attr-defined]
    series = session_inputs(session, use)
    if fps is not None and session.fps > 0 and abs(session.fps - fps) > FPS_TOLERANCE * fps:
        m = int(pred.lookahead)
        warnings.warn(
            f"session {session.name!r} runs at {session.fps:.4g} fps, {label} was fitted at {fps:.4g} fps"
            f" ({session.fps / fps - 1:+.1%}): its {m} frames ahead are {1000 * m / session.fps:.0f} ms here,"
            f" not {1000 * m / fps:.0f} ms",
            FrameRateWarning,
            stacklevel=2,
        )
    psi_hat = np.asarray(pred.predict_series(series), dtype=np.float64)
    variance = _variance(pred, series)
    return Prediction(
        t=series.t,
        psi_hat=psi_hat,
        variance=variance,
        model=label,
        cls=type(pred).__name__,
        streams=use,
        lookahead=int(pred.lookahead),
        fps=fps,
        session=session.name,
    )


def _fmt(v: float) -> str:
    return "nan" if math.isnan(v) else repr(float(v))


def write_predictions(
    path: str | os.PathLike[str],
    t: ArrayLike,
    yhat: ArrayLike,
    var: ArrayLike | None = None,
    *,
    model: str,
    lookahead: int,
    fps: float | None,
) -> Path:
    """Write predictions as CSV: ``t, psi_hat`` (and ``psi_hat_var`` where there is one).

    The first lines are comments (``#``) saying the model, its lookahead and frame rate, and
    what a row means; floats are written to full precision (``repr``), NaN as ``nan``.

    Parameters
    ----------
    path : path-like
        The CSV file (written atomically).
    t, yhat : array_like, shape (N,)
        Time of frame n (s) and ψ̂[n + m] (rad).
    var : array_like, shape (N,), optional
        The variance of ψ̂ (rad²); no column where it is None or NaN everywhere.
    model : str
    lookahead : int
        m, frames.
    fps : float or None
        The model's frame rate (Hz), None where unknown.
    """
    path = Path(path)
    t = np.asarray(t, dtype=np.float64)
    yhat = np.asarray(yhat, dtype=np.float64)
    cols = [t, yhat]
    header = ["t", "psi_hat"]
    if var is not None and np.any(np.isfinite(np.asarray(var, dtype=np.float64))):
        cols.append(np.asarray(var, dtype=np.float64))
        header.append("psi_hat_var")
    if any(c.shape != t.shape for c in cols) or t.ndim != 1:
        raise ValueError(f"write_predictions: t, yhat (and var) must be (N,) alike, got {[c.shape for c in cols]}")
    ahead = f" ({1000 * lookahead / fps:.0f} ms)" if fps else ""
    rate = f"{fps:g}" if fps else "unknown"
    lines = [
        f"# teleop-intent predict: model {model}, lookahead {lookahead} frames{ahead}, fps {rate}",
        f"# row n: t = time of frame n (s); psi_hat = the forecast made at frame n of psi at frame"
        f" n + {lookahead} (rad)"
        + ("; psi_hat_var = its variance (rad^2)" if len(cols) == 3 else "")
        + "; nan = no forecast",
        ",".join(header),
    ]
    table = np.stack(cols, axis=1)  # (N, 2 or 3)
    with atomic_file(path) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            fh.write("\n".join(lines) + "\n")
            for row in table:
                fh.write(",".join(_fmt(v) for v in row) + "\n")
    return path
