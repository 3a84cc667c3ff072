"""Where tasks run: dask's local schedulers or a dask.distributed cluster, behind one `map`.

Tasks are plain top-level functions of picklable arguments; each reads its own
inputs by path, so no pixels pass through the scheduler. The driver learns of
each finished task through `on_done` (dask's local callbacks, or distributed's
`as_completed`), which is how progress and the MCAP record are fed.

Ctrl-C reaches the driver alone: a process pool's workers start with SIGINT
blocked (a terminal sends it to the whole process group; a worker caught by it
while importing, idle or mid-task printed its traceback), and on the driver's
KeyboardInterrupt they are terminated at once, as a kill would, which every
task's atomic writes survive.
"""

from __future__ import annotations

import os
import signal
import socket
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from multiprocessing.context import SpawnContext, SpawnProcess
from typing import Any
from urllib.parse import urlsplit

import dask
from dask.callbacks import Callback

from .job import ClusterScheduler, JobError, RemoteScheduler

CONNECT_TIMEOUT_S = 5.0  # for a plain tcp:// address; {address, connect_timeout_s} sets another
DASK_PORT = 8786


def remote_address(spec) -> tuple[str, float] | None:
    """(address, connect timeout in s) of a remote dask scheduler, or None for a scheduler on this machine."""
    if isinstance(spec, RemoteScheduler):
        return spec.address, spec.connect_timeout_s
    if isinstance(spec, str) and spec.startswith(("tcp://", "tls://")):
        return spec, CONNECT_TIMEOUT_S
    return None


def check_reachable(spec, path) -> None:
    """A remote scheduler must accept a TCP connection within its timeout, before any work (dask would wait 30 s)."""
    found = remote_address(spec)
    if found is None:
        return
    address, timeout = found
    try:
        u = urlsplit(address)
        host, port = u.hostname, u.port or DASK_PORT
    except ValueError as e:
        raise JobError(f"{path}: scheduler: {address} is not a valid address ({e})") from None
    if not host:
        raise JobError(f"{path}: scheduler: {address} names no host")
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as e:
        reason = "timed out" if isinstance(e, TimeoutError) else (e.strerror or str(e))
        raise JobError(
            f"{path}: scheduler: cannot reach the dask scheduler at {address} within {timeout:g} s ({reason}); "
            "start it (dask scheduler) or fix the address"
        ) from None


def _worker_setup(threads: int) -> None:
    """Pin torch/BLAS intra-op threads on a worker so workers don't oversubscribe the cores."""
    os.environ["OMP_NUM_THREADS"] = str(threads)
    try:
        import torch

        torch.set_num_threads(threads)
    except ImportError:  # pragma: no cover - torch is a dependency
        pass


def _pool_worker_setup(threads: int) -> None:
    """A process pool worker: SIGINT ignored (it started blocked, see _QuietProcess), threads pinned."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    _worker_setup(threads)


class _QuietProcess(SpawnProcess):
    """A spawned process that starts with SIGINT blocked (the mask is inherited through exec), so a Ctrl-C
    during its start-up never reaches it; the driver's own SIGINT is only deferred to the end of start()."""

    def start(self) -> None:
        # pthread_sigmask runs pending handlers: a KeyboardInterrupt from it must still leave the mask as it was
        was_blocked = signal.SIGINT in signal.pthread_sigmask(signal.SIG_BLOCK, ())
        try:
            signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
            super().start()
        finally:
            if not was_blocked:
                signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


class _PoolContext(SpawnContext):
    """multiprocessing's spawn with _QuietProcess, remembering every process so that an interrupt can stop them."""

    def __init__(self) -> None:
        super().__init__()
        self.processes: list[SpawnProcess] = []

    def Process(self, *args, **kwargs) -> SpawnProcess:  # noqa: N802 - multiprocessing's name
        p = _QuietProcess(*args, **kwargs)
        self.processes.append(p)
        return p


def _stop_pool(pool: ProcessPoolExecutor, ctx: _PoolContext) -> None:
    """Cancel what is queued and terminate the workers now (SIGTERM: no traceback), not after their tasks."""
    pool.shutdown(wait=False, cancel_futures=True)
    started = [p for p in ctx.processes if p.pid is not None]
    for p in started:
        if p.exitcode is None:
            p.terminate()
    for p in started:
        p.join(10)


