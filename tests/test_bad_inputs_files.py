"""Bad input files: each gives a clear error naming the file (and the field), nothing read from a
file is executed, nothing read so far is lost.

Datasets (``.npz``, CSV, ``dataset.json``), checkpoints (``.json`` + ``.safetensors``), videos
and the report, fed inputs that could really break them: hand-crafted headers, zip bombs,
truncated and bit-flipped files, tampered JSON, corrupt videos, readers that never end, and
names built to inject HTML or Markdown. Hypothesis mutates valid files at random; only the
documented error may come out. Complements ``test_dataset.py``, ``test_vision.py`` and
``test_models_training.py`` (cases already there are not repeated).
"""

from __future__ import annotations

import ast
import copy
import hashlib
import io
import json
import re
import struct
import threading
import tracemalloc
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import markupsafe
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import evaluation.dataset as dataset_module
from estimators.vision import ArucoAngleEstimator, VideoReader, VideoReadWarning, VisionError
from evaluation import Dataset, DatasetError, Session, load_dataset, load_session
from evaluation.dataset import MAX_ARRAY_ELEMENTS, MAX_MANIFEST_DEPTH, MAX_SESSION_BYTES
from evaluation.report import _md, write_report

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("kinematics", "estimators", "models", "evaluation")
FUZZ = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def good_session(n: int = 20, seed: int = 0, name: str = "s") -> Session:
    rng = np.random.default_rng(seed)
    psi = np.cumsum(rng.normal(0, 0.01, n))
    return Session(
        t=np.arange(n) / 30.0,
        psi=psi,
        q_dhg=rng.uniform(0, 1, (n, 11)),
        q_arh=rng.uniform(0, 1, (n, 16)),
        psi_vis=psi + rng.normal(0, 0.002, n),
        object="cuboid",
        name=name,
    )


