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
from collections.abc import Callable

import numpy as np
from scipy.spatial import cKDTree

from drake_riskview.avar import quat_to_rotmat_np
from drake_riskview.errors import InputError
from drake_riskview.metrics_image import image_metrics
from drake_riskview.paths import (
    DEFAULT_STEP,
    check_path,
    dedupe_path,
    path_length,
    point_polyline_distance,
    resample_polyline,
)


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
    path = check_path(path)[:, :2]
    pts = resample_polyline(path, step)
    out = {f"{prefix}path_length_m": path_length(path), f"{prefix}samples": len(pts)}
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


def goal_distance(path, goal) -> float | None:
    """Metres in x-y from the end of the path to `goal` (x, y); None for an empty path."""
    path = check_path(path)
    if len(path) == 0:
        return None
    return float(np.linalg.norm(path[-1, :2] - np.asarray(goal, dtype=float)[:2]))


def goal_reached(path, goal, tolerance: float) -> bool:
    """Whether the path ends within `tolerance` metres of `goal` (x, y)."""
    d = goal_distance(path, goal)
    return d is not None and d <= tolerance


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
    m["goal_distance_m"] = goal_distance(executed, goal)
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


# ================================================================================================
# Benchmark metrics (evaluation/): 1σ-ellipsoid collision audit, held-out views in
# corridors around a path, reconstruction quality of those views, EIG gains.
# ================================================================================================
def _covariance_eig(scales, quats) -> tuple[np.ndarray, np.ndarray]:
    """(R [N, 3, 3], λ [N, 3]): Σ_i = R_i diag(λ_i) R_iᵀ of splats with per-axis std `scales`
    [N, 1|3] metres (isotropic when [N, 1]) and rotations `quats` [N, 4] (w, x, y, z) or None."""
    s = np.asarray(scales, dtype=float)
    if s.ndim != 2 or s.shape[1] not in (1, 3):
        raise InputError(f"scales must be [N, 1] or [N, 3] metres, got shape {s.shape}")
    n = len(s)
    lam = np.broadcast_to(s**2, (n, 3)).copy()
    if quats is None or s.shape[1] == 1:
        return np.broadcast_to(np.eye(3), (n, 3, 3)).copy(), lam
    q = np.asarray(quats, dtype=float)
    if q.shape != (n, 4):
        raise InputError(f"quats must be [N, 4] (w, x, y, z) like scales, got shape {q.shape}")
    R = quat_to_rotmat_np(q)  # columns = principal axes
    return R, lam


def _box_qp_min(A, b, c) -> np.ndarray:
    """min over u ∈ [0, 1]² of uᵀAu + 2bᵀu + c for convex quadratics, vectorised:
    A [P, 2, 2] PSD, b [P, 2], c [P] -> [P]. The interior stationary point when it lies in the
    box, else the best of the four edges (each a clamped 1-D minimisation) and the corners."""
    def q(u):  # u [P, 2]
        return np.einsum("pi,pij,pj->p", u, A, u) + 2 * np.einsum("pi,pi->p", b, u) + c

    best = np.full(len(c), np.inf)
    det = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0]
    scale = np.maximum(A[:, 0, 0] * A[:, 1, 1], 1e-300)
    ok = det > 1e-12 * scale
    if ok.any():
        inv = np.zeros_like(A)
        inv[ok, 0, 0], inv[ok, 1, 1] = A[ok, 1, 1], A[ok, 0, 0]
        inv[ok, 0, 1], inv[ok, 1, 0] = -A[ok, 0, 1], -A[ok, 1, 0]
        inv[ok] /= det[ok, None, None]
        u = -np.einsum("pij,pj->pi", inv, b)
        inside = ok & np.all((u >= 0) & (u <= 1), axis=1)
        best = np.where(inside, q(np.where(inside[:, None], u, 0.0)), best)
    for fixed in (0, 1):  # edges u[fixed] ∈ {0, 1}, free coordinate o
        o = 1 - fixed
        for val in (0.0, 1.0):
            a_oo = A[:, o, o]
            lin = b[:, o] + A[:, o, fixed] * val
            t = np.clip(np.where(a_oo > 0, -lin / np.where(a_oo > 0, a_oo, 1.0), 0.0), 0.0, 1.0)
            for tt in (t, np.zeros_like(t), np.ones_like(t)):
                u = np.empty((len(c), 2))
                u[:, fixed], u[:, o] = val, tt
                best = np.minimum(best, q(u))
    return best


