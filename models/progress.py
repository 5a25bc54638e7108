"""The project's one progress bar: every bar it draws (training, simulation, reading a recording)
comes from :func:`progress_bar`, so that all look alike and all follow one rule.

The rule: a bar is drawn on stderr, and only when progress is wanted (``TrainConfig.progress``,
``simulate_dataset(progress=...)``, no ``--quiet``) *and* stderr is a terminal. Redirected to a
file or a pipe — a CI job, a log, pytest's capture, a Dask worker — nothing at all is written,
not even a carriage return. A finished bar is wiped (``leave=False``); the lines that follow it
say how the job ended.

It lives in ``models``, the lowest package that draws a bar (training), so that ``evaluation``
may use it as well (docs/architecture.md: no package imports one above it). It imports nothing of torch;
``import models`` loads tqdm all the same (``torch.hub`` does), so importing it here costs
nothing more.
"""

from __future__ import annotations

import sys

from tqdm import tqdm

__all__ = ["progress_bar"]

#: The line of a bar without a known total: the caller's message as it changes, and the time
#: since the bar was made.
_MESSAGE_FORMAT = "{desc} [{elapsed}]"


def progress_bar(total: int | None, label: str, *, enabled: bool = True, unit: str = "it", initial: int = 0) -> tqdm:
    """A tqdm bar on stderr in the project's style; a silent one where no bar may be drawn.

    Parameters
    ----------
    total : int or None
        Units of the whole job (epochs, steps, frames); None: no count is known, and the bar is
        a line of text that the caller replaces with ``set_description_str``.
    label : str
        Shown at the left of the bar.
    enabled : bool
        Whether progress is wanted at all. Even when it is, nothing is drawn unless stderr is a
        terminal.
    unit : str
        Name of one unit, shown in the rate (``3.2 step/s``).
    initial : int
        Units already done (a resumed training), so that the rate counts only this run's.

    Returns
    -------
    tqdm.tqdm
        Move it with ``update(k)``, show figures with ``set_postfix_str``, end it with
        ``close()`` (or use it as a context manager). A disabled bar takes the same calls and
        writes nothing.
    """
    stream = sys.stderr  # looked up now, not at import: tests and callers may swap it
    isatty = getattr(stream, "isatty", None)
    drawn = enabled and callable(isatty) and bool(isatty())
    return tqdm(
        total=total,
        desc=label,
        unit=unit,
        initial=initial,
        file=stream,
        disable=not drawn,
        leave=False,
        dynamic_ncols=True,
        bar_format=None if total is not None else _MESSAGE_FORMAT,
    )