def npy_header(descr: Any, shape: tuple[int, ...]) -> bytes:
    """The bytes of an ``.npy`` v1.0 header, written by hand (no array behind it)."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": descr, "fortran_order": False, "shape": shape})
    return buf.getvalue()


def npy(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=False)
    return buf.getvalue()


def write_zip(path: Path, members: dict[str, bytes], method: int = zipfile.ZIP_STORED) -> Path:
    with zipfile.ZipFile(path, "w", method) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return path


GOOD_MEMBERS = {"t.npy": npy(np.arange(5) / 30.0), "psi.npy": npy(np.zeros(5))}


def assert_dataset_error(err: pytest.ExceptionInfo, path: Path, field: str | None = "any") -> None:
    assert type(err.value) is DatasetError
    assert err.value.file == str(path) and str(path) in str(err.value)
    if field != "any":
        assert err.value.field == field
        if field:
            assert f": {field}: " in str(err.value)


# == 1. datasets: .npz ==============================================================================
def test_a_zip_bomb_is_refused_before_it_is_inflated(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # a real bomb, scaled down: 3 members of 4 MB of zeros each deflate to a few kB; the limit is
    # lowered to 8 MB so the test stays small, the mechanism is the one at full scale
    zeros = npy_header("<f8", (500_000,)) + bytes(4_000_000)
    members = {**GOOD_MEMBERS, **{f"pad{i}.npy": zeros for i in range(3)}}
    path = write_zip(tmp_path / "bomb.npz", members, zipfile.ZIP_DEFLATED)
    assert path.stat().st_size < 100_000
    monkeypatch.setattr(dataset_module, "MAX_SESSION_BYTES", 8_000_000)
    tracemalloc.start()
    try:
        with pytest.raises(DatasetError, match=r"declare 12000\d+ bytes uncompressed, more than the 8000000") as err:
            Session.from_npz(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert_dataset_error(err, path, None)
    assert peak < 1_000_000  # nothing was inflated


def test_a_forged_zip_directory_declaring_gigabytes_is_refused(tmp_path: Path) -> None:
    # the full-size limit: the central directory claims 1.7 GB for one member (the local header
    # too); nothing is read, so the lie is caught on the directory alone
    path = write_zip(tmp_path / "forged.npz", {**GOOD_MEMBERS, "x.npy": npy(np.zeros(4))})
    data = bytearray(path.read_bytes())
    k = data.rfind(b"x.npy") - 46  # central directory header of x.npy (46 fixed bytes before its name)
    assert data[k : k + 4] == b"PK\x01\x02"
    struct.pack_into("<I", data, k + 24, 1_700_000_000)  # uncompressed size
    path.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match=f"more than the {MAX_SESSION_BYTES} allowed") as err:
        Session.from_npz(path)
    assert_dataset_error(err, path, None)


def test_a_header_larger_than_its_member_is_refused_before_allocating(tmp_path: Path) -> None:
    # 50 million float64 (400 MB) declared, 64 bytes behind it: refused on the sizes alone
    path = write_zip(tmp_path / "liar.npz", {**GOOD_MEMBERS, "t.npy": npy_header("<f8", (50_000_000,)) + bytes(64)})
    tracemalloc.start()
    try:
        with pytest.raises(DatasetError, match=r"400000000 bytes\) but the member holds 64 bytes") as err:
            Session.from_npz(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert_dataset_error(err, path, "t")
    assert peak < 10_000_000


@pytest.mark.parametrize(
    "member, words",
    [
        (npy_header("<U50000000", (5,)), "bytes of data, more than"),  # 5 elements of 200 MB each
        (npy_header("<f8", (-5,)), "negative dimension"),
        (npy_header("<f8", (10**5, 10**5)), f"more than the {MAX_ARRAY_ELEMENTS} allowed"),
        (npy(np.zeros(5)) + b"hidden payload", "data after the array"),
        (b"\x93NUMPY\x03\x00" + npy(np.zeros(5))[8:], "version"),
        (b"PK\x03\x04 not an npy", "cannot be read as an array"),
    ],
)
def test_bad_array_headers(tmp_path: Path, member: bytes, words: str) -> None:
    path = write_zip(tmp_path / "h.npz", {**GOOD_MEMBERS, "psi.npy": member})
    with pytest.raises(DatasetError, match=words) as err:
        Session.from_npz(path)
    assert_dataset_error(err, path, "psi")


def test_a_name_used_twice_in_the_archive_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "dup.npz"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zipfile warns about the duplicate it writes
        with zipfile.ZipFile(path, "w") as zf:
            zf.writestr("t.npy", GOOD_MEMBERS["t.npy"])
            zf.writestr("psi.npy", GOOD_MEMBERS["psi.npy"])
            zf.writestr("psi.npy", npy(np.ones(5)))  # the later copy would silently win
    with pytest.raises(DatasetError, match="twice") as err:
        Session.from_npz(path)
    assert_dataset_error(err, path, "psi")


def test_a_flipped_bit_in_stored_data_is_caught_by_the_crc(tmp_path: Path) -> None:
    path = tmp_path / "stored.npz"
    np.savez(path, t=np.arange(100) / 30.0, psi=np.linspace(0, 1, 100))  # ZIP_STORED: data as is
    data = bytearray(path.read_bytes())
    k = data.find(np.linspace(0, 1, 100)[50:51].tobytes())
    data[k] ^= 0x01  # psi[50] changes by one ulp: still a valid float, only the CRC can tell
    path.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match="CRC") as err:
        Session.from_npz(path)
    assert_dataset_error(err, path, "psi")


@pytest.mark.parametrize(
    "dtype, key",
    [
        ([("a", "<f8"), ("b", "<f8")], "psi"),  # a structured array
        ("S3", "psi"),
        ("m8[s]", "t"),
        ("c8", "q_arh"),
        ("V8", "psi_vis"),
    ],
)
def test_wrong_dtypes_not_covered_elsewhere(tmp_path: Path, dtype: Any, key: str) -> None:
    shape = (5, 16) if key == "q_arh" else (5,)
    arrays = {"t": np.arange(5) / 30.0, "psi": np.zeros(5), key: np.zeros(shape, dtype=dtype)}
    path = tmp_path / "d.npz"
    np.savez(path, **arrays)
    with pytest.raises(DatasetError, match="dtype") as err:
        Session.from_npz(path)
    assert_dataset_error(err, path, key)


PICKLE_REFUSED = "is a pickled (object) array; refused: sessions load without pickle"


def message_of(err: pytest.ExceptionInfo, path: Path) -> str:
    """The error's message without the file's path (pytest names ``tmp_path`` after the test, so
    a word of the test's name is in every path)."""
    text = str(err.value)
    assert text.startswith(f"{path}: ")
    return text.removeprefix(f"{path}: ")


def test_a_pickled_extra_array_is_refused_by_its_name(tmp_path: Path) -> None:
    path = tmp_path / "x.npz"
    np.savez(path, t=np.arange(3.0), psi=np.zeros(3), notes=np.array([{"run": "os.system"}], dtype=object))
    with pytest.raises(DatasetError) as err:
        Session.from_npz(path)
    assert_dataset_error(err, path, "notes")
    assert message_of(err, path) == f"notes: {PICKLE_REFUSED}"


def pickled_npy_whose_size_matches_its_header() -> bytes:
    """``np.save`` of an object array (pickled) whose pickle is exactly as long as the header's
    shape and dtype declare (8 bytes per element), so the check of the stored size passes it.

    The pickle's length grows by about 2 bytes per small integer and the declared size by 8, so
    some length n (and some padding string) makes them equal; found by trying, and checked.
    """
    for n in range(2, 200):
        for pad in range(8):
            a = np.array(["x" * pad] + list(range(n - 1)), dtype=object)  # (n,) object
            buf = io.BytesIO()
            np.save(buf, a, allow_pickle=True)
            data = buf.getvalue()
            fh = io.BytesIO(data)
            assert np.lib.format.read_magic(fh) == (1, 0)
            shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
            if dtype.hasobject and len(data) - fh.tell() == shape[0] * dtype.itemsize:
                return data
    raise AssertionError("no object array found whose pickle has the declared size")


def test_a_pickled_array_of_the_declared_size_is_refused_for_its_dtype(tmp_path: Path) -> None:
    # the stored size is what the header declares, so only the dtype can refuse it; let through,
    # it would be unpickled and kept in Session.extra (an unknown key)
    members = {**GOOD_MEMBERS, "notes.npy": pickled_npy_whose_size_matches_its_header()}
    path = write_zip(tmp_path / "x.npz", members)
    with pytest.raises(DatasetError) as err:
        Session.from_npz(path)
    assert_dataset_error(err, path, "notes")
    assert message_of(err, path) == f"notes: {PICKLE_REFUSED}"


UNPICKLED: list[str] = []


def _record(what: str) -> str:
    UNPICKLED.append(what)
    return what


class _Tracer:
    """Unpickling it calls ``_record``: a stand-in for the code a hostile pickle would run."""

    def __reduce__(self) -> tuple[Callable[[str], str], tuple[str]]:
        return _record, ("unpickled",)


def test_a_pickled_array_is_not_unpickled_even_past_the_header_check(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # the second line of defence: the header check is made to see 1-byte integers of exactly the
    # stored size, so only reading the data with allow_pickle=False stands between the file and
    # running its pickle
    a = np.array([_Tracer()], dtype=object)
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=True)
    members = {**GOOD_MEMBERS, "notes.npy": buf.getvalue()}
    path = write_zip(tmp_path / "x.npz", members)
    real = np.lib.format.read_array_header_1_0

    def blind(fh: Any, *args: Any, **kwargs: Any) -> tuple[tuple[int, ...], bool, np.dtype]:
        shape, fortran, dtype = real(fh, *args, **kwargs)
        if not dtype.hasobject:
            return shape, fortran, dtype
        return (len(buf.getvalue()) - fh.tell(),), fortran, np.dtype("u1")

    monkeypatch.setattr(np.lib.format, "read_array_header_1_0", blind)
    UNPICKLED.clear()
    with pytest.raises(DatasetError) as err:
        Session.from_npz(path)
    assert UNPICKLED == []  # nothing of the file ran
    assert_dataset_error(err, path, "notes")
    message = message_of(err, path)
    assert message.startswith("notes: cannot be read as an array") and "allow_pickle=False" in message


def valid_npz(compressed: bool) -> bytes:
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **good_session().arrays())
    return buf.getvalue()


VALID_NPZ = {True: valid_npz(True), False: valid_npz(False)}


def mutate(data: bytes, flips: list[tuple[float, int]], cut: float | None) -> bytes:
    b = bytearray(data)
    for where, bit in flips:
        b[min(int(where * len(b)), len(b) - 1)] ^= 1 << bit
    return bytes(b[: int(cut * len(b))] if cut is not None else b)


flips = st.lists(st.tuples(st.floats(0, 1), st.integers(0, 7)), min_size=0, max_size=6)
cuts = st.none() | st.floats(0, 1)


@FUZZ
@given(data=st.binary(max_size=2000))
def test_fuzz_random_bytes_as_npz(tmp_path: Path, data: bytes) -> None:
    path = tmp_path / "r.npz"
    path.write_bytes(data)
    with pytest.raises(DatasetError) as err:
        load_session(path)
    assert_dataset_error(err, path)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(compressed=st.booleans(), flips=flips, cut=cuts)
