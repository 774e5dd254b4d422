"""`drake-riskview benchmark`: run a spec's jobs (sweep.py, with the cache) and write its tables.

tables.md / table_*.csv / results.json (tables.py) cover the "ours" runs of the first preset;
ablation.json, ablation_tables.md, claims.md and eig_gain.png cover every run. With
``diagnosis: true`` in the spec, the diagnosis jobs (diagnosis.py) run after the closed loops
(when none was interrupted), cached and run the same way, and ablation.json's "diagnosis" and a
section of claims.md give their summary. Finished runs are
cached under ``<out>/cache`` (cache.py): running the same spec into the same folder again
resumes it, reusing them. The output folder is locked for the sweep like a run's
(runfolder.open_run_folder, without the archive: its cache stays), so a second benchmark into
it is refused; status.json (`BenchmarkStatus`) keeps a heartbeat while it runs.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from drake_riskview.atomic import json_safe, write_json, write_text
from drake_riskview.config import BenchmarkSpec
from drake_riskview.evaluation.ablation import eig_gains_by_scene, markdown_tables, summarize
from drake_riskview.evaluation.cache import CachedJob
from drake_riskview.evaluation.claims import claims_markdown
from drake_riskview.evaluation.diagnosis import diagnose, diagnosis_jobs, diagnosis_markdown, summarize_diagnosis
from drake_riskview.evaluation.payoff import payoff_markdown
from drake_riskview.evaluation.records import run_failed
from drake_riskview.evaluation.selection import selection_markdown
from drake_riskview.evaluation.spec import make_jobs
from drake_riskview.evaluation.stats import CI_LEVEL
from drake_riskview.evaluation.sweep import run_cached, run_job
from drake_riskview.evaluation.tables import build_tables, write_tables
from drake_riskview.evaluation.variants import Variant
from drake_riskview.figures import eig_gain_distribution_figure
from drake_riskview.runfolder import heartbeat, open_run_folder, write_status
from drake_riskview.status import RunState

HEARTBEAT_PERIOD_S = 5.0  # wall-clock seconds between status.json updates while a sweep runs


@dataclass
class BenchmarkStatus:
    """status.json of a benchmark folder: how many jobs there are and have ended, the state
    (running, done, interrupted), the files written; pid, host and heartbeat as a run's."""

    spec: str
    out_dir: str
    jobs: int = 0
    done: int = 0
    failed: int = 0
    state: RunState = RunState.RUNNING
    reason: str = ""
    mode: str = "benchmark"
    started: float = field(default_factory=time.time)
    wall_time_s: float = 0.0
    files: list[str] = field(default_factory=list)
    pid: int | None = None
    host: str = ""
    heartbeat: float | None = None

    def as_json(self) -> dict:
        return {**asdict(self), "state": self.state.value}


def run_benchmark(spec: BenchmarkSpec, out_dir, *, seeds: int | None = None, quick: bool = False,
                  ray_address: str | None = None, ray_workers: int = 2, progress: bool = True,
                  job_fn=run_job) -> dict:
    """Run every job of `spec` (and its diagnosis, `spec.diagnosis`), write the tables into
    `out_dir`, return {records, diagnosis (its records; empty without one), tables, files}."""
    with open_run_folder(out_dir, archive=False) as folder:
        out, t0 = folder.path, time.perf_counter()
        jobs = make_jobs(spec, out, seeds=seeds, quick=quick)
        status = BenchmarkStatus(spec=spec.name, out_dir=str(out), jobs=len(jobs))
        write_status(out, status)

        def ended(rec: dict) -> None:
            status.done += 1
            status.failed += run_failed(rec)

        sweep = {"ray_address": ray_address, "ray_workers": ray_workers, "progress": progress, "on_record": ended}
        with heartbeat(out, status, HEARTBEAT_PERIOD_S):
            records = run_cached(jobs, CachedJob(job_fn, out / "cache"), job_fn=job_fn, **sweep)
            diagnosis = None
            if spec.diagnosis and not _interrupted(records):
                djobs = diagnosis_jobs(jobs, records, out, spec.seeds[:spec.diagnosis_seeds] or None)
                status.jobs += len(djobs)
                diagnosis = run_cached(djobs, CachedJob(diagnose, out / "cache"), job_fn=diagnose, **sweep)
        tables, files = _write_outputs(spec, jobs, records, out, quick=quick, t0=t0, diagnosis=diagnosis)
        interrupted = _interrupted(records + (diagnosis or []))
        status.state = RunState.INTERRUPTED if interrupted else RunState.DONE
        status.reason = interrupted[0].get("reason", "") if interrupted else ""
        status.wall_time_s, status.files = time.perf_counter() - t0, files
        write_status(out, status)
    return {"records": records, "diagnosis": diagnosis or [], "tables": tables, "files": files}


