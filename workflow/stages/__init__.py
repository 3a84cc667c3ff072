"""The stages of a run, in the order they run: each module of this package ends with its `Stage`.

A new stage is one new module here and its name, one line, in ORDER.
"""

from __future__ import annotations

from importlib import import_module

ORDER = (
    "synth",
    "truth",
    "adapt",
    "infer",
    "cost",
    "plan",
    "sample",
    "assign",
    "evaluate",
    "report",
)
STAGES = tuple(import_module(f"{__name__}.{name}").STAGE for name in ORDER)
NAMES = tuple(s.name for s in STAGES)
BY_NAME = {s.name: s for s in STAGES}