def test_fuzz_mutated_npz(tmp_path: Path, compressed: bool, flips: list, cut: float | None) -> None:
    """Bit flips and truncation of a valid session: read exactly as written, or a DatasetError."""
    path = tmp_path / "m.npz"
    path.write_bytes(mutate(VALID_NPZ[compressed], flips, cut))
    try:
        s = load_session(path)
    except DatasetError as exc:
        assert exc.file == str(path)
        return
    # accepted: then what was read is the session (a flip in zip metadata that does not matter)
    want = good_session()
    for key in ("t", "psi", "q_dhg", "q_arh", "psi_vis"):
        np.testing.assert_array_equal(getattr(s, key), getattr(want, key))


# == 1. datasets: dataset.json ======================================================================
def dataset_folder(tmp_path: Path, manifest: str | bytes, name: str = "ds") -> Path:
    folder = tmp_path / name
    folder.mkdir(exist_ok=True)
    good_session().to_npz(folder / "a.npz")
    f = folder / "dataset.json"
    (f.write_bytes if isinstance(manifest, bytes) else f.write_text)(manifest)
    return folder


@pytest.mark.parametrize(
    "manifest, field, words",
    [
        ("[" * 50_000 + "]" * 50_000, None, "nested deeper"),  # was a RecursionError
        ('{"fps": 30, "sessions": ["a.npz"], "meta": ' + '{"a": ' * 200 + "1" + "}" * 200 + "}", "meta", "nested"),
        ('{"fps": ' + "9" * 5000 + ', "sessions": ["a.npz"]}', None, "not valid JSON"),  # was a ValueError
        ('{"fps": 1' + "0" * 400 + ', "sessions": ["a.npz"]}', "fps", "positive number"),  # was an OverflowError
        ('{"fps": 1e400, "sessions": ["a.npz"]}', "fps", "positive number"),
        ('{"fps": NaN, "sessions": ["a.npz"]}', "fps", "positive number"),
        ('{"fps": true, "sessions": ["a.npz"]}', "fps", "positive number"),
        ('{"fps": [30], "sessions": ["a.npz"]}', "fps", "positive number"),
        ('{"fps": 30, "sessions": "a.npz"}', "sessions", "non-empty list"),
        ('{"fps": 30, "sessions": {"a": "a.npz"}}', "sessions", "non-empty list"),
        ('{"fps": 30, "sessions": [["a.npz"]]}', "sessions[0]", "file name"),
        ('{"fps": 30, "sessions": [{"file": 3}]}', "sessions[0]", "file name"),
        ('{"fps": 30, "sessions": ["a.npz"], "name": ["x"]}', "name", "string"),
        ('{"fps": 30, "sessions": ["a.npz"], "format": ["x"]}', "format", "is not"),
        ('{"fps": 30, "sessions": ["a\\u0000.npz"]}', "sessions[0]", "NUL"),  # was a ValueError
        ('"just a string"', None, "JSON object, not a str"),
        ("null", None, "JSON object"),
        (b'{"name": "caf\xe9", "fps": 30, "sessions": ["a.npz"]}', None, "not valid JSON"),  # Latin-1
        (b"\xef\xbb\xbf" + b'{"fps": 30, "sessions": ["a.npz"]}', None, "not valid JSON"),  # BOM
    ],
)
def test_bad_manifests(tmp_path: Path, manifest: str | bytes, field: str | None, words: str) -> None:
    folder = dataset_folder(tmp_path, manifest)
    with pytest.raises(DatasetError, match=words) as err:
        load_dataset(folder)
    assert_dataset_error(err, folder / "dataset.json", field)


def test_manifest_paths_that_cannot_be_resolved(tmp_path: Path) -> None:
    folder = dataset_folder(tmp_path, '{"fps": 30, "sessions": ["loop.npz"]}')
    (folder / "loop.npz").symlink_to("loop.npz")  # a link to itself (was a RuntimeError)
    with pytest.raises(DatasetError, match="cannot be resolved") as err:
        load_dataset(folder)
    assert_dataset_error(err, folder / "dataset.json", "sessions[0]")
    # a name too long for the file system (was an OSError)
    (folder / "dataset.json").write_text(json.dumps({"fps": 30, "sessions": ["a" * 5000 + ".npz"]}))
    with pytest.raises(DatasetError, match="missing"):
        load_dataset(folder)
    # a link to a file inside the folder is fine, one through a linked folder outside is not
    (tmp_path / "elsewhere").mkdir()
    good_session().to_npz(tmp_path / "elsewhere" / "b.npz")
    (folder / "sub").symlink_to(tmp_path / "elsewhere")
    (folder / "inner.npz").symlink_to("a.npz")
    (folder / "dataset.json").write_text(json.dumps({"fps": 30, "sessions": ["inner.npz"]}))
    assert len(load_dataset(folder)) == 1
    (folder / "dataset.json").write_text(json.dumps({"fps": 30, "sessions": ["sub/b.npz"]}))
    with pytest.raises(DatasetError, match="outside the dataset folder"):
        load_dataset(folder)


def test_dataset_in_memory_refuses_a_huge_integer_fps() -> None:
    with pytest.raises(DatasetError, match="fps: must be a positive number"):
        Dataset("d", 10**400, (good_session(),))  # was an OverflowError


json_leaf = st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=12)
json_value = st.recursive(
    json_leaf, lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=6), c, max_size=4), max_leaves=12
)
entry_file = st.sampled_from(
    [
        "a.npz",
        "./a.npz",
        "a.csv",
        "../a.npz",
        "/etc/passwd",
        "C:\\x.npz",
        "",
        ".",
        "a\x00.npz",
        "x" * 300,
        "sub/../../a",
    ]
) | st.text(max_size=10)
entry = entry_file | st.fixed_dictionaries({"file": entry_file | json_value}, optional={"delay_ms": json_value})
manifests = (
    st.fixed_dictionaries(
        {},
        optional={
            "format": st.just("teleop-intent-dataset/1") | json_value,
            "name": st.text(max_size=8) | json_value,
            "fps": st.floats(allow_nan=True, allow_infinity=True) | st.integers() | json_value,
            "sessions": st.lists(entry, max_size=3) | json_value,
            "meta": st.dictionaries(st.text(max_size=5), json_value, max_size=3) | json_value,
        },
    )
    | json_value
)


@FUZZ
@given(manifest=manifests)
def test_fuzz_random_manifests(tmp_path: Path, manifest: Any) -> None:
    folder = dataset_folder(tmp_path, json.dumps(manifest))
    try:
        ds = load_dataset(folder)
    except DatasetError as exc:
        assert str(folder) in exc.file
        return
    assert len(ds) >= 1 and all(isinstance(s, Session) for s in ds)


