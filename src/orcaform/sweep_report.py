"""Summaries and figures of a sweep's results table (see :mod:`orcaform.sweep`).

The summary has one row per grid point: the number of runs and failed runs, the collision
rate (runs with at least one overlapping pair-step), the deadlock rate, the fraction of runs
that settled and the 10/50/90 % quantiles of the settle time (after the start), the settled
fraction and median settle time after each formation change (``phaseK_...``), the smallest and
the median minimum clearance, and the mean wall time.  A metric the runs do not report is left out.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .io import atomic_savefig

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

    from .sweep import SweepOutcome, SweepSpec

__all__ = ["QUANTILES", "format_summary", "metric_columns", "summarize", "write_plots"]

#: Settle-time quantiles reported per grid point.
QUANTILES: tuple[float, ...] = (0.1, 0.5, 0.9)

# Where each summarized quantity may be found in a flattened metrics row, first match wins.
_CANDIDATES: dict[str, tuple[str, ...]] = {
    "collisions": ("collisions", "collisions.count", "collision_count"),
    "deadlock": ("deadlock", "deadlock.detected", "deadlock.deadlocked", "deadlock.any"),
    "settle_time": ("settle_time", "settle_time.0", "settle_time.start", "settle_time.initial"),
    "min_clearance": ("min_clearance", "min_clearance.agents"),
}


def metric_columns(table: pd.DataFrame) -> dict[str, str]:
    """Which column holds each summarized quantity (``collisions``, ``deadlock``,
    ``settle_time``, ``min_clearance``); quantities the table lacks are absent."""
    found = {}
    for quantity, names in _CANDIDATES.items():
        for name in names:
            if name in table.columns:
                found[quantity] = name
                break
    return found


def _later_phase_columns(table: pd.DataFrame) -> list[str]:
    """``settle_times.1``, ``settle_times.2``, ...: settle times after each formation change."""
    cols = [c for c in table.columns if c.startswith("settle_times.")]
    return [c for c in cols if c.rsplit(".", 1)[1].isdigit() and c.rsplit(".", 1)[1] != "0"]


def _as_float(series: pd.Series) -> np.ndarray:
    import pandas as pd

    return pd.to_numeric(series, errors="coerce").to_numpy(dtype=np.float64, na_value=np.nan)


def _truthy(series: pd.Series) -> np.ndarray:
    """Deadlock flags as floats 1/0 (NaN where unknown); numbers count as true when > 0."""
    out = np.full(len(series), np.nan)
    for i, v in enumerate(series.tolist()):
        if v is None or (isinstance(v, float) and math.isnan(v)):
            continue
        out[i] = float(bool(v) if isinstance(v, bool | str) else v > 0)
    return out


def _group_stats(group: pd.DataFrame, cols: dict[str, str]) -> dict[str, Any]:
    ok = group["error"].isna().to_numpy()
    stats: dict[str, Any] = {"runs": int(len(group)), "failed": int((~ok).sum())}
    good = group[ok]
    if "collisions" in cols:
        c = _as_float(good[cols["collisions"]])
        stats["collision_rate"] = float(np.mean(c > 0)) if len(c) else math.nan
    if "deadlock" in cols:
        d = _truthy(good[cols["deadlock"]])
        stats["deadlock_rate"] = float(np.nanmean(d)) if np.isfinite(d).any() else math.nan
    if "settle_time" in cols:
        s = _as_float(good[cols["settle_time"]])
        finite = s[np.isfinite(s)]
        stats["settled_rate"] = float(len(finite) / len(s)) if len(s) else math.nan
        for q in QUANTILES:
            name = f"settle_time_q{round(q * 100):02d}"
            stats[name] = float(np.quantile(finite, q)) if len(finite) else math.nan
    for col in _later_phase_columns(group):
        k = col.rsplit(".", 1)[1]
        s = _as_float(good[col])
        finite = s[np.isfinite(s)]
        stats[f"phase{k}_settled_rate"] = float(len(finite) / len(s)) if len(s) else math.nan
        stats[f"phase{k}_settle_time_q50"] = float(np.median(finite)) if len(finite) else math.nan
    if "min_clearance" in cols:
        m = _as_float(good[cols["min_clearance"]])
        m = m[np.isfinite(m)]
        stats["min_clearance_min"] = float(m.min()) if len(m) else math.nan
        stats["min_clearance_median"] = float(np.median(m)) if len(m) else math.nan
    wall = _as_float(group["wall_time"])
    stats["wall_time_mean"] = float(np.nanmean(wall)) if np.isfinite(wall).any() else math.nan
    return stats


def summarize(table: pd.DataFrame, spec: SweepSpec, by: list[str] | None = None) -> pd.DataFrame:
    """Rates and quantiles per group of runs.

    Parameters
    ----------
    table : pandas.DataFrame
        A sweep's results table.
    spec : SweepSpec
    by : list of str, optional
        Columns to group by; default every grid key (one row per grid point), or one row for
        the whole sweep without a grid.

    Returns
    -------
    pandas.DataFrame
        The ``by`` columns, then ``runs``, ``failed``, ``collision_rate``, ``deadlock_rate``,
        ``settled_rate``, ``settle_time_q10/q50/q90`` (s), ``min_clearance_min/median`` (m),
        ``wall_time_mean`` (s) -- the metric columns only when the runs report them.
    """
    import pandas as pd

    keys = list(spec.grid) if by is None else list(by)
    cols = metric_columns(table)
    records = []
    if not keys:
        records.append(_group_stats(table, cols))
    elif by is None:
        for _, group in table.groupby("grid_index", sort=True):
            first = group.iloc[0]
            records.append({**{k: first[k] for k in keys}, **_group_stats(group, cols)})
    else:
        for combo, group in table.groupby(keys, sort=False, dropna=False):
            combo = combo if isinstance(combo, tuple) else (combo,)
            records.append({**dict(zip(keys, combo)), **_group_stats(group, cols)})
    return pd.DataFrame.from_records(records)


def format_summary(outcome: SweepOutcome, spec: SweepSpec) -> str:
    """The text printed at the end of ``orcaform sweep``."""
    import pandas as pd

    lines = [
        f"sweep {spec.name}: {outcome.n_total} runs ({spec.n_points} grid points x "
        f"{spec.runs} seeds); {outcome.n_skipped} already done, {outcome.n_ran} run now"
        + (f" in {outcome.elapsed:.1f} s ({outcome.runs_per_second:.2f} runs/s)"
           if outcome.n_ran else ""),
    ]
    if outcome.n_failed:
        first = outcome.table.loc[outcome.table["error"].notna(), "error"].iloc[0]
        lines.append(f"{outcome.n_failed} runs failed (see the error column), e.g. {first}")
    with pd.option_context("display.width", 120, "display.max_columns", 30,
                           "display.float_format", "{:.4g}".format):
        lines.append(outcome.summary.to_string(index=False))
    lines.append(f"results: {outcome.out_dir / 'results.parquet'}  summary: "
                 f"{outcome.out_dir / 'summary.csv'}")
    return "\n".join(lines)


def _x_positions(values: list[Any]) -> tuple[np.ndarray, list[str] | None]:
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        return np.asarray(values, dtype=np.float64), None
    return np.arange(len(values), dtype=np.float64), [str(v) for v in values]


def write_plots(table: pd.DataFrame, spec: SweepSpec, out_dir: str | Path) -> list[Path]:
    """Write ``DIR/vs_<key>.png`` for every grid key (rates and settle-time quantiles vs the
    key, pooled over the other keys) and ``DIR/scatter_<key>.png`` for every numeric random
    key (settle time and minimum clearance of each run vs the drawn value).

    Returns the paths written.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    cols = metric_columns(table)
    written: list[Path] = []
    for key, values in spec.grid.items():
        summary = summarize(table, spec, by=[key])
        summary = summary.set_index(key).reindex(values).reset_index()
        x, labels = _x_positions(values)
        ls = "-" if labels is None else "none"  # no lines between unordered categories
        panels = [q for q in ("rates", "settle_time", "min_clearance")
                  if q == "rates" or q in cols]
        fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.6),
                                 squeeze=False)
        for ax, panel in zip(axes[0], panels):
            if panel == "rates":
                later = [c[len("phase"):-len("_settled_rate")] for c in summary.columns
                         if c.startswith("phase") and c.endswith("_settled_rate")]
                series = [("collision_rate", "collision", "o"), ("deadlock_rate", "deadlock", "s"),
                          ("settled_rate", "settled", "^")]
                series += [(f"phase{k}_settled_rate", f"settled after change {k}", "v")
                           for k in later]
                for name, label, marker in series:
                    if name in summary:
                        p = summary[name].to_numpy(dtype=float)
                        n = np.maximum(summary["runs"] - summary["failed"], 1).to_numpy(float)
                        err = np.sqrt(np.clip(p * (1 - p), 0, None) / n)  # binomial std. error
                        ax.errorbar(x, p, yerr=err, marker=marker, capsize=3, label=label, ls=ls)
                ax.set_ylim(-0.05, 1.05)
                ax.set_ylabel("fraction of runs")
                ax.legend(fontsize=8)
            elif panel == "settle_time":
                q10, q50, q90 = (summary[f"settle_time_q{round(q * 100):02d}"].to_numpy(float)
                                 for q in QUANTILES)
                ax.fill_between(x, q10, q90, alpha=0.25, label="10-90 % after the start")
                ax.plot(x, q50, marker="o", ls=ls, label="median after the start")
                for c in summary.columns:
                    if c.startswith("phase") and c.endswith("_settle_time_q50"):
                        k = c[len("phase"):-len("_settle_time_q50")]
                        ax.plot(x, summary[c].to_numpy(float), marker="v",
                                ls="--" if labels is None else "none",
                                label=f"median after change {k}")
                ax.set_ylabel("settle time (s)")
                ax.legend(fontsize=8)
            else:
                ax.plot(x, summary["min_clearance_median"].to_numpy(float), marker="o",
                        ls=ls, label="median")
                ax.plot(x, summary["min_clearance_min"].to_numpy(float), marker="v", ls=ls,
                        label="min")
                ax.axhline(0.0, color="k", lw=0.8, ls="--")
                ax.set_ylabel("min clearance (m)")
                ax.legend(fontsize=8)
            ax.set_xlabel(key)
            if labels is not None:
                ax.set_xticks(x, labels, rotation=30)
            elif len(x) > 2 and x.min() > 0 and x.max() / x.min() >= 8:
                ax.set_xscale("log")  # e.g. time horizons 0.5 .. 5: spread the small values
                ax.set_xticks(x, [f"{v:g}" for v in x])
                ax.minorticks_off()
            ax.grid(alpha=0.3)
        fig.suptitle(f"{spec.name}: {len(table)} runs, {spec.runs} seeds per value")
        fig.tight_layout()
        written.append(atomic_savefig(fig, out / f"vs_{_safe(key)}.png", dpi=110))
        plt.close(fig)
    scatter_metrics = [q for q in ("settle_time", "min_clearance") if q in cols]
    for key, dist in spec.random.items():
        if dist.kind == "choice" or not scatter_metrics:
            continue
        ok = table["error"].isna().to_numpy()
        xv = table.loc[ok, key].to_numpy(dtype=float)
        fig, axes = plt.subplots(1, len(scatter_metrics),
                                 figsize=(4.2 * len(scatter_metrics), 3.6), squeeze=False)
        for ax, q in zip(axes[0], scatter_metrics):
            ax.scatter(xv, _as_float(table.loc[ok, cols[q]]), s=8, alpha=0.6)
            ax.set_xlabel(key)
            ax.set_ylabel(cols[q])
            ax.grid(alpha=0.3)
        fig.suptitle(f"{spec.name}: each dot one run")
        fig.tight_layout()
        written.append(atomic_savefig(fig, out / f"scatter_{_safe(key)}.png", dpi=110))
        plt.close(fig)
    return written


def _safe(key: str) -> str:
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in key)
