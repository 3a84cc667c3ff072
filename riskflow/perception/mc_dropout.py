"""Stochastic passes over one tile reduced to per-pixel statistics: MC dropout, test-time augmentation, or both.

Pass t of T varies the dropout masks ("mc_dropout", the paper's method), the
view of the tile — one of the 8 flips/rotations, t mod 8, undone on the
logits ("tta", dropout off) — or both ("tta_mc_dropout"). label l_x = mode
over t of argmax_c P_t(c|x); variance Var(x) = (1/C) Σ_c Var_t P_t(c|x)
(population variance over the T passes), plus predictive entropy, mutual
information (entropy − mean per-pass entropy), confidence, the mean
probability mass on the impassable classes and, given ground truth, the
per-pixel NLL. Probabilities are softmax(logits / temperature), the
temperature fitted on validation images (riskflow.perception.calibration). The layers
before the first dropout run once per view; the rest runs in batches of
`chunk` passes and the statistics stream as running sums, so memory stays
O(chunk·C·H·W). Pass t's dropout masks come from its own generator, seeded
from (seed, "dropout", t) and drawn on the CPU, so a tile gives the same
masks for the same seed on any device, chunk size or schedule.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from riskflow.classes import NODATA_LABEL
from riskflow.perception.precision import check_precision, measured_precision
from riskflow.perception.segnet import Span
from riskflow.seeding import torch_generator

METHODS = ("mc_dropout", "tta", "tta_mc_dropout", "none")  # none: one deterministic pass (a baseline)
VIEWS = 8  # the dihedral group: 4 rotations, each with and without a flip


@dataclass
class TileStats:
    """Per-pixel MC-dropout statistics of one tile; (H, W) unless noted."""

    label: np.ndarray  # uint8, mode of the per-sample argmax (ties → smallest class)
    variance: np.ndarray  # float32, mean over classes of Var_t P_t(c|x)
    samples: np.ndarray  # (T, H, W) uint8, per-sample argmax
    entropy: np.ndarray  # float32, entropy of the mean probabilities (nats)
    mutual_info: np.ndarray  # float32, entropy − mean_t entropy(P_t) (clamped at 0)
    confidence: np.ndarray  # float32, max_c mean_t P_t(c|x)
    p_impassable: np.ndarray | None = None  # float32, Σ over impassable classes of mean_t P_t(c|x)
    nll: np.ndarray | None = None  # float32, mean_t −log P_t(target|x); NaN where target is ignored


def bf16_is_fast() -> bool:
    """True where this CPU has AMX tiles (oneDNN then runs bf16 convolutions ≈ 2.5× faster than fp32)."""
    amx = getattr(torch.cpu, "_is_amx_tile_supported", lambda: False)
    return bool(torch.backends.mkldnn.is_available() and amx())


def resolve_precision(precision: str, device: str | torch.device) -> str:
    """'auto' → 'bf16' on an AMX CPU or a bf16-capable GPU, else 'fp32'; validates the name."""
    if precision not in ("auto", "bf16", "fp32"):
        raise ValueError(f"precision must be 'auto', 'bf16' or 'fp32', got {precision!r}")
    if precision != "auto":
        return precision
    if torch.device(device).type == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp32"
    return "bf16" if bf16_is_fast() else "fp32"


def inference_model(
    model: nn.Module, device: str | torch.device = "cpu", precision: str = "auto"
) -> nn.Module:
    """A copy ready for fast inference: eval, batch norm folded, convs fused with their activation, channels_last.

    `precision` auto takes whichever of fp32 and bf16 runs this network faster on `device`, measured once per
    process (riskflow.perception.precision); bf16 on a CPU without native bf16 warns. On the CPU bf16 casts the
    weights; on CUDA the weights stay fp32 and the passes run under autocast. Prepare once and reuse over many
    tiles; `mc_dropout` prepares an unprepared model itself.
    """
    check_precision(precision, device)
    if precision == "auto":
        precision = measured_precision(model, device, _prepare)
    return _prepare(model, device, precision)


def _prepare(model: nn.Module, device: str | torch.device, precision: str) -> nn.Module:
    device = torch.device(device)
    m = model.fused().to(device=device, memory_format=torch.channels_last)
    if precision == "bf16" and device.type == "cpu":
        m = m.to(torch.bfloat16)
    m.requires_grad_(False)
    m.inference = (device, precision)
    return m


def _prepared(model: nn.Module, device: str | torch.device, precision: str) -> nn.Module:
    """The model itself if `inference_model` prepared it for (device, precision), else a prepared copy.

    A prepared model serves `auto` in whatever precision auto chose for it.
    """
    done = getattr(model, "inference", None)
    if done is None:
        return inference_model(model, device, precision)
    device = torch.device(device)
    if done[0] != device or precision not in ("auto", done[1]):
        raise ValueError(f"the model was prepared for {done[0]} {done[1]}, not {device} {precision}")
    return model


def _autocast(model: nn.Module):
    device, precision = model.inference
    enabled = device.type == "cuda" and precision == "bf16"
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=enabled)


def model_input(model: nn.Module, image: np.ndarray) -> torch.Tensor:
    """(C, H, W) pixels → (1, C, H', W') float on the model's device, reflect-padded to a multiple of 2**depth."""
    if image.ndim != 3 or image.shape[0] != model.arch["in_channels"]:
        raise ValueError(f"image must be ({model.arch['in_channels']}, H, W), got {image.shape}")
    m = model.multiple
    h, w = image.shape[1:]
    x = torch.from_numpy(np.ascontiguousarray(image, dtype=np.float32))[None]
    pad = (0, -w % m, 0, -h % m)
    if any(pad):
        x = F.pad(x, pad, mode="reflect" if max(pad) < min(h, w) else "replicate")
    device = model.inference[0]
    return x.to(device).contiguous(memory_format=torch.channels_last)