@FUZZ
@given(text=st.text(max_size=300) | st.binary(max_size=300))
def test_fuzz_random_manifest_text(tmp_path: Path, text: str | bytes) -> None:
    folder = dataset_folder(tmp_path, text)
    with pytest.raises(DatasetError):
        load_dataset(folder)


# == 1. datasets: CSV ===============================================================================
@pytest.mark.parametrize(
    "text, field, words",
    [
        ('t,psi\n0,"' + "1" * 200_000 + '"\n', None, "line 2 .* field limit"),  # was a csv.Error
        ("t,psi\n0," + "7" * 200_000 + "\n", None, "field limit"),
        (",psi\n0,0\n", None, "column 1 of the header has no name"),
        ("t;psi\n0;0\n", "t", "required but missing"),
        ("t,psi\n0,0,0,0\n1,1\n", None, "row 1 has 4 fields"),
        ("t,psi\n0\n", None, "row 1 has 1 fields"),
        ("t,psi\n0,0x1F\n", "psi", "not a number"),
        ("t,psi\n0,1j\n", "psi", "not a number"),
        ("t,psi\n0,0\n1e999,0\n", "t", "finite"),
        ("t,psi\n0,\x00\n", "psi", "not a number"),
        ("# only\n# comments\n", None, "no header row"),
        ('t,psi\n0,"unterminated\n1,1\n', "psi", "not a number"),
    ],
)
def test_bad_csv(tmp_path: Path, text: str, field: str | None, words: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(DatasetError, match=words) as err:
        Session.from_csv(path)
    assert_dataset_error(err, path, field)


def test_csv_with_a_byte_order_mark_reads_like_without(tmp_path: Path) -> None:
    good_session().to_csv(tmp_path / "a.csv")
    (tmp_path / "bom.csv").write_bytes(b"\xef\xbb\xbf" + (tmp_path / "a.csv").read_bytes())
    np.testing.assert_array_equal(load_session(tmp_path / "bom.csv").q_arh, load_session(tmp_path / "a.csv").q_arh)


def valid_csv() -> str:
    buf = io.StringIO()
    s = good_session(n=6)
    buf.write(",".join(s.csv_columns()) + "\n")
    table = np.concatenate([s.t[:, None], s.q_dhg, s.q_arh, s.psi[:, None], s.psi_vis[:, None]], axis=1)
    for row in table:
        buf.write(",".join(repr(float(v)) for v in row) + ",cuboid\n")
    return buf.getvalue()


VALID_CSV = valid_csv()


@FUZZ
@given(text=st.text(max_size=400))
def test_fuzz_random_text_as_csv(tmp_path: Path, text: str) -> None:
    path = tmp_path / "r.csv"
    path.write_text(text, encoding="utf-8")
    try:
        load_session(path)
    except DatasetError as exc:
        assert exc.file == str(path)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(flips=flips, cut=cuts, insert=st.lists(st.tuples(st.floats(0, 1), st.text(max_size=5)), max_size=3))
def test_fuzz_mutated_csv(tmp_path: Path, flips: list, cut: float | None, insert: list) -> None:
    text = VALID_CSV
    for where, piece in insert:
        k = int(where * len(text))
        text = text[:k] + piece + text[k:]
    path = tmp_path / "m.csv"
    path.write_bytes(mutate(text.encode("utf-8", "surrogatepass"), flips, cut))
    try:
        s = load_session(path)
    except DatasetError as exc:
        assert exc.file == str(path)
        return
    assert len(s) >= 1 and np.all(np.diff(s.t) > 0)


# == 2. checkpoints =================================================================================
@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> tuple[bytes, dict[str, Any], bytes]:
    """(weights bytes, JSON document, another save's weights) of a tiny fitted KinRegressor."""
    import torch

    from models import KinConfig, KinRegressor, TrainConfig, save_checkpoint

    torch.set_num_threads(1)
    fast = TrainConfig(epochs=2, batch_size=32, lr=1e-2, threads=1, progress=False)
    rng = np.random.default_rng(0)
    q = rng.uniform(-1, 1, (100, 16))
    folder = tmp_path_factory.mktemp("ckpt")
    save_checkpoint(KinRegressor(KinConfig((8,)), fast).fit(q, np.sin(q[:, 0])), folder / "k")
    save_checkpoint(KinRegressor(KinConfig((8,)), fast).fit(q, np.cos(q[:, 1])), folder / "other")
    doc = json.loads((folder / "k.json").read_text())
    return (folder / "k.safetensors").read_bytes(), doc, (folder / "other.safetensors").read_bytes()


def write_checkpoint(folder: Path, weights: bytes, doc: Any = None, text: str | None = None, sha: bool = False) -> Path:
    """Write ``k.safetensors`` and ``k.json``; ``sha``: record the SHA-256 of these weights (a
    forger who edits both files)."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "k.safetensors").write_bytes(weights)
    if sha:
        doc = copy.deepcopy(doc)
        doc["weights"]["sha256"] = hashlib.sha256(weights).hexdigest()
    (folder / "k.json").write_text(text if text is not None else json.dumps(doc))
    return folder / "k"


def load_fails(stem: Path, file: str, *words: str) -> str:
    from models import load_checkpoint

    with pytest.raises(ValueError) as err:
        load_checkpoint(stem)
    msg = str(err.value)
    assert type(err.value) is ValueError, f"{type(err.value).__name__}: {msg}"  # not a JSONDecodeError …
    assert str(stem.with_name(file)) in msg, msg
    for w in words:
        assert w in msg, msg
    return msg


def edited(doc: dict[str, Any], edit: Callable[[dict[str, Any]], None]) -> dict[str, Any]:
    doc = copy.deepcopy(doc)
    edit(doc)
    return doc


def setter(*keys: str, value: Any = None, drop: bool = False) -> Callable[[dict[str, Any]], None]:
    def edit(doc: dict[str, Any]) -> None:
        for k in keys[:-1]:
            doc = doc[k]
        doc.pop(keys[-1]) if drop else doc.__setitem__(keys[-1], value)

    return edit


@pytest.mark.parametrize(
    "edit, words",
    [
        (setter("params", drop=True), ["params: missing"]),  # was a KeyError
        (setter("scalers", drop=True), ["scalers: missing"]),  # was a KeyError
        (setter("weights", drop=True), ["weights: missing"]),
        (setter("params", value=[8]), ["params: must be an object"]),  # was a TypeError
        (setter("arch", value=["KinRegressor"]), ["arch: must be a string"]),  # was a TypeError
        (setter("scalers", value=[]), ["scalers: must be an object"]),  # was a TypeError
        (setter("weights", value="k.safetensors"), ["weights: must be an object"]),  # was an AttributeError
        (setter("name", value={"html": 1}), ["name: must be a string"]),
        (setter("train_config", value={"epochs": 2, "run": "rm -rf"}), ["train_config", "run"]),  # was a TypeError
        (setter("train_config", value=[2]), ["train_config: must be an object"]),
        (setter("params", "config", "hidden", value="abc"), ["params", "KinRegressor"]),
        (setter("params", "config", "hidden", value=[8.7]), ["params.config.hidden", "8.7"]),  # was accepted as 8
        (setter("params", "config", "hidden", value=[10**40]), ["params", "KinRegressor"]),  # was a TypeError
        (setter("params", "config", "depth", value=3), ["params", "depth"]),
        (setter("scalers", "x", "min", drop=True), ["scalers.x.min"]),  # was a KeyError
        (setter("scalers", "x", "min", value=["0"] * 16), ["scalers.x.min", "numbers"]),
        (setter("scalers", "x", "min", value=[[0.0]] * 16), ["scalers.x.min", "numbers"]),  # was accepted
        (setter("scalers", "x", "min", value=[0.0] * 3), ["scalers.x", "3 values"]),  # was accepted
        (setter("scalers", "x", "scale", value=[0.0] * 16), ["scalers.x.scale", "> 0"]),  # was accepted
        (setter("scalers", "x", "scale", value=[10**400] * 16), ["scalers.x.scale", "too large"]),
        (setter("scalers", "x", "allow_constant", value="yes"), ["scalers.x.allow_constant"]),
        (setter("scalers", "y", value=None), ["scalers.y"]),
    ],
)
def test_tampered_checkpoint_json(tmp_path: Path, checkpoint, edit, words: list[str]) -> None:
    weights, doc, _other = checkpoint
    load_fails(write_checkpoint(tmp_path, weights, edited(doc, edit)), "k.json", *words)


@pytest.mark.parametrize(
    "text, words",
    [
        ("[1, 2, 3]", ["not a teleop-intent-checkpoint/1 checkpoint", "list"]),
        ("{", ["not a JSON checkpoint"]),  # a JSONDecodeError, re-raised as a plain ValueError
        ("[" * 100_000 + "]" * 100_000, ["nested too deeply"]),  # was a RecursionError
        ('{"format": ' + "9" * 5000 + "}", ["not a JSON checkpoint"]),
        ('{"format": "teleop-intent-checkpoint/1"}', ["arch: missing"]),
    ],
)
def test_checkpoint_json_that_is_not_a_description(tmp_path: Path, checkpoint, text: str, words: list[str]) -> None:
    weights, _doc, _other = checkpoint
    load_fails(write_checkpoint(tmp_path, weights, text=text), "k.json", *words)


def test_a_huge_network_in_the_json_allocates_nothing(tmp_path: Path, checkpoint) -> None:
    # 10^6 x 10^6 hidden units: 4 TB of float32 if built; compared on torch's meta device instead
    weights, doc, _other = checkpoint
    stem = write_checkpoint(tmp_path, weights, edited(doc, setter("params", "config", "hidden", value=[10**6] * 2)))
    load_fails(stem, "k.safetensors", "do not fit a KinRegressor", "shape mismatches")


@pytest.mark.parametrize(
    "cut", [lambda w: w[: len(w) // 2], lambda w: w[:20], lambda w: w[:4], lambda w: b"", lambda w: w + b"\0"]
)
def test_truncated_weights(tmp_path: Path, checkpoint, cut) -> None:
    weights, doc, _other = checkpoint
    load_fails(write_checkpoint(tmp_path, cut(weights), doc), "k.safetensors", "SHA-256")
    # and with the JSON forged to match: the safetensors reader's own error, re-raised naming the file
    if cut(weights) != weights + b"\0":
        load_fails(write_checkpoint(tmp_path, cut(weights), doc, sha=True), "k.safetensors", "safetensors")


def safetensors_bytes(header: dict[str, Any], data: bytes = b"") -> bytes:
    h = json.dumps(header).encode()
    return struct.pack("<Q", len(h)) + h + data


def test_forged_weights_with_a_matching_hash(tmp_path: Path, checkpoint) -> None:
    import torch
    from safetensors.torch import load, save

    weights, doc, other = checkpoint
    # a header declaring a 40 GB tensor with nothing behind it (was a raw SafetensorError)
    huge = {"hidden.0.weight": {"dtype": "F32", "shape": [100_000, 100_000], "data_offsets": [0, 40_000_000_000]}}
    load_fails(write_checkpoint(tmp_path, safetensors_bytes(huge), doc, sha=True), "k.safetensors", "safetensors")
    # a header length of 10^15 bytes
    w = struct.pack("<Q", 10**15) + b"{}"
    load_fails(write_checkpoint(tmp_path, w, doc, sha=True), "k.safetensors", "header too large")
    # a flipped bit in the header's JSON
    b = bytearray(weights)
    b[20] ^= 0x01
    load_fails(write_checkpoint(tmp_path, bytes(b), doc, sha=True), "k.safetensors", "safetensors")
    # the right names and shapes but NaN, float64 or int32 (was accepted: NaN predictions)
    state = load(weights)
    for change, words in [
        (lambda v: v.fill_(float("nan")), "NaN or inf"),
        (lambda v: v.to(torch.float64), "dtype torch.float64"),
        (lambda v: v.to(torch.int32), "dtype torch.int32"),
    ]:
        bad = {k: change(v.clone()) if k == "out.bias" else v for k, v in state.items()}
        load_fails(write_checkpoint(tmp_path, save(bad), doc, sha=True), "k.safetensors", "out.bias", words)
    # no tensors at all, and the weights of another save under this JSON
    empty = safetensors_bytes({"__metadata__": {"format": "teleop-intent-checkpoint/1"}})
    load_fails(write_checkpoint(tmp_path, empty, doc, sha=True), "k.safetensors", "missing ['hidden.0.bias'")
    load_fails(write_checkpoint(tmp_path, other, doc), "k.safetensors", "SHA-256")


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(flips=flips.filter(bool), cut=cuts, forge=st.booleans())
def test_fuzz_mutated_weights(tmp_path: Path, checkpoint, flips: list, cut: float | None, forge: bool) -> None:
    from models import load_checkpoint

    weights, doc, _other = checkpoint
    w = mutate(weights, flips, cut)
    stem = write_checkpoint(tmp_path, w, doc, sha=forge)
    try:
        load_checkpoint(stem)
    except ValueError as exc:
        assert type(exc) is ValueError and str(stem.with_name("k.safetensors")) in str(exc)
        return
    assert forge or w == weights  # only a forger's matching hash lets altered weights through


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(flips=flips.filter(bool), cut=cuts)
def test_fuzz_mutated_checkpoint_json(tmp_path: Path, checkpoint, flips: list, cut: float | None) -> None:
    from models import load_checkpoint

    weights, doc, _other = checkpoint
    text = mutate(json.dumps(doc, indent=1).encode(), flips, cut)
    stem = write_checkpoint(tmp_path, weights, text="")
    (tmp_path / "k.json").write_bytes(text)
    try:
        load_checkpoint(stem)
    except ValueError as exc:
        assert type(exc) is ValueError
        assert str(tmp_path / "k.json") in str(exc) or str(tmp_path / "k.safetensors") in str(exc)


# == 2. nothing executable in the packages' sources =================================================
def _dotted(node: ast.AST) -> str:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return f"{_dotted(node.value)}.{node.attr}"
    return ""


def _is_true(node: ast.AST | None) -> bool:
    return isinstance(node, ast.Constant) and node.value is True


def unsafe_calls(source: str, filename: str) -> list[str]:
    """``filename:line: what`` for every use of code execution or unpickling in ``source``.

    Read from the syntax tree, so comments, docstrings and strings that mention these names do
    not count, and a method that merely shares a name (``net.eval()``) is not ``eval``.
    """
    found = []
    for node in ast.walk(ast.parse(source, filename)):
        what = ""
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            names = [a.name for a in node.names] + ([node.module] if isinstance(node, ast.ImportFrom) else [])
            bad = [n for n in names if n and n.split(".")[0] in ("pickle", "cPickle", "dill", "cloudpickle", "shelve")]
            what = f"imports {bad[0]}" if bad else ""
        elif isinstance(node, (ast.Name, ast.Attribute)) and (
            getattr(node, "id", None) == "pickle" or getattr(node, "attr", None) in ("pickle",)
        ):
            what = "uses pickle"
        elif isinstance(node, ast.Call):
            name = _dotted(node.func)
            kw = {k.arg: k.value for k in node.keywords}
            if name in ("eval", "exec", "__import__", "builtins.eval", "builtins.exec", "builtins.__import__"):
                what = f"calls {name}()"
            elif (
                name.split(".")[-1] == "load" and name.split(".")[0] == "torch" and not _is_true(kw.get("weights_only"))
            ):
                what = f"calls {name}() without weights_only=True"
            elif name in ("yaml.load", "yaml.unsafe_load", "yaml.full_load", "yaml.load_all"):
                what = f"calls {name}() (use yaml.safe_load)"
            elif "allow_pickle" in kw and not (
                isinstance(kw["allow_pickle"], ast.Constant) and not kw["allow_pickle"].value
            ):
                what = f"calls {name}() with allow_pickle not False"
            elif _is_true(kw.get("shell")):
                what = f"calls {name}() with shell=True"
        if what:
            found.append(f"{filename}:{node.lineno}: {what}")
    return sorted(set(found))


def test_the_scanner_sees_code_and_not_words() -> None:
    source = '''
"""eval(x), exec(y), pickle, torch.load(f), allow_pickle=True, yaml.load(s), shell=True, __import__(m)"""
# eval(x) exec(y) import pickle torch.load(f) yaml.load(s) subprocess.run(c, shell=True)
import pickle as p
import torch, numpy as np, subprocess, yaml
net.eval()                                   # a method called eval: fine
s = "eval( exec( __import__("                # a string: fine
eval("1 + 1")
exec("x = 1")
m = __import__("os")
torch.load("w.pt")
torch.load("w.pt", weights_only=False)
torch.load("w.pt", weights_only=True)        # fine
np.load("a.npz", allow_pickle=True)
np.load("a.npz", allow_pickle=False)         # fine
yaml.load(s)
yaml.safe_load(s)                            # fine
subprocess.run("ls", shell=True)
subprocess.run(["ls"], shell=False)          # fine
'''
    hits = unsafe_calls(source, "x.py")
    assert sorted(h.split(": ", 1)[1] for h in hits) == sorted(
        [
            "imports pickle",
            "calls eval()",
            "calls exec()",
            "calls __import__()",
            "calls torch.load() without weights_only=True",
            "calls torch.load() without weights_only=True",
            "calls np.load() with allow_pickle not False",
            "calls yaml.load() (use yaml.safe_load)",
            "calls subprocess.run() with shell=True",
        ]
    )
    lines = source.splitlines()
    for h in hits:  # each names the line of code, never a comment, string or "fine" line
        line = lines[int(h.split(":")[1]) - 1]
        assert not line.startswith(("#", '"""', "s = ")) and "fine" not in line, h


def test_package_sources_execute_nothing_untrusted() -> None:
    files = sorted(f for pkg in PACKAGES for f in (ROOT / pkg).rglob("*.py"))
    assert len(files) > 20, files
    found = [hit for f in files for hit in unsafe_calls(f.read_text(encoding="utf-8"), str(f.relative_to(ROOT)))]
    assert not found, "unsafe calls:\n" + "\n".join(found)


# == 3. videos ======================================================================================
DICT = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)


