"""Next-best view: time per Fisher diagonal and per NBV at 10k splats, 160x120 (rendered at
NbvConfig.render_scale), EIG evaluations per NBV, and the EIG reached relative to a 360-bin dense
sweep (same run), against the 36-bin sweep, random, nominal and global-FisherRF baselines, the
gradient ascent (``gradient_*``: the default solver before the bracketing search) and the same
ascent with the exact autograd yaw gradient (``autograd_*``). Times are the best of 3 calls,
the four searches of a pose called in turn.

Map: a synthetic box room (``splats.random_room_map``) with a Fisher prior from a few training
views, not a mapped scene (``map_source`` says so); weights by graph distance on the room's free
grid; forward mask = splats within ``MASK_RADIUS`` of the camera. ``random_poses_*``: the shipped
solver and the gradient ascent at RANDOM_POSES more poses (rooms of seeds 0-2), a check that the
solver's defaults were not tuned to the three poses alone. ``budget_*``: the shipped NBV with and
without the splat budget (``NbvConfig.minibatch``) in a room of BUDGET_SPLATS splats.

Scenes (``nbv_view_s_<scene>``): the cost of one view of the shipped NBV (`cores.choose_view`
with the scene's settings) in every shipped scene (the result sweep's list and sensing,
SCENE_SPEC) with a 160x120 camera, on the maps, masks and priors of the first SCENE_VIEWS NBV
calls of a short closed-loop run (SCENE_SIM_TIME of simulated time), each call timed again (best
of 2) where the loop made it; ``nbv_view_s_max`` is the largest scene mean,
``nbv_view_s_worst`` the slowest view seen.
``--quick``: 3k splats, 1 pose, 3 random poses, the tiny room only.
"""

import math
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import best_time, parse_args, write_results  # noqa: E402

from drake_riskview.camera import PinholeCamera, X_BC_from_mount, X_WC_torch  # noqa: E402
from drake_riskview.config import CameraConfig, NbvConfig, RenderConfig, YawGradient  # noqa: E402
from drake_riskview.cores import default_cores  # noqa: E402
from drake_riskview.eig import proximity_weights  # noqa: E402
from drake_riskview.evaluation.spec import job_scenario, load_spec, make_jobs  # noqa: E402
from drake_riskview.fisher import fisher_diagonal  # noqa: E402
from drake_riskview.grid import GridSpec  # noqa: E402
from drake_riskview.loop import new_result, run_loop  # noqa: E402
from drake_riskview.nbv import (  # noqa: E402
    global_fisherrf_view, nominal_view, random_view, select_view, sweep_view,
)
from drake_riskview.robot import X_BC_from_config, pinhole_from_config  # noqa: E402
from drake_riskview.scenes import scene_geometry  # noqa: E402
from drake_riskview.splats import random_room_map  # noqa: E402
from drake_riskview.threads import set_torch_threads  # noqa: E402

ROOM = (6.0, 5.0, 2.5)  # metres
MASK_RADIUS = 3.0  # metres: forward-mask stand-in
TRAIN_VIEWS = [((1.0, 1.0), 0.6), ((1.2, 3.8), -0.5), ((3.0, 2.5), math.pi)]  # (x, y), yaw
# NBV positions and nominal yaws (each nominal view looks into the forward mask).
POSES = [((2.5, 2.0), math.pi), ((4.0, 3.0), 0.3), ((1.5, 2.5), -1.6)]
RANDOM_POSES = 9  # 3 per room seed 0, 1, 2: positions 0.8 m or more from the walls, any yaw
# The shipped scenes: the result sweep's (7 scenes and open_yard), run as it runs them (its
# overrides: realistic sensing; the default preset, the shipped NBV).
SCENE_SPEC = "ablation_nbv"
BUDGET_SPLATS = 40_000  # the denser room of the budget's check
BUDGET = 1000  # its minibatch (splats one view scores at most)
SCENE_CAMERA = (160, 120)
SCENE_SIM_TIME = 40.0  # seconds of simulated time: the look-around and the first NBV views
SCENE_VIEWS = 6  # NBV calls timed per scene


