"""Figures and animations of a run (matplotlib, no pyplot state).

* :func:`plot_trajectories`: the paper's Fig. 3/4 -- every agent's path with start (circle) and
  end (square) markers, the leader's path (dashed), snapshots of the formation (agents joined
  along the communication graph) and obstacles;
* :func:`plot_errors`: the paper's Fig. 5 -- X and Y formation tracking error of each agent
  over time, formation changes marked, plus the minimum pairwise clearance;
* :func:`animate`: an animated GIF (or MP4 when ffmpeg is available) with agent discs drawn to
  scale.

3-D runs (``result.dim == 3``): :func:`plot_trajectories` draws the paths in a 3-D axes with
the spheres and boxes of the scenario, plus the closest approach with the agents drawn as
spheres to scale; :func:`plot_errors` has one panel per axis (e_x, e_y, e_z); :func:`animate`
shows a top view (x-y) and a side view (x-z), where each agent sphere projects to a disc of
its radius.

Every function returns a :class:`matplotlib.figure.Figure` (or the written path) and never
touches global pyplot state, so it works the same in scripts, tests and notebooks.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon

from .errors import InputError
from .io import atomic_path

if TYPE_CHECKING:  # pragma: no cover
    from .simulation import SimulationResult

__all__ = ["animate", "plot_errors", "plot_trajectories", "snapshot_rows"]

_MANY = 12  # above this many agents: thin paths, no legend entries per agent


def _colors(n: int) -> list[Any]:
    from matplotlib import colormaps

    cmap = colormaps["tab10"] if n <= 10 else colormaps["turbo"]
    return [cmap(i if n <= 10 else i / max(n - 1, 1)) for i in range(n)]


def _new_figure(figsize: tuple[float, float], layout: str | None = "constrained") -> Figure:
    fig = Figure(figsize=figsize, layout=layout)
    FigureCanvasAgg(fig)
    return fig


def _draw_obstacles(ax: Any, result: SimulationResult) -> None:
    for k, verts in enumerate(result.scenario.obstacles):
        v = np.asarray(verts)
        if v.shape[0] == 2:
            ax.plot(v[:, 0], v[:, 1], color="0.3", lw=3, label="obstacle" if k == 0 else None)
        else:
            ax.add_patch(
                Polygon(v, closed=True, fc="0.75", ec="0.3", lw=1,
                        label="obstacle" if k == 0 else None)
            )  # fmt: skip


def snapshot_rows(result: SimulationResult, count: int | None = None) -> list[int]:
    """Row indices at which :func:`plot_trajectories` draws the formation.

    With ``count=None`` the telling moments: the start, the end, the last row before each
    formation change, and in each phase the row where two agents come closest when that is
    clearly closer than at the phase's end (the crowded moment of a crossing).  With an
    integer, ``count`` evenly spaced rows instead.
    """
    T = result.time.size
    if count is not None:
        return sorted(set(np.linspace(0, T - 1, count).round().astype(int).tolist()))
    from .metrics import pair_clearance

    bounds = [0]
    for tc in result.change_times:
        bounds.append(int(np.searchsorted(result.time, tc - 1e-9 * result.dt)))
    bounds.append(T)
    wanted = [0, T - 1] + [max(b - 1, 0) for b in bounds[1:-1]]
    if result.n_agents >= 2:
        mins, _, _ = pair_clearance(result.positions, result.radius)
        for a, b in zip(bounds[:-1], bounds[1:]):
            # only a real close approach (clearly closer than where the phase ends up)
            if b > a and mins[a:b].min() < 0.9 * mins[b - 1]:
                wanted.append(a + int(np.argmin(mins[a:b])))
    # in order of priority; skip a row where the agents are (almost) where they were at a
    # row already kept: the picture would repeat and the labels overlap
    pos = result.positions
    rows: list[int] = []
    for r in wanted:
        if all(_moved(pos[r], pos[q]) for q in rows):
            rows.append(r)
    return sorted(rows)


def _moved(p: np.ndarray, q: np.ndarray) -> bool:
    """Some agent moved by more than a tenth of the formation's extent between p and q."""
    extent = float(np.ptp(q, axis=0).max()) if q.shape[0] > 1 else 1.0
    return float(np.hypot(*(p - q).T).max()) > 0.1 * max(extent, 1e-9)