def marker_frame(deg: float, seed: int, shape: tuple[int, int] = (240, 320)) -> np.ndarray:
    """A grey frame with marker 1 (DICT_4X4_50, 80 px) at the centre, turned by ``deg``."""
    img = np.full(shape, 110, np.uint8)
    m = cv2.copyMakeBorder(cv2.aruco.generateImageMarker(DICT, 1, 80), 16, 16, 16, 16, cv2.BORDER_CONSTANT, value=255)
    y0, x0 = shape[0] // 2 - m.shape[0] // 2, shape[1] // 2 - m.shape[1] // 2
    img[y0 : y0 + m.shape[0], x0 : x0 + m.shape[1]] = m
    rot = cv2.getRotationMatrix2D((shape[1] / 2, shape[0] / 2), deg, 1.0)
    img = cv2.warpAffine(img, rot, (shape[1], shape[0]), borderValue=110)
    noise = np.random.default_rng(seed).normal(0, 2, shape)
    return np.clip(img + noise, 0, 255).astype(np.uint8)


N_FRAMES = 30


@pytest.fixture(scope="module")
def videos(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("videos")
    frames = [marker_frame(3.0 * k, k) for k in range(N_FRAMES)]
    out = {}
    for ext, fourcc in ((".avi", "MJPG"), (".mp4", "mp4v")):
        path = folder / f"good{ext}"
        vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 30.0, (320, 240), isColor=False)
        assert vw.isOpened(), f"this OpenCV cannot write {fourcc}"
        for f in frames:
            vw.write(f)
        vw.release()
        out[ext] = path
    return out