def main():
    args = parse_args(__doc__)
    torch.set_num_threads(2)
    n = 3000 if args.quick else 10_000
    cc = CameraConfig()
    camera = PinholeCamera.from_fov(cc.width, cc.height, cc.fov_y, cc.near, cc.far)
    X_BC = X_BC_from_mount(cc.mount_xyz, cc.mount_pitch)
    rcfg = RenderConfig(backend="torch")
    cfg = NbvConfig()
    gmap = room_map(n, 0, camera, X_BC, cfg, rcfg)
    cam_lo = camera.scaled(cfg.render_scale)
    poses = POSES[:1] if args.quick else POSES
    X0 = X_WC_torch(torch.tensor(poses[0][0]), torch.tensor(poses[0][1]), X_BC)
    fisher_s = best_time(lambda: fisher_diagonal(gmap, camera, X0, param_set=cfg.param_set, cfg=rcfg))
    fisher_nbv_res_s = best_time(lambda: fisher_diagonal(gmap, cam_lo, X0, param_set=cfg.param_set, cfg=rcfg))

    rows = [pose_row(gmap, xy, yaw, camera, X_BC, cfg, rcfg) for xy, yaw in poses]
    mean = lambda k: float(np.mean([r[k] for r in rows]))  # noqa: E731
    out = {
        "map_source": f"synthetic box room (splats.random_room_map, {n} splats, prior from "
                      f"{len(TRAIN_VIEWS)} views); not a mapped default scenario",
        "splats": n,
        "image": f"{camera.width}x{camera.height}, NBV renders at {cam_lo.width}x{cam_lo.height}",
        "poses": len(poses),
        "fisher_s": fisher_s,
        "fisher_nbv_resolution_s": fisher_nbv_res_s,
        "solver": cfg.solver,
        "nbv_s": mean("nbv_s"),
        "nbv_over_sweep36": mean("nbv_s") / mean("s36_s"),
        "evals_per_nbv": mean("evals"),
        "yaw_gradient": cfg.yaw_gradient,
        "gradient_step_rad": cfg.gradient_step,
        "gradient_nbv_s": mean("grad_s"),
        "gradient_evals_per_nbv": mean("grad_evals"),
        "gradient_eig_fraction_of_dense_optimum": mean("grad_frac"),
        "autograd_nbv_s": mean("exact_s"),
        "autograd_evals_per_nbv": mean("exact_evals"),
        "autograd_eig_fraction_of_dense_optimum": mean("exact_frac"),
        "nbv_speedup_vs_autograd": mean("exact_s") / mean("nbv_s"),
        "nbv_speedup_vs_gradient": mean("grad_s") / mean("nbv_s"),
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
    }
    out.update(random_poses(n, 3 if args.quick else RANDOM_POSES, camera, X_BC, cfg, rcfg))
    out.update(budget(n if args.quick else BUDGET_SPLATS, camera, X_BC, cfg, rcfg))
    out.update(scene_view_times(["tiny_room"] if args.quick else None, 2 if args.quick else SCENE_VIEWS))
    write_results(args.out, out)


def room_map(n: int, seed: int, camera, X_BC, cfg: NbvConfig, rcfg: RenderConfig):
    """The synthetic room of `seed` with its prior over TRAIN_VIEWS (as after a few keyframes)."""
    gmap = random_room_map(n, room_size=ROOM, seed=seed)
    for (xy, yaw) in TRAIN_VIEWS:
        X = X_WC_torch(torch.tensor(xy), torch.tensor(yaw), X_BC)
        H = fisher_diagonal(gmap, camera, X, param_set=cfg.param_set, cfg=rcfg)
        for k, v in H.items():
            gmap.fisher_prior[k] = gmap.fisher_prior[k] + v.detach()
    return gmap


def room_inputs(gmap, xy, cfg: NbvConfig):
    """(mask [N], weights [N]) at xy: splats within MASK_RADIUS, weights by graph distance on the
    room's free grid (an interior wall stub, so graph distance differs from Euclidean)."""
    grid = GridSpec.from_bounds([0.0, 0.0], ROOM[:2], 0.1)
    free = np.ones(grid.shape, bool)
    free[[0, -1], :] = False
    free[:, [0, -1]] = False
    free[30, :30] = False
    means = gmap.means.detach().double().numpy()
    mask = np.linalg.norm(means[:, :2] - np.asarray(xy), axis=1) < MASK_RADIUS
    w = proximity_weights(grid, free, xy, means, cfg.weight_a, cfg.weight_b, cfg.unreachable_distance)
    return mask, w