def ellipsoid_separation(c0, J, means, R, lam, robot_radius: float,
                         iterations: int = 60) -> np.ndarray:
    """max over s ∈ (0, 1) of min over u ∈ [0, 1]² of F(u, s) for P (shape, splat) pairs:

    F(u, s) = d(u)ᵀ [Σ/(1−s) + (r²/s) I]⁻¹ d(u), d(u) = c0 + J u − μ.

    The robot occupies the set S = {c0 + J u : u ∈ [0, 1]²} (a segment or a parallelogram)
    inflated by a ball of radius r; a point x lies in the 1σ ellipsoid E of (μ, Σ) inflated by
    r iff max_s F(x, s) <= 1 (the ellipsoid–ellipsoid intersection test of Gilitschenski &
    Hanebeck, as used by Splat-Nav, with the ball as the second ellipsoid). F is convex in u and
    concave in s, so min_u max_s = max_s min_u (Sion): the inner minimum is a 2-D box QP in
    closed form and the outer maximum of a concave function is found by golden-section search.
    Result <= 1 ⟺ S intersects E ⊕ B_r (collision).

    c0 [P, 3], J [P, 3, 2] metres; means [P, 3]; R [P, 3, 3], lam [P, 3] (Σ = R diag(λ) Rᵀ).
    """
    r2 = float(robot_radius) ** 2
    e = np.einsum("pki,pk->pi", R, np.asarray(c0, float) - means)  # Rᵀ (c0 − μ)  [P, 3]
    G = np.einsum("pki,pkj->pij", R, J)  # Rᵀ J  [P, 3, 2]

    def g(s):  # s [P] in (0, 1)
        w = (s * (1 - s))[:, None] / (s[:, None] * lam + (1 - s)[:, None] * r2 + 1e-300)
        A = np.einsum("pki,pk,pkj->pij", G, w, G)
        b = np.einsum("pki,pk,pk->pi", G, w, e)
        c = np.einsum("pk,pk,pk->p", e, w, e)
        return _box_qp_min(A, b, c)

    P = len(e)
    lo, hi = np.full(P, 1e-9), np.full(P, 1 - 1e-9)
    phi = (math.sqrt(5.0) - 1) / 2
    x1, x2 = hi - phi * (hi - lo), lo + phi * (hi - lo)
    f1, f2 = g(x1), g(x2)
    best = np.maximum(f1, f2)
    for _ in range(iterations):
        right = f1 < f2  # the maximum lies in [x1, hi]: drop [lo, x1]; else drop [x2, hi]
        lo = np.where(right, x1, lo)
        hi = np.where(right, hi, x2)
        keep_x, keep_f = np.where(right, x2, x1), np.where(right, f2, f1)  # the surviving probe
        new = np.where(right, lo + phi * (hi - lo), hi - phi * (hi - lo))
        fn = g(new)
        x1, f1 = np.where(right, keep_x, new), np.where(right, keep_f, fn)
        x2, f2 = np.where(right, new, keep_x), np.where(right, fn, keep_f)
        best = np.maximum(best, fn)
    return best


AUDIT_CHUNK = 20000  # (segment, splat) pairs per ellipsoid_separation call (bounds memory)


def _audit_candidates(p3: np.ndarray, means: np.ndarray, reach: np.ndarray, body_z) -> tuple:
    """Broad phase of the audit: the (segment, splat) pairs whose bounding sphere (radius
    reach [N] metres) comes within reach of the swept set, as (segment [P], splat [P]) index
    arrays. p3 [K, 3] path vertices (ground: at body_z[0], distances in x-y plus the vertical
    gap to the body's z-range body_z; aerial, body_z None: 3-D distances to the segment)."""
    dims = 3 if body_z is None else 2
    a, b = p3[:-1], p3[1:]
    mid = 0.5 * (a[:, :dims] + b[:, :dims])
    half = 0.5 * np.linalg.norm(b[:, :dims] - a[:, :dims], axis=1)
    cand = cKDTree(means[:, :dims]).query_ball_point(mid, half + reach.max())
    seg_idx, spl_idx = [np.zeros(0, int)], [np.zeros(0, int)]
    for k, c in enumerate(cand):
        if not c:
            continue
        c = np.asarray(c)
        m = means[c]
        d = b[k] - a[k]
        L2 = float(d[:dims] @ d[:dims])
        t = np.clip(((m[:, :dims] - a[k, :dims]) @ d[:dims]) / L2, 0, 1) if L2 > 0 else np.zeros(len(c))
        q = a[k, :dims] + t[:, None] * d[:dims]
        dist2 = np.sum((m[:, :dims] - q) ** 2, axis=1)
        if body_z is not None:  # the rectangle = segment (x-y) × [z0, z1]: distances add in quadrature
            dz = np.maximum(0.0, np.maximum(body_z[0] - m[:, 2], m[:, 2] - body_z[1]))
            dist2 = dist2 + dz**2
        keep = dist2 <= reach[c] ** 2
        seg_idx.append(np.full(int(keep.sum()), k))
        spl_idx.append(c[keep])
    return np.concatenate(seg_idx).astype(int), np.concatenate(spl_idx).astype(int)