def within(seconds: float, fn: Callable[[], Any]) -> tuple[Any, list[warnings.WarningMessage]]:
    """``fn()`` and the warnings it gave, or a test failure if it runs longer than ``seconds``
    (run in a daemon thread: a reader that hangs fails the test instead of blocking it)."""
    box: dict[str, Any] = {}

    def run() -> None:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                box["result"] = fn()
            except BaseException as exc:  # handed to the test's thread
                box["error"] = exc
            box["warnings"] = list(caught)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    th.join(seconds)
    assert not th.is_alive(), f"still running after {seconds} s: a reader loop that never ends"
    if "error" in box:
        raise box["error"]
    return box["result"], box["warnings"]


def check_scan(path: Path, full: np.ndarray, intact: int) -> str:
    """Scan a damaged copy of a good video: an error naming it, all frames, or the frames read
    so far with a warning saying how many (the first ``intact`` of them equal to the good
    video's). Returns which."""
    est = ArucoAngleEstimator(object_id=1)
    try:
        r, caught = within(30, lambda: est.scan_video(path))
    except VisionError as exc:
        assert type(exc) is VisionError and str(path) in str(exc)
        return "error"
    ours = [w for w in caught if issubclass(w.category, VideoReadWarning)]
    n = len(r.psi)
    assert 0 < n <= N_FRAMES and len(r.t) == n
    if n < N_FRAMES:  # frames were lost: never silently
        assert len(ours) == 1, [str(w.message) for w in caught]
        msg = str(ours[0].message)
        assert str(path) in msg and f"read {n} frames" in msg and "ended early or is damaged" in msg
        assert r.problem is not None and f"read {n} frames" in r.problem
        # the frames kept are right, but for the last one, which a cut may have left incomplete
        k = min(n - 1, intact)
        np.testing.assert_allclose(r.psi[:k], full[:k], atol=0.02)
        return "partial"
    assert not ours and r.problem is None
    return "full"


