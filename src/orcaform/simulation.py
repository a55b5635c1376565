"""The hybrid simulation: consensus formation control feeding ORCA.

One step, from one snapshot of all agents (RVO2's two-phase step):

1. the formation controller gives each follower an acceleration ``u`` (goal scenarios: the
   preferred velocity heads straight for the goal instead);
2. the preferred velocity is ``v_pref = V + u dt`` (plus the optional tiny random perturbation),
   clamped to each agent's ``max_speed``;
3. ORCA turns the preferred velocities into collision-free ones, ``v_new`` (with collision
   avoidance off, ``v_new = v_pref``: pure formation control); the safety layer
   (:mod:`orcaform.safety`, ``[collision_avoidance] safety``, on by default with avoidance)
   then alters ``v_new`` only where it would let agents overlap;
4. every agent is updated: ``V <- v_new``, ``P <- P + v_new dt``.

With avoidance off and speeds below ``max_speed`` this is exactly the linear discrete closed
loop ``e_{k+1} = A_d e_k`` of :func:`orcaform.stability.discrete_matrix` (``V += u dt`` first,
then ``P += V dt``).

Shape convention of :class:`SimulationResult`: ``T`` recorded rows, row 0 the initial state,
then one row per ``record_every`` steps (the last step is always recorded); ``n`` agents; time
series of per-agent vectors are ``(T, n, d)`` float64, of leader vectors ``(T, d)``, with
``d = 2`` for a planar scenario and ``d = 3`` when its positions are ``[x, y, z]``
(``Scenario.dim``; 3-D runs avoid with :mod:`orcaform.orca3d`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import InputError
from .io import atomic_save_npz
from .scenario import Scenario, load_scenario
from .second_order import circle_goal_velocities, saturate

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

__all__ = [
    "Simulation", "SimulationResult", "clamp_speed", "compiled_loop_support", "goal_velocities",
    "run_scenario",
]


# --------------------------------------------------------------------------- small pieces


def _row_norms(x: np.ndarray) -> np.ndarray:
    """Norms of the rows of (n, d): ``np.hypot`` in 2-D (bit for bit what 2-D runs always
    used), ``sqrt(x^2 + y^2 + z^2)`` in 3-D."""
    if x.shape[-1] == 2:
        return np.hypot(x[..., 0], x[..., 1])
    return np.sqrt(np.sum(x * x, axis=-1))


def clamp_speed(velocities: np.ndarray, max_speed: np.ndarray) -> np.ndarray:
    """Scale each velocity down to at most its agent's ``max_speed``.

    Parameters
    ----------
    velocities : ndarray, shape (n, d)
        Velocities (m/s).
    max_speed : ndarray, shape (n,)
        Speed limits (m/s).

    Returns
    -------
    ndarray, shape (n, d)
        A new array; rows already within the limit are unchanged bit for bit.
    """
    speed = _row_norms(velocities)
    over = speed > max_speed
    out = velocities.copy()
    if over.any():
        out[over] *= (max_speed[over] / speed[over])[:, None]
    return out


def goal_velocities(
    positions: np.ndarray, goals: np.ndarray, pref_speed: np.ndarray, dt: float
) -> np.ndarray:
    """Preferred velocities straight toward the goals (pure-ORCA scenarios).

    ``v = s g / |g|`` when ``|g| > s dt``, else ``g / dt`` (arrive exactly in one step), with
    ``g = goal - position`` and ``s`` the preferred speed.

    Parameters
    ----------
    positions, goals : ndarray, shape (n, d)
        Positions and goals (m).
    pref_speed : ndarray, shape (n,)
        Preferred speeds (m/s).
    dt : float
        Time step (s).

    Returns
    -------
    ndarray, shape (n, d)
        Preferred velocities (m/s).
    """
    g = goals - positions
    dist = _row_norms(g)
    far = dist > pref_speed * dt
    out = g / dt
    out[far] = g[far] * (pref_speed[far] / dist[far])[:, None]
    return out


# --------------------------------------------------------------------------- result


@dataclass
class SimulationResult:
    """Arrays of one run.  ``T`` recorded rows (row 0 = initial state), ``n`` agents.

    Attributes
    ----------
    scenario : Scenario
        The scenario that was run.
    time : ndarray, shape (T,)
        Time of each row (s).
    step : ndarray, shape (T,), int64
        Step index of each row (``time = step * dt``).
    positions, velocities : ndarray, shape (T, n, d), d = 2 or 3
        State at each row (m, m/s).
    pref_velocities : ndarray, shape (T, n, d)
        Preferred velocity computed from the state of that row (the input of the ORCA step
        that leaves it; for the last row, what the next step would have used).
    leader_position, leader_velocity : ndarray, shape (T, d)
        The (virtual) leader; zeros in goal scenarios.
    offsets : ndarray, shape (T, n, d)
        Offsets ``H`` in force at each row; in goal scenarios, the goals relative to the
        origin (so that ``formation_error`` is the distance vector to the goal).
    radius : ndarray, shape (n,)
        Agent radii (m).
    collision_avoidance : bool
        Whether ORCA was on.
    change_times : ndarray, shape (c,)
        Times (s) at which the formation changed.
    deadlock_log : dict or None
        What the jam resolver did (:meth:`orcaform.deadlock.JamResolver.summary`); ``None``
        when it was off.
    saturated : ndarray, shape (n_steps,), int64, or None
        With ``agents.max_accel``: how many agents' formation input ``u`` was clipped to
        ``max_accel`` in each step (None without a limit).
    avoidance_method : str
        ``"orca"``, ``"avo"`` or ``"none"``.
    safety : bool
        Whether the safety layer (:mod:`orcaform.safety`) was on.
    safety_acted : ndarray, shape (n_steps,), int64
        Per simulation step (every step, not only the recorded rows): the number of agents
        whose velocity the safety layer altered (zeros when it was off).
    safety_dv_max, safety_dv_sum : ndarray, shape (n_steps,)
        Per step: largest and summed ``|v_final - v_avoidance|`` over the agents (m/s).
    """

    scenario: Scenario
    time: np.ndarray
    step: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    pref_velocities: np.ndarray
    leader_position: np.ndarray
    leader_velocity: np.ndarray
    offsets: np.ndarray
    radius: np.ndarray
    collision_avoidance: bool
    change_times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    wall_time: float = 0.0
    deadlock_log: dict[str, Any] | None = None
    saturated: np.ndarray | None = None
    avoidance_method: str = "orca"
    safety: bool = False
    safety_acted: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    safety_dv_max: np.ndarray = field(default_factory=lambda: np.zeros(0))
    safety_dv_sum: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def n_agents(self) -> int:
        """Number of agents ``n``."""
        return int(self.positions.shape[1])

    @property
    def dim(self) -> int:
        """2 (planar run) or 3 (spatial run)."""
        return int(self.positions.shape[2])

    @property
    def dt(self) -> float:
        """Simulation time step (s)."""
        return float(self.scenario.dt)

    @property
    def formation_error(self) -> np.ndarray:
        """Position tracking error ``e_P = P - P_L - H``, shape (T, n, d) (m)."""
        return self.positions - self.leader_position[:, None, :] - self.offsets

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays written to ``trajectory.npz`` (names as in the file)."""
        return {
            "time": self.time,
            "step": self.step,
            "positions": self.positions,
            "velocities": self.velocities,
            "pref_velocities": self.pref_velocities,
            "leader_position": self.leader_position,
            "leader_velocity": self.leader_velocity,
            "offsets": self.offsets,
            "radius": self.radius,
            "change_times": self.change_times,
            "dt": np.float64(self.dt),
            "collision_avoidance": np.bool_(self.collision_avoidance),
            "safety": np.bool_(self.safety),
            "safety_acted": self.safety_acted,
            "safety_dv_max": self.safety_dv_max,
            "safety_dv_sum": self.safety_dv_sum,
        }

    def save(self, path: str | Path) -> Path:
        """Write the arrays to ``path`` (an ``.npz`` file) atomically; return the path.

        The same scenario and seed give a bit-identical file.
        """
        return atomic_save_npz(path, **self.arrays())

    def to_pandas(self) -> pd.DataFrame:
        """Tidy table, one row per (recorded time, agent).

        Columns: ``time, step, agent`` (1-based), ``x, y, vx, vy, pvx, pvy`` (state and
        preferred velocity), ``ex, ey`` (formation error), ``leader_x, leader_y``; 3-D runs
        add ``z, vz, pvz, ez, leader_z``.
        """
        import pandas as pd

        T, n = self.positions.shape[:2]
        err = self.formation_error
        axes = "xyz"[: self.dim]
        cols: dict[str, np.ndarray] = {
            "time": np.repeat(self.time, n),
            "step": np.repeat(self.step, n),
            "agent": np.tile(np.arange(1, n + 1), T),
        }
        for prefix, arr in (("", self.positions), ("v", self.velocities),
                            ("pv", self.pref_velocities), ("e", err)):  # fmt: skip
            for k, ax in enumerate(axes):
                cols[f"{prefix}{ax}"] = arr[..., k].ravel()
        for k, ax in enumerate(axes):
            cols[f"leader_{ax}"] = np.repeat(self.leader_position[:, k], n)
        return pd.DataFrame(cols)

    def metrics(self) -> dict[str, Any]:
        """:func:`orcaform.metrics.compute_metrics` of this run."""
        from .metrics import compute_metrics

        return compute_metrics(self)

    def plot(self, kind: str = "trajectories", **kw: Any) -> Any:
        """Draw the run; ``kind`` is ``"trajectories"`` (Fig. 3/4), ``"errors"`` (Fig. 5) or
        ``"acceleration"`` (``|dV|/dt`` against ``max_accel``).

        Returns the matplotlib ``Figure``; ``kw`` goes to the :mod:`orcaform.viz` function.
        """
        from . import viz

        if kind == "trajectories":
            return viz.plot_trajectories(self, **kw)
        if kind == "errors":
            return viz.plot_errors(self, **kw)
        if kind == "acceleration":
            return viz.plot_acceleration(self, **kw)
        raise InputError(
            f"kind = {kind!r}: expected 'trajectories', 'errors' or 'acceleration'")