def timed(fn):
    """(fn(), its best time of 3 calls in seconds): every call is the same work."""
    return timed_together([fn])[0]


def timed_together(fns, repeats: int = 3) -> list[tuple]:
    """[(fn(), its best time of `repeats` calls in seconds)] for each of `fns`, called in turn
    round by round, so that every one meets the machine's slow and fast phases alike."""
    best, outs = [math.inf] * len(fns), [None] * len(fns)
    for _ in range(repeats):
        for k, fn in enumerate(fns):
            t0 = time.perf_counter()
            outs[k] = fn()
            best[k] = min(best[k], time.perf_counter() - t0)
    return list(zip(outs, best))


def pose_row(gmap, xy, yaw, camera, X_BC, cfg: NbvConfig, rcfg: RenderConfig) -> dict:
    """The shipped NBV, the gradient ascent (central difference and autograd) and the baselines
    at one pose, EIG as fractions of the best found (a 360-bin sweep's, or better)."""
    mask, w = room_inputs(gmap, xy, cfg)
    a = (gmap, xy, yaw, camera, X_BC, mask, w)
    kw = dict(fisher_fn=fisher_diagonal, render_cfg=rcfg)
    (res, nbv_s), (s36, s36_s), (grad, grad_s), (exact, exact_s) = timed_together([
        lambda: select_view(*a, cfg, **kw),
        lambda: sweep_view(*a, cfg, n_bins=36, **kw),
        lambda: select_view(*a, replace(cfg, solver="gradient"), **kw),
        lambda: select_view(*a, replace(cfg, solver="gradient", yaw_gradient=YawGradient.AUTOGRAD.value), **kw),
    ])
    dense = sweep_view(*a, cfg, n_bins=360, **kw)
    opt = max(dense.eig, res.eig, s36.eig, exact.eig, grad.eig)
    rnd = random_view(*a, cfg, seed=1, **kw)
    glob = global_fisherrf_view(*a, cfg, n_bins=36, **kw)
    nom = nominal_view(*a, cfg, **kw)
    row = dict(
        nbv_s=nbv_s, evals=res.evaluations, frac=res.eig / opt, gain=res.gain_vs_nominal_pct,
        grad_s=grad_s, grad_evals=grad.evaluations, grad_frac=grad.eig / opt,
        exact_s=exact_s, exact_evals=exact.evaluations, exact_frac=exact.eig / opt,
        s36_s=s36_s, s36_evals=s36.evaluations, s36_frac=s36.eig / opt, rnd_frac=rnd.eig / opt,
        glob_frac=glob.eig / opt, nom_frac=nom.eig / opt, masked=int(mask.sum()),
    )
    print(row, flush=True)
    return row


def random_poses(n: int, count: int, camera, X_BC, cfg: NbvConfig, rcfg: RenderConfig) -> dict:
    """The shipped solver and the gradient ascent at `count` random poses (rooms of seeds 0, 1,
    2 in turn), EIG as fractions of the best of each and a 360-bin sweep."""
    rng = np.random.default_rng(42)
    kw = dict(fisher_fn=fisher_diagonal, render_cfg=rcfg)
    maps, fr, fr_grad, ev, ev_grad = {}, [], [], [], []
    for k in range(count):
        seed = k // 3 % 3
        if seed not in maps:
            maps[seed] = room_map(n, seed, camera, X_BC, cfg, rcfg)
        xy = (float(rng.uniform(0.8, 5.2)), float(rng.uniform(0.8, 4.2)))
        yaw = float(rng.uniform(-math.pi, math.pi))
        a = (maps[seed], xy, yaw, camera, X_BC, *room_inputs(maps[seed], xy, cfg))
        res = select_view(*a, cfg, **kw)
        grad = select_view(*a, replace(cfg, solver="gradient"), **kw)
        opt = max(sweep_view(*a, cfg, n_bins=360, **kw).eig, res.eig, grad.eig)
        fr.append(res.eig / opt)
        fr_grad.append(grad.eig / opt)
        ev.append(res.evaluations)
        ev_grad.append(grad.evaluations)
    return {
        "random_poses": count,
        "random_poses_eig_fraction_of_dense_optimum": float(np.mean(fr)),
        "random_poses_eig_fraction_of_dense_optimum_min": float(np.min(fr)),
        "random_poses_evals_per_nbv": float(np.mean(ev)),
        "random_poses_gradient_eig_fraction_of_dense_optimum": float(np.mean(fr_grad)),
        "random_poses_gradient_eig_fraction_of_dense_optimum_min": float(np.min(fr_grad)),
        "random_poses_gradient_evals_per_nbv": float(np.mean(ev_grad)),
    }


