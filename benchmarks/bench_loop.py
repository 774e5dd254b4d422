"""Closed-loop runs (Algorithm 1, `run.run_scenario`) of the default apartment, house_large and
open_yard with the shipped defaults: the real-time factor (simulated time / wall time of the
simulation itself: set-up, ground truth and the report excluded), every risk update's wall time
(median and max over the default apartment's and house_large's runs), per-stage means and
slowest calls (mapping and observed space per keyframe, NBV per view, risk field, planning;
``stage_<stage>_mean_s``, ``stage_<stage>_max_s``), the run's outcome (goal,
collisions, path length, AV@R safety, EIG gain) and the machine's load average. ``--quick``: the
tiny room at test-speed settings instead. `default_160x120` is the default apartment with a
160 × 120 camera (the shipped scenarios use 128 × 96): its per-stage means are the ones the stage
targets name. `mesh_room` (160 × 120 in its file) is the scene whose NBV views cost most on
the NBV benchmark. These three report their risk updates in their own entries only.

``--only NAME`` (repeatable) runs those scenarios and merges their entries into the --out file's
existing ones, so one scenario can be re-measured without re-running the others; the risk-update
median and max are rewritten only when every run they are taken over ran (`_machine` then
describes the latest invocation; each entry keeps its own load averages).

The runs' folders (report, figures, map) go to runs/bench_loop/<scenario>/ (git-ignored).
"""

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_results

from drake_riskview.config import SCENARIOS_DIR, load_scenario
from drake_riskview.cores import default_cores
from drake_riskview.errors import ConfigError
from drake_riskview.run import run_scenario
from drake_riskview.robot import X_BC_from_config, pinhole_from_config
from drake_riskview.scenes import scene_geometry

KEYS = ("status", "reason", "goal_reached", "collisions", "min_clearance_m", "path_length_m",
        "shortest_path_length_m", "path_length_ratio", "safety_avar_mean_m",
        "shortest_safety_avar_mean_m", "safety_avar_min_m", "eig_gain_pct", "nbv_views",
        "keyframes", "splats", "plans", "proxies", "explorations", "sim_time_s", "wall_time_s",
        "cpu_time_s")
# key: (scenario file, camera (width, height) or None for the file's own)
SCENARIOS = {"default": ("default_apartment.yaml", None), "large": ("house_large.yaml", None),
             "default_160x120": ("default_apartment.yaml", (160, 120)),
             "open_yard": ("open_yard.yaml", None), "mesh_room": ("mesh_room.yaml", None)}
SHIPPED = ("default", "large")  # the runs the risk-update median and max are taken over


def run_one(scenario, run_dir: Path) -> tuple[dict, list[float]]:
    """One run with the default cores, each risk update timed; -> (results, risk update seconds)."""
    geometry = scene_geometry(scenario)
    cores = default_cores(scenario, geometry.bounds_min, geometry.bounds_max,
                          camera=pinhole_from_config(scenario.camera),
                          X_BC=X_BC_from_config(scenario.camera))
    compute, risk_s, evaluated = cores.compute_risk, [], []

    def timed_risk(*args):
        t0 = time.perf_counter()
        snap = compute(*args)
        risk_s.append(time.perf_counter() - t0)
        evaluated.append(snap.evaluated)
        return snap

    cores.compute_risk = timed_risk
    load0 = os.getloadavg()
    m = run_scenario(scenario, run_dir, progress=False, cores=cores, geometry=geometry)
    timings = m.get("timings") or {}
    simulate_s = timings.get("simulate", {}).get("total_s")
    res = {k: m.get(k) for k in KEYS}
    res.update(scenario=scenario.name, camera=[scenario.camera.width, scenario.camera.height],
               simulate_wall_s=simulate_s, run_dir=str(run_dir),
               real_time_factor=(m["sim_time_s"] / simulate_s) if simulate_s else None,
               risk_updates=len(risk_s), risk_update_s=[round(t, 4) for t in risk_s],
               risk_evaluated_max=max(evaluated, default=0),
               loadavg_start=list(load0), loadavg_end=list(os.getloadavg()))
    for stage, t in timings.items():
        res[f"stage_{stage}_mean_s"] = t["mean_s"]
        res[f"stage_{stage}_calls"] = t["calls"]
        res[f"stage_{stage}_max_s"] = t["max_s"]
    return res, risk_s


def scenarios(args):
    if args.quick:
        s = load_scenario(SCENARIOS_DIR / "tiny_room.yaml")
        s.camera.width, s.camera.height = 80, 60
        s.mapping.iterations_per_keyframe = 4
        s.loop.seed_views = 4
        return {"default": s}
    out = {}
    for key in args.only or list(SCENARIOS):
        path, camera = SCENARIOS[key]
        out[key] = load_scenario(SCENARIOS_DIR / path)
        if camera is not None:
            out[key].camera.width, out[key].camera.height = camera
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", required=True, help="JSON file to write")
    ap.add_argument("--quick", action="store_true", help="the tiny room at test speed")
    ap.add_argument("--only", choices=sorted(SCENARIOS), action="append",
                    help="run this scenario (repeatable), merging into the --out file's entries")
    args = ap.parse_args()
    root = Path(__file__).resolve().parent.parent / "runs" / "bench_loop"
    out = previous_results(args.out) if args.only and not args.quick else {}
    out["quick"], risk_all = bool(args.quick), []
    ran = scenarios(args)
    for key, scenario in ran.items():
        res, risk_s = run_one(scenario, root / key)
        out[key] = res
        out[f"{key}_real_time_factor"] = res["real_time_factor"]
        if key in SHIPPED or args.quick:
            risk_all += risk_s
    if args.quick or set(SHIPPED) <= set(ran):
        out["risk_update_s_median"] = float(np.median(risk_all))
        out["risk_update_s_max"] = float(np.max(risk_all))
    write_results(args.out, out)


def previous_results(path: str) -> dict:
    """The entries of an earlier full (not --quick) run in the JSON file `path`, or {} when
    there is none; ConfigError when the file is not such a run's results."""
    p = Path(path)
    if not p.is_file():
        return {}
    try:
        old = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise ConfigError(f"{path} is not JSON ({e}); move it away or run without --only") from None
    if not isinstance(old, dict) or old.get("quick", True):
        raise ConfigError(f"{path} holds no full bench_loop run to merge --only into; run without "
                          f"--only (or with --quick) first")
    old.pop("_machine", None)
    return old


if __name__ == "__main__":
    main()
