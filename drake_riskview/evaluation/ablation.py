"""Closed-loop ablations: the per-run metrics of each variant's runs and their summary.

The benchmark (benchmark.run_benchmark) runs scenes × variants (variants.py) × presets × seeds
as whole closed loops; `summarize` gives per (scene, variant, preset) the number of seeds and
the mean and 95 % interval (`stats.interval`, Student t) of each metric (`metric_table`: the
path, safety and timing metrics and the reconstruction quality at each corridor radius of the
evaluation); `markdown_tables` writes ablation_tables.md; claims.py answers the paper's claims
from the same summary.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drake_riskview.evaluation.corridor import radius_key
from drake_riskview.evaluation.records import finished, goal_reached, read_nbv_csv
from drake_riskview.evaluation.stats import CI_LEVEL, finite, interval, pct_change
from drake_riskview.evaluation.tables import markdown_table
from drake_riskview.evaluation.variants import Variant
from drake_riskview.metrics import eig_gain_per_view_pct

_PATH_METRICS = {
    "length_vs_shortest_pct": ("path length vs shortest via the waypoints", "%"),
    "safety_vs_shortest_pct": ("AV@R mean vs shortest", "%"),
    "avar_mean_m": ("AV@R mean", "m"),
    "avar_min_m": ("AV@R min", "m"),
    "true_min_clearance_m": ("true min clearance", "m"),
    "true_mean_clearance_m": ("true mean clearance", "m"),
    "collisions": ("collisions", ""),
}
# The ground-truth ruler (ruler.py, in each run's metrics.json): the map where the planner needs it.
_RULER_METRICS = {
    "gt_surface_missed_frac": ("true surface missed", ""),
    "gt_false_safe_rate": ("false-safe rate", ""),
    "gt_alpha_mae_m": ("risk error |α − c_true|", "m"),
    "gt_alpha_bias_m": ("risk bias α − c_true", "m"),
    "gt_false_unsafe_rate": ("false-unsafe rate", ""),
    "gt_floater_frac": ("floaters", ""),
    "regret_length_pct": ("length vs oracle", "%"),
}
_QUALITY = (("psnr", "PSNR", "dB", "psnr_db"), ("ssim", "SSIM", "", "ssim"),
            ("depth_mae", "depth MAE", "m", "depth_mae_m"))
_RUN_METRICS = {"eig_gain_pct": ("in-loop EIG gain vs nominal", "%"), "wall_time_s": ("wall time", "s")}


def metric_table(radii) -> dict[str, tuple[str, str]]:
    """Metric name -> (label, unit) of the ablation tables, for the corridor radii `radii`
    (metres; `EvalConfig.corridor_radii`)."""
    keys = [radius_key(R) for R in radii]
    quality = {f"{q}_R{R}": (f"{label} R={R} m", unit) for R in keys for q, label, unit, _ in _QUALITY}
    return {**_PATH_METRICS, **_RULER_METRICS, **quality, **_RUN_METRICS}


def radii_in(records: list[dict]) -> list[str]:
    """The corridor radii the records were evaluated at (keys of eval.reconstruction.radii), sorted."""
    keys = {R for r in records for R in (((r.get("eval") or {}).get("reconstruction") or {}).get("radii") or {})}
    return sorted(keys, key=float)


def run_metrics(record: dict, radii) -> dict:
    """The ablation metrics of one run's record (None where the evaluation has no value; the
    comparisons with the shortest path only for runs that reached the goal)."""
    ev, m = record.get("eval") or {}, record.get("metrics") or {}
    ours, short = (ev.get("paths") or {}).get("ours") or {}, (ev.get("paths") or {}).get("shortest") or {}
    recon = (ev.get("reconstruction") or {}).get("radii") or {}
    via = m.get("shortest_via_waypoints_length_m")
    if not goal_reached(record):
        short, via = {}, None  # a path that stopped short is not compared with a whole path
    out = {
        "length_vs_shortest_pct": pct_change(ours.get("path_length_m"), via),
        "safety_vs_shortest_pct": pct_change(ours.get("safety_avar_mean_m"), short.get("safety_avar_mean_m")),
        "avar_mean_m": ours.get("safety_avar_mean_m"), "avar_min_m": ours.get("safety_avar_min_m"),
        "true_min_clearance_m": ours.get("min_clearance_m"),
        "true_mean_clearance_m": ours.get("mean_clearance_m"), "collisions": ours.get("collisions"),
        **{k: m.get(k) for k in _RULER_METRICS},
        "eig_gain_pct": m.get("eig_gain_pct"),
        "wall_time_s": record.get("wall_time_s"),
    }
    for R in map(radius_key, radii):
        q = recon.get(R) or {}
        out.update({f"{name}_R{R}": q.get(key) for name, _, _, key in _QUALITY})
    return {k: (float(v) if finite(v) else None) for k, v in out.items()}


def cell_runs(records: list[dict]) -> dict[tuple, list[dict]]:
    """Records grouped by (scene, variant, preset), first-seen order, sorted by seed."""
    cells: dict[tuple, list[dict]] = {}
    for r in records:
        cells.setdefault((r["scene"], r.get("variant", "ours"), r.get("preset", "default")), []).append(r)
    return {k: sorted(v, key=lambda r: r["seed"]) for k, v in cells.items()}


def summarize(records: list[dict], radii=None) -> list[dict]:
    """Per (scene, variant, preset): n_seeds, seeds, and per metric (`metric_table(radii)`;
    default the radii the records were evaluated at) its `interval` over the seeds (runs that
    failed are left out and counted in n_failed)."""
    radii = radii_in(records) if radii is None else radii
    metrics = metric_table(radii)
    rows = []
    for (scene, variant, preset), rs in cell_runs(records).items():
        ok = [r for r in rs if finished(r)]
        per = [run_metrics(r, radii) for r in ok]
        sensing = sorted({str(r.get("sensing") or "ideal") for r in rs})
        rows.append({"scene": scene, "variant": variant, "preset": preset, "sensing": ", ".join(sensing),
                     "n_seeds": len(ok),
                     "n_failed": len(rs) - len(ok), "seeds": [r["seed"] for r in ok],
                     "goal_reached": sum(goal_reached(r) for r in ok),
                     "goal_reached_true": sum(bool((r.get("metrics") or {}).get("goal_reached")) for r in ok),
                     "metrics": {m: {**interval([p[m] for p in per]), "values": [p[m] for p in per]}
                                 for m in metrics}})
    return rows


def interval_text(m: dict, *, signed: bool = False) -> str:
    """An `interval` as "mean [low, high]" (3 digits; "n/a" without values, "(n=1)" for one)."""
    f = "+.3g" if signed else ".3g"
    if m["mean"] is None:
        return "n/a"
    if m["n"] < 2:
        return f"{m['mean']:{f}} (n=1)"
    return f"{m['mean']:{f}} [{m['ci95_low']:{f}}, {m['ci95_high']:{f}}]"


def _preset_rows(rows: list[dict], preset: str) -> list[dict]:
    """The table rows of one preset: scene, variant, seeds, goal, then each metric's interval."""
    out = []
    for r in (r for r in rows if r["preset"] == preset):
        failed = f" (+{r['n_failed']} failed)" if r["n_failed"] else ""
        true = r["goal_reached_true"]
        row = {"scene": r["scene"], "variant": r["variant"], "seeds": f"{r['n_seeds']}{failed}",
               "goal": f"{r['goal_reached']}/{r['n_seeds']}" + ("" if true == r["goal_reached"] else f" (true {true})")}
        for m, ci in r["metrics"].items():
            row[m] = interval_text(ci)
        out.append(row)
    return out


