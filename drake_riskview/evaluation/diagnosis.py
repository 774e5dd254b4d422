"""The diagnosis of an NBV variant against its nominal-heading baseline: where it drove against
where it looked, and each path judged on the other's map (docs/ablation.md, "The diagnosis").

For each NBV variant of a sweep with its baseline (`variants.BASELINE`: ours with nominal, ...)
and each (scene, preset, seed) where both runs finished, one diagnosis job (`diagnose`; made by
`diagnosis_jobs`, cached and run like the closed-loop jobs after them,
benchmark.run_benchmark) scores six (map, path) entries with one function, `score_map`: the
measures each run's report takes of its own map (the ground-truth ruler's map keys around the
path, ruler.ruler_metrics, and the AV@R safety along it, report.path_metrics):

  nbv, baseline            each run's final map around its own path (the closed loops)
  nbv_map_baseline_path    the NBV run's map around the baseline's path (cross-map)
  baseline_map_nbv_path    the baseline's map around the NBV run's path
  baseline_path_nbv_yaws   the baseline's captures replayed with the NBV's yaws (replay.py)
  nbv_path_baseline_yaws   the NBV run's captures replayed at nominal heading

`CONTRASTS` are per-seed differences of two entries: NBV − baseline, split into where it looked
(NBV − nominal yaws on one run's path and capture schedule) and where it drove (the NBV run's
path and schedule − the baseline's under one yaw rule), each both ways round (looked on the
baseline's path + drove with NBV yaws = the total, and so do the other two); the two maps around
one path; and the two paths on one map (the AV@R safety the ablation reads on each run's own
map, on a common map instead). `summarize_diagnosis` tests each per (scene, preset, pair)
(`stats.paired_test`); `diagnosis_markdown` writes the tables (a section of claims.md).
"""

from __future__ import annotations

import dataclasses
import hashlib
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from drake_riskview import metrics as M
from drake_riskview.atomic import json_safe, write_json
from drake_riskview.cores import risk_from_map, risk_grid, safety_alpha_fn
from drake_riskview.errors import InputError, OutputWriteError
from drake_riskview.evaluation.ablation import interval_text
from drake_riskview.evaluation.cache import checksum
from drake_riskview.evaluation.records import finished, new_record, record_exception
from drake_riskview.evaluation.replay import YawRule, read_keyframes, replay_run, same_schedule, yaw_change_mean_rad
from drake_riskview.evaluation.spec import Job, job_scenario
from drake_riskview.evaluation.stats import finite, finite_mean, paired_test
from drake_riskview.evaluation.tables import markdown_table
from drake_riskview.evaluation.variants import Variant, as_variant, baseline_pairs
from drake_riskview.observed import ObservedSpace
from drake_riskview.report import SceneTruth, save_keyframe_table, scene_truth
from drake_riskview.ruler import RULER_KEYS, ruler_metrics
from drake_riskview.scenes import scene_geometry
from drake_riskview.splats import VIEWER_SH_DEGREE, load_ply, save_ply
from drake_riskview.status import RunState

DIAGNOSIS = "diagnosis"  # the `Job.variant` of a diagnosis job
# The ruler's keys that measure a map around a path (not the oracle's, which read the path only).
MAP_KEYS = tuple(k for k in RULER_KEYS if k.startswith("gt_"))
SAFETY_KEYS = ("safety_avar_mean_m", "safety_avar_min_m")
NBV, BASE = "nbv", "baseline"  # the two runs of a diagnosis
# entry -> (the run whose final map, the run whose executed path)
CROSS = {NBV: (NBV, NBV), BASE: (BASE, BASE), "nbv_map_baseline_path": (NBV, BASE),
         "baseline_map_nbv_path": (BASE, NBV)}
