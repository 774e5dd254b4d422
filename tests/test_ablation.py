"""Closed-loop ablations: presets and variants reach the jobs, the cache resumes an interrupted
benchmark to the same tables, the summary's intervals and the claims' verdicts, the true corridor."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as sps

from drake_riskview.evaluation import ablation as A
from drake_riskview.evaluation import benchmark as B
from drake_riskview.evaluation import claims as C
from drake_riskview.evaluation import evaluate as E
from drake_riskview.evaluation import cache as K
from drake_riskview.evaluation import spec as S
from drake_riskview.evaluation import payoff as PAY
from drake_riskview.evaluation import selection as SEL
from drake_riskview.evaluation import stats as ST
from drake_riskview.evaluation import variants as V
from drake_riskview.evaluation import sweep as W
from drake_riskview import nbv as nbv_mod
from drake_riskview.atomic import json_safe
from drake_riskview.cli import build_parser, scenario_from_args
from drake_riskview.config import (
    SCENARIOS_DIR,
    BenchmarkScene,
    BenchmarkSpec,
    EvalConfig,
)
from drake_riskview.evaluation.corridor import (
    horizontal_hit_fn,
    sample_true_corridor_poses,
    sphere_trace,
)
from drake_riskview.errors import ConfigError
from drake_riskview.paths import point_polyline_distance
from drake_riskview.status import RunState

TINY = str(SCENARIOS_DIR / "tiny_room.yaml")
RADII = ("1", "2", "3")  # the corridor radii of the shipped specs (metres)


# ------------------------------------------------------------------------------------------------
# Presets and variants reach the jobs
# ------------------------------------------------------------------------------------------------
def test_run_preset_flag_layers_the_paper_values():
    parser = build_parser()
    paper = scenario_from_args(parser.parse_args(["run", "--scenario", TINY, "--preset", "paper"]))
    plain = scenario_from_args(parser.parse_args(["run", "--scenario", TINY]))
    assert (paper.planning.mask_beta1, paper.planning.mask_beta2, paper.planning.gamma) == (0.2, 1.1, 0.10)
    assert (paper.planning.mask_shape, paper.nbv.param_set, paper.nbv.stop_rule) == ("ball", "full", "nominal_gain")
    assert (plain.planning.mask_beta1, plain.planning.mask_shape) == (1.5, "cylinder")
    with pytest.raises(SystemExit):
        parser.parse_args(["run", "--preset", "nope"])


def _spec(**kw):
    return BenchmarkSpec(name="abl", scenes=[BenchmarkScene(name="tiny", scenario=TINY,
                                                            overrides="{planning: {gamma: 0.35}}")],
                         eval=EvalConfig(views_per_radius=0, nbv_max_views=0), **kw)


def test_spec_presets_and_variants_make_one_job_each():
    jobs = S.make_jobs(_spec(seeds=[0, 1], presets=["default", "paper"], variants=["ours", "plain_astar"]),
                       "/tmp/unused")
    assert len(jobs) == 8 and not any(j.error for j in jobs)
    by = {(j.preset, j.variant, j.seed): S.job_scenario(j) for j in jobs}
    assert by[("default", "ours", 0)].planning.gamma == 0.35  # the scene's override
    assert by[("paper", "ours", 0)].planning.gamma == 0.10  # the preset comes after it
    assert by[("paper", "ours", 1)].planning.gamma_reference == "body"
    assert by[("paper", "plain_astar", 1)].planning.proxy_radius == 0.0
    assert by[("default", "ours", 1)].planning.proxy_radius == 1.0
    assert by[("paper", "ours", 1)].nbv.seed == 1
    assert len({j.out_dir for j in jobs}) == 8 and len({K.job_key(j) for j in jobs}) == 8
    with pytest.raises(ConfigError, match="variant 'nope'"):
        S.make_jobs(_spec(variants=["nope"]), "/tmp/unused")


def _policy(sc):
    return sc.nbv.objective, sc.loop.capture_while_driving


def test_each_spec_runs_the_capture_policy_its_variants_name(tmp_path):
    """The shipped default has the coverage term and one keyframe per waypoint; the paper
    presets keep the EIG alone; ablation_policies pins the base it chose from, so its `ours` is
    the paper's capture and objective and each candidate the policy its name says."""
    def scenarios(name):
        jobs = S.make_jobs(S.load_spec(S.BENCHMARKS_DIR / f"{name}.yaml"), tmp_path / name)
        return {(j.preset, j.variant): S.job_scenario(j) for j in jobs if j.seed == 0}

    nbv = scenarios("ablation_nbv")
    assert _policy(nbv[("default", "ours")]) == ("fisher_coverage", False)
    assert _policy(nbv[("default", "nominal")]) == ("fisher_coverage", False)
    for preset in ("paper", "paper_scaled"):
        assert _policy(nbv[(preset, "ours")]) == ("fisher", False)
    pol = scenarios("ablation_policies")
    assert _policy(pol[("default", "ours")]) == ("fisher", False)
    assert _policy(pol[("default", "ours_drive")]) == ("fisher", True)
    assert _policy(pol[("default", "ours_coverage")]) == ("fisher_coverage", False)
    assert _policy(pol[("default", "ours_coverage_drive")]) == ("fisher_coverage", True)
    assert _policy(pol[("default", "nominal")]) == ("fisher", False)
    assert pol[("default", "ours_forward")].loop.capture_forward


