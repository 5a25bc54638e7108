"""A filter saved as one JSON file (format ``teleop-intent-filter/1``), and read back strictly.

Every classical predictor — ``Persistence``, ``KalmanPredictor``, ``KalmanFusion``,
``IMMPredictor``, ``IMMFusion`` — saves as::

    {
      "format": "teleop-intent-filter/1",
      "class": "KalmanPredictor",              # a key of the fixed table _CLASSES
      "name": "KalmanCV",
      "lookahead": 3,                          # m, frames
      "dt": 0.03333333333333333,               # the frame period the filter runs on, s (null: Persistence)
      "arguments": {"model": "cv", "backend": "fast"},   # the other constructor arguments
      "config": {"dt": 0.0333…, "q": null, "r": 0.0004, "p0": [1.0, 4.0, 100.0], …},  # KalmanConfig
      "fitted": {"dt_": 0.0333…, "q_": 12.5, "r_": [0.0003], "nll_": -2.1},  # null: never fitted
                                               # (+ "tau_": 0.31 for a DAMPED model or mode,
                                               #  "robust_": 3.0 with a robust update)
      "versions": {"teleop-intent": "0.1.0", "numpy": "2.2.6"}
    }

``fitted`` holds every fitted attribute (the public ones ending in ``_``), arrays as (nested)
lists; ``nll_`` is ``null`` where it is NaN (no observation in the training series). Floats are
written by ``repr``, which reads back to the same double, so a loaded filter predicts exactly what
the saved one did. The per-session state (x, P, μ) is not saved: a loaded filter starts as after
``reset()``.

On load every key is checked (``estimators.saving``): a missing or extra key, a value of the
wrong type, a non-finite number, an array of the wrong shape, an unknown class or another format
tag is a ``ValueError`` naming the file and the key. The class comes from the fixed table
``_CLASSES``; nothing in the file is executed or imported. The config's fields are read against
the type annotations of the config dataclass, so a field added to ``KalmanConfig`` is saved and
checked without changing this module. A field added after files were first written (``tau``, the
DAMPED model's time constant; ``robust``, the threshold of the robust update; ``fit_objective``
and ``resolution``, how a fit chooses the parameters) is listed in
``_ADDED_CONFIG_FIELDS``: a file without it takes the field's default, so older files load as
they did; every other field is required.
"""

from __future__ import annotations

import enum
import math
import os
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np

from estimators import saving
from estimators._common import register_filter_file
from estimators._models import Backend, MotionModel, check_transition
from estimators.fusion import IMMFusion, KalmanFusion
from estimators.imm import IMMConfig, IMMPredictor
from estimators.interface import BasePredictor
from estimators.kalman import KalmanConfig, KalmanPredictor
from estimators.persistence import Persistence
from estimators.saving import array, check_keys, fault, integer, number, string

__all__ = ["FORMAT", "MAX_LOOKAHEAD", "load_filter", "save_filter"]

#: The format tag of a saved filter.
FORMAT = "teleop-intent-filter/1"
#: The largest lookahead a file may ask for (frames): an hour at 30 fps. The m-step forecast is
#: built by m matrix products, so a forged m of 10^12 would otherwise hang the load.
MAX_LOOKAHEAD = 100_000

#: Class name in the file → class. The only classes a filter file can produce.
_CLASSES: dict[str, type[BasePredictor]] = {
    cls.__name__: cls for cls in (Persistence, KalmanPredictor, KalmanFusion, IMMPredictor, IMMFusion)
}
#: Config fields added to the format after files were written without them: a file that lacks one
#: takes the dataclass default (no other field may be missing). ``tau`` is unused by the models
#: those files can hold (no DAMPED model or mode), so the default changes nothing they predict;
#: ``robust``'s default None is the Gaussian update those files were written with;
#: ``fit_objective`` and ``resolution`` only steer a later ``fit``, not what a loaded filter predicts.
_ADDED_CONFIG_FIELDS = frozenset({"tau", "robust", "fit_objective", "resolution"})
#: The keys of a filter file, in the order they are written.
_KEYS = ("format", "class", "name", "lookahead", "dt", "arguments", "config", "fitted", "versions")