@pytest.mark.parametrize("ext", [".avi", ".mp4"])
def test_truncated_and_overwritten_videos(videos: dict[str, Path], tmp_path: Path, ext: str) -> None:
    good = videos[ext]
    full = ArucoAngleEstimator(object_id=1).scan_video(good).psi
    assert len(full) == N_FRAMES and np.isfinite(full).all()
    data = good.read_bytes()
    outcomes = []
    for k, frac in enumerate((0.002, 0.1, 0.3, 0.5, 0.7, 0.9, 0.97)):
        path = tmp_path / f"cut{k}{ext}"
        path.write_bytes(data[: int(frac * len(data))])
        outcomes.append(check_scan(path, full, N_FRAMES))
    for k, frac in enumerate((0.3, 0.6)):
        b = bytearray(data)
        at = int(frac * len(b))
        b[at : at + 3000] = np.random.default_rng(k).bytes(3000)
        path = tmp_path / f"mid{k}{ext}"
        path.write_bytes(bytes(b))
        outcomes.append(check_scan(path, full, 1))
    # AVI keeps the frames before the cut; an MP4 cut anywhere has lost its index (an error),
    # one overwritten in the middle stops at the damage
    assert "partial" in outcomes, outcomes
    assert outcomes[0] == "error"


@pytest.mark.parametrize("ext", [".avi", ".mp4", ".mkv"])
def test_random_bytes_and_empty_files_named_as_videos(tmp_path: Path, ext: str) -> None:
    est = ArucoAngleEstimator(object_id=1)
    for k, data in enumerate((b"", np.random.default_rng(0).bytes(100_000), b"RIFF\x00\x00\x00\x00AVI LIST" * 10)):
        path = tmp_path / f"v{k}{ext}"
        path.write_bytes(data)
        with pytest.raises(VisionError, match="cannot open this as a video") as err:
            within(30, lambda p=path: est.scan_video(p))
        assert str(path) in str(err.value)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    flips=st.lists(st.tuples(st.floats(0.05, 0.99), st.integers(0, 7)), min_size=1, max_size=20),
    cut=st.none() | st.floats(0.05, 1.0),
)
def test_fuzz_damaged_avi(videos: dict[str, Path], tmp_path: Path, flips: list, cut: float | None) -> None:
    """Flips and cuts in the frames (the header, which declares 30 frames, left intact): no
    hang, no error but a VisionError, and frames are lost exactly when a warning says so."""
    good = videos[".avi"]
    path = tmp_path / "fuzz.avi"
    path.write_bytes(mutate(good.read_bytes(), flips, cut))
    est = ArucoAngleEstimator(object_id=1)
    try:
        r, caught = within(30, lambda: est.scan_video(path))
    except VisionError as exc:
        assert str(path) in str(exc)
        return
    ours = [str(w.message) for w in caught if issubclass(w.category, VideoReadWarning)]
    assert (len(r.psi) < N_FRAMES) == bool(ours)
    assert all(f"read {len(r.psi)} frame" in m for m in ours)


class FakeCapture:
    """A stand-in for ``cv2.VideoCapture`` that serves ``frames(k)`` for frame k (None: a read
    that fails, an exception: raised) and declares ``count`` frames."""

    def __init__(self, frames: Callable[[int], Any], count: float = 0.0) -> None:
        self.frames, self.count, self.k, self.released = frames, count, 0, False

    def __call__(self, _path: str) -> FakeCapture:
        return self

    def isOpened(self) -> bool:  # OpenCV's name
        return True

    def get(self, prop: int) -> float:
        return {cv2.CAP_PROP_FPS: 30.0, cv2.CAP_PROP_FRAME_COUNT: self.count}.get(prop, self.k * 1000 / 30.0)

    def read(self) -> tuple[bool, Any]:
        f = self.frames(self.k)
        if isinstance(f, BaseException):
            raise f
        self.k += 1
        return (f is not None), f

    def release(self) -> None:
        self.released = True


FRAME = marker_frame(10.0, 0)


