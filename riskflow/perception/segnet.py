"""Bayesian SegNet: a SegNet encoder–decoder with MC dropout (Kendall et al., 2015).

Encoder blocks enc1..encD are conv-BN-ReLU followed by 2×2 max pooling that
keeps its indices; decoder blocks decD..dec1 unpool with those indices
(MaxUnpool2d) and apply conv-BN-ReLU; a 1×1 conv gives class logits. Dropout
follows the named blocks — by default the central ones, as in Bayesian
SegNet-Basic: after pool3, pool4 and decoder blocks 4 and 3.

The model takes float pixel values 0..255, shape (B, C, H, W) with H and W
multiples of 2**depth; normalisation lives inside it as buffers. For MC
dropout the forward pass splits at the first dropout: `prefix(x)` does not
depend on the dropout masks and runs once per tile, `suffix(features,
generators, window)` runs once per batch of samples. Passing one
torch.Generator per sample turns dropout on (masks drawn from those
generators) while batch norm stays in eval mode; without generators dropout
follows `model.training`. `fused()` gives the inference copy: batch norm folded
into the convolutions and ReLU fused into them on the CPU.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from riskflow.perception.onednn import ConvAct

DEFAULT_MEAN = (127.5, 127.5, 127.5)
DEFAULT_STD = (64.0, 64.0, 64.0)
MASK_LEVELS = 256  # dropout masks come from uint8 random bits: keep iff bits < round(keep·256)


def conv_bn_relu(cin: int, cout: int) -> nn.Sequential:
    """A 3×3 conv, batch norm and ReLU: SegNet's unit."""
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)
    )


@dataclass
class Features:
    """Activations at a split point and the pooling switches the remaining decoder blocks need.

    A switch is either (indices, pre-pool size) of a max pool, or — for pools
    shared by all samples of a tile — a bit mask (all ones where the pool took
    its value, zeros elsewhere) that unpools by nearest upsampling and a
    bitwise and: the same values as MaxUnpool2d, ≈ 2× faster, and without
    repeating int64 indices for every sample.
    """

    h: torch.Tensor
    switches: list[tuple[torch.Tensor, torch.Size] | torch.Tensor]  # outermost first
    offset: tuple[int, int] = (0, 0)  # where h starts in its level when it covers only a window of it
    full: tuple[int, int] | None = None  # the level's (rows, cols) then; None: h is the whole level

    def shared(self) -> Features:
        """The same features with every pooling switch as a bit mask (computed once per tile)."""
        masks = [s if isinstance(s, torch.Tensor) else _switch_mask(*s, self.h.dtype) for s in self.switches]
        return Features(self.h, masks, self.offset, self.full)


Span = tuple[tuple[int, int], tuple[int, int]]  # ((row0, row1), (col0, col1)), ends excluded
_BITS = {1: torch.int8, 2: torch.int16, 4: torch.int32, 8: torch.int64}  # an integer view per element size


def _switch_mask(indices: torch.Tensor, size: torch.Size, dtype: torch.dtype) -> torch.Tensor:
    """Integer mask of `dtype`'s width, shape `size`: −1 (all bits set) where a 2×2 max pool took its value."""
    bits = _BITS[torch.empty((), dtype=dtype).element_size()]
    minus_one = torch.full(indices.shape, -1.0, device=indices.device)
    mask = F.max_unpool2d(minus_one, indices, 2, 2, output_size=size[-2:])
    return mask.to(bits).contiguous(memory_format=_layout(indices))


def _layout(t: torch.Tensor) -> torch.memory_format:
    """channels_last if t (or the tensor it is a view of) stores channels innermost, else the default layout."""
    cl = t.dim() == 4 and t.shape[1] > 1 and t.stride(1) == 1
    return torch.channels_last if cl else torch.contiguous_format


def unpool(h: torch.Tensor, switch: tuple[torch.Tensor, torch.Size] | torch.Tensor) -> torch.Tensor:
    """SegNet's upsampling: each value back to where its 2×2 max pool found it, zeros elsewhere."""
    if isinstance(switch, torch.Tensor):
        up = F.interpolate(h, scale_factor=2, mode="nearest")
        up.view(switch.dtype).bitwise_and_(switch)  # broadcasts over the samples of a tile
        return up
    indices, size = switch
    return F.max_unpool2d(h, indices, 2, 2, output_size=size[-2:])