def _family(cls: type[BasePredictor]) -> type[BasePredictor]:
    for base in (IMMPredictor, KalmanPredictor, Persistence):
        if issubclass(cls, base):
            return base
    raise TypeError(f"{cls.__name__} is not a filter this format knows")  # pragma: no cover


def _config_class(cls: type[BasePredictor]) -> type | None:
    return {Persistence: None, KalmanPredictor: KalmanConfig, IMMPredictor: IMMConfig}[_family(cls)]


def _fitted_names(pred: BasePredictor) -> tuple[str, ...]:
    """The fitted attributes ``pred`` saves: its family's, and ``tau_`` with a DAMPED model or mode."""
    names = {
        Persistence: (),
        KalmanPredictor: ("dt_", "q_", "r_", "nll_"),
        IMMPredictor: ("dt_", "r_", "q_", "transition_matrix_", "nll_"),
    }[_family(type(pred))]
    if isinstance(pred, KalmanPredictor) and pred.model is MotionModel.DAMPED:
        names += ("tau_",)
    if isinstance(pred, IMMPredictor) and MotionModel.DAMPED in pred.modes:
        names += ("tau_",)
    if getattr(getattr(pred, "config", None), "robust", None) is not None:
        names += ("robust_",)
    return names


# -- writing ------------------------------------------------------------------------------------
def _fitted_attributes(pred: BasePredictor) -> list[str]:
    return sorted(k for k in vars(pred) if k.endswith("_") and not k.startswith("_"))


def filter_document(pred: BasePredictor) -> dict[str, Any]:
    """The JSON object a filter saves as (module docstring)."""
    cls = type(pred)
    if cls.__name__ not in _CLASSES or _CLASSES[cls.__name__] is not cls:
        raise TypeError(f"a {cls.__name__} cannot be saved as a filter file; known: {', '.join(_CLASSES)}")
    names = _fitted_names(pred)
    have = _fitted_attributes(pred)
    if have and sorted(names) != have:  # a fitted attribute this format would lose
        raise TypeError(f"{cls.__name__} has fitted attributes {have}; the filter format saves {sorted(names)}")
    fitted: dict[str, Any] | None = None
    if pred._fitted or have:
        fitted = {}
        for k in names:
            v = getattr(pred, k)
            if isinstance(v, np.ndarray):
                fitted[k] = np.asarray(v, dtype=np.float64).tolist()
            elif k == "nll_":  # NaN (nothing observed in training) as null
                fitted[k] = float(v) if math.isfinite(float(v)) else None
            else:
                fitted[k] = float(v)
    arguments: dict[str, Any] = {}
    config = None
    dt = None
    if isinstance(pred, KalmanPredictor):
        arguments = {"model": pred.model.value, "backend": pred.backend.value}
    elif isinstance(pred, IMMPredictor):
        arguments = {"backend": pred.backend.value}
    if isinstance(pred, (KalmanPredictor, IMMPredictor)):
        config = saving.config_to_dict(pred.config)
        dt = float(pred.dt)
    doc = {
        "format": FORMAT,
        "class": cls.__name__,
        "name": str(pred.name),
        "lookahead": int(pred.lookahead),
        "dt": dt,
        "arguments": arguments,
        "config": config,
        "fitted": fitted,
        "versions": saving.versions(),
    }
    assert tuple(doc) == _KEYS
    return doc


def save_filter(pred: BasePredictor, path: str | os.PathLike[str]) -> Path:
    """Write a filter (fitted or not) as one JSON file; ``.json`` is added to a name without it.

    Returns
    -------
    Path
        The file written (what ``load_filter`` and ``estimators.load_predictor`` open).
    """
    p = Path(path)
    if p.suffix != ".json":
        p = p.with_name(p.name + ".json")
    return saving.write_document(p, filter_document(pred))


