"""Opening any saved predictor by its format tag, and the strict JSON reading every format shares.

docs/architecture.md, "Saving and deploying a predictor". Three kinds of saved predictor exist:

================================  ==========================================  =================
format tag                        what                                        defined in
================================  ==========================================  =================
``teleop-intent-filter/1``        one JSON file: a filter's config and        ``estimators``
                                  fitted ``_`` attributes
``teleop-intent-checkpoint/1``    a network: ``NAME.json`` + safetensors      ``models``
``teleop-intent-composite/1``     a folder: ``manifest.json`` + one saved     ``models``
                                  part per base predictor
================================  ==========================================  =================

:func:`load_predictor` reads the ``format`` tag of a file (or of a folder's ``manifest.json``)
and hands the path to the loader registered for that tag with :func:`register_format`. The
filters register theirs when ``estimators`` is imported; the networks and composites are defined
in ``models``, which this package may not import (docs/architecture.md, "Layout and who may import whom"),
so ``models`` registers its loaders when *it* is imported. For a tag that is not registered yet,
``load_predictor`` looks the tag up in :data:`FORMAT_PROVIDERS` — a fixed table in this module,
naming the package of the project that defines each known tag — imports that package through
``importlib`` (which makes it register its loaders), and looks again. Nothing read from a file is
ever used as an import path or a class name to resolve: a tag only selects an entry of a table
written here, and each loader picks its class from a fixed table of its own.

The helpers below (``read_document``, ``check_keys`` and the value checks) are the one
implementation of "validated key by key on load": every fault is a ``ValueError`` that names the
file and the key (dotted for nested keys, e.g. ``fitted.r_``). Beside them are the project's one
atomic write (``atomic_file``, ``atomic_write``, ``atomic_folder``), the one file hash
(``sha256_file``) and the one conversion of a config dataclass to and from JSON values
(``config_to_dict``, ``config_from_dict``), which the networks' checkpoints, the filter files,
datasets and reports share.

This module imports nothing of the project but the predictor interface.
"""

from __future__ import annotations

import dataclasses
import enum
import importlib
import importlib.metadata
import json
import math
import numbers
import os
import shutil
import tempfile
import types
import typing
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from estimators.interface import Predictor

__all__ = [
    "FORMAT_PROVIDERS",
    "MANIFEST",
    "atomic_file",
    "atomic_folder",
    "atomic_write",
    "check_keys",
    "check_versions",
    "config_from_dict",
    "config_to_dict",
    "confined",
    "format_of",
    "load_predictor",
    "read_document",
    "register_format",
    "registered_formats",
    "sha256_file",
    "versions",
    "write_document",
]

#: The name of the JSON file that describes a saved folder (a composite predictor, an export).
MANIFEST = "manifest.json"
#: The largest JSON description read (bytes): a filter's is about 2 kB, a composite's or a
#: network checkpoint's a few kB; the checkpoint reader's own limit.
MAX_DOCUMENT_BYTES = 16 * 1024 * 1024

#: Format tag → the package of the project that registers its loader when imported. A fixed
#: table: a tag read from a file selects an entry here and is never itself imported.
FORMAT_PROVIDERS: Mapping[str, str] = types.MappingProxyType(
    {
        "teleop-intent-checkpoint/1": "models",
        "teleop-intent-composite/1": "models",
    }
)

Loader = Callable[[Path], Predictor]
_LOADERS: dict[str, Loader] = {}


def register_format(tag: str, loader: Loader) -> None:
    """Make :func:`load_predictor` open files of format ``tag`` with ``loader(path)``.

    ``path`` is the JSON file (a single-file format) or the folder (a format whose description
    is a folder's ``manifest.json``). Registering the same loader again is a no-op.

    Raises
    ------
    ValueError
        If another loader is registered for ``tag`` already.
    """
    if not isinstance(tag, str) or not tag:
        raise ValueError(f"a format tag must be a non-empty string, got {tag!r}")
    old = _LOADERS.get(tag)
    if old is not None and old is not loader:
        raise ValueError(f"format {tag!r} has a loader already ({old.__module__}.{old.__qualname__})")
    _LOADERS[tag] = loader


def registered_formats() -> dict[str, Loader]:
    """Format tag → loader, for every format registered so far."""
    return dict(_LOADERS)


def versions() -> dict[str, str]:
    """The versions a saved predictor records: the project's and numpy's."""
    try:
        project = importlib.metadata.version("teleop-intent")
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover - not installed
        project = "unknown"
    return {"teleop-intent": project, "numpy": np.__version__}


