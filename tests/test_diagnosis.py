"""The diagnosis of the NBV against nominal heading: the keyframes a run records, the open-loop
replay of them (faithful with the run's own yaws, different with swapped ones), cross-map
scoring (a path on its own map is the run's own score), the paired contrasts, and the
benchmark's post-pass, on the tiny room at test-speed settings."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy import stats as sps

from drake_riskview.base_motion import BaseMotionState, base_motion_step
from drake_riskview.config import SCENARIOS_DIR, BenchmarkScene, BenchmarkSpec, EvalConfig, load_scenario
from drake_riskview.cores import risk_from_map, risk_grid
from drake_riskview.evaluation import diagnosis as D
from drake_riskview.evaluation.benchmark import run_benchmark
from drake_riskview.evaluation.records import read_nbv_csv
from drake_riskview.evaluation.replay import YawRule, read_keyframes, replay_run, same_schedule, yaw_change_mean_rad
from drake_riskview.evaluation.spec import job_scenario, make_jobs
from drake_riskview.protocol import SEED_REASON, CaptureKind, NbvYaws, PlanKind, PlanSnapshot
from drake_riskview.report import KEYFRAME_DTYPE, scene_truth
from drake_riskview.ruler import ruler_metrics
from drake_riskview.run import run_scenario
from drake_riskview.scenes import scene_geometry
from drake_riskview.splats import load_ply
from drake_riskview.supervisor import look_plan

# test_loop.py's test-speed settings as YAML (a benchmark spec's overrides), with captures while
# driving, so that every kind of keyframe occurs.
FAST = ("{camera: {width: 80, height: 60}, mapping: {iterations_per_keyframe: 4, window: 2, seed_stride: 2},"
        " loop: {seed_views: 3, capture_while_driving: true, capture_period: 0.7},"
        " planning: {waypoint_spacing: 1.0}, nbv: {seeds: 1, refine_top: 1, max_iterations: 1}}")


def _spec() -> BenchmarkSpec:
    return BenchmarkSpec(name="diag", scenes=[BenchmarkScene(name="tiny", scenario=str(SCENARIOS_DIR / "tiny_room.yaml"))],
                         seeds=[0], variants=["ours", "nominal"], overrides=FAST, diagnosis=True,
                         eval=EvalConfig(views_per_radius=0, nbv_max_views=0, distance_only_astar=False,
                                         audit_iterations=5))


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    """An ours/nominal pair on the tiny room (ideal sensing) and its diagnosis, by the benchmark."""
    out = tmp_path_factory.mktemp("diag") / "bench"
    res = run_benchmark(_spec(), out, progress=False)
    assert [r["status"] for r in res["records"]] == ["goal_reached"] * 2, res["records"]
    assert [r["status"] for r in res["diagnosis"]] == ["done"], res["diagnosis"]
    runs = {r["variant"]: r["out_dir"] for r in res["records"]}
    return {"out": out, "res": res, "runs": runs, "scenario": job_scenario(make_jobs(_spec(), out)[0]),
            "entries": res["diagnosis"][0]["entries"]}


def _metrics(run_dir) -> dict:
    return json.loads((run_dir / "metrics.json").read_text())


# ------------------------------------------------------------------------------------------------
# Keyframes
# ------------------------------------------------------------------------------------------------
def test_the_capture_log_names_each_request_kind():
    """base_motion: a seed look-around's yaws, captures while driving, a path's waypoint view
    and the forward view after it are logged with their plan, index and target yaw."""
    from drake_riskview.config import LoopConfig, RobotConfig

    loop = LoopConfig(capture_while_driving=True, capture_period=0.2, capture_forward=True)
    robot = RobotConfig()
    seed = look_plan(1, 0.0, 2, 1, SEED_REASON)
    path = PlanSnapshot(plan_id=2, kind=PlanKind.PATH, path=np.array([[1.0, 0.0]]))
    s, t = BaseMotionState(pose=np.zeros(3)), 0.0
    for plan, nbv in ((seed, None), (path, NbvYaws(2, np.array([0.5]), np.zeros(1), np.zeros(1)))):
        while s.done_plan_id < plan.plan_id:
            s = base_motion_step(s, time_s=t, dt=0.1, plan=plan, nbv=nbv, map_captures=s.captures_requested,
                                 robot=robot, loop=loop)
            t += 0.1
    log = s.capture_log
    assert [c.capture for c in log] == list(range(1, len(log) + 1)) and len(log) == s.captures_requested
    kinds = [c.kind for c in log]
    assert kinds[:2] == [CaptureKind.SEED] * 2 and kinds[-2:] == [CaptureKind.WAYPOINT, CaptureKind.FORWARD]
    assert set(kinds[2:-2]) == {CaptureKind.DRIVE}
    assert [c.target_yaw for c in log[:2]] == pytest.approx([0.0, math.pi])
    assert (log[-2].target_yaw, log[-1].target_yaw) == (0.5, 0.0)  # the NBV's yaw, then the heading
    assert all(math.isnan(c.target_yaw) for c in log[2:-2]) and {c.plan.plan_id for c in log} == {1, 2}
    assert look_plan(1, 0.0, 1, 1, "explore: x").reason != SEED_REASON


def test_keyframes_csv_has_one_row_per_capture_with_its_kind(bench):
    run = bench["out"] / "runs" / "tiny_ours_default_s0"
    table, plans = read_keyframes(run)
    m = _metrics(run)
    csv = (run / "keyframes.csv").read_text().strip().splitlines()
    assert len(csv) == len(table) + 1 == m["keyframes"] + 1
    assert table["capture"].tolist() == list(range(1, len(table) + 1))
    kinds = table["kind"].tolist()
    assert kinds[:3] == ["seed"] * 3 and set(kinds) == {"seed", "waypoint", "drive"}
    assert [row.split(",")[2] for row in csv[1:]] == kinds
    # The waypoint views are the NBV decisions: at their waypoints, turned to their yaws.
    nbv = read_nbv_csv(run / "nbv.csv")
    views = table[table["kind"] == "waypoint"]
    assert len(views) == len(nbv) == m["nbv_views"]
    np.testing.assert_allclose(views["est_x_m"], [r["x_m"] for r in nbv], atol=1e-4)
    np.testing.assert_allclose(views["est_y_m"], [r["y_m"] for r in nbv], atol=1e-4)
    np.testing.assert_allclose(views["target_yaw_rad"], [r["yaw_rad"] for r in nbv], atol=1e-5)
    assert views["plan_id"].tolist() == [int(r["plan_id"]) for r in nbv] and views["k"].tolist() == [int(r["k"]) for r in nbv]
    assert set(table["plan_id"].tolist()) == set(plans)
    for v in views:  # a view's position is its plan's local waypoint k
        assert np.array_equal(plans[int(v["plan_id"])]["path"][int(v["k"])], [v["est_x_m"], v["est_y_m"]])
    # Ideal sensing: the estimate is the truth.
    for a in ("x_m", "y_m", "yaw_rad"):
        assert np.array_equal(table[a], table[f"est_{a}"])


# ------------------------------------------------------------------------------------------------
# Replays
# ------------------------------------------------------------------------------------------------
def _replay_reproduces(scenario, run_dir) -> None:
    """A replay of `run_dir` with the run's own yaws gives its final map bit for bit, and the
    ruler the run's own values."""
    geometry = scene_geometry(scenario)
    rep, source = replay_run(scenario, run_dir, YawRule.SOURCE, geometry=geometry)
    saved, m = load_ply(run_dir / "map.ply"), _metrics(run_dir)
    g = rep.handle.gmap
    assert len(g) == m["splats"] == len(saved) and rep.handle.capture_count == m["keyframes"]
    for a, b in ((g.means, saved.means), (g.log_scales, saved.log_scales), (g.opacity_logits, saved.opacity_logits),
                 (g.sh0, saved.sh0)):
        assert torch.equal(a.detach().float(), b)
    for f in source.dtype.names:  # the same poses, bit for bit (NaN: no target yaw while driving)
        assert np.array_equal(rep.keyframes[f], source[f], equal_nan=source[f].dtype.kind == "f"), f
    assert rep.yaw_change_mean_rad(source) == 0.0
    grid3 = risk_grid(scenario, geometry.bounds_min, geometry.bounds_max)
    ruler = ruler_metrics(scenario, np.load(run_dir / "executed_path.npy")[:, 1:3], scene_truth(scenario, geometry),
                          risk_from_map(g, scenario, grid3), rep.handle.observed, g)
    assert {k: ruler[k] for k in D.MAP_KEYS} == {k: m[k] for k in D.MAP_KEYS}