def audit_path_ellipsoids(
    path,  # [K, 2] metres (ground: body column [z_min, z_max]) or [K, 3] (aerial: a point robot)
    means,  # [N, 3] metres, world frame
    scales,  # [N, 1|3] metres, per-axis std (activated)
    *,
    robot_radius: float,
    quats=None,  # [N, 4] (w, x, y, z) or None
    body_z: tuple[float, float] | None = None,  # metres, the body's vertical extent (ground mode)
    iterations: int = 60,
) -> dict:
    """Independent collision audit of a path against a splat map with Splat-Nav's 1σ test.

    Segment k of the path collides when the robot's swept set meets some splat's 1σ ellipsoid
    {x : (x − μ)ᵀ Σ⁻¹ (x − μ) <= 1} inflated by the robot radius r. The swept set is the path
    segment itself (aerial, [K, 3]) or, for a ground robot ([K, 2] with `body_z`), the vertical
    rectangle {(p(t), z) : t ∈ [0, 1], z ∈ body_z} (the body axis swept along the segment), so
    the robot is a capsule of radius r around its axis. Splats should already be filtered
    (opacity, floor) by the caller. Exact up to the golden-section tolerance in s
    (`ellipsoid_separation`). Returns collisions (separate contacts = runs of colliding segments),
    colliding_segments, segments, colliding_splats, min_separation (<= 1 means contact),
    segment_collides [K−1] bool.
    """
    path = check_path(path)
    means = np.asarray(means, dtype=float).reshape(-1, 3)
    scales = np.asarray(scales, float)
    scales = scales.reshape(len(means), -1) if scales.size else np.zeros((0, 1))
    R_all, lam_all = _covariance_eig(scales, quats)
    ground = path.shape[1] == 2
    if ground and body_z is None:
        raise InputError("audit of a 2-D (ground) path needs body_z = (z_min, z_max) metres")
    if ground:
        z0, z1 = float(body_z[0]), float(body_z[1])
        p3 = np.column_stack([path, np.full(len(path), z0)])
    else:
        p3 = path
    nseg = max(len(path) - 1, 0)
    hit = np.zeros(nseg, dtype=bool)
    out = {"segments": nseg, "collisions": 0, "colliding_segments": 0, "colliding_splats": 0,
           "min_separation": None, "segment_collides": hit}
    if nseg == 0 or len(means) == 0:
        return out
    reach = np.sqrt(lam_all.max(axis=1)) + robot_radius  # [N] bounding-sphere radius, inflated
    zr = (z0, z1) if ground else None
    seg_idx, spl_idx = _audit_candidates(p3, means, reach, zr)
    if len(seg_idx) == 0:
        return out
    sep = _swept_separations(p3, seg_idx, spl_idx, means, R_all, lam_all, zr, robot_radius, iterations)
    coll = sep <= 1.0
    hit[np.unique(seg_idx[coll])] = True
    out.update(collisions=_count_runs(hit), colliding_segments=int(hit.sum()),
               colliding_splats=len(np.unique(spl_idx[coll])),
               min_separation=float(sep.min()), segment_collides=hit)
    return out


def _swept_separations(p3, seg_idx, spl_idx, means, R_all, lam_all, zr, robot_radius: float,
                       iterations: int) -> np.ndarray:
    """[C] `ellipsoid_separation` of each candidate (segment seg_idx of p3 [K, 3], splat
    spl_idx): the segment's swept set is p3[k] + s (p3[k+1] − p3[k]) (+ u (z1 − z0) on the body
    axis when `zr` = (z0, z1)), in chunks of AUDIT_CHUNK."""
    c0 = p3[seg_idx]
    J = np.zeros((len(seg_idx), 3, 2))
    J[:, :, 0] = p3[seg_idx + 1] - p3[seg_idx]
    if zr is not None:
        J[:, 2, 1] = zr[1] - zr[0]
    sep = np.empty(len(seg_idx))
    for i in range(0, len(seg_idx), AUDIT_CHUNK):
        sl = slice(i, i + AUDIT_CHUNK)
        s_i = spl_idx[sl]
        sep[sl] = ellipsoid_separation(c0[sl], J[sl], means[s_i], R_all[s_i], lam_all[s_i],
                                       robot_radius, iterations)
    return sep


