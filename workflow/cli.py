"""The `riskflow` command line: synth, validate, train, infer, plan, run, inspect, report.

Exit status 0 on success; 2 on bad input, 1 when the work itself fails (a full
disk, a failed write); either way one line on stderr naming the file, key or
point at fault (a traceback only with --debug). Ctrl-C: status 130 and one line,
`riskflow CMD: interrupted`; finished work is kept for the rerun.
"""

from __future__ import annotations

import argparse
import errno
import os
import signal
import sys
import threading
import warnings
from pathlib import Path

from riskflow import __version__
from riskflow.raster import WRITING, GeoError

from .job import JobError, load_job

EXIT_BAD_INPUT = 2
EXIT_FAILED = 1
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as a shell reports a command stopped by Ctrl-C
SPACE_ERRNOS = (errno.ENOSPC, errno.EFBIG, errno.EDQUOT)


def _synth(args) -> int:
    from riskflow.synth import write_scene

    width, height = (args.size, args.size) if args.size else (args.width, args.height)
    if not width or not height:
        raise JobError("synth: give --size N or both --width W and --height H")
    files = write_scene(Path(args.out), width, height, args.seed, shift=args.shift)
    print(f"wrote {files.image} and {files.labels}" + (f" and {files.shift_mask}" if files.shift_mask else ""))
    return 0


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" + ("" if n == 1 else "s")


def _validate(args) -> int:
    from .checks import check_job, check_run_folder

    job = load_job(args.job)
    checked = check_job(job, args.job, "validate")
    check_run_folder(job, _out_dir(job, args))
    parts = [f"{args.job}: ok"]
    if args.deep:  # every data block of the mosaic and the ground truth decodes
        from riskflow.raster import check_blocks

        rasters = [p for p in (job.input.mosaic, job.input.labels) if p is not None] if job.input else []
        parts.append("every block decodes (" + ", ".join(f"{check_blocks(p):,} in {Path(str(p)).name}" for p in rasters) + ")")
    if checked.grid is not None:
        g = checked.grid
        parts.append(f"mosaic {g.width}×{g.height} px, {g.pixel_size:g} m/px, CRS {g.crs.to_string() if g.crs else None}")
        if checked.scale is not None:
            parts.append("pixel values {:g}–{:g} scaled to 0–255".format(*checked.scale))
    if checked.vehicles is not None:
        parts.append(f"{_count(len(checked.vehicles), 'vehicle')}, {_count(len(checked.demands), 'demand')} inside the raster")
    print("; ".join(parts))
    return 0


def _out_dir(job, args) -> Path:
    if getattr(args, "out", None):  # validate has no --out
        return Path(args.out).resolve()
    if job.output is not None:
        return job.output
    return (Path.cwd() / "outputs" / job.name).resolve()


def _run_stages(args, command: str) -> int:
    from .pipeline import run_job

    job = load_job(args.job)
    out = _out_dir(job, args)
    manifest = run_job(
        job, Path(args.job).resolve(), out, force=getattr(args, "force", False),
        from_stage=getattr(args, "from_stage", None), quiet=args.quiet, command=command,
    )
    if not args.quiet:
        ran = manifest.get("last_run", {})
        done = ", ".join(f"{k} {v['seconds']:.1f} s" + (" (skipped now: up to date)" if ran.get(k) == "skipped" else "")
                         for k, v in manifest["stages"].items())
        print(f"run folder: {out}\nstages: {done}")
    return 0


def _run(args) -> int:
    return _run_stages(args, "run")


def _infer(args) -> int:
    return _run_stages(args, "infer")


def _plan(args) -> int:
    return _run_stages(args, "plan")


def _train(args) -> int:
    from .job import require
    from .train import train_job

    job = load_job(args.job)
    require(job, "train", args.job)
    out = Path(args.out).resolve() if args.out else (job.model.checkpoint.parent if job.model else Path.cwd())
    if args.fit_novelty_only:
        from .train import fit_novelty_only

        info = fit_novelty_only(job, Path(args.job).resolve(), out)
        print(f"wrote novelty statistics into {out / 'model.pt'} in {info['seconds']:.0f} s "
              f"({info['images']} training images; novelty 1 = their {info['quantile']:g} quantile)")  # fmt: skip
        return 0
    metrics = train_job(job, Path(args.job).resolve(), out, quiet=args.quiet)
    best = metrics.get("best", {})
    print(f"wrote {out / 'model.pt'} in {metrics['seconds']:.0f} s; best validation: " + ", ".join(f"{k} {v:.3f}" for k, v in best.items() if isinstance(v, float)))
    return 0