def unpool_window(
    h: torch.Tensor, offset: tuple[int, int], switch: tuple[torch.Tensor, torch.Size] | torch.Tensor, window: Span
) -> tuple[torch.Tensor, tuple[int, int]]:
    """`unpool` over the even-aligned cover of `window` ((r0, r1), (c0, c1)) of the upper level.

    h covers its level from `offset`. Returns the unpooled cells and where
    they start in the upper level.
    """
    if not isinstance(switch, torch.Tensor):
        switch = _switch_mask(*switch, h.dtype)
    lo = [a // 2 for a, _ in window]  # the lower-level cells the window needs, from lo to hi
    hi = [(b + 1) // 2 for _, b in window]
    low = h[..., lo[0] - offset[0] : hi[0] - offset[0], lo[1] - offset[1] : hi[1] - offset[1]]
    up = F.interpolate(low.contiguous(memory_format=_layout(h)), scale_factor=2, mode="nearest")
    up.view(switch.dtype).bitwise_and_(switch[..., 2 * lo[0] : 2 * hi[0], 2 * lo[1] : 2 * hi[1]])
    return up, (2 * lo[0], 2 * lo[1])


def decoder_windows(window: Span, depth: int) -> list[Span]:
    """The part of each decoder output dec1..dec{depth} that the logits over `window` depend on.

    A 3×3 conv needs one more cell each side, an unpool the covering lower
    cells; upper bounds may pass a level's edge and are clipped when it is known.
    """
    spans = []
    for _ in range(depth):
        spans.append(window)
        window = tuple((max(a - 1, 0) // 2, (b + 2) // 2) for a, b in window)
    return spans


def dropout_mask(
    shape: tuple[int, int, int], keep: float, generators: list[torch.Generator], dtype: torch.dtype, device
) -> torch.Tensor:
    """Inverted-dropout multipliers (B, C, H, W), 0 or 1/keep, sample b drawn from generators[b].

    Masks come from uint8 random bits (eight per int64 draw), several times
    cheaper than bernoulli_; the keep probability is quantised to 1/256 (exact
    for dropout 0.5). Bits are drawn on the CPU in (H, W, C) order, so every
    device and memory layout gets the same masks from the same generators.
    """
    c, h, w = shape
    n = c * h * w
    threshold = round(keep * MASK_LEVELS)
    bits = torch.stack(
        [
            torch.randint(-(2**63), 2**63 - 1, ((n + 7) // 8,), dtype=torch.int64, generator=g).view(torch.uint8)[:n]
            for g in generators
        ]
    )
    mask = (bits < threshold).to(dtype).mul_(MASK_LEVELS / threshold)
    return mask.view(len(generators), h, w, c).permute(0, 3, 1, 2).to(device, non_blocking=True)


def checked_arch(
    blocks: list[str], dropout_blocks, network: str, in_channels: int, mean, std, dropout: float
) -> list[str]:
    """The constructor arguments every network shares, checked; returns dropout_blocks in `blocks`' order.

    blocks: where the network can put dropout; network: how an error names it.
    """
    unknown = sorted(set(dropout_blocks) - set(blocks))
    if unknown:
        raise ValueError(f"dropout_blocks {unknown} are not {network} ({list(blocks)})")
    if len(mean) != in_channels or len(std) != in_channels:
        raise ValueError(f"mean and std need {in_channels} values, got {len(mean)} and {len(std)}")
    if not 0.0 <= dropout < 1.0:
        raise ValueError(f"dropout must be in [0, 1), got {dropout}")
    return [n for n in blocks if n in set(dropout_blocks)]


class ConvReLU(ConvAct):
    """A conv followed by ReLU; on the CPU at inference one oneDNN call with ReLU as a post-op (riskflow.perception.onednn).

    Eager PyTorch runs ReLU as a separate pass, which in bf16 costs about as
    much as the AMX convolution itself.
    """

    def __init__(self, conv: nn.Conv2d):
        super().__init__(conv, "relu")


class BayesianSegNet(nn.Module):
    """SegNet with dropout after the named blocks; `arch` round-trips through the constructor.

    dropout_blocks=None means the central two encoder and two decoder blocks
    (Kendall's choice for Bayesian SegNet-Basic).
    """

    def __init__(
        self,
        num_classes: int,
        in_channels: int = 3,
        width: int = 32,
        depth: int = 4,
        dropout: float = 0.5,
        dropout_blocks: tuple[str, ...] | list[str] | None = None,
        mean: tuple[float, ...] | list[float] = DEFAULT_MEAN,
        std: tuple[float, ...] | list[float] = DEFAULT_STD,
    ):
        super().__init__()
        names = [f"enc{i}" for i in range(1, depth + 1)] + [f"dec{i}" for i in range(depth, 0, -1)]
        if dropout_blocks is None:  # the central blocks: enc3, enc4, dec4, dec3 at depth 4
            dropout_blocks = names[max(depth - 2, 0) : depth + 2]
        dropout_blocks = checked_arch(names, dropout_blocks, f"blocks of a depth-{depth} SegNet", in_channels, mean, std, dropout)
        self.arch = {
            "num_classes": int(num_classes),
            "in_channels": int(in_channels),
            "width": int(width),
            "depth": int(depth),
            "dropout": float(dropout),
            "dropout_blocks": dropout_blocks,
            "mean": [float(m) for m in mean],
            "std": [float(s) for s in std],
        }
        self.depth = depth
        self.names = names
        self.dropout_p = float(dropout)
        self.register_buffer("mean", torch.tensor(self.arch["mean"]).view(1, -1, 1, 1))
        self.register_buffer("std", torch.tensor(self.arch["std"]).view(1, -1, 1, 1))
        self.blocks = nn.ModuleDict(
            {n: conv_bn_relu(in_channels if n == "enc1" else width, width) for n in names}
        )
        self.dropouts = nn.ModuleDict({n: nn.Dropout(dropout) for n in self.arch["dropout_blocks"]})
        self.classifier = nn.Conv2d(width, num_classes, 1)
        drop_at = [i for i, n in enumerate(names) if n in self.dropouts]
        self.split = drop_at[0] if drop_at else len(names) - 1

    @property
    def multiple(self) -> int:
        """Input height and width must be multiples of this (2**depth)."""
        return 2**self.depth

    def _block(self, i: int, f: Features, window: Span | None = None) -> Features:
        """Run block i; a decoder block given `window` computes (little more than) that part of its output."""
        name = self.names[i]
        if name.startswith("enc"):
            h = self.blocks[name](f.h)
            pooled, indices = F.max_pool2d(h, 2, 2, return_indices=True)
            return Features(pooled, f.switches + [(indices, h.shape)])
        switch = f.switches[-1]
        if window is None:
            return Features(self.blocks[name](unpool(f.h, switch)), f.switches[:-1])
        size = tuple((switch.shape if isinstance(switch, torch.Tensor) else switch[1])[-2:])
        grown = tuple((max(a - 1, 0), min(b + 1, n)) for (a, b), n in zip(window, size))  # the conv's input
        x, offset = unpool_window(f.h, f.offset, switch, grown)
        # the conv runs over all of x: exact inside `window`, a ring of border cells around it that nothing reads
        return Features(self.blocks[name](x), f.switches[:-1], offset, size)

    def _dropout(self, i: int, f: Features, generators: list[torch.Generator] | None) -> Features:
        name = self.names[i]
        if name not in self.dropouts:
            return f
        if generators is None:
            return Features(self.dropouts[name](f.h), f.switches, f.offset, f.full)
        if f.h.shape[0] not in (1, len(generators)):
            raise ValueError(f"{len(generators)} generators for a batch of {f.h.shape[0]}")
        rows, cols = f.full or f.h.shape[-2:]  # masks cover the whole level, so a window sees the same ones
        mask = dropout_mask((f.h.shape[1], rows, cols), 1.0 - self.dropout_p, generators, f.h.dtype, f.h.device)
        (r, c), (h, w) = f.offset, f.h.shape[-2:]
        return Features(f.h * mask[..., r : r + h, c : c + w], f.switches, f.offset, f.full)  # batch 1 broadcasts

    def prefix(self, x: torch.Tensor) -> Features:
        """Normalise and run the blocks up to the first dropout (mask-independent: run once per tile)."""
        if x.shape[-2] % self.multiple or x.shape[-1] % self.multiple:
            raise ValueError(f"input {tuple(x.shape[-2:])} is not a multiple of {self.multiple}")
        dtype = self.classifier.weight.dtype  # normalise in fp32, then run in the weights' precision
        f = Features(((x.float() - self.mean.float()) / self.std.float()).to(dtype), [])
        for i in range(self.split + 1):
            f = self._block(i, f)
        return f

    def suffix(
        self, f: Features, generators: list[torch.Generator] | None = None, window: Span | None = None
    ) -> torch.Tensor:
        """From the split point to the logits (B, num_classes, H, W), or (B, num_classes, h, w) over `window`.

        With `generators` (one per sample; a batch-1 prefix is broadcast to
        their number, see Features.shared) dropout masks come from them
        whatever the training mode; without, dropout follows `self.training`.
        `window` ((r0, r1), (c0, c1)) limits the decoder blocks after the split
        to what the logits there depend on — the same values, less work when
        a tile's halo only serves as context.
        """
        f = self.decode(f, generators, window)
        return self.head(f.h, window, f.offset)

    def head(self, h: torch.Tensor, window: Span | None = None, at: tuple[int, int] = (0, 0)) -> torch.Tensor:
        """Logits from the classifier's input `h` (its part from (row, col) `at`), over `window` if given."""
        logits = self.classifier(h)  # pointwise: crop after, the cheaper tensor to copy
        if window is None:
            return logits
        (r0, r1), (c0, c1) = window
        return logits[..., r0 - at[0] : r1 - at[0], c0 - at[1] : c1 - at[1]]

    feature_stride = 1  # the classifier's input is at the input resolution

    def decode(self, f: Features, generators: list[torch.Generator] | None = None, window: Span | None = None) -> Features:
        """From the split point to the classifier's input features (dropout and `window` as in `suffix`)."""
        if generators is not None and f.h.shape[0] != len(generators):
            f = f.shared()
        f = self._dropout(self.split, f, generators)
        if generators is not None and f.h.shape[0] != len(generators):  # no dropout at the split
            f = Features(f.h.expand(len(generators), *f.h.shape[1:]), f.switches, f.offset, f.full)
        spans = decoder_windows(window, self.depth)[::-1] if window is not None else [None] * self.depth
        for i in range(self.split + 1, len(self.names)):
            span = spans[i - self.depth] if i >= self.depth else None
            f = self._dropout(i, self._block(i, f, span), generators)
        return f

    def classifier_input(self, x: torch.Tensor) -> torch.Tensor:
        """The features the classifier sees, at stride `feature_stride`, for input `x` (what novelty measures)."""
        return self.classifier_input_of(self.prefix(x))

    def classifier_input_of(self, f: Features) -> torch.Tensor:
        """`classifier_input` from the prefix's features of the input (dropout off), so a pass can share them."""
        return self.decode(f).h

    def block_features(self, x: torch.Tensor, name: str) -> torch.Tensor:
        """Block `name`'s output (an encoder's before pooling), dropout off, at stride `block_stride(name)`."""
        i = self.names.index(name)
        f = Features(((x.float() - self.mean.float()) / self.std.float()).to(self.classifier.weight.dtype), [])
        for j in range(i):
            f = self._block(j, f)
        return self.blocks[name](f.h) if name.startswith("enc") else self._block(i, f).h

    def block_stride(self, name: str) -> int:
        """The stride of block `name`'s output: 2**(k − 1) for enc k and dec k."""
        return 2 ** (int(name[3:]) - 1)

    def forward(self, x: torch.Tensor, generators: list[torch.Generator] | None = None) -> torch.Tensor:
        """Logits (B, num_classes, H, W) for pixel values 0..255."""
        return self.suffix(self.prefix(x), generators)

    def fused(self) -> BayesianSegNet:
        """An eval-mode copy with batch norm folded into the convolutions (for inference only)."""
        m = copy.deepcopy(self).eval()
        for name, block in m.blocks.items():
            if not isinstance(block, ConvReLU):
                m.blocks[name] = ConvReLU(fuse_conv_bn_eval(block[0], block[1]))
        return m