# -- writing ------------------------------------------------------------------------------------
# The one implementation of "build under a temporary name beside the output, rename it into
# place" for every file and folder the project writes (saved predictors, checkpoints, training
# states, datasets, reports): an interrupted write leaves the previous output (or nothing), never
# half of one. The temporary name is in the output's own folder, so the rename stays on one file
# system and is atomic (``os.replace``); nothing is fsynced, so this guards against a crash of
# the writer, not against a power cut.
@contextmanager
def atomic_file(path: Path) -> Iterator[Path]:
    """Yield a temporary file beside ``path``; when the block ends it replaces ``path``
    (``os.replace``), and if the block or the rename fails it is removed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write(path: Path, write: Callable[[Path], Any]) -> None:
    """Call ``write(tmp_path)`` on a temporary file beside ``path``, then rename it to ``path``
    (:func:`atomic_file`): a reader never sees half a file."""
    with atomic_file(path) as tmp:
        write(tmp)


@contextmanager
def atomic_folder(path: Path) -> Iterator[Path]:
    """Yield an empty temporary folder beside ``path``; when the block ends it takes ``path``'s
    place, and if the block fails it is removed.

    A folder already at ``path`` is moved aside first (to a name of its own) and removed once
    the new one is in place, or moved back if that rename fails. Whether it may be replaced at
    all is the caller's to decide beforehand.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        yield tmp
        if path.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=path.parent))
            old.rmdir()  # a free name beside path, which the rename takes
            path.rename(old)
            try:
                tmp.rename(path)
            except BaseException:
                old.rename(path)
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def sha256_file(path: Path) -> str:
    """The SHA-256 of a file's bytes, hex (read in 1 MiB chunks): what a saved document records
    of the binary file beside it, and checks on reading."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def write_document(path: Path, doc: Mapping[str, Any]) -> Path:
    """Write ``doc`` as indented JSON, atomically; NaN or inf in it is a ``ValueError``."""
    text = json.dumps(doc, indent=2, allow_nan=False) + "\n"
    atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))
    return path


# -- configs as JSON -----------------------------------------------------------------------------
_Config = TypeVar("_Config")


def config_to_dict(config: Any) -> dict[str, Any]:
    """A config dataclass as plain JSON values, its fields in their order.

    Enums by their value, nested dataclasses as objects, tuples, lists and arrays as lists,
    numpy scalars as Python numbers, mapping keys as strings; :func:`config_from_dict` reads it
    back. Floats are left as they are, so ``json.dumps`` writes them by ``repr`` and they read
    back to the same double.
    """
    if not dataclasses.is_dataclass(config) or isinstance(config, type):
        raise TypeError(f"config_to_dict takes a dataclass instance, not {type(config).__name__}")
    return {f.name: _plain(getattr(config, f.name)) for f in dataclasses.fields(config)}


def _plain(value: Any) -> Any:
    if isinstance(value, enum.Enum):
        return value.value
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return config_to_dict(value)
    if isinstance(value, (tuple, list, np.ndarray)):
        return [_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, np.generic):
        return value.item()
    return value


def config_from_dict(cls: type[_Config], d: Mapping[str, Any]) -> _Config:
    """The ``cls`` that :func:`config_to_dict` wrote as ``d`` (e.g. read from a JSON file).

    Each value is read by its field's annotation: a nested dataclass from its object, a tuple
    from a list (element by element, so a tuple of dataclasses too), an enum from its value.
    Anything else goes to ``cls`` as it is, whose ``__post_init__`` validates it. A field that
    ``d`` lacks takes its default, so a file written before the field was added still reads.

    Raises
    ------
    ValueError
        If ``d`` has a key that is not a field of ``cls`` (a config of another version), naming
        the class and its fields; or whatever ``cls`` raises for a bad value.
    """
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls) if f.init]  # type: ignore[arg-type]
    unknown = sorted(set(d) - set(names), key=str)
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown field(s) {unknown}; its fields are {sorted(names)}")
    return cls(**{k: _from_plain(v, hints[k]) for k, v in d.items()})


def _from_plain(value: Any, hint: Any) -> Any:
    """``value`` (plain JSON) as the annotated type ``hint``, where the annotation says how."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):  # X | None: the X, unless it is None
        options = [a for a in args if a is not type(None)]
        return value if value is None or len(options) != 1 else _from_plain(value, options[0])
    if isinstance(hint, type) and dataclasses.is_dataclass(hint) and isinstance(value, Mapping):
        return config_from_dict(hint, value)
    if origin is tuple and isinstance(value, list):
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_from_plain(v, args[0]) for v in value)
        if len(args) == len(value):
            return tuple(_from_plain(v, a) for v, a in zip(value, args))
        return tuple(value)  # of the wrong length: cls says so
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        try:
            return hint(value)
        except (ValueError, TypeError):  # not one of its values: cls says so, naming them
            return value
    return value


