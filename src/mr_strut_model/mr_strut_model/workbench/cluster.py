"""Where independent jobs run: in this process, in local worker processes, or on a Dask cluster.

One :class:`Runner` maps a module-level function over a list of items and returns the results in
the items' order, whichever runs them:

* ``serial``: in this process, one after the other;
* ``processes`` (the default for more than one item): forked local worker processes, one
  simulation thread each, as many as there are cores (``--jobs`` or ``MR_STRUT_JOBS`` to change
  it).  A worker leaves Ctrl-C to this process, which stops the workers and says so in one line;
* ``dask``: the Dask distributed scheduler at ``--scheduler ADDRESS`` or
  ``DASK_SCHEDULER_ADDRESS`` (docs/workbench.md, "A cluster"), for a fleet of campaigns that one
  machine cannot take.  Each job is a pure function of its item: a worker lost mid-run has its
  jobs run again elsewhere (Dask's own retry), and the result does not change.

The same job gives the same numbers wherever it runs (to 1e-12; the last digits may differ
between machines of other CPUs): a job simulates in one thread and runs its linear algebra in one
thread (``threads.one_blas_thread``, as every workbench command does), and the plug-in effects
loaded in this process (``--effects-from``) are loaded again by path in a Dask worker before its
job starts (the worker must see the same files; a local worker inherits them).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

from ..interrupts import stop_workers_now, worker_leaves_interrupts_to_parent, workers_start_blocked
from .loading import WorkbenchError
from .threads import one_blas_thread

#: how long a Dask client waits for the scheduler before the command gives up [s]
CONNECT_TIMEOUT_S = 20.0


def scheduler_address(arg: str | None = None) -> str | None:
    """The Dask scheduler to use: the command line's, else ``DASK_SCHEDULER_ADDRESS``, else None."""
    addr = (arg or os.environ.get("DASK_SCHEDULER_ADDRESS") or "").strip()
    return addr or None


def _local_jobs(jobs: int | None) -> int:
    env = os.environ.get("MR_STRUT_JOBS", "")
    if jobs is None and env.strip().isdigit():
        jobs = int(env)
    return max(1, jobs if jobs is not None else (os.cpu_count() or 1))


def _loaded_plugin_files() -> list[str]:
    from .. import plugins

    return sorted(str(p) for p in plugins._loaded_files)


def _call(fn: Callable[..., Any], shared: Any, item: Any) -> Any:
    return fn(item) if shared is _NOTHING else fn(shared, item)


def _job(fn: Callable[..., Any], plugin_files: Sequence[str], shared: Any, item: Any) -> Any:
    """One job as a Dask worker runs it: one simulation thread, this command's plug-ins loaded."""
    os.environ["MR_STRUT_WORKERS"] = "1"
    one_blas_thread()
    if plugin_files:
        from .. import plugins

        plugins.load_from(list(plugin_files))
    return _call(fn, shared, item)


class _Nothing:
    def __repr__(self) -> str:
        return "<no shared argument>"

    def __reduce__(self) -> str:  # pickled by name: a worker's copy is the worker's singleton
        return "_NOTHING"


_NOTHING = _Nothing()


def _local_worker_start() -> None:
    worker_leaves_interrupts_to_parent()
    os.environ["MR_STRUT_WORKERS"] = "1"
    one_blas_thread()


@dataclass
class Runner:
    """Runs ``fn(item)`` for each item: ``kind`` is ``serial``, ``processes`` or ``dask``."""

    kind: str = "serial"
    jobs: int = 1
    address: str | None = None
    _client: Any = field(default=None, repr=False)

    def describe(self) -> str:
        if self.kind == "dask":
            return f"on the Dask cluster at {self.address}"
        if self.kind == "processes":
            return f"in {self.jobs} local worker processes"
        return "in this process"

    def map(self, fn: Callable[..., Any], items: Sequence[Any], shared: Any = _NOTHING) -> list[Any]:
        """``[fn(item) for item in items]`` (``fn(shared, item)`` with ``shared``: an argument
        common to every job, such as the campaign, sent to each worker once), wherever the runner
        runs them; the first job's exception is raised here, after the others have been stopped."""
        items = list(items)
        if self.kind == "dask":
            return self._map_dask(fn, items, shared)
        if self.kind == "processes" and len(items) > 1 and self.jobs > 1:
            return self._map_processes(fn, items, shared)
        return [_call(fn, shared, item) for item in items]

    def _map_processes(self, fn: Callable[..., Any], items: list[Any], shared: Any) -> list[Any]:
        import multiprocessing

        # forked: the workers inherit the loaded plug-ins and compiled kernels
        ctx = multiprocessing.get_context("fork")
        pool = ProcessPoolExecutor(max_workers=min(self.jobs, len(items)), mp_context=ctx,
                                   initializer=_local_worker_start)
        try:
            with workers_start_blocked():
                futures = [pool.submit(_call, fn, shared, item) for item in items]
            out = [f.result() for f in futures]
        except BaseException:
            stop_workers_now(pool)
            raise
        pool.shutdown(wait=True)
        return out

    def _connect(self) -> Any:
        if self._client is None:
            try:
                from distributed import Client
            except ImportError:  # pragma: no cover - a requirement of the workbench
                raise WorkbenchError("--scheduler: the 'distributed' package is not installed") from None
            try:
                self._client = Client(self.address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
            except (OSError, TimeoutError, ValueError) as exc:
                why = (str(exc).splitlines() or [type(exc).__name__])[0]
                raise WorkbenchError(f"--scheduler {self.address}: no Dask scheduler answers there ({why})") from None
        return self._client

    def _map_dask(self, fn: Callable[..., Any], items: list[Any], shared: Any) -> list[Any]:
        client = self._connect()
        plugin_files = _loaded_plugin_files()
        futures: list[Any] = []
        try:
            if shared is not _NOTHING:
                shared = client.scatter(shared, broadcast=True, hash=False)
            futures = [client.submit(_job, fn, plugin_files, shared, item, pure=False) for item in items]
            return client.gather(futures)
        except BaseException:
            client.cancel(futures)
            raise

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None

    def __enter__(self) -> "Runner":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def make_runner(scheduler: str | None = None, jobs: int | None = None, n_items: int = 2) -> Runner:
    """The runner a command asked for: Dask when a scheduler is named (``--scheduler`` or
    ``DASK_SCHEDULER_ADDRESS``), else local worker processes for more than one item, else this
    process."""
    addr = scheduler_address(scheduler)
    if addr is not None:
        return Runner("dask", address=addr)
    n = _local_jobs(jobs)
    if n > 1 and n_items > 1:
        return Runner("processes", jobs=n)
    return Runner("serial")


__all__ = ["Runner", "make_runner", "scheduler_address"]
