"""orcaform from Python: run paper-1 with and without collision avoidance and compare.

    python examples/quickstart.py [OUTPUT_FOLDER]      (default: runs/quickstart)
"""

from __future__ import annotations

import sys
from pathlib import Path

from orcaform import Simulation, compute_metrics, load_scenario
from orcaform.io import atomic_savefig


def main(out: Path) -> dict[str, dict]:
    scenario = load_scenario("paper-1")  # a built-in name or a path to a .toml file
    summary = {}
    for avoidance in (True, False):
        result = Simulation(scenario, collision_avoidance=avoidance).run()
        metrics = compute_metrics(result)
        tag = "orca" if avoidance else "no-avoidance"
        atomic_savefig(result.plot(), out / f"{tag}-trajectories.png", dpi=100)
        atomic_savefig(result.plot("errors"), out / f"{tag}-errors.png", dpi=100)
        result.save(out / f"{tag}-trajectory.npz")
        summary[tag] = metrics
        print(f"{tag:>13}: min clearance {metrics['min_clearance']:+.4f} m, "
              f"{metrics['collisions']} colliding pair-steps, settle times "
              f"{metrics['settle_times']} s, final formation error "
              f"{metrics['formation_error_max']:.1e} m")
    # the same run as a table: one row per (time, agent)
    frame = Simulation(scenario).run().to_pandas()
    print(frame[frame.step == 2030].to_string(index=False))  # in the middle of the swap
    return summary


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("runs/quickstart"))