# --------------------------------------------------------------------------- simulation


def _orca_stepper(scenario: Scenario) -> Callable[[np.ndarray, np.ndarray, np.ndarray], Any]:
    """A function ``(P, V, v_pref) -> v_new`` running the scenario's avoidance method (ORCA,
    or AVO followed by its velocity relaxation) with the scenario's parameters."""
    if scenario.dim == 3:
        return _orca3d_stepper(scenario)
    from .orca import api

    a = scenario.agents
    if scenario.avoidance_method == "avo":
        from .second_order import avo_stepper

        return avo_stepper(scenario)
    # Parameters are validated once here; each step only checks the state arrays.
    return api.VelocitySolver(
        np.asarray(a.positions).shape[0],
        time_step=scenario.dt,
        radius=a.radius,
        max_speed=a.max_speed,
        neighbor_dist=a.neighbor_dist,
        max_neighbors=a.max_neighbors,
        time_horizon=a.time_horizon,
        time_horizon_obst=a.time_horizon_obst,
        obstacles=scenario.obstacle_set(),
    )


def _orca3d_stepper(scenario: Scenario) -> Callable[[np.ndarray, np.ndarray, np.ndarray], Any]:
    """The 3-D counterpart of :func:`_orca_stepper`: :mod:`orcaform.orca3d` (RVO2-3D's ORCA
    in float64, plus the scenario's spheres and boxes, which RVO2-3D lacks)."""
    try:
        from .orca3d import VelocitySolver3D
    except ImportError:
        raise InputError(
            f"{scenario.source}: a 3-D run with collision avoidance needs orcaform.orca3d, "
            "which this installation lacks; set collision_avoidance.enabled = false"
        ) from None
    a = scenario.agents
    return VelocitySolver3D(
        a.positions.shape[0],
        time_step=scenario.dt,
        radius=a.radius,
        max_speed=a.max_speed,
        neighbor_dist=a.neighbor_dist,
        max_neighbors=a.max_neighbors,
        time_horizon=a.time_horizon,
        time_horizon_obst=a.time_horizon_obst,
        obstacles=orca3d_obstacles(scenario.solids),
    )