def test_variant_seeds_run_fewer_seeds_for_the_variants_they_name():
    jobs = S.make_jobs(_spec(seeds=[0, 1, 2], variants=["ours", "random"], variant_seeds={"random": 1}),
                       "/tmp/unused")
    assert sorted((j.variant, j.seed) for j in jobs) == [("ours", 0), ("ours", 1), ("ours", 2), ("random", 0)]
    with pytest.raises(ConfigError, match="variant_seeds"):
        S.make_jobs(_spec(variants=["ours"], variant_seeds={"sweep36": 2}), "/tmp/unused")


def test_view_rules_of_the_variants(monkeypatch):
    assert V.view_rule(V.Variant.OURS, 0) is nbv_mod.select_view
    assert V.view_rule(V.Variant.NOMINAL, 0) is nbv_mod.nominal_view
    assert V.view_rule(V.Variant.SWEEP36, 0).keywords == {"n_bins": 36}
    assert V.view_rule(V.Variant.GLOBAL_FISHERRF, 0).func is nbv_mod.global_fisherrf_view
    seeds = []
    monkeypatch.setattr(nbv_mod, "random_view", lambda *a, seed, **kw: seeds.append(seed))
    rule = V.view_rule(V.Variant.RANDOM, 2)
    rule(None)
    rule(None)
    assert seeds == [2 * V.RANDOM_SEED_STRIDE, 2 * V.RANDOM_SEED_STRIDE + 1]  # a fresh yaw per decision


# ------------------------------------------------------------------------------------------------
# Resumable benchmark
# ------------------------------------------------------------------------------------------------
def _fake_run(job):
    """A deterministic record from the job's identity (no loop): numbers vary by seed and variant."""
    k = job.seed + 0.5 * len(job.variant) + (job.preset == "paper")
    path = {"path_length_m": 10.0 + k, "safety_avar_mean_m": 0.5 + 0.1 * k, "safety_avar_min_m": 0.2,
            "min_clearance_m": 0.3 + 0.01 * k, "collisions": 0}
    radii = {R: {"views": 2, "psnr_db": 20.0 - float(R) + 0.3 * k, "ssim": 0.5, "depth_mae_m": 0.1}
             for R in ("1", "2", "3")}
    return {"scene": job.scene, "seed": job.seed, "variant": job.variant, "preset": job.preset,
            "out_dir": job.out_dir, "status": RunState.GOAL_REACHED.value, "reason": "", "error": "",
            "wall_time_s": 1.0 + k, "metrics": {"eig_gain_pct": 10.0 * k, "shortest_via_waypoints_length_m": 10.0},
            "eval": {"paths": {"ours": path, "shortest": {**path, "path_length_m": 10.0,
                                                          "safety_avar_mean_m": 0.5}},
                     "reconstruction": {"radii": radii}, "errors": []}}


def _tables(out):
    body = json.loads((out / "ablation.json").read_text())["cells"]
    md = (out / "ablation_tables.md").read_text().split("\n", 3)[3]  # after the wall-time line
    return body, md, (out / "claims.md").read_text()


