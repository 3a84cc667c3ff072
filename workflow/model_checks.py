"""Checks of the model before work: a checkpoint that loads, fits its architecture and the job, is of sane size,
holds only finite weights, sane metadata (temperatures, colour statistics) and usable novelty statistics (if
any); a CUDA device where the job asks for one; as many distinct passes as the job's inference.samples.

The architecture is built on torch's meta device (shapes, no memory), so a
checkpoint whose architecture would need terabytes is refused from its shapes
instead of by the allocator; the weights are then read memory-mapped for the
finiteness check. `state_dict_problem` works on any state dict, whatever the
architecture.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from pathlib import Path

import torch

from riskflow.perception import VIEWS, CheckpointError, NoveltyError, load_checkpoint, stored_novelty

from .job import Job, JobError

MAX_MODEL_BYTES = 8 << 30  # weights and buffers; riskflow's models are megabytes, a big encoder a few hundred


def state_dict_problem(state: Mapping[str, torch.Tensor]) -> str | None:
    """Why a state dict is unusable (its size from the shapes over MAX_MODEL_BYTES, or a non-finite weight), else None.

    Sizes come from shapes only, so this is cheap on meta tensors; values are looked at only when the size is sane.
    """
    tensors = {k: v for k, v in state.items() if isinstance(v, torch.Tensor)}
    nbytes = sum(v.numel() * v.element_size() for v in tensors.values())
    if nbytes > MAX_MODEL_BYTES:
        return f"its weights would take {nbytes / 2**30:,.1f} GiB (from their shapes; the limit is {MAX_MODEL_BYTES / 2**30:g} GiB)"
    for name, v in tensors.items():
        if v.device.type != "meta" and v.is_floating_point() and not bool(torch.isfinite(v).all()):
            return f"weight {name!r} holds NaN or infinite values (a diverged training?)"
    return None


def check_checkpoint(path: Path, classes: list[str] | None) -> tuple[dict, int]:
    """The job's checkpoint: loads safely, fits its architecture and the job's classes, sane size, finite, RGB input,
    sane metadata. Returns its metadata and its number of ensemble members (1 for one network)."""
    with torch.device("meta"), warnings.catch_warnings():  # the architecture's shapes without its memory
        warnings.filterwarnings("ignore", message=".*copying from a non-meta parameter", category=UserWarning)
        model, meta = load_checkpoint(path, classes=classes, device="meta")  # loading into meta tensors checks shapes only
    problem = state_dict_problem(model.state_dict())
    if problem is None:
        payload = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
        problem = state_dict_problem(payload["state_dict"])
    if problem:
        raise CheckpointError(f"{path}: {problem}")
    try:
        stored_novelty(meta, model)
    except NoveltyError as e:
        raise CheckpointError(f"{path}: {e} (refit them: riskflow train JOB --fit-novelty-only)") from None
    if model.arch["in_channels"] != 3:
        raise CheckpointError(f"{path}: the model takes {model.arch['in_channels']} input bands; riskflow feeds it RGB (3)")
    problem = meta_problem(meta)
    if problem:
        raise CheckpointError(f"{path}: checkpoint meta {problem}")
    return meta, len(model.arch.get("members", [None]))


def _positive(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0


def meta_problem(meta: Mapping) -> str | None:
    """What in a checkpoint's metadata the run would use and could not (named by key), else None: each
    'temperature' (per uncertainty method) a finite number above 0; 'input_colour' a mean in 0..255 and a positive,
    finite std for each of the 3 bands."""
    temps = meta.get("temperature")
    if temps is not None:
        if not isinstance(temps, Mapping):
            return f"'temperature' is {type(temps).__name__}, not a mapping of uncertainty method to temperature"
        for method, t in temps.items():
            if not _positive(t):
                return f"'temperature.{method}': {t!r} is not a finite temperature above 0"
    colour = meta.get("input_colour")
    if colour is not None:
        if not isinstance(colour, Mapping):
            return f"'input_colour' is {type(colour).__name__}, not {{mean, std}}"
        for key, ok in (("mean", lambda v: math.isfinite(v) and 0 <= v <= 255), ("std", _positive)):
            values = colour.get(key)
            if not isinstance(values, list) or len(values) != 3:
                return f"'input_colour.{key}': {values!r} is not 3 numbers (one per band)"
            for band, v in enumerate(values):
                if not (isinstance(v, (int, float)) and not isinstance(v, bool) and ok(v)):
                    return f"'input_colour.{key}.{band}': {v!r} is not a finite " + ("value in 0..255" if key == "mean" else "value above 0")
    return None


def check_passes(job: Job, path: Path | str, members: int) -> None:
    """inference.samples within the distinct passes of a method without dropout: 8 views × members under tta."""
    inf = job.inference
    if inf.uncertainty == "tta" and inf.samples > VIEWS * members:
        raise JobError(f"{path}: inference.samples: {inf.samples}, but tta has {VIEWS * members} distinct passes "
                       f"(the 8 flips/rotations × {members} ensemble member{'s' if members > 1 else ''} of {job.model.checkpoint})")


def check_device(job: Job, path: Path | str) -> None:
    """`model.device: cuda` needs a CUDA device here (where a remote cluster's workers run is up to them)."""
    if job.model.device == "cuda" and not torch.cuda.is_available():
        raise JobError(
            f"{path}: model.device: cuda, but torch {torch.__version__} finds no CUDA device on this machine; "
            "use model.device: auto (or cpu)"
        )