def sample_corridor_poses(
    path,  # [K, 2] metres, x-y
    radius: float,  # metres: the corridor radius R
    n: int,
    rng: np.random.Generator,
    *,
    band: float = 0.0,  # metres: 0 = the whole corridor (distance <= R), else distance in [R − band, R]
    free_fn: Callable | None = None,  # points [M, 2] -> [M] bool (e.g. ground-truth free space)
    max_tries: int = 200,  # rounds of rejection sampling
) -> np.ndarray:
    """Held-out camera poses [n', 3] (x, y metres; yaw radians, uniform in [−π, π)) sampled
    uniformly over the area of the corridor of radius R around `path` (or the band near its
    edge), where `free_fn` says free; n' < n only when the corridor's free area is too small
    for `max_tries` rounds of rejection sampling. Deterministic for a given `rng` state."""
    path = check_path(path)[:, :2]
    if not radius > 0 or n < 0 or band < 0:
        raise InputError(f"corridor sampling needs radius > 0, n >= 0, band >= 0; got "
                         f"{radius}, {n}, {band}")
    lo, hi = path.min(axis=0) - radius, path.max(axis=0) + radius
    inner = max(radius - band, 0.0) if band > 0 else 0.0
    got = []
    have = 0
    batch = max(64, 4 * n)
    for _ in range(max_tries):
        if have >= n:
            break
        p = rng.uniform(lo, hi, size=(batch, 2))
        d = point_polyline_distance(p, path)
        ok = (d <= radius) & (d >= inner)
        if free_fn is not None and ok.any():
            ok[ok] = np.asarray(free_fn(p[ok]), dtype=bool)
        p = p[ok]
        got.append(p)
        have += len(p)
    pts = np.concatenate(got)[:n] if got else np.zeros((0, 2))
    yaw = rng.uniform(-math.pi, math.pi, size=len(pts))
    return np.column_stack([pts, yaw])


def reconstruction_quality(
    render_gt: Callable,  # (x, y, yaw) -> (rgb [H, W, 3] uint8 | [0, 1], depth [H, W] m, X_WC [4, 4])
    render_map: Callable,  # X_WC [4, 4] -> (rgb [H, W, 3] in [0, 1], depth [H, W] m)
    poses,  # [M, 3] x, y metres, yaw radians
    *,
    near: float,
    far: float,
    with_lpips: bool = True,
) -> dict:
    """Mean PSNR (dB), SSIM, depth MAE (m) and LPIPS of the map's renders against ground truth
    over held-out `poses`. LPIPS is None with ``lpips_note`` saying why when it is skipped;
    views whose PSNR is +inf (identical) count as 100 dB in the mean."""
    rows = []
    note = "skipped: no views"
    for x, y, yaw in np.asarray(poses, float).reshape(-1, 3):
        rgb_gt, depth_gt, X_WC = render_gt(float(x), float(y), float(yaw))
        rgb_p, depth_p = render_map(X_WC)
        m = image_metrics(rgb_p, rgb_gt, depth_p, depth_gt, near=near, far=far, with_lpips=with_lpips)
        note = m.lpips_note
        rows.append((min(m.psnr, 100.0), m.ssim, m.depth_mae, m.lpips))
    out = {"views": len(rows), "psnr_db": None, "ssim": None, "depth_mae_m": None,
           "lpips": None, "lpips_note": note}
    if rows:
        a = np.array([[r[0], r[1], r[2]] for r in rows], float)
        for j, key in enumerate(("psnr_db", "ssim", "depth_mae_m")):
            col = a[:, j][np.isfinite(a[:, j])]
            out[key] = float(col.mean()) if col.size else None
        lp = [r[3] for r in rows if r[3] is not None]
        out["lpips"] = float(np.mean(lp)) if lp else None
    return out


def eig_gain_pct(variant, nominal) -> float | None:
    """% gain of the summed EIG of a view variant [K] over the nominal views [K] at the same
    waypoints: 100 (Σ variant − Σ nominal) / Σ nominal (None when Σ nominal <= 0 or no finite
    pair)."""
    v, n = np.asarray(variant, float), np.asarray(nominal, float)
    ok = np.isfinite(v) & np.isfinite(n)
    if not ok.any() or n[ok].sum() <= 0:
        return None
    return float(100.0 * (v[ok].sum() - n[ok].sum()) / n[ok].sum())


def eig_gain_per_view_pct(variant, nominal) -> np.ndarray:
    """Per-waypoint % EIG gain of a view variant [K] over the nominal views [K], [K]; NaN where the
    nominal EIG is not positive or either value is not finite (EIG is non-negative)."""
    v, n = np.asarray(variant, float), np.asarray(nominal, float)
    ok = np.isfinite(v) & np.isfinite(n) & (n > 0)
    out = np.full(v.shape, np.nan)
    out[ok] = 100.0 * (v[ok] - n[ok]) / n[ok]
    return out