class Scheduler:
    """A context manager owning the dask scheduler of one run."""

    def __init__(self, spec: str | ClusterScheduler | RemoteScheduler, *, gil_heavy_processes: bool = True):
        self.remote = remote_address(spec)
        self.spec = self.remote[0] if self.remote else spec
        self.client = None
        self.cluster = None
        self.gil_heavy_processes = gil_heavy_processes

    @property
    def name(self) -> str:
        if isinstance(self.spec, ClusterScheduler):
            return "local_cluster"
        return self.spec

    @property
    def distributed(self) -> bool:
        return self.client is not None

    @property
    def dashboard(self) -> str | None:
        return getattr(self.client, "dashboard_link", None) if self.client else None

    def __enter__(self) -> Scheduler:
        if isinstance(self.spec, ClusterScheduler) or self.spec.startswith(("tcp://", "tls://")):
            from distributed import Client, LocalCluster

            if isinstance(self.spec, ClusterScheduler):
                lc = self.spec.local_cluster
                self.cluster = LocalCluster(
                    n_workers=lc.gpus or lc.workers,
                    threads_per_worker=lc.threads_per_worker,
                    memory_limit=lc.memory_limit,
                    processes=True,
                    host="127.0.0.1",
                    dashboard_address="127.0.0.1:0",
                    resources={"GPU": 1} if lc.gpus else None,
                )
                self.client = Client(self.cluster)
                if lc.gpus:  # one GPU per worker, before any CUDA context exists there
                    for i, addr in enumerate(sorted(self.client.scheduler_info()["workers"])):
                        self.client.run(os.environ.__setitem__, "CUDA_VISIBLE_DEVICES", str(i), workers=[addr])
            else:
                self.client = Client(self.spec, timeout=f"{self.remote[1]}s")
            # One torch/OpenMP thread per worker thread: the Nanny's OMP_NUM_THREADS=1 is what we want,
            # made explicit for torch too, so that workers never oversubscribe the cores.
            self.client.run(_worker_setup, 1)
        return self

    def __exit__(self, *exc) -> None:
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    def map(
        self,
        fn: Callable,
        items: Sequence[tuple],
        *,
        on_done: Callable[[int, Any], None] | None = None,
        name: str = "task",
        gil_heavy: bool = False,
        resources: dict[str, float] | None = None,
    ) -> list:
        """Run fn(*item) for every item; call on_done(index, result) in the driver as each finishes.

        `gil_heavy` tasks (pure-Python or GIL-holding C code such as skimage's MCP)
        go to processes when the job asked for threads.
        """
        if not items:
            return []
        keys = [f"{name}-{i}" for i in range(len(items))]
        if self.client is not None:
            from distributed import as_completed

            futures = [
                self.client.submit(fn, *args, key=k, retries=2, resources=resources, pure=False)
                for k, args in zip(keys, items)
            ]
            index = {f.key: i for i, f in enumerate(futures)}
            results: list = [None] * len(items)
            for fut in as_completed(futures):
                i = index[fut.key]
                results[i] = fut.result()
                if on_done:
                    on_done(i, results[i])
            return results

        scheduler = self.spec
        if gil_heavy and scheduler == "threads" and self.gil_heavy_processes:
            scheduler = "processes"
        tasks = [dask.delayed(fn, pure=False, name=k)(*args) for k, args in zip(keys, items)]
        key_index = {t.key: i for i, t in enumerate(tasks)}

        def posttask(key, result, dsk, state, worker_id):
            if on_done and key in key_index:
                on_done(key_index[key], result)

        kwargs: dict[str, Any] = {"scheduler": scheduler}
        pool = None
        if scheduler == "processes":
            ctx = _PoolContext()
            pool = kwargs["pool"] = ProcessPoolExecutor(
                max_workers=os.cpu_count() or 1, mp_context=ctx, initializer=_pool_worker_setup, initargs=(1,)
            )
        try:
            with Callback(posttask=posttask):
                return list(dask.compute(*tasks, **kwargs))
        except (KeyboardInterrupt, SystemExit):  # Ctrl-C, or SIGTERM through the recorder: stop the workers now
            if pool is not None:
                _stop_pool(pool, ctx)
            raise
        finally:
            if pool is not None:
                pool.shutdown()
