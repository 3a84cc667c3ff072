"""Training data: labelled images from GeoTIFF pairs or image/colour-mask folders, as torch Datasets.

A labelled image is anything with a `name`, a `shape` (H, W) and
`read(row, col, height, width) -> (image (3, h, w) uint8, labels (h, w) uint8)`
with 255 = ignore. Two sources make them: `GeoTiffPair` (a large raster read by
windows; `regions()` cuts it into disjoint parts so one scene can be split
into training and validation) and `MaskFolder` (JPEG/PNG images with RGB
colour masks of the same stem). `RandomWindows` samples augmented training
windows seeded per (seed, epoch, index); `ValidationTiles` covers whole
images without augmentation. `split_by_image` splits whole images, so no
image has windows on both sides.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np
import rasterio
import torch
from rasterio.windows import Window
from torch.utils.data import Dataset

from riskflow.classes import NODATA_LABEL
from riskflow.seeding import numpy_rng

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff")
MASK_SUFFIXES = (".png", ".tif", ".tiff", ".bmp")  # lossless: a JPEG mask's colours would not match


class LabelledImage(Protocol):
    """An image with per-pixel labels that can be read by windows."""

    name: str

    @property
    def shape(self) -> tuple[int, int]: ...

    def read(self, row: int, col: int, height: int, width: int) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class GeoTiffPair:
    """An RGB GeoTIFF and its label raster on the same grid, optionally limited to a region (row, col, h, w)."""

    image_path: Path
    labels_path: Path
    region: tuple[int, int, int, int] | None = None

    def __post_init__(self):
        object.__setattr__(self, "image_path", Path(self.image_path))
        object.__setattr__(self, "labels_path", Path(self.labels_path))
        with rasterio.open(self.image_path) as img, rasterio.open(self.labels_path) as lab:
            if img.count < 3:
                raise ValueError(f"{self.image_path}: needs 3 bands (RGB), has {img.count}")
            if (img.height, img.width) != (lab.height, lab.width):
                raise ValueError(
                    f"{self.labels_path}: {lab.height}×{lab.width} labels do not match "
                    f"the {img.height}×{img.width} image {self.image_path}"
                )
            full = (0, 0, img.height, img.width)
        if self.region is None:
            object.__setattr__(self, "region", full)
        r, c, h, w = self.region
        if r < 0 or c < 0 or h <= 0 or w <= 0 or r + h > full[2] or c + w > full[3]:
            raise ValueError(f"{self.image_path}: region {self.region} is outside the {full[2]}×{full[3]} raster")

    @property
    def name(self) -> str:
        r, c, h, w = self.region
        return f"{self.image_path.name}[{r}:{r + h},{c}:{c + w}]"

    @property
    def shape(self) -> tuple[int, int]:
        return self.region[2], self.region[3]

    def read(self, row: int, col: int, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
        """A window of the region by rasterio windowed reads: image bands 1–3 and labels band 1."""
        win = Window(self.region[1] + col, self.region[0] + row, width, height)
        with rasterio.open(self.image_path) as img, rasterio.open(self.labels_path) as lab:
            return img.read((1, 2, 3), window=win, out_dtype=np.uint8), lab.read(1, window=win, out_dtype=np.uint8)

    def regions(self, rows: int, cols: int) -> list[GeoTiffPair]:
        """The region cut into a rows × cols grid of disjoint parts, each its own labelled image."""
        r0, c0, h, w = self.region
        rs = [int(v) for v in np.linspace(0, h, rows + 1)]
        cs = [int(v) for v in np.linspace(0, w, cols + 1)]
        return [
            GeoTiffPair(self.image_path, self.labels_path, (r0 + rs[i], c0 + cs[j], rs[i + 1] - rs[i], cs[j + 1] - cs[j]))
            for i in range(rows)
            for j in range(cols)
        ]


def decode_color_mask(
    rgb: np.ndarray, color_to_class: Mapping[tuple[int, int, int], int], ignore_index: int = NODATA_LABEL
) -> tuple[np.ndarray, int]:
    """An RGB colour mask (H, W, 3) → (labels (H, W) uint8, number of pixels of undocumented colours).

    Colours not in `color_to_class` become `ignore_index`.
    """
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"a colour mask must be (H, W, 3), got {rgb.shape}")
    code = (rgb[..., 0].astype(np.int32) << 16) | (rgb[..., 1].astype(np.int32) << 8) | rgb[..., 2]
    keys = np.array([(r << 16) | (g << 8) | b for r, g, b in color_to_class], dtype=np.int32)
    values = np.array(list(color_to_class.values()), dtype=np.uint8)
    order = np.argsort(keys)
    keys, values = keys[order], values[order]
    if len(keys) == 0:
        return np.full(code.shape, ignore_index, np.uint8), int(code.size)
    pos = np.clip(np.searchsorted(keys, code), 0, len(keys) - 1)
    known = keys[pos] == code
    labels = np.where(known, values[pos], np.uint8(ignore_index)).astype(np.uint8)
    return labels, int(code.size - np.count_nonzero(known))


def _read_rgb(path: Path) -> np.ndarray:
    """An 8-bit image file as (H, W, 3) RGB."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"{path}: cannot be read as an image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


