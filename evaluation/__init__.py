"""Datasets, splits, the synthetic world, evaluation and the ``teleop-intent`` command line.

>>> from evaluation import load_dataset, Session, split_sessions
"""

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
]
