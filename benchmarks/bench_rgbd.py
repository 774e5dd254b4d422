"""Simulated RGB-D rendering (RenderEngineVtk, headless EGL) per frame at 160x120 and 320x240 in
the default apartment and the tiny room, plus the ground-truth set-up (occupancy + shortest path)."""

import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import parse_args, write_results

from drake_riskview.config import SCENARIOS_DIR, load_scenario
from drake_riskview.groundtruth import GroundTruth, scenario_ground_truth
from drake_riskview.robot import RgbdRig


def main():
    args = parse_args(__doc__)
    res = {}
    frames = 10 if args.quick else 40
    for name in ("tiny_room", "default_apartment"):
        s0 = load_scenario(SCENARIOS_DIR / f"{name}.yaml")
        for w, h in ((160, 120), (320, 240)):
            s = load_scenario(SCENARIOS_DIR / f"{name}.yaml")
            s.camera.width, s.camera.height = w, h
            t0 = time.perf_counter()
            rig = RgbdRig(s)
            res[f"{name}_build_s"] = time.perf_counter() - t0
            x, y = s0.reference_waypoints[0]
            rig.render(x, y, 0.0)  # warm-up
            times = []
            for k in range(frames):  # a new pose each frame: no cached outputs
                t0 = time.perf_counter()
                rig.render(x, y, 2 * math.pi * k / frames)
                times.append(time.perf_counter() - t0)
            res[f"{name}_render_{w}x{h}_median_s"] = float(np.median(times))
            res[f"{name}_render_{w}x{h}_min_s"] = float(np.min(times))
        t0 = time.perf_counter()
        gt = GroundTruth.from_scenario(s0)
        sgt = scenario_ground_truth(s0, gt)
        res[f"{name}_ground_truth_s"] = time.perf_counter() - t0
        res[f"{name}_grid_shape"] = list(sgt.grid.shape)
    write_results(args.out, res)


if __name__ == "__main__":
    main()