def test_a_replay_with_the_runs_own_yaws_rebuilds_its_map_exactly(bench):
    """Ideal sensing: the same frames at the same poses through the same mapping core."""
    _replay_reproduces(bench["scenario"], Path(bench["runs"]["ours"]))


@pytest.mark.slow
def test_a_replay_reproduces_a_run_under_realistic_sensing_too(tmp_path):
    """Noisy frames (the run's seed, each capture's number) mapped at the drifted estimate,
    captures while driving included: still the same map bit for bit."""
    sc = load_scenario(SCENARIOS_DIR / "tiny_room.yaml",
                       overrides=[("fast", FAST), ("s", "sensing: {profile: rgbd_realistic, seed: 1}")])
    m = run_scenario(sc, tmp_path, progress=False)
    assert m["status"] == "goal_reached" and m["odometry_error_final_m"] > 0
    table, _ = read_keyframes(tmp_path)
    assert not np.array_equal(table["x_m"], table["est_x_m"])
    _replay_reproduces(sc, tmp_path)


def test_swapped_yaws_change_the_map(bench):
    """Nominal's schedule with the NBV's yaws, and ours' at nominal heading, both turn their
    waypoint views and map something else than the run replayed."""
    e = bench["entries"]
    for replay, source in (("baseline_path_nbv_yaws", "baseline"), ("nbv_path_baseline_yaws", "nbv")):
        assert e[replay]["yaw_change_mean_rad"] > 0.1, replay
        assert e[replay]["splats"] != e[source]["splats"]
        assert e[replay]["gt_surface_missed_frac"] != e[source]["gt_surface_missed_frac"]
    # The NBV replay of ours' own schedule chooses ours' yaws (the loop's rule, on the same map).
    rep, source = replay_run(bench["scenario"], Path(bench["runs"]["ours"]), YawRule.NBV)
    assert rep.yaw_change_mean_rad(source) < 0.05


