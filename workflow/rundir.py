"""The run folder: atomic outputs, manifest.json, and which stages are already done.

A stage is done when its outputs exist and the manifest records the same
fingerprint for it: a hash of the settings it reads, the hashes of its input
files and the fingerprints of the stages before it. Anything else reruns.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

from riskflow.jsonable import jsonable
from riskflow.raster import atomic_path, is_virtual, local_file


def write_text(path: Path, text: str) -> None:
    """Write a text file atomically."""
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())


def write_json(path: Path, obj: Any) -> None:
    """Write JSON atomically (NaN/inf become null)."""
    write_text(path, json.dumps(jsonable(obj), indent=2, allow_nan=False) + "\n")


def file_hash(path: Path) -> str:
    """blake2b of a file's bytes (inputs are hashed once per run and recorded in the manifest)."""
    h = hashlib.blake2b(digest_size=16)
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def input_hash(path: str | Path) -> str:
    """The hash of an input: its bytes; for a GDAL virtual path, the path and its archive's bytes or dataset metadata.

    A remote mosaic (/vsicurl/, /vsis3/) is not read twice to hash it: its path, size, CRS, transform and
    tags stand for it, so a remote file replaced by another of the same shape at the same path is not
    noticed (give it a new path, or run with --force).
    """
    if not is_virtual(path):
        return file_hash(Path(path))
    local = local_file(path)
    if local is not None and local.is_file():
        return fingerprint(path, file_hash(local))
    import rasterio

    with rasterio.open(path) as ds:
        return fingerprint(path, {k: str(v) for k, v in ds.profile.items()}, ds.tags())


def fingerprint(*parts: Any) -> str:
    """A stable hash of JSON-able settings and upstream fingerprints."""
    text = json.dumps(jsonable(parts), sort_keys=True, default=str)
    return hashlib.blake2b(text.encode(), digest_size=16).hexdigest()


WORK_FILES = (".*.partial", ".*.strips.tif")  # atomic_path's temporaries; write_float_cog's working GeoTIFFs


class RunDir:
    """One run folder and its manifest (the caller holds the folder's lock: workflow.lock.hold)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        self.manifest_path = self.path / "manifest.json"
        self.manifest: dict[str, Any] = {"stages": {}}
        if self.manifest_path.exists():
            try:
                self.manifest = json.loads(self.manifest_path.read_text())
            except (OSError, json.JSONDecodeError):
                self.manifest = {"stages": {}}  # a manifest that cannot be read proves nothing: rerun all
        self.manifest.setdefault("stages", {})

    def file(self, name: str) -> Path:
        """A path inside the run folder; refuses names that would escape it."""
        p = (self.path / name).resolve()
        if self.path.resolve() not in p.parents and p != self.path.resolve():
            raise ValueError(f"output name {name!r} would write outside the run folder {self.path}")
        return p

    def is_done(self, stage: str, fp: str) -> bool:
        rec = self.manifest["stages"].get(stage)
        return bool(rec and rec.get("fingerprint") == fp and all(self.file(o).exists() for o in rec.get("outputs", [])))

    def mark_done(self, stage: str, fp: str, outputs: list[str], seconds: float, **info: Any) -> None:
        self.manifest["stages"][stage] = {
            "fingerprint": fp,
            "outputs": outputs,
            "seconds": round(seconds, 3),
            "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            **info,
        }
        self.save()

    def remove_temporaries(self, folders: tuple[str, ...] = ()) -> None:
        """Delete what a killed run left mid-write: hidden temporaries and the work `folders` (never reused).

        A half-written GeoTIFF left in a work folder would otherwise make GDAL fail on every later
        run (it opens an existing file to delete it before creating a new one).
        """
        for pattern in WORK_FILES:
            for p in self.path.rglob(pattern):
                p.unlink(missing_ok=True)
        for name in folders:
            shutil.rmtree(self.file(name), ignore_errors=True)

    def forget(self, stage: str) -> None:
        self.manifest["stages"].pop(stage, None)

    def save(self) -> None:
        write_json(self.manifest_path, self.manifest)