def markdown_tables(rows: list[dict], *, title: str, wall_time_s: float | None) -> str:
    """ablation_tables.md: one table per preset, a row per (scene, variant), a column per
    metric as mean [95 % CI]."""
    in_runs = sum(sum(v for v in r["metrics"]["wall_time_s"]["values"] if v is not None) for r in rows)
    lines = [f"# {title}\n", f"{sum(r['n_seeds'] + r['n_failed'] for r in rows)} runs"
             + (f", {wall_time_s:.0f} s wall time of this sweep" if wall_time_s is not None else "")
             + f" ({in_runs:.0f} s in the finished runs, cached ones included)"
             + f". Cells: mean [{CI_LEVEL:.0%} Student-t interval over seeds].\n"]
    labels = metric_table(radii_of(rows))
    for preset in dict.fromkeys(r["preset"] for r in rows):
        table = [{_label(k, labels): v for k, v in row.items()} for row in _preset_rows(rows, preset)]
        lines += [f"## preset {preset}\n", markdown_table(table)]
    return "\n".join(lines)


def _label(key: str, labels: dict) -> str:
    if key not in labels:
        return key
    label, unit = labels[key]
    return f"{label} ({unit})" if unit else label


def radii_of(rows: list[dict]) -> list[str]:
    """The corridor radii of summary rows (their psnr_R<R> metrics), in the rows' order."""
    names = dict.fromkeys(m for r in rows for m in r["metrics"])
    return [m[len("psnr_R"):] for m in names if m.startswith("psnr_R")]


def eig_gains_by_scene(records: list[dict]) -> dict[str, np.ndarray]:
    """Per-waypoint in-loop % EIG gains (optimised vs nominal view) of the "ours" runs, per
    "scene (preset)", read from each run's nbv.csv."""
    out: dict[str, list] = {}
    for r in records:
        csv = Path(r.get("out_dir", "")) / "nbv.csv"
        if r.get("variant", "ours") != Variant.OURS.value or not csv.is_file():
            continue
        rows = read_nbv_csv(csv)
        if not rows:
            continue
        g = eig_gain_per_view_pct(np.array([q["eig"] for q in rows]), np.array([q["nominal_eig"] for q in rows]))
        out.setdefault(f"{r['scene']} ({r.get('preset', 'default')})", []).extend(g[np.isfinite(g)])
    return {k: np.asarray(v, float) for k, v in out.items()}
