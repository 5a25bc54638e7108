"""Training state on disk, so that an interrupted training resumes where it stopped.

Inside ``with checkpointing(folder):`` every call of :func:`models.training.train` writes its
state to ``folder`` after each validation check (each epoch in epoch mode, every ``eval_every``
optimiser steps in step mode): the weights, the best weights so far, Adam's moments, both
random generators and the loop's counters, and in step mode the current permutation of the
training samples, the place in it and the average of the weights. They make two files,
``NN-LABEL.state.safetensors`` (tensors only: nothing executable) and ``NN-LABEL.state.json``,
each written to a temporary file and renamed into place, weights first. An interrupt (Ctrl-C)
therefore never leaves a half-written state: the last one is that of the last finished check.

With ``checkpointing(folder, resume=True)`` a training whose state exists continues from it:
a finished one is not run again, an unfinished one goes on from its next epoch or step. The
learning rate of step mode is a function of the step (``models.training.lr_at_step``), so it
needs no state of its own. The resumed training gives bit-for-bit the weights of an
uninterrupted one on the same machine (same shuffling, dropout masks and Adam moments). A
state written for another schedule or other data is refused with a ``ValueError`` saying which.

``NN`` numbers the trainings inside one ``checkpointing`` block in call order, so a model that
trains several networks keeps them apart.

The block is a ``TrainingStore`` (the folder, whether to resume, the count) held in a context
variable. A store can also be handed to a training explicitly — ``train(..., store=...)``, or a
network predictor's ``training_store`` attribute, which its ``fit`` passes on — so that a
training run in another process (a worker of a cluster) saves where its caller said, without a
``with`` block around it there; ``active(store)`` makes an existing store the block's.
"""

from __future__ import annotations

import contextlib
import contextvars
import hashlib
import json
import math
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from estimators.saving import atomic_write, sha256_file

__all__ = [
    "STATE_FORMAT",
    "ResumeError",
    "TrainingInterrupted",
    "TrainingStore",
    "active",
    "checkpointing",
    "state_files",
]

#: Format tag of a training state's JSON.
STATE_FORMAT = "teleop-intent-train-state/1"


class ResumeError(ValueError):
    """A saved training state that cannot be resumed (damaged, or for another schedule or data)."""


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`models.training.train`: says what was not finished.

    Attributes
    ----------
    label : str
        The training's label (the model's name).
    done, total : int
        Epochs (steps in step mode) finished — with a saved state, those it holds — of those
        scheduled.
    unit : str
        ``"epochs"`` or ``"steps"``.
    state : Path or None
        The saved state of the last finished check (None when not checkpointing).
    """

    def __init__(self, label: str, done: int, total: int, state: Path | None, unit: str = "epochs") -> None:
        super().__init__(label, done, total, state)
        self.label, self.done, self.total, self.state, self.unit = label, done, total, state, unit

    @property
    def epochs_done(self) -> int:
        """``done`` (epochs in epoch mode)."""
        return self.done

    @property
    def epochs(self) -> int:
        """``total`` (epochs in epoch mode)."""
        return self.total

    def __str__(self) -> str:
        one = self.unit[:-1]  # "epoch" / "step"
        where = f"; its state after {one} {self.done} is in {self.state}" if self.state else ""
        return f"training of {self.label} interrupted after {self.done} of {self.total} {self.unit}{where}"


@dataclass
class TrainingStore:
    """Where trainings save their state, and whether they resume from it (module docstring).

    ``count`` numbers the trainings that asked it for a state name, in order (``NN``).
    """

    folder: Path
    resume: bool = False
    count: int = 0

    def __post_init__(self) -> None:
        self.folder = Path(self.folder)
        self.resume = bool(self.resume)

    def next_state(self, label: str) -> tuple[Path, bool]:
        """The state's name for the next training, and whether to resume it; creates the folder."""
        self.folder.mkdir(parents=True, exist_ok=True)
        safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", label)[:80] or "net"
        stem = self.folder / f"{self.count:02d}-{safe}"
        self.count += 1
        return stem, self.resume


_CONTEXT: contextvars.ContextVar[TrainingStore | None] = contextvars.ContextVar(
    "teleop_intent_checkpointing", default=None
)


@contextlib.contextmanager
def active(store: TrainingStore | None) -> Iterator[TrainingStore | None]:
    """Make ``store`` the one of the trainings inside the block (None: no checkpointing)."""
    token = _CONTEXT.set(store)
    try:
        yield store
    finally:
        _CONTEXT.reset(token)


@contextlib.contextmanager
def checkpointing(folder: str | Path, *, resume: bool = False) -> Iterator[Path]:
    """Save (and with ``resume``, resume from) the state of every training inside the block.

    Parameters
    ----------
    folder : path-like
        Created if missing. Yields it as a ``Path``.
    resume : bool
        Continue trainings whose state is in ``folder``; without it they start afresh and
        their state files are replaced.
    """
    store = TrainingStore(Path(folder), bool(resume))
    store.folder.mkdir(parents=True, exist_ok=True)
    with active(store):
        yield store.folder


def state_files(stem: Path) -> tuple[Path, Path]:
    """(tensors, json) of the training state named ``stem``."""
    return stem.with_name(stem.name + ".state.safetensors"), stem.with_name(stem.name + ".state.json")


def next_state(label: str, store: TrainingStore | None = None) -> tuple[Path | None, bool]:
    """The state's name for the next training and whether to resume: from ``store`` where one
    is given, else from the current ``checkpointing`` block; (None, False) without either."""
    store = store if store is not None else _CONTEXT.get()
    if store is None:
        return None, False
    return store.next_state(label)


