"""The record of one benchmark job and the readers of what a run leaves behind.

A record is a JSON object: ``scene``, ``seed``, ``variant``, ``preset``, ``out_dir``,
``status`` (a `RunState` value), ``reason``, ``error``, ``metrics`` (the run's metrics.json),
``eval`` (evaluate.evaluate_run), ``wall_time_s`` and ``sensing`` (the scenario's sensing
profile); a failed one may add ``traceback``.
`run_failed` / `finished` say whether a record is a failure and whether it may be reused, and
`classify_run` how its run ended against the ground truth. `read_nbv_csv` is the one reader of
a run's nbv.csv (report.save_nbv_csv writes it).
"""

from __future__ import annotations

import enum
import traceback
from pathlib import Path

from drake_riskview.errors import InputError
from drake_riskview.interrupts import describe, interrupt_in
from drake_riskview.report import NBV_CSV_HEADER
from drake_riskview.status import RunState


def new_record(job, **fields) -> dict:
    """The record of `job` (a spec.Job) before it ran: state failed until the run says otherwise."""
    return {"scene": job.scene, "seed": job.seed, "variant": job.variant, "preset": job.preset,
            "out_dir": job.out_dir, "status": RunState.FAILED.value, "reason": "", "error": job.error,
            "metrics": {}, "eval": {}, **fields}


def failed_record(job, reason: str, e: BaseException) -> dict:
    """The record of a job that raised (or whose worker died) with `e`."""
    return new_record(job, reason=reason, error=f"{type(e).__name__}: {e}")


def interrupted_record(job, reason: str) -> dict:
    """The record of the first job a sweep did not run because it was interrupted."""
    return new_record(job, status=RunState.INTERRUPTED.value, reason=reason, error=None)


def record_exception(record: dict, e: BaseException) -> None:
    """Put what ended a job by raising `e` into its record: an interrupt (also one handed back
    wrapped) as state interrupted, an error with its traceback; anything else is raised again."""
    stop = interrupt_in(e)
    if stop is None and not isinstance(e, Exception):
        raise e
    if stop is not None:
        record["status"], record["reason"] = RunState.INTERRUPTED.value, describe(stop)
    else:
        record["error"], record["traceback"] = f"{type(e).__name__}: {e}", traceback.format_exc()


def run_failed(record: dict) -> bool:
    """Whether a job's record is a failure (a failed stage, an error or an unwritten file)."""
    return record.get("status") == RunState.FAILED.value or bool(record.get("error"))


def finished(record: dict) -> bool:
    """Whether a run's record may be reused: it ran to an end (not interrupted, not failed)."""
    return record.get("status") != RunState.INTERRUPTED.value and not run_failed(record)


def goal_reached(record: dict) -> bool:
    """The loop's own verdict: it stopped at its goal (status goal_reached). Under drifting
    odometry that is by its estimate; metrics.json's ``goal_reached`` is the true end's."""
    return record.get("status") == RunState.GOAL_REACHED.value


class Outcome(str, enum.Enum):
    """How a run ended, against the ground truth (`classify_run`)."""

    GOAL_REACHED = "goal_reached"
    CORRECT_REFUSAL = "correct_refusal"  # not reached, and no safe ground-truth path exists
    FALSE_UNREACHABLE = "false_unreachable"  # stopped unreachable although a safe path exists
    MISSED = "missed"  # not reached for another reason (budget, failure) although a safe path exists
    UNKNOWN = "unknown"  # not reached, and the ground truth could not be evaluated


def classify_run(status: str, gt_safe_path: bool | None) -> Outcome:
    """The `Outcome` of a run that ended with `status` (a `RunState` value)."""
    if status == RunState.GOAL_REACHED.value:
        return Outcome.GOAL_REACHED
    if gt_safe_path is None:
        return Outcome.UNKNOWN
    if not gt_safe_path:
        return Outcome.CORRECT_REFUSAL
    return Outcome.FALSE_UNREACHABLE if status == RunState.UNREACHABLE.value else Outcome.MISSED


NBV_CSV_COLUMNS = tuple(NBV_CSV_HEADER.split(","))


def read_nbv_csv(path) -> list[dict[str, float]]:
    """The rows of a run's nbv.csv, one dict per NBV decision (`NBV_CSV_COLUMNS` -> float)."""
    lines = Path(path).read_text().strip().splitlines()
    head = lines[0].split(",") if lines else []
    if tuple(head) != NBV_CSV_COLUMNS:
        raise InputError(f"{path} is not an nbv.csv: its header is {head}, expected {list(NBV_CSV_COLUMNS)}")
    return [dict(zip(head, (float(v) for v in ln.split(",")))) for ln in lines[1:] if ln]
