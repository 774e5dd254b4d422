"""Evaluation of executed paths: length, AV@R safety on a map, true clearance, collisions, goal.

Plain numpy; the risk field (risk_field.py) and ground truth (groundtruth.py) come in as
callables so this module stays independent of how they are computed:

* ``alpha_fn(points [N, 2]) -> [N]`` metres: the AV@R risk field of a map at robot positions
  (ground mode: the min over the body heights), low = risky;
* ``clearance_fn(points [N, 2]) -> [N]`` metres: the true distance from the robot's body column
  at each position to the nearest scene surface.

Paths are resampled every ``step`` metres so that long straight segments are not judged by
their end points only.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from drake_riskview.errors import InputError

DEFAULT_STEP = 0.05  # metres between samples along a path (evaluation resolution)


def _check_path(path, name: str = "path") -> np.ndarray:
    path = np.asarray(path, dtype=float)
    if path.ndim != 2 or path.shape[1] not in (2, 3):
        raise InputError(f"{name} must be [K, 2] or [K, 3] metres, got shape {path.shape}")
    if not np.all(np.isfinite(path)):
        raise InputError(f"{name} contains non-finite values")
    return path


def path_length(path) -> float:
    """Length of a polyline [K, D] in metres (0 for fewer than two points)."""
    path = _check_path(path)
    if len(path) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


def resample_polyline(path, step: float = DEFAULT_STEP) -> np.ndarray:
    """Points along a polyline [K, D] no farther apart than `step` metres, including every
    vertex; [M, D]."""
    path = _check_path(path)
    if not step > 0:
        raise InputError(f"resampling step must be positive metres, got {step}")
    if len(path) < 2:
        return path.copy()
    out = [path[:1]]
    for a, b in zip(path[:-1], path[1:]):
        n = max(1, int(math.ceil(np.linalg.norm(b - a) / step)))
        t = np.arange(1, n + 1)[:, None] / n
        out.append(a + t * (b - a))
    return np.concatenate(out)


def dedupe_path(path, tol: float = 1e-6) -> np.ndarray:
    """Drop consecutive repeated points (a logged path holds many while the robot turns)."""
    path = _check_path(path)
    if len(path) < 2:
        return path
    keep = np.concatenate([[True], np.linalg.norm(np.diff(path, axis=0), axis=1) > tol])
    return path[keep]


def _stats(v: np.ndarray, prefix: str) -> dict:
    v = np.asarray(v, dtype=float)
    finite = v[np.isfinite(v)]
    if v.size == 0:
        return {f"{prefix}_min_m": None, f"{prefix}_mean_m": None}
    vmin = float(v.min())
    mean = float(finite.mean()) if finite.size else (math.inf if vmin > 0 else -math.inf)
    return {f"{prefix}_min_m": _json_float(vmin), f"{prefix}_mean_m": _json_float(mean)}


def _json_float(x: float):
    """JSON has no inf/NaN: map them to None (documented in the report)."""
    return float(x) if math.isfinite(x) else None


def evaluate_path(
    path,  # [K, 2] metres
    *,
    alpha_fn: Callable | None = None,
    clearance_fn: Callable | None = None,
    robot_radius: float,
    step: float = DEFAULT_STEP,
    prefix: str = "",
) -> dict:
    """Length, AV@R safety (mean / min of α along the path) and true clearance (min / mean,
    collisions = samples closer than the robot radius) of one path. Keys get `prefix`."""
    path = _check_path(path)[:, :2]
    pts = resample_polyline(path, step)
    out = {f"{prefix}path_length_m": path_length(path), f"{prefix}samples": int(len(pts))}
    if alpha_fn is not None:
        a = np.asarray(alpha_fn(pts), dtype=float)
        s = _stats(a, f"{prefix}safety_avar")
        out[f"{prefix}safety_avar_mean_m"] = s[f"{prefix}safety_avar_mean_m"]
        out[f"{prefix}safety_avar_min_m"] = s[f"{prefix}safety_avar_min_m"]
    if clearance_fn is not None:
        c = np.asarray(clearance_fn(pts), dtype=float)
        out[f"{prefix}min_clearance_m"] = _json_float(float(c.min())) if c.size else None
        out[f"{prefix}mean_clearance_m"] = _json_float(float(c.mean())) if c.size else None
        hits = c < robot_radius
        out[f"{prefix}collisions"] = int(_count_runs(hits))
        out[f"{prefix}collision_samples"] = int(hits.sum())
    return out


def _count_runs(mask: np.ndarray) -> int:
    """Number of maximal runs of True (separate contacts along the path)."""
    mask = np.asarray(mask, dtype=bool)
    if mask.size == 0:
        return 0
    return int(mask[0]) + int(np.count_nonzero(mask[1:] & ~mask[:-1]))


def goal_reached(path, goal, tolerance: float) -> bool:
    """Whether the path ends within `tolerance` metres of `goal` (x, y)."""
    path = _check_path(path)
    if len(path) == 0:
        return False
    return bool(np.linalg.norm(path[-1, :2] - np.asarray(goal, dtype=float)[:2]) <= tolerance)


def compare_paths(
    executed,  # [K, 2] metres
    shortest,  # [L, 2] metres, or None when no ground-truth path exists
    *,
    goal,
    goal_tolerance: float,
    robot_radius: float,
    alpha_fn: Callable | None = None,
    clearance_fn: Callable | None = None,
    step: float = DEFAULT_STEP,
) -> dict:
    """The main job's metrics: the executed path and the ground-truth shortest path, both
    measured on the same final map (`alpha_fn`) and the same ground truth (`clearance_fn`)."""
    executed = dedupe_path(executed)
    m = evaluate_path(executed, alpha_fn=alpha_fn, clearance_fn=clearance_fn,
                      robot_radius=robot_radius, step=step)
    m["goal_reached"] = goal_reached(executed, goal, goal_tolerance)
    if shortest is not None and len(shortest) > 0:
        s = evaluate_path(shortest, alpha_fn=alpha_fn, clearance_fn=clearance_fn,
                          robot_radius=robot_radius, step=step, prefix="shortest_")
        m.update(s)
        if m["shortest_path_length_m"] > 0:
            m["path_length_ratio"] = m["path_length_m"] / m["shortest_path_length_m"]
        a, b = m.get("safety_avar_mean_m"), m.get("shortest_safety_avar_mean_m")
        if a is not None and b is not None and b > 0:
            m["safety_ratio"] = a / b
    else:
        m["shortest_path_length_m"] = None
        m["shortest_safety_avar_mean_m"] = None
    return m