def _ring_order(p: np.ndarray) -> np.ndarray:
    """Indices that walk the points around their centroid (a simple polygon outline)."""
    c = p.mean(axis=0)
    return np.argsort(np.arctan2(p[:, 1] - c[1], p[:, 0] - c[0]))


def plot_trajectories(
    result: SimulationResult,
    *,
    snapshots: int | None = None,
    title: str | None = None,
    zoom: bool = True,
    figsize: tuple[float, float] | None = None,
) -> Figure:
    """Paths of all agents and the leader (the paper's Fig. 3/4).

    Parameters
    ----------
    result : SimulationResult
    snapshots : int, optional
        Formation snapshots (formation scenarios): ``None`` draws the start, the end, the last
        row before each change and each phase's closest approach (see :func:`snapshot_rows`);
        an integer draws that many evenly spaced ones; 0 none.
    title : str, optional
        Defaults to the scenario name and whether collision avoidance was on.
    zoom : bool
        Add a panel with the closest approach of two agents, discs drawn to scale (runs of
        at most 12 agents).
    figsize : (float, float), optional
        Inches (default (10, 6); 3-D runs (11, 6.5)).

    Returns
    -------
    matplotlib.figure.Figure
    """
    if result.positions.shape[2] == 3:
        return _plot_trajectories_3d(result, title=title, zoom=zoom,
                                     figsize=figsize or (11.0, 6.5))  # fmt: skip
    figsize = figsize or (10.0, 6.0)
    pos = result.positions
    n = result.n_agents
    colors = _colors(n)
    many = n > _MANY
    sc = result.scenario
    zoom = zoom and not many and n >= 2
    fig = _new_figure(figsize)
    if zoom:
        gs = fig.add_gridspec(2, 2, width_ratios=[3.2, 1], height_ratios=[1, 1])
        ax = fig.add_subplot(gs[:, 0])
        legend_ax = fig.add_subplot(gs[0, 1])
        legend_ax.axis("off")
        _draw_zoom(fig.add_subplot(gs[1, 1]), result, colors)
    else:
        ax = fig.add_subplot()
        legend_ax = None
    _draw_obstacles(ax, result)

    if sc.is_formation:
        rows = [] if snapshots == 0 else snapshot_rows(result, snapshots)
        for j, r in enumerate(rows):
            p = pos[r]
            ring = p[_ring_order(p)] if n >= 3 else p
            ax.add_patch(
                Polygon(ring, closed=n >= 3, fc="0.6", ec="0.45", alpha=0.18, lw=0.8, ls="--",
                        zorder=1, label="formation snapshots" if j == 0 else None)
            )  # fmt: skip
            ax.scatter(p[:, 0], p[:, 1], s=16, c=colors, zorder=3, edgecolors="none")
            ax.annotate(f"t = {result.time[r]:g} s", xy=(p[:, 0].mean(), p[:, 1].min()),
                        xytext=(0, -11), textcoords="offset points", ha="center", fontsize=7,
                        color="0.3")  # fmt: skip
        lp = result.leader_position
        ax.plot(lp[:, 0], lp[:, 1], "k--", lw=1.2, label="leader 0", zorder=2)
        ax.plot(*lp[0], "ko", ms=5, mfc="white", zorder=4)
        ax.plot(*lp[-1], "ks", ms=5, zorder=4)

    lw = 0.6 if many else 1.6
    for i in range(n):
        label = None if many else f"agent {i + 1}"
        ax.plot(pos[:, i, 0], pos[:, i, 1], color=colors[i], lw=lw, label=label, zorder=2,
                alpha=0.8 if many else 1.0)  # fmt: skip
    ms = 3 if many else 7
    ax.scatter(pos[0, :, 0], pos[0, :, 1], s=ms**2, facecolors="white", edgecolors=colors,
               zorder=4, label="start")  # fmt: skip
    ax.scatter(pos[-1, :, 0], pos[-1, :, 1], s=ms**2, marker="s", c=colors, zorder=4,
               label="end")  # fmt: skip
    if not sc.is_formation and sc.agents.goals is not None and many:
        g = sc.agents.goals
        ax.scatter(g[:, 0], g[:, 1], s=6, marker="x", c="0.4", zorder=3, label="goal")

    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.grid(True, lw=0.4, alpha=0.6)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ca = _avoidance_label(result)
    ax.set_title(title or f"{sc.name}: trajectories ({ca})")
    if legend_ax is not None:
        handles, labels = ax.get_legend_handles_labels()
        legend_ax.legend(handles, labels, loc="center", fontsize=8, frameon=False)
    else:
        ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8, frameon=False)
    return fig


