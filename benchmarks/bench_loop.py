"""One closed-loop run (Algorithm 1, `loop.run_scenario`) of the default apartment scenario: wall
time, simulated time, per-stage timings (mapping, risk field, planning, NBV, observed space) and
the run's outcome (goal, collisions, path length and AV@R safety vs the ground-truth shortest
path, EIG gain). ``--quick``: the tiny room at test-speed settings instead.

The run's folder (report, figures, map) goes to runs/bench_loop/ (git-ignored).
"""

import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import parse_args, write_results

from drake_riskview.config import SCENARIOS_DIR, load_scenario
from drake_riskview.loop import run_scenario

KEYS = ("status", "reason", "goal_reached", "collisions", "min_clearance_m", "path_length_m",
        "shortest_path_length_m", "shortest_grid_path_length_m", "path_length_ratio",
        "safety_avar_mean_m", "shortest_safety_avar_mean_m", "safety_ratio", "safety_avar_min_m",
        "shortest_safety_avar_min_m", "shortest_min_clearance_m", "eig_gain_pct",
        "eig_gain_mean_pct", "nbv_views", "keyframes", "splats", "plans", "proxies",
        "explorations", "sim_time_s", "wall_time_s", "cpu_time_s")


def main():
    args = parse_args(__doc__)
    if args.quick:
        scenario = load_scenario(SCENARIOS_DIR / "tiny_room.yaml")
        scenario.camera.width, scenario.camera.height = 80, 60
        scenario.mapping.iterations_per_keyframe = 4
        scenario.loop.seed_views = 4
    else:
        scenario = load_scenario(SCENARIOS_DIR / "default_apartment.yaml")
    run_dir = Path(__file__).resolve().parent.parent / "runs" / "bench_loop"
    t0 = time.perf_counter()
    m = run_scenario(scenario, run_dir, progress=False)
    wall = time.perf_counter() - t0
    res = {k: m.get(k) for k in KEYS}
    res.update(load_average_1min=os.getloadavg()[0], scenario=scenario.name, quick=bool(args.quick), bench_wall_time_s=wall,
               run_dir=str(run_dir), camera=[scenario.camera.width, scenario.camera.height])
    for stage, t in (m.get("timings") or {}).items():
        res[f"stage_{stage}_total_s"] = t["total_s"]
        res[f"stage_{stage}_calls"] = t["calls"]
        res[f"stage_{stage}_mean_s"] = t["mean_s"]
    write_results(args.out, res)


if __name__ == "__main__":
    main()
