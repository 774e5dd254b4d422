"""Benchmarks of the splat map: renderer forward+backward, peak memory, exact Fisher.

Run: ``scripts/bench.sh splats`` (writes benchmarks/results/splats.json; ``--quick`` for a smoke
run; ``BENCH_SECTIONS=render,fisher`` runs only those sections). Each section is a function ``section(results, quick)`` listed in SECTIONS; the mapping
section (mapping_psnr_db, mapping_depth_mae_m, mapping_s_per_keyframe) plugs in the same way.

Scene: a synthetic box room (6 × 5 × 2.5 m) with N random isotropic splats on its walls, floor and
ceiling, seen from inside at 0.6 m height (so coverage and overdraw are realistic). Splat sizes
scale with the splat spacing (σ ∈ [0.3, 0.7] × spacing), so coverage stays similar across N.
"""

from __future__ import annotations

import math
import os
import resource
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import torch

from benchmarks._common import best_cpu_time, best_time, parse_args, write_results
from drake_riskview.camera import PinholeCamera, X_BC_from_mount, X_WC_from_pose
from drake_riskview.config import RenderConfig
from drake_riskview.fisher import fisher_diagonal
from drake_riskview.render import PairCapture, compositing_rules, render_gaussians
from drake_riskview.splats import random_room_map

ROOM = (6.0, 5.0, 2.5)  # metres
CAMERA_POSE = (3.0, 2.5, 0.4)  # x, y (metres), yaw (radians) of the base
MOUNT = [0.15, 0.0, 0.6]  # metres, camera on the base
FOV_Y = math.radians(60.0)


def room_map(n: int, seed: int = 0):
    L = ROOM
    area = 2 * (L[0] * L[1] + L[0] * L[2] + L[1] * L[2])
    spacing = math.sqrt(area / n)
    return random_room_map(n, room_size=ROOM, scale_range=(0.3 * spacing, 0.7 * spacing), seed=seed)


def camera_and_pose(width: int, height: int):
    cam = PinholeCamera.from_fov(width, height, FOV_Y, near=0.1, far=8.0)
    X_WC = torch.tensor(X_WC_from_pose(*CAMERA_POSE, X_BC_from_mount(MOUNT)), dtype=torch.float32)
    return cam, X_WC


class PeakRss:
    """Peak resident memory of a block, MB above the RSS at its start (Linux: resets VmHWM via
    /proc/self/clear_refs; elsewhere falls back to the process-wide ru_maxrss)."""

    def __enter__(self):
        try:  # hand freed heap back to the OS first, so reused allocator cache is not hidden
            import ctypes

            ctypes.CDLL("libc.so.6").malloc_trim(0)
        except (OSError, AttributeError):
            pass
        self.exact = False
        try:
            with open("/proc/self/clear_refs", "w") as f:
                f.write("5")
            self.exact = True
        except OSError:
            pass
        self.base = self._status("VmRSS")
        return self

    @staticmethod
    def _status(key: str) -> float:
        try:
            with open("/proc/self/status") as f:
                for line in f:
                    if line.startswith(key + ":"):
                        return float(line.split()[1]) / 1024.0
        except OSError:
            pass
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0

    def __exit__(self, *exc):
        peak = self._status("VmHWM") if self.exact else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        self.mb = max(0.0, peak - self.base)
        return False


def _fwd_bwd(gmap, cam, X_WC, cfg):
    params = [gmap.means, gmap.log_scales, gmap.opacity_logits, gmap.sh0]
    for p in params:
        p.requires_grad_(True)

    def run():
        for p in params:
            p.grad = None
        rgb, depth, alpha = render_gaussians(
            gmap.means, gmap.scales(), None, gmap.opacities(), gmap.colors(), cam, X_WC,
            background=cfg.background, eps2d=cfg.eps2d, **compositing_rules(cfg),
        )
        (rgb.sum() + depth.sum() + alpha.sum()).backward()
        return alpha

    return run


