"""Running cases: one case to one row, and the engines that run many (in-process or on Dask).

Worker side: :func:`execute_case` runs a case with a runner and makes its row (never raising
for a failing run); :func:`default_runner` simulates the scenario and computes its metrics.
Client side: :class:`_SerialEngine` (``workers=0``) and :class:`_DaskEngine` take batches of
cases and stream back their rows.
"""

from __future__ import annotations

import contextlib
import json
import logging
import signal
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .sweep_sampling import RunCase
from .sweep_spec import _TAIL_COLUMNS, _is_number, _jsonable

#: A runner maps ``(base, overrides)`` to the run's metrics (a JSON-able, possibly nested dict).
Runner = Callable[[str, dict[str, Any]], Mapping[str, Any]]
#: A warm-up is called once per worker process before any run (no arguments).
WarmUp = Callable[[], Any]


def flatten_metrics(metrics: Mapping[str, Any], *, max_list: int = 32) -> dict[str, Any]:
    """Flatten nested metrics to dotted scalar columns.

    Dicts nest with ``.``.  A list of at most ``max_list`` real numbers (floats or ``None``,
    e.g. one settle time per formation phase) becomes columns ``key.0``, ``key.1``, ...; any
    other list -- integers such as agent ids, strings, dicts, long or empty lists -- is one
    column holding JSON text, so a ragged list never spreads over a varying set of columns.
    An empty dict is ``None``; numpy scalars become Python scalars.

    >>> flatten_metrics({"a": {"b": 1, "c": [2.0, None]}, "ids": [2, 4], "d": [{"e": 1}]})
    {'a.b': 1, 'a.c.0': 2.0, 'a.c.1': None, 'ids': '[2, 4]', 'd': '[{"e": 1}]'}
    """
    out: dict[str, Any] = {}

    def walk(prefix: str, value: Any) -> None:
        if isinstance(value, np.ndarray):
            value = value.tolist()
        elif isinstance(value, np.generic):
            value = value.item()
        if isinstance(value, Mapping):
            if not value and prefix:
                out[prefix] = None
            for k, v in value.items():
                walk(f"{prefix}.{k}" if prefix else str(k), v)
        elif isinstance(value, list | tuple):
            items = [v.item() if isinstance(v, np.generic) else v for v in value]
            numeric = all(v is None or _is_number(v) for v in items)
            real = any(v is None or isinstance(v, float) for v in items)
            if items and len(items) <= max_list and numeric and real:
                for i, v in enumerate(items):
                    out[f"{prefix}.{i}"] = v
            else:
                out[prefix] = json.dumps(_jsonable(items), allow_nan=True)
        else:
            out[prefix] = value

    walk("", metrics)
    return out


def _error_text(exc: BaseException) -> str:
    msg = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {msg[0] if msg else ''}".rstrip(": ").rstrip()


def execute_case(case: RunCase, runner: Runner) -> dict[str, Any]:
    """Run one case and return its row (never raises for a failing run).

    The row holds the parameters, ``seed``, the flattened metrics, ``wall_time`` (seconds),
    ``error`` (``"ExceptionType: message"`` or ``None``), ``grid_index`` and ``run_id``.
    """
    t0 = time.perf_counter()
    metrics: dict[str, Any] = {}
    error = None
    try:
        metrics = flatten_metrics(runner(case.base, dict(case.overrides)))
    except Exception as exc:  # a failing run is data, not a reason to stop the sweep
        error = _error_text(exc)
        logging.getLogger("orcaform.sweep").debug("run %s failed:\n%s", case.run_id,
                                                  traceback.format_exc())
    wall = time.perf_counter() - t0
    row: dict[str, Any] = {**case.params, "seed": case.seed}
    for k, v in metrics.items():
        if k in row or k in _TAIL_COLUMNS:
            if row.get(k) == v:
                continue  # e.g. the scenario's seed, which is the run seed
            k = f"metric.{k}"  # e.g. the simulation's own wall time
        row[k] = v
    row.update(wall_time=wall, error=error, grid_index=case.grid_index, run_id=case.run_id)
    return row


def _execute_chunk(cases: Sequence[RunCase], runner: Runner) -> list[dict[str, Any]]:
    return [execute_case(c, runner) for c in cases]