def test_a_path_scored_on_its_own_map_is_the_runs_own_score(bench):
    """Cross-map scoring with a run's own path and map gives the run's own AV@R safety and
    ruler values exactly (the same measures, from the saved map and observed space)."""
    for variant, entry in (("ours", "nbv"), ("nominal", "baseline")):
        m, e = _metrics(Path(bench["runs"][variant])), bench["entries"][entry]
        assert {k: e[k] for k in D.SAFETY_KEYS + D.MAP_KEYS} == {k: m[k] for k in D.SAFETY_KEYS + D.MAP_KEYS}
        assert e["splats"] == m["splats"]
    e = bench["entries"]
    # The other map around the same path: the same corridor, another map.
    assert e["baseline_map_nbv_path"]["gt_corridor_cells"] == e["nbv"]["gt_corridor_cells"]
    assert e["baseline_map_nbv_path"]["gt_surface_samples"] == e["nbv"]["gt_surface_samples"]
    assert e["baseline_map_nbv_path"]["splats"] == e["baseline"]["splats"]
    assert e["baseline_map_nbv_path"]["gt_surface_missed_frac"] != e["nbv"]["gt_surface_missed_frac"]


def test_runs_of_one_capture_schedule_are_their_own_replays(bench, tmp_path, monkeypatch):
    """A pair whose keyframes match (here one run as both, as under `paper`, where the NBV's
    mask is empty) is not replayed: each replay entry is the matching cross-map entry."""
    def no_replay(*args, **kwargs):
        raise AssertionError("replayed a pair of one schedule")
    monkeypatch.setattr(D, "replay_run", no_replay)
    run = bench["runs"]["nominal"]
    sc = bench["scenario"]
    e = D.diagnosis_entries({D.NBV: sc, D.BASE: sc}, {D.NBV: run, D.BASE: run}, D.as_variant("ours"), tmp_path)
    for replay, cross in D.SAME_SCHEDULE.items():
        assert {k: v for k, v in e[replay].items() if k not in ("yaw_change_mean_rad", "same_schedule")} == e[cross]
        assert e[replay]["yaw_change_mean_rad"] == 0.0 and e[replay]["same_schedule"]
    assert e["baseline_path_nbv_yaws"] == e["nbv_path_baseline_yaws"]
    assert not list(tmp_path.iterdir())


def _table(kinds: list[str]) -> np.ndarray:
    t = np.zeros(len(kinds), dtype=KEYFRAME_DTYPE)
    t["capture"], t["kind"], t["t_s"] = np.arange(len(kinds)), kinds, np.arange(len(kinds)) * 0.5
    t["x_m"], t["yaw_rad"], t["target_yaw_rad"] = np.linspace(0.0, 1.0, len(kinds)), 0.3, np.nan
    return t


def test_same_schedule_allows_other_yaws_at_waypoint_views_only():
    kinds = [CaptureKind.SEED.value, CaptureKind.WAYPOINT.value, CaptureKind.WAYPOINT.value]
    a = _table(kinds)
    assert same_schedule(a, a.copy())
    b = a.copy()
    b["yaw_rad"][1:], b["est_yaw_rad"][1:], b["target_yaw_rad"][1:] = 1.2, 1.1, 1.2
    assert same_schedule(a, b) and yaw_change_mean_rad(b, a) == pytest.approx(0.9)
    for column, row in (("yaw_rad", 0), ("x_m", 1), ("t_s", 2)):
        c = a.copy()
        c[column][row] += 0.1
        assert not same_schedule(a, c), (column, row)
    assert not same_schedule(a, a[:2])