# entry -> (the run whose captures are replayed, around its own path; the replay's yaw rule)
REPLAYS = {"baseline_path_nbv_yaws": (BASE, YawRule.NBV), "nbv_path_baseline_yaws": (NBV, YawRule.NOMINAL)}
# replay entry -> the cross-map entry that is it when the two runs share one capture schedule
# (replay.same_schedule): the NBV run is then the baseline's schedule with the NBV's own yaws,
# and the baseline the NBV run's schedule at nominal heading; nothing is replayed.
SAME_SCHEDULE = {"baseline_path_nbv_yaws": "nbv_map_baseline_path", "nbv_path_baseline_yaws": "baseline_map_nbv_path"}


@dataclass(frozen=True)
class Contrast:
    """A per-seed difference: entry `plus` − entry `minus` (`CROSS`, `REPLAYS`)."""

    name: str
    label: str
    plus: str
    minus: str


CONTRASTS = (
    Contrast("total", "NBV − baseline", NBV, BASE),
    Contrast("looked_on_baseline_path", "looked (baseline's path)", "baseline_path_nbv_yaws", BASE),
    Contrast("looked_on_nbv_path", "looked (NBV's path)", NBV, "nbv_path_baseline_yaws"),
    Contrast("drove_with_nominal_yaws", "drove (nominal yaws)", "nbv_path_baseline_yaws", BASE),
    Contrast("drove_with_nbv_yaws", "drove (NBV yaws)", NBV, "baseline_path_nbv_yaws"),
    Contrast("maps_on_nbv_path", "maps (NBV's path)", NBV, "baseline_map_nbv_path"),
    Contrast("maps_on_baseline_path", "maps (baseline's path)", "nbv_map_baseline_path", BASE),
    Contrast("paths_on_nbv_map", "paths (NBV's map)", NBV, "nbv_map_baseline_path"),
    Contrast("paths_on_baseline_map", "paths (baseline's map)", "baseline_map_nbv_path", BASE),
)
_MAP_SPLIT = ("total", "looked_on_baseline_path", "looked_on_nbv_path", "drove_with_nominal_yaws",
              "drove_with_nbv_yaws", "maps_on_nbv_path", "maps_on_baseline_path")
# The tables of claims.md's diagnosis section: (metric, label, the contrasts shown).
TABLES = (
    ("gt_surface_missed_frac", "true surface missed (fraction)", _MAP_SPLIT),
    ("gt_alpha_mae_m", "risk error |α − c_true| (m)", _MAP_SPLIT),
    ("gt_false_safe_rate", "false-safe rate", _MAP_SPLIT),
    ("safety_avar_mean_m", "AV@R mean along the path (m)", ("total", "paths_on_nbv_map", "paths_on_baseline_map")),
)
SUMMARY_METRICS = ("gt_surface_missed_frac", "gt_alpha_mae_m", "gt_false_safe_rate", "gt_alpha_bias_m",
                   "gt_false_unsafe_rate", "gt_floater_frac", "gt_surface_completeness_m", *SAFETY_KEYS)


@dataclass
class DiagnosisJob(Job):
    """The diagnosis of one (scene, preset, seed) for NBV variant `nbv_variant` and its
    `baseline`: their run folders and the baseline's scenario (`scenario_yaml` is the NBV
    variant's); `inputs` digests both records, so a run made again makes the diagnosis again."""

    nbv_variant: str = ""
    baseline: str = ""
    nbv_dir: str = ""
    baseline_dir: str = ""
    baseline_yaml: str = ""