def default_runner(base: str, overrides: dict[str, Any]) -> dict[str, Any]:
    """Load ``base`` with ``overrides``, simulate it and return its metrics."""
    from .metrics import compute_metrics
    from .scenario import load_scenario
    from .simulation import run_scenario

    return dict(compute_metrics(run_scenario(load_scenario(base, overrides))))


@dataclass(frozen=True)
class default_warm_up:  # noqa: N801 - used like a function
    """Compile (or load from numba's on-disk cache) the simulation kernels in this process.

    Runs the base scenario for a few steps, so later runs in the same process pay neither
    import nor compile time.  Picklable, so it can be sent to every Dask worker.
    """

    base: str
    overrides: tuple[tuple[str, Any], ...] = ()
    steps: int = 3

    def __call__(self) -> None:
        from .scenario import load_scenario

        overrides = dict(self.overrides)
        scenario = load_scenario(self.base, overrides or None)
        dt = float(getattr(scenario, "dt", 0.05))
        overrides["duration"] = self.steps * dt
        default_runner(self.base, overrides)


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@dataclass(frozen=True)
class _WorkerSetup:
    """Prepares a Dask worker process once: ignore SIGINT (the client stops the workers) and
    warm up (imports and numba kernels), so no run pays for either."""

    warm_up: WarmUp | None
    ignore_sigint: bool = True

    def __call__(self) -> None:
        if self.ignore_sigint and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        if self.warm_up is not None:
            self.warm_up()


class _Background:
    """Run ``fn()`` in a daemon thread; :meth:`join` waits and re-raises its exception."""

    def __init__(self, fn: Callable[[], Any], name: str = "orcaform-background"):
        self._error: BaseException | None = None

        def target() -> None:
            try:
                fn()
            except BaseException as exc:  # handed to join()
                self._error = exc

        self._thread = threading.Thread(target=target, name=name, daemon=True)
        self._thread.start()

    def join(self) -> None:
        self._thread.join()
        if self._error is not None:
            raise self._error


class _SerialEngine:
    """Runs cases one by one in this process (``workers=0``): for debugging and profiling."""

    def __init__(self, warm_up: WarmUp | None):
        self.warm_up = warm_up
        self._threads: int | None = None

    def __enter__(self) -> _SerialEngine:
        # as in the Dask workers: one numba thread (the kernels' prange over a handful of
        # agents costs more in thread wake-ups than it gains)
        import numba

        self._threads = numba.get_num_threads()
        numba.set_num_threads(1)
        if self.warm_up is not None:
            self.warm_up()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._threads is not None:
            import numba

            numba.set_num_threads(self._threads)

    def rows(self, chunks: list[list[RunCase]], runner: Runner) -> Iterator[dict[str, Any]]:
        for chunk in chunks:
            yield from _execute_chunk(chunk, runner)