@dataclass
class MaskImage:
    """One image file and its RGB colour mask, decoded on first use and kept in memory."""

    image_path: Path
    mask_path: Path
    color_to_class: Mapping[tuple[int, int, int], int]
    ignore_index: int = NODATA_LABEL
    _data: tuple[np.ndarray, np.ndarray, int] | None = field(default=None, repr=False)

    @property
    def name(self) -> str:
        return self.image_path.name

    def _load(self) -> tuple[np.ndarray, np.ndarray, int]:
        if self._data is None:
            image = _read_rgb(self.image_path)
            labels, unknown = decode_color_mask(_read_rgb(self.mask_path), self.color_to_class, self.ignore_index)
            if labels.shape != image.shape[:2]:
                raise ValueError(f"{self.mask_path}: mask {labels.shape} does not match image {image.shape[:2]}")
            self._data = (np.ascontiguousarray(image.transpose(2, 0, 1)), labels, unknown)
        return self._data

    @property
    def shape(self) -> tuple[int, int]:
        return self._load()[1].shape

    @property
    def unknown_pixels(self) -> int:
        """Pixels of the mask whose colour is not in the class table (labelled ignore)."""
        return self._load()[2]

    def read(self, row: int, col: int, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
        image, labels, _ = self._load()
        return image[:, row : row + height, col : col + width], labels[row : row + height, col : col + width]


class MaskFolder:
    """Images in `images_dir` with colour masks of the same stem (PNG) in `masks_dir`."""

    def __init__(
        self,
        images_dir: str | Path,
        masks_dir: str | Path,
        color_to_class: Mapping[tuple[int, int, int], int],
        ignore_index: int = NODATA_LABEL,
    ):
        images_dir, masks_dir = Path(images_dir), Path(masks_dir)
        masks = {p.stem: p for p in sorted(masks_dir.glob("*")) if p.suffix.lower() in MASK_SUFFIXES}
        files = [p for p in sorted(images_dir.glob("*")) if p.suffix.lower() in IMAGE_SUFFIXES]
        if not files:
            raise ValueError(f"{images_dir}: no images ({', '.join(IMAGE_SUFFIXES)})")
        missing = [p.name for p in files if p.stem not in masks]
        if missing:
            more = f" and {len(missing) - 1} more" if len(missing) > 1 else ""
            raise ValueError(f"{masks_dir}: no mask for {missing[0]}{more}")
        table = {tuple(int(v) for v in k): int(c) for k, c in color_to_class.items()}
        self.images = [MaskImage(p, masks[p.stem], table, ignore_index) for p in files]

    @property
    def unknown_pixels(self) -> int:
        """Pixels of all masks with undocumented colours (decodes every mask)."""
        return sum(im.unknown_pixels for im in self.images)


def labelled_images(sources: Iterable[GeoTiffPair | MaskFolder | LabelledImage]) -> list[LabelledImage]:
    """Sources flattened into labelled images (a MaskFolder gives one per file)."""
    out: list[LabelledImage] = []
    for s in sources:
        out.extend(s.images if isinstance(s, MaskFolder) else [s])
    return out


def split_by_image(
    images: Sequence[LabelledImage], val_fraction: float = 0.2, seed: int = 0
) -> tuple[list[LabelledImage], list[LabelledImage]]:
    """Whole images shuffled into (train, val); both non-empty when there are two or more images."""
    if not 0.0 < val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in (0, 1), got {val_fraction}")
    if len(images) < 2:
        raise ValueError(f"need at least two images to split, got {len(images)}")
    order = numpy_rng(seed, "split").permutation(len(images))
    n_val = min(max(1, round(val_fraction * len(images))), len(images) - 1)
    return [images[i] for i in order[n_val:]], [images[i] for i in order[:n_val]]


def read_padded(image: LabelledImage, row: int, col: int, size: int) -> tuple[np.ndarray, np.ndarray]:
    """A size × size window at (row, col); what lies beyond the image is black with ignore labels."""
    h, w = image.shape
    rh, rw = min(size, h - row), min(size, w - col)
    pixels, labels = image.read(row, col, rh, rw)
    if (rh, rw) == (size, size):
        return pixels, labels
    out_p = np.zeros((pixels.shape[0], size, size), np.uint8)
    out_l = np.full((size, size), NODATA_LABEL, np.uint8)
    out_p[:, :rh, :rw], out_l[:rh, :rw] = pixels, labels
    return out_p, out_l


def jitter_colours(pixels: np.ndarray, amount: float, rng: np.random.Generator) -> np.ndarray:
    """Random brightness, contrast, saturation (each × U(1 − amount, 1 + amount)) of (3, h, w) pixels 0..255."""
    x = pixels.astype(np.float32)
    b, c, s = rng.uniform(1 - amount, 1 + amount, 3)
    grey = x.mean(0, keepdims=True)
    x = grey + (x - grey) * s  # saturation
    x = (x - x.mean()) * c + x.mean()  # contrast
    return np.clip(x * b, 0, 255)


APPEARANCE_EFFECTS = ("hue", "gain", "gamma", "blur", "noise")


def shift_appearance(pixels: np.ndarray, strength: float, rng: np.random.Generator,
                     effects: Sequence[str] = APPEARANCE_EFFECTS) -> np.ndarray:
    """A random change of sensor and light on (3, h, w) pixels 0..255, all effects scaled by `strength` in [0, 1).

    Of `effects` (APPEARANCE_EFFECTS, applied and drawn in that order): hue rotation about the
    grey axis by U(±90°·s), per-channel gain × U(1 ± s), gamma exp(U(±s)), with probability s
    a Gaussian blur (σ ≤ 2 px), Gaussian noise of σ U(0, 12·s) grey levels: the appearance
    shifts between aerial surveys (camera, season, haze, compression) that labels do not see.
    Hue and gains change the colour that tells canopy from dark water (data/dubai/README.md);
    gamma, blur and noise keep it.
    """
    x = pixels.astype(np.float32) / 255.0
    if "hue" in effects:
        angle = rng.uniform(-1, 1) * strength * math.pi / 2
        axis = np.full(3, 1 / math.sqrt(3))
        cross = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        rotation = math.cos(angle) * np.eye(3) + math.sin(angle) * cross + (1 - math.cos(angle)) * np.outer(axis, axis)
        x = np.tensordot(rotation.astype(np.float32), x, axes=1)
    if "gain" in effects:
        x = x * rng.uniform(1 - strength, 1 + strength, (3, 1, 1)).astype(np.float32)
    if "hue" in effects or "gain" in effects:
        x = np.clip(x, 0, 1)
    if "gamma" in effects:
        x = x ** np.float32(math.exp(rng.uniform(-strength, strength)))
    if "blur" in effects and rng.random() < strength:
        sigma = rng.uniform(0.5, 2.0)
        x = cv2.GaussianBlur(x.transpose(1, 2, 0), (0, 0), sigma).transpose(2, 0, 1)
    if "noise" in effects:
        noise = rng.uniform(0, 12 * strength) / 255.0
        x = x + noise * rng.standard_normal(x.shape, dtype=np.float32)
    return np.clip(x * 255.0, 0, 255)


class RandomWindows(Dataset):
    """`windows_per_epoch` random square windows, each with a random flip and right-angle rotation.

    Item i of epoch e is drawn from numpy_rng(seed, "windows", e, i) — the same
    whatever the loader order; images are picked in proportion to their area.
    `scale` (lo, hi) resamples each window by a log-uniform factor (the ground
    resolution differs between and within aerial surveys); `jitter` varies its
    colours (`jitter_colours`), `appearance` the `appearance_effects` of
    `shift_appearance` (hue, channel gains, gamma, sharpness, noise). Yields (pixels float32 (3, w, w) 0..255,
    labels int64 (w, w), 255 = ignore).
    """

    def __init__(
        self,
        images: Sequence[LabelledImage],
        window: int,
        windows_per_epoch: int,
        seed: int,
        augment: bool = True,
        jitter: float = 0.0,
        scale: tuple[float, float] = (1.0, 1.0),
        appearance: float = 0.0,
        appearance_effects: Sequence[str] = APPEARANCE_EFFECTS,
    ):
        if not 0 < scale[0] <= scale[1] or not 0 <= jitter < 1 or not 0 <= appearance < 1:
            raise ValueError(
                f"scale must be 0 < lo ≤ hi and jitter, appearance in [0, 1), got {scale}, {jitter} and {appearance}"
            )
        unknown = set(appearance_effects) - set(APPEARANCE_EFFECTS)
        if unknown:
            raise ValueError(f"unknown appearance effects {sorted(unknown)}; choose from {list(APPEARANCE_EFFECTS)}")
        if not images:
            raise ValueError("no training images")
        self.images = list(images)
        self.window = int(window)
        self.length = int(windows_per_epoch)
        self.seed = int(seed)
        self.augment = augment
        self.jitter = float(jitter)
        self.appearance = float(appearance)
        self.appearance_effects = tuple(appearance_effects)
        self.scale = (float(scale[0]), float(scale[1]))
        self.epoch = 0
        area = np.array([math.prod(im.shape) for im in self.images], float)
        self.weights = area / area.sum()

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, i: int) -> tuple[torch.Tensor, torch.Tensor]:
        rng = numpy_rng(self.seed, "windows", self.epoch, int(i))
        image = self.images[rng.choice(len(self.images), p=self.weights)]
        h, w = image.shape
        size = self.window
        if self.augment and self.scale != (1.0, 1.0):  # a window of size/zoom pixels, resampled to `window`
            zoom = math.exp(rng.uniform(math.log(self.scale[0]), math.log(self.scale[1])))
            size = max(8, round(self.window / zoom))
        row = int(rng.integers(0, max(h - size, 0) + 1))
        col = int(rng.integers(0, max(w - size, 0) + 1))
        pixels, labels = read_padded(image, row, col, size)
        if size != self.window:
            dsize = (self.window, self.window)
            resample = cv2.INTER_AREA if size > self.window else cv2.INTER_LINEAR
            pixels = cv2.resize(pixels.transpose(1, 2, 0), dsize, interpolation=resample).transpose(2, 0, 1)
            labels = cv2.resize(labels, dsize, interpolation=cv2.INTER_NEAREST)
        if self.augment:
            if rng.random() < 0.5:
                pixels, labels = pixels[:, :, ::-1], labels[:, ::-1]
            k = int(rng.integers(4))
            pixels, labels = np.rot90(pixels, k, axes=(1, 2)), np.rot90(labels, k)
        if self.augment and self.jitter:
            pixels = jitter_colours(pixels, self.jitter, rng)
        if self.augment and self.appearance:
            pixels = shift_appearance(pixels, self.appearance, rng, self.appearance_effects)
        return (
            torch.from_numpy(np.ascontiguousarray(pixels, dtype=np.float32)),
            torch.from_numpy(np.ascontiguousarray(labels, dtype=np.int64)),
        )