def test_interrupted_benchmark_resumes_to_the_same_tables(tmp_path):
    spec = _spec(seeds=[0, 1, 2], presets=["default", "paper"], variants=["ours", "nominal"])
    B.run_benchmark(spec, tmp_path / "whole", progress=False, job_fn=_fake_run)
    calls = []

    def interrupted_at_7(job):
        calls.append(job)
        if len(calls) == 7:
            return {**_fake_run(job), "status": RunState.INTERRUPTED.value}
        return _fake_run(job)

    first = B.run_benchmark(spec, tmp_path / "resumed", progress=False, job_fn=interrupted_at_7)
    assert len(first["records"]) == 7 and W.benchmark_exit_code(first["records"]) == 130
    again = []
    B.run_benchmark(spec, tmp_path / "resumed", progress=False,
                    job_fn=lambda j: again.append(j) or _fake_run(j))
    assert len(again) == 12 - 6  # the six finished runs come from the cache
    assert _tables(tmp_path / "resumed") == _tables(tmp_path / "whole")
    assert (tmp_path / "whole" / "eig_gain.png").is_file()


def test_a_wrapped_interrupt_during_evaluation_is_neither_cached_nor_finished(tmp_path, monkeypatch):
    """SIGTERM handed back by compiled code (a SystemError caused by the interrupt) in a part of
    the evaluation: the part does not record it as an evaluation error, the record says
    interrupted, nothing is cached, the sweep stops there and exits 130."""
    from drake_riskview.interrupts import Interrupted

    def wrapped():
        raise SystemError("returned a result with an exception set") from Interrupted("SIGTERM")

    ev = {"errors": [], "timings": {}}
    with pytest.raises(Interrupted):
        E._Timed(ev)("risk_field", wrapped)
    assert ev["errors"] == [] and "eval_risk_field" in ev["timings"]

    monkeypatch.setattr(W, "_scene_geometry_or_none", lambda scenario: None)
    monkeypatch.setattr(W, "run_scenario", lambda *a, **kw: {"status": "goal_reached", "reason": "",
                                                             "write_failures": []})
    monkeypatch.setattr(W, "evaluate_run", lambda *a, **kw: E._Timed(ev)("risk_field", wrapped))
    res = B.run_benchmark(_spec(seeds=[0, 1]), tmp_path, progress=False)
    assert [r["status"] for r in res["records"]] == ["interrupted"]
    assert "SIGTERM while evaluating a run that ended goal_reached" in res["records"][0]["reason"]
    assert not list((tmp_path / "cache").glob("*.json"))
    assert W.benchmark_exit_code(res["records"]) == 130
    cells = json.loads((tmp_path / "ablation.json").read_text())["cells"]
    assert [c["n_seeds"] for c in cells] == [0]
    # ... and one that arrives while the run is set up ends the job as interrupted too
    monkeypatch.setattr(W, "run_scenario", lambda *a, **kw: wrapped())
    rec = W.run_job(S.make_jobs(_spec(), tmp_path / "b")[0])
    assert rec["status"] == "interrupted" and rec["reason"] == "stopped by SIGTERM" and not rec["error"]


def test_changed_settings_are_not_taken_from_the_cache(tmp_path):
    runs = []
    job_fn = lambda j: runs.append(j) or _fake_run(j)
    B.run_benchmark(_spec(), tmp_path, progress=False, job_fn=job_fn)
    B.run_benchmark(_spec(), tmp_path, progress=False, job_fn=job_fn)
    B.run_benchmark(_spec(max_wall_time_per_run=5.0), tmp_path, progress=False, job_fn=job_fn)
    assert len(runs) == 2


@pytest.mark.parametrize("damage", ["edited", "garbage", "empty", "other_code", "unfinished"])
def test_a_cache_record_that_does_not_verify_is_run_again_with_a_warning(tmp_path, caplog, damage):
    """A record edited by hand, a garbage or `{}` file, one made by other code or one that is
    not a finished run is never reported as a result: the job runs again and a warning names it."""
    runs = []
    job_fn = lambda j: runs.append(j) or _fake_run(j)
    B.run_benchmark(_spec(), tmp_path, progress=False, job_fn=job_fn)
    (path,) = (tmp_path / "cache").glob("*.json")
    entry = json.loads(path.read_text())
    if damage == "edited":
        entry["record"]["eval"]["paths"]["ours"]["path_length_m"] = 1.0  # a better-looking result
        path.write_text(json.dumps(entry))
    elif damage == "garbage":
        path.write_text("{not json")
    elif damage == "empty":
        path.write_text("{}")
    elif damage == "other_code":
        path.write_text(json.dumps({**entry, "code_version": "0.0.1+000000000000"}))
    else:
        rec = {**entry["record"], "status": "failed", "error": "boom"}
        path.write_text(json.dumps({**entry, "record": rec, "checksum": K.checksum(rec)}))
    with caplog.at_level("WARNING", logger="drake_riskview"):
        res = B.run_benchmark(_spec(), tmp_path, progress=False, job_fn=job_fn)
    job = S.make_jobs(_spec(), tmp_path)[0]
    assert len(runs) == 2
    assert res["records"][0]["eval"]["paths"]["ours"] == _fake_run(job)["eval"]["paths"]["ours"]
    assert any(str(path) in r.getMessage() and "running the job again" in r.getMessage()
               for r in caplog.records)
    assert K.verified_record(json.loads(path.read_text()), job)[0] is not None  # stored again


