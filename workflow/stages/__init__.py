"""The stages of a run, in the order they run: each module of this package ends with its `Stage`.

`riskflow infer` runs the perception half, `riskflow plan` the planning half and `riskflow run` both and the two
after them. A command imports only its own stages' modules (and so their libraries: the planning half's numba
kernels, MILP and figures are no cost to `riskflow infer`). A new stage is one new module here and its name in
the tuple of the commands that run it.
"""

from __future__ import annotations

from functools import cache
from importlib import import_module

INFER = ("synth", "truth", "adapt", "infer")
PLAN = ("cost", "plan", "sample", "assign")
NAMES = (*INFER, *PLAN, "evaluate", "report")
COMMANDS = {"infer": INFER, "plan": PLAN, "run": NAMES}


@cache
def stages_of(command: str) -> tuple:
    """The `Stage` of each stage `command` plans, in order, importing only their modules."""
    return tuple(import_module(f"{__name__}.{name}").STAGE for name in COMMANDS[command])