def diagnosis_jobs(jobs: list[Job], records: list[dict], out_dir, seeds=None) -> list[DiagnosisJob]:
    """One `DiagnosisJob` per NBV job (of a seed in `seeds`; None: any) whose record and its
    baseline's (`variants.BASELINE`, the same scene, preset and seed) both finished, pair by pair
    (`variants.baseline_pairs`), each in the order of `jobs`; each writes into
    ``<out_dir>/diagnosis/<scene>_<variant>_<preset>_s<seed>``."""
    recs = {(r["scene"], r.get("variant"), r.get("preset"), r["seed"]): r for r in records if finished(r)}
    by_key = {(j.scene, j.variant, j.preset, j.seed): j for j in jobs}
    out = []
    for v, base in baseline_pairs({j.variant for j in jobs}):
        for j in (j for j in jobs if j.variant == v.value and (seeds is None or j.seed in seeds)):
            key = (j.scene, base.value, j.preset, j.seed)
            nbv, baseline = recs.get((j.scene, v.value, j.preset, j.seed)), recs.get(key)
            if nbv is None or baseline is None:
                continue
            digest = hashlib.sha256((checksum(nbv) + checksum(baseline)).encode()).hexdigest()[:16]
            name = f"{j.scene}_{v.value}_{j.preset}_s{j.seed}"
            out.append(DiagnosisJob(
                scene=j.scene, seed=j.seed, preset=j.preset, variant=f"{DIAGNOSIS}_{v.value}",
                scenario_yaml=j.scenario_yaml, source_dir=j.source_dir, eval_cfg=j.eval_cfg, inputs=digest,
                nbv_variant=v.value, baseline=base.value, nbv_dir=nbv["out_dir"], baseline_dir=baseline["out_dir"],
                baseline_yaml=by_key[key].scenario_yaml, out_dir=str(Path(out_dir).resolve() / DIAGNOSIS / name)))
    return out


@dataclass
class RunMaps:
    """What the diagnosis reads of a run folder: its final map, its observed space and its
    executed (true) path [T, 2] metres."""

    gmap: object
    observed: ObservedSpace
    path: np.ndarray


def read_run(run_dir, scenario, grid3) -> RunMaps:
    """map.ply, observed.npz (on the run's 3-D risk grid `grid3`) and executed_path.npy of a run."""
    run = Path(run_dir)
    missing = [n for n in ("map.ply", "observed.npz", "executed_path.npy") if not (run / n).is_file()]
    if missing:
        raise InputError(f"run folder {run} has no {', '.join(missing)} (a run without a map, or written by "
                         "an older version); run it again")
    return RunMaps(load_ply(run / "map.ply"), ObservedSpace.load_npz(run / "observed.npz", grid3, scenario.risk),
                   np.load(run / "executed_path.npy")[:, 1:3])


def score_map(scenario, truth: SceneTruth, gmap, observed, path_xy: np.ndarray, grid3) -> dict:
    """What a run's report measures on its own map, for the map `gmap` (with its observed space)
    around path_xy [T, 2] metres (true base positions): the ruler's `MAP_KEYS`
    (`ruler.ruler_metrics` on the map's risk field over `grid3`), the AV@R safety along the path
    (`metrics.compare_paths` on `cores.safety_alpha_fn`, as report.path_metrics) and the splat
    count."""
    out = {"splats": len(gmap), **dict.fromkeys(MAP_KEYS + SAFETY_KEYS)}
    if len(gmap) == 0:
        return {**out, "gt_missing_reason": "no map"}
    ref = np.asarray(scenario.reference_waypoints, float)[:, :2]
    safety = M.compare_paths(path_xy, None, goal=ref[-1], goal_tolerance=scenario.loop.goal_tolerance,
                             robot_radius=scenario.robot.radius, alpha_fn=safety_alpha_fn(gmap, scenario, grid3))
    ruler = ruler_metrics(scenario, path_xy, truth, risk_from_map(gmap, scenario, grid3), observed, gmap)
    return {**out, **{k: ruler[k] for k in MAP_KEYS}, **{k: safety.get(k) for k in SAFETY_KEYS}}