# ------------------------------------------------------------------------------------------------
# Summary and claims
# ------------------------------------------------------------------------------------------------
def test_summary_interval_is_the_student_t_closed_form(tmp_path):
    recs = S.make_jobs(_spec(seeds=[0, 1, 2, 3]), tmp_path)
    rows = A.summarize([_fake_run(j) for j in recs])
    assert len(rows) == 1 and rows[0]["n_seeds"] == 4
    m = rows[0]["metrics"]["length_vs_shortest_pct"]
    x = np.array([100.0 * (s + 2.0) / 10.0 for s in range(4)])  # "ours": k = seed + 2
    half = sps.t.ppf(0.975, 3) * x.std(ddof=1) / math.sqrt(4)
    assert m["mean"] == pytest.approx(x.mean())
    assert (m["ci95_low"], m["ci95_high"]) == pytest.approx((x.mean() - half, x.mean() + half))
    assert rows[0]["metrics"]["psnr_R1"]["values"] == pytest.approx([19.6, 19.9, 20.2, 20.5])
    short = A.run_metrics({**_fake_run(recs[0]), "status": "unreachable"}, RADII)
    assert short["length_vs_shortest_pct"] is None and short["avar_mean_m"] is not None


def test_goals_count_the_loops_verdict_and_the_true_end_apart(tmp_path):
    """Under drifting odometry the loop may stop at its goal by its estimate while its true end
    is beyond the tolerance: both counts are kept, and the table shows the true one where they differ."""
    runs = [_fake_run(j) for j in S.make_jobs(_spec(seeds=[0, 1, 2]), tmp_path)]
    for r, true in zip(runs, (True, False, False)):
        r["metrics"] = {**(r.get("metrics") or {}), "goal_reached": true}
    (row,) = A.summarize(runs)
    assert (row["goal_reached"], row["goal_reached_true"]) == (3, 1)
    assert "| 3/3 (true 1) |" in A.markdown_tables([row], title="t", wall_time_s=None)
    for r in runs:
        r["metrics"]["goal_reached"] = True
    assert "| 3/3 |" in A.markdown_tables(A.summarize(runs), title="t", wall_time_s=None)


def test_diagnosis_seeds_diagnoses_the_first_seeds_only(tmp_path):
    from drake_riskview.evaluation.diagnosis import diagnosis_jobs

    spec = _spec(seeds=[3, 1, 2], variants=["ours", "nominal"], diagnosis=True)
    jobs = S.make_jobs(spec, tmp_path)
    runs = [_fake_run(j) for j in jobs]
    assert [j.seed for j in diagnosis_jobs(jobs, runs, tmp_path)] == [3, 1, 2]
    assert [j.seed for j in diagnosis_jobs(jobs, runs, tmp_path, spec.seeds[:2])] == [3, 1]
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nscenes: [{name: a, scenario: x.yaml}]\nvariants: [ours, nominal]\n"
                   "diagnosis: true\ndiagnosis_seeds: -1\n")
    with pytest.raises(ConfigError, match="diagnosis_seeds must be >= 0"):
        S.load_spec(bad)


def _cell(variant, seeds, **values):
    metrics = {m: {**ST.interval(values.get(m, [])), "values": list(values.get(m, [None] * len(seeds)))}
               for m in A.metric_table(RADII)}
    return {"scene": "s", "variant": variant, "preset": "default", "seeds": seeds, "metrics": metrics}


def _cell_at(scene, variant, seeds, **values):
    return {**_cell(variant, seeds, **values), "scene": scene}


