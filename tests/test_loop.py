"""Closed-loop runs of Algorithm 1 on the tiny room (real mapping, risk field, observed space
and planning; NBV off to keep CI fast — the NBV selector is tested as a dut in test_systems).

The reference path of tiny_room cuts 0.25 m past a crate, so the ground-truth shortest path
grazes it; the executed path must keep the robot radius from every true surface (exact
triangle distances from groundtruth.py), reach the goal, and be safer than the shortest path.
"""

import json

import numpy as np
import pytest

from drake_riskview.config import SCENARIOS_DIR, load_scenario
from drake_riskview.loop import run_scenario


def _fast(scenario, nbv: bool = False):
    """Test-speed settings (the loop's logic is unchanged): a 80x60 camera, few mapping
    iterations, few look-around views; NBV, when on, with one cheap ascent."""
    scenario.camera.width, scenario.camera.height = 80, 60
    scenario.mapping.iterations_per_keyframe = 4
    scenario.mapping.window = 2
    scenario.mapping.seed_stride = 2
    scenario.loop.seed_views = 4
    scenario.planning.waypoint_spacing = 0.7
    scenario.nbv.enabled = nbv
    scenario.nbv.seeds, scenario.nbv.refine_top, scenario.nbv.max_iterations = 2, 1, 1
    return scenario


@pytest.mark.slow
def test_closed_loop_reaches_goal_safely(tmp_path):
    sc = _fast(load_scenario(SCENARIOS_DIR / "tiny_room.yaml"))
    m = run_scenario(sc, tmp_path, progress=False)
    status = json.loads((tmp_path / "status.json").read_text())
    assert status["state"] == "goal_reached" and status["finished"], status
    assert m["goal_reached"] is True
    assert m["collisions"] == 0 and m["min_clearance_m"] > sc.robot.radius
    # Safer than the ground-truth shortest path on the same final map and the same truth.
    assert m["safety_avar_min_m"] > m["shortest_safety_avar_min_m"]
    assert m["min_clearance_m"] > m["shortest_min_clearance_m"]
    # Not shorter than the straight line (the grid shortest path is 8-connected, so it can
    # exceed an any-angle executed path; see the report).
    ref = np.asarray(sc.reference_waypoints)
    assert m["path_length_m"] >= np.linalg.norm(ref[-1] - ref[0]) - 1e-6
    for name in ("metrics.json", "executed_path.csv", "executed_path.npy", "map.ply",
                 "topdown.png", "risk.png", "scenario.yaml"):
        assert (tmp_path / name).is_file(), name
    saved = json.loads((tmp_path / "metrics.json").read_text())
    for key in ("goal_reached", "collisions", "min_clearance_m", "path_length_m",
                "shortest_path_length_m", "safety_avar_mean_m", "shortest_safety_avar_mean_m",
                "wall_time_s", "timings"):
        assert key in saved, key
    path = np.load(tmp_path / "executed_path.npy")
    assert np.linalg.norm(path[-1, 1:3] - ref[-1]) <= sc.loop.goal_tolerance


@pytest.mark.slow
def test_unreachable_goal_ends_with_status_and_report(tmp_path):
    sc = _fast(load_scenario(SCENARIOS_DIR / "tiny_room.yaml"))
    sc.reference_waypoints = [[0.6, 1.0], [2.0, 1.75]]  # the goal is inside the crate
    sc.loop.explore_views = 2
    sc.planning.max_explore_retries = 1
    m = run_scenario(sc, tmp_path, progress=False)
    status = json.loads((tmp_path / "status.json").read_text())
    assert status["state"] == "unreachable" and "waypoint 1" in status["reason"]
    assert status["finished"] and m["goal_reached"] is False and m["collisions"] == 0
    for name in ("metrics.json", "executed_path.csv", "map.ply", "topdown.png"):
        assert (tmp_path / name).is_file(), name