def _interrupted(records: list[dict]) -> list[dict]:
    return [r for r in records if r.get("status") == RunState.INTERRUPTED.value]


def _main_runs(records: list[dict], jobs) -> list[dict]:
    """The "ours" runs of the first preset (tables.md)."""
    return [r for r in records if r.get("variant", Variant.OURS.value) == Variant.OURS.value
            and r.get("preset", jobs[0].preset) == jobs[0].preset]


def _write_outputs(spec: BenchmarkSpec, jobs, records: list[dict], out: Path, *, quick: bool,
                   t0: float, diagnosis: list[dict] | None = None) -> tuple[dict, list[str]]:
    """tables.md, the CSVs and results.json of the main runs, then the ablation's files (with
    the `diagnosis` records, when there are); -> (the main runs' tables, the files written)."""
    main = _main_runs(records, jobs)
    title = f"{spec.name}{' (quick)' if quick else ''}"
    tables = build_tables(main)
    files = write_tables(tables, main, out, title=title, wall_time_s=time.perf_counter() - t0)
    radii = jobs[0].eval_cfg.corridor_radii
    files += write_ablation(records, out, title=title, wall_time_s=time.perf_counter() - t0, radii=radii,
                            diagnosis=diagnosis)
    return tables, files


def read_ablation_runs(results_dir) -> tuple[list[dict], dict]:
    """The run records of a shipped ablation (``<dir>/ablation_runs/*.json``) in the sweep's
    job order (the order of ``<dir>/ablation.json``'s cells), and that file's content."""
    results = Path(results_dir)
    records = [json.loads(p.read_text()) for p in sorted((results / "ablation_runs").glob("*.json"))]
    shipped = json.loads((results / "ablation.json").read_text())
    order = {(c["scene"], c["variant"], c["preset"]): i for i, c in enumerate(shipped["cells"])}
    records.sort(key=lambda r: order.get((r["scene"], r["variant"], r["preset"]), len(order)))
    return records, shipped


def write_ablation(records: list[dict], out_dir, *, title: str, wall_time_s: float | None,
                   radii=None, diagnosis: list[dict] | None = None) -> list[str]:
    """ablation.json, ablation_tables.md, claims.md and eig_gain.png into `out_dir` (atomic);
    `radii` the evaluation's corridor radii (None: those the records hold); `diagnosis` the
    diagnosis records (`write_summary`)."""
    out = Path(out_dir)
    write_summary(summarize(records, radii), out, title=title, wall_time_s=wall_time_s, diagnosis=diagnosis)
    eig_gain_distribution_figure(out / "eig_gain.png", eig_gains_by_scene(records))
    return ["ablation.json", "ablation_tables.md", "claims.md", "eig_gain.png"]


def write_summary(rows: list[dict], out_dir: Path, *, title: str, wall_time_s: float | None,
                  diagnosis: list[dict] | None = None) -> None:
    """ablation.json, ablation_tables.md and claims.md (the claims, then the declared choice of
    the shipped NBV when the summary holds its candidates, and whether it pays when it holds
    ours and nominal: `payoff.payoff_markdown`) of the summary `rows` (atomic); with
    `diagnosis` records also their summary (ablation.json's "diagnosis": cells and records,
    `diagnosis.summarize_diagnosis`) and tables (claims.md's last section)."""
    doc = {"title": title, "wall_time_s": wall_time_s, "ci_level": CI_LEVEL, "cells": rows}
    claims = claims_markdown(rows, title=title) + selection_markdown(rows) + payoff_markdown(rows)
    if diagnosis is not None:
        cells = summarize_diagnosis(diagnosis)
        doc["diagnosis"] = {"cells": cells, "records": diagnosis}
        claims += "\n" + diagnosis_markdown(cells)
    write_json(out_dir / "ablation.json", json_safe(doc))
    write_text(out_dir / "ablation_tables.md", markdown_tables(rows, title=title, wall_time_s=wall_time_s))
    write_text(out_dir / "claims.md", claims)