def _draw_zoom(ax: Any, result: SimulationResult, colors: list[Any]) -> None:
    """The closest approach of the run, discs to scale, with the paths around it."""
    from .metrics import pair_clearance

    pos = result.positions
    mins, pairs, _ = pair_clearance(pos, result.radius)
    r = int(np.argmin(mins))
    i, j = pairs[r]
    centre = 0.5 * (pos[r, i] + pos[r, j])
    half = max(4.0 * float(result.radius.max()), 0.6 * float(np.hypot(*(pos[r, i] - pos[r, j]))))
    half += 2.0 * float(result.radius.max())
    window = max(1, int(round(2.0 * half / max(float(np.abs(result.velocities[r]).max()), 1e-3)
                              / result.dt / max(int(result.step[1] - result.step[0]), 1)))) \
        if result.time.size > 1 else 1
    a, b = max(0, r - window), min(pos.shape[0], r + window + 1)
    for k in range(result.n_agents):
        ax.plot(pos[a:b, k, 0], pos[a:b, k, 1], color=colors[k], lw=1.0)
        ax.add_patch(Circle(pos[r, k], result.radius[k], fc=colors[k], ec="k", lw=0.5,
                            alpha=0.85, zorder=3))  # fmt: skip
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal")
    ax.grid(True, lw=0.4, alpha=0.6)
    ax.tick_params(labelsize=7)
    ax.set_title(f"closest approach, t = {result.time[r]:g} s\nagents {i + 1} & {j + 1}, "
                 f"clearance {mins[r]:.3g} m", fontsize=8)  # fmt: skip
    ax.set_xlabel("discs drawn to scale", fontsize=7)


# --------------------------------------------------------------------------- 3-D


def _sphere_mesh(centre: np.ndarray, radius: float, k: int = 16) -> tuple[np.ndarray, ...]:
    u = np.linspace(0.0, 2.0 * np.pi, k + 1)
    w = np.linspace(0.0, np.pi, k // 2 + 1)
    x = centre[0] + radius * np.outer(np.cos(u), np.sin(w))
    y = centre[1] + radius * np.outer(np.sin(u), np.sin(w))
    z = centre[2] + radius * np.outer(np.ones_like(u), np.cos(w))
    return x, y, z


def _draw_solids_3d(ax: Any, result: SimulationResult) -> None:
    """The scenario's spheres (translucent surfaces) and boxes (wire edges)."""
    from .solids import Box, Sphere

    for k, s in enumerate(getattr(result.scenario, "solids", ())):
        label = "obstacle" if k == 0 else None
        if isinstance(s, Sphere):
            ax.plot_surface(*_sphere_mesh(s.center, s.radius, 24), color="0.6", alpha=0.35,
                            lw=0, label=label)  # fmt: skip
        elif isinstance(s, Box):
            lo, hi = s.lo, s.hi
            for a in range(3):  # the 12 edges: 4 parallel to each axis
                b, c = [i for i in range(3) if i != a]
                for vb in (lo[b], hi[b]):
                    for vc in (lo[c], hi[c]):
                        seg = np.empty((2, 3))
                        seg[:, a] = (lo[a], hi[a])
                        seg[:, b] = vb
                        seg[:, c] = vc
                        ax.plot(*seg.T, color="0.3", lw=1.0, label=label)
                        label = None


def _draw_solids_2d(ax: Any, result: SimulationResult, view: tuple[int, int]) -> None:
    """The 3-D obstacles projected on the coordinate plane ``view`` (a sphere is a disc,
    a box a rectangle)."""
    from matplotlib.patches import Rectangle

    from .solids import Sphere

    a, b = view
    for s in getattr(result.scenario, "solids", ()):
        if isinstance(s, Sphere):
            ax.add_patch(Circle((s.center[a], s.center[b]), s.radius, fc="0.75", ec="0.3",
                                lw=1))  # fmt: skip
        else:
            ax.add_patch(Rectangle((s.lo[a], s.lo[b]), s.hi[a] - s.lo[a], s.hi[b] - s.lo[b],
                                   fc="0.75", ec="0.3", lw=1))  # fmt: skip

def _equal_box(ax: Any, pts: np.ndarray) -> None:
    """Equal scale on the three axes (spheres look round) around the points (m, 3)."""
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre, half = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo)) * 1.05 + 1e-9
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1.0, 1.0, 1.0))


