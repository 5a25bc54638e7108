"""Self-describing checkpoints of the networks, without pickle.

A checkpoint is two files side by side:

``NAME.safetensors``
    The weights (``safetensors`` format: plain tensors, nothing executable — a shared checkpoint
    cannot run code when loaded). Its metadata repeats the format tag and the architecture name.
``NAME.json``
    ``format`` (``teleop-intent-checkpoint/1``), ``arch`` (e.g. ``EncoderPredictor``),
    ``params`` (the architecture parameters, e.g. window, lookahead and the ``EncoderConfig``),
    ``train_config`` and ``train`` (how it was trained: losses per epoch, best epoch, time),
    ``scalers`` (the min-max scalers fitted on its training data), ``weights`` (file name and
    SHA-256, so a JSON paired with other weights is refused) and ``versions`` (torch,
    safetensors, numpy, Python, the project).

Both files are written atomically (a temporary file in the same folder, then a rename), weights
first: a reader never sees a JSON whose weights are not complete.

Both files are untrusted when read: nothing in them is executed (no pickle, no ``torch.load``),
and every fault — a truncated or altered weights file, weights of another save, a JSON that is
not an object, lacks a key, holds a value of the wrong type, parameters that do not build the
architecture or describe a huge network, scalers that are not finite positive numbers — is a
``ValueError`` naming the file and the key. The architecture's tensor shapes are worked out on
torch's ``meta`` device and compared with the weights file's header before any memory is
allocated for them.

``estimators.load_predictor`` opens the checkpoint of a predictor of ψ (``EncoderPredictor``)
through :func:`load_network_predictor`, which ``models`` registers for this format when imported.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import platform
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import safetensors
import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file

from estimators.interface import BasePredictor
from estimators.saving import atomic_write as _atomic_write
from estimators.saving import sha256_file as _sha256
from models.pipeline import MinMaxScaler

#: Architecture name → class of every network model a checkpoint may hold; ``NetworkModel``
#: subclasses with an ``arch`` register here as they are defined (``register_architecture``),
#: so this module needs nothing of ``models.base`` (which imports it).
_REGISTRY: dict[str, type] = {}


def register_architecture(cls: type) -> None:
    """Let checkpoints hold ``cls`` under its ``arch`` name."""
    _REGISTRY[cls.arch] = cls


def registered_architectures() -> dict[str, type]:
    """Architecture name → class, for every network model a checkpoint may hold."""
    return dict(_REGISTRY)

__all__ = ["FORMAT", "checkpoint_paths", "load_checkpoint", "load_network_predictor", "save_checkpoint"]

#: The format tag of every checkpoint's JSON (and of its weights' metadata).
FORMAT = "teleop-intent-checkpoint/1"
#: The largest checkpoint JSON read (bytes); a real one (config, losses per epoch, scalers) is a
#: few kB.
MAX_JSON_BYTES = 16 * 1024 * 1024


def checkpoint_paths(path: str | os.PathLike[str]) -> tuple[Path, Path]:
    """(weights, json) paths of a checkpoint named ``path`` (``.safetensors``/``.json`` or none)."""
    p = Path(path)
    stem = p.with_suffix("") if p.suffix in (".safetensors", ".json") else p
    return stem.with_name(stem.name + ".safetensors"), stem.with_name(stem.name + ".json")


def _versions() -> dict[str, str]:
    try:
        project = importlib.metadata.version("teleop-intent")
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover - not installed
        project = "unknown"
    return {
        "teleop-intent": project,
        "torch": torch.__version__,
        "safetensors": safetensors.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


def save_checkpoint(model: Any, path: str | os.PathLike[str]) -> Path:
    """Write a fitted network model as ``path.safetensors`` + ``path.json``.

    Parameters
    ----------
    model : NetworkModel
        A fitted ``MappingNet``, ``KinRegressor`` or ``EncoderPredictor``.
    path : path-like
        The checkpoint's name; a ``.safetensors`` or ``.json`` suffix is dropped.

    Returns
    -------
    Path
        The JSON file.
    """
    cls = _REGISTRY.get(getattr(model, "arch", "") or "")
    if cls is None or not isinstance(model, cls):
        raise TypeError(f"save_checkpoint takes a network model, got {type(model).__name__}")
    net = model._check_net()
    weights, meta = checkpoint_paths(path)
    state = {k: v.detach().to("cpu").contiguous() for k, v in net.state_dict().items()}
    _atomic_write(weights, lambda tmp: save_file(state, str(tmp), metadata={"format": FORMAT, "arch": model.arch}))
    assert model.x_scaler_ is not None and model.y_scaler_ is not None
    doc = {
        "format": FORMAT,
        "arch": model.arch,
        "name": str(getattr(model, "name", model.arch)),
        "params": model.get_params(),
        "train_config": model.resolved_train_config().to_dict(),
        "train": model.train_result_.to_dict() if model.train_result_ is not None else None,
        "scalers": {"x": model.x_scaler_.to_dict(), "y": model.y_scaler_.to_dict()},
        "weights": {"file": weights.name, "sha256": _sha256(weights)},
        "versions": _versions(),
    }
    text = json.dumps(doc, indent=2, sort_keys=False, allow_nan=False)
    _atomic_write(meta, lambda tmp: tmp.write_text(text + "\n", encoding="utf-8"))
    return meta


def _diff(a: Any, b: Any, prefix: str = "") -> list[str]:
    """Human-readable differences between two JSON-able values."""
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        out: list[str] = []
        for k in sorted(set(a) | set(b), key=str):
            key = f"{prefix}.{k}" if prefix else str(k)
            if k not in a or k not in b:
                out.append(f"{key}: only in the {'model' if k not in a else 'checkpoint'}")
            else:
                out += _diff(a[k], b[k], key)
        return out
    return [] if a == b else [f"{prefix}: checkpoint {a!r}, model {b!r}"]


def _edited(doc: Any, built: Any, prefix: str) -> list[str]:
    """Values in the checkpoint's ``doc`` that the model built from it does not give back (a
    hand-edited value the config silently converted, e.g. a width of 8.7 read as 8). Keys only
    the model has (fields added since the checkpoint was written) are not differences."""
    if isinstance(doc, Mapping) and isinstance(built, Mapping):
        return [d for k in doc if k in built for d in _edited(doc[k], built[k], f"{prefix}.{k}")]
    int_as_float = type(doc) is int and type(built) is float  # JSON may write 0.0 as 0
    same = doc == built and (type(doc) is type(built) or int_as_float)
    return [] if same else [f"{prefix}: checkpoint {doc!r}, read as {built!r}"]


def _read_doc(meta: Path) -> dict[str, Any]:
    """The checkpoint's JSON, checked to be an object of this format with keys of the right types."""
    size = meta.stat().st_size
    if size > MAX_JSON_BYTES:
        raise ValueError(f"{meta}: {size} bytes, more than the {MAX_JSON_BYTES} a checkpoint description may have")
    try:
        doc = json.loads(meta.read_text(encoding="utf-8"))
    except RecursionError:
        raise ValueError(f"{meta}: not a JSON checkpoint description (nested too deeply)") from None
    except (UnicodeDecodeError, ValueError) as exc:  # JSONDecodeError, an integer of > 4300 digits
        raise ValueError(f"{meta}: not a JSON checkpoint description ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        found = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise ValueError(f"{meta}: not a {FORMAT} checkpoint (format {found!r})")
    required = {"arch": str, "params": dict, "scalers": dict, "weights": dict}
    optional = {"name": str, "train_config": dict}
    for key, kind in {**required, **optional}.items():
        if key not in doc:
            if key in required:
                raise ValueError(f"{meta}: {key}: missing (keys present: {sorted(doc)})")
            continue
        if not isinstance(doc[key], kind):
            what = "a string" if kind is str else "an object"
            raise ValueError(f"{meta}: {key}: must be {what}, got {type(doc[key]).__name__} {doc[key]!r:.60}")
    if not isinstance(doc["weights"].get("sha256"), str):
        raise ValueError(f"{meta}: weights.sha256: missing or not a string")
    for which in ("x", "y"):
        if not isinstance(doc["scalers"].get(which), dict):
            raise ValueError(f"{meta}: scalers.{which}: missing or not an object")
    return doc


def _numbers(meta: Path, where: str, value: Any) -> np.ndarray:
    """A non-empty JSON list of finite numbers as a float array, or a ValueError."""
    if (
        not isinstance(value, list)
        or not value
        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    ):
        raise ValueError(f"{meta}: {where}: must be a non-empty list of numbers, got {value!r:.60}")
    try:
        a = np.array(value, dtype=np.float64)
    except OverflowError:  # an integer beyond float's range
        raise ValueError(f"{meta}: {where}: holds a number too large for a float") from None
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{meta}: {where}: must be finite, holds NaN or inf")
    return a


def _scaler(meta: Path, which: str, d: dict[str, Any]) -> MinMaxScaler:
    """A min-max scaler from the checkpoint's ``scalers[which]``, every value checked."""
    where = f"scalers.{which}"
    lo, sc = _numbers(meta, f"{where}.min", d.get("min")), _numbers(meta, f"{where}.scale", d.get("scale"))
    if lo.shape != sc.shape:
        raise ValueError(f"{meta}: {where}: min has {lo.size} values, scale {sc.size}")
    if np.any(sc <= 0):
        raise ValueError(f"{meta}: {where}.scale: must be > 0 (a feature's range), got {sc.tolist()!r:.60}")
    for key in ("scalar", "allow_constant"):
        if not isinstance(d.get(key, False), bool):
            raise ValueError(f"{meta}: {where}.{key}: must be true or false, got {d[key]!r:.60}")
    if d.get("scalar") and lo.size != 1:
        raise ValueError(f"{meta}: {where}: a scalar scaler with {lo.size} values")
    return MinMaxScaler.from_dict(
        {"min": lo, "scale": sc, "scalar": d.get("scalar", False), "allow_constant": d.get("allow_constant", False)}
    )


def _weights(
    weights: Path, expected: Mapping[str, tuple[tuple[int, ...], torch.dtype]], arch: str, params: Any
) -> dict[str, torch.Tensor]:
    """The tensors of ``weights``, once its header shows exactly the ``expected`` names and
    shapes (checked before any tensor is read), with the expected dtypes, all finite."""
    try:
        with safe_open(str(weights), framework="pt") as f:
            found = {k: tuple(f.get_slice(k).get_shape()) for k in f.keys()}  # header only
            stored_arch = (f.metadata() or {}).get("arch")
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise ValueError(f"{weights}: not a readable safetensors file ({exc})") from None
    want = {k: shape for k, (shape, _dtype) in expected.items()}
    if found != want:
        missing = sorted(set(want) - set(found))
        extra = sorted(set(found) - set(want))
        shapes = [f"{k}: {found[k]} vs {want[k]}" for k in sorted(set(found) & set(want)) if found[k] != want[k]]
        raise ValueError(
            f"{weights}: the weights do not fit a {arch} with params {params}:"
            f" missing {missing}, unexpected {extra}, shape mismatches {shapes}"
        )
    try:
        state = load_file(str(weights))
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise ValueError(f"{weights}: not a readable safetensors file ({exc})") from None
    for k, v in state.items():
        if v.dtype != expected[k][1]:
            raise ValueError(f"{weights}: {k}: dtype {v.dtype}, the network's is {expected[k][1]}")
        if not bool(torch.isfinite(v).all()):
            raise ValueError(f"{weights}: {k}: holds NaN or inf")
    if stored_arch is not None and stored_arch != arch:
        raise ValueError(f"{weights}: holds the weights of a {stored_arch}, not of a {arch}")
    return state


def load_checkpoint(
    path: str | os.PathLike[str],
    expect: Any = None,
) -> Any:
    """Read a checkpoint written by :func:`save_checkpoint`; return a new, fitted model.

    Parameters
    ----------
    path : path-like
        The checkpoint's name (with or without ``.json``/``.safetensors``).
    expect : class or instance, optional
        A model class: the checkpoint must hold that architecture. A model instance: it must
        also have the same parameters (``get_params()``), e.g. the same window and config.

    Raises
    ------
    ValueError
        If the checkpoint is not one of this format, holds another architecture or config than
        ``expect``, its weights do not match its architecture or its JSON, or any of its values
        is missing or of the wrong type (the message names the file and the key, with the
        differences).
    FileNotFoundError
        If one of the two files is missing.
    """
    weights, meta = checkpoint_paths(path)
    for f in (meta, weights):
        if not f.is_file():
            raise FileNotFoundError(f"checkpoint file {f} does not exist")
    doc = _read_doc(meta)
    arch = doc["arch"]
    known = registered_architectures()
    if arch not in known:
        raise ValueError(f"{meta}: unknown architecture {arch!r}; known: {', '.join(sorted(known))}")
    cls = known[arch]
    if expect is not None:
        want = expect if isinstance(expect, type) else type(expect)
        if not issubclass(cls, want):
            raise ValueError(
                f"{meta}: the checkpoint holds a {arch} (params {doc.get('params')}), not a"
                f" {want.__name__}; load it with {arch}.load or load_checkpoint without expect"
            )
        if not isinstance(expect, type):
            diffs = _diff(doc.get("params"), expect.get_params())
            if diffs:
                raise ValueError(
                    f"{meta}: the checkpoint's {arch} has another configuration than the model"
                    f" it is loaded for: {'; '.join(diffs)}"
                )
    if doc["weights"]["sha256"] != _sha256(weights):
        raise ValueError(
            f"{weights}: these weights are not the ones {meta.name} was written with"
            " (SHA-256 differs): the two files come from different saves, or one was altered or cut short"
        )
    try:
        model = cls._from_params(doc["params"])
        edited = _edited(doc["params"], model.get_params(), "params")
        with torch.device("meta"):  # shapes only: a forged width of 10^9 allocates nothing
            shapes = {k: (tuple(v.shape), v.dtype) for k, v in model.new_net(0).state_dict().items()}
    except (ValueError, TypeError, KeyError, AttributeError, OverflowError, RuntimeError) as exc:
        raise ValueError(f"{meta}: params: do not describe a {arch} ({type(exc).__name__}: {exc})") from None
    if edited:
        raise ValueError(f"{meta}: values a saved {arch} would not have: {'; '.join(edited)}")
    if "name" in doc and hasattr(model, "name"):
        model.name = doc["name"]
    if "train_config" in doc:
        from models.training import TrainConfig

        try:
            model.train_config = TrainConfig.from_dict(doc["train_config"])
        except (ValueError, TypeError) as exc:
            raise ValueError(f"{meta}: train_config: {exc}") from None
    x_scaler = _scaler(meta, "x", doc["scalers"]["x"])
    same = doc["scalers"]["y"] == doc["scalers"]["x"]
    y_scaler = x_scaler if same else _scaler(meta, "y", doc["scalers"]["y"])
    state = _weights(weights, shapes, arch, doc["params"])
    net = model.new_net(0)  # overwritten by the checkpoint's weights
    net.load_state_dict(state, strict=True)
    model.net_ = net.eval()
    model.x_scaler_, model.y_scaler_ = x_scaler, y_scaler
    model.train_result_ = None
    model._after_load()
    return model


def load_network_predictor(path: str | os.PathLike[str]) -> BasePredictor:
    """A checkpoint of a network that predicts ψ ahead (``EncoderPredictor``), for
    ``estimators.load_predictor`` (``models`` registers it for this format when imported).

    Raises
    ------
    ValueError
        As :func:`load_checkpoint`, and if the checkpoint holds a network that is not a
        predictor of ψ (a ``MappingNet`` or ``KinRegressor``: open those with ``load_checkpoint``).
    """
    model = load_checkpoint(path)
    if not isinstance(model, BasePredictor):
        _, meta = checkpoint_paths(path)
        raise ValueError(
            f"{meta}: arch: a {model.arch} is not a predictor of ψ ahead (fit / step / predict_series);"
            " open it with models.load_checkpoint"
        )
    return model
