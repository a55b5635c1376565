"""Monte Carlo sweeps over scenarios, run on Dask.

A sweep file (TOML) names a base scenario, a grid of dotted scenario keys to vary (full
product), per-seed random draws, randomized initial positions and a number of runs per grid
point.  :func:`load_sweep` validates it into a :class:`SweepSpec`, :func:`plan_sweep` expands it
into :class:`RunCase` objects (one per grid point and seed, each with a stable id), and
:func:`run_sweep` runs the cases on a ``dask.distributed`` cluster, persisting finished rows
incrementally so that an interrupted sweep resumes where it stopped.

Layout of an output folder ``DIR``::

    DIR/parts/part-*.parquet    finished rows, one small file per flush (written atomically)
    DIR/results.parquet         the consolidated table, one row per run, sorted (grid, seed)
    DIR/summary.csv             rates and quantiles per grid point
    DIR/*.png                   metric vs parameter plots
    DIR/sweep.json              the normalized sweep specification (provenance)

Every run is a pure function of its overrides (which include the run seed), so a run's
result does not depend on the worker it ran on, the number of workers or the order of
completion.  See ``docs/sweeps.md`` for the file format and the design decisions.

The machinery is split by job: :mod:`.sweep_spec` (the file and its validation),
:mod:`.sweep_sampling` (the runs and their draws), :mod:`.sweep_engine` (running cases, in
this process or on Dask), :mod:`.sweep_storage` (parts and the results table) and
:mod:`.sweep_report` (summary and plots); this module runs a sweep from start to end and
re-exports the public names.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import ScenarioError
from .io import atomic_write_bytes, atomic_write_text
from .sweep_engine import (
    Runner,
    WarmUp,
    _DaskEngine,
    _SerialEngine,
    default_runner,
    default_warm_up,
    execute_case,
    flatten_metrics,
)
from .sweep_sampling import RunCase, plan_sweep, validate_against_base
from .sweep_spec import (
    Distribution,
    PositionSampler,
    SweepSpec,
    _jsonable,
    list_sweeps,
    load_sweep,
    parse_sweep,
)
from .sweep_storage import (
    _build_table,
    _compact_parts,
    _PartWriter,
    _read_parts,
    _select_rows,
    read_results,
)

__all__ = [
    "Distribution",
    "PositionSampler",
    "RunCase",
    "SweepOutcome",
    "batch_size",
    "SweepSpec",
    "cli_sweep",
    "default_runner",
    "default_warm_up",
    "execute_case",
    "flatten_metrics",
    "list_sweeps",
    "load_sweep",
    "parse_sweep",
    "plan_sweep",
    "read_results",
    "run_sweep",
    "validate_against_base",
]


# ----------------------------------------------------------------------------------------------
# The sweep
# ----------------------------------------------------------------------------------------------


@dataclass
class SweepOutcome:
    """What :func:`run_sweep` did.

    Attributes
    ----------
    out_dir : Path
    table : pandas.DataFrame
        The results table (as written to ``results.parquet``).
    summary : pandas.DataFrame
        Rates and quantiles per grid point (as written to ``summary.csv``).
    n_total, n_skipped, n_ran, n_failed : int
        Runs in the plan, already persisted before this call, run by this call, failed (in
        the whole table).
    elapsed : float
        Seconds spent running cases in this call.
    """

    out_dir: Path
    table: Any
    summary: Any
    n_total: int
    n_skipped: int
    n_ran: int
    n_failed: int
    elapsed: float

    @property
    def runs_per_second(self) -> float:
        return self.n_ran / self.elapsed if self.elapsed > 0 else float("nan")


#: Largest default batch (cases per Dask task).
MAX_BATCH = 50
#: The default batching aims at this many batches per worker (load balance, progress).
BATCHES_PER_WORKER = 8


def batch_size(n_cases: int, workers: int) -> int:
    """Default cases per Dask task: ``n_cases / (BATCHES_PER_WORKER * workers)``, between 1
    and :data:`MAX_BATCH`.

    A task costs Dask a few milliseconds (scheduling, serialising the cases and rows), as much
    as a whole small run; batching pays it once per batch.  Eight batches per worker keep the
    workers evenly loaded to the end and the progress bar moving.

    >>> batch_size(12, 2), batch_size(800, 2), batch_size(2000, 2)
    (1, 50, 50)
    """
    per = n_cases // (BATCHES_PER_WORKER * max(workers, 1))
    return max(1, min(MAX_BATCH, per))


def run_sweep(
    spec: SweepSpec | str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    workers: int = 2,
    scheduler: str | None = None,
    runner: Runner = default_runner,
    warm_up: WarmUp | None = None,
    progress: bool = False,
    chunk_size: int | None = None,
    flush_every: int = 50,
    flush_seconds: float = 1.0,
    retry_errors: bool = False,
    plots: bool = True,
    timeout: float = 60.0,
) -> SweepOutcome:
    """Run (or resume) a sweep and write its results.

    Parameters
    ----------
    spec : SweepSpec or path
        The sweep (a path or shipped name is loaded with :func:`load_sweep`).
    out_dir : path-like
        Output folder (created).  Runs already persisted in ``out_dir/parts`` are skipped.
    workers : int
        Local worker processes (one thread each); ``0`` runs in this process without Dask.
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:8786``); ``workers`` is then
        ignored and the cluster is left running.
    runner : callable
        ``runner(base, overrides) -> metrics``; the default simulates the scenario.  Must be
        picklable (a module-level function) when run on Dask.
    warm_up : callable, optional
        Called once in every worker (and once here for a local cluster) before any run.
        Default: :class:`default_warm_up` when ``runner`` is :func:`default_runner`, else none.
    progress : bool
        Show a tqdm bar on stderr (only if stderr is a terminal).
    chunk_size : int, optional
        Cases per Dask task (a batch).  Default: :func:`batch_size` -- one task per case for
        small sweeps, batches of up to 50 cases for large ones, so that Dask's per-task cost
        is paid once per batch.  Rows are the same whatever the batching (a case that kills
        its worker still gets its own error row); finished rows are persisted per batch.
    flush_every, flush_seconds : int, float
        Persist finished rows after this many rows or seconds, whichever comes first.
    retry_errors : bool
        Run again the cases whose persisted row has an error.
    plots : bool
        Write the metric-vs-parameter figures.
    timeout : float
        Seconds to wait for the cluster to start or close.

    Returns
    -------
    SweepOutcome

    Raises
    ------
    KeyboardInterrupt
        After persisting every finished row and closing the cluster; rerun to resume.
    """
    from .sweep_report import summarize, write_plots

    if not isinstance(spec, SweepSpec):
        spec = load_sweep(spec)
    if not (isinstance(workers, int) and workers >= 0):
        raise ScenarioError(f"workers: expected an integer >= 0, got {workers!r}", key="workers")
    if chunk_size is not None and not (isinstance(chunk_size, int) and chunk_size >= 1):
        raise ScenarioError(
            f"chunk_size: expected an integer >= 1, got {chunk_size!r}", key="chunk_size"
        )
    plan = plan_sweep(spec)  # before touching the folder: a bad sweep leaves nothing behind
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "sweep.json", json.dumps(_jsonable(spec.to_dict()), indent=2) + "\n")
    wanted = {c.run_id for c in plan}
    done = _select_rows(_read_parts(out), wanted, retry_errors)
    todo = [c for c in plan if c.run_id not in done]
    if warm_up is None and runner is default_runner and todo:
        warm_up = default_warm_up(spec.base, tuple(spec.fixed.items()))

    elapsed = 0.0
    engine: Any = None
    try:
        if todo:
            size = chunk_size or batch_size(len(todo), workers)
            chunks = [todo[i : i + size] for i in range(0, len(todo), size)]
            if workers == 0 and not scheduler:
                engine = _SerialEngine(warm_up)
            else:
                engine = _DaskEngine(workers, scheduler, warm_up, timeout)
                # once every row is in, the cluster shuts down while the results are written
                engine.close_in_background = True
            writer = _PartWriter(out, flush_every, flush_seconds)
            failed = 0
            with engine:
                # the bar starts once the workers are up and warm, so its rate is the runs' rate
                bar = _progress_bar(len(plan), len(plan) - len(todo), progress, spec.name)
                t0 = time.perf_counter()
                try:
                    for row in engine.rows(chunks, runner):
                        writer.add(row)
                        if row.get("error") is not None:
                            failed += 1
                            bar.set_postfix(failed=failed, refresh=False)
                        bar.update(1)
                finally:
                    elapsed = time.perf_counter() - t0
                    writer.flush()
                    bar.close()
            done = _select_rows(_read_parts(out), wanted, False)
            _compact_parts(out, [done[c.run_id] for c in plan if c.run_id in done])

        rows = [done[c.run_id] for c in plan if c.run_id in done]
        table = _build_table(spec, rows)
        import pyarrow as pa
        import pyarrow.parquet as pq

        buf = io.BytesIO()
        pq.write_table(pa.Table.from_pandas(table, preserve_index=False), buf)
        atomic_write_bytes(out / "results.parquet", buf.getvalue())
        # hand back exactly what a reader of results.parquet gets
        table = pq.read_table(io.BytesIO(buf.getvalue())).to_pandas()
        summary = summarize(table, spec)
        atomic_write_text(out / "summary.csv", summary.to_csv(index=False))
        if plots and len(table):
            write_plots(table, spec, out)
    finally:
        if isinstance(engine, _DaskEngine):
            engine.wait_closed()  # no worker outlives the sweep
    n_failed = int(table["error"].notna().sum()) if len(table) else 0
    return SweepOutcome(out, table, summary, len(plan), len(plan) - len(todo), len(todo),
                        n_failed, elapsed)


def _progress_bar(total: int, initial: int, enabled: bool, name: str) -> Any:
    import shutil

    from tqdm.auto import tqdm

    return tqdm(
        total=total,
        initial=initial,
        desc=f"sweep {name}",
        unit="run",
        file=sys.stderr,
        disable=not (enabled and sys.stderr.isatty()),
        # a terminal that reports no size (0 columns) would get an empty bar
        ncols=min(shutil.get_terminal_size((100, 24)).columns, 120),
        smoothing=0.05,
    )


# ----------------------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------------------


def cli_sweep(args: argparse.Namespace) -> int:
    """The ``orcaform sweep`` command: run or resume a sweep, print its summary.

    ``args`` has ``sweep`` (path or shipped name), ``workers`` (int), ``scheduler`` (address or
    None), ``out`` (folder or None: ``sweep-NAME`` in the current folder) and ``no_progress``.
    Returns the exit code: 0 when the sweep is complete (failed runs are recorded, not fatal),
    130 when interrupted (finished runs are kept; rerun the same command to resume).
    User mistakes raise :class:`~orcaform.errors.ScenarioError` for the CLI to report.
    """
    from .sweep_report import format_summary

    spec = load_sweep(args.sweep)
    out = getattr(args, "out", None) or f"sweep-{spec.name}"
    workers = getattr(args, "workers", 2)
    if workers is None:
        workers = 2
    try:
        outcome = run_sweep(
            spec,
            out,
            workers=workers,
            scheduler=getattr(args, "scheduler", None),
            progress=not getattr(args, "no_progress", False),
            # not in the parser yet; a ``--retry-errors`` flag would set it
            retry_errors=bool(getattr(args, "retry_errors", False)),
        )
    except KeyboardInterrupt:
        persisted = len(_select_rows(_read_parts(Path(out)), {c.run_id for c in plan_sweep(spec)},
                                     False))
        print(
            f"\ninterrupted: {persisted} of {spec.n_runs} runs are saved in {out}/parts; "
            "run the same command again to resume",
            file=sys.stderr,
        )
        return 130
    print(format_summary(outcome, spec))
    return 0