def _plot_trajectories_3d(
    result: SimulationResult, *, title: str | None, zoom: bool, figsize: tuple[float, float]
) -> Figure:
    """Paths in 3-D, leader path, start/end markers, obstacles; the closest approach with the
    agents drawn as spheres to scale."""
    pos = result.positions
    n = result.n_agents
    colors = _colors(n)
    many = n > _MANY
    sc = result.scenario
    zoom = zoom and n >= 2
    fig = _new_figure(figsize)
    if zoom:
        gs = fig.add_gridspec(1, 2, width_ratios=[1.6, 1])
        ax = fig.add_subplot(gs[0, 0], projection="3d")
        ax_z = fig.add_subplot(gs[0, 1], projection="3d")
    else:
        ax = fig.add_subplot(projection="3d")
        ax_z = None
    _draw_solids_3d(ax, result)
    pts = [pos.reshape(-1, 3)]
    if sc.is_formation:
        lp = result.leader_position
        ax.plot(lp[:, 0], lp[:, 1], lp[:, 2], "k--", lw=1.2, label="leader 0")
        ax.scatter(*lp[0], color="white", edgecolors="k", s=25)
        ax.scatter(*lp[-1], color="k", marker="s", s=25)
        pts.append(lp)
    for s in getattr(sc, "solids", ()):
        lo = getattr(s, "lo", None)
        pts.append(np.stack([s.lo, s.hi]) if lo is not None
                   else np.stack([s.center - s.radius, s.center + s.radius]))  # fmt: skip
    lw = 0.6 if many else 1.4
    for i in range(n):
        ax.plot(pos[:, i, 0], pos[:, i, 1], pos[:, i, 2], color=colors[i], lw=lw,
                label=None if many else f"agent {i + 1}")  # fmt: skip
    ms = 9 if many else 30
    ax.scatter(pos[0, :, 0], pos[0, :, 1], pos[0, :, 2], s=ms, facecolors="white",
               edgecolors=colors, label="start", depthshade=False)  # fmt: skip
    ax.scatter(pos[-1, :, 0], pos[-1, :, 1], pos[-1, :, 2], s=ms, marker="s", c=colors,
               label="end", depthshade=False)  # fmt: skip
    _equal_box(ax, np.concatenate(pts))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ca = "ORCA on" if result.collision_avoidance else "collision avoidance off"
    ax.set_title(title or f"{sc.name}: trajectories ({ca})")
    if not many:
        ax.legend(loc="upper left", fontsize=7, frameon=False, ncols=2)
    if ax_z is not None:
        _draw_zoom_3d(ax_z, result, colors)
    return fig