def test_the_benchmark_writes_the_diagnosis_and_caches_it(bench):
    out, res = bench["out"], bench["res"]
    doc = json.loads((out / "ablation.json").read_text())
    (cell,) = doc["diagnosis"]["cells"]
    assert (cell["scene"], cell["preset"], cell["n_seeds"]) == ("tiny", "default", 1)
    assert (cell["nbv_variant"], cell["baseline"]) == ("ours", "nominal")
    assert doc["diagnosis"]["records"] == res["diagnosis"]
    claims = (out / "claims.md").read_text()
    assert "## Diagnosis: where it drove, where it looked" in claims and "### true surface missed" in claims
    folder = out / "diagnosis" / "tiny_ours_default_s0"
    for name in ("diagnosis.json", "baseline_path_nbv_yaws_map.ply", "nbv_path_baseline_yaws_keyframes.csv"):
        assert (folder / name).is_file(), name
    cached = list((out / "cache").glob("tiny_diagnosis_ours_default_s0_*.json"))
    assert len(cached) == 1 and json.loads(cached[0].read_text())["record"] == res["diagnosis"][0]


# ------------------------------------------------------------------------------------------------
# The contrasts, on hand-made records
# ------------------------------------------------------------------------------------------------
def _record(seed: int, values: dict, status: str = "done") -> dict:
    return {"scene": "s", "preset": "default", "seed": seed, "status": status, "error": "", "sensing": "ideal",
            "nbv_variant": "ours", "baseline": "nominal",
            "entries": {name: {"gt_surface_missed_frac": v, "yaw_change_mean_rad": 0.5} for name, v in values.items()}}


def test_the_diagnosis_table_computes_the_paired_differences():
    base = {"nbv": 0.2, "baseline": 0.5, "nbv_map_baseline_path": 0.3, "baseline_map_nbv_path": 0.45,
            "baseline_path_nbv_yaws": 0.35, "nbv_path_baseline_yaws": 0.4}
    shifts = (0.0, 0.03, -0.02)
    recs = [_record(s, {k: v + (k == "nbv") * d for k, v in base.items()}) for s, d in enumerate(shifts)]
    recs.append(_record(9, base, status="failed"))
    recs[1]["entries"]["baseline_path_nbv_yaws"]["gt_surface_missed_frac"] = None  # a value it could not compute
    (cell,) = D.summarize_diagnosis(recs)
    assert (cell["n_seeds"], cell["n_failed"], cell["seeds"]) == (3, 1, [0, 1, 2])
    c = {name: cell["contrasts"][name]["gt_surface_missed_frac"] for name in cell["contrasts"]}
    total = [base["nbv"] + d - base["baseline"] for d in shifts]
    assert c["total"]["values"] == pytest.approx(total)
    half = sps.t.ppf(0.975, 2) * np.std(total, ddof=1) / math.sqrt(3)
    assert (c["total"]["mean"], c["total"]["ci95_low"], c["total"]["ci95_high"]) == pytest.approx(
        (np.mean(total), np.mean(total) - half, np.mean(total) + half))
    assert c["total"]["p_value"] == pytest.approx(sps.ttest_1samp(total, 0.0).pvalue)
    looked = c["looked_on_baseline_path"]["values"]
    assert looked[1] is None and looked[0] == pytest.approx(-0.15) and looked[2] == pytest.approx(-0.15)
    assert c["looked_on_baseline_path"]["n"] == 2 and c["looked_on_baseline_path"]["deterministic"]
    # Either split sums to the total, seed by seed.
    for looked, drove in (("looked_on_baseline_path", "drove_with_nbv_yaws"), ("looked_on_nbv_path", "drove_with_nominal_yaws")):
        for s in (0, 2):
            assert c[looked]["values"][s] + c[drove]["values"][s] == pytest.approx(total[s])
    assert c["maps_on_nbv_path"]["values"] == pytest.approx([0.2 + d - 0.45 for d in shifts])
    assert c["paths_on_baseline_map"]["values"] == pytest.approx([-0.05] * 3)
    assert cell["contrasts"]["total"]["safety_avar_mean_m"]["n"] == 0
    assert cell["yaw_change_mean_rad"] == {"baseline_path_nbv_yaws": 0.5, "nbv_path_baseline_yaws": 0.5}
    md = D.diagnosis_markdown([cell])
    row = next(ln for ln in md.splitlines() if ln.startswith("| s | default | ours vs nominal | 3 |"))
    assert f"{np.mean(total):+.3g} [{np.mean(total) - half:+.3g}, {np.mean(total) + half:+.3g}]" in row
    assert "deterministic" in row