def test_claim_verdicts_from_paired_seeds():
    ours = _cell("ours", [0, 1, 2], psnr_R1=[20.0, 22.0, 21.0], psnr_R3=[18.0, 19.5, 19.0],
                 avar_mean_m=[0.5, 0.6, 0.7], length_vs_shortest_pct=[5.0, -5.0, 1.0],
                 gt_surface_missed_frac=[0.30, 0.32, 0.40])
    nominal = _cell("nominal", [1, 2, 0], psnr_R1=[21.0, 20.5, 19.0], avar_mean_m=[0.7, 0.8, 0.6],
                    gt_surface_missed_frac=[0.40, 0.49, 0.41])
    rows = {r["claim"]: r for r in C.claim_rows([ours, nominal])}
    # quality near the path: ours − nominal per seed = 1.0, 1.0, 0.5: t = 5, p = 0.038 (df 2)
    q = rows["NBV better than nominal: quality near the path"]
    d = np.array([1.0, 1.0, 0.5])
    assert q["mean"] == pytest.approx(d.mean()) and q["verdict"] == "holds"
    assert q["p_value"] == pytest.approx(sps.ttest_1samp(d, 0.0).pvalue)
    assert q["effect_size"] == pytest.approx(d.mean() / d.std(ddof=1))
    # −0.1 on every seed: the spread is unknown, so nothing is shown however consistent
    assert rows["NBV better than nominal: safety on its own map"]["verdict"] == "deterministic"
    assert rows["quality falls with R"]["verdict"] == "holds"
    assert rows["longer than shortest"]["verdict"] == "not shown"  # interval contains zero
    # a primary endpoint where lower is better: ours − nominal = −0.11, −0.08, −0.09 per seed
    m = rows["NBV better than nominal: surface missed near the path"]
    assert m["primary"] and m["mean"] == pytest.approx(-0.28 / 3) and m["verdict"] == "holds"
    md = C.claims_markdown([ours, nominal], title="t")
    assert "**quality falls with R.**" in md and "It holds in: s (default)" in md
    assert "Deterministic in: s (default)" in md and "(primary)" in md


@pytest.mark.parametrize("path", sorted(S.BENCHMARKS_DIR.glob("*.yaml")), ids=lambda p: p.stem)
def test_every_shipped_spec_makes_its_jobs(path, tmp_path):
    """Every shipped spec loads and each of its jobs gets a scenario (no job starts with an
    error): a spec naming a missing scene, variant or preset fails here, not hours into a sweep."""
    jobs = S.make_jobs(S.load_spec(path), tmp_path)
    assert jobs and not [j.error for j in jobs if j.error]


def test_capture_policies_are_judged_against_nominal_heading_that_captures_the_same_way():
    seeds = [0, 1, 2]
    cells = [_cell("ours", seeds, gt_surface_missed_frac=[0.3, 0.3, 0.3]),
             _cell("nominal", seeds, gt_surface_missed_frac=[0.5, 0.52, 0.51], wall_time_s=[10.0, 11.0, 12.0]),
             _cell("ours_forward", seeds, gt_surface_missed_frac=[0.40, 0.42, 0.42],
                   wall_time_s=[12.0, 14.0, 15.0]),
             _cell("ours_drive", seeds, gt_surface_missed_frac=[0.2, 0.2, 0.2]),
             _cell("ours_coverage", seeds)]  # its endpoints are missing: rows with n = 0
    rows = {r["claim"]: r for r in C.claim_rows(cells)}
    fwd = rows["ours_forward better than nominal: surface missed near the path"]
    assert fwd["primary"] and fwd["mean"] == pytest.approx(-0.0967, abs=1e-4) and fwd["verdict"] == "holds"
    assert fwd["quantity"].endswith("ours_forward − nominal")
    assert rows["ours_forward costs more time than nominal"]["mean"] == pytest.approx(8.0 / 3)
    # ours_drive's baseline, nominal_drive, did not run: no claim; ours_coverage's rows say n/a
    assert not any(k.startswith("ours_drive") for k in rows)
    assert rows["ours_coverage better than nominal: false-safe cells"]["verdict"] == "not shown"
    md = C.claims_markdown(cells, title="t")
    assert "**ours_forward better than nominal: surface missed near the path.**" in md