class ValidationTiles(Dataset):
    """Whole images covered by tiles of at most `tile` × `tile` pixels, no augmentation.

    Yields (pixels float32 (3, h, w), labels int64 (h, w)); sizes vary, so load with batch size 1.
    """

    def __init__(self, images: Sequence[LabelledImage], tile: int = 512):
        self.images = list(images)
        self.items = [
            (k, r, c, min(tile, h - r), min(tile, w - c))
            for k, im in enumerate(self.images)
            for h, w in [im.shape]
            for r in range(0, h, tile)
            for c in range(0, w, tile)
        ]

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> tuple[torch.Tensor, torch.Tensor]:
        k, r, c, h, w = self.items[i]
        pixels, labels = self.images[k].read(r, c, h, w)
        return (
            torch.from_numpy(np.ascontiguousarray(pixels, dtype=np.float32)),
            torch.from_numpy(np.ascontiguousarray(labels, dtype=np.int64)),
        )


def pixel_statistics(images: Sequence[LabelledImage], num_classes: int, rows: int = 1024) -> dict:
    """Per-image class pixel counts (N, C) and per-channel pixel mean/std, read in strips of `rows` rows.

    Labels other than 0..C−1 and 255 are an error naming the image.
    """
    counts = np.zeros((len(images), num_classes), np.int64)
    s1 = np.zeros(3)
    s2 = np.zeros(3)
    n = 0
    for k, im in enumerate(images):
        h, w = im.shape
        for r in range(0, h, rows):
            pixels, labels = im.read(r, 0, min(rows, h - r), w)
            bc = np.bincount(labels.ravel(), minlength=256)
            bad = np.flatnonzero(bc[num_classes:NODATA_LABEL])
            if bad.size:
                label = num_classes + int(bad[0])
                raise ValueError(f"{im.name}: label {label} is not one of the {num_classes} classes (255 = ignore)")
            counts[k] += bc[:num_classes]
            p = pixels.reshape(3, -1).astype(np.float64)
            s1 += p.sum(1)
            s2 += (p * p).sum(1)
            n += p.shape[1]
    mean = s1 / max(n, 1)
    std = np.sqrt(np.maximum(s2 / max(n, 1) - mean * mean, 1e-6))
    return {"class_counts": counts, "mean": mean.tolist(), "std": std.tolist()}