def _inspect(args) -> int:
    from riskflow.recording import (
        MCAP_MAGIC,
        format_summary,
        is_complete,
        recover,
        summarize,
    )

    path = Path(args.mcap)
    if not path.exists():
        raise FileNotFoundError(f"{path}: file not found")
    if path.is_dir():
        raise ValueError(f"{path}: is a directory, not an MCAP file")
    with open(path, "rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise ValueError(f"{path}: not an MCAP file (it does not start with the MCAP magic bytes)")
    if args.recover:
        out = Path(args.recover_to) if args.recover_to else path.with_name(path.stem.removesuffix(".mcap") + ".recovered.mcap")
        n = recover(path, out)
        print(f"recovered {n} messages from {path} into {out}")
        path = out
    elif not is_complete(path):
        raise ValueError(f"{path}: MCAP file has no summary (its writer was killed?); try `riskflow inspect --recover {path}`")
    print(format_summary(summarize(path)))
    return 0


def _report(args) -> int:
    from .stages.report import report_run_dir

    outs = report_run_dir(Path(args.run_dir))
    print("\n".join(str(o) for o in outs))
    return 0


class Parser(argparse.ArgumentParser):
    """argparse with usage errors in one line (the subcommand parsers are of this class too)."""

    def error(self, message: str):
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (`{self.prog} --help` for usage)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="riskflow", description=__doc__.splitlines()[0])
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    parser.add_argument("--version", action="version", version=f"riskflow {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("synth", help="write a synthetic georeferenced scene (image.tif, labels.tif)")
    size = p.add_mutually_exclusive_group()
    size.add_argument("--size", type=int, help="square scene of N × N pixels")
    size.add_argument("--width", type=int, help="scene width in pixels (with --height)")
    p.add_argument("--height", type=int, help="scene height in pixels (with --width)")
    p.add_argument("--seed", type=int, default=0, help="scene seed (default 0)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--shift", action="store_true", help="add a domain-shift region (flood) the model never saw")
    p.set_defaults(func=_synth)

    p = sub.add_parser("validate", help="check a job and its inputs without running it")
    p.add_argument("job", help="job YAML file")
    p.add_argument("--deep", action="store_true", help="also decode every data block of the mosaic and ground truth (reads them in full)")
    p.set_defaults(func=_validate)

    def job_command(name: str, help: str, func, *, run: bool = False):
        p = sub.add_parser(name, help=help)
        p.add_argument("job", help="job YAML file")
        p.add_argument("--out", help="run folder (overrides the job's `output`)")
        p.add_argument("--quiet", action="store_true", help="no progress bars or chatter (the run log still records progress)")
        p.add_argument("--force", action="store_true", help="rerun every stage even if up to date")
        if run:
            from .stages import NAMES

            p.add_argument("--from", dest="from_stage", choices=NAMES, help="rerun from this stage on")
        p.set_defaults(func=func)
        return p

    p = sub.add_parser("train", help="train the segmentation network (train.arch) on the job's `train` sources → DIR/model.pt")
    p.add_argument("job", help="job YAML file with a `train` section")
    p.add_argument("--out", help="folder for model.pt and metrics.json (default: the folder of model.checkpoint)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--fit-novelty-only", action="store_true",
                   help="only fit the novelty statistics (train.novelty) on the training images into DIR/model.pt, weights unchanged")
    p.set_defaults(func=_train)

    job_command("infer", "MC-dropout inference: label, variance, samples, entropy, mutual_info COGs", _infer)
    job_command("plan", "cost maps, candidate paths, efficiency samples and assignments from inference rasters", _plan)
    job_command("run", "the whole job: synth, infer, cost, plan, sample, assign, evaluate, report", _run, run=True)

    p = sub.add_parser("inspect", help="channels, schemas, counts, time range and stage timings of a run.mcap")
    p.add_argument("mcap", help="MCAP file")
    p.add_argument("--recover", action="store_true", help="rebuild a valid file from one left by a killed writer")
    p.add_argument("--recover-to", help="where --recover writes (default: NAME.recovered.mcap)")
    p.set_defaults(func=_inspect)

    p = sub.add_parser("report", help="regenerate figures and summary of a run folder")
    p.add_argument("run_dir", help="run folder")
    p.set_defaults(func=_report)
    return parser


def _chain(e: BaseException) -> list[BaseException]:
    """The exception and the ones it was raised from or during, outermost first."""
    out: list[BaseException] = []
    while e is not None and all(e is not x for x in out):
        out.append(e)
        e = e.__cause__ or e.__context__
    return out


def _first_line(e: BaseException) -> str:
    text = str(e).replace(" See previous exception for details.", "").strip()
    return text.splitlines()[0] if text else type(e).__name__


def _space_problem(folder: Path) -> str | None:
    """Why writes in `folder` fail for lack of space, if they do: a full disk or a file-size limit."""
    import resource

    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    st = os.statvfs(folder)
    free = st.f_bavail * st.f_frsize
    if free < 16 << 20:
        return f"the disk is full, {free / 2**20:.1f} MiB free"
    soft = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    if soft != resource.RLIM_INFINITY:
        return f"files are limited to {soft:,} bytes by ulimit -f"
    return None


def _failure(e: BaseException) -> str:
    """One line for a command that failed for a reason other than its input: the file it was writing and why."""
    chain = _chain(e)
    notes = [n[len(WRITING) :] for x in chain for n in getattr(x, "__notes__", ()) if n.startswith(WRITING)]
    oserrors = [x for x in chain if isinstance(x, OSError)]
    if not notes and not oserrors:
        return f"{type(e).__name__}: {_first_line(e)} (`riskflow --debug ...` shows the traceback)"
    where = notes[0] if notes else next((x.filename for x in oserrors if x.filename), None)
    code = next((x.errno for x in oserrors if x.errno), None)
    line = f"cannot write {where}" if where else "I/O error"
    line += f": {os.strerror(code) if code else _first_line(e).rstrip('.')}"
    space = _space_problem(Path(where).parent if where else Path.cwd()) if code in (None, *SPACE_ERRNOS) else None
    return line + (f" ({space}); make room and rerun: finished work is kept" if space else "")


def main(argv: list[str] | None = None) -> int:
    # GDAL's block cache defaults to 5% of RAM and grows with the rasters read; bound it (MB), here and
    # in every worker process started from here, so memory follows the tile size, not the mosaic.
    os.environ.setdefault("GDAL_CACHEMAX", "128")
    from rasterio.errors import NotGeoreferencedWarning

    # A raster without georeferencing is refused by the checks, or read on an explicit nominal grid.
    warnings.simplefilter("ignore", NotGeoreferencedWarning)
    parser = build_parser()
    args = parser.parse_args(argv)
    interrupts: list[int] = []
    previous = _note_interrupts(interrupts)
    error = None  # the one line of a failure
    try:
        status = args.func(args)
    except KeyboardInterrupt:
        status = EXIT_INTERRUPTED
    except (JobError, GeoError, ValueError, FileNotFoundError) as e:
        if args.debug and not interrupts:
            raise
        status, error = EXIT_BAD_INPUT, _first_line(e)
    except Exception as e:  # a full disk, a failed write, a bug: still one line, the traceback with --debug
        if args.debug and not interrupts:
            raise
        status, error = EXIT_FAILED, _failure(e)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    if interrupts or status == EXIT_INTERRUPTED:  # never ignored, whatever became of the KeyboardInterrupt
        print(f"riskflow {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    if error is not None:
        print(f"riskflow {args.command}: error: {error}", file=sys.stderr)
    return status


def _note_interrupts(interrupts: list[int]):
    """SIGINT raises KeyboardInterrupt, as Python's default does, and is noted in `interrupts`: a command
    interrupted exits 130 even where the exception was swallowed on the way or surfaced as another
    error (a worker stopped by it). The previous handler, or None off the main thread or where SIGINT is
    ignored (a background job of a script, nohup: it stays ignored)."""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        return None

    def on_sigint(signum, frame):
        interrupts.append(signum)
        raise KeyboardInterrupt

    return signal.signal(signal.SIGINT, on_sigint)


if __name__ == "__main__":
    sys.exit(main())