def test_the_declared_rule_picks_the_best_eligible_candidate():
    seeds = [0, 1, 2]
    base = dict(gt_surface_missed_frac=[0.5, 0.52, 0.51], wall_time_s=[10.0, 10.0, 10.0],
                gt_alpha_mae_m=[0.1, 0.1, 0.11])
    cand = {  # (surface missed, wall time): forward helps at +20 %, coverage helps more at +40 %
        "ours": ([0.5, 0.53, 0.50], [13.0, 13.0, 13.0]),
        "ours_forward": ([0.40, 0.42, 0.42], [12.0, 12.0, 12.0]),
        "ours_coverage": ([0.30, 0.31, 0.33], [14.0, 14.0, 14.0]),
        "ours_coverage_forward": ([0.60, 0.63, 0.62], [11.0, 11.0, 11.0]),  # worse: reversed
    }
    cells = []
    for scene in ("a", "b"):
        cells.append({**_cell_at(scene, "nominal", seeds, **base), "goal_reached": 3})
        for v, (miss, wall) in cand.items():
            cells.append({**_cell_at(scene, v, seeds, gt_surface_missed_frac=miss, wall_time_s=wall,
                                     gt_alpha_mae_m=base["gt_alpha_mae_m"]), "goal_reached": 3})
    cells[-1]["goal_reached"] = 2  # ours_coverage_forward misses a goal in scene b
    rows = {r["variant"]: r for r in SEL.candidates(cells)}
    assert rows["ours_forward"]["wall_ratio"] == pytest.approx(1.2) and rows["ours_forward"]["eligible"]
    assert rows["ours_forward"]["held"] == ["a", "b"] and rows["ours_forward"]["score"] == 2
    assert not rows["ours_coverage"]["eligible"]  # +40 % wall time
    assert not rows["ours_coverage_forward"]["eligible"] and rows["ours_coverage_forward"]["reversed"] == ["a", "b"]
    assert not rows["ours"]["eligible"] and rows["ours"]["score"] == 0
    assert SEL.choose(list(rows.values())) == "ours_forward"
    assert "**Chosen: `ours_forward`.**" in SEL.selection_markdown(cells)
    # Nothing eligible: the default stays ours.
    assert SEL.choose([{**r, "eligible": False} for r in rows.values()]) == "ours"


def _payoff_cells(helped, hurt=(), scenes=("s1", "s2", "s3", "s4", "s5", "s6", "s7", "open_yard"),
                  ours_wall=11.0, ours_goals=3):
    """ours and nominal in `scenes`: surface missed 0.2 lower (`helped`), 0.2 higher (`hurt`) or
    equal within noise; nominal's wall time 10 s per seed, 3 goals per cell."""
    seeds = [0, 1, 2]
    noise = [0.01, -0.01, 0.005]
    cells = []
    for sc in scenes:
        shift = -0.2 if sc in helped else 0.2 if sc in hurt else 0.0
        base = [0.5, 0.52, 0.51]
        mine = [b + shift + n for b, n in zip(base, noise)]
        cells.append({**_cell_at(sc, "nominal", seeds, gt_surface_missed_frac=base, wall_time_s=[10.0] * 3),
                      "goal_reached": 3, "sensing": "rgbd_realistic"})
        cells.append({**_cell_at(sc, "ours", seeds, gt_surface_missed_frac=mine, wall_time_s=[ours_wall] * 3),
                      "goal_reached": ours_goals, "sensing": "rgbd_realistic"})
    return cells


def test_the_declared_result_rule_says_whether_the_nbv_pays():
    (row,) = PAY.payoff_rows(_payoff_cells(helped=("s1", "s2", "s3", "s4")))
    assert row["held"] == ["s1", "s2", "s3", "s4"] and row["counted"] == [f"s{i}" for i in range(1, 8)]
    assert row["wall_ratio"] == pytest.approx(1.1) and row["verdict"] == "pays"
    # open_yard is reported beside the seven, not counted in the four
    (row,) = PAY.payoff_rows(_payoff_cells(helped=("s1", "s2", "s3", "open_yard")))
    assert row["beside_held"] == ["open_yard"] and row["verdict"].startswith("does not pay: a primary endpoint holds in 3")
    # each unmet condition is named
    (row,) = PAY.payoff_rows(_payoff_cells(helped=("s1", "s2", "s3", "s4"), hurt=("s5",), ours_wall=13.0, ours_goals=2))
    assert "reversed in s5" in row["verdict"] and "goals 14 < 21" in row["verdict"]
    assert "wall time 1.30x > 1.25x" in row["verdict"]
    # a pilot of two scenes cannot meet a rule declared over seven
    (row,) = PAY.payoff_rows(_payoff_cells(helped=("s1", "s2"), scenes=("s1", "s2")))
    assert row["verdict"] == "cannot decide: primary endpoints measured in 2 of the 7 scenes"
    # records without the ruler's endpoints decide nothing either
    cells = _payoff_cells(helped=())
    for c in cells:
        c["metrics"]["gt_surface_missed_frac"] = {**ST.interval([]), "values": [None] * 3}
    (row,) = PAY.payoff_rows(cells)
    assert row["verdict"] == "cannot decide: primary endpoints measured in 0 of the 7 scenes"
    md = PAY.payoff_markdown(_payoff_cells(helped=("s1", "s2", "s3", "s4")))
    assert "## Does the NBV pay?" in md and "| default | rgbd_realistic | 4 of 7: s1, s2, s3, s4 |" in md
    assert PAY.payoff_markdown([c for c in _payoff_cells(helped=()) if c["variant"] == "ours"]) == ""
    glance = {r["scene"]: r for r in PAY.primary_table(C.claim_rows(_payoff_cells(helped=("s1",))))}
    assert glance["s1"]["surface missed near the path"].endswith(" holds")
    assert glance["s1"]["surface missed near the path"].startswith("-0.198 [")
    assert glance["s2"]["surface missed near the path"].endswith(" not shown")
    assert glance["open_yard (beside)"]["false-safe cells"].startswith("n/a")  # not measured here


