"""Model checkpoints: a plain state_dict plus JSON metadata, loaded with weights_only=True only.

A checkpoint is a torch.save'd dict {"format", "version", "arch", "state_dict",
"meta_json"}: tensors, strings and numbers, nothing that runs code when
loaded. `arch` names the network (riskflow.perception.networks; none = Bayesian
SegNet) and holds its constructor's keywords, so loading builds the right one. `meta` (classes with names and colours, normalisation, architecture,
training configuration, metrics) travels as a JSON string so it round-trips
exactly and anything that is not JSON is refused at save time.
"""

from __future__ import annotations

import json
import os
import pickle
import warnings
from pathlib import Path

import torch
from torch import nn

from riskflow.perception.networks import DEFAULT_ARCH, arch_name, build_model
from riskflow.raster import atomic_path

FORMAT = "riskflow-checkpoint"
VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message names the file and the reason in one line."""


def save_checkpoint(path: str | os.PathLike, model: nn.Module, meta: dict, *, half: bool = False) -> None:
    """Write model weights, architecture and `meta` (JSON-able) atomically: temp file + os.replace.

    `half` stores floating-point tensors as fp16 (half the size; loading casts back to fp32).
    """
    path = Path(path)
    arch = {"name": arch_name(model), **model.arch}
    try:
        meta_json = json.dumps({**meta, "arch": arch}, sort_keys=True, allow_nan=True)
    except TypeError as e:
        raise ValueError(f"checkpoint metadata for {path} is not JSON-serialisable: {e}") from None
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "arch": json.dumps(arch),
        "state_dict": {k: _stored(v.detach().cpu(), half) for k, v in model.state_dict().items()},
        "meta_json": meta_json,
    }
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        torch.save(payload, f)
        f.flush()
        os.fsync(f.fileno())


def load_checkpoint(
    path: str | os.PathLike, classes: list[str] | None = None, device: str | torch.device = "cpu"
) -> tuple[nn.Module, dict]:
    """(model in eval mode on `device`, meta). Checks the class names against `classes` if given."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # e.g. about the pickle protocol of a file that is no checkpoint
            payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        if "Weights only load failed" in str(e):
            raise CheckpointError(
                f"{path}: refused, it holds Python objects beyond tensors and plain data (not a riskflow checkpoint)"
            ) from None
        raise CheckpointError(f"{path}: corrupt or truncated checkpoint ({_first_line(e)})") from None
    except Exception as e:  # torch.load raises many kinds on a damaged file
        raise CheckpointError(f"{path}: corrupt or truncated checkpoint ({_first_line(e)})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a riskflow checkpoint (no '{FORMAT}' marker)")
    if payload.get("version") != VERSION:
        raise CheckpointError(f"{path}: checkpoint version {payload.get('version')!r}, this riskflow reads {VERSION}")
    try:
        arch = json.loads(payload["arch"])
        meta = json.loads(payload["meta_json"])
        name = arch.pop("name", DEFAULT_ARCH)
        model = build_model(name, **arch)
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise CheckpointError(f"{path}: not a riskflow checkpoint (bad architecture or metadata: {e})") from None
    if classes is not None:
        names = [c["name"] for c in meta.get("classes", [])]
        if names != list(classes):
            raise CheckpointError(f"{path}: model classes {names} do not match the job's classes {list(classes)}")
    try:
        state = {k: v.float() if v.is_floating_point() else v for k, v in payload["state_dict"].items()}
        model.load_state_dict(state, strict=True)
    except (RuntimeError, KeyError, TypeError, AttributeError) as e:
        detail = " ".join(str(e).split())
        shown = arch if name == DEFAULT_ARCH else name  # a SegNet's few keywords; a long one by name
        raise CheckpointError(f"{path}: weights do not fit architecture {shown}: {detail[:300]}") from None
    return model.to(device).eval(), meta


def _stored(t: torch.Tensor, half: bool) -> torch.Tensor:
    return t.half() if half and t.is_floating_point() else t


def _first_line(e: BaseException) -> str:
    """The first sentence of an exception's message, for one-line errors."""
    text = " ".join(str(e).split())
    return f"{type(e).__name__}: {text.split('. ')[0][:160]}" if text else type(e).__name__