def section_render(results: dict, quick: bool) -> None:
    """Renderer forward+backward (wall time, best of 3) and peak memory."""
    cfg = RenderConfig(backend="torch")
    sizes = [(2_000, "2k"), (10_000, "10k")] + ([] if quick else [(50_000, "50k")])
    resolutions = [(160, 120)] + ([] if quick else [(320, 240)])
    for n, tag in sizes:
        gmap = room_map(n)
        for w, h in resolutions:
            cam, X_WC = camera_and_pose(w, h)
            run = _fwd_bwd(gmap, cam, X_WC, cfg)
            run()  # warm-up
            key = f"{tag}_{w}x{h}"
            with PeakRss() as mem:
                alpha = run()
            results[f"render_fwd_bwd_s_{key}"] = best_time(run, repeats=3)
            results[f"render_fwd_bwd_cpu_s_{key}"] = best_cpu_time(run, repeats=3)
            results[f"render_peak_mb_{key}"] = round(mem.mb, 1)
            with torch.no_grad():
                results[f"render_fwd_s_{key}"] = best_time(
                    lambda gmap=gmap, cam=cam, X_WC=X_WC: render_gaussians(gmap.means, gmap.scales(), None, gmap.opacities(),
                                             gmap.colors(), cam, X_WC), repeats=3)
                cap = PairCapture()
                render_gaussians(gmap.means, gmap.scales(), None, gmap.opacities(), gmap.colors(),
                                 cam, X_WC, capture=cap)
            results[f"render_pairs_{key}"] = int(cap.pix.shape[0])
            results[f"render_coverage_{key}"] = round(float((alpha.detach() > 0.5).float().mean()), 3)
            print(f"render {key}: {results[f'render_fwd_bwd_s_{key}']:.3f} s fwd+bwd, "
                  f"{results[f'render_pairs_{key}']} pairs", flush=True)


def section_fisher(results: dict, quick: bool) -> None:
    """Exact Fisher diagonal at 10k splats, 160×120 (fast and full parameter sets)."""
    gmap = room_map(10_000)
    cam, X_WC = camera_and_pose(160, 120)
    fisher_diagonal(gmap, cam, X_WC)  # warm-up
    results["fisher_s_10k_160x120"] = best_time(lambda: fisher_diagonal(gmap, cam, X_WC, param_set="fast"), 3)
    results["fisher_cpu_s_10k_160x120"] = best_cpu_time(lambda: fisher_diagonal(gmap, cam, X_WC, param_set="fast"), 3)
    results["fisher_full_s_10k_160x120"] = best_time(lambda: fisher_diagonal(gmap, cam, X_WC, param_set="full"), 3)
    yaw = torch.tensor(CAMERA_POSE[2], requires_grad=True)
    from drake_riskview.camera import X_WC_torch

    def with_yaw_grad():
        X = X_WC_torch(torch.tensor(CAMERA_POSE[:2]), yaw, X_BC_from_mount(MOUNT))
        H = fisher_diagonal(gmap, cam, X, param_set="fast", create_graph=True)
        torch.autograd.grad(H["means"].sum() + H["opacities"].sum(), yaw)

    results["fisher_with_yaw_grad_s_10k_160x120"] = best_time(with_yaw_grad, 1 if quick else 2)
    print(f"fisher: {results['fisher_s_10k_160x120']:.3f} s fast, "
          f"{results['fisher_full_s_10k_160x120']:.3f} s full", flush=True)


def section_mapping(results: dict, quick: bool) -> None:
    """Online mapping keys (mapping_psnr_db, mapping_depth_mae_m, mapping_s_per_keyframe), from
    benchmarks/bench_mapping_part.py."""
    from benchmarks.bench_mapping_part import bench_mapping

    results.update(bench_mapping(quick=quick))


# Sections run in order (each: section(results, quick)); add new ones here.
SECTIONS = [section_render, section_fisher, section_mapping]


def main() -> None:
    args = parse_args(__doc__.splitlines()[0])
    # Torch threads (BENCH_THREADS, default 1 as in the loop, `loop.torch_threads`): the compiled
    # kernels run on their own threads, which torch's spinning OpenMP threads would slow down.
    threads = int(os.environ.get("BENCH_THREADS", "1"))
    torch.set_num_threads(threads)
    results: dict = {"torch_threads": threads, "quick": bool(args.quick)}
    t0 = time.perf_counter()
    only = [x for x in os.environ.get("BENCH_SECTIONS", "").split(",") if x]  # e.g. "render,fisher"
    for section in SECTIONS:
        if not only or section.__name__.removeprefix("section_") in only:
            section(results, args.quick)
    results["bench_total_s"] = round(time.perf_counter() - t0, 1)
    write_results(args.out, results)


if __name__ == "__main__":
    main()