# -- reading ------------------------------------------------------------------------------------
def read_document(path: Path, tag: str | None = None) -> dict[str, Any]:
    """The JSON object in ``path``; with ``tag``, one whose ``format`` is that tag.

    Raises
    ------
    FileNotFoundError
        If ``path`` is not a file.
    ValueError
        If it is too large, not UTF-8 JSON, not an object, has no string ``format``, or (with
        ``tag``) a ``format`` other than ``tag``; the message names the file (and ``format``).
    """
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    size = path.stat().st_size
    if size > MAX_DOCUMENT_BYTES:
        raise ValueError(
            f"{path}: {size} bytes, more than the {MAX_DOCUMENT_BYTES} a saved predictor's description may have"
        )
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except RecursionError:
        raise ValueError(f"{path}: not a JSON description of a saved predictor (nested too deeply)") from None
    except (UnicodeDecodeError, ValueError) as exc:  # JSONDecodeError, an integer of > 4300 digits
        raise ValueError(f"{path}: not a JSON description of a saved predictor ({exc})") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: must hold a JSON object, not a {type(doc).__name__}")
    found = doc.get("format")
    if not isinstance(found, str):
        raise ValueError(f"{path}: format: missing or not a string (keys present: {sorted(doc)[:12]})")
    if tag is not None and found != tag:
        raise ValueError(f"{path}: format: {found!r} is not {tag!r} (a file of another format or version)")
    return doc


def _short(value: Any) -> str:
    try:
        text = repr(value)
    except ValueError:  # an int too long to print
        return f"<{type(value).__name__} too large to print>"
    return text if len(text) <= 60 else text[:59] + "…"


def check_versions(found: Any, file: Path) -> None:
    """A saved file's ``versions``: an object with exactly the keys of :func:`versions`, each a string."""
    if not isinstance(found, dict):
        raise fault(file, "versions", "an object", found)
    check_keys(found, versions(), file, "versions")
    for key, v in found.items():
        string(v, file, f"versions.{key}")


def check_keys(doc: Mapping[str, Any], want: Mapping[str, Any], file: Path, where: str = "") -> None:
    """Refuse a missing or an extra key: ``doc`` must have exactly the keys of ``want``.

    Raises
    ------
    ValueError
        Naming the file and the (dotted) key.
    """
    prefix = f"{where}." if where else ""
    for key in want:
        if key not in doc:
            raise ValueError(f"{file}: {prefix}{key}: missing (keys present: {sorted(doc)})")
    extra = sorted(set(doc) - set(want), key=str)
    if extra:
        raise ValueError(f"{file}: {prefix}{extra[0]}: not a key of this format (its keys: {sorted(want)})")


def fault(file: Path, key: str, what: str, value: Any) -> ValueError:
    """``ValueError("FILE: KEY: must be WHAT, got TYPE VALUE")``."""
    return ValueError(f"{file}: {key}: must be {what}, got {type(value).__name__} {_short(value)}")