def diagnosis_entries(scenarios: dict[str, object], run_dirs: dict[str, str], nbv_variant: Variant,
                      out: Path) -> dict[str, dict]:
    """The six entries (module docstring) of the runs `run_dirs` ({NBV: folder, BASE: folder},
    runs of `scenarios` {NBV: its scenario, BASE: the baseline's}; one scene); the NBV yaws
    are `nbv_variant`'s with its scenario's NBV settings. Each replay's map and keyframes go
    into `out` (``<entry>_map.ply``, ``<entry>_keyframes.csv/.npy``); two runs of one capture
    schedule are their own replays (`SAME_SCHEDULE`)."""
    geometry = scene_geometry(scenarios[NBV])
    truth = scene_truth(scenarios[NBV], geometry)
    if truth.clearance_fn is None:
        raise RuntimeError(f"no ground truth: {'; '.join(truth.errors)}")
    grid3 = risk_grid(scenarios[NBV], geometry.bounds_min, geometry.bounds_max)
    runs = {r: read_run(d, scenarios[r], grid3) for r, d in run_dirs.items()}
    entries = {name: score_map(scenarios[m], truth, runs[m].gmap, runs[m].observed, runs[p].path, grid3)
               for name, (m, p) in CROSS.items()}
    tables = {r: read_keyframes(d)[0] for r, d in run_dirs.items()}
    if same_schedule(tables[NBV], tables[BASE]):
        yaw = yaw_change_mean_rad(tables[NBV], tables[BASE])
        return {**entries, **{name: {**entries[run], "yaw_change_mean_rad": yaw, "same_schedule": True}
                              for name, run in SAME_SCHEDULE.items()}}
    for name, (r, rule) in REPLAYS.items():
        rep, source = replay_run(scenarios[r], run_dirs[r], rule, geometry=geometry, variant=nbv_variant,
                                 nbv_scenario=scenarios[NBV])
        if len(rep.handle.gmap):
            save_ply(rep.handle.gmap, out / f"{name}_map.ply", sh_degree=VIEWER_SH_DEGREE)
        save_keyframe_table(rep.keyframes, out, f"{name}_keyframes")
        entries[name] = {**score_map(scenarios[r], truth, rep.handle.gmap, rep.handle.observed, runs[r].path, grid3),
                         "yaw_change_mean_rad": rep.yaw_change_mean_rad(source)}
    return entries


def diagnose(job: DiagnosisJob) -> dict:
    """Run one diagnosis job and return its record (records.new_record's keys, ``entries`` and
    state "done"; written to diagnosis.json in its folder); never raises: a failure is recorded,
    an interrupt (also one handed back wrapped) gives an interrupted record."""
    t0 = time.perf_counter()
    rec = new_record(job, nbv_variant=job.nbv_variant, baseline=job.baseline, entries={})
    torch.set_num_threads(max(1, int(job.eval_cfg.torch_threads)))
    try:
        scenarios = {NBV: job_scenario(job), BASE: job_scenario(dataclasses.replace(job, scenario_yaml=job.baseline_yaml))}
        rec["sensing"] = scenarios[NBV].sensing.profile
        rec["entries"] = diagnosis_entries(scenarios, {NBV: job.nbv_dir, BASE: job.baseline_dir},
                                           as_variant(job.nbv_variant), Path(job.out_dir))
        rec["status"], rec["reason"] = RunState.DONE.value, "scored"
    except BaseException as e:
        record_exception(rec, e)
    rec["wall_time_s"] = time.perf_counter() - t0
    rec = json_safe(rec)
    if rec["status"] == RunState.DONE.value:
        try:
            write_json(Path(job.out_dir) / "diagnosis.json", rec)
        except OutputWriteError as e:
            rec["error"] = str(e)
    return rec


def contrast_value(record: dict, contrast: Contrast, metric: str) -> float | None:
    """`metric` of entry contrast.plus − of contrast.minus in one diagnosis record (None when
    either is missing or not finite)."""
    e = record.get("entries") or {}
    a, b = ((e.get(name) or {}).get(metric) for name in (contrast.plus, contrast.minus))
    return float(a) - float(b) if finite(a) and finite(b) else None


