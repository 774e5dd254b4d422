"""The benchmark's cache of finished runs: a job whose record is stored under its key is not
run again, so a sweep run again into the same folder resumes it.

A cache file holds the record with what it was made from: the job's key (`job_key`: the
scenario as run, the evaluation settings, ...), the code it was made by (`code_version`: the
package version and a digest of its source) and a checksum of the record's content. A file that
does not verify (unreadable, not a cache entry, another key, other code, an edited record) is
not trusted: the job runs again, with a warning naming the file and why.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import logging
from pathlib import Path

from drake_riskview import __version__
from drake_riskview.atomic import json_safe, write_json
from drake_riskview.config import PACKAGE_ROOT
from drake_riskview.evaluation.records import finished
from drake_riskview.evaluation.spec import Job

log = logging.getLogger("drake_riskview")

CACHE_FORMAT = 1  # the layout of a cache file; a file of another format is run again


def job_key(job: Job) -> str:
    """Hash of everything that decides a job's result: scene, variant, preset, seed, the
    scenario as run, the evaluation settings, the wall-time budget and, when it reads any, the
    digest of its other inputs (`Job.inputs`)."""
    fields = {"scene": job.scene, "variant": job.variant, "preset": job.preset, "seed": job.seed,
              "scenario": job.scenario_yaml, "eval": dataclasses.asdict(job.eval_cfg),
              "max_wall_time": job.max_wall_time}
    if job.inputs:
        fields["inputs"] = job.inputs
    blob = json.dumps(json_safe(fields), sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """The package version and a digest of its Python source (models/ excluded): a record made
    by other code is not reused."""
    h = hashlib.sha256()
    for p in sorted(PACKAGE_ROOT.rglob("*.py")):
        if "models" not in p.relative_to(PACKAGE_ROOT).parts:
            h.update(str(p.relative_to(PACKAGE_ROOT)).encode() + b"\0" + p.read_bytes())
    return f"{__version__}+{h.hexdigest()[:12]}"


def checksum(record: dict) -> str:
    """sha256 of the record's canonical JSON."""
    return hashlib.sha256(json.dumps(json_safe(record), sort_keys=True).encode()).hexdigest()


def cache_path(cache_dir, job: Job) -> Path:
    return Path(cache_dir) / f"{job.scene}_{job.variant}_{job.preset}_s{job.seed}_{job_key(job)}.json"


def cache_entry(job: Job, record: dict) -> dict:
    """What a cache file holds for `record` of `job`."""
    return {"format": CACHE_FORMAT, "key": job_key(job), "code_version": code_version(),
            "checksum": checksum(record), "record": record}


def verified_record(entry, job: Job) -> tuple[dict | None, str]:
    """(the record of a cache file's content `entry`, "") when it verifies for `job`, else
    (None, why not)."""
    if not isinstance(entry, dict) or entry.get("format") != CACHE_FORMAT:
        return None, "it is not a cache entry of this version"
    if entry.get("key") != job_key(job):
        return None, "it was made for another job"
    if entry.get("code_version") != code_version():
        return None, f"it was made by other code ({entry.get('code_version')}, now {code_version()})"
    rec = entry.get("record")
    if not isinstance(rec, dict) or entry.get("checksum") != checksum(rec):
        return None, "its record does not match its checksum (edited or damaged)"
    if not finished(rec):
        return None, "its record is not a finished run"
    return rec, ""


class CachedJob:
    """job_fn wrapper (picklable): a job whose verified record is in `cache_dir` under its key
    is not run again; a finished run's record is stored there. Serial sweeps call it per job;
    Ray sweeps read (`get`) and write (`put`) the cache on the driver only, so it never lands on
    a node."""

    def __init__(self, job_fn, cache_dir):
        self.job_fn, self.cache_dir = job_fn, str(cache_dir)

    def get(self, job: Job) -> dict | None:
        path = cache_path(self.cache_dir, job)
        if not path.is_file():
            return None
        try:
            entry = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            rec, why = None, f"it cannot be read ({type(e).__name__}: {e})"
        else:
            rec, why = verified_record(entry, job)
        if rec is None:
            log.warning("cache record %s is not used: %s; running the job again", path, why)
        return rec

    def put(self, job: Job, rec: dict) -> None:
        if finished(rec):
            write_json(cache_path(self.cache_dir, job), json_safe(cache_entry(job, rec)))

    def __call__(self, job: Job) -> dict:
        rec = self.get(job)
        if rec is None:
            rec = self.job_fn(job)
            self.put(job, rec)
        return rec
