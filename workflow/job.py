"""A job: one YAML file, loaded safely into typed, validated objects.

Every error names the file and the key path at fault and says what is allowed.
Relative paths resolve against the job file's folder. Sections that a command
does not need may be absent; :func:`require` says which command needs what.
"""

from __future__ import annotations

import math
import re
from datetime import datetime
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    AfterValidator,
    BeforeValidator,
    Discriminator,
    Field,
    PlainSerializer,
    Tag,
    ValidationError,
    ValidationInfo,
    model_validator,
)

from riskflow.classes import ClassSpec, parse_color
from riskflow.planning import MEMORY_MB
from riskflow.raster import file_problem, is_virtual
from riskflow.raster import resolve as resolve_virtual

from .job_sections import (
    Adapt,
    ClusterScheduler,
    Novelty,
    RemoteScheduler,
    Section,
    scheduler_address,
    scheduler_kind,
)
from .job_yaml import StrictLoader


class JobError(ValueError):
    """A job that cannot run, with a one-line message naming the file and key."""


# --- YAML: safe, strict -------------------------------------------------------


def read_yaml(path: Path) -> Any:
    """Parse a YAML file with the strict safe loader; errors name the file and line."""
    problem = file_problem(path)  # before any open: a FIFO would block forever
    if problem:
        raise JobError(f"{path}: {problem}")
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise JobError(f"{path}: cannot read job file ({e.strerror})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise JobError(f"{path}: not UTF-8 text (byte {e.start} is 0x{raw[e.start]:02x})") from None
    try:
        return yaml.load(text, Loader=StrictLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        where = f" line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise JobError(f"{path}:{where}: {e.problem or e.context}") from None
    except (yaml.YAMLError, ValueError, TypeError, RecursionError) as e:  # anything else a hostile file can provoke
        detail = " ".join(str(e).split())[:200] or type(e).__name__
        raise JobError(f"{path}: invalid YAML ({detail})") from None


# --- field types ----------------------------------------------------------------


def _resolve(value: str, info: ValidationInfo) -> Path | str:
    base = (info.context or {}).get("base", Path.cwd())
    if is_virtual(value):  # a GDAL virtual path stays a string: pathlib would collapse its '//'
        return resolve_virtual(value, Path(base))
    p = Path(value).expanduser()
    return p if p.is_absolute() else (Path(base) / p).resolve()


FilePath = Annotated[str, AfterValidator(_resolve), PlainSerializer(str, return_type=str)]


def _cost(value: Any) -> Any:
    if isinstance(value, str) and value.strip().lower() in ("inf", "+inf", ".inf", "infinity"):
        return math.inf
    return value


def _finite(value: float) -> float:
    if not math.isfinite(value):
        raise ValueError("must be a finite number")
    return value


Finite = Annotated[float, AfterValidator(_finite)]
Positive = Annotated[float, Field(gt=0), AfterValidator(_finite)]
Alpha = Annotated[float, Field(gt=0, le=1)]
# JSON has no inf: an impassable cost is written "inf" (manifest.json, the record) and read back as inf.
Cost = Annotated[
    float, BeforeValidator(_cost), Field(ge=0), PlainSerializer(lambda v: "inf" if math.isinf(v) else v, when_used="json")
]
Color = Annotated[str, AfterValidator(lambda s: (parse_color(s), s)[1])]
# Limits that keep a job's size sane: a coordinate within 1e12 (numpy's int64 pixel maths), at most
# MAX_LIST λ or α values and MAX_POINTS vehicles or demands (candidate paths grow as λ × vehicles × demands).
MAX_COORD = 1e12
MAX_LIST = 64
MAX_POINTS = 1000
MAX_PX = 1 << 20
Seed = Annotated[int, Field(ge=-(2**63), lt=2**63)]
Coordinate = Annotated[float, AfterValidator(_finite), Field(ge=-MAX_COORD, le=MAX_COORD)]
Point = Annotated[list[Coordinate], Field(min_length=2, max_length=2)]


class SynthInput(Section):
    """A synthetic scene made by the job itself (riskflow synth)."""

    width: int = Field(gt=0, le=MAX_PX)
    height: int = Field(gt=0, le=MAX_PX)
    seed: Seed = 0
    shift: bool = False


class NominalGrid(Section):
    """An explicit, clearly labelled nominal grid for imagery without georeferencing."""

    crs: str = Field(default="LOCAL_CS[\"riskflow nominal grid (not a real location)\",UNIT[\"metre\",1]]")
    pixel_size: Positive = 0.3


class ScaleRange(Section):
    """Pixel values mapped to 0 and 255 when a 16-bit or float mosaic is fed to the model (clipped outside)."""

    min: Finite
    max: Finite

    @model_validator(mode="after")
    def _ordered(self):
        if not self.max > self.min:
            raise ValueError("max must be greater than min")
        return self


def _scale_rule(value: Any) -> Any:
    if value is None or value == "auto" or isinstance(value, dict):
        return value
    raise ValueError("must be auto (2nd–98th percentile) or {min: ..., max: ...}")


class Input(Section):
    mosaic: FilePath | None = None
    scale: Annotated[ScaleRange | Literal["auto"] | None, BeforeValidator(_scale_rule)] = Field(
        default=None, description="8-bit rule for a 16-bit or float mosaic: {min, max} or auto (2nd–98th percentile)"
    )
    labels: FilePath | None = None
    label_colors: dict[Color, str] | None = Field(
        default=None, description="ground truth given as a colour mask: '#rrggbb' -> class name (others ignored)"
    )
    synth: SynthInput | None = None
    nominal_grid: NominalGrid | None = None
    acquired: Annotated[datetime, Field(strict=False)] | None = Field(
        default=None, description="when the imagery was taken (ISO 8601 date or date-time, UTC unless a zone is given): the STAC item's datetime"
    )
    sparse_labels: FilePath | None = Field(
        default=None, description="labels drawn on the mosaic (vector file or raster on its grid): the adapt stage fine-tunes on them"
    )
    sparse_labels_attribute: str = Field(default="class", min_length=1, description="the vector attribute naming each feature's class")
    sparse_labels_line_width_m: Positive = Field(default=2.0, description="width of the stroke a line feature labels")
    sparse_labels_point_radius_m: Positive = Field(default=2.0, description="radius of the disk a point feature labels")

    @model_validator(mode="after")
    def _one_source(self):
        if (self.mosaic is None) == (self.synth is None):
            raise ValueError("give exactly one of 'mosaic' (a GeoTIFF) or 'synth' (a synthetic scene)")
        return self


class Model(Section):
    checkpoint: FilePath
    device: Literal["auto", "cpu", "cuda"] = "auto"
    precision: Literal["auto", "bf16", "fp32"] = "auto"


class ColourReference(Section):
    mean: list[Annotated[float, Field(ge=0, le=255)]] = Field(min_length=3, max_length=3)
    std: list[Annotated[float, Field(gt=0, le=255)]] = Field(min_length=3, max_length=3)


class Inference(Section):
    tile: int = Field(default=256, ge=16, le=8192, description="core tile size (grid step), pixels")
    halo: int = Field(default=32, ge=0, le=1024, description="context read around each core tile, pixels")
    samples: int = Field(default=20, ge=2, le=1000, description="stochastic passes T (MC dropout and/or TTA)")
    uncertainty: Literal["mc_dropout", "tta", "tta_mc_dropout"] = Field(
        default="mc_dropout", description="what varies between passes: dropout masks, the 8 flips/rotations, or both"
    )
    chunk: int = Field(default=4, ge=1, le=1000, description="MC passes batched together")
    adapt: Literal["none", "colour"] = Field(
        default="none", description="test-time adaptation: colour moves the mosaic's channel mean/std towards the training images'"
    )
    adapt_weight: float = Field(default=0.2, gt=0, le=1, description="share of the way towards the training colours (adapt: colour)")
    adapt_reference: ColourReference | None = Field(
        default=None, description="the training images' channel mean/std for adapt: colour; default: the checkpoint's meta input_colour"
    )

    def colour_reference(self, meta: dict) -> dict | None:
        """The training images' channel mean/std that adapt: colour moves towards: this job's, else the checkpoint's."""
        return self.adapt_reference.model_dump() if self.adapt_reference else meta.get("input_colour")


class ClassEntry(Section):
    name: str = Field(min_length=1)
    color: Color
    cost: Cost

    def spec(self) -> ClassSpec:
        return ClassSpec(self.name, parse_color(self.color), float(self.cost))


class Points(Section):
    frame: Literal["crs", "lonlat", "pixel"] = "crs"
    vehicles: dict[str, Point] = Field(min_length=1, max_length=MAX_POINTS)
    demands: dict[str, Point] = Field(min_length=1, max_length=MAX_POINTS)
    snap_radius_m: Annotated[float, Field(ge=0), AfterValidator(_finite)] = 2.0


class Planning(Section):
    lambdas: list[Annotated[float, Field(ge=0), AfterValidator(_finite)]] = Field(min_length=1, max_length=MAX_LIST)
    vehicle_radius_m: Annotated[float, Field(ge=0), AfterValidator(_finite)] = 0.0
    path_sampling: Literal["joint", "independent"] = "joint"
    independent_samples: int = Field(default=200, ge=2, le=100_000)
    corridor_margin_m: Positive = 100.0
    coarsen: int = Field(default=1, ge=1, le=64, description="planning cell = coarsen × coarsen pixels")
    search_memory_mb: Positive = Field(
        default=MEMORY_MB, description="cost and distance tiles one exact search holds at once (riskflow.planning.least_cost)"
    )
    fallback: Literal["probable_crossing", "none"] = Field(  # riskflow.planning.fallback
        default="probable_crossing", description="a pair the predicted map walls off gets a route across predicted-impassable ground")
    fallback_penalty: Positive = Field(default=20.0, description="fallback map: cost per unit impassable probability")
    fallback_sure: float = Field(default=0.99, gt=0, le=1, description="fallback map: cells with p_impassable at least this stay walls")


class Sampling(Section):
    """How the candidates' efficiency samples are drawn (riskflow.planning.blocking): the blocking rule and S."""
    blocking: Literal["any_pixel", "footprint", "probability", "detour", "probability_detour"] = "footprint"
    detour_m: Annotated[float, Field(gt=0, le=1000), AfterValidator(_finite)] = Field(
        default=5.0, description="blocking detour: how far from the route a blocked sample may re-route (riskflow.planning.detour)"
    )
    passes: int | None = Field(default=None, ge=2, le=10000, description="MC passes S ≥ inference.samples on the routes' tiles")


class CostMap(Section):
    """Which uncertainty the cost maps price (riskflow.planning.cost): variance, p_impassable or expected."""
    mode: Literal["variance", "p_impassable", "expected"] = "variance"
    impassable_penalty: Positive = Field(default=10.0, description="expected mode: cost per unit impassable probability")
    novelty_weight: Annotated[float, Field(ge=0, le=1e6), AfterValidator(_finite)] = Field(default=0.0, description=(
        "every map + this · (novelty − report.novelty_threshold)⁺ where novelty.tif is (riskflow.planning.novel_ground)"))


class Assignment(Section):
    alphas: list[Alpha] = Field(min_length=1, max_length=MAX_LIST)
    delta: Positive = 0.05
    gamma: Positive | Literal["auto"] = "auto"
    rounds: Literal["vehicles", "demands"] = "vehicles"
    solver: Literal["default", "heuristic", "sga", "exact"] = "default"
    time_limit_s: Annotated[float, Field(ge=0, le=86400), AfterValidator(_finite)] = Field(
        default=10.0, description="seconds of MILP per α when enumeration is unaffordable; 0 = heuristic + bound only"
    )


class Record(Section):
    mcap: bool = True
    preview_max_px: int = Field(default=1024, ge=16, le=16384)
    tile_previews: int = Field(default=64, ge=0, le=100000)


class Report(Section):
    simplify_m: float = Field(default=0.5, ge=0, description="route simplification tolerance (m) of paths.geojson, routes.gpkg, map.html; 0 keeps every pixel")
    novelty_threshold: Positive = Field(default=1.0, description="novelty.tif above this is 'unlike the training data' (1: the training pixels' fitted quantile)")
    novelty_warning_share: float = Field(default=0.2, ge=0, le=1, description="summary.md opens with a warning when more of the mosaic than this is novel")


class TrainSource(Section):
    """Training data: a (image, labels) GeoTIFF pair, or a folder of image/colour-mask pairs."""

    image: FilePath | None = None
    labels: FilePath | None = None
    images: FilePath | None = None
    masks: FilePath | None = None

    @model_validator(mode="after")
    def _kind(self):
        pair = self.image is not None and self.labels is not None
        folder = self.images is not None and self.masks is not None
        if pair == folder or (pair and (self.images or self.masks)) or (folder and (self.image or self.labels)):
            raise ValueError("give either {image, labels} (GeoTIFFs) or {images, masks} (folders)")
        return self


class Architecture(Section):
    """The network to train; keys left out take the architecture's defaults."""

    name: Literal["bayesian_segnet", "efficientnet_lite0_unet", "efficientnet_lite2_unet"] = "bayesian_segnet"
    pretrained: bool = Field(default=False, description="start the encoder from ImageNet (the efficientnet U-Nets)")
    width: int | None = Field(default=None, ge=4, le=512, description="bayesian_segnet: channels")
    depth: int | None = Field(default=None, ge=2, le=6, description="bayesian_segnet: encoder blocks")
    decoder: list[int] | None = Field(default=None, description="efficientnet U-Nets: decoder widths, strides 16..2")
    dropout: float | None = Field(default=None, ge=0, lt=1)
    dropout_blocks: list[str] | None = None

    def keywords(self) -> dict:
        """The constructor's keywords that the job sets."""
        return {k: v for k, v in self.model_dump(exclude={"name", "pretrained"}).items() if v is not None}


class Train(Section):
    data: list[TrainSource] = Field(min_length=1)
    validation: list[TrainSource] = Field(min_length=1)
    mask_colors: dict[str, str] | None = Field(
        default=None, description="colour mask '#rrggbb' -> class name (for image/mask folders)"
    )
    arch: Architecture = Architecture()
    epochs: int = Field(default=20, ge=1, le=100_000)
    batch_size: int = Field(default=8, ge=1, le=100_000)
    window: int = Field(default=128, ge=16, le=MAX_PX)
    windows_per_epoch: int = Field(default=200, ge=1, le=10_000_000)
    lr: Positive = 1e-3
    weight_decay: float = Field(default=0.0, ge=0)
    class_weighting: Literal["median_frequency", "sqrt_median_frequency", "none"] = "median_frequency"
    max_class_weight: Positive | None = 10.0
    freeze_blocks: int = Field(default=0, ge=0, le=16, description="pretrained encoder: stem + this many blocks frozen")
    patience: int | None = Field(default=None, ge=1, description="stop after this many epochs without a better val mIoU")
    jitter: float = Field(default=0.0, ge=0, lt=1, description="colour jitter amount")
    scale: list[Positive] = Field(default=[1.0, 1.0], min_length=2, max_length=2, description="window zoom range [lo, hi]")
    appearance: float = Field(default=0.0, ge=0, lt=1, description="sensor and light augmentation strength")
    appearance_effects: list[Literal["hue", "gain", "gamma", "blur", "noise"]] | None = Field(
        default=None, min_length=1,
        description="which of riskflow.perception.datasets.shift_appearance's effects `appearance` applies (default: all)",
    )
    init: FilePath | None = Field(default=None, description="checkpoint whose weights start the network (same architecture)")
    half: bool = Field(default=False, description="store the checkpoint in fp16")
    members: int = Field(default=1, ge=1, le=8, description="a deep ensemble of this many networks (seeds seed, seed+1, …)")
    calibrate: list[Literal["mc_dropout", "tta", "tta_mc_dropout", "none"]] = Field(
        default_factory=list, description="uncertainty methods to fit a temperature for on the validation images"
    )
    novelty: Novelty = Novelty()


class Job(Section):
    name: str = "job"
    seed: Seed = 0
    input: Input | None = None
    model: Model | None = None
    inference: Inference = Inference()
    adapt: Adapt = Adapt()
    classes: list[ClassEntry] | None = Field(default=None, min_length=2, max_length=255)
    points: Points | None = None
    planning: Planning | None = None
    assignment: Assignment | None = None
    sampling: Sampling = Sampling()
    cost: CostMap = CostMap()
    scheduler: Annotated[
        Annotated[Annotated[str, AfterValidator(scheduler_address)], Tag("str")]
        | Annotated[ClusterScheduler, Tag("ClusterScheduler")]
        | Annotated[RemoteScheduler, Tag("RemoteScheduler")],
        Discriminator(scheduler_kind),
    ] = "threads"
    output: FilePath | None = None
    record: Record = Record()
    report: Report = Report()
    train: Train | None = None

    @model_validator(mode="after")
    def _cross(self):
        if self.classes is not None:
            names = [c.name for c in self.classes]
            dup = {n for n in names if names.count(n) > 1}
            if dup:
                raise ValueError(f"classes: duplicate class name {sorted(dup)[0]!r}")
            tables = [("train.mask_colors", self.train.mask_colors if self.train else None),
                      ("input.label_colors", self.input.label_colors if self.input else None)]
            for key, table in tables:
                unknown = sorted(set((table or {}).values()) - set(names))
                if unknown:
                    raise ValueError(f"{key}: class {unknown[0]!r} is not in the class table")
            if self.cost.mode == "expected" and self.cost.impassable_penalty < (top := max((c.cost for c in self.classes if math.isfinite(c.cost)), default=0)):
                raise ValueError(f"cost.impassable_penalty: {self.cost.impassable_penalty:g} is below the dearest passable class ({top:g})")
            top = max((c.cost for c in self.classes if math.isfinite(c.cost)), default=0)
            if self.planning is not None and self.planning.fallback != "none" and self.planning.fallback_penalty < top:
                raise ValueError(f"planning.fallback_penalty: {self.planning.fallback_penalty:g} is below the dearest passable class ({top:g})")
        if (self.sampling.passes or self.inference.samples) < self.inference.samples:
            raise ValueError(f"sampling.passes: {self.sampling.passes} is fewer than inference.samples ({self.inference.samples})")
        if self.points is not None:
            p = self.points
            both = sorted(set(p.vehicles) & set(p.demands))
            if both:
                raise ValueError(f"points: {both[0]!r} is both a vehicle and a demand")
        return self

    @property
    def class_specs(self) -> list[ClassSpec]:
        return [c.spec() for c in self.classes or []]


def _format(err: dict, path: Path) -> str:
    loc = ".".join(str(x) for x in err["loc"] if not (isinstance(x, str) and x.startswith(("function-", "literal["))))
    loc = loc.replace(".ClusterScheduler", "").replace(".RemoteScheduler", "").replace(".str", "")
    kind, msg = err["type"], err["msg"]
    got = err.get("input")
    if kind == "extra_forbidden":
        return f"{path}: {loc}: unknown key (check its spelling against the documented job keys)"
    if kind == "missing":
        return f"{path}: {loc}: required key is missing"
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    if not loc and re.match(r"[a-z_]+\.[a-z_.]+: ", msg):  # a check across sections names its own key
        return f"{path}: {msg}"
    shown = repr(got) if not isinstance(got, (dict, list)) or len(repr(got)) < 60 else type(got).__name__
    return f"{path}: {loc or 'job'}: {msg[0].lower() + msg[1:]} (got {shown})"


def load_job(path: str | Path) -> Job:
    """Load and validate a job file; raise JobError with one line naming the key at fault."""
    path = Path(path)
    data = read_yaml(path)
    if not isinstance(data, dict):
        raise JobError(f"{path}: a job file must be a mapping of sections, got {type(data).__name__}")
    try:
        return Job.model_validate(data, context={"base": path.resolve().parent})
    except ValidationError as e:
        errors = e.errors()
        # Prefer the most specific message: union branches produce several.
        errors.sort(key=lambda x: (x["type"] != "extra_forbidden", x["type"] in ("model_type", "string_type", "literal_error"), -len(x["loc"])))
        line = _format(errors[0], path)
        raise JobError(line) from None


NEEDS = {
    "synth": (),
    "validate": (),
    "train": ("classes", "train"),
    "infer": ("input", "model", "classes"),
    "plan": ("input", "classes", "points", "planning", "assignment"),
    "run": ("input", "model", "classes", "points", "planning", "assignment"),
}


def require(job: Job, command: str, path: str | Path) -> None:
    """Raise JobError if a section that `command` needs is absent."""
    for section in NEEDS[command]:
        if getattr(job, section) is None:
            raise JobError(f"{path}: {section}: section required by `riskflow {command}` is missing")
