"""Running a benchmark's jobs: one job (`run_job`: the closed loop, then its evaluation), a
serial sweep in this process, or a sweep of Ray tasks, with the cache of finished runs.

Each job runs Algorithm 1 with `run.run_scenario` into its folder (torch with
``eval.torch_threads`` threads, so a job gives the same numbers in-process and on a Ray worker)
and is evaluated there (evaluate.evaluate_run, eval.json). A failing job is recorded (status,
error) and the sweep goes on; an interrupt (SIGINT, SIGTERM) ends the sweep: the run or its
evaluation is recorded as interrupted (never cached, never counted as finished) and the tables
cover the jobs before it. `run_jobs_ray` runs jobs as Ray tasks (``address`` "local" for a
local cluster of ``workers`` CPUs, or a cluster's address); each works in a scratch folder on
its node and sends its files back to the driver's --out.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import tempfile
import time
import traceback
from pathlib import Path

import torch

from drake_riskview.atomic import json_safe, write_bytes, write_json
from drake_riskview.config import PACKAGE_ROOT, Scenario
from drake_riskview.console import ProgressBar
from drake_riskview.cores import default_cores, risk_grid
from drake_riskview.errors import ConfigError
from drake_riskview.evaluation.cache import CachedJob
from drake_riskview.evaluation.evaluate import evaluate_run
from drake_riskview.evaluation.records import (
    failed_record,
    interrupted_record,
    new_record,
    record_exception,
    run_failed,
)
from drake_riskview.evaluation.spec import Job, job_scenario
from drake_riskview.evaluation.variants import as_variant, variant_cores
from drake_riskview.interrupts import describe, interrupt_in, raise_if_interrupt
from drake_riskview.robot import X_BC_from_config, pinhole_from_config
from drake_riskview.run import run_scenario
from drake_riskview.runfolder import ExitCode
from drake_riskview.scenes import scene_geometry
from drake_riskview.status import RunState

# Environment variables every Ray worker gets from the driver (default when the driver has none):
# package:// downloads stay off, matplotlib stays headless.
RAY_ENV_DEFAULTS = {"DRAKE_ALLOW_NETWORK": "none", "MPLBACKEND": "Agg"}


def run_job(job: Job) -> dict:
    """Run one job (closed loop + evaluation) and return its record (records.py); never raises:
    an interrupt (also one handed back wrapped) gives an interrupted record, which ends a sweep."""
    t0 = time.perf_counter()
    rec = new_record(job)
    if job.error:
        rec["reason"] = "scenario could not be built"
        return rec
    torch.set_num_threads(max(1, int(job.eval_cfg.torch_threads)))
    torch.manual_seed(job.seed)
    try:
        scenario = job_scenario(job)
        rec["sensing"] = scenario.sensing.profile
        stash = {}
        geometry = _scene_geometry_or_none(scenario)
        cores = None if geometry is None else _stashing_cores(scenario, geometry, stash, job)
        m = run_scenario(scenario, job.out_dir, progress=False, cores=cores, geometry=geometry,
                         max_wall_time=job.max_wall_time)
        _record_run(rec, m)
        if rec["status"] != RunState.INTERRUPTED.value:
            _evaluate(rec, job, scenario, stash, geometry)
    except BaseException as e:
        record_exception(rec, e)
    rec["wall_time_s"] = time.perf_counter() - t0
    return json_safe(rec)


def _record_run(rec: dict, m: dict) -> None:
    """The run's metrics and how it ended, into its record."""
    rec["metrics"] = json_safe(m)
    rec["status"], rec["reason"] = m.get("status", "unknown"), m.get("reason", "")
    if rec["status"] == RunState.FAILED.value:
        rec["error"] = rec["reason"]
    elif m.get("write_failures"):
        rec["error"] = "; ".join(m["write_failures"])


