"""Shared helpers for the benchmark scripts: argument parsing, timing, atomic JSON output."""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

from drake_riskview.atomic import write_json


def parse_args(description: str) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--out", required=True, help="JSON file to write")
    ap.add_argument("--quick", action="store_true", help="smaller sizes, for a smoke run")
    return ap.parse_args()


def best_time(fn, repeats: int = 3, clock=time.perf_counter) -> float:
    """Best of `repeats` calls of fn(), seconds (best-of is robust to a noisy machine).

    `clock` is the timer: wall time by default; `time.process_time` gives process CPU time (all
    threads), less sensitive to other jobs on a shared machine (up to T × wall with T threads).
    """
    best = float("inf")
    for _ in range(repeats):
        t0 = clock()
        fn()
        best = min(best, clock() - t0)
    return best


def best_cpu_time(fn, repeats: int = 3) -> float:
    """Best process CPU time of `repeats` calls of fn(), seconds (see `best_time`)."""
    return best_time(fn, repeats, clock=time.process_time)


def write_results(path: str, results: dict) -> None:
    """Write results with machine info to `path` atomically (temp file, then rename)."""
    results = dict(results)
    results["_machine"] = {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    write_json(path, results, sort_keys=True)
    print(json.dumps(results, indent=2, sort_keys=True))