@pytest.mark.parametrize(
    "frames, count, n, words",
    [
        (lambda k: FRAME, 0.0, 50, "stopped at max_frames = 50"),  # a reader that never ends
        (lambda k: FRAME if k < 5 else FRAME.astype(np.uint16), 30.0, 5, "frame 5 has dtype uint16"),
        (lambda k: FRAME if k < 7 else FRAME[:100], 30.0, 7, "frame 7 is 320x100 px"),
        (lambda k: FRAME if k < 4 else np.zeros((240, 320, 2), np.uint8), 30.0, 4, "has shape (240, 320, 2)"),
        (lambda k: FRAME if k < 3 else cv2.error("decoder exploded"), 30.0, 3, "OpenCV failed on frame 3"),
        (lambda k: FRAME if k < 6 else None, 30.0, 6, "of the 30 the file declares"),
        (lambda k: FRAME if k < 2 else "not an image", 30.0, 2, "is not an image"),
    ],
)
def test_readers_that_misbehave(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, frames, count, n, words) -> None:
    path = tmp_path / "fake.avi"
    path.write_bytes(b"x")
    cap = FakeCapture(frames, count)
    monkeypatch.setattr(cv2, "VideoCapture", cap)
    r, caught = within(30, lambda: ArucoAngleEstimator(object_id=1).scan_video(path, max_frames=50))
    assert len(r.psi) == n and np.isfinite(r.psi).all()
    (w,) = [w for w in caught if issubclass(w.category, VideoReadWarning)]
    assert words in str(w.message) and f"read {n} frames" in str(w.message) and str(path) in str(w.message)
    assert cap.released


def test_a_reader_that_fails_forever_gives_a_clear_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "fake.mp4"
    path.write_bytes(b"x")
    monkeypatch.setattr(cv2, "VideoCapture", FakeCapture(lambda k: None, count=100.0))
    with pytest.raises(VisionError, match=r"no frame that OpenCV can decode \(read 0 frames, then frame 0") as err:
        within(30, lambda: ArucoAngleEstimator(object_id=1).scan_video(path))
    assert str(path) in str(err.value)
    reader = VideoReader(path)
    assert list(reader) == [] and reader.problem is not None  # no warning without frames: the caller raises


def test_video_reader_refuses_a_bad_max_frames(videos: dict[str, Path]) -> None:
    with pytest.raises(ValueError, match="max_frames"):
        VideoReader(videos[".avi"], max_frames=0)


# == 4. report: names from a dataset are escaped ====================================================
XSS = "<script>alert(1)</script>"
ATTR = '"><img src=x onerror=alert(1)>'
JINJA = "{{ 7*7 }}{% if 1 %}x{% endif %}"
MD = "a|b `c` *d* _e_ [x](javascript:alert(1)) ![i](http://e/i.png) <!-- &amp; \\ #h\n# Heading\r\n| x |"
TEX = "$\\frac$"  # a malformed matplotlib mathtext: stopped the report before (ParseFatalException)


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, str]:
    """(index.html, report.md) of a cheap real run whose dataset is all payloads."""
    from evaluation.runner import RunConfig, run_benchmark

    rng = np.random.default_rng(0)

    def session(name: str, obj: str) -> Session:
        n = 600
        psi = np.convolve(np.repeat(rng.uniform(-0.8, 0.8, n // 60 + 1), 60)[:n], np.ones(15) / 15, mode="same")
        return Session(
            t=np.arange(n) / 30.0,
            psi=psi,
            psi_vis=psi + rng.normal(0, 0.01, n),
            object=obj,
            name=name,
            meta={"delay_ms": 90.0, "note": XSS},
        )

    ds = Dataset(XSS, 30.0, (session(JINJA, ATTR), session(TEX, MD)), meta={"operator": ATTR, "rig": MD})
    # the figures show a test session: TEX in its name reaches matplotlib's title
    test = Dataset(MD, 30.0, (session(TEX, ATTR), session(XSS, MD)))
    cfg = RunConfig(
        models=("Persistence", "KalmanCV"), preset="quick", lookaheads=(1,), bootstrap_reps=50, timing_steps=20
    )
    res = run_benchmark(ds, cfg, test_dataset=test)
    out = write_report(res, tmp_path_factory.mktemp("rep") / "report")
    # bytes decoded as they are: read_text would turn a name's "\r\n" into "\n"
    return (out / "index.html").read_bytes().decode("utf-8"), (out / "report.md").read_bytes().decode("utf-8")


@pytest.mark.parametrize("payload", [XSS, ATTR, JINJA, MD])
def test_html_report_escapes_names(report: tuple[str, str], payload: str) -> None:
    html, _md_text = report
    escaped = str(markupsafe.escape(payload))
    assert escaped in html
    if escaped != payload:
        assert payload not in html
    assert "<script" not in html.lower() and "<!--" not in html
    assert html.count("<img") == html.count("<figure><img alt=")  # only the report's own figures


def test_html_report_shows_template_syntax_in_names_as_text(report: tuple[str, str]) -> None:
    html, _ = report
    # the session names reach the page (in the reasons a stream was skipped) as written: a name
    # is data, never rendered as a template, and "$" did not stop the figures
    assert "{{ 7*7 }}{% if 1 %}x{% endif %}" in html and "$\\frac$" in html


def test_markdown_report_escapes_names(report: tuple[str, str]) -> None:
    _, md = report
    for raw in ("<script", "<img", "<!--", "`c`", "*d*", "_e_", "\n# Heading", "\r"):
        assert raw not in md, raw
    assert not re.search(r"(?<!\\)\]\(javascript", md)  # no link: its "]" is escaped
    assert "![i]" not in md  # no image: its "[" is escaped
    assert _md(XSS) in md and _md(ATTR) in md and _md(MD) in md
    # tables keep their columns: a name's "|" is escaped, its line breaks are spaces
    lines = md.splitlines()
    for k, line in enumerate(lines):
        if line.startswith("|---"):
            width = line.count("|")
            body = []
            for row in lines[k + 1 :]:
                if not row.startswith("|"):
                    break
                body.append(row)
            assert all(len(re.findall(r"(?<!\\)\|", row)) == width for row in body), body
    headings = [ln for ln in lines if ln.startswith("#")]
    assert all(h.startswith(("# teleop-intent report", "## ")) for h in headings), headings


@pytest.mark.parametrize(
    "text, expected",
    [
        ("plain name", "plain name"),
        ("a|b", "a\\|b"),
        ("<b>&", "&lt;b&gt;&amp;"),
        ("`x`", "\\`x\\`"),
        ("line\nbreak\r\nand\u2028more", "line break and more"),
        ("[l](javascript:x)", "\\[l\\](javascript:x)"),
        ("*_#\\", "\\*\\_\\#\\\\"),
        (3.5, "3.5"),
    ],
)
def test_md_escape(text: Any, expected: str) -> None:
    assert _md(text) == expected


def test_limits_leave_room_for_a_full_size_session() -> None:
    n = MAX_ARRAY_ELEMENTS // 16  # frames of a session whose q_arh is the largest array allowed
    assert (16 + 11 + 3) * n * 8 <= MAX_SESSION_BYTES  # q_arh, q_dhg, t, psi, psi_vis
    assert MAX_MANIFEST_DEPTH >= 16  # a manifest needs 4 levels; metadata may nest a few more
