"""`riskflow infer` loads only the perception half: the planning half's libraries are no start-up cost to it."""

from __future__ import annotations

import json
import subprocess
import sys

PLANNING_LIBRARIES = ("numba", "scipy", "matplotlib", "skimage", "pystac", "distributed")
CODE = f"""
import json, sys
import workflow.cli
from workflow.stages import stages_of
held = {{}}
for command in ("infer", "run"):
    stages_of(command)
    held[command] = [m for m in {PLANNING_LIBRARIES!r} if m in sys.modules]
print(json.dumps(held))
"""


def test_infer_imports_none_of_the_planning_libraries():
    held = json.loads(subprocess.run([sys.executable, "-c", CODE], check=True, capture_output=True, text=True).stdout)
    assert held["infer"] == [], held
    assert {"numba", "matplotlib"} <= set(held["run"]), held  # the check could fail: the whole run loads them
