"""CUDA inference (bf16 autocast, whole-T batches): runs only where a GPU is present."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from helpers import make_model, make_scene, read_all, write_job

from workflow.cli import main

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


def test_cuda_inference_agrees_with_cpu(tmp_path):
    make_scene(tmp_path / "scene", size=256)
    make_model(tmp_path / "model.pt")
    for device in ("cpu", "cuda"):
        job = write_job(tmp_path, f"{device}.yaml", model={"checkpoint": "model.pt", "device": device, "precision": "auto"}, output=f"out_{device}")
        assert main(["infer", str(job), "--quiet"]) == 0
    cpu, gpu = read_all(tmp_path / "out_cpu/label.tif"), read_all(tmp_path / "out_cuda/label.tif")
    assert (cpu == gpu).mean() > 0.95  # bf16 on both sides, different kernels: nearly all labels agree
    assert np.isfinite(read_all(tmp_path / "out_cuda/variance.tif")).all()
