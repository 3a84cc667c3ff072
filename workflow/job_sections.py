"""Job-file building blocks: the strict section base, the scheduler entry (a name, an address or a local cluster),
the adapt section and train.novelty."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field


class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class LocalCluster(Section):
    workers: int = Field(default=2, ge=1, le=1024)
    threads_per_worker: int = Field(default=1, ge=1, le=1024)
    memory_limit: str = "auto"
    gpus: int = Field(default=0, ge=0, le=1024, description="one worker per GPU, each with dask resource GPU=1")


class ClusterScheduler(Section):
    local_cluster: LocalCluster


SchedulerName = Literal["synchronous", "threads", "processes"]


def _remote(value: str) -> str:
    if not value.startswith(("tcp://", "tls://")):
        raise ValueError("must be a tcp://host:port or tls://host:port address")
    return value


def scheduler_kind(value: Any) -> str:
    """Which form a scheduler entry takes, so that an error names the fields of that form only."""
    if isinstance(value, dict):
        return "ClusterScheduler" if "local_cluster" in value else "RemoteScheduler"
    if isinstance(value, (ClusterScheduler, RemoteScheduler)):
        return type(value).__name__
    return "str"


class RemoteScheduler(Section):
    """A running dask.distributed scheduler, and how long to wait for it before giving up."""

    address: Annotated[str, AfterValidator(_remote)]
    connect_timeout_s: Annotated[float, Field(gt=0, le=600)] = 5.0


def scheduler_address(value: str) -> str:
    if value not in ("synchronous", "threads", "processes") and not value.startswith(("tcp://", "tls://")):
        raise ValueError(
            "must be synchronous, threads, processes, a tcp://host:port address, {address: ..., connect_timeout_s: ...} "
            "or {local_cluster: {...}}"
        )
    return value


class Adapt(Section):
    """Fine-tuning the job's checkpoint on input.sparse_labels (riskflow.perception.fine_tuning), the adapt stage."""

    steps: int = Field(default=100, ge=1, le=100_000, description="optimiser steps (100 of 4 × 256²: 128 CPU s, 66 s wall for the Dubai U-Net, fp32 on a quiet 2-core AMD EPYC)")
    batch_size: int = Field(default=4, ge=1, le=1024)
    window: int = Field(default=256, ge=32, le=4096, description="side of the windows centred on labelled pixels")
    lr: float = Field(default=3e-4, gt=0, allow_inf_nan=False)
    freeze_blocks: int = Field(default=3, ge=0, le=16, description="pretrained encoder: stem + this many blocks frozen")
    distill: float = Field(default=1.0, ge=0, description="weight of the KL to the starting model on unlabelled pixels")
    l2: float = Field(default=0.0, ge=0, description="weight of the L2 pull to the starting weights")
    holdout: float = Field(default=0.25, ge=0, lt=1, description="share of the features held out (whole) for early stopping and the temperature")
    validate_every: int = Field(default=25, ge=1, le=100_000, description="steps between held-out validations")
    min_pixels: int = Field(default=100, ge=1, description="fewest labelled pixels worth adapting to")
    self_training: bool = Field(default=False, description="also train on the starting model's confident predictions (class-balanced)")
    self_training_share: float = Field(default=0.2, gt=0, le=1, description="per class and batch, the most confident share pseudo-labelled")
    self_training_weight: float = Field(default=0.5, gt=0, description="weight of the pseudo-label loss")


class Novelty(Section):
    """How `riskflow train` fits the novelty statistics (riskflow.perception.novelty) at the end of training."""

    fit: bool = Field(default=True, description="fit them on the training images after training (and calibration)")
    shrinkage: float = Field(default=0.1, ge=0, le=1, description="class covariances shrunk towards their diagonal (1: diagonal); 0.1 chosen on Dubai tile 5")
    relative: bool = Field(default=False, description="relative Mahalanobis: minus the distance to one Gaussian over all classes")
    smoothing: float = Field(default=4.0, ge=0, le=16, description="Gaussian σ of the score map, in feature pixels (4 chosen on Dubai tile 5)")
    quantile: float = Field(default=0.99, gt=0.5, lt=1, description="the training pixels' quantile that novelty 1 stands for")
    layer: str = Field(default="classifier", description="whose features: the classifier's input, or a SegNet block's output (enc1…, dec4…, dec1)")
