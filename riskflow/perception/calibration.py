"""Temperature scaling (Guo et al. 2017) of a segmentation network's probabilities, per uncertainty method.

One scalar T per method: probabilities become mean_t softmax(z_t / T) over
the method's passes, with T chosen to minimise the NLL of validation pixels
(the planner reads these probabilities, so they must mean what they say).
Scaling every logit by one T keeps each pass's argmax, hence the labels.
The fitted values travel in the checkpoint's metadata ("temperature":
{method: T}); a method without one uses T = 1.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from scipy.optimize import minimize_scalar

from riskflow.classes import NODATA_LABEL
from riskflow.perception.checkpoint import load_checkpoint, save_checkpoint
from riskflow.perception.datasets import labelled_images
from riskflow.perception.mc_dropout import (
    default_passes,
    inference_model,
    model_input,
    pass_logits,
)
from riskflow.seeding import derive_seed

LOG_T_BOUNDS = (math.log(0.05), math.log(20.0))


def stored_temperature(meta: dict, method: str) -> float:
    """The checkpoint's fitted temperature for `method`, or 1.0 when it has none."""
    return float((meta.get("temperature") or {}).get(method, 1.0))


def fit_temperature(logits: torch.Tensor, target: torch.Tensor) -> float:
    """T minimising the NLL of mean_s softmax(logits_s / T) for pixels (S, C, N) with labels (N,) (ignored: 255)."""
    keep = target != NODATA_LABEL
    z, y = logits[..., keep].double(), target[keep].long()
    if y.numel() == 0:
        raise ValueError("no labelled validation pixels to fit a temperature on")
    index = y.view(1, 1, -1).expand(z.shape[0], 1, -1)

    def nll(log_t: float) -> float:
        logp = torch.log_softmax(z / math.exp(log_t), 1).gather(1, index)[:, 0]  # (S, N)
        return float(-(torch.logsumexp(logp, 0) - math.log(z.shape[0])).mean())

    res = minimize_scalar(nll, bounds=LOG_T_BOUNDS, method="bounded", options={"xatol": 1e-3})
    return float(math.exp(res.x))


@torch.inference_mode()
def validation_logits(
    model, images, method: str, samples: int, seed: int, *, crop: int = 512, stride: int = 4, chunk: int = 4
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-pass logits (S, C, N) and labels (N,) on every `stride`-th pixel of a centre crop of each image.

    `model` is an inference-prepared network (mc_dropout.inference_model);
    `images` are labelled images (riskflow.perception.datasets).
    """
    zs, ys = [], []
    for k, im in enumerate(images):
        h, w = im.shape
        ch, cw = min(crop, h), min(crop, w)
        pixels, labels = im.read((h - ch) // 2, (w - cw) // 2, ch, cw)
        x = model_input(model, pixels)
        parts = sorted(
            ((ts, z) for ts, z in pass_logits(model, x, samples, seed + k, method, chunk)), key=lambda p: p[0][0]
        )
        z = torch.cat([z for _, z in parts])[..., :ch:stride, :cw:stride]
        zs.append(z.reshape(z.shape[0], z.shape[1], -1))
        ys.append(torch.from_numpy(np.ascontiguousarray(labels[::stride, ::stride])).reshape(-1))
    return torch.cat(zs, -1), torch.cat(ys)


def calibrate_checkpoint(
    path,
    val_sources: Sequence,
    methods: Sequence[str],
    *,
    samples: int,
    seed: int,
    device="cpu",
    precision: str = "auto",
    half: bool = False,
) -> dict[str, float]:
    """Fit a temperature per method on the validation images and store them in the checkpoint at `path`."""
    model, meta = load_checkpoint(path)
    prepared = inference_model(model, device, precision)
    images = labelled_images(val_sources)
    temperatures = dict(meta.get("temperature") or {})
    for method in methods:
        passes = default_passes(method, model, samples)
        z, y = validation_logits(prepared, images, method, passes, derive_seed(seed, "calibrate", method))
        temperatures[method] = fit_temperature(z, y)
    meta = {**meta, "temperature": temperatures, "calibrated_on": [im.name for im in images]}
    meta.pop("arch", None)
    save_checkpoint(path, model, meta, half=half)
    return temperatures