def _safety_stepper(scenario: Scenario) -> Any:
    """The safety layer with the scenario's parameters (a :class:`orcaform.safety.SafetyFilter`,
    second order where ``agents.max_accel`` is set; in 3-D a
    :class:`orcaform.safety3d.SafetyFilter3D`), or None when it is off: ``safety = false`` or
    no collision avoidance at all."""
    if not (scenario.collision_avoidance and scenario.safety):
        return None
    a = scenario.agents
    if scenario.dim == 3:
        from .safety3d import SafetyFilter3D

        return SafetyFilter3D(a.n, time_step=scenario.dt, radius=a.radius,
                              max_speed=a.max_speed,
                              obstacles=orca3d_obstacles(scenario.solids))
    from .safety import SafetyFilter

    return SafetyFilter(a.n, time_step=scenario.dt, radius=a.radius, max_speed=a.max_speed,
                        max_accel=a.max_accel, obstacles=scenario.obstacle_set())


def orca3d_obstacles(solids: tuple[Any, ...]) -> Any:
    """The scenario's :mod:`orcaform.solids` as an ``orcaform.orca3d.Obstacles3D`` (``None``
    when there are none)."""
    if not solids:
        return None
    from .orca3d import Obstacles3D
    from .solids import Sphere

    spheres = [[*s.center, s.radius] for s in solids if isinstance(s, Sphere)]
    boxes = [[*s.lo, *s.hi] for s in solids if not isinstance(s, Sphere)]
    return Obstacles3D(spheres=np.array(spheres).reshape(-1, 4),
                       boxes=np.array(boxes).reshape(-1, 6))  # fmt: skip