def fingerprint(*arrays: np.ndarray | None) -> str:
    """SHA-256 of the arrays' shapes and float64 bytes (which data a state was trained on)."""
    h = hashlib.sha256()
    for a in arrays:
        if a is None:
            h.update(b"none;")
            continue
        b = np.ascontiguousarray(a, dtype=np.float64)
        h.update(repr(b.shape).encode())
        h.update(b.tobytes())
    return h.hexdigest()


def _num(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def save_state(
    stem: Path,
    *,
    model: torch.nn.Module,
    optim: torch.optim.Optimizer,
    best_state: dict[str, torch.Tensor] | None,
    shuffle: torch.Generator,
    loop: dict[str, Any],
    schedule: dict[str, Any],
    data: str,
    extra: dict[str, torch.Tensor] | None = None,
) -> None:
    """Write the state after a check (tensors first, then the JSON that names their hash).

    ``extra`` holds further tensors of the loop (step mode: the permutation ``order`` and the
    weight average, ``ema.<i>`` per parameter).
    """
    tensors: dict[str, torch.Tensor] = {}
    for k, v in model.state_dict().items():
        tensors[f"model.{k}"] = v.detach().to("cpu").contiguous()
    for k, v in (best_state or {}).items():
        tensors[f"best.{k}"] = v.detach().to("cpu").contiguous()
    for i, st in optim.state_dict()["state"].items():
        for name, v in st.items():
            t = v if isinstance(v, torch.Tensor) else torch.tensor(float(v))
            tensors[f"optim.{i}.{name}"] = t.detach().to("cpu").contiguous()
    tensors["rng.shuffle"] = shuffle.get_state()
    tensors["rng.global"] = torch.get_rng_state()
    for k, v in (extra or {}).items():
        tensors[f"extra.{k}"] = v.detach().to("cpu").contiguous()
    weights, meta = state_files(stem)
    atomic_write(weights, lambda tmp: save_file(tensors, str(tmp), metadata={"format": STATE_FORMAT}))
    doc = {
        "format": STATE_FORMAT,
        "schedule": schedule,
        "data": data,
        "loop": {
            **loop,
            "best": _num(loop["best"]),
            "train_loss": [float(v) for v in loop["train_loss"]],
            "val_loss": [float(v) for v in loop["val_loss"]],
        },
        "has_best": best_state is not None,
        "tensors": {"file": weights.name, "sha256": sha256_file(weights)},
    }
    text = json.dumps(doc, indent=1, allow_nan=False)
    atomic_write(meta, lambda tmp: tmp.write_text(text + "\n", encoding="utf-8"))


@dataclass
class LoadedState:
    loop: dict[str, Any]
    model: dict[str, torch.Tensor]
    best: dict[str, torch.Tensor] | None
    optim: dict[int, dict[str, torch.Tensor]]
    shuffle: torch.Tensor
    global_rng: torch.Tensor
    extra: dict[str, torch.Tensor] = field(default_factory=dict)


def load_state(stem: Path, *, schedule: dict[str, Any], data: str) -> LoadedState | None:
    """The state named ``stem``, or None if there is none.

    Raises
    ------
    ResumeError
        If it is damaged, of another format, or was written for another schedule or other data.
    """
    weights, meta = state_files(stem)
    if not meta.is_file():
        return None
    try:
        doc = json.loads(meta.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ResumeError(f"{meta}: damaged training state ({exc}); delete it to start afresh") from None
    if not isinstance(doc, dict) or doc.get("format") != STATE_FORMAT:
        raise ResumeError(f"{meta}: not a {STATE_FORMAT} training state")
    if doc.get("schedule") != schedule:
        old = doc.get("schedule") if isinstance(doc.get("schedule"), dict) else {}
        diffs = [f"{k}: {old.get(k)!r} -> {v!r}" for k, v in schedule.items() if old.get(k) != v]
        raise ResumeError(
            f"{meta}: cannot resume, the state was trained with another schedule ({'; '.join(diffs)});"
            " run without --resume to start afresh"
        )
    if doc.get("data") != data:
        raise ResumeError(
            f"{meta}: cannot resume, the state was trained on other data (another dataset, seed or"
            " split); run without --resume to start afresh"
        )
    if not weights.is_file() or doc.get("tensors", {}).get("sha256") != sha256_file(weights):
        raise ResumeError(f"{weights}: missing or not the tensors {meta.name} was written with; delete both")
    try:
        t = load_file(str(weights))
    except (SafetensorError, OSError) as exc:
        raise ResumeError(f"{weights}: damaged training state ({exc})") from None
    loop = dict(doc["loop"])
    loop["best"] = math.inf if loop.get("best") is None else float(loop["best"])
    optim: dict[int, dict[str, torch.Tensor]] = {}
    for k, v in t.items():
        if k.startswith("optim."):
            _, i, name = k.split(".", 2)
            optim.setdefault(int(i), {})[name] = v
    return LoadedState(
        loop=loop,
        model={k[6:]: v for k, v in t.items() if k.startswith("model.")},
        best={k[5:]: v for k, v in t.items() if k.startswith("best.")} if doc.get("has_best") else None,
        optim=optim,
        shuffle=t["rng.shuffle"],
        global_rng=t["rng.global"],
        extra={k[6:]: v for k, v in t.items() if k.startswith("extra.")},
    )
