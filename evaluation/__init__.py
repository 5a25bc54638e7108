"""Datasets, splits, the synthetic world, evaluation and the ``teleop-intent`` command line.

>>> from evaluation import load_dataset, Session, split_sessions
"""

import importlib

from evaluation.dataset import (
    Dataset,
    DatasetError,
    DatasetWarning,
    Session,
    load_dataset,
    load_session,
    save_dataset,
)
from evaluation.splits import Split, SplitIndices, SplitMode, chronological_split, split_sessions

__all__ = [
    "TIMING_FIELDS",
    "Dataset",
    "DatasetError",
    "DatasetWarning",
    "Session",
    "Split",
    "SplitIndices",
    "SplitMode",
    "chronological_split",
    "load_dataset",
    "load_session",
    "save_dataset",
    "split_sessions",
    "without_timing",
]

# Read from evaluation.runner on first use: importing the runner imports every estimator, which
# ``import evaluation`` (and ``teleop-intent --help``) should not pay for.
_FROM_RUNNER = ("TIMING_FIELDS", "without_timing")


def __getattr__(name: str) -> object:
    if name in _FROM_RUNNER:
        return getattr(importlib.import_module("evaluation.runner"), name)
    raise AttributeError(f"module 'evaluation' has no attribute {name!r}")
