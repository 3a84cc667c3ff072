"""Properties of run-folder names: RunDir.file stays inside the run folder for any name, or refuses it."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from workflow.rundir import RunDir

parts = st.sampled_from(["..", ".", "a", "b", "c.tif", "", "/tmp", "/"])


@settings(max_examples=150, deadline=None)
@given(st.lists(parts, min_size=1, max_size=6))
def test_run_folder_confines_names(tmp_path_factory, segments):
    """RunDir.file returns a path inside the run folder, or refuses a name that would leave it."""
    root = (tmp_path_factory.getbasetemp() / "confine" / "run").resolve()
    rd = RunDir(root)
    name = "/".join(segments)
    target = Path(os.path.normpath(os.path.join(root, name)))
    if target.is_relative_to(root):
        assert rd.file(name) == target
    else:
        with pytest.raises(ValueError, match="outside the run folder"):
            rd.file(name)


def test_run_folder_refuses_a_symlink_out(tmp_path):
    (tmp_path / "elsewhere").mkdir()
    rd = RunDir(tmp_path / "run")
    (tmp_path / "run/figures").symlink_to(tmp_path / "elsewhere")
    with pytest.raises(ValueError, match="outside the run folder"):
        rd.file("figures/paths.png")
    for name in ("../x", "/etc/passwd", "a/../../x"):
        with pytest.raises(ValueError, match="outside the run folder"):
            rd.file(name)
