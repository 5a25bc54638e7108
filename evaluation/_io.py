"""Writing outputs so that nothing is lost: build under a temporary name, rename into place.

Datasets, session files and reports are written through ``atomic_file`` and ``atomic_folder``,
whose one implementation (shared with saved predictors and checkpoints) is in
``estimators.saving``. An interrupted write leaves the previous output (or nothing) where the
output goes, never half a file; an existing non-empty output folder is refused unless the caller
allows replacing it (``refuse_non_empty``).
"""

from __future__ import annotations

from contextlib import AbstractContextManager
from pathlib import Path

__all__ = ["atomic_file", "atomic_folder", "refuse_non_empty"]

# estimators.saving is imported on first use: ``import estimators`` loads every filter (scipy,
# filterpy), which importing evaluation.dataset, and so ``teleop-intent --help``, should not pay.


def atomic_file(path: Path) -> AbstractContextManager[Path]:
    """``estimators.saving.atomic_file``: a temporary file beside ``path``, renamed onto it."""
    from estimators.saving import atomic_file as _atomic_file

    return _atomic_file(path)


def atomic_folder(path: Path) -> AbstractContextManager[Path]:
    """``estimators.saving.atomic_folder``: a temporary folder beside ``path``, renamed onto it."""
    from estimators.saving import atomic_folder as _atomic_folder

    return _atomic_folder(path)


def refuse_non_empty(path: Path, overwrite: bool, hint: str = "pass overwrite=True") -> None:
    """``FileExistsError`` if ``path`` exists and is a file or a non-empty folder."""
    if path.exists() and (not path.is_dir() or any(path.iterdir())) and not overwrite:
        raise FileExistsError(f"{path} exists and is not empty; {hint}")