def _draw_zoom_3d(ax: Any, result: SimulationResult, colors: list[Any]) -> None:
    """The closest approach of the run: every agent near it as a sphere of its radius."""
    from .metrics import pair_clearance

    pos = result.positions
    mins, pairs, _ = pair_clearance(pos, result.radius)
    r = int(np.argmin(mins))
    i, j = pairs[r]
    centre = 0.5 * (pos[r, i] + pos[r, j])
    r_max = float(result.radius.max())
    half = max(4.0 * r_max, 0.6 * float(np.linalg.norm(pos[r, i] - pos[r, j]))) + 2.0 * r_max
    near = np.flatnonzero(np.max(np.abs(pos[r] - centre), axis=1) <= half + r_max)
    for k in near:
        ax.plot_surface(*_sphere_mesh(pos[r, k], float(result.radius[k])), color=colors[k],
                        alpha=0.9, lw=0, shade=True)  # fmt: skip
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1.0, 1.0, 1.0))
    ax.tick_params(labelsize=6)
    ax.set_title(f"closest approach, t = {result.time[r]:g} s\nagents {i + 1} & {j + 1}, "
                 f"clearance {mins[r]:.3g} m (spheres to scale)", fontsize=8)  # fmt: skip


def plot_errors(
    result: SimulationResult,
    *,
    title: str | None = None,
    figsize: tuple[float, float] | None = None,
) -> Figure:
    """Formation tracking error on X and Y (and Z in 3-D) of every agent over time (the
    paper's Fig. 5).

    A third panel shows the size of the error on a log scale (max and RMS over agents), a
    fourth the minimum pairwise clearance (distance minus the sum of radii), which must stay
    at or above zero.  Formation changes are marked by vertical dashed lines.  In
    goal scenarios the error is ``position - goal``.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from .metrics import pair_clearance

    err = result.formation_error
    d = err.shape[2]
    fig = _new_figure(figsize or ((9.0, 8.5) if d == 2 else (9.0, 10.5)))
    axes = fig.subplots(d + 2, 1, sharex=True, height_ratios=[3] * d + [2, 2])
    t = result.time
    n = result.n_agents
    colors = _colors(n)
    many = n > _MANY
    styles = ["-", "--", ":", "-."]  # agents with equal errors stay distinguishable
    for k, (ax, comp) in enumerate(zip(axes[:d], "XYZ")):
        for i in range(n):
            ax.plot(t, err[:, i, k], color=colors[i], lw=0.6 if many else 1.4,
                    ls="-" if many else styles[i % 4],
                    label=None if many else f"agent {i + 1}")  # fmt: skip
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylabel(f"e_{comp.lower()} (m)")
        ax.set_title(f"{comp}-axis position tracking error", fontsize=10, loc="left")
    # the size of the error on a log scale: how far it converges (to rounding, or a residual)
    norm = np.hypot(err[..., 0], err[..., 1]) if d == 2 else np.sqrt(np.sum(err**2, axis=-1))
    ax_n = axes[d]
    ax_n.semilogy(t, np.maximum(norm.max(axis=1), 1e-16), color="k", lw=1.0,
                  label="max over agents")  # fmt: skip
    ax_n.semilogy(t, np.maximum(np.sqrt(np.mean(norm**2, axis=1)), 1e-16), color="0.5",
                  lw=1.0, ls="--", label="rms over agents")  # fmt: skip
    ax_n.set_ylabel("|e| (m)")
    ax_n.set_title("size of the error (log scale)", fontsize=10, loc="left")
    ax_n.legend(loc="upper right", fontsize=8)
    ax_c = axes[d + 1]
    if n >= 2:
        mins, _, _ = pair_clearance(result.positions, result.radius)
        ax_c.plot(t, mins, color="tab:red", lw=1.0, label="min pairwise clearance")
        ax_c.axhline(0.0, color="k", lw=0.8, ls="-")
        ax_c.set_yscale("symlog", linthresh=0.1)
    ax_c.set_ylabel("clearance (m)")
    ax_c.set_xlabel("time (s)")
    ax_c.set_title("distance minus sum of radii (< 0 = overlap)", fontsize=10, loc="left")
    for ax in axes:
        for j, tc in enumerate(result.change_times):
            ax.axvline(tc, color="0.3", ls="--", lw=1.0,
                       label="formation change" if j == 0 and ax is axes[0] else None)  # fmt: skip
        ax.grid(True, lw=0.4, alpha=0.6)
    if not many or len(result.change_times):
        axes[0].legend(loc="upper right", fontsize=8, ncols=2 if n <= 6 else 1)
    if n >= 2:
        ax_c.legend(loc="upper right", fontsize=8)
    ca = _avoidance_label(result)
    kind = "formation error" if result.scenario.is_formation else "distance to goal"
    fig.suptitle(title or f"{result.scenario.name}: {kind} ({ca})")
    return fig


def animate(
    result: SimulationResult,
    path: str | os.PathLike[str],
    *,
    fps: int = 15,
    max_frames: int = 150,
    dpi: int = 72,
    trail: int = 40,
) -> Path:
    """Write an animation of the run with agent discs drawn to scale.

    Parameters
    ----------
    result : SimulationResult
    path : path-like
        ``.gif`` (Pillow, always available) or ``.mp4`` (needs ffmpeg).  Written atomically.
    fps : int
        Frames per second.
    max_frames : int
        At most this many frames, evenly spaced over the recorded rows (first and last kept).
    dpi : int
        Resolution.
    trail : int
        Length of the fading path behind each agent, in frames.

    Returns
    -------
    pathlib.Path
    """
    from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter

    dest = Path(path)
    suffix = dest.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise InputError(f"path = {str(path)!r}: expected a .gif or .mp4 file name")
    if suffix == ".mp4" and not FFMpegWriter.isAvailable():
        raise InputError(f"path = {str(path)!r}: MP4 needs ffmpeg, which is not installed; "
                         "use a .gif name")  # fmt: skip

    pos = result.positions
    T, n = pos.shape[:2]
    frames = np.unique(np.linspace(0, T - 1, min(max_frames, T)).round().astype(int))
    colors = _colors(n)
    lp = result.leader_position
    # 2-D: the plane; 3-D: a top view (x-y) and a side view (x-z), where every agent sphere
    # projects to a disc of its radius (so the discs are still to scale)
    views = [(0, 1)] if pos.shape[2] == 2 else [(0, 1), (0, 2)]
    pts = pos.reshape(-1, pos.shape[2])
    if result.scenario.is_formation:
        pts = np.concatenate([pts, lp])
    r_max = float(result.radius.max())
    lo_all = pts.min(axis=0) - 2 * r_max - 1.0
    hi_all = pts.max(axis=0) + 2 * r_max + 1.0
    width = 7.0
    heights = [0.86 * width * (hi_all[b] - lo_all[b]) / (hi_all[a] - lo_all[a])
               for a, b in views]  # fmt: skip
    height = float(np.clip(sum(heights) + 0.9 * len(views), 3.0, 8.0 if len(views) == 1 else 9.0))
    # no layout engine: it would re-run on every frame (most of the time went there)
    fig = _new_figure((width, height), layout=None)
    fig.subplots_adjust(left=0.1, right=0.97, bottom=0.7 / height, top=1 - 0.45 / height,
                        hspace=0.35)  # fmt: skip
    axes = fig.subplots(len(views), 1, squeeze=False)[:, 0]
    discs: list[list[Any]] = []
    trails: list[list[Any]] = []
    leaders = []
    for ax, (a, b) in zip(axes, views):
        if len(views) == 1:
            _draw_obstacles(ax, result)
        else:
            _draw_solids_2d(ax, result, (a, b))
        ax.set_xlim(lo_all[a], hi_all[a])
        ax.set_ylim(lo_all[b], hi_all[b])
        ax.set_aspect("equal")
        ax.grid(True, lw=0.4, alpha=0.5)
        ax.set_xlabel(f"{'xyz'[a]} (m)")
        ax.set_ylabel(f"{'xyz'[b]} (m)")
        dv = [Circle((pos[0, i, a], pos[0, i, b]), result.radius[i], fc=colors[i], ec="k",
                     lw=0.4, zorder=3) for i in range(n)]  # fmt: skip
        for c in dv:
            ax.add_patch(c)
        discs.append(dv)
        trails.append([ax.plot([], [], color=colors[i], lw=0.8, alpha=0.6)[0]
                       for i in range(n)])  # fmt: skip
        leaders.append(ax.plot([], [], "k+", ms=10, mew=1.5, zorder=4)[0])
    label = axes[0].text(0.02, 0.97, "", transform=axes[0].transAxes, va="top", fontsize=9)
    axes[0].set_title(f"{result.scenario.name}" + (" (top and side views)" if len(views) > 1
                                                    else ""))  # fmt: skip
    step_rows = max(1, int(round((T - 1) / max(len(frames) - 1, 1))))

    def update(f: int) -> list[Any]:
        r = frames[f]
        r0 = max(0, r - trail * step_rows)
        for v, (a, b) in enumerate(views):
            for i in range(n):
                discs[v][i].center = (pos[r, i, a], pos[r, i, b])
                trails[v][i].set_data(pos[r0 : r + 1, i, a], pos[r0 : r + 1, i, b])
            if result.scenario.is_formation:
                leaders[v].set_data([lp[r, a]], [lp[r, b]])
        label.set_text(f"t = {result.time[r]:.2f} s")
        return [*(c for dv in discs for c in dv), *(t for tv in trails for t in tv), *leaders,
                label]

    anim = FuncAnimation(fig, update, frames=len(frames), blit=False)
    writer = PillowWriter(fps=fps) if suffix == ".gif" else FFMpegWriter(fps=fps)
    with atomic_path(dest, suffix=suffix) as tmp:
        anim.save(tmp, writer=writer, dpi=dpi)
    return dest


def _avoidance_label(result: SimulationResult) -> str:
    method = getattr(result, "avoidance_method", "orca" if result.collision_avoidance else "none")
    return {"orca": "ORCA on", "avo": "AVO on"}.get(method, "collision avoidance off")


def plot_acceleration(
    result: SimulationResult,
    *,
    title: str | None = None,
    figsize: tuple[float, float] = (9.0, 5.5),
) -> Figure:
    """Acceleration of every agent over time, ``|V_{k+1} - V_k| / dt`` between recorded rows
    (m/s²), with the scenario's ``max_accel`` and the formation changes (their transition
    windows shaded).  A second panel shows in which steps the formation input was clipped
    to ``max_accel`` (number of agents).

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = _new_figure(figsize)
    axes = fig.subplots(2, 1, sharex=True, height_ratios=[3, 1])
    t = result.time
    n = result.n_agents
    colors = _colors(n)
    many = n > _MANY
    if t.size > 1:
        acc = np.hypot(*np.moveaxis(np.diff(result.velocities, axis=0), -1, 0))
        acc = acc / np.diff(t)[:, None]
        for i in range(n):
            axes[0].plot(t[1:], acc[:, i], color=colors[i], lw=0.6 if many else 1.2,
                         label=None if many else f"agent {i + 1}")
    a = result.scenario.agents
    if a.max_accel is not None:
        axes[0].axhline(float(np.max(a.max_accel)), color="k", ls="--", lw=1.0,
                        label="max_accel")
    axes[0].set_ylabel("|dV|/dt (m/s²)")
    axes[0].set_title("acceleration", fontsize=10, loc="left")
    sat = getattr(result, "saturated", None)
    if sat is not None:
        axes[1].plot(np.arange(sat.size) * result.dt, sat, color="tab:orange", lw=1.0)
    axes[1].set_ylabel("agents")
    axes[1].set_xlabel("time (s)")
    axes[1].set_title("formation input clipped to max_accel", fontsize=10, loc="left")
    f = result.scenario.formation
    transitions = f.transitions if f is not None and f.transitions else ()
    for ax in axes:
        for j, tc in enumerate(result.change_times):
            ax.axvline(tc, color="0.3", ls="--", lw=1.0,
                       label="formation change" if j == 0 and ax is axes[0] else None)
            if j < len(transitions) and transitions[j] > 0:
                ax.axvspan(tc, tc + transitions[j], color="0.85", zorder=0)
        ax.grid(True, lw=0.4, alpha=0.6)
    axes[0].legend(loc="upper right", fontsize=8, ncols=2 if n <= 6 else 1)
    fig.suptitle(title or f"{result.scenario.name}: acceleration ({_avoidance_label(result)})")
    return fig