def is_number(value: Any) -> bool:
    """A JSON number (int or float, not a bool)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def number(value: Any, file: Path, key: str, *, positive: bool = False, allow_null: bool = False) -> float:
    """A finite JSON number as a float (> 0 with ``positive``; ``null`` → NaN with
    ``allow_null``)."""
    if value is None and allow_null:
        return math.nan
    what = "a finite number" + (" > 0" if positive else "") + (" or null" if allow_null else "")
    if not is_number(value):
        raise fault(file, key, what, value)
    try:
        v = float(value)
    except OverflowError:  # an integer beyond float's range
        raise fault(file, key, what, value) from None
    if not math.isfinite(v) or (positive and not v > 0):
        raise fault(file, key, what, value)
    return v


def integer(value: Any, file: Path, key: str, lo: int = 0, hi: int | None = None) -> int:
    """A JSON integer in [lo, hi]."""
    what = f"an integer >= {lo}" + (f" and <= {hi}" if hi is not None else "")
    if (
        not isinstance(value, numbers.Integral)
        or isinstance(value, bool)
        or value < lo
        or (hi is not None and value > hi)
    ):
        raise fault(file, key, what, value)
    return int(value)


def string(value: Any, file: Path, key: str) -> str:
    """A JSON string."""
    if not isinstance(value, str):
        raise fault(file, key, "a string", value)
    return value


def array(value: Any, file: Path, key: str, shape: tuple[int, ...], *, positive: bool = False) -> NDArray[np.float64]:
    """A (nested) JSON list of finite numbers of exactly ``shape`` as a float64 array."""
    what = f"a list of finite numbers of shape {shape}" + (", each > 0" if positive else "")

    def flat(v: Any, depth: int) -> list[Any]:
        if depth == len(shape):
            return [v]
        if not isinstance(v, list) or len(v) != shape[depth]:
            raise fault(file, key, what, value)
        return [x for item in v for x in flat(item, depth + 1)]

    items = flat(value, 0)
    if not all(is_number(v) for v in items):
        raise fault(file, key, what, value)
    try:
        a = np.array(items, dtype=np.float64).reshape(shape)
    except OverflowError:
        raise fault(file, key, what, value) from None
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{file}: {key}: must be finite, holds NaN or inf: {_short(value)}")
    if positive and not np.all(a > 0):
        raise fault(file, key, what, value)
    return a


def confined(folder: Path, rel: Any, file: Path, key: str) -> Path:
    """The path ``rel`` names strictly inside ``folder`` (a plain relative name; no ``..``, no
    absolute path, nothing that resolves outside ``folder`` or to it)."""
    if not isinstance(rel, str) or not rel:
        raise fault(file, key, "a relative file name", rel)
    p = Path(rel)
    if p.is_absolute() or ".." in p.parts or rel.startswith(("/", "\\")):
        raise ValueError(f"{file}: {key}: {rel!r} leaves the folder {folder}")
    root = folder.resolve()
    target = (root / p).resolve()
    if target == root or root not in target.parents:
        raise ValueError(f"{file}: {key}: {rel!r} leaves the folder {folder}")
    return folder / p


# -- opening any saved predictor ------------------------------------------------------------------
def _locate(path: Path) -> tuple[Path, Path]:
    """(what the loader gets, the JSON that holds the format tag) for a path a user gave."""
    if path.is_dir():
        manifest = path / MANIFEST
        if not manifest.is_file():
            raise FileNotFoundError(f"{path}: a saved predictor's folder needs a {MANIFEST}; there is none")
        return path, manifest
    if path.is_file():
        if path.suffix == ".safetensors":  # a network's weights: its description sits beside it
            meta = path.with_suffix(".json")
            return meta, meta
        return path, path
    named = path.with_name(path.name + ".json")
    if named.is_file():  # a filter or checkpoint named without its suffix
        return named, named
    raise FileNotFoundError(f"{path}: no saved predictor there (no such file or folder, nor {named.name})")


def format_of(path: str | os.PathLike[str]) -> str:
    """The format tag of a saved predictor (a file, a checkpoint's name, or a folder)."""
    _, doc_path = _locate(Path(path))
    return str(read_document(doc_path)["format"])


def _loader(tag: str, doc_path: Path) -> Loader:
    if tag not in _LOADERS and tag in FORMAT_PROVIDERS:
        package = FORMAT_PROVIDERS[tag]
        try:
            importlib.import_module(package)  # registers the package's loaders
        except ImportError as exc:
            raise ValueError(
                f"{doc_path}: format: {tag!r} is opened by the {package!r} package, which cannot be imported ({exc})"
            ) from None
    if tag not in _LOADERS:
        known = sorted(set(_LOADERS) | set(FORMAT_PROVIDERS))
        raise ValueError(f"{doc_path}: format: unknown format {tag!r}; known: {', '.join(known)}")
    return _LOADERS[tag]


def load_predictor(path: str | os.PathLike[str]) -> Predictor:
    """Open any saved predictor — a filter's JSON, a network's checkpoint, a composite's folder.

    Parameters
    ----------
    path : path-like
        The JSON file (``.json``, or its name without the suffix), a network's
        ``.safetensors`` or ``.json``, or a composite's folder.

    Returns
    -------
    Predictor
        A new predictor that predicts exactly what the saved one did (its per-session state is
        that after ``reset()``).

    Raises
    ------
    FileNotFoundError
        If there is nothing at ``path``.
    ValueError
        If the file's format tag is unknown, or anything in it is missing, extra, of the wrong
        type or out of range (the message names the file and the key).
    """
    target, doc_path = _locate(Path(path))
    tag = str(read_document(doc_path)["format"])
    predictor = _loader(tag, doc_path)(target)
    if not isinstance(predictor, Predictor):
        raise ValueError(
            f"{doc_path}: holds a {type(predictor).__name__}, which is not a predictor of ψ"
            " (fit / reset / step / predict_series)"
        )
    return predictor