def sample_generators(seed: int, samples: int) -> list[torch.Generator]:
    """One CPU generator per MC sample t, seeded from (seed, 'dropout', t)."""
    return [torch_generator(seed, "dropout", t) for t in range(samples)]


def first_argmax(x: torch.Tensor, dim: int = 1) -> torch.Tensor:
    """argmax along `dim` as uint8, ties → smallest index (≈ 3× faster than max(dim).indices on the CPU)."""
    n = x.shape[dim]
    shape = [1] * x.dim()
    shape[dim] = n
    rank = torch.arange(n, 0, -1, dtype=torch.uint8, device=x.device).view(shape)  # first index ranks highest
    top = (x >= x.amax(dim, keepdim=True)).view(torch.uint8) * rank
    return n - top.amax(dim)


def view(x: torch.Tensor, d: int) -> torch.Tensor:
    """Dihedral transform d ∈ 0..7 of the last two axes: a flip of the columns if d ≥ 4, then d mod 4 quarter turns."""
    return torch.rot90(x.flip(-1) if d >= 4 else x, d % 4, dims=(-2, -1))


def unview(x: torch.Tensor, d: int) -> torch.Tensor:
    """The inverse of `view(·, d)`."""
    x = torch.rot90(x, -(d % 4), dims=(-2, -1))
    return x.flip(-1) if d >= 4 else x


def view_span(span: Span, d: int, size: tuple[int, int]) -> Span:
    """Where `span` ((r0, r1), (c0, c1)) of an image of `size` lies in its view d."""
    (r0, r1), (c0, c1) = span
    inside = torch.zeros(size, dtype=torch.bool)
    inside[r0:r1, c0:c1] = True
    rows, cols = (torch.nonzero(a)[:, 0] for a in (view(inside, d).any(1), view(inside, d).any(0)))
    return (int(rows[0]), int(rows[-1]) + 1), (int(cols[0]), int(cols[-1]) + 1)


def check_method(method: str, samples: int, members: int = 1) -> None:
    """`method` is one of METHODS; without dropout there are 8 distinct passes per member under "tta", 1 under "none"."""
    if method not in METHODS:
        raise ValueError(f"uncertainty method must be one of {METHODS}, got {method!r}")
    if method == "tta" and samples > VIEWS * members:
        raise ValueError(f"tta has {VIEWS * members} distinct passes (flips/rotations × members), not {samples}")
    if method == "none" and samples > members:
        raise ValueError(f"method none has {members} distinct pass(es) (one per ensemble member), not {samples}")


def member_count(model: nn.Module) -> int:
    """M of a deep ensemble, 1 for a single network."""
    return len(getattr(model, "members", [model]))


