"""Helpers with one home that several packages share: the atomic writes and the config ↔ JSON
conversion (``estimators.saving``), the preset names the command line offers without torch
(``evaluation.presets``) and the machine description of a timing (``evaluation.timing``)."""

from __future__ import annotations

import enum
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from estimators import saving
from estimators.saving import atomic_file, atomic_folder, atomic_write, config_from_dict, config_to_dict


# -- atomic writes -----------------------------------------------------------------------------
def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def test_an_atomic_file_replaces_the_old_one_only_when_the_block_succeeds(tmp_path: Path) -> None:
    out = tmp_path / "sub" / "a.json"
    atomic_write(out, lambda tmp: tmp.write_text("old"))
    assert out.read_text() == "old"
    with pytest.raises(RuntimeError, match="half"):
        with atomic_file(out) as tmp:
            assert tmp.parent == out.parent  # beside it: the rename stays on one file system
            tmp.write_text("half of the n")
            raise RuntimeError("half written")
    assert out.read_text() == "old" and _leftovers(out.parent) == []
    with atomic_file(out) as tmp:
        tmp.write_text("new")
    assert out.read_text() == "new" and _leftovers(out.parent) == []


def test_an_atomic_file_whose_rename_fails_leaves_no_temporary_file(tmp_path: Path, monkeypatch) -> None:
    out = tmp_path / "a.json"
    out.write_text("old")

    def refuse(src, dst):
        raise PermissionError(f"cannot replace {dst}")

    monkeypatch.setattr(os, "replace", refuse)
    with pytest.raises(PermissionError):
        atomic_write(out, lambda tmp: tmp.write_text("new"))
    assert out.read_text() == "old" and _leftovers(tmp_path) == []


def test_an_atomic_folder_replaces_the_old_one_only_when_the_block_succeeds(tmp_path: Path) -> None:
    out = tmp_path / "report"
    with atomic_folder(out) as tmp:
        (tmp / "index.html").write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_folder(out) as tmp:
            (tmp / "index.html").write_text("new")
            raise RuntimeError("interrupted")
    assert [p.name for p in out.iterdir()] == ["index.html"] and (out / "index.html").read_text() == "old"
    with atomic_folder(out) as tmp:
        (tmp / "results.json").write_text("{}")
    assert [p.name for p in out.iterdir()] == ["results.json"]
    assert _leftovers(tmp_path) == []


def test_an_atomic_folder_whose_last_rename_fails_puts_the_old_folder_back(tmp_path: Path, monkeypatch) -> None:
    out = tmp_path / "report"
    out.mkdir()
    (out / "index.html").write_text("old")
    rename = Path.rename

    def fail_onto_out(self: Path, target):
        if Path(target) == out and self.name.endswith(".tmp"):
            raise OSError("the disk went away")
        return rename(self, target)

    monkeypatch.setattr(Path, "rename", fail_onto_out)
    with pytest.raises(OSError, match="disk"):
        with atomic_folder(out) as tmp:
            (tmp / "index.html").write_text("new")
    assert (out / "index.html").read_text() == "old" and _leftovers(tmp_path) == []


def test_the_evaluation_writes_are_the_same_implementation(tmp_path: Path) -> None:
    from evaluation import _io

    with _io.atomic_file(tmp_path / "a.csv") as tmp:
        tmp.write_text("x")
    with pytest.raises(ValueError):
        with _io.atomic_folder(tmp_path / "ds") as tmp:
            raise ValueError
    assert [p.name for p in tmp_path.iterdir()] == ["a.csv"]


# -- configs as JSON ---------------------------------------------------------------------------
class Colour(str, enum.Enum):
    RED = "red"
    BLUE = "blue"


@dataclass(frozen=True)
class Part:
    colour: Colour = Colour.RED
    size: tuple[float, float] = (1.0, 2.0)

    def __post_init__(self) -> None:
        if not isinstance(self.colour, Colour):
            raise ValueError(f"Part.colour must be one of {[c.value for c in Colour]}, got {self.colour!r}")