def _assign_slots(plan: Any, phase: int, relative_positions: np.ndarray) -> Any:
    """``plan`` with the offsets of ``phase`` re-assigned to the followers optimally
    (``[formation] assignment = "optimal"``, :func:`orcaform.formation.optimal_assignment`)."""
    import dataclasses

    from .formation import optimal_assignment

    offsets = list(plan.offsets)
    offsets[phase] = optimal_assignment(relative_positions, offsets[phase])
    return dataclasses.replace(plan, offsets=tuple(offsets))


def _jam_kernel_args(jam: Any, sc: Scenario, pref_speed: np.ndarray | None) -> tuple:
    """The ``jam`` argument of :func:`orcaform.loop.run_steps` (the same detour speeds as the
    Python loop: ``max_speed`` and ``1 / hold`` in a formation, the preferred speed toward
    goals)."""
    from .deadlock import JamResolver

    on = jam is not None
    r = jam if on else JamResolver(sc.n_agents, sc.dt)
    if pref_speed is None:
        speed, rate = sc.agents.max_speed, 1.0 / r.params.approach
    else:
        speed, rate = pref_speed, np.inf
    return (on, r.kernel_state(), r.kernel_params(),
            np.ascontiguousarray(speed, dtype=np.float64), float(rate))  # fmt: skip


def _jam_resolver(scenario: Scenario) -> Any:
    """The scenario's :class:`~orcaform.deadlock.JamResolver`, or None when it is off."""
    if scenario.deadlock != "resolve" or not scenario.collision_avoidance:
        return None
    from .deadlock import JamResolver

    return JamResolver(scenario.n_agents, scenario.dt, seed=scenario.seed)


#: A run whose arrays would need more than this many bytes is refused up front (a clear error
#: instead of a MemoryError after minutes of work).
MAX_RUN_BYTES = 8 * 2**30


