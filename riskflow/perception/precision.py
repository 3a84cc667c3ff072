"""Which precision runs a prepared network fastest here: measured once per process, network and device.

`precision: auto` used to follow the CPU's flags (bf16 wherever AMX exists);
whether bf16 pays depends on the network as much as on the CPU — depthwise
convolutions, for one, gain little from AMX. So where the CPU computes bf16
natively, auto times one pass of the prepared network in each precision on a
PROBE_SIDE² input (large enough that the convolutions, not per-call overheads,
decide: ≈ 20 ms for the U-Net in fp32) and keeps bf16 only where it is faster
than fp32 by PROBE_MARGIN; the timings are cached per process by the network's
class, architecture, device and thread count (the weights do not change the
speed). The flags only ever rule bf16 out: on a CPU without native bf16 oneDNN
emulates it, ≈ 13× slower than fp32 for the U-Net (≈ 15× in the probe), so auto
is fp32 there without timing it, which saved the probe's ≈ 0.7 CPU s a process.
CUDA keeps bf16 under autocast wherever the GPU supports it.
"""

from __future__ import annotations

import json
import time
import warnings

import torch
from torch import nn

PRECISIONS = ("auto", "bf16", "fp32")
PROBE_MARGIN = 0.9  # bf16 must take under 0.9× fp32's time: a near tie keeps the reference precision
PROBE_REPEATS = 3  # timed passes per precision, interleaved, after one warm-up each; the fastest counts
PROBE_SIDE = 128  # pixels, rounded up to the network's multiple
_PROBES: dict[tuple, dict[str, float]] = {}


def native_bf16() -> bool:
    """True where this CPU computes in bf16 natively (AMX tiles or AVX512-BF16); elsewhere oneDNN emulates it."""
    amx = getattr(torch.cpu, "_is_amx_tile_supported", lambda: False)
    avx = getattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False)
    return bool(amx() or avx())


def check_precision(precision: str, device: str | torch.device) -> None:
    """`precision` is one of PRECISIONS; bf16 forced on a CPU without native bf16 warns in one line."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be 'auto', 'bf16' or 'fp32', got {precision!r}")
    if precision == "bf16" and torch.device(device).type == "cpu" and not native_bf16():
        warnings.warn(
            "precision bf16: this CPU has no native bf16 (no AMX or AVX512-BF16), so it is emulated and runs "
            "many times slower than fp32; precision auto measures which is faster",
            RuntimeWarning,
            stacklevel=3,
        )


def probe_key(model: nn.Module, device: str | torch.device) -> tuple:
    arch = json.dumps(getattr(model, "arch", {}), sort_keys=True, default=str)
    return type(model).__name__, arch, str(torch.device(device)), torch.get_num_threads()


def probe_timings() -> dict[tuple, dict[str, float]]:
    """What the probes of this process measured: probe_key → {precision: seconds of one probe pass}."""
    return dict(_PROBES)


def measured_precision(model: nn.Module, device: str | torch.device, prepare) -> str:
    """'bf16' or 'fp32', whichever runs `model` faster here (cached); `prepare(model, device, precision)` prepares it.

    bf16 wins only below PROBE_MARGIN × fp32's time in :func:`probe`; a CPU without native bf16 is fp32 unprobed.
    """
    device = torch.device(device)
    if device.type == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp32"
    if device.type != "cpu" or not native_bf16():
        return "fp32"
    t = probe(model, device, prepare)
    return "bf16" if t["bf16"] < PROBE_MARGIN * t["fp32"] else "fp32"


@torch.inference_mode()
def probe(model: nn.Module, device: str | torch.device, prepare) -> dict[str, float]:
    """Seconds of one pass of `model` prepared in fp32 and in bf16 on a (1, C, PROBE_SIDE, PROBE_SIDE) input, the
    fastest of PROBE_REPEATS each after a warm-up, interleaved; measured once per probe_key and cached.

    A precision that takes over twice the other's time after a round is not timed again.
    """
    key = probe_key(model, device)
    if key not in _PROBES:
        m = getattr(model, "multiple", 32)
        side = -(-PROBE_SIDE // m) * m
        g = torch.Generator().manual_seed(0)
        x = torch.randint(0, 256, (1, model.arch["in_channels"], side, side), generator=g).float()
        x = x.contiguous(memory_format=torch.channels_last)
        nets = {p: prepare(model, device, p) for p in ("fp32", "bf16")}
        best = {p: float("inf") for p in nets}
        for p, net in nets.items():
            net(x)  # warm-up: oneDNN builds its kernels on the first call
        for _ in range(PROBE_REPEATS):
            for p, net in nets.items():
                t0 = time.perf_counter()
                net(x)
                best[p] = min(best[p], time.perf_counter() - t0)
            if max(best.values()) > 2 * min(best.values()):
                break
        _PROBES[key] = best
    return _PROBES[key]
