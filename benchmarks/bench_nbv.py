"""Next-best view: time per Fisher diagonal and per NBV at 10k splats, 160x120 (rendered at
NbvConfig.render_scale), EIG evaluations per NBV, and the EIG reached relative to a 360-bin dense
sweep (same run), against the 36-bin sweep, random, nominal and global-FisherRF baselines, and
the same ascent with the exact autograd yaw gradient (``autograd_*``, the default's baseline).

Map: a synthetic box room (``splats.random_room_map``) with a Fisher prior from a few training
views, not a mapped scene (``map_source`` says so); weights by graph distance on the room's free
grid; forward mask = splats within ``MASK_RADIUS`` of the camera. ``--quick``: 3k splats, 1 pose.
"""

import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import best_time, parse_args, write_results  # noqa: E402

from drake_riskview.camera import PinholeCamera, X_BC_from_mount, X_WC_torch  # noqa: E402
from drake_riskview.config import CameraConfig, NbvConfig, RenderConfig, YawGradient  # noqa: E402
from drake_riskview.eig import proximity_weights  # noqa: E402
from drake_riskview.fisher import fisher_diagonal  # noqa: E402
from drake_riskview.grid import GridSpec  # noqa: E402
from drake_riskview.nbv import (  # noqa: E402
    global_fisherrf_view, nominal_view, random_view, select_view, sweep_view,
)
from drake_riskview.splats import random_room_map  # noqa: E402

ROOM = (6.0, 5.0, 2.5)  # metres
MASK_RADIUS = 3.0  # metres: forward-mask stand-in
TRAIN_VIEWS = [((1.0, 1.0), 0.6), ((1.2, 3.8), -0.5), ((3.0, 2.5), math.pi)]  # (x, y), yaw
# NBV positions and nominal yaws (each nominal view looks into the forward mask).
POSES = [((2.5, 2.0), math.pi), ((4.0, 3.0), 0.3), ((1.5, 2.5), -1.6)]


def main():
    args = parse_args(__doc__)
    torch.set_num_threads(2)
    n = 3000 if args.quick else 10_000
    poses = POSES[:1] if args.quick else POSES
    cc = CameraConfig()
    camera = PinholeCamera.from_fov(cc.width, cc.height, cc.fov_y, cc.near, cc.far)
    X_BC = X_BC_from_mount(cc.mount_xyz, cc.mount_pitch)
    rcfg = RenderConfig(backend="torch")
    cfg = NbvConfig()
    gmap = random_room_map(n, room_size=ROOM, seed=0)
    cam_lo = camera.scaled(cfg.render_scale)
    for (xy, yaw) in TRAIN_VIEWS:  # prior: as after a few keyframes
        X = X_WC_torch(torch.tensor(xy), torch.tensor(yaw), X_BC)
        H = fisher_diagonal(gmap, camera, X, param_set=cfg.param_set, cfg=rcfg)
        for k, v in H.items():
            gmap.fisher_prior[k] = gmap.fisher_prior[k] + v.detach()

    grid = GridSpec.from_bounds([0.0, 0.0], ROOM[:2], 0.1)
    free = np.ones(grid.shape, bool)
    free[[0, -1], :] = False
    free[:, [0, -1]] = False
    free[30, :30] = False  # an interior wall stub, so graph distance differs from Euclidean

    X0 = X_WC_torch(torch.tensor(poses[0][0]), torch.tensor(poses[0][1]), X_BC)
    fisher_s = best_time(lambda: fisher_diagonal(gmap, camera, X0, param_set=cfg.param_set, cfg=rcfg))
    fisher_nbv_res_s = best_time(lambda: fisher_diagonal(gmap, cam_lo, X0, param_set=cfg.param_set, cfg=rcfg))

    rows = []
    means = gmap.means.detach().double().numpy()
    for (xy, yaw) in poses:
        mask = np.linalg.norm(means[:, :2] - np.asarray(xy), axis=1) < MASK_RADIUS
        w = proximity_weights(grid, free, xy, means, cfg.weight_a, cfg.weight_b, cfg.unreachable_distance)
        a = (gmap, xy, yaw, camera, X_BC, mask, w, cfg)
        kw = dict(fisher_fn=fisher_diagonal, render_cfg=rcfg)
        t0 = time.perf_counter()
        res = select_view(*a, **kw)
        nbv_s = time.perf_counter() - t0
        # The same ascent with the exact autograd yaw gradient (the baseline of the default's
        # central difference).
        t0 = time.perf_counter()
        exact = select_view(*a[:-1], replace(cfg, yaw_gradient=YawGradient.AUTOGRAD.value), **kw)
        exact_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        s36 = sweep_view(*a, n_bins=36, **kw)
        s36_s = time.perf_counter() - t0
        dense = sweep_view(*a, n_bins=360, **kw)
        opt = max(dense.eig, res.eig, s36.eig, exact.eig)
        rnd = random_view(*a, seed=1, **kw)
        glob = global_fisherrf_view(*a, n_bins=36, **kw)
        nom = nominal_view(*a, **kw)
        rows.append(dict(
            nbv_s=nbv_s, evals=res.evaluations, frac=res.eig / opt, gain=res.gain_vs_nominal_pct,
            exact_s=exact_s, exact_evals=exact.evaluations, exact_frac=exact.eig / opt,
            s36_s=s36_s, s36_evals=s36.evaluations, s36_frac=s36.eig / opt, rnd_frac=rnd.eig / opt,
            glob_frac=glob.eig / opt, nom_frac=nom.eig / opt, masked=int(mask.sum()),
        ))
        print(rows[-1], flush=True)

    mean = lambda k: float(np.mean([r[k] for r in rows]))  # noqa: E731
    write_results(args.out, {
        "map_source": f"synthetic box room (splats.random_room_map, {n} splats, prior from "
                      f"{len(TRAIN_VIEWS)} views); not a mapped default scenario",
        "splats": n,
        "image": f"{camera.width}x{camera.height}, NBV renders at {cam_lo.width}x{cam_lo.height}",
        "poses": len(poses),
        "fisher_s": fisher_s,
        "fisher_nbv_resolution_s": fisher_nbv_res_s,
        "nbv_s": mean("nbv_s"),
        "evals_per_nbv": mean("evals"),
        "yaw_gradient": cfg.yaw_gradient,
        "gradient_step_rad": cfg.gradient_step,
        "autograd_nbv_s": mean("exact_s"),
        "autograd_evals_per_nbv": mean("exact_evals"),
        "autograd_eig_fraction_of_dense_optimum": mean("exact_frac"),
        "nbv_speedup_vs_autograd": mean("exact_s") / mean("nbv_s"),
        "eig_fraction_of_dense_optimum": mean("frac"),
        "eig_fraction_of_dense_optimum_min": float(min(r["frac"] for r in rows)),
        "eig_gain_vs_nominal_pct": mean("gain"),
        "sweep36_evals": mean("s36_evals"),
        "sweep36_s": mean("s36_s"),
        "sweep36_eig_fraction_of_dense_optimum": mean("s36_frac"),
        "random_eig_fraction_of_dense_optimum": mean("rnd_frac"),
        "global_fisherrf_eig_fraction_of_dense_optimum": mean("glob_frac"),
        "nominal_eig_fraction_of_dense_optimum": mean("nom_frac"),
        "masked_splats_mean": mean("masked"),
        "quick": bool(args.quick),
    })


if __name__ == "__main__":
    main()
