"""The ``orcaform`` command line: a thin layer over the library.

``orcaform run SCENARIO``    simulate, write trajectory.npz, metrics.json and the figures
``orcaform check SCENARIO``  stability report of the scenario's graph, gains and dt
``orcaform list``            the built-in scenarios
``orcaform sweep SWEEP``     a parameter sweep on Dask (``orcaform.sweep``)
``orcaform view DIR``        write DIR/viewer.html (``orcaform.viewer``) and open it

Every user mistake (unknown scenario, malformed file, bad value, graph without spanning
tree, bad option) is one line on stderr and exit code 2, never a traceback -- except that
``check`` reports a graph without spanning tree and gains <= 0 in its stability report
(exit code 1), since naming the failing condition is its job.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from .errors import OrcaformError

__all__ = ["main"]

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is a single line (and exit code 2)."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _parse_set(items: Sequence[str]) -> dict[str, object]:
    """``KEY=VALUE`` pairs; VALUE is read as a TOML value (``0.5``, ``true``, ``[1, 2]``),
    else taken as a string."""
    out: dict[str, object] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise OrcaformError(f"--set {item!r}: expected KEY=VALUE, e.g. agents.radius=0.5")
        try:
            out[key.strip()] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            out[key.strip()] = value
    return out


def _build_parser() -> argparse.ArgumentParser:
    from . import __version__

    p = _Parser(prog="orcaform", description="Formation control with ORCA collision avoidance "
                "(the hybrid method of Sui et al.).")  # fmt: skip
    p.add_argument("--version", action="version", version=f"orcaform {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    r = sub.add_parser("run", help="simulate a scenario and write its outputs",
                       description="Simulate a scenario; write trajectory.npz, metrics.json, "
                       "trajectories.png and errors.png (and an animation with --animate, the "
                       "interactive viewer.html with --html).")
    r.add_argument("scenario", metavar="SCENARIO", help="built-in name (orcaform list) or a "
                   ".toml file")  # fmt: skip
    r.add_argument("--out", metavar="DIR", help="output folder (default: runs/NAME)")
    r.add_argument("--no-avoidance", action="store_true",
                   help="switch ORCA off: pure formation control (v_new = v_pref)")
    r.add_argument("--no-safety", action="store_true",
                   help="switch the no-overlap safety layer off (plain RVO2 behaviour; same "
                   "as --set collision_avoidance.safety=false)")
    r.add_argument("--animate", action="store_true", help="also write animation.gif")
    r.add_argument("--html", action="store_true", help="also write viewer.html, the "
                   "interactive viewer (orcaform view)")  # fmt: skip
    r.add_argument("--dt", type=float, metavar="S", help="override the time step (s)")
    r.add_argument("--duration", type=float, metavar="S", help="override the duration (s)")
    r.add_argument("--seed", type=int, metavar="N", help="override the seed")
    r.add_argument("--record-every", type=int, metavar="K",
                   help="keep every K-th step in trajectory.npz (metrics use the kept rows)")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override any scenario key, e.g. --set agents.time_horizon=2 "
                   "(repeatable)")  # fmt: skip
    r.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--json", action="store_true", help="print the metrics as JSON instead of "
                   "the summary table")  # fmt: skip
    r.set_defaults(handler=_cmd_run)

    c = sub.add_parser("check", help="stability report for a scenario's graph, gains and dt",
                       description="Print the stability report (spanning tree, Hurwitz, decay "
                       "rate, largest stable dt) of the scenario's graph, gains and time step. "
                       "Exit code 0 when fine, 1 when the report lists problems.")
    c.add_argument("scenario", metavar="SCENARIO")
    c.add_argument("--dt", type=float, metavar="S", help="check this time step instead")
    c.add_argument("--json", action="store_true", help="print the report as JSON")
    c.add_argument("--max-accel", type=float, metavar="A", help="report the initial-error "
                   "region in which the formation input never exceeds A m/s^2 (default: the "
                   "scenario's agents.max_accel, if any)")
    c.set_defaults(handler=_cmd_check)

    ls = sub.add_parser("list", help="name the built-in scenarios")
    ls.set_defaults(handler=_cmd_list)

    s = sub.add_parser("sweep", help="run (or resume) a parameter sweep on Dask",
                       description="Run or resume a sweep described by a TOML file.")
    s.add_argument("sweep", metavar="SWEEP", help="sweep TOML file (or a shipped sweep name)")
    s.add_argument("--workers", type=int, default=2, metavar="N", help="local workers "
                   "(default 2)")  # fmt: skip
    s.add_argument("--scheduler", metavar="ADDRESS", help="connect to this Dask scheduler")
    s.add_argument("--out", metavar="DIR", help="output folder (default: sweep-NAME)")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.add_argument("--retry-errors", action="store_true",
                   help="run again the runs that failed last time (default: keep their rows)")
    s.set_defaults(handler=_cmd_sweep)

    v = sub.add_parser("view", help="write a run folder's interactive viewer and open it",
                       description="Write DIR/viewer.html, one self-contained offline page "
                       "(the run's data and code inlined), for a folder written by "
                       "`orcaform run`, and open it in the default browser.")
    v.add_argument("dir", metavar="DIR", help="run folder (the --out of orcaform run)")
    v.add_argument("--no-open", action="store_true", help="only write the file and print its "
                   "path")  # fmt: skip
    v.set_defaults(handler=_cmd_view)
    return p


# --------------------------------------------------------------------------- commands


def _cmd_list(args: argparse.Namespace) -> int:
    from .scenario import list_scenarios, load_scenario

    names = list_scenarios()
    width = max(len(n) for n in names)
    for name in names:
        print(f"{name:<{width}}  {load_scenario(name).description}")
    return 0


def _cmd_check(args: argparse.Namespace) -> int:
    from .scenario import load_scenario
    from .stability import stability_report

    # strict=False: a graph without spanning tree or a gain <= 0 is what the report is for
    # (listed as problems, exit code 1), not a load error; malformed files still are (exit 2)
    sc = load_scenario(args.scenario, {"dt": args.dt} if args.dt is not None else None,
                       strict=False)  # fmt: skip
    if not sc.is_formation:
        raise OrcaformError(
            f"{args.scenario}: a goal scenario (pure ORCA) has no formation graph or gains to "
            "check; `orcaform check` needs a scenario with [graph] and [control]"
        )
    report = stability_report(sc.topology(), sc.k1, sc.k2, sc.dt)
    sat: dict[str, Any] = {}
    if report.ok and (args.max_accel is not None or sc.agents.max_accel is not None):
        from .second_order import saturation_check

        if args.max_accel is not None and not (math.isfinite(args.max_accel)
                                               and args.max_accel > 0):
            raise OrcaformError(f"--max-accel {args.max_accel:g}: expected a number > 0")
        sat = saturation_check(sc, args.max_accel)
    if args.json:
        print(json.dumps({**report.to_dict(), **({"saturation": sat} if sat else {})},
                         indent=2))
    else:
        print(f"{sc.name}:")
        print(report.format())
        if sat:
            from .second_order import format_saturation_check

            print(format_saturation_check(sat))
    return 0 if report.ok else 1


def _cmd_sweep(args: argparse.Namespace) -> int:
    from .sweep import cli_sweep

    return int(cli_sweep(args))


def _cmd_view(args: argparse.Namespace) -> int:
    from .viewer import open_in_browser, write_viewer

    path = write_viewer(args.dir)
    print(path)
    if not args.no_open and not open_in_browser(path):
        print(f"orcaform: no browser to open; open {path} yourself", file=sys.stderr)
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from .io import atomic_savefig, atomic_write_text
    from .metrics import compute_metrics
    from .scenario import load_scenario
    from .simulation import Simulation

    overrides: dict[str, object] = _parse_set(args.set)
    for key, value in (("dt", args.dt), ("duration", args.duration), ("seed", args.seed),
                       ("record_every", args.record_every)):  # fmt: skip
        if value is not None:
            overrides[key] = value
    if args.no_avoidance:
        overrides["collision_avoidance.enabled"] = False
        overrides["collision_avoidance.method"] = "none"
    if args.no_safety:
        overrides["collision_avoidance.safety"] = False
    sc = load_scenario(args.scenario, overrides or None)
    out = Path(args.out) if args.out else Path("runs") / sc.name
    if out.exists() and not out.is_dir():
        raise OrcaformError(f"--out {str(out)!r}: exists and is not a folder")
    # Fail before the simulation, not after it, when the folder cannot be written.
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = tempfile.NamedTemporaryFile(dir=out, prefix=".orcaform-probe-")
        probe.close()
    except OSError as exc:
        raise OrcaformError(f"--out {str(out)!r}: cannot write there ({exc.strerror})") from None

    if sc.is_formation:
        from .stability import stability_report

        rep = stability_report(sc.topology(), sc.k1, sc.k2, sc.dt)
        for problem in rep.problems:
            print(f"orcaform: warning: {problem} (orcaform check {args.scenario})",
                  file=sys.stderr)  # fmt: skip

    result = Simulation(sc).run(progress=not args.no_progress)
    metrics = compute_metrics(result)
    written = [result.save(out / "trajectory.npz")]
    written.append(atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=2) + "\n"))
    written.append(atomic_write_text(out / "scenario.json",
                                     json.dumps(_jsonable(dict(sc.raw)), indent=2) + "\n"))
    if not args.no_figures:
        from . import viz

        fig = viz.plot_trajectories(result)
        written.append(atomic_savefig(fig, out / "trajectories.png", dpi=120))
        fig = viz.plot_errors(result)
        written.append(atomic_savefig(fig, out / "errors.png", dpi=120))
        if sc.agents.max_accel is not None:
            fig = viz.plot_acceleration(result)
            written.append(atomic_savefig(fig, out / "acceleration.png", dpi=120))
    if args.animate:
        from . import viz

        written.append(viz.animate(result, out / "animation.gif"))
    if args.html:
        from .viewer import write_viewer

        written.append(write_viewer(out))
    if args.json:
        print(json.dumps(metrics, indent=2))
    else:
        print(format_summary(metrics))
        print(f"wrote {', '.join(p.name for p in written)} to {out}/")
    return 0


def _jsonable(x: Any) -> Any:
    import numpy as np

    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    return x


def _g(x: float | None, unit: str = "", fmt: str = ".4g") -> str:
    return "never" if x is None else f"{x:{fmt}}{unit}"


def format_summary(m: dict[str, Any]) -> str:
    """The short table ``orcaform run`` prints, from a metrics dict."""
    method = m.get("avoidance_method", "orca" if m["collision_avoidance"] else "none")
    ca = {"orca": "ORCA on", "avo": "AVO on"}.get(method, "collision avoidance OFF")
    if m["collision_avoidance"]:
        ca += " + safety layer" if m.get("safety") else ", safety layer off"
    rows = [
        ("min clearance", _g(m["min_clearance"], " m", ".4g")
         + ("  (no overlap)" if (m["min_clearance"] or 0) >= 0 else "  (OVERLAP)")),
        ("collisions", f"{m['collisions']} pair-steps"
         + (f", first at t = {m['first_collision_time']:g} s" if m["collisions"] else "")),
    ]  # fmt: skip
    if m.get("min_obstacle_clearance") is not None:
        rows.append(("obstacle clearance", f"{m['min_obstacle_clearance']:.4g} m, "
                     f"{m['obstacle_collisions']} agent-steps inside"))  # fmt: skip
    what = "formation error" if m["kind"] == "formation" else "distance to goal"
    rows.append((f"{what} (end)", f"max {m['formation_error_max']:.3g} m, "
                 f"rms {m['formation_error_rms']:.3g} m"))  # fmt: skip
    if "formation_error_max_before_change" in m:
        rows.append(("before 1st change", f"max {m['formation_error_max_before_change']:.3g} m"))
    settle = ", ".join(_g(s, " s", "g") for s in m["settle_times"])
    rows.append(("settle time" + ("s" if len(m["settle_times"]) > 1 else ""),
                 f"{settle}  (tolerance {m['settle_tolerance']:g} m)"))  # fmt: skip
    rows.append(("path length", f"max {m['path_length_max']:.4g} m, "
                 f"mean {m['path_length_mean']:.4g} m"))  # fmt: skip
    rows.append(("peak speed / accel", f"{m['peak_speed']:.4g} m/s, "
                 f"{m['peak_acceleration']:.4g} m/s^2"))  # fmt: skip
    if m.get("max_accel") is not None:
        share = m["saturated_step_share"]
        rows.append(("max_accel", f"{m['max_accel']:g} m/s^2; u saturated in "
                     + ("-" if share is None else f"{100 * share:.3g} %") + " of steps"))
        if method == "orca" and m.get("safety"):
            rows.append(("NOTE", "ORCA ignores max_accel; the safety layer then bounds every "
                         "velocity change by max_accel * dt (braking distance included)"))
        elif method == "orca":
            rows.append(("NOTE", "ORCA ignores max_accel: it may change a velocity by any "
                         "amount within a step (use collision_avoidance.method = 'avo')"))
    if m.get("safety"):
        if m["safety_steps"]:
            rows.append(("safety layer", f"acted in {m['safety_steps']} steps "
                         f"({m['safety_agent_steps']} agent-steps, first at t = "
                         f"{m['safety_first_time']:g} s), |dv| max "
                         f"{m['safety_dv_max']:.3g} m/s, mean {m['safety_dv_mean']:.3g} m/s"))
        else:
            rows.append(("safety layer", "never acted"))
    if m["deadlock"]:
        agents = m["deadlock_agents"]
        shown = ", ".join(map(str, agents[:10])) + (" ..." if len(agents) > 10 else "")
        dl = f"YES: agents {shown} stuck from t = {m['deadlock_first_time']:g} s"
        left = m.get("deadlock_unresolved_agents", [])
        dl += f", {len(left)} still stuck at the end" if left else ", all got free later"
    else:
        dl = "no"
    rows.append(("deadlock", dl))
    res = m.get("deadlock_resolution")
    if res is not None:
        if res["episodes"]:
            mech = ", ".join(f"{k} {v}" for k, v in sorted(res["by_mechanism"].items()))
            txt = (f"{res['episodes']} jam episodes of {len(res['agents'])} agents from "
                   f"t = {res['first_time']:g} s ({mech}), {res['cleared']} cleared, "
                   f"steering in {res['active_steps']} steps")  # fmt: skip
        else:
            txt = "on, no jam detected"
        rows.append(("jam resolution", txt))
    head = (f"{m['scenario']}: {m['n_agents']} agents, {m['n_steps']} steps of {m['dt']:g} s, "
            f"{ca}, wall time {m['wall_time']:.2f} s")  # fmt: skip
    width = max(len(k) for k, _ in rows)
    return "\n".join([head] + [f"  {k:<{width}}  {v}" for k, v in rows])


# --------------------------------------------------------------------------- entry point


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``orcaform`` command; return the exit code."""
    parser = _build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args))
    except (OrcaformError, ValueError) as exc:
        msg = " ".join(str(exc).split()) or type(exc).__name__
        print(f"orcaform: error: {msg}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:
        print(f"orcaform: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("orcaform: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
