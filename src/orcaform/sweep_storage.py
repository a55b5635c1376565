"""Persisting sweep rows: part files written atomically while a sweep runs, and the table.

Finished rows are buffered and written as small Parquet files in ``DIR/parts/``
(:class:`_PartWriter`); on start the persisted rows are read back (:func:`_read_parts`) and the
runs they hold are skipped; at the end they are compacted and turned into the results table
(:func:`_build_table`).  Each part keeps every row as JSON text, which is what makes an
interrupted and resumed sweep identical to an uninterrupted one.
"""

from __future__ import annotations

import io
import json
import math
import os
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from .io import atomic_write_bytes
from .sweep_spec import _TAIL_COLUMNS, SweepSpec, _is_number, _jsonable


def _parts_dir(out_dir: Path) -> Path:
    return out_dir / "parts"


def _read_parts(out_dir: Path) -> list[dict[str, Any]]:
    """All persisted rows, in write order (part files are named by time)."""
    import pyarrow.parquet as pq

    rows: list[dict[str, Any]] = []
    folder = _parts_dir(out_dir)
    if not folder.is_dir():
        return rows
    for path in sorted(folder.glob("part-*.parquet")):
        table = pq.read_table(path, columns=["row"])
        rows.extend(json.loads(s) for s in table.column("row").to_pylist())
    return rows


class _PartWriter:
    """Buffers finished rows and writes them as small Parquet files, atomically.

    A part holds ``run_id``, ``error`` and ``row`` (the whole row as JSON).  Keeping the row
    as JSON makes the parts schema-free: the consolidated table is built from the same Python
    values however the rows were split into parts, so a resumed sweep gives exactly the table
    of an uninterrupted one.
    """

    def __init__(self, out_dir: Path, every: int, seconds: float):
        self.folder = _parts_dir(out_dir)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.every = max(1, every)
        self.seconds = seconds
        self.buffer: list[dict[str, Any]] = []
        self.last = time.monotonic()
        self.count = 0
        self.written = 0

    def add(self, row: dict[str, Any]) -> None:
        self.buffer.append(row)
        if len(self.buffer) >= self.every or time.monotonic() - self.last >= self.seconds:
            self.flush()

    def flush(self) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        self.last = time.monotonic()
        if not self.buffer:
            return
        table = pa.table(
            {
                "run_id": [r["run_id"] for r in self.buffer],
                "error": [r["error"] for r in self.buffer],
                "row": [json.dumps(_jsonable(r), allow_nan=True) for r in self.buffer],
            },
            schema=pa.schema([("run_id", pa.string()), ("error", pa.string()),
                              ("row", pa.string())]),
        )
        buf = io.BytesIO()
        pq.write_table(table, buf)
        name = f"part-{time.time_ns():020d}-{os.getpid()}-{self.count:05d}.parquet"
        atomic_write_bytes(self.folder / name, buf.getvalue())
        self.count += 1
        self.written += len(self.buffer)
        self.buffer = []


def _compact_parts(out_dir: Path, rows: list[dict[str, Any]]) -> None:
    """Replace the many small part files by one holding ``rows`` (the selected rows).

    The new part is written (atomically) before the old ones are removed, so an interruption
    here leaves duplicates, which reading tolerates, and never loses a row.  Rows of other
    sweeps that shared the folder are dropped.
    """
    old = sorted(_parts_dir(out_dir).glob("part-*.parquet"))
    if len(old) <= 1:
        return
    writer = _PartWriter(out_dir, len(rows) + 1, math.inf)
    writer.buffer = list(rows)
    writer.flush()
    for path in old:
        path.unlink(missing_ok=True)


def _select_rows(
    rows: Iterable[dict[str, Any]], wanted: set[str], retry_errors: bool
) -> dict[str, dict[str, Any]]:
    """One row per wanted run id, from rows in write order.

    The first successful row wins; without one, the latest failed row (a retried run's newer
    error).  With ``retry_errors`` failed rows are left out, so those runs count as not done.
    """
    chosen: dict[str, dict[str, Any]] = {}
    for row in rows:
        rid = row.get("run_id")
        if rid not in wanted:
            continue
        failed = row.get("error") is not None
        if retry_errors and failed:
            continue
        old = chosen.get(rid)
        if old is None or old.get("error") is not None:
            chosen[rid] = row
    return chosen


def _build_table(spec: SweepSpec, rows: list[dict[str, Any]]):
    """The results table from rows: sorted (grid_index, seed), columns in a fixed order."""
    import pandas as pd

    rows = sorted(rows, key=lambda r: (r["grid_index"], r["seed"]))
    lead = spec.param_columns + ["seed"]
    metric_cols: list[str] = []
    seen = set(lead) | set(_TAIL_COLUMNS)
    for r in rows:
        for k in r:
            if k not in seen:
                seen.add(k)
                metric_cols.append(k)
    columns = lead + metric_cols + list(_TAIL_COLUMNS)
    data = {c: [r.get(c) for r in rows] for c in columns}
    for c in metric_cols:
        data[c] = _uniform_column(data[c])
    df = pd.DataFrame(data, columns=columns)
    if not rows:
        return df
    df["seed"] = df["seed"].astype("int64")
    df["grid_index"] = df["grid_index"].astype("int64")
    df["wall_time"] = df["wall_time"].astype("float64")
    df["error"] = df["error"].astype(object).where(df["error"].notna(), None)
    return df


def _uniform_column(values: list[Any]) -> list[Any]:
    """Make a metric column storable as one Parquet type.

    Numbers (ints, floats, None) stay numbers; booleans with None stay booleans; anything mixed
    is stored as text (JSON for non-strings).
    """
    present = [v for v in values if v is not None]
    if all(_is_number(v) for v in present):
        return values
    if all(isinstance(v, bool) for v in present) or all(isinstance(v, str) for v in present):
        return values
    return [None if v is None else (v if isinstance(v, str) else json.dumps(v)) for v in values]


def read_results(out_dir: str | os.PathLike[str]):
    """Read ``DIR/results.parquet`` as a pandas DataFrame."""
    import pandas as pd

    return pd.read_parquet(Path(out_dir) / "results.parquet")
