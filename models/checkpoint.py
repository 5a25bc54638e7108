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
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import os
import platform
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import safetensors
import torch
from safetensors.torch import load_file, save_file

from models.base import NetworkModel, registered_architectures
from models.pipeline import MinMaxScaler

__all__ = ["FORMAT", "checkpoint_paths", "load_checkpoint", "save_checkpoint"]

#: The format tag of every checkpoint's JSON (and of its weights' metadata).
FORMAT = "teleop-intent-checkpoint/1"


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


def _atomic_write(path: Path, write: Any) -> None:
    """Call ``write(tmp_path)`` on a temporary file beside ``path``, then rename it to ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def save_checkpoint(model: NetworkModel, path: str | os.PathLike[str]) -> Path:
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
    if not isinstance(model, NetworkModel) or not model.arch:
        raise TypeError(f"save_checkpoint takes a network model, got {type(model).__name__}")
    net = model._check_net()
    weights, meta = checkpoint_paths(path)
    state = {k: v.detach().to("cpu").contiguous() for k, v in net.state_dict().items()}
    _atomic_write(
        weights, lambda tmp: save_file(state, str(tmp), metadata={"format": FORMAT, "arch": model.arch})
    )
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


def load_checkpoint(
    path: str | os.PathLike[str],
    expect: type[NetworkModel] | NetworkModel | None = None,
) -> NetworkModel:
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
        ``expect``, or its weights do not match its architecture or its JSON (the message says
        which, with the differences).
    FileNotFoundError
        If one of the two files is missing.
    """
    weights, meta = checkpoint_paths(path)
    for f in (meta, weights):
        if not f.is_file():
            raise FileNotFoundError(f"checkpoint file {f} does not exist")
    try:
        doc = json.loads(meta.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{meta}: not a JSON checkpoint description ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        found = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise ValueError(f"{meta}: not a {FORMAT} checkpoint (format {found!r})")
    arch = doc.get("arch")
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
    if doc.get("weights", {}).get("sha256") != _sha256(weights):
        raise ValueError(
            f"{weights}: these weights are not the ones {meta.name} was written with"
            " (SHA-256 differs): the two files come from different saves"
        )
    model = cls._from_params(doc["params"])
    if "name" in doc and hasattr(model, "name"):
        model.name = str(doc["name"])
    if "train_config" in doc:
        from models.training import TrainConfig

        model.train_config = TrainConfig.from_dict(doc["train_config"])
    net = model.new_net(0)  # overwritten by the checkpoint's weights
    state = load_file(str(weights))
    expected = {k: tuple(v.shape) for k, v in net.state_dict().items()}
    found = {k: tuple(v.shape) for k, v in state.items()}
    if expected != found:
        missing = sorted(set(expected) - set(found))
        extra = sorted(set(found) - set(expected))
        shapes = [
            f"{k}: {found[k]} vs {expected[k]}"
            for k in sorted(set(found) & set(expected))
            if found[k] != expected[k]
        ]
        raise ValueError(
            f"{weights}: the weights do not fit a {arch} with params {doc['params']}:"
            f" missing {missing}, unexpected {extra}, shape mismatches {shapes}"
        )
    net.load_state_dict(state, strict=True)
    model.net_ = net.eval()
    model.x_scaler_ = MinMaxScaler.from_dict(doc["scalers"]["x"])
    model.y_scaler_ = (
        model.x_scaler_
        if doc["scalers"]["y"] == doc["scalers"]["x"]
        else MinMaxScaler.from_dict(doc["scalers"]["y"])
    )
    model.train_result_ = None
    model._after_load()
    return model
