"""Configuration files (TOML) for ``teleop-intent run`` / ``evaluate`` / ``simulate``.

A configuration file is optional; command-line options override it. It has up to two tables::

    [run]                         # fields of evaluation.runner.RunConfig
    preset = "quick"
    lookaheads = [1, 3, 5]
    bootstrap_reps = 300

    [world]                       # fields of evaluation.synthetic.WorldConfig (run, simulate)
    task_duration_s = 30.0
    [world.camera]                # a nested component: only the keys given change
    noise_std = 4.0

Every key is checked against the field it sets, before anything runs: an unknown key, a value
of the wrong type or outside its options is a :class:`ConfigError` that names the file, the
table and the key, and lists the valid keys or options. Nothing in the file is evaluated: TOML
is data (``tomllib``), and values are only compared and converted.
"""

from __future__ import annotations

import enum
import math
import sys
import types
import typing
from dataclasses import MISSING, dataclass, fields, is_dataclass, replace
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["MAX_CONFIG_BYTES", "ConfigError", "ConfigFile", "read_config", "table_to_dataclass"]

#: Larger configuration files are refused unread (a real one is a few hundred bytes).
MAX_CONFIG_BYTES = 1_000_000

_TABLES = ("run", "world")


class ConfigError(ValueError):
    """A configuration file that cannot be used; the message names file, table and key."""


@dataclass(frozen=True)
class ConfigFile:
    """What a configuration file sets.

    Attributes
    ----------
    path : Path
    run : dict
        Validated ``RunConfig`` keyword arguments (only those the file sets).
    world : WorldConfig or None
        The synthetic world with the file's changes, or None if it has no ``[world]`` table.
    """

    path: Path
    run: dict[str, Any]
    world: Any = None


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"an array of {_type_name(args[0])}"
        return f"an array of {len(args)} values"
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return "one of " + ", ".join(repr(e.value) for e in tp)
    if is_dataclass(tp):
        return f"a table ({tp.__name__})"
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string"}.get(tp, str(tp))


def _convert(value: Any, tp: Any, where: str) -> Any:
    """``value`` (from TOML) as type ``tp``, or ConfigError saying what was expected."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:  # X | None: TOML has no null, so the value is an X
            return _convert(value, args[0], where)
        raise ConfigError(f"{where}: this field cannot be set from a file")  # pragma: no cover
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list):
            raise ConfigError(f"{where}: must be {_type_name(tp)}, got {_show(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: must be an array of {len(args)} values, got {len(value)}")
        return tuple(_convert(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: must be {_type_name(tp)}, got {_show(value)}")
        return table_to_dataclass(tp, value, where)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        valid = [e.value for e in tp]
        if value not in valid:
            raise ConfigError(f"{where}: {_show(value)} is not {_type_name(tp)}")
        return tp(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: must be true or false, got {_show(value)}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: must be an integer, got {_show(value)}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: must be a number, got {_show(value)}")
        if not math.isfinite(value):
            raise ConfigError(f"{where}: must be a finite number, got {value}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: must be a string, got {_show(value)}")
        return value
    raise ConfigError(f"{where}: this field cannot be set from a file")  # pragma: no cover


def _show(value: Any) -> str:
    text = repr(value)
    kind = {dict: "table", list: "array"}.get(type(value), type(value).__name__)
    return f"{kind} {text[:60]}{'...' if len(text) > 60 else ''}"


def table_to_dataclass(cls: type, table: dict[str, Any], where: str, base: Any = None) -> Any:
    """An instance of the frozen dataclass ``cls`` from a TOML table, checked key by key.

    Parameters
    ----------
    cls : dataclass type
    table : dict
        The table's keys are field names of ``cls``.
    where : str
        How messages name the table (``file.toml: [world.camera]``).
    base : cls instance, optional
        Fields the table does not set come from it (and nested tables change its components
        key by key); without it, from the class defaults, and a field without a default must
        be in the table.

    Raises
    ------
    ConfigError
        For an unknown key, a wrong type, a missing required key, or a value the class's own
        checks refuse (their message, prefixed with where it came from).
    """
    hints = typing.get_type_hints(cls)
    names = [f.name for f in fields(cls) if f.init]
    unknown = sorted(set(table) - set(names))
    if unknown:
        raise ConfigError(f"{where}: unknown key {', '.join(map(repr, unknown))}; valid keys: {', '.join(names)}")
    kw: dict[str, Any] = {}
    for f in fields(cls):
        if f.name not in table:
            if base is None and f.default is MISSING and f.default_factory is MISSING:
                raise ConfigError(f"{where}: missing key {f.name!r} ({_type_name(hints[f.name])})")
            continue
        value = table[f.name]
        sub_base = getattr(base, f.name) if base is not None else None
        if is_dataclass(hints[f.name]) and isinstance(value, dict):
            if sub_base is None and f.default_factory is not MISSING:
                sub_base = f.default_factory()
            kw[f.name] = table_to_dataclass(hints[f.name], value, f"{where}.{f.name}", sub_base)
        else:
            kw[f.name] = _convert(value, hints[f.name], f"{where}.{f.name}")
    try:
        return replace(base, **kw) if base is not None else cls(**kw)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{where}: {exc}") from None


def read_config(path: str | Path) -> ConfigFile:
    """Read and validate a configuration file (see the module docstring).

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ConfigError
        If it is not valid TOML, too large, or any table or key is wrong.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"--config: {path} does not exist or is not a file")
    size = path.stat().st_size
    if size > MAX_CONFIG_BYTES:
        raise ConfigError(f"{path}: {size} bytes is too large for a configuration file (limit {MAX_CONFIG_BYTES})")
    try:
        doc = tomllib.loads(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    unknown = sorted(set(doc) - set(_TABLES))
    if unknown:
        raise ConfigError(
            f"{path}: unknown table or key {', '.join(map(repr, unknown))}; valid tables: "
            + ", ".join(f"[{t}]" for t in _TABLES)
        )
    for t in _TABLES:
        if t in doc and not isinstance(doc[t], dict):
            raise ConfigError(f"{path}: {t!r} must be a table ([{t}]), got {_show(doc[t])}")

    from evaluation.runner import RunConfig

    run_table = doc.get("run", {})
    cfg = table_to_dataclass(RunConfig, run_table, f"{path}: [run]")  # checks every value
    run = {k: getattr(cfg, k) for k in run_table}
    world = None
    if "world" in doc:
        from evaluation.synthetic import WorldConfig

        world = table_to_dataclass(WorldConfig, doc["world"], f"{path}: [world]", WorldConfig())
    return ConfigFile(path=path, run=run, world=world)
