"""Running precomputation chunks on a Dask cluster (``--scheduler tcp://HOST:8786``, ``--workers N``).

The driver (:mod:`allfreq.precompute`) stays where it is: it plans the chunks, saves each result as it arrives
(so the resume rules do not change) and assembles the file. What runs on the workers is the pure part of a
chunk: given the pass's *context* (the scene's triangles, the chunked meshes, the factorizations and settings,
broadcast to every worker once per pass) and a chunk ``(object, start, stop)``, cast its rays and return its
compressed transport. A worker builds its ray engine once per context and keeps it.

A chunk's result does not depend on where it ran (the kernels are deterministic and the bounce pass seeds its
rays per chunk), and the file is assembled in chunk order, not in arrival order, so a cluster run writes the
same arrays, bit for bit, as a single process. Dask recomputes the chunks of a worker lost mid-run elsewhere.

>>> from allfreq.cluster import parse_workers
>>> parse_workers(None, 0) is None
True
"""

from __future__ import annotations

import os
import pickle
from collections.abc import Callable, Iterable
from typing import Any

from .errors import AllfreqError

__all__ = ["DaskRunner", "parse_workers", "CONNECT_TIMEOUT_S", "probe", "worker_context"]

#: Seconds to wait for a scheduler (and its first worker) before giving up with a one-line error; the
#: environment variable ``ALLFREQ_DASK_TIMEOUT`` overrides it.
CONNECT_TIMEOUT_S = 10


def _timeout() -> float:
    try:
        return float(os.environ.get("ALLFREQ_DASK_TIMEOUT", CONNECT_TIMEOUT_S))
    except ValueError:
        return float(CONNECT_TIMEOUT_S)

_CONTEXTS: dict[str, Any] = {}  # on a worker: the last context's ray engine, keyed by the context's token


def parse_workers(scheduler: str | None, workers: int) -> tuple[str | None, int] | None:
    """``(scheduler address or None, local worker processes)``, or None for the single-process path."""
    if scheduler and workers:
        raise AllfreqError("--scheduler and --workers each choose the cluster: give one of them")
    if workers < 0:
        raise AllfreqError(f"--workers {workers} must be at least 1")
    if not scheduler and not workers:
        return None
    return scheduler or None, int(workers)


def probe() -> str:
    """Run on every worker before any chunk: the allfreq version it imports (a worker without it fails here)."""
    from ._version import __version__

    return __version__


def worker_context(token: str, make: Callable[[], Any]) -> Any:
    """The object ``make()`` builds (a ray engine), built once per worker process for the context ``token``."""
    if token not in _CONTEXTS:
        _CONTEXTS.clear()  # one pass at a time: free the previous pass's engine
        _CONTEXTS[token] = make()
    return _CONTEXTS[token]


class DaskRunner:
    """Chunks on a Dask cluster: an existing one (``scheduler``) or a local one of ``workers`` processes.

    Parameters
    ----------
    scheduler : str, optional
        ``tcp://HOST:PORT`` of a running ``dask scheduler``.
    workers : int
        Start a ``LocalCluster`` of this many worker processes (one thread each) instead.

    Raises
    ------
    AllfreqError
        Dask is not installed, the scheduler cannot be reached, there are no workers, or a worker cannot import
        allfreq (or has another version of it).
    """

    def __init__(self, scheduler: str | None = None, workers: int = 0) -> None:
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError as exc:
            raise AllfreqError(f"--scheduler/--workers need Dask's distributed package ({exc})") from None
        self.cluster = None
        try:
            if scheduler:
                self.client = Client(scheduler, timeout=_timeout())
            else:
                self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                            dashboard_address=None, silence_logs=50)
                self.client = Client(self.cluster, timeout=_timeout())
        except (OSError, TimeoutError, ValueError) as exc:
            self.close()
            where = scheduler or f"a local cluster of {workers} processes"
            raise AllfreqError(f"cannot reach the Dask scheduler at {where} ({type(exc).__name__}: "
                               f"{' '.join(str(exc).split())[:200]})") from None
        self.address = scheduler or self.client.scheduler.address
        try:
            self.client.wait_for_workers(1, timeout=_timeout())
        except (OSError, TimeoutError) as exc:
            self.close()
            raise AllfreqError(f"the Dask scheduler at {self.address} has no workers ({exc})") from None
        self._check_workers()
        self.bytes_sent = 0  # broadcast contexts, pickled
        self.bytes_back = 0  # chunk results, as arrays
        self.chunks = 0

    def _check_workers(self) -> None:
        from ._version import __version__

        try:
            versions = self.client.run(probe, on_error="return")
        except Exception as exc:  # noqa: BLE001 - distributed raises many kinds here
            self.close()
            raise AllfreqError(f"the Dask workers at {self.address} cannot run allfreq ({exc})") from None
        for addr, v in versions.items():
            if isinstance(v, BaseException) or v != __version__:
                self.close()
                what = (f"cannot import allfreq ({type(v).__name__}: {v})" if isinstance(v, BaseException)
                        else f"has allfreq {v}, this is {__version__}")
                raise AllfreqError(f"Dask worker {addr} {what}: install the same allfreq on every worker")

    @property
    def n_workers(self) -> int:
        return len(self.client.scheduler_info().get("workers", {}))

    def label(self) -> str:
        return f"dask {self.n_workers} worker{'s' if self.n_workers != 1 else ''}"

    def map(self, fn: Callable[[Any, Any], dict], context: Any, items: Iterable, on_result: Callable) -> None:
        """Run ``fn(context, item)`` for every item on the cluster; ``on_result(item, result)`` as each finishes.

        The context goes to every worker once (``scatter(broadcast=True)``); the tasks carry only the item.
        """
        from dask.distributed import as_completed

        items = list(items)
        if not items:
            return
        self.bytes_sent += len(pickle.dumps(context, protocol=pickle.HIGHEST_PROTOCOL))
        (ctx,) = self.client.scatter([context], broadcast=True, hash=False)  # a list: a dict would be split
        futures = {self.client.submit(fn, ctx, item, pure=False, retries=2): item for item in items}
        try:
            for fut in as_completed(futures):
                result = fut.result()
                self.bytes_back += sum(getattr(v, "nbytes", 0) for v in result.values())
                self.chunks += 1
                on_result(futures[fut], result)
        finally:
            for fut in futures:
                fut.cancel()
            ctx.release()

    def close(self) -> None:
        for thing in (getattr(self, "client", None), self.cluster):
            if thing is not None:
                try:
                    thing.close()
                except Exception:  # noqa: BLE001 - closing a half-made cluster
                    pass
        self.cluster = None
