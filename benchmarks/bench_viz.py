"""Meshcat drawing cost: splat maps of growing size (capped), a risk field, a recorded run, and
the static HTML export (time and size)."""

import os
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import best_time, parse_args, write_results

from drake_riskview import viz
from drake_riskview.camera import PinholeCamera, X_BC_from_mount, X_WC_from_pose
from drake_riskview.grid import GridSpec


def main():
    args = parse_args(__doc__)
    # Meshcat only binds localhost; bench.sh sets DRAKE_ALLOW_NETWORK=none against downloads.
    os.environ["DRAKE_ALLOW_NETWORK"] = "meshcat"
    meshcat = viz.start_meshcat(quiet=True)
    rng = np.random.default_rng(0)
    cfg = viz.VizConfig()
    res = {"max_points": cfg.max_points}

    def synced(fn):
        # Meshcat serialises on its own thread; HasPath runs there too, so it waits for the queue.
        def run():
            fn()
            meshcat.HasPath("/riskview")
        return run

    sizes = [10_000, 100_000] if args.quick else [10_000, 100_000, 1_000_000]
    for n in sizes:
        means = rng.uniform(-5, 5, (n, 3))
        colors = rng.uniform(0, 1, (n, 3))
        res[f"draw_splats_{n}_s"] = best_time(synced(
            lambda means=means, colors=colors: viz.draw_splats(meshcat, means, colors=colors, cfg=cfg)))
    grid = GridSpec((-5.0, -5.0), 0.05, (200, 200))
    alpha = rng.uniform(0, 2, grid.shape)
    res["draw_risk_field_200x200_s"] = best_time(synced(
        lambda: viz.draw_risk_field(meshcat, grid, alpha, gamma=0.45, cfg=cfg)))
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "scene.html"
        res["static_html_s"] = best_time(lambda: viz.save_static_html(meshcat, out), repeats=1)
        res["static_html_mb"] = out.stat().st_size / 1e6

        rec_mc = viz.start_meshcat(quiet=True)
        cam = PinholeCamera.from_fov(160, 120, np.radians(60))
        X_BC = X_BC_from_mount([0.15, 0.0, 0.6])
        frames = 10 if args.quick else 50
        snap = rng.uniform(-5, 5, (5000, 3))

        def record():
            rec = viz.RunRecorder(rec_mc, camera=cam, cfg=cfg)
            for k in range(frames):
                x = 0.1 * k
                rec.frame(0.2 * k, X_WB=X_WC_from_pose(x, 0, 0, np.eye(4)), X_WC=X_WC_from_pose(x, 0, 0, X_BC),
                          paths={"executed": np.array([[0, 0], [x + 0.01, 0]])},
                          splats=snap if k % 5 == 0 else None)
            rec.save_html(Path(d) / "run.html")

        res[f"record_{frames}_frames_s"] = best_time(record, repeats=1)
        res["run_html_mb"] = (Path(d) / "run.html").stat().st_size / 1e6
    write_results(args.out, res)


if __name__ == "__main__":
    main()
