"""The names of the training presets, for the parts of ``evaluation`` that run without torch.

``models.presets.Preset`` is the presets' enum (and ``preset_config`` their schedules), but
importing anything of ``models`` imports torch, which ``teleop-intent --help``, ``simulate`` and
a run of the filters alone should not pay for. So the command line's ``--preset`` choices and
``RunConfig``'s check read the names from here, and the runner turns a name into the enum
(``Preset(name)``) only where it builds a network; a test holds the names equal to the enum's
values.
"""

from __future__ import annotations

__all__ = ["PRESET_NAMES"]

#: ``models.presets.Preset``'s values, in its order: quick, standard, paper.
PRESET_NAMES: tuple[str, ...] = ("quick", "standard", "paper")