def _evaluate(rec: dict, job: Job, scenario: Scenario, stash: dict, geometry) -> None:
    """evaluate_run into the record and eval.json; a failure is recorded as the evaluation's
    error, an interrupt (also one handed back wrapped) makes the record interrupted."""
    try:
        rec["eval"] = evaluate_run(scenario, job.out_dir, job.eval_cfg, seed=job.seed,
                                   mapper=stash.get("core"), observed=stash.get("observed"),
                                   geometry=geometry)
    except BaseException as e:
        stop = interrupt_in(e)
        if stop is None and not isinstance(e, Exception):
            raise
        if stop is not None:
            ended = rec["status"]
            rec["status"] = RunState.INTERRUPTED.value
            rec["reason"] = f"{describe(stop)} while evaluating a run that ended {ended}"
            rec["eval"] = {"error": rec["reason"]}
            return
        rec["eval"] = {"error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc()}
    write_json(Path(job.out_dir) / "eval.json", json_safe(rec["eval"]))


def _scene_geometry_or_none(scenario: Scenario):
    """The scene's geometry, parsed once per job; None when it fails (run_scenario then parses
    again and reports the failure itself)."""
    try:
        return scene_geometry(scenario)
    except Exception as e:
        raise_if_interrupt(e)
        return None


def _stashing_cores(scenario: Scenario, geometry, stash: dict, job: Job):
    """default_cores with the NBV rule of the job's variant (variants.variant_cores), whose
    mapping core is kept in `stash` (the final map keeps its Fisher prior in memory, which
    map.ply does not store)."""
    camera, X_BC = pinhole_from_config(scenario.camera), X_BC_from_config(scenario.camera)
    cores = default_cores(scenario, geometry.bounds_min, geometry.bounds_max, camera=camera, X_BC=X_BC)
    grid2 = risk_grid(scenario, geometry.bounds_min, geometry.bounds_max).project_2d()
    cores = variant_cores(cores, scenario, as_variant(job.variant), job.seed, camera=camera,
                          X_BC=X_BC, grid2=grid2)
    make = cores.make_mapping_core

    def make_and_keep():
        core, observed = make()
        stash["core"], stash["observed"] = core, observed
        return core, observed

    return dataclasses.replace(cores, make_mapping_core=make_and_keep)


def run_jobs_serial(jobs: list[Job], *, job_fn=run_job, progress: bool = True,
                    on_record=None) -> list[dict]:
    """Run jobs one after another in this process (records in job order; on_record(record) as
    each ends); an interrupted record ends the sweep."""
    bar = ProgressBar(len(jobs), desc="benchmark", unit="run", enabled=progress)
    out = []
    for i, job in enumerate(jobs):
        bar.advance_to(i, f"{job.scene} s{job.seed}")
        out.append(_safe(job_fn, job))
        if on_record is not None:
            on_record(out[-1])
        if out[-1].get("status") == RunState.INTERRUPTED.value:
            break
    bar.advance_to(len(out))
    bar.close()
    return out


def _safe(job_fn, job: Job) -> dict:
    try:
        return job_fn(job)
    except Exception as e:  # job_fn should not raise; a custom one might
        raise_if_interrupt(e)
        return failed_record(job, "job raised", e)


def ray_runtime_env(*, ship_package: bool = True) -> dict:
    """The Ray `runtime_env` of a sweep: the driver's `RAY_ENV_DEFAULTS` variables and, with
    `ship_package`, this drake_riskview package (code and models/) uploaded to every node, so
    no node needs a checkout at the driver's path. The dependencies (drake, torch, ...) must be
    installed on every node; ``ship_package=False`` uses the nodes' installed drake_riskview."""
    env = {"env_vars": {k: os.environ.get(k, v) for k, v in RAY_ENV_DEFAULTS.items()}}
    if ship_package:
        env["py_modules"] = [str(PACKAGE_ROOT)]
        env["excludes"] = ["__pycache__", "*.pyc"]
    return env


def run_job_on_worker(job_fn, job: Job) -> tuple[dict, dict[str, bytes]]:
    """A Ray task: run `job` in a scratch folder of the worker's node and return (record, the
    run folder's files {relative path: bytes}); the driver writes them under its own --out, so
    results never depend on a worker's working directory or file system."""
    scratch = Path(tempfile.mkdtemp(prefix=f"riskview_{job.scene}_s{job.seed}_"))
    try:
        rec = _safe(job_fn, dataclasses.replace(job, out_dir=str(scratch)))
        files = {str(p.relative_to(scratch)): p.read_bytes() for p in sorted(scratch.rglob("*")) if p.is_file()}
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    rec["out_dir"] = job.out_dir
    return rec, files


def write_job_files(out_dir: str, files: dict[str, bytes]) -> None:
    """A worker's run folder, written atomically file by file under the driver's `out_dir`."""
    for rel, data in files.items():
        write_bytes(Path(out_dir) / rel, data)


def _ray():
    try:
        import ray
    except ImportError:
        raise ConfigError("--ray needs the 'ray' package: pip install 'drake_riskview[ray]'") from None
    return ray


def _ray_init(ray, address: str, workers: int) -> None:
    """ray.init for "local" (a local cluster of `workers` CPUs) or a cluster address, with the
    sweep's runtime_env."""
    env = ray_runtime_env()
    if address == "local":
        ray.init(num_cpus=int(workers), include_dashboard=False, log_to_driver=False,
                 configure_logging=False, runtime_env=env)
    else:
        ray.init(address=address, log_to_driver=False, runtime_env=env)


def run_jobs_ray(jobs: list[Job], address: str, *, workers: int = 2, job_fn=run_job,
                 progress: bool = True, on_result=None) -> list[dict]:
    """Run each job as a Ray task (1 CPU each, `run_job_on_worker`). ``address`` "local" starts
    a local cluster with `workers` CPUs (shut down afterwards); anything else is passed to
    ``ray.init(address=...)``. Records come back in job order; run folders are written under
    each job's (driver-side) out_dir as results arrive, and on_result(job, record) is called
    then (the benchmark's cache: an interrupted sweep keeps every finished run)."""
    ray = _ray()
    started = not ray.is_initialized()
    if started:
        _ray_init(ray, address, workers)
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(run_job_on_worker)
        refs = [task.remote(job_fn, j) for j in jobs]
        index = {ref: i for i, ref in enumerate(refs)}
        out: list = [None] * len(jobs)
        bar = ProgressBar(len(jobs), desc="benchmark", unit="run", enabled=progress)
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                i = index[ref]
                out[i] = _ray_result(ray, ref, jobs[i])
                if on_result is not None:
                    on_result(jobs[i], out[i])
            bar.advance_to(sum(r is not None for r in out))
        bar.close()
        return out
    finally:
        if started:
            ray.shutdown()


def _ray_result(ray, ref, job: Job) -> dict:
    """The record of a finished task, its files written under the job's out_dir; a failed
    record when the worker died."""
    try:
        rec, files = ray.get(ref)
    except Exception as e:  # a worker died
        raise_if_interrupt(e)
        return failed_record(job, "ray task failed", e)
    write_job_files(job.out_dir, files)
    return rec


def run_cached(jobs: list[Job], cache: CachedJob, *, ray_address: str | None, ray_workers: int,
               job_fn, progress: bool, on_record=None) -> list[dict]:
    """The records of `jobs`, cached ones from `cache`, the others run serially or as Ray tasks
    (each cached as it arrives; on_record(record) for each run that ends)."""
    if not ray_address:
        return run_jobs_serial(jobs, job_fn=cache, progress=progress, on_record=on_record)
    return _run_cached_ray(jobs, cache, ray_address, ray_workers, job_fn, progress, on_record)


def _run_cached_ray(jobs: list[Job], cache: CachedJob, address: str, workers: int, job_fn,
                    progress: bool, on_record=None) -> list[dict]:
    """Ray sweep with the cache. An interrupt (SIGINT, SIGTERM) ends it like a serial one: the
    records so far (in job order), then one interrupted record for the first job not run."""
    records = {i: r for i, j in enumerate(jobs) if (r := cache.get(j)) is not None}
    for rec in records.values() if on_record is not None else ():
        on_record(rec)
    todo = [i for i in range(len(jobs)) if i not in records]
    index_of = {id(jobs[i]): i for i in todo}

    def arrived(job, rec):
        cache.put(job, rec)
        records[index_of[id(job)]] = rec
        if on_record is not None:
            on_record(rec)

    try:
        if todo:
            run_jobs_ray([jobs[i] for i in todo], address, workers=workers, job_fn=job_fn,
                         progress=progress, on_result=arrived)
    except BaseException as e:
        stop = interrupt_in(e)
        if stop is None:
            raise
        done = [records[i] for i in sorted(records)]
        missing = [i for i in range(len(jobs)) if i not in records]
        return done + ([interrupted_record(jobs[missing[0]], describe(stop))] if missing else [])
    return [records[i] for i in range(len(jobs))]


def benchmark_exit_code(records: list[dict]) -> int:
    """The command line's exit code of a sweep (runfolder.ExitCode): interrupted (130) when a
    run was interrupted, a failed stage (3) when any run failed or could not write its files,
    else 0 (runs that did not reach the goal are results, listed in the failures table)."""
    if any(r.get("status") == RunState.INTERRUPTED.value for r in records):
        return ExitCode.INTERRUPTED
    if any(run_failed(r) for r in records):
        return ExitCode.STAGE_FAILED
    return ExitCode.OK