def run_memory_estimate(n_agents: int, n_steps: int, record_every: int, dim: int = 2) -> int:
    """Bytes a run holds: per-step leader/time tables plus the recorded ``(T, n, d)`` arrays."""
    # time, step, phase, leader position/velocity/acceleration, three safety-layer records
    per_step = 8 * (6 + 3 * dim)
    rows = n_steps // record_every + 2
    return (n_steps + 1) * per_step + rows * n_agents * dim * 8 * 4


def _check_memory(sc: Scenario) -> None:
    need = run_memory_estimate(sc.n_agents, sc.n_steps, sc.record_every, sc.dim)
    if need > MAX_RUN_BYTES:
        raise InputError(
            f"duration = {sc.duration:g} s at dt = {sc.dt:g} s is {sc.n_steps} steps; with "
            f"record_every = {sc.record_every} the run needs about {need / 2**30:.3g} GiB "
            f"(limit {MAX_RUN_BYTES / 2**30:g} GiB): shorten duration or raise dt or "
            "record_every"
        )


#: Above this many bytes of pre-drawn preferred-velocity noise the compiled loop is not used.
MAX_NOISE_BYTES = 256 * 2**20

# Placeholders of the right types for the pieces a run does not use (one compiled
# specialisation serves every configuration).
_NO_CONTROLLER = (np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0),
                  np.zeros(0), 0.0, 0.0)


def _no_solver_args() -> tuple:
    from .orca import api

    return api.VelocitySolver(0, time_step=1.0, radius=1.0, max_speed=1.0, neighbor_dist=1.0,
                              max_neighbors=1, time_horizon=1.0,
                              time_horizon_obst=1.0).kernel_args()


def _no_safety() -> Any:
    from .safety import SafetyFilter

    return SafetyFilter(0, time_step=1.0, radius=1.0, max_speed=1.0)


def compiled_loop_support(scenario: Scenario) -> str | None:
    """Why the compiled loop (:mod:`orcaform.loop`) cannot run ``scenario``, or None if it can.

    Supported: formation and goal scenarios, with or without ORCA and obstacles, with or
    without ``pref_noise``.  Not supported (the Python loop runs instead):

    * 3-D runs (``Scenario.dim == 3``: their avoidance is :mod:`orcaform.orca3d`, not yet
      composed into the compiled loop);
    * ``collision_avoidance.method = "avo"``, ``agents.max_accel`` (saturation of ``u``),
      ``agents.goal_rule = "circle"`` and blended formation transitions
      (:mod:`orcaform.second_order`: not yet composed into the compiled loop), and
      ``formation.assignment = "optimal"`` (scipy, once per change);
    * ``pref_noise > 0`` when the pre-drawn noise, ``(n_steps + 1) * n * 16`` bytes, would
      exceed :data:`MAX_NOISE_BYTES` (the compiled loop draws it all before the first step).
    """
    sc = scenario
    if sc.dim != 2:
        return "3-D runs are not compiled yet"
    if sc.collision_avoidance and sc.avoidance_method != "orca":
        return f"collision_avoidance.method = {sc.avoidance_method!r} is not compiled yet"
    if sc.agents.max_accel is not None:
        return "agents.max_accel (input saturation) is not compiled yet"
    if sc.agents.goal_rule != "arrive":
        return f"agents.goal_rule = {sc.agents.goal_rule!r} is not compiled yet"
    if sc.formation is not None and sc.formation.assignment != "fixed":
        return "formation.assignment = 'optimal' is not compiled yet"
    if sc.formation is not None and any(t > 0.0 for t in (sc.formation.transitions or ())):
        return "formation transitions (blended offset changes) are not compiled yet"
    if sc.agents.pref_noise > 0.0 and (sc.n_steps + 1) * sc.n_agents * 16 > MAX_NOISE_BYTES:
        return (f"pref_noise > 0 with {sc.n_steps} steps of {sc.n_agents} agents needs more "
                f"than {MAX_NOISE_BYTES // 2**20} MB of pre-drawn noise")
    return None