@dataclass(frozen=True)
class Whole:
    name: str = "w"
    gain: float = 0.1
    limit: float | None = None
    main: Part = field(default_factory=Part)
    parts: tuple[Part, ...] = (Part(), Part(Colour.BLUE, (3.0, 4.0)))
    rows: tuple[tuple[float, ...], ...] = ((1.0,), (2.0, 3.0))
    added: int = 7  # a field added after files were written without it


def test_a_config_round_trips_through_json_with_nested_parts_enums_and_tuples() -> None:
    cfg = Whole(limit=np.float64(0.5), gain=1 / 3)  # type: ignore[arg-type]
    d = config_to_dict(cfg)
    assert d["main"] == {"colour": "red", "size": [1.0, 2.0]} and type(d["limit"]) is float
    text = json.dumps(d)
    back = config_from_dict(Whole, json.loads(text))
    assert back == cfg and back.gain == 1 / 3  # the same double
    assert type(back.parts) is tuple and type(back.parts[1]) is Part and back.parts[1].colour is Colour.BLUE
    assert type(back.rows[1]) is tuple
    assert json.dumps(config_to_dict(back)) == text


def test_a_config_file_without_a_later_field_takes_its_default_and_an_unknown_field_is_refused() -> None:
    d = config_to_dict(Whole(added=9))
    del d["added"]
    assert config_from_dict(Whole, d).added == 7
    with pytest.raises(ValueError, match=r"Whole: unknown field\(s\) \['colour'\]; its fields are \['added'"):
        config_from_dict(Whole, {**d, "colour": "red"})
    with pytest.raises(ValueError, match=r"Part: unknown field\(s\) \['shape'\]"):
        config_from_dict(Whole, {**d, "main": {"shape": "round"}})


def test_a_bad_value_is_refused_by_the_config_class_itself() -> None:
    with pytest.raises(ValueError, match=r"Part.colour must be one of \['red', 'blue'\], got 'green'"):
        config_from_dict(Part, {"colour": "green"})


def test_every_config_of_the_project_goes_through_the_one_conversion() -> None:
    import evaluation.synthetic as synthetic
    import models.encoder
    import models.kin
    import models.mapping
    from models.training import Device, LRSchedule, TrainConfig

    for module in (synthetic, models.encoder, models.kin, models.mapping):
        assert module.config_to_dict is config_to_dict and module.config_from_dict is config_from_dict
    assert saving.config_to_dict is config_to_dict
    train = TrainConfig(max_steps=40, lr_schedule=LRSchedule.COSINE, device=Device.CPU)
    assert train.to_dict() == config_to_dict(train) and train.to_dict()["lr_schedule"] == "cosine"
    assert TrainConfig.from_dict(json.loads(json.dumps(train.to_dict()))) == train
    with pytest.raises(ValueError, match=r"TrainConfig: unknown field\(s\) \['momentum'\]"):
        TrainConfig.from_dict({**train.to_dict(), "momentum": 0.9})


# -- presets and machines ----------------------------------------------------------------------
def test_the_preset_names_are_the_enums_values_and_what_the_command_line_and_runner_take(capsys) -> None:
    from evaluation.cli import build_parser
    from evaluation.presets import PRESET_NAMES
    from evaluation.runner import RunConfig
    from models.presets import Preset

    assert PRESET_NAMES == tuple(p.value for p in Preset)
    parser = build_parser()
    for name in PRESET_NAMES:
        assert parser.parse_args(["run", "--preset", name]).preset == name
        assert RunConfig(preset=name).preset == name
    with pytest.raises(SystemExit):
        parser.parse_args(["run", "--preset", "fast"])
    assert "--preset {quick,standard,paper}" in capsys.readouterr().err  # the usage line
    with pytest.raises(ValueError, match="is not one of quick, standard, paper"):
        RunConfig(preset="fast")


def test_the_machine_description_names_the_cpu_and_the_versions_asked_for() -> None:
    from evaluation.timing import cpu_name, machine_info

    info = machine_info()
    assert list(info) == ["cpu", "cores", "python", "numpy", "platform", "torch"]
    assert info["cpu"] == cpu_name() and info["cores"] == os.cpu_count() and info["numpy"] == np.__version__
    import scipy

    assert machine_info(("scipy",))["scipy"] == scipy.__version__ and "torch" not in machine_info(("scipy",))