def test_holm_against_a_worked_example_and_a_family_of_cells():
    # p = 0.01, 0.04, 0.03, 0.005 (m = 4): sorted 0.005·4 = 0.02, 0.01·3 = 0.03, 0.03·2 = 0.06,
    # 0.04·1 = 0.04 -> max(0.06, 0.04) = 0.06; rejected at 0.05: the first and the last.
    assert ST.holm([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert ST.holm([None, 0.2]) == [None, 0.2]
    assert ST.holm([0.9, 0.8]) == pytest.approx([1.0, 1.0])  # 2 · 0.8 capped at 1, then monotone
    # Two scenes with the same p = 0.038: alone each holds, as a family of two neither does.
    cells = [_cell_at(sc, v, [0, 1, 2], psnr_R1=vals, psnr_R3=[0.0, 0.0, 0.0])
             for sc in ("a", "b") for v, vals in (("ours", [1.0, 1.0, 0.5]), ("nominal", [0.0, 0.0, 0.0]))]
    rows = [r for r in C.claim_rows(cells) if r["claim"] == "NBV better than nominal: quality near the path"]
    assert [r["p_holm"] for r in rows] == pytest.approx([2 * rows[0]["p_value"]] * 2)
    assert [r["verdict"] for r in rows] == ["not shown", "not shown"]
    one = [r for r in C.claim_rows(cells[:2]) if r["claim"] == rows[0]["claim"]]
    assert one[0]["verdict"] == "holds"


def test_paired_test_labels_equal_values_deterministic_and_sizes_the_detectable_effect():
    t = ST.paired_test([0.06] * 5)
    assert t["deterministic"] and t["p_value"] is None and t["mean"] == pytest.approx(0.06)
    v = np.array([0.1, -0.2, 0.3, 0.0, 0.15, -0.05, 0.2, 0.1, 0.05, -0.1])
    t = ST.paired_test(v, family=4)
    n, sd = len(v), v.std(ddof=1)
    mde = (sps.t.ppf(1 - 0.05 / 4 / 2, n - 1) + sps.t.ppf(0.8, n - 1)) * sd / math.sqrt(n)
    assert not t["deterministic"] and t["mde"] == pytest.approx(mde)
    assert ST.paired_test([1.0])["p_value"] is None and ST.paired_test([])["n"] == 0


SHIPPED_RESULTS = Path(__file__).resolve().parent.parent / "benchmarks" / "results"


@pytest.mark.parametrize("results", [p.parent for p in sorted(SHIPPED_RESULTS.rglob("ablation_runs"))],
                         ids=lambda p: p.name)
def test_the_shipped_tables_are_the_summary_of_the_shipped_runs(results, tmp_path):
    """Each shipped ablation (benchmarks/results and its pilot folders) comes with every run record
    its tables were made from: summarising them again gives ablation.json's cells, its tables
    and claims.md exactly."""
    records, shipped = B.read_ablation_runs(results)
    assert len(records) == sum(c["n_seeds"] + c["n_failed"] for c in shipped["cells"])
    rows = json.loads(json.dumps(json_safe(A.summarize(records))))
    assert rows == shipped["cells"]
    out = tmp_path / "again"
    out.mkdir()
    diagnosis = (shipped.get("diagnosis") or {}).get("records")  # a sweep with `diagnosis: true`
    B.write_summary(rows, out, title=shipped["title"], wall_time_s=shipped["wall_time_s"], diagnosis=diagnosis)
    for name in ("ablation_tables.md", "claims.md"):
        assert (out / name).read_text() == (results / name).read_text(), name
    assert json.loads((out / "ablation.json").read_text()) == shipped


# ------------------------------------------------------------------------------------------------
# The true corridor
# ------------------------------------------------------------------------------------------------
def _room(half=3.0):
    """Clearance inside the square room |x|, |y| <= half (walls only)."""
    return lambda p: half - np.abs(np.asarray(p)[:, :2]).max(axis=1)


def test_sphere_trace_hits_the_wall_where_the_ray_meets_it():
    d = np.array([[1.0, 0.0, 0.0], [np.cos(0.3), np.sin(0.3), 0.0], [1.0, 0.0, 0.0]])
    hits = sphere_trace(np.array([[0.0, 0.0, 0.5], [1.0, 0.0, 0.5], [0.0, 0.0, 0.5]]), d, _room(), 10.0)
    assert hits[0] == pytest.approx([3.0, 0.0, 0.5], abs=2e-3)
    assert hits[1] == pytest.approx([3.0, 2.0 * np.tan(0.3), 0.5], abs=2e-3)
    assert np.isnan(sphere_trace(np.zeros((1, 3)), d[:1], _room(), 2.0)).all()  # beyond range


def test_true_corridor_views_lie_near_the_path_and_look_at_surfaces_near_it():
    path = np.array([[-2.0, -2.0], [-2.0, 2.0]])  # 1 m from the west wall, 5 m from the east one
    hit_fn = horizontal_hit_fn(_room(), 0.5, 10.0)
    free = lambda p: np.abs(p).max(axis=1) < 2.8
    for R in (1.0, 2.0):
        poses = sample_true_corridor_poses(path, R, 40, np.random.default_rng(1), hit_fn=hit_fn, free_fn=free)
        assert len(poses) == 40
        assert (point_polyline_distance(poses[:, :2], path) <= R + 1e-9).all() and free(poses[:, :2]).all()
        hits = hit_fn(poses[:, :2], poses[:, 2])
        assert (point_polyline_distance(hits, path) <= R + 1e-6).all()
    assert len(sample_true_corridor_poses(path, 0.5, 5, np.random.default_rng(0), hit_fn=hit_fn,
                                          free_fn=free)) == 0  # no surface within 0.5 m of the path


def test_a_ray_sweep_caches_each_run_as_it_arrives(tmp_path, monkeypatch):
    """A Ray sweep interrupted after its first result keeps that run in the cache (the driver
    writes each record as it comes back, not once the sweep ends) and, like a serial sweep,
    writes the tables of the runs so far and exits 130; the rerun takes it from there."""
    from drake_riskview.interrupts import Interrupted

    spec = _spec(seeds=[0, 1], presets=["default"], variants=["ours", "nominal"])

    def first_then_interrupt(jobs, address, *, on_result=None, **kwargs):
        on_result(jobs[1], _fake_run(jobs[1]))
        raise SystemError("a result with an exception set") from Interrupted("SIGTERM")

    monkeypatch.setattr(W, "run_jobs_ray", first_then_interrupt)
    first = B.run_benchmark(spec, tmp_path / "out", progress=False, ray_address="local", job_fn=_fake_run)
    assert len(list((tmp_path / "out" / "cache").glob("*.json"))) == 1
    assert [r["status"] for r in first["records"]][-1] == RunState.INTERRUPTED.value
    assert len(first["records"]) == 2 and W.benchmark_exit_code(first["records"]) == 130
    assert (tmp_path / "out" / "ablation.json").is_file()
    rerun = []

    def serial_rest(jobs, address, *, on_result=None, **kwargs):
        rerun.extend(jobs)
        out = [_fake_run(j) for j in jobs]
        for j, r in zip(jobs, out):
            on_result(j, r)  # as run_jobs_ray does for every record that comes back
        return out

    monkeypatch.setattr(W, "run_jobs_ray", serial_rest)
    B.run_benchmark(spec, tmp_path / "out", progress=False, ray_address="local", job_fn=_fake_run)
    assert len(rerun) == 3