class Simulation:
    """Run a scenario with the hybrid method.

    Parameters
    ----------
    scenario : Scenario or str or path
        A loaded scenario, or a name/path for :func:`~orcaform.scenario.load_scenario`.
    collision_avoidance : bool, optional
        Override the scenario's ``collision_avoidance.enabled``.

    Examples
    --------
    >>> from orcaform import Simulation
    >>> result = Simulation("paper-1").run()          # doctest: +SKIP
    >>> result.positions.shape                         # doctest: +SKIP
    (4001, 4, 2)
    """

    def __init__(self, scenario: Scenario | str | Path, *, collision_avoidance: bool | None = None):
        if not isinstance(scenario, Scenario):
            scenario = load_scenario(scenario)
        if collision_avoidance is not None and collision_avoidance != scenario.collision_avoidance:
            from .scenario import avoidance_overrides

            scenario = scenario.with_overrides(
                avoidance_overrides(scenario, bool(collision_avoidance))
            )
        self.scenario = scenario

    def run(self, progress: bool = False, *, compiled: bool | None = None) -> SimulationResult:
        """Simulate ``scenario.n_steps`` steps and return the recorded arrays.

        Parameters
        ----------
        progress : bool
            Show a tqdm progress bar on stderr (only when stderr is a terminal).
        compiled : bool, optional
            ``None`` (default): run the whole loop in numba (:mod:`orcaform.loop`) when the
            configuration is supported (:func:`compiled_loop_support`), else the Python loop.
            ``False``: always the Python loop (the reference the compiled one is tested
            against).  ``True``: the compiled loop, or an :class:`InputError` saying why it
            cannot run this scenario.  Both loops give bit-identical results.

        Returns
        -------
        SimulationResult
        """
        import time as _time

        t_start = _time.perf_counter()
        sc = self.scenario
        a = sc.agents
        n, dt, n_steps, every = sc.n_agents, sc.dt, sc.n_steps, sc.record_every
        d = sc.dim
        _check_memory(sc)
        rng = np.random.default_rng(sc.seed)
        steps_all = np.arange(n_steps + 1, dtype=np.int64)
        times_all = steps_all * dt

        if sc.is_formation:
            from .formation import ConsensusController
            from .second_order import offset_plan

            controller = ConsensusController(sc.topology(), sc.k1, sc.k2)
            plan = offset_plan(sc)
            lp_all, lv_all, la_all = (
                np.asarray(x, dtype=np.float64)
                for x in sc.leader_trajectory().state(times_all)
            )
            phase_offsets = [sc.formation.offsets] + [h for _, h in sc.formation.changes]
            phase_of_step = np.zeros(n_steps + 1, dtype=np.int64)
            for k_c in sc.change_steps():
                phase_of_step[k_c:] += 1
            change_times = np.array(
                [t for (t, _), k_c in zip(sc.formation.changes, sc.change_steps())
                 if k_c <= n_steps], dtype=np.float64,
            )  # fmt: skip
        else:
            lp_all = lv_all = np.zeros((n_steps + 1, d))
            phase_offsets = [a.goals]
            phase_of_step = np.zeros(n_steps + 1, dtype=np.int64)
            pref_speed = a.pref_speed if a.pref_speed is not None else a.max_speed
            change_times = np.zeros(0)

        max_accel = a.max_accel
        saturated = np.zeros(n_steps + 1, dtype=np.int64) if max_accel is not None else None
        jam = _jam_resolver(sc)  # None unless [collision_avoidance] deadlock = "resolve"

        def preferred(k: int, p: np.ndarray, v: np.ndarray, final: bool = False) -> np.ndarray:
            nonlocal plan
            if sc.is_formation:
                ph = phase_of_step[k]
                new_phase = k > 0 and ph != phase_of_step[k - 1]
                if new_phase and sc.formation.assignment == "optimal" and not final:
                    plan = _assign_slots(plan, ph, p - lp_all[k])
                h, hd, hdd = plan.at(ph, times_all[k])
                if hd is None:
                    u = controller.acceleration(p, v, h, lp_all[k], lv_all[k], la_all[k])
                else:
                    # Feed-forward of the blend: e_V = V - V_L - Hdot, u += Hddot.
                    u = controller.acceleration(p, v - hd, h, lp_all[k], lv_all[k],
                                                la_all[k]) + hdd
                u = np.asarray(u, dtype=np.float64)
                if max_accel is not None:
                    saturated[k] = saturate(u, max_accel, u)
                vp = v + u * dt
                if jam is not None and not final:
                    err = p - lp_all[k] - h
                    if jam.update(k, err, reset=new_phase).any():
                        jam.steer(vp, err, lv_all[k], a.max_speed, 1.0 / jam.params.approach, dt)
            else:
                vp = (goal_velocities(p, a.goals, pref_speed, dt) if a.goal_rule == "arrive"
                      else circle_goal_velocities(p, a.goals, pref_speed))
                if jam is not None and not final:
                    err = p - a.goals
                    if jam.update(k, err).any():
                        jam.steer(vp, err, np.zeros(d), pref_speed, np.inf, dt)
            if a.pref_noise > 0.0 and d == 2:
                # RVO2 Blocks.cc: uniform direction, uniform magnitude in [0, pref_noise).
                draw = rng.random((n, 2))
                ang = 2.0 * np.pi * draw[:, 0]
                mag = a.pref_noise * draw[:, 1]
                vp = vp + mag[:, None] * np.column_stack((np.cos(ang), np.sin(ang)))
            elif a.pref_noise > 0.0:
                # the same in 3-D: a direction uniform on the sphere (uniform azimuth and
                # uniform z = cos(polar angle)), magnitude uniform in [0, pref_noise)
                draw = rng.random((n, 3))
                ang = 2.0 * np.pi * draw[:, 0]
                z = 2.0 * draw[:, 1] - 1.0
                rho = np.sqrt(np.maximum(1.0 - z * z, 0.0))
                mag = a.pref_noise * draw[:, 2]
                unit = np.column_stack((rho * np.cos(ang), rho * np.sin(ang), z))
                vp = vp + mag[:, None] * unit
            return clamp_speed(vp, a.max_speed)

        orca = _orca_stepper(sc) if sc.collision_avoidance else None
        safety = _safety_stepper(sc)
        acted = np.zeros(n_steps, dtype=np.int64)
        dv_max = np.zeros(n_steps)
        dv_sum = np.zeros(n_steps)

        rec = steps_all[::every]
        if rec[-1] != n_steps:  # the last step is always recorded
            rec = np.append(rec, np.int64(n_steps))
        T = rec.size
        pos = np.empty((T, n, d))
        vel = np.empty((T, n, d))
        pref = np.empty((T, n, d))

        reason = compiled_loop_support(sc)
        if compiled and reason is not None:
            raise InputError(f"compiled = True: the compiled loop cannot run this scenario "
                             f"({reason})")
        bar = _progress_bar(n_steps, sc.name) if progress else None
        if compiled is not False and reason is None:
            from . import loop

            if sc.is_formation:
                ctl_args = controller.kernel_args()
                offsets_all = np.ascontiguousarray(np.stack(phase_offsets), dtype=np.float64)
                goals = np.zeros((n, 2))
                speed_goal = np.zeros(n)
                la = la_all
            else:
                ctl_args = _NO_CONTROLLER
                offsets_all = np.zeros((1, n, 2))
                goals = np.ascontiguousarray(a.goals, dtype=np.float64)
                speed_goal = np.ascontiguousarray(pref_speed, dtype=np.float64)
                la = lp_all
            if a.pref_noise > 0.0:
                # The draws of the Python loop, all at once: one (n, 2) block per call of
                # preferred(), n_steps + 1 calls, from the same Generator stream.
                draw = rng.random((n_steps + 1, n, 2))
                ang = 2.0 * np.pi * draw[..., 0]
                mag = a.pref_noise * draw[..., 1]
                noise = mag[..., None] * np.stack((np.cos(ang), np.sin(ang)), axis=-1)
            else:
                noise = np.zeros((0, n, 2))
            solver_args = orca.kernel_args() if orca is not None else _no_solver_args()
            jam_args = _jam_kernel_args(jam, sc, pref_speed if not sc.is_formation else None)
            safety_args = (safety is not None,
                           (safety if safety is not None else _no_safety()).kernel_args(),
                           acted, dv_max, dv_sum)
            p = np.ascontiguousarray(a.positions, dtype=np.float64).copy()
            v = np.ascontiguousarray(a.velocities, dtype=np.float64).copy()
            row = 0
            block = n_steps if bar is None else max(1, min(n_steps, 1000))
            for k0 in range(0, max(n_steps, 1), max(block, 1)):
                k1 = min(n_steps, k0 + block)
                row = loop.run_steps(
                    k0, k1, n_steps, row, sc.is_formation, ctl_args, offsets_all,
                    phase_of_step, lp_all, lv_all, la, goals, speed_goal, noise,
                    np.ascontiguousarray(a.max_speed, dtype=np.float64), float(dt),
                    orca is not None, solver_args, rec, p, v, pos, vel, pref, jam_args,
                    safety_args,
                )
                if bar is not None:
                    bar.update(k1 - k0)
            if bar is not None:
                bar.close()
        else:
            p = a.positions.copy()
            v = a.velocities.copy()
            row = 0
            for k in range(n_steps):
                vp = preferred(k, p, v)
                if k == rec[row]:
                    pos[row], vel[row], pref[row] = p, v, vp
                    row += 1
                v_new = np.asarray(orca(p, v, vp), dtype=np.float64) if orca is not None else vp
                if safety is not None:
                    v_safe, changed = safety(p, v, v_new)
                    if changed.any():
                        dv = _row_norms(v_safe[changed] - v_new[changed])
                        acted[k], dv_max[k], dv_sum[k] = changed.sum(), dv.max(), dv.sum()
                    v_new = v_safe
                v = v_new
                p = p + v_new * dt
                if bar is not None and (k + 1) % 100 == 0:
                    bar.update(100)
            pos[row], vel[row], pref[row] = p, v, preferred(n_steps, p, v, final=True)
            if bar is not None:
                bar.update(n_steps - bar.n)
                bar.close()

        offsets = np.stack(phase_offsets)[phase_of_step[rec]]
        if sc.is_formation and any(t > 0.0 for t in plan.transitions):
            # (Inside a blend the offsets in force are not a phase's.)
            for r, k in enumerate(rec):
                offsets[r] = plan.at(phase_of_step[k], times_all[k])[0]
        elif sc.is_formation:
            # Without blends plan.at gives the phase's offsets (as re-assigned during the run
            # with formation.assignment = "optimal"): one index instead of a call per row.
            offsets = np.stack(plan.offsets)[phase_of_step[rec]]
        return SimulationResult(
            scenario=sc,
            time=times_all[rec],
            step=rec,
            positions=pos,
            velocities=vel,
            pref_velocities=pref,
            leader_position=np.ascontiguousarray(lp_all[rec]),
            leader_velocity=np.ascontiguousarray(lv_all[rec]),
            offsets=offsets,
            radius=a.radius.copy(),
            collision_avoidance=sc.collision_avoidance,
            change_times=change_times,
            wall_time=_time.perf_counter() - t_start,
            saturated=saturated[:n_steps] if saturated is not None else None,
            avoidance_method=sc.avoidance_method,
            deadlock_log=None if jam is None else jam.summary(dt),
            safety=safety is not None,
            safety_acted=acted,
            safety_dv_max=dv_max,
            safety_dv_sum=dv_sum,
        )


def _progress_bar(total: int, name: str) -> Any:
    from tqdm.auto import tqdm

    # disable=None: silent when stderr is not a terminal (CI logs, pipes).
    return tqdm(total=total, desc=name, unit="step", disable=None, leave=False, mininterval=0.5)


def run_scenario(scenario: Scenario | str | Path, progress: bool = False) -> SimulationResult:
    """Load (if needed) and run a scenario: ``Simulation(scenario).run(progress)``."""
    return Simulation(scenario).run(progress=progress)