def summarize_diagnosis(records: list[dict]) -> list[dict]:
    """Per (scene, preset, NBV variant, baseline) of the finished diagnosis records: the seeds, the mean yaw change of
    each replay's waypoint views, and per contrast and `SUMMARY_METRICS` metric the
    `stats.paired_test` of its per-seed values (with the ``values``)."""
    cells: dict[tuple, list[dict]] = {}
    for r in records:
        cells.setdefault((r["scene"], r.get("preset", "default"), r.get("nbv_variant"), r.get("baseline")), []).append(r)
    out = []
    for (scene, preset, nbv, baseline), rs in cells.items():
        ok = sorted((r for r in rs if finished(r)), key=lambda r: r["seed"])
        contrasts = {}
        for c in CONTRASTS:
            values = {m: [contrast_value(r, c, m) for r in ok] for m in SUMMARY_METRICS}
            contrasts[c.name] = {m: {**paired_test(v), "values": v} for m, v in values.items()}
        yaw = {name: finite_mean((r["entries"].get(name) or {}).get("yaw_change_mean_rad") for r in ok)
               for name in REPLAYS}
        out.append({"scene": scene, "preset": preset, "nbv_variant": nbv, "baseline": baseline, "sensing": ", ".join(sorted({str(r.get("sensing")) for r in ok})),
                    "n_seeds": len(ok), "n_failed": len(rs) - len(ok), "seeds": [r["seed"] for r in ok],
                    "yaw_change_mean_rad": yaw, "contrasts": contrasts})
    return out


def _cell_text(t: dict) -> str:
    """A contrast's interval and p-value ("mean [low, high], p")."""
    text = interval_text(t, signed=True)
    if t["deterministic"]:
        return f"{text}, deterministic"
    return text if t["p_value"] is None else f"{text}, p {t['p_value']:.2g}"


_INTRO = (
    "Per seed, an NBV variant and its nominal-heading baseline (variants.BASELINE) are scored in six "
    "(map, path) entries like each run's own map (the ruler's map measures around the path, AV@R safety "
    "along it): nbv and baseline (the closed loops), each map around the other's path "
    "(nbv_map_baseline_path, baseline_map_nbv_path), and each run's captures replayed open loop with the "
    "other yaw rule (baseline_path_nbv_yaws: the baseline's schedule with the NBV choosing the waypoint "
    "views on the replay's map; nbv_path_baseline_yaws: the NBV run's schedule at nominal heading; "
    "evaluation/replay.py). \"looked\" is the effect of the yaws on one path, \"drove\" the effect of the "
    "path and its capture schedule under one yaw rule; either looked plus the other drove is the total.\n")
_LEGEND = {c.name: f"{c.label}: {c.plus} − {c.minus}" for c in CONTRASTS}


def diagnosis_markdown(cells: list[dict]) -> str:
    """claims.md's diagnosis section: per `TABLES` metric one row per (scene, preset, pair) with
    each contrast's mean [95 % interval] over seeds and its two-sided p-value (unadjusted:
    the split explains the claims, it is not a family of its own)."""
    lines = ["## Diagnosis: where it drove, where it looked\n", _INTRO,
             "Contrasts (per seed, then mean [95 % CI], p): " + "; ".join(_LEGEND.values()) + ".\n"]
    for metric, label, shown in TABLES:
        rows = [{"scene": c["scene"], "preset": c["preset"], "NBV vs baseline": f"{c['nbv_variant']} vs {c['baseline']}",
                 "seeds": c["n_seeds"],
                 **{next(x.label for x in CONTRASTS if x.name == n): _cell_text(c["contrasts"][n][metric])
                    for n in shown}} for c in cells]
        lines += [f"### {label}\n", markdown_table(rows)]
    yaw = [{"scene": c["scene"], "preset": c["preset"], "NBV vs baseline": f"{c['nbv_variant']} vs {c['baseline']}",
            **{f"{name} (rad)": "n/a" if v is None else f"{v:.3g}" for name, v in c["yaw_change_mean_rad"].items()}}
           for c in cells]
    lines += ["### Mean yaw change of the replayed waypoint views\n", markdown_table(yaw)]
    return "\n".join(lines)
