"""Where batch jobs run: a local process pool, or a Dask distributed cluster."""

from __future__ import annotations

import concurrent.futures
import contextlib
import multiprocessing
import signal
from collections.abc import Callable, Iterator, Sequence
from typing import Any, Protocol, TypeVar

from ratkf_cli.batch.security import TlsFiles, connect_error, scheduler_security
from ratkf_cli.errors import ConfigError

__all__ = ["DaskExecutor", "Executor", "ProcessPoolExecutor", "make_executor"]

J = TypeVar("J")
R = TypeVar("R")


class Executor(Protocol):
    """Runs a function over jobs, yielding ``(index, result)`` as results complete.

    ``shares_cwd`` is false when the jobs run on other machines (a remote Dask
    scheduler's workers), whose working directory is not this one: the batch then gives
    them absolute paths.
    """

    description: str
    shares_cwd: bool

    def run_unordered(self, fn: Callable[[J], R], jobs: Sequence[J]) -> Iterator[tuple[int, R]]:
        """Yield ``(index into jobs, fn(job))`` in completion order."""
        ...


class ProcessPoolExecutor:
    """A local pool of ``workers`` processes (spawned, so OpenCV's threads are safe).

    Args:
        workers: number of worker processes (at least 1).
    """

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise ConfigError(f"--workers must be at least 1, got {workers!r}")
        self.workers = workers
        self.description = f"process pool ({workers} workers)"
        self.shares_cwd = True

    def run_unordered(self, fn: Callable[[J], R], jobs: Sequence[J]) -> Iterator[tuple[int, R]]:
        """Yield ``(index, fn(job))`` as the pool finishes jobs."""
        if not jobs:
            return
        context = multiprocessing.get_context("spawn")
        workers = min(self.workers, len(jobs))
        pool = concurrent.futures.ProcessPoolExecutor(
            workers, mp_context=context, initializer=_worker_signals
        )
        try:
            # the workers start with SIGINT blocked (a Ctrl-C reaches them too, while they
            # import, before the initializer runs); this process gets it once submitted
            masking = hasattr(signal, "pthread_sigmask")  # POSIX
            old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT}) if masking else ()
            try:
                futures = {pool.submit(fn, job): i for i, job in enumerate(jobs)}
            finally:
                if masking:
                    signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
            for future in concurrent.futures.as_completed(futures):
                yield futures[future], future.result()
        except BaseException:
            # interrupted (or the consumer stopped): drop the queued jobs and stop the
            # running ones, whose writers then remove their partial outputs
            processes = list((getattr(pool, "_processes", None) or {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            for process in processes:
                with contextlib.suppress(OSError, ValueError):
                    process.terminate()
            pool.shutdown(wait=True)
            raise
        pool.shutdown(wait=True)


class _WorkerStopped(SystemExit):
    """SIGTERM in a batch worker: unwinds the job so that its writer removes its output
    (a SystemExit, so that a worker stopped between jobs exits without a traceback)."""


def _raise_worker_stopped(signum: int, frame: object) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise _WorkerStopped(128 + signum)


def _worker_signals() -> None:
    """Pool initializer: SIGTERM (sent by the parent when interrupted) unwinds the job;
    SIGINT (Ctrl-C reaches the whole process group) is left to the parent."""
    signal.signal(signal.SIGTERM, _raise_worker_stopped)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class DaskExecutor:
    """Jobs on a Dask distributed cluster (``pip install ratkf[dask]``).

    Args:
        address: ``tls://host:port`` (or ``tcp://host:port``) of a running scheduler, or
            ``local`` to start a :class:`distributed.LocalCluster` of ``workers``
            processes on 127.0.0.1 for this batch.
        workers: worker processes of the local cluster.
        tls: the client's certificate files for a ``tls://`` scheduler; ``None`` to take
            them from Dask's configuration (see
            :func:`ratkf_cli.batch.security.scheduler_security`).

    The workers must have ratkf installed and see the input and output paths (a shared
    file system on a real cluster).

    Raises:
        ConfigError: Dask is not installed, or the TLS settings are incomplete or name a
            missing file (checked here, before any connection).
    """

    def __init__(self, address: str, workers: int, tls: TlsFiles | None = None) -> None:
        try:
            import distributed  # noqa: F401
        except ImportError as err:
            raise ConfigError(
                "--scheduler needs Dask distributed: pip install 'ratkf[dask]'"
            ) from err
        if workers < 1:
            raise ConfigError(f"--workers must be at least 1, got {workers!r}")
        self.address = address
        self.workers = workers
        self.security = scheduler_security(address, tls)
        self.shares_cwd = address == "local"
        where = f"local cluster ({workers} workers)" if address == "local" else address
        self.description = f"dask {where}"

    def _client(self) -> tuple[Any, Any]:
        from distributed import Client, LocalCluster

        if self.address == "local":
            cluster = LocalCluster(
                n_workers=self.workers,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address=None,
            )
            return Client(cluster), cluster
        extra = {"security": self.security} if self.security is not None else {}
        try:  # timeout: Dask's distributed.comm.timeouts.connect (30 s by default)
            return Client(self.address, **extra), None
        except (OSError, TimeoutError, ValueError) as err:  # ValueError: tornado's TLS start
            raise ConfigError(connect_error(self.address, err)) from err

    def run_unordered(self, fn: Callable[[J], R], jobs: Sequence[J]) -> Iterator[tuple[int, R]]:
        """Submit every job to the cluster; yield ``(index, result)`` as they finish."""
        if not jobs:
            return
        from distributed import as_completed

        client, cluster = self._client()
        try:
            futures = [client.submit(fn, job, pure=False) for job in jobs]
            index = {f.key: i for i, f in enumerate(futures)}
            for future in as_completed(futures):
                yield index[future.key], future.result()
        finally:
            client.close()
            if cluster is not None:
                cluster.close()


def make_executor(workers: int, scheduler: str | None, tls: TlsFiles | None = None) -> Executor:
    """The process pool, or a Dask executor when ``scheduler`` is given.

    Raises:
        ConfigError: TLS files without a ``tls://`` scheduler (see :class:`DaskExecutor`).
    """
    if scheduler is None:
        if tls is not None:
            raise ConfigError("--tls-ca-file, --tls-cert and --tls-key need a tls:// --scheduler")
        return ProcessPoolExecutor(workers)
    return DaskExecutor(scheduler, workers, tls)