def default_passes(method: str, model: nn.Module, samples: int) -> int:
    """`samples`, capped at the distinct passes of a method without dropout (8 views × M members, or M)."""
    cap = {"tta": VIEWS * member_count(model), "none": member_count(model)}.get(method)
    return min(samples, cap) if cap else samples


def pass_logits(
    model: nn.Module,
    x: torch.Tensor,
    samples: int,
    seed: int,
    method: str = "mc_dropout",
    chunk: int = 4,
    window: Span | None = None,
    on_features: Callable | None = None,
) -> Iterator[tuple[list[int], torch.Tensor]]:
    """(pass indices, fp32 logits (k, C, h, w) over `window`) for every pass of `method`, in chunks of ≤ `chunk`.

    `x` is the prepared model's (1, C, H, W) input. Pass t runs member t mod M
    of an ensemble (M = 1 otherwise), view (t div M) mod 8 under TTA, and the
    dropout generator (seed, "dropout", t) under MC dropout; each member's
    encoder runs once per view, its decoder over `window` as that view sees it.
    `on_features(net, z)` is handed the first member's classifier input z of the unrotated input over the whole
    tile, dropout off, once (what novelty reads, without an encoder pass of its own); without dropout that view's
    logits come from the same z, so the pass costs no second decoder either.
    """
    members = list(getattr(model, "members", [model]))
    m_count = member_count(model)
    check_method(method, samples, m_count)
    dropout = method in ("mc_dropout", "tta_mc_dropout")
    gens = sample_generators(seed, samples) if dropout else None
    views = VIEWS if method.startswith("tta") else 1
    for m, d in ((m, d) for m in range(m_count) for d in range(views)):
        net = members[m]
        ts = [t for t in range(samples) if t % m_count == m and (t // m_count) % views == d]
        if not ts:
            continue
        features = net.prefix(view(x, d)).shared()
        seen = view_span(window, d, x.shape[-2:]) if window is not None else None
        if on_features is not None and m == 0 and d == 0:
            z = net.classifier_input_of(features)
            on_features(net, z)
            if not dropout:
                logits = net.head(z, seen).to(torch.float32, memory_format=torch.contiguous_format)
                yield from (([t], logits) for t in ts)
                continue
        for i in range(0, len(ts), chunk if dropout else 1):
            part = ts[i : i + chunk]
            g = [gens[t] for t in part] if dropout else None
            logits = unview(net.suffix(features, g, window=seen), d)
            yield part, logits.to(torch.float32, memory_format=torch.contiguous_format)


@torch.inference_mode()
def mc_dropout(
    model: nn.Module,
    image: np.ndarray,
    samples: int,
    seed: int,
    *,
    chunk: int = 4,
    device: str | torch.device = "cpu",
    precision: str = "auto",
    target: np.ndarray | None = None,
    window: tuple[slice, slice] | None = None,
    method: str = "mc_dropout",
    temperature: float = 1.0,
    impassable: Sequence[int] | None = None,
    on_features: Callable | None = None,
) -> TileStats:
    """T = `samples` stochastic passes of `method` (METHODS) over one (C, H, W) tile of pixel values 0..255.

    `seed` should be derive_seed(run_seed, "infer", tile_row, tile_col). Dropout
    is active under the *mc_dropout methods, batch norm in eval mode. `target`
    (tile or window shape) uint8 with 255 = ignore adds the per-pixel NLL.
    `window` (row slice, col slice), e.g. the tile's core without its halo,
    limits the statistics to that part of the tile and the decoder to what
    they depend on (≈ 1.4× faster for a 32-pixel halo on 256² tiles); the
    network still sees the whole tile. `impassable` class indices add
    `p_impassable`; logits are divided by `temperature`. `on_features` as in `pass_logits`.
    """
    if samples < 1 or chunk < 1:
        raise ValueError(f"samples and chunk must be ≥ 1, got {samples} and {chunk}")
    if not temperature > 0:
        raise ValueError(f"temperature must be > 0, got {temperature}")
    check_method(method, samples, member_count(model))
    model = _prepared(model, device, precision)
    num_classes = model.arch["num_classes"]
    x = model_input(model, image)
    rows, cols = window if window is not None else (slice(None), slice(None))
    rows, cols = (slice(*s.indices(n)) for s, n in zip((rows, cols), image.shape[1:]))
    h, w = rows.stop - rows.start, cols.stop - cols.start
    span = ((rows.start, rows.stop), (cols.start, cols.stop))
    if h <= 0 or w <= 0 or rows.step != 1 or cols.step != 1:
        raise ValueError(f"window {window} selects no contiguous part of a tile of {image.shape[1:]}")
    dev = x.device
    sum_p = torch.zeros(num_classes, h, w, device=dev)
    sum_p2 = torch.zeros_like(sum_p)
    sum_plogp = torch.zeros(h, w, device=dev)
    votes = torch.zeros(num_classes, h, w, dtype=torch.int32, device=dev)
    labels = torch.empty(samples, h, w, dtype=torch.uint8, device=dev)
    if target is not None:
        if target.shape == image.shape[1:] and (h, w) != image.shape[1:]:
            target = target[rows, cols]
        tgt, valid = _target(target, num_classes, (h, w), dev)
        sum_nll = torch.zeros(h, w, device=dev)
    with _autocast(model):
        for ts, logits in pass_logits(model, x, samples, seed, method, chunk, span, on_features):
            # fp32 statistics; NCHW, where reductions over the classes run fastest
            k = len(ts)
            if temperature != 1.0:
                logits = logits / temperature
            logp = torch.log_softmax(logits, 1)
            p = logp.exp()
            sum_p += p.sum(0)
            sum_p2 += torch.linalg.vecdot(p, p, dim=0)
            sum_plogp += torch.linalg.vecdot(p.view(k * num_classes, h, w), logp.view(k * num_classes, h, w), dim=0)
            lab = first_argmax(logits)
            labels[ts] = lab
            votes.scatter_add_(0, lab.long(), torch.ones(k, h, w, dtype=torch.int32, device=dev))
            if target is not None:
                sum_nll -= logp.gather(1, tgt.expand(k, 1, h, w)).sum((0, 1))
    mean_p = sum_p / samples
    entropy = -torch.special.xlogy(mean_p, mean_p).sum(0)
    stats = TileStats(
        label=first_argmax(votes, 0).cpu().numpy(),
        variance=(sum_p2 / samples - mean_p * mean_p).clamp_min_(0).mean(0).cpu().numpy(),
        samples=labels.cpu().numpy(),
        entropy=entropy.cpu().numpy(),
        mutual_info=(entropy + sum_plogp / samples).clamp_min_(0).cpu().numpy(),
        confidence=mean_p.amax(0).cpu().numpy(),
    )
    if impassable is not None:
        stats.p_impassable = mean_p[list(impassable)].sum(0).cpu().numpy()
    if target is not None:
        stats.nll = torch.where(valid, sum_nll / samples, torch.nan).cpu().numpy()
    return stats


def _target(target: np.ndarray, num_classes: int, shape: tuple[int, int], device) -> tuple[torch.Tensor, torch.Tensor]:
    """Ground truth (H, W) → gather index (1, 1, H, W) int64 (ignored → 0) and a validity mask."""
    if target.shape != shape:
        raise ValueError(f"target {target.shape} does not match the tile {shape}")
    t = torch.from_numpy(np.asarray(target, dtype=np.int64)).to(device)
    valid = t != NODATA_LABEL
    bad = valid & (t >= num_classes)
    if bad.any():
        raise ValueError(f"target has label {int(t[bad][0])} for a {num_classes}-class model (255 = ignore)")
    return torch.where(valid, t, 0)[None, None], valid


@torch.inference_mode()
def deterministic_predict(
    model: nn.Module, image: np.ndarray, *, device: str | torch.device = "cpu", precision: str = "fp32"
) -> tuple[np.ndarray, np.ndarray]:
    """One pass with dropout off: softmax probabilities (C, H, W) float32 and argmax labels (H, W) uint8."""
    model = _prepared(model, device, precision)
    h, w = image.shape[1:]
    with _autocast(model):
        logits = model(model_input(model, image))[0, :, :h, :w].float()
    p = torch.softmax(logits, 0)
    return p.cpu().numpy(), p.argmax(0).to(torch.uint8).cpu().numpy()
