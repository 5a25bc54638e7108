"""The session dataset format (docs/architecture.md, "Dataset format"): reading, validating, writing.

A dataset is a folder holding ``dataset.json`` (name, fps, the list of session files, free
metadata) and one ``.npz`` per session; a session may also be a CSV file. Everything read from a
file is untrusted: arrays are loaded with ``allow_pickle=False``, their headers are checked
before anything is allocated, manifest paths must stay inside the folder, and every violation
is a ``DatasetError`` naming the file and the field.

Arrays of a session:

========  ==============  ===================================================================
key       shape, dtype    meaning
========  ==============  ===================================================================
t         (N,) float64    seconds, strictly increasing                               required
q_dhg     (N, G) float    glove readings, any width G ≥ 1 (the Dexmo's 11 in          optional
                          ``kinematics.DEXMO_JOINTS`` order by default)
q_arh     (N, 16) float   Allegro joint angles, rad, joint_0.0 … joint_15.0           optional
psi       (N,) float64    reference object angle, rad; NaN = no reference there       required
psi_vis   (N,) float64    ArUco angle, rad; NaN where a marker was not found          optional
object    () str          object name                                    optional (``unknown``)
meta      () str          a JSON object of facts about the session (e.g. the     optional
                          source file, the absolute start time, ``glove_joints``)
========  ==============  ===================================================================

A row of ``q_dhg`` or ``q_arh`` is either finite or all NaN: an all-NaN row is a frame where that
stream had no message near enough (an imported recording's dropout, ``evaluation.ingest``). Any
other key is kept in ``Session.extra`` and reported with a ``DatasetWarning``.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import warnings
import zipfile
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from evaluation._io import atomic_file, atomic_folder, refuse_non_empty

__all__ = [
    "ARRAY_KEYS",
    "FORMAT",
    "MAX_ARRAY_ELEMENTS",
    "MAX_MANIFEST_DEPTH",
    "MAX_SESSION_BYTES",
    "OPTIONAL_ARRAYS",
    "SESSION_META_KEYS",
    "SESSION_READERS",
    "Dataset",
    "DatasetError",
    "DatasetWarning",
    "Session",
    "csv_numbers",
    "load_dataset",
    "load_session",
    "read_csv_table",
    "save_dataset",
]

#: The format tag written into every ``dataset.json``.
FORMAT = "teleop-intent-dataset/1"
#: Keys of the arrays the format defines, in file order.
ARRAY_KEYS = ("t", "q_dhg", "q_arh", "psi", "psi_vis", "object", "meta")
#: Arrays a session may lack.
OPTIONAL_ARRAYS = ("q_dhg", "q_arh", "psi_vis")
#: The largest array (in elements) a session file may hold: 10^8 (800 MB of float64, about
#: 900 hours at 30 fps). Checked on the header, before anything is allocated.
MAX_ARRAY_ELEMENTS = 100_000_000
#: The most bytes all the arrays of one ``.npz`` may hold together, as its zip directory declares
#: them: twice the largest array, room for a full-size session (10^8 Allegro values and the rest).
#: Checked before anything is decompressed, so a small file that inflates to gigabytes (a zip
#: bomb) is refused without being expanded.
MAX_SESSION_BYTES = 2 * MAX_ARRAY_ELEMENTS * 8
#: The largest ``dataset.json`` read (bytes).
MAX_MANIFEST_BYTES = 16 * 1024 * 1024
#: The deepest nesting of lists and objects a ``dataset.json`` may have (a manifest needs 4).
MAX_MANIFEST_DEPTH = 64

#: Columns of the joint arrays; ``None``: any width ≥ 1 (a glove has as many channels as it has).
_WIDTH: dict[str, int | None] = {"q_dhg": None, "q_arh": 16}
_CSV_PREFIX = {"q_dhg": "dhg", "q_arh": "arh"}
_DEFAULT_OBJECT = "unknown"
#: The facts of ``Session.meta`` a session file carries itself (its ``meta`` array, or a CSV's
#: ``# meta:`` line); the rest of ``meta`` (the manifest's facts, ``frames`` …) lives elsewhere.
SESSION_META_KEYS = (
    "glove_joints", "robot_joints", "source", "start_time", "start_time_ns", "clock", "import", "kind",
)


class DatasetError(ValueError):
    """A dataset or session file violates the format.

    Attributes
    ----------
    file : str
        The file (or folder) at fault.
    field : str or None
        The array, column or manifest field at fault, where there is one.
    """

    def __init__(self, file: str | os.PathLike[str], field: str | None, message: str) -> None:
        self.file = str(file)
        self.field = field
        where = f"{self.file}: {field}: " if field else f"{self.file}: "
        super().__init__(where + message)


class DatasetWarning(UserWarning):
    """Something in a dataset is odd but usable (e.g. an unknown key, kept)."""


# -- Session -------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Session:
    """One recorded (or simulated) session, with validated arrays.

    Parameters
    ----------
    t : ndarray, shape (N,)
        Time stamps in s, strictly increasing, finite.
    psi : ndarray, shape (N,)
        Reference object angle in rad; NaN where there is no reference (never scored, never a
        training target); no inf.
    q_dhg : ndarray, shape (N, G), optional
        Glove readings, any width G ≥ 1 (the Dexmo's 11 angles in rad by default); each row
        finite, or all NaN where the glove had no reading (a dropout).
    q_arh : ndarray, shape (N, 16), optional
        Allegro joint angles in rad; each row finite, or all NaN (a dropout).
    psi_vis : ndarray, shape (N,), optional
        ArUco angle in rad, NaN where not detected; no inf.
    object : str
        Object name.
    name : str
        Session name (the file stem when loaded).
    source : str
        Where it was read from (for error messages); empty when built in memory.
    extra : mapping of str to ndarray
        Arrays of unknown keys, kept as read.
    meta : mapping
        Free per-session facts (from the session file's ``meta`` and the manifest entry, e.g.
        the link delay, the source recording, ``glove_joints``).
    """

    t: NDArray[np.float64]
    psi: NDArray[np.float64]
    q_dhg: NDArray[np.float64] | None = None
    q_arh: NDArray[np.float64] | None = None
    psi_vis: NDArray[np.float64] | None = None
    object: str = _DEFAULT_OBJECT
    name: str = "session"
    source: str = ""
    extra: Mapping[str, NDArray[Any]] = field(default_factory=dict)
    meta: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        src = self.source or f"<session {self.name}>"
        t = _float_array(src, "t", self.t)
        if t.ndim != 1:
            raise DatasetError(src, "t", f"must have shape (N,), got {t.shape}")
        n = t.shape[0]
        if n == 0:
            raise DatasetError(src, "t", "the session is empty (N = 0)")
        if not np.all(np.isfinite(t)):
            raise DatasetError(src, "t", "must be finite (found NaN or inf)")
        if n > 1 and not np.all(np.diff(t) > 0):
            k = int(np.flatnonzero(np.diff(t) <= 0)[0])
            raise DatasetError(
                src, "t", f"must be strictly increasing (t[{k + 1}] = {t[k + 1]!r} <= t[{k}] = {t[k]!r})"
            )
        object.__setattr__(self, "t", t)
        for key in ("psi", "psi_vis"):
            value = getattr(self, key)
            if value is None:
                if key == "psi":
                    raise DatasetError(src, "psi", "is required")
                continue
            a = _float_array(src, key, value)
            if a.shape != (n,):
                raise DatasetError(src, key, f"must have shape ({n},) like t, got {a.shape}")
            if np.any(np.isinf(a)):
                raise DatasetError(src, key, f"contains inf at frame {int(np.flatnonzero(np.isinf(a))[0])}")
            object.__setattr__(self, key, a)
        for key, width in _WIDTH.items():
            value = getattr(self, key)
            if value is None:
                continue
            a = _float_array(src, key, value)
            if width is None:
                if a.ndim != 2 or a.shape[0] != n or a.shape[1] < 1:
                    raise DatasetError(src, key, f"must have shape ({n}, G) with G >= 1, got {a.shape}")
            elif a.shape != (n, width):
                raise DatasetError(src, key, f"must have shape ({n}, {width}), got {a.shape}")
            if np.any(np.isinf(a)):
                r, c = (int(i[0]) for i in np.nonzero(np.isinf(a)))
                raise DatasetError(src, key, f"contains inf at frame {r}, column {c}")
            nan = np.isnan(a)
            partial = nan.any(axis=1) & ~nan.all(axis=1)
            if np.any(partial):
                r = int(np.flatnonzero(partial)[0])
                c = int(np.flatnonzero(nan[r])[0])
                raise DatasetError(
                    src, key, f"contains NaN at frame {r}, column {c} but not in the whole row"
                    " (a frame has all of the stream's columns, or none: a dropout is a row of NaN)"
                )
            object.__setattr__(self, key, a)
        names = self.meta.get("glove_joints") if isinstance(self.meta, Mapping) else None
        if names is not None:
            if not (isinstance(names, (list, tuple)) and all(isinstance(x, str) for x in names)):
                raise DatasetError(src, "glove_joints", "must be a list of channel names (strings)")
            if self.q_dhg is not None and len(names) != self.q_dhg.shape[1]:
                raise DatasetError(
                    src, "glove_joints", f"names {len(names)} channels but q_dhg has {self.q_dhg.shape[1]}"
                )
        if not isinstance(self.object, str):
            raise DatasetError(src, "object", f"must be a string, got {type(self.object).__name__}")
        for key, a in self.extra.items():
            if not isinstance(a, np.ndarray):
                raise DatasetError(src, key, "extra arrays must be numpy arrays")
        object.__setattr__(self, "extra", dict(self.extra))
        object.__setattr__(self, "meta", dict(self.meta))

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def __repr__(self) -> str:
        have = [k for k in OPTIONAL_ARRAYS if self.has(k)]
        return (
            f"Session(name={self.name!r}, object={self.object!r}, N={len(self)},"
            f" duration={self.duration:.1f} s, arrays=t,psi{''.join(',' + k for k in have)})"
        )

    @property
    def glove_joints(self) -> tuple[str, ...]:
        """Names of the glove's channels, one per column of ``q_dhg`` (``meta["glove_joints"]``;
        default ``dhg_0 …``); empty without a glove."""
        if self.q_dhg is None:
            return ()
        names = self.meta.get("glove_joints")
        return tuple(names) if names else tuple(f"dhg_{i}" for i in range(self.q_dhg.shape[1]))

    def has(self, key: str) -> bool:
        """Whether the session holds array ``key`` (``"q_dhg"``, ``"q_arh"``, ``"psi_vis"`` …)."""
        if key in ARRAY_KEYS:
            return key == "object" or getattr(self, key) is not None
        return key in self.extra

    @property
    def duration(self) -> float:
        """t[-1] − t[0], in s."""
        return float(self.t[-1] - self.t[0])

    @property
    def fps(self) -> float:
        """Frame rate from the median time step (0 for a single frame)."""
        return 0.0 if len(self) < 2 else float(1.0 / np.median(np.diff(self.t)))

    def slice(self, start: int, stop: int, label: str | None = None) -> Session:
        """Frames ``start:stop`` as a new session (named ``name[label]`` if a label is given)."""
        sl = slice(start, stop)
        if not 0 <= start < stop <= len(self):
            raise ValueError(f"{self.name}: cannot take frames {start}:{stop} of {len(self)}")

        def cut(a: NDArray | None) -> NDArray | None:
            return None if a is None else a[sl]

        extra = {k: v[sl] if v.ndim >= 1 and v.shape[0] == len(self) else v for k, v in self.extra.items()}
        return replace(
            self,
            t=self.t[sl],
            psi=self.psi[sl],
            q_dhg=cut(self.q_dhg),
            q_arh=cut(self.q_arh),
            psi_vis=cut(self.psi_vis),
            name=f"{self.name}[{label}]" if label else self.name,
            extra=extra,
            meta={**self.meta, "frames": [start, stop]},
        )

    def arrays(self) -> dict[str, NDArray[Any]]:
        """The arrays as written to ``.npz`` (format keys present, then extras)."""
        out: dict[str, NDArray[Any]] = {"t": self.t}
        for key in ("q_dhg", "q_arh", "psi", "psi_vis"):
            if getattr(self, key) is not None:
                out[key] = getattr(self, key)
        out["object"] = np.array(self.object)
        facts = {k: v for k, v in self.meta.items() if k in SESSION_META_KEYS}
        if facts:
            out["meta"] = np.array(json.dumps(_jsonable(facts), sort_keys=True))
        out.update(self.extra)
        return out

    # -- npz ------------------------------------------------------------------------------------
    def to_npz(self, path: str | os.PathLike[str]) -> Path:
        """Write the session as ``.npz`` (atomically: temporary file, then rename)."""
        path = Path(path)
        with atomic_file(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, **self.arrays())
        return path

    @classmethod
    def from_npz(cls, path: str | os.PathLike[str], *, name: str | None = None, meta: Mapping | None = None) -> Session:
        """Read and validate a ``.npz`` session (never unpickles)."""
        path = Path(path)
        arrays = _read_npz(path)
        return cls._from_arrays(path, arrays, name=name or path.stem, meta=meta or {})

    @classmethod
    def _from_arrays(cls, path: Path, arrays: dict[str, NDArray[Any]], *, name: str, meta: Mapping) -> Session:
        src = str(path)
        for key in ("t", "psi"):
            if key not in arrays:
                raise DatasetError(src, key, f"is required but missing (keys present: {sorted(arrays)})")
        obj = _DEFAULT_OBJECT
        if "object" in arrays:
            o = arrays["object"]
            if o.dtype.kind != "U" or o.shape != ():
                raise DatasetError(src, "object", f"must be a 0-d string array, got dtype {o.dtype}, shape {o.shape}")
            obj = str(o)
        facts: dict[str, Any] = {}
        if "meta" in arrays:
            facts = _meta_json(src, arrays["meta"])
        extra = {k: v for k, v in arrays.items() if k not in ARRAY_KEYS}
        if extra:
            warnings.warn(
                f"{src}: unknown key(s) {sorted(extra)} kept in Session.extra",
                DatasetWarning,
                stacklevel=3,
            )
        return cls(
            t=arrays["t"],
            psi=arrays["psi"],
            q_dhg=arrays.get("q_dhg"),
            q_arh=arrays.get("q_arh"),
            psi_vis=arrays.get("psi_vis"),
            object=obj,
            name=name,
            source=src,
            extra=extra,
            meta={**facts, **meta},
        )

    # -- csv ------------------------------------------------------------------------------------
    def csv_columns(self) -> list[str]:
        """The CSV header of this session (absent arrays have no columns)."""
        cols = ["t"]
        for key in ("q_dhg", "q_arh"):
            if getattr(self, key) is not None:
                cols += [f"{_CSV_PREFIX[key]}_{i}" for i in range(getattr(self, key).shape[1])]
        cols.append("psi")
        if self.psi_vis is not None:
            cols.append("psi_vis")
        cols.append("object")
        return cols

    def to_csv(self, path: str | os.PathLike[str], comments: Sequence[str] = ()) -> Path:
        """Write the session as CSV (``#`` comment lines first; floats to full precision).

        Extra arrays are not written (CSV has only the format's columns).
        """
        path = Path(path)
        blocks: list[NDArray[np.float64]] = [self.t[:, None]]
        for key in ("q_dhg", "q_arh"):
            if getattr(self, key) is not None:
                blocks.append(getattr(self, key))
        blocks.append(self.psi[:, None])
        if self.psi_vis is not None:
            blocks.append(self.psi_vis[:, None])
        table = np.concatenate(blocks, axis=1)  # (N, columns without object)
        with atomic_file(path) as tmp:
            with open(tmp, "w", newline="", encoding="utf-8") as fh:
                for line in comments:
                    for part in str(line).splitlines() or [""]:
                        fh.write(f"# {part}\n")
                facts = {k: v for k, v in self.meta.items() if k in SESSION_META_KEYS}
                if facts:
                    fh.write(f"# meta: {json.dumps(_jsonable(facts), sort_keys=True)}\n")
                w = csv.writer(fh)
                w.writerow(self.csv_columns())
                for row in table:
                    w.writerow([_fmt(v) for v in row] + [self.object])
        return path

    @classmethod
    def from_csv(cls, path: str | os.PathLike[str], *, name: str | None = None, meta: Mapping | None = None) -> Session:
        """Read and validate a CSV session (columns ``t, dhg_0..dhg_{G-1}, arh_0..arh_15, psi,
        psi_vis, object``; glove, Allegro and ``psi_vis`` columns optional, an empty field or
        ``nan`` a missing value; ``#`` lines are comments, kept in ``meta["comments"]``, except
        one ``# meta: {JSON}`` line, whose facts (``glove_joints`` …) join ``meta``)."""
        path = Path(path)
        src = str(path)
        comments, header, data = read_csv_table(path, max_bytes=MAX_ARRAY_ELEMENTS * 8)
        facts: dict[str, Any] = {}
        for c in [c for c in comments if c.startswith("meta:")]:
            facts = _meta_json(src, np.array(c.removeprefix("meta:").strip()))
            comments.remove(c)
        col = {h: i for i, h in enumerate(header)}

        def numbers(name: str) -> NDArray[np.float64]:
            return csv_numbers(src, name, data, col[name])

        arrays: dict[str, NDArray[Any]] = {}
        for key in ("t", "psi"):
            if key not in col:
                raise DatasetError(src, key, f"column is required but missing (columns: {header})")
            arrays[key] = numbers(key)
        known = {"t", "psi", "psi_vis", "object"}
        for key, width in _WIDTH.items():
            prefix = _CSV_PREFIX[key]
            index = [h.removeprefix(prefix + "_") for h in header if h.startswith(prefix + "_")]
            index = [int(i) for i in index if i.isdigit() and (i == "0" or not i.startswith("0"))]
            count = width if width is not None else (max(index) + 1 if index else 0)
            names = [f"{prefix}_{i}" for i in range(count)]
            present = [n for n in names if n in col]
            if present and len(present) != count:
                missing = [n for n in names if n not in col]
                raise DatasetError(src, key, f"columns incomplete: missing {missing}")
            if present:
                arrays[key] = np.stack([numbers(n) for n in names], axis=1)  # (N, width)
                known |= set(names)
        if "psi_vis" in col:
            arrays["psi_vis"] = numbers("psi_vis")
        unknown = [h for h in header if h not in known]
        if unknown:
            warnings.warn(f"{src}: unknown column(s) {unknown} ignored", DatasetWarning, stacklevel=2)
        obj = _DEFAULT_OBJECT
        if "object" in col:
            names = {row[col["object"]].strip() for row in data}
            if len(names) != 1:
                raise DatasetError(src, "object", f"must be the same on every row, found {sorted(names)[:5]}")
            obj = names.pop() or _DEFAULT_OBJECT
        m = {**facts, **(meta or {})}
        if comments:
            m["comments"] = comments
        return cls(
            t=arrays["t"],
            psi=arrays["psi"],
            q_dhg=arrays.get("q_dhg"),
            q_arh=arrays.get("q_arh"),
            psi_vis=arrays.get("psi_vis"),
            object=obj,
            name=name or path.stem,
            source=src,
            meta=m,
        )


# -- CSV tables --------------------------------------------------------------------------------
def read_csv_table(path: Path, *, max_bytes: int) -> tuple[list[str], list[str], list[list[str]]]:
    """The comment lines, the header and the rows of a CSV file, checked as a table.

    The one reader of CSV text for session files and for logs of recordings
    (``evaluation.ingest``): UTF-8 (a spreadsheet's byte-order mark dropped), ``#`` lines at any
    place are comments (returned without the ``#``), blank lines skipped; then a header whose
    names are non-empty and unique, at least one row, every row as long as the header.

    Raises
    ------
    DatasetError
        Naming the file (and the column, for a repeated name): larger than ``max_bytes``,
        unreadable, not UTF-8, not CSV, no header, no rows, a row of the wrong length.
    """
    src = str(path)
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise DatasetError(src, None, f"cannot read the file ({exc.strerror})") from exc
    if size > max_bytes:
        raise DatasetError(src, None, f"{size} bytes is larger than the {max_bytes} allowed")
    try:
        text = path.read_text(encoding="utf-8-sig")  # a byte-order mark (spreadsheets write one) is dropped
    except UnicodeDecodeError as exc:
        raise DatasetError(src, None, f"is not UTF-8 text ({exc.reason} at byte {exc.start})") from exc
    except OSError as exc:
        raise DatasetError(src, None, f"cannot read the file ({exc.strerror})") from exc
    comments = [ln[1:].strip() for ln in text.splitlines() if ln.startswith("#")]
    body = [ln for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]
    if not body:
        raise DatasetError(src, None, "has no header row")
    reader = csv.reader(io.StringIO("\n".join(body)))
    try:
        rows = list(reader)
    except csv.Error as exc:  # a field over csv's size limit (131072 characters) …
        raise DatasetError(src, None, f"line {reader.line_num} of the table is not CSV ({exc})") from None
    header = [h.strip() for h in rows[0]]
    if "" in header:
        raise DatasetError(src, None, f"column {header.index('') + 1} of the header has no name")
    if len(set(header)) != len(header):
        dup = sorted({h for h in header if header.count(h) > 1})
        raise DatasetError(src, dup[0], "column appears more than once")
    data = rows[1:]
    if not data:
        raise DatasetError(src, None, "has a header but no rows")
    for k, row in enumerate(data):
        if len(row) != len(header):
            raise DatasetError(src, None, f"row {k + 1} has {len(row)} fields, the header {len(header)}")
    return comments, header, data


def csv_numbers(src: str, name: str, rows: Sequence[Sequence[str]], j: int) -> NDArray[np.float64]:
    """Column ``j`` (named ``name``) of the rows as numbers, shape (rows,); an empty field is NaN.

    Raises
    ------
    DatasetError
        Naming the file, the column and the row of a field that is not a number.
    """
    out = np.empty(len(rows))
    for k, row in enumerate(rows):
        s = row[j].strip()
        try:
            out[k] = float(s) if s else math.nan
        except ValueError:
            raise DatasetError(src, name, f"row {k + 1}: {s[:40]!r} is not a number") from None
    return out


# -- Dataset -------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Dataset:
    """A named collection of sessions at one frame rate.

    Attributes
    ----------
    name : str
    fps : float
        Nominal frame rate (Hz).
    sessions : tuple of Session
    meta : mapping
        Free metadata (for a synthetic dataset: the world's config and seed).
    path : Path or None
        The folder it was read from.
    """

    name: str
    fps: float
    sessions: tuple[Session, ...]
    meta: Mapping[str, Any] = field(default_factory=dict)
    path: Path | None = None

    def __post_init__(self) -> None:
        src = str(self.path or f"<dataset {self.name}>")
        fps = _positive_float(self.fps)
        if fps is None:
            raise DatasetError(src, "fps", f"must be a positive number, got {_short(self.fps)}")
        object.__setattr__(self, "fps", fps)
        object.__setattr__(self, "sessions", tuple(self.sessions))
        names = [s.name for s in self.sessions]
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise DatasetError(src, "sessions", f"session names must be unique, repeated: {dup}")

    def __len__(self) -> int:
        return len(self.sessions)

    def __iter__(self) -> Iterator[Session]:
        return iter(self.sessions)

    def __getitem__(self, key: int | str) -> Session:
        if isinstance(key, str):
            for s in self.sessions:
                if s.name == key:
                    return s
            raise KeyError(f"no session {key!r}; sessions: {[s.name for s in self.sessions]}")
        return self.sessions[key]

    @property
    def objects(self) -> tuple[str, ...]:
        """Object names, sorted, each once."""
        return tuple(sorted({s.object for s in self.sessions}))

    def where(self, **meta: Any) -> tuple[Session, ...]:
        """Sessions whose ``meta`` has all the given values (e.g. ``kind="task"``)."""
        return tuple(s for s in self.sessions if all(s.meta.get(k) == v for k, v in meta.items()))


#: The session file formats, by suffix: the one place a session file's reader is chosen (a
#: recording in another format is imported first, ``evaluation.ingest``).
SESSION_READERS: dict[str, Callable[..., Session]] = {".npz": Session.from_npz, ".csv": Session.from_csv}


def load_session(path: str | os.PathLike[str], *, meta: Mapping[str, Any] | None = None) -> Session:
    """Read one session file, ``.npz`` or ``.csv`` (``meta``: facts to add, e.g. a manifest's)."""
    path = Path(path)
    if not _is_file(path):
        raise DatasetError(path, None, "no such file")
    reader = SESSION_READERS.get(path.suffix.lower())
    if reader is None:
        expected = " or ".join(SESSION_READERS)
        raise DatasetError(path, None, f"unknown session file type {path.suffix.lower()!r}: expected {expected}")
    return reader(path, meta=meta or {})


def load_dataset(path: str | os.PathLike[str]) -> Dataset:
    """Read and validate a dataset folder (or a single ``.npz``/``.csv`` session file).

    Parameters
    ----------
    path : path
        A folder with ``dataset.json``, or one session file (then the dataset holds just it,
        with the frame rate of its time stamps).

    Raises
    ------
    DatasetError
        For every violation of the format, naming the file and the field.
    """
    path = Path(path)
    if path.is_file():
        s = load_session(path)
        fps = s.fps if s.fps > 0 else 30.0
        return Dataset(name=path.stem, fps=fps, sessions=(s,), path=path)
    if not path.is_dir():
        raise DatasetError(path, None, "no such dataset folder or session file")
    manifest_path = path / "dataset.json"
    if not manifest_path.is_file():
        raise DatasetError(manifest_path, None, "missing: a dataset folder needs a dataset.json")
    if manifest_path.stat().st_size > MAX_MANIFEST_BYTES:
        raise DatasetError(manifest_path, None, f"larger than {MAX_MANIFEST_BYTES} bytes")
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise DatasetError(manifest_path, None, f"cannot be read ({exc.strerror})") from exc
    except RecursionError:
        too_deep = f"is nested deeper than the {MAX_MANIFEST_DEPTH} levels allowed"
        raise DatasetError(manifest_path, None, too_deep) from None
    except (UnicodeDecodeError, ValueError) as exc:  # JSONDecodeError, or an integer of > 4300 digits
        raise DatasetError(manifest_path, None, f"is not valid JSON ({_cut(str(exc), 200)})") from None
    if not isinstance(manifest, dict):
        raise DatasetError(manifest_path, None, f"must hold a JSON object, not a {type(manifest).__name__}")
    _check_depth(manifest_path, manifest)
    fmt = manifest.get("format", FORMAT)
    if fmt != FORMAT:
        raise DatasetError(manifest_path, "format", f"{fmt!r} is not {FORMAT!r}")
    name = manifest.get("name", path.name)
    if not isinstance(name, str):
        raise DatasetError(manifest_path, "name", "must be a string")
    fps = _positive_float(manifest.get("fps"))
    if fps is None:
        raise DatasetError(manifest_path, "fps", f"must be a positive number, got {_short(manifest.get('fps'))}")
    entries = manifest.get("sessions")
    if not isinstance(entries, list) or not entries:
        raise DatasetError(manifest_path, "sessions", "must be a non-empty list of session files")
    meta = manifest.get("meta", {})
    if not isinstance(meta, dict):
        raise DatasetError(manifest_path, "meta", "must be a JSON object")
    root = path.resolve()
    sessions = []
    for k, entry in enumerate(entries):
        where = f"sessions[{k}]"
        if isinstance(entry, str):
            entry = {"file": entry}
        if not isinstance(entry, dict) or not isinstance(entry.get("file"), str):
            raise DatasetError(manifest_path, where, "must be a file name or an object with a 'file' string")
        file = _confined(manifest_path, where, root, entry["file"])
        facts = {k2: v for k2, v in entry.items() if k2 != "file"}
        if not _is_file(file):
            raise DatasetError(file, None, f"listed in {manifest_path.name} ({where}) but missing")
        if file.suffix.lower() not in SESSION_READERS:
            expected = " or ".join(SESSION_READERS)
            raise DatasetError(manifest_path, where, f"{entry['file']!r}: expected a {expected} file")
        sessions.append(load_session(file, meta=facts))
    return Dataset(name=name, fps=fps, sessions=tuple(sessions), meta=meta, path=path)


def save_dataset(
    dataset_or_sessions: Dataset | Iterable[Session],
    path: str | os.PathLike[str],
    *,
    name: str | None = None,
    fps: float | None = None,
    meta: Mapping[str, Any] | None = None,
    overwrite: bool = False,
) -> Path:
    """Write a dataset folder: ``dataset.json`` and one ``.npz`` per session.

    The folder is written under a temporary name beside ``path`` and renamed into place, so an
    interrupted write leaves no half-written dataset. An existing non-empty ``path`` is refused
    unless ``overwrite``.

    Parameters
    ----------
    dataset_or_sessions : Dataset or iterable of Session
    path : path
        The dataset folder to create.
    name, fps, meta :
        Override (or, for plain sessions, give) the dataset's name, frame rate and metadata.
        ``fps`` defaults to that of the first session.
    overwrite : bool
        Replace an existing non-empty folder.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    if isinstance(dataset_or_sessions, Dataset):
        ds = dataset_or_sessions
        sessions = list(ds.sessions)
        name = name or ds.name
        fps = fps or ds.fps
        meta = {**ds.meta, **(meta or {})}
    else:
        sessions = list(dataset_or_sessions)
        if not sessions:
            raise ValueError("save_dataset needs at least one session")
        fps = fps or sessions[0].fps or 30.0
        meta = dict(meta or {})
    name = name or path.name
    Dataset(name=name, fps=fps, sessions=tuple(sessions))  # validates names and fps
    refuse_non_empty(path, overwrite, "pass overwrite=True (CLI: --force)")
    with atomic_folder(path) as tmp:
        entries = []
        for s in sessions:
            file = f"{_safe_stem(s.name)}.npz"
            np.savez_compressed(tmp / file, **s.arrays())
            entries.append({"file": file, **_jsonable(s.meta)})
        manifest = {
            "format": FORMAT,
            "name": name,
            "fps": fps,
            "sessions": entries,
            "meta": _jsonable(meta),
        }
        (tmp / "dataset.json").write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    return path


# -- helpers -------------------------------------------------------------------------------------
def _meta_json(src: str, value: NDArray[Any]) -> dict[str, Any]:
    """The session file's ``meta``: a 0-d string holding a JSON object."""
    if value.dtype.kind != "U" or value.shape != ():
        raise DatasetError(src, "meta", f"must be a 0-d string array, got dtype {value.dtype}, shape {value.shape}")
    text = str(value)
    if len(text) > MAX_MANIFEST_BYTES:
        raise DatasetError(src, "meta", f"longer than {MAX_MANIFEST_BYTES} characters")
    try:
        doc = json.loads(text)
    except (RecursionError, ValueError) as exc:
        raise DatasetError(src, "meta", f"is not a JSON object ({_cut(str(exc), 120)})") from None
    if not isinstance(doc, dict):
        raise DatasetError(src, "meta", f"must hold a JSON object, not a {type(doc).__name__}")
    _check_depth(Path(src), doc)
    return doc


def _float_array(src: str, key: str, value: Any) -> NDArray[np.float64]:
    a = np.asarray(value)
    if a.dtype.kind not in "fiu" or a.dtype.kind == "b":
        raise DatasetError(src, key, f"must hold numbers, got dtype {a.dtype}")
    return np.ascontiguousarray(a, dtype=np.float64)


def _fmt(v: float) -> str:
    return "nan" if math.isnan(v) else repr(float(v))


def _safe_stem(name: str) -> str:
    keep = "".join(c if c.isalnum() or c in "-_." else "_" for c in name).strip(".")
    return keep or "session"


def _jsonable(obj: Any) -> Any:
    """Metadata as plain JSON (numpy scalars and arrays turned into numbers and lists)."""
    return json.loads(json.dumps(obj, default=_json_default))


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"cannot store {type(o).__name__} in dataset.json metadata")


def _cut(text: str, limit: int = 80) -> str:
    """``text`` cut to ``limit`` characters, for a message."""
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _short(value: Any, limit: int = 80) -> str:
    """``repr`` of a value read from a file, cut to ``limit`` characters, for a message."""
    try:
        return _cut(repr(value), limit)
    except ValueError:  # an int too long to print
        return f"<{type(value).__name__} too large to print>"


def _positive_float(value: Any) -> float | None:
    """``value`` as a finite float > 0, or None (bools, strings, huge integers, NaN, inf)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        return None
    try:
        f = float(value)
    except OverflowError:  # an integer beyond float's range
        return None
    return f if math.isfinite(f) and f > 0 else None


def _check_depth(manifest: Path, doc: dict[str, Any]) -> None:
    """DatasetError (naming the top-level key) if lists/objects in ``doc`` nest deeper than
    ``MAX_MANIFEST_DEPTH``."""
    stack: list[tuple[Any, int, str]] = [(v, 2, str(k)) for k, v in doc.items()]
    while stack:
        node, depth, key = stack.pop()
        if depth > MAX_MANIFEST_DEPTH:
            raise DatasetError(manifest, key, f"is nested deeper than the {MAX_MANIFEST_DEPTH} levels allowed")
        if isinstance(node, dict):
            stack += [(v, depth + 1, key) for v in node.values()]
        elif isinstance(node, list):
            stack += [(v, depth + 1, key) for v in node]


def _is_file(path: Path) -> bool:
    """``path.is_file()``, False where the name cannot even be looked up (too long …)."""
    try:
        return path.is_file()
    except (OSError, ValueError):
        return False


def _confined(manifest: Path, where: str, root: Path, rel: str) -> Path:
    """The manifest's file entry as a path inside ``root``, or a DatasetError."""
    if "\x00" in rel:
        raise DatasetError(manifest, where, f"{_short(rel)} contains a NUL character")
    p = Path(rel)
    if p.is_absolute() or rel.startswith(("/", "\\")) or (len(rel) > 1 and rel[1] == ":"):
        raise DatasetError(
            manifest, where, f"{rel!r} is an absolute path; entries must be relative to the dataset folder"
        )
    if ".." in p.parts:
        raise DatasetError(manifest, where, f"{rel!r} leaves the dataset folder ('..')")
    try:
        full = (root / p).resolve()
    except (OSError, RuntimeError) as exc:  # a name too long, a loop of links
        raise DatasetError(manifest, where, f"{_short(rel)} cannot be resolved ({exc})") from None
    if not full.is_relative_to(root):
        raise DatasetError(manifest, where, f"{rel!r} resolves outside the dataset folder (a link?)")
    return full


def _read_npz(path: Path) -> dict[str, NDArray[Any]]:
    """Arrays of an ``.npz``, each checked on its header before its data is read.

    Refused before anything is decompressed: members that together declare more than
    ``MAX_SESSION_BYTES`` (a zip bomb) and a name used twice. Refused before the array is
    allocated: a pickled (object) dtype, more than ``MAX_ARRAY_ELEMENTS`` elements or
    ``8 * MAX_ARRAY_ELEMENTS`` bytes, and a header whose data is not exactly what the member
    holds (truncated, padded or forged). A corrupt member (bad CRC, bad deflate data) is a
    ``DatasetError`` too.
    """
    src = str(path)
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise DatasetError(src, None, f"is not a valid .npz (zip) file ({exc})") from exc
    out: dict[str, NDArray[Any]] = {}
    with zf:
        infos = zf.infolist()
        declared = sum(info.file_size for info in infos)
        if declared > MAX_SESSION_BYTES:
            raise DatasetError(
                src,
                None,
                f"its members declare {declared} bytes uncompressed, more than the {MAX_SESSION_BYTES} allowed"
                f" ({path.stat().st_size} bytes on disk)",
            )
        for info in infos:
            key = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
            if key in out:
                raise DatasetError(src, key, "appears twice in the archive")
            try:
                with zf.open(info) as fh:
                    version = np.lib.format.read_magic(fh)
                    if version == (1, 0):
                        shape, _fortran, dtype = np.lib.format.read_array_header_1_0(fh)
                    elif version == (2, 0):
                        shape, _fortran, dtype = np.lib.format.read_array_header_2_0(fh)
                    else:
                        raise DatasetError(src, key, f".npy format version {version} is not supported")
                    if dtype.hasobject:
                        raise DatasetError(
                            src, key, "is a pickled (object) array; refused: sessions load without pickle"
                        )
                    if any(d < 0 for d in shape):
                        raise DatasetError(src, key, f"its header declares a negative dimension {shape}")
                    count = math.prod(shape)
                    if count > MAX_ARRAY_ELEMENTS:
                        raise DatasetError(
                            src, key, f"declares {count} elements, more than the {MAX_ARRAY_ELEMENTS} allowed"
                        )
                    nbytes = count * dtype.itemsize
                    if nbytes > MAX_ARRAY_ELEMENTS * 8:
                        raise DatasetError(
                            src, key, f"declares {nbytes} bytes of data, more than the {MAX_ARRAY_ELEMENTS * 8} allowed"
                        )
                    held = info.file_size - fh.tell()  # bytes of the member after the header
                    if held != nbytes:
                        what = "truncated or forged" if held < nbytes else "data after the array"
                        raise DatasetError(
                            src,
                            key,
                            f"its header declares {shape} {dtype} ({nbytes} bytes) but the member holds"
                            f" {held} bytes ({what})",
                        )
                with zf.open(info) as fh:
                    out[key] = np.lib.format.read_array(fh, allow_pickle=False)
            except DatasetError:
                raise
            except (ValueError, OSError, EOFError, zipfile.BadZipFile, RuntimeError) as exc:
                raise DatasetError(src, key, f"cannot be read as an array ({exc})") from exc
            except Exception as exc:  # zlib.error and the like from a corrupt member
                raise DatasetError(src, key, f"cannot be read as an array ({type(exc).__name__}: {exc})") from exc
    return out