def budget(n: int, camera, X_BC, cfg: NbvConfig, rcfg: RenderConfig) -> dict:
    """The shipped NBV with and without the splat budget (``minibatch`` = BUDGET) at the first
    pose of a denser room (`n` splats): seconds, evaluations, EIG as a fraction of the better."""
    gmap = room_map(n, 0, camera, X_BC, cfg, rcfg)
    xy, yaw = POSES[0]
    a = (gmap, xy, yaw, camera, X_BC, *room_inputs(gmap, xy, cfg))
    kw = dict(fisher_fn=fisher_diagonal, render_cfg=rcfg)
    exact, exact_s = timed(lambda: select_view(*a, cfg, **kw))
    mb, mb_s = timed(lambda: select_view(*a, replace(cfg, minibatch=BUDGET), **kw))
    best = max(exact.eig, mb.eig)
    return {"budget_splats": n, "budget_minibatch": BUDGET, "budget_masked_splats": int(a[5].sum()),
            "budget_exact_nbv_s": exact_s, "budget_exact_evals": exact.evaluations,
            "budget_exact_eig_fraction": exact.eig / best, "budget_nbv_s": mb_s,
            "budget_evals": mb.evaluations, "budget_eig_fraction": mb.eig / best}


def scene_view_times(only: list[str] | None, views: int) -> dict:
    """Per shipped scene (the SCENE_SPEC's, `only` of them when given) the seconds of one NBV
    view with the scene's settings at SCENE_CAMERA; the maps of a short closed-loop run."""
    spec = load_spec(SCENE_SPEC)
    out, means, worst = {}, [], []
    with tempfile.TemporaryDirectory() as tmp:
        jobs = [j for j in make_jobs(spec, tmp, seeds=1) if j.variant == "ours" and j.preset == "default"]
        for job in jobs:
            if only is not None and job.scene not in only:
                continue
            times, splats = scene_run(job_scenario(job), Path(tmp) / job.scene, views)
            out[f"nbv_view_s_{job.scene}"] = float(np.mean(times)) if times else None
            out[f"nbv_view_s_worst_{job.scene}"] = float(np.max(times)) if times else None
            out[f"nbv_view_splats_{job.scene}"] = splats
            print(job.scene, [round(t, 4) for t in times], splats, flush=True)
            means += [float(np.mean(times))] if times else []
            worst += times
    out["nbv_view_s_max"] = max(means) if means else None
    out["nbv_view_s_worst"] = max(worst) if worst else None
    out["nbv_view_camera"] = list(SCENE_CAMERA)
    return out


def scene_run(scenario, out_dir: Path, views: int) -> tuple[list[float], list[int]]:
    """(seconds of each of the first `views` NBV calls, the map's splats then) of a closed-loop
    run of `scenario` at SCENE_CAMERA for SCENE_SIM_TIME (no report): each call the loop makes is
    made twice more on the same inputs, the faster of those timed."""
    scenario.camera.width, scenario.camera.height = SCENE_CAMERA
    scenario.loop.max_sim_time = SCENE_SIM_TIME
    geometry = scene_geometry(scenario)
    cores = default_cores(scenario, geometry.bounds_min, geometry.bounds_max,
                          camera=pinhole_from_config(scenario.camera), X_BC=X_BC_from_config(scenario.camera))
    nbv, times, splats = cores.nbv, [], []

    def timed_nbv(*call):
        result = nbv(*call)
        if len(times) < views:
            times.append(best_time(lambda: nbv(*call), repeats=2))
            splats.append(len(call[0].gmap))
        return result

    cores.nbv = timed_nbv
    out_dir.mkdir(parents=True, exist_ok=True)
    before = set_torch_threads(scenario.loop.torch_threads)
    try:
        run_loop(new_result(scenario, out_dir), out_dir, cores=cores, geometry=geometry, progress=False)
    finally:
        set_torch_threads(before)
    return times, splats


if __name__ == "__main__":
    main()
