"""Shared fixtures: small synthetic scenes, with an untrained model beside them, made on the fly.

The factories of tests/helpers.py (make_scene, make_model, write_job) make the files; the fixtures here give a
test module its own folder of them.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

from pathlib import Path  # noqa: E402  (after the thread setting, which must precede torch's import)

import pytest  # noqa: E402
from helpers import make_model, make_scene  # noqa: E402


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """make(size=256, name="inputs") → a new folder holding scene/ (image.tif, labels.tif: UTM 33N, 0.5 m) and
    model.pt (an untrained Bayesian SegNet of the test classes)."""

    def make(size: int = 256, name: str = "inputs") -> Path:
        root = tmp_path_factory.mktemp(name)
        make_scene(root / "scene", size=size)
        make_model(root / "model.pt")
        return root

    return make