class _DaskEngine:
    """Runs chunks of cases on a ``dask.distributed`` cluster and streams their rows."""

    def __init__(
        self,
        workers: int,
        scheduler: str | None,
        warm_up: WarmUp | None,
        timeout: float,
    ):
        self.workers = workers
        self.scheduler = scheduler
        self.warm_up = warm_up
        self.timeout = timeout
        self.cluster: Any = None
        self.client: Any = None
        self._quiet: list[tuple[logging.Logger, int]] = []
        #: after a complete sweep, close the cluster in a background thread (wait_closed)
        self.close_in_background = False
        self._closing: _Background | None = None

    def __enter__(self) -> _DaskEngine:
        import dask
        from distributed import Client, LocalCluster

        # Dask logs every worker start/stop and, on Ctrl-C, every closed comm: keep that off
        # the terminal (real errors reach the user through the rows and exceptions).
        names = {"distributed", "tornado", "asyncio", "bokeh"}
        names |= {n for n in logging.root.manager.loggerDict if n.startswith("distributed.")}
        for name in sorted(names):
            logger = logging.getLogger(name)
            self._quiet.append((logger, logger.level))
            logger.setLevel(logging.CRITICAL)
        try:
            if self.scheduler:
                self.client = Client(self.scheduler, timeout=self.timeout)
            else:
                # Ctrl-C in a terminal reaches the whole process group; the workers ignore it
                # (the disposition is inherited by the spawned processes) and this process
                # shuts them down, instead of every worker printing a traceback.
                # The workers' statistical profiler samples the running task's stack every
                # 10 ms and the GIL monitor polls: about 5 % of a small run's CPU time, for a
                # dashboard nobody looks at here.  (The nannies hand this config on.)
                quiet_workers = {"distributed.worker.profile.enabled": False,
                                 "distributed.admin.system-monitor.gil.enabled": False}
                with _sigint_ignored(), dask.config.set(quiet_workers):
                    self.cluster = LocalCluster(
                        n_workers=self.workers,
                        threads_per_worker=1,
                        processes=True,
                        # a free port: None still binds 8787, and warns when another
                        # process (a parallel sweep, a test run) already has it
                        dashboard_address=":0",
                        silence_logs=logging.CRITICAL,
                        # parallelism comes from the workers; one numba thread each avoids
                        # oversubscribing the cores
                        env={"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"},
                    )
                self.client = Client(self.cluster, timeout=self.timeout)
            if self.cluster is not None:
                # Runs now on every worker, in parallel, and on any worker that joins later
                # (a restarted one).  This process does not warm up itself: with a warm numba
                # cache it would only load kernels it never runs (a second of CPU that the
                # starting workers need), and with a cold one the workers compile in
                # parallel, which takes no longer than this process compiling first.
                self.client.register_worker_callbacks(setup=_WorkerSetup(self.warm_up, True))
            elif self.warm_up is not None:
                # someone else's cluster: warm its current workers, leave their signals alone
                # and register nothing that outlives this sweep
                self.client.run(_WorkerSetup(self.warm_up, False))
        except BaseException:
            self._close()
            raise
        return self

    def __exit__(self, exc_type: object = None, *exc: object) -> None:
        if exc_type is None and self.close_in_background:
            # The sweep is complete: the workers take about a second to shut down, while the
            # results, summary and plots are written (run_sweep joins before it returns).
            self._closing = _Background(self._close, name="orcaform-cluster-close")
        else:
            self._close()

    def wait_closed(self) -> None:
        """Wait for a close that ``__exit__`` started in the background."""
        if self._closing is not None:
            closing, self._closing = self._closing, None
            closing.join()

    def _close(self) -> None:
        try:
            if self.client is not None:
                self.client.close(timeout=self.timeout)
        except Exception:  # closing after Ctrl-C may find comms already gone
            pass
        finally:
            try:
                if self.cluster is not None:
                    self.cluster.close(timeout=self.timeout)
            except Exception:
                pass
            for logger, level in self._quiet:
                logger.setLevel(level)
            self._quiet = []

    def rows(self, chunks: list[list[RunCase]], runner: Runner) -> Iterator[dict[str, Any]]:
        """Rows of all the cases, as their batches finish.

        A batch is one Dask task.  A batch of several cases that fails as a whole (a case
        killed its worker: ``KilledWorker``) is split into one task per case, so that only
        the case that kills its worker gets the error row, exactly as with batches of one.
        """
        from distributed import as_completed

        def submit(chunk: list[RunCase]) -> Any:
            kind = "run" if len(chunk) == 1 else "batch"
            return self.client.submit(_execute_chunk, chunk, runner,
                                      key=f"orcaform-{kind}-{chunk[0].run_id}", pure=False)

        futures = [submit(chunk) for chunk in chunks]
        by_key = {f.key: chunk for f, chunk in zip(futures, chunks)}
        pending = as_completed(futures)
        for fut in pending:
            chunk = by_key.pop(fut.key)
            try:
                rows = fut.result()
            except Exception as exc:  # e.g. KilledWorker: the task killed its workers
                fut.release()
                if len(chunk) > 1:
                    for case in chunk:
                        single = submit([case])
                        by_key[single.key] = [case]
                        pending.add(single)
                    continue
                err = _error_text(exc)
                rows = []
                for case in chunk:
                    row = {**case.params, "seed": case.seed, "wall_time": float("nan"),
                           "error": err, "grid_index": case.grid_index, "run_id": case.run_id}
                    rows.append(row)
            fut.release()
            yield from rows