# -- reading ------------------------------------------------------------------------------------
def _from_json(value: Any, hint: Any, file: Path, key: str) -> Any:
    """``value`` read as the annotated type ``hint`` of a config field (lists → tuples, enum
    values → members); a ``ValueError`` naming the key if it is not of that type."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        for option in args:
            try:
                return _from_json(value, option, file, key)
            except ValueError:
                continue
        raise fault(file, key, " or ".join(_describe(a) for a in args), value)
    if hint is type(None):
        if value is not None:
            raise fault(file, key, "null", value)
        return None
    if hint is bool:
        if not isinstance(value, bool):
            raise fault(file, key, "true or false", value)
        return value
    if hint is int:
        return integer(value, file, key, lo=-(2**63), hi=2**63 - 1)
    if hint is float:
        return number(value, file, key)
    if hint is str:
        return string(value, file, key)
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        valid = [m.value for m in hint]
        if value not in valid or not isinstance(value, str):
            raise fault(file, key, f"one of {valid}", value)
        return hint(value)
    if origin is tuple:
        if not isinstance(value, list):
            raise fault(file, key, _describe(hint), value)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_from_json(v, args[0], file, f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise fault(file, key, _describe(hint), value)
        return tuple(_from_json(v, a, file, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    raise TypeError(f"a config field of type {hint!r} cannot be read from JSON")  # pragma: no cover


def _describe(hint: Any) -> str:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is type(None):
        return "null"
    if origin is tuple:
        inner = _describe(args[0])
        return f"a list of {inner}" if args[-1] is Ellipsis else f"a list of {len(args)} × {inner}"
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        return f"one of {[m.value for m in hint]}"
    return {bool: "true or false", int: "an integer", float: "a finite number", str: "a string"}.get(hint, str(hint))


def _read_config(cfg_cls: type, value: Any, file: Path) -> Any:
    if not isinstance(value, dict):
        raise fault(file, "config", f"an object of {cfg_cls.__name__}'s fields", value)
    hints = typing.get_type_hints(cfg_cls)
    # a field added after the format was written may be missing (an older file): its default
    names = [f.name for f in fields(cfg_cls) if f.name in value or f.name not in _ADDED_CONFIG_FIELDS]
    check_keys(value, dict.fromkeys(names), file, "config")
    kwargs = {n: _from_json(value[n], hints[n], file, f"config.{n}") for n in names}
    try:
        return cfg_cls(**kwargs)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{file}: config: {exc}") from None


def _read_arguments(cls: type[BasePredictor], value: Any, file: Path) -> dict[str, Any]:
    family = _family(cls)
    want: dict[str, type[enum.Enum]] = {}
    if family is KalmanPredictor:
        want = {"model": MotionModel, "backend": Backend}
    elif family is IMMPredictor:
        want = {"backend": Backend}
    if not isinstance(value, dict):
        raise fault(file, "arguments", f"an object with keys {sorted(want)}", value)
    check_keys(value, want, file, "arguments")
    return {k: _from_json(value[k], kind, file, f"arguments.{k}") for k, kind in want.items()}


def _read_fitted(pred: BasePredictor, value: Any, file: Path) -> dict[str, Any] | None:
    """The fitted attributes, each checked for type, shape, finiteness and sign."""
    if value is None:
        return None
    names = _fitted_names(pred)
    if not isinstance(value, dict):
        raise fault(file, "fitted", f"null or an object with keys {list(names)}", value)
    if "robust_" in names and "robust_" not in value:  # written before c was fitted: the config's c
        names = tuple(n for n in names if n != "robust_")
    check_keys(value, dict.fromkeys(names), file, "fitted")
    out: dict[str, Any] = {}
    k = pred.n_streams
    for name in names:
        v, key = value[name], f"fitted.{name}"
        if name == "nll_":
            out[name] = number(v, file, key, allow_null=True)
        elif name in ("dt_", "tau_", "robust_") or (name == "q_" and isinstance(pred, KalmanPredictor)):
            out[name] = number(v, file, key, positive=True)
        elif name == "r_":
            out[name] = array(v, file, key, (k,), positive=True)
        elif name == "q_":
            out[name] = array(v, file, key, (len(pred.modes),), positive=True)  # type: ignore[attr-defined]
        elif name == "transition_matrix_":
            r = len(pred.modes)  # type: ignore[attr-defined]
            M = array(v, file, key, (r, r))
            try:
                check_transition(M, f"{file}: {key}")
            except ValueError as exc:
                raise ValueError(str(exc)) from None
            out[name] = M
        else:  # pragma: no cover - _fitted_names and this reader change together
            raise AssertionError(name)
    return out


def _restore(pred: BasePredictor, fitted: Mapping[str, Any]) -> None:
    """Set the fitted attributes as ``fit`` would, and mark the predictor fitted."""
    if isinstance(pred, KalmanPredictor):
        pred._set_fitted(
            dt_=fitted["dt_"],
            q_=fitted["q_"],
            r_=[float(v) for v in fitted["r_"]],
            nll_=fitted["nll_"],
            tau_=fitted.get("tau_"),
            robust_=fitted.get("robust_"),
        )
    elif isinstance(pred, IMMPredictor):
        pred._set_fitted(
            dt_=fitted["dt_"],
            r_=[float(v) for v in fitted["r_"]],
            q_=[float(v) for v in fitted["q_"]],
            transition_matrix_=fitted["transition_matrix_"],
            nll_=fitted["nll_"],
            tau_=fitted.get("tau_"),
            robust_=fitted.get("robust_"),
        )
    pred._fitted = True


def read_filter(doc: Mapping[str, Any], file: Path) -> BasePredictor:
    """A new filter from a filter file's JSON object (already checked to be of this format)."""
    check_keys(doc, dict.fromkeys(_KEYS), file)
    name = string(doc["class"], file, "class")
    if name not in _CLASSES:
        raise ValueError(f"{file}: class: unknown filter class {name!r}; known: {', '.join(sorted(_CLASSES))}")
    cls = _CLASSES[name]
    label = string(doc["name"], file, "name")
    m = integer(doc["lookahead"], file, "lookahead", lo=0, hi=MAX_LOOKAHEAD)
    saving.check_versions(doc["versions"], file)
    arguments = _read_arguments(cls, doc["arguments"], file)
    cfg_cls = _config_class(cls)
    build: Callable[[], BasePredictor]
    if cfg_cls is None:
        if doc["config"] is not None:
            raise fault(file, "config", f"null (a {name} has no config)", doc["config"])
        if doc["dt"] is not None:
            raise fault(file, "dt", f"null (a {name} has no frame period)", doc["dt"])

        def build() -> BasePredictor:
            return cls(lookahead=m, name=label)  # type: ignore[call-arg]

    else:
        config = _read_config(cfg_cls, doc["config"], file)
        number(doc["dt"], file, "dt", positive=True)

        def build() -> BasePredictor:
            return cls(lookahead=m, config=config, name=label, **arguments)  # type: ignore[call-arg]

    try:
        pred = build()
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{file}: arguments: do not build a {name} ({exc})") from None
    fitted = _read_fitted(pred, doc["fitted"], file)
    if fitted is not None:
        try:
            _restore(pred, fitted)
        except ValueError as exc:  # e.g. parameters the engine refuses
            raise ValueError(f"{file}: fitted: {exc}") from None
    if cfg_cls is not None and float(doc["dt"]) != pred.dt:  # type: ignore[attr-defined]
        raise ValueError(
            f"{file}: dt: {doc['dt']!r} s, but the {'fitted' if fitted else 'configured'} filter runs at {pred.dt!r} s"  # type: ignore[attr-defined]
        )
    pred.reset()
    return pred


def load_filter(path: str | os.PathLike[str], expect: type[BasePredictor] | None = None) -> BasePredictor:
    """Read a filter file written by :func:`save_filter`.

    Parameters
    ----------
    path : path-like
        The file (``.json`` may be left off).
    expect : class, optional
        The file must hold this class or a subclass of it.

    Raises
    ------
    FileNotFoundError
        If there is no such file.
    ValueError
        For any fault in the file (the message names the file and the key).
    """
    p = Path(path)
    if not p.is_file() and p.with_name(p.name + ".json").is_file():
        p = p.with_name(p.name + ".json")
    doc = saving.read_document(p, FORMAT)
    pred = read_filter(doc, p)
    if expect is not None and not isinstance(pred, expect):
        raise ValueError(
            f"{p}: class: the file holds the class {type(pred).__name__}, not {expect.__name__} or a subclass;"
            " open it with estimators.load_predictor"
        )
    return pred


saving.register_format(FORMAT, load_filter)
register_filter_file(save_filter, load_filter)  # SavedAsFilterFile.save / load, see estimators._common
