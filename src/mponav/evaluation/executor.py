"""Independent tasks (seeds, trials, sweep cells) run serially or fanned out on Dask.

``make_executor(scheduler)`` takes what a user types after ``--scheduler``:

- ``"none"``: serial, in this process; needs nothing beyond mponav's own dependencies;
- ``"local"`` (the default of ``mponav report``): a ``distributed.LocalCluster`` on this
  machine, one single-threaded worker process per core (numba kernels hold the GIL);
- ``"tcp://HOST:PORT"`` (or any address ``distributed.Client`` takes): an existing cluster,
  whose workers must have the same mponav installed.

``executor.map(fn, tasks, desc=...)`` returns ``[fn(**task) for task in tasks]`` in the order
of ``tasks``, whatever the order they finish in, so a Dask run gives the very numbers of a
serial run (every task is a pure function of its arguments: seeded, no shared state).  A
progress bar (tqdm on a terminal, a plain line every few seconds off one) counts tasks.

Dask is the optional extra ``mponav[cluster]``.  Asked for ``local`` without it, the
executor runs serially and says so in ``executor.note``; asked for an address without it,
it raises :class:`~mponav.errors.ConfigError`.
"""

from __future__ import annotations

import os
import sys
import time
import warnings
from collections.abc import Callable, Sequence

from mponav.errors import ConfigError

__all__ = ["Executor", "make_executor"]

#: a plain progress line at most this often (s) when stderr is not a terminal
LINE_EVERY_S = 5.0


class _Progress:
    def __init__(self, total: int, desc: str, enabled: bool, stream):
        self.total, self.desc, self.stream = total, desc, stream
        self.done = 0
        self.bar = None
        self.lines = enabled and not getattr(stream, "isatty", lambda: False)()
        self._t0 = self._last = time.monotonic()
        if enabled and not self.lines:
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=desc, unit="task", file=stream, leave=False,
                            dynamic_ncols=True)

    def step(self) -> None:
        self.done += 1
        if self.bar is not None:
            self.bar.update(1)
        elif self.lines:
            now = time.monotonic()
            if self.done == self.total or now - self._last >= LINE_EVERY_S:
                self._last = now
                print(f"{self.desc}: {self.done}/{self.total} tasks ({now - self._t0:.0f} s)",
                      file=self.stream, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


class Executor:
    """Runs lists of independent tasks; ``kind`` is ``"serial"``, ``"local"`` or ``"remote"``."""

    def __init__(self, kind: str, client=None, cluster=None, note: str | None = None,
                 progress: bool = True, stream=None):
        self.kind = kind
        self.client = client
        self.cluster = cluster
        self.note = note
        self.progress = progress
        self.stream = stream if stream is not None else sys.stderr

    @property
    def workers(self) -> int:
        if self.client is None:
            return 1
        return len(self.client.scheduler_info().get("workers", {})) or 1

    def describe(self) -> str:
        if self.client is None:
            return "serial (one process)"
        where = "local Dask cluster" if self.kind == "local" else f"Dask cluster {self.client.scheduler.address}"
        return f"{where}, {self.workers} worker(s)"

    def map(self, fn: Callable, tasks: Sequence[dict], *, desc: str = "tasks") -> list:
        """``[fn(**t) for t in tasks]`` in task order.  An exception in a task is raised here
        (the first one, after the others were cancelled)."""
        tasks = list(tasks)
        bar = _Progress(len(tasks), desc, self.progress and bool(tasks), self.stream)
        try:
            if self.client is None:
                out = []
                for t in tasks:
                    out.append(fn(**t))
                    bar.step()
                return out
            from distributed import as_completed

            futures = [self.client.submit(fn, pure=False, **t) for t in tasks]
            index = {f.key: i for i, f in enumerate(futures)}
            out = [None] * len(futures)
            try:
                for fut in as_completed(futures):
                    out[index[fut.key]] = fut.result()  # raises the task's exception
                    bar.step()
            except BaseException:
                self.client.cancel(futures)
                raise
            return out
        finally:
            bar.close()

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()
        self.client = self.cluster = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def make_executor(scheduler: str | None = "local", *, n_workers: int | None = None,
                  progress: bool = True, stream=None) -> Executor:
    """The executor ``--scheduler`` names: ``none`` (serial), ``local`` (a LocalCluster of
    ``n_workers`` processes, default one per core) or a scheduler address."""
    s = (scheduler or "none").strip()
    if s.lower() in ("none", "serial"):
        return Executor("serial", progress=progress, stream=stream)
    try:
        import distributed
    except ImportError:
        if s.lower() == "local":
            return Executor("serial", progress=progress, stream=stream,
                            note="Dask is not installed (pip install 'mponav[cluster]'): the "
                                 "tasks ran serially in one process; the figures are the same")
        raise ConfigError(f"--scheduler {s}: Dask is not installed (pip install 'mponav[cluster]')"
                          " ; use --scheduler none to run serially") from None
    import logging

    # the cluster's own INFO chatter (ports, dashboards) is not the user's business
    for name in ("distributed", "distributed.nanny", "distributed.scheduler", "distributed.worker",
                 "distributed.core", "distributed.http.proxy"):
        logging.getLogger(name).setLevel(logging.ERROR)
    if s.lower() == "local":
        n = n_workers or os.cpu_count() or 1
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "Port 8787 is already in use": no dashboard wanted
            cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                               dashboard_address=None, silence_logs=logging.ERROR)
        return Executor("local", client=distributed.Client(cluster), cluster=cluster,
                        progress=progress, stream=stream)
    try:
        client = distributed.Client(s, timeout=20)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError(f"--scheduler {s}: cannot reach the Dask scheduler ({exc})") from None
    return Executor("remote", client=client, progress=progress, stream=stream)
