"""``drake-riskview``: risk-averse navigation with active perception on Drake, from the command line.

``drake-riskview run [--scenario FILE] [--set key.path=value ...] [--scenario-text YAML ...]
[--out DIR] [--meshcat [--meshcat-keep]] [--graphviz FILE]`` — the main job: Algorithm 1 in closed loop under
Drake's Simulator (run.run_scenario; report.py lists the output folder). Overrides layer on the
scenario file in order (every ``--scenario-text``, then every ``--set``) through the same strict
checks as the file (config.load_scenario).

``drake-riskview run --drive-only`` drives the robot along the scenario's reference path instead
(straight segments, fixed step ``robot.speed × loop.capture_period``, heading along each
segment), renders RGB-D at every step, and writes into the output folder (printed at the end):

  status.json         starting / running / done / interrupted / failed (+ reason), always present
  scenario.yaml       the scenario as run
  frames/rgb_NNNN.png, frames/depth_NNNN.png   a few frames (depth: uint16 millimetres, 0 invalid)
  topdown.png         ground-truth occupancy, reference path, ground-truth shortest path, driven path
  metrics.json        shortest_path_length_m, reference_length_m, render time per frame, wall time

``drake-riskview benchmark`` runs scenes × seeds of closed-loop runs (evaluation/);
``drake-riskview status DIR`` reads a run folder's status (a killed run shows as stale);
``drake-riskview config`` prints the effective scenario (file and overrides) as YAML and
``drake-riskview graphviz`` the loop's Diagram, both without running anything. Each command's
``--help`` ends with its exit codes (`EXIT_CODES_HELP`).

One run per output folder (runfolder.py): a second run into a folder in use is refused, and a
re-run first moves the previous run's files to ``<DIR>.previous``. SIGINT and SIGTERM end a run
as "interrupted" with everything computed so far written (interrupts.py). Log lines go to
stderr through `logging` (``-v`` / ``-q``); stdout holds only the output folder.
"""

from __future__ import annotations

import argparse
import importlib
import itertools
import logging
import math
import sys
import time
from pathlib import Path

import numpy as np
import yaml
from PIL import Image

from drake_riskview import __version__, interrupts
from drake_riskview.atomic import atomic_path, write_json, write_text
from drake_riskview.config import DEFAULT_SCENARIO, Preset, dump_scenario, load_scenario, parse_yaml_strict
from drake_riskview.console import ProgressBar
from drake_riskview.errors import ConfigError, OutputWriteError, RiskviewError, cut
from drake_riskview.figures import topdown_figure
from drake_riskview.groundtruth import GroundTruth, scenario_ground_truth
from drake_riskview.paths import path_length as polyline_length
from drake_riskview import runfolder as rf
from drake_riskview.runfolder import ExitCode
from drake_riskview.status import RunState, RunStatus

log = logging.getLogger("drake_riskview")

INTERRUPTED_HELP = "  130  interrupted (SIGINT / Ctrl-C, SIGTERM)"
# Each subcommand's exit codes, shown by its --help (runfolder.ExitCode).
EXIT_CODES_HELP = {
    "run": """exit codes:
  0    goal reached (--drive-only: done)
  1    finished without the goal (unreachable, budget exhausted)
  2    bad input: scenario, override, arguments or output folder (nothing was run)
  3    a stage failed, or an output file could not be written (status.json says which)
""" + INTERRUPTED_HELP,
    "benchmark": """exit codes:
  0    every run finished (runs that miss the goal are results: the failures table lists them)
  2    bad input: spec, arguments, or an output folder in use (nothing was run)
  3    a run failed or could not write its files
""" + INTERRUPTED_HELP,
    "status": """exit codes:
  0    the status was read, whatever the run's state (a killed run shows as stale)
  2    not a run folder (no status.json), or an unreadable or malformed status.json""",
    "config": """exit codes:
  0    the effective scenario printed (YAML on stdout; nothing was run)
  2    bad input: scenario, override or preset""",
    "graphviz": """exit codes:
  0    the loop's Diagram written (Graphviz text; nothing was simulated)
  2    bad input: scenario, override, preset, or a scene whose start or goal is not free
  3    the --out file could not be written""",
    "plan": """exit codes:
  0    every segment planned
  1    a segment could not be planned (the path up to there is written)
  2    bad input: not a splat map, an empty map, start or goal outside the map, a map the floor
       check refuses, scenario, arguments or output folder (nothing was written)
  3    an output file could not be written (status.json says which)
""" + INTERRUPTED_HELP,
}

EXAMPLES = """examples:
  drake-riskview run --scenario my_scene.yaml --out runs/mine
  drake-riskview run --set camera.width=80 --set camera.height=60 --set nbv.enabled=false
  drake-riskview run --scenario-text "{robot: {speed: 0.3}, loop: {max_wall_time: 60}}"
  drake-riskview run --meshcat --meshcat-keep     # the live view stays up after the run (Ctrl-C)
  drake-riskview config --scenario tiny_room --set robot.speed=0.3 --preset paper
  drake-riskview graphviz --scenario tiny_room --out loop.dot
  drake-riskview run --drive-only --frames 8
  drake-riskview status runs/tiny
  drake-riskview benchmark --quick --seeds 1"""

# Imported at start-up with signals held back (an interrupt inside a C extension's import
# surfaces as "ImportError: initialization failed").
HEAVY_MODULES = {
    "loop": ("torch", "pydrake.systems.analysis", "drake_riskview.run", "drake_riskview.loop",
             "drake_riskview.cores", "drake_riskview.systems.builder", "drake_riskview.viz"),
    "drive": ("torch", "drake_riskview.robot", "drake_riskview.groundtruth", "drake_riskview.figures"),
}
DRIVEN_RGBA = (0.0, 0.6, 0.9, 1.0)  # the drive-only path in topdown.png (not a loop path colour)
KEEP_SERVING_POLL_S = 0.5  # --meshcat-keep: seconds per sleep while serving (a signal ends it)


def reference_poses(waypoints, step: float, start_yaw: float):
    """Base poses [K, 3] (x, y, yaw; metres, radians) every `step` metres along the straight
    segments between `waypoints` [M, 2|3], heading along each segment (the first pose uses
    `start_yaw`); waypoints themselves are included."""

    w = np.asarray(waypoints, dtype=float)[:, :2]
    if step <= 0:
        raise ValueError(f"step must be positive metres, got {step}")
    poses = [(w[0, 0], w[0, 1], start_yaw)]
    for a, b in itertools.pairwise(w):
        d = b - a
        length = float(np.hypot(*d))
        if length < 1e-9:
            continue
        yaw = math.atan2(d[1], d[0])
        n = max(1, math.ceil(length / step))
        for k in range(1, n + 1):
            p = a + d * (k / n)
            poses.append((p[0], p[1], yaw))
    return np.asarray(poses)


def _save_png(path: Path, array) -> None:
    with atomic_path(path) as tmp:
        Image.fromarray(array).save(tmp, format="PNG")


def depth_to_png16(depth):
    """Depth [H, W] metres -> uint16 millimetres; invalid (0, inf, NaN) -> 0."""
    d = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0)
    return np.clip(np.rint(d * 1000.0), 0, np.iinfo(np.uint16).max).astype(np.uint16)


def _render_along(rig, poses, keep: set, out_dir: Path, *, progress: bool,
                  desc: str) -> tuple[list, list]:
    """Render RGB-D at each pose [K, 3] (x, y, yaw), save the frames whose index is in `keep`;
    -> (render seconds per frame, valid-depth fraction per frame)."""
    render_times, valid = [], []
    bar = ProgressBar(len(poses), desc=desc, unit="frame", enabled=progress)
    for k, (x, y, yaw) in enumerate(poses):
        t0 = time.perf_counter()
        rgb, depth, _ = rig.render(x, y, yaw)
        render_times.append(time.perf_counter() - t0)
        valid.append(float(np.mean(np.isfinite(depth) & (depth > 0))))
        if k in keep:
            _save_png(out_dir / "frames" / f"rgb_{k:04d}.png", rgb)
            _save_png(out_dir / "frames" / f"depth_{k:04d}.png", depth_to_png16(depth))
        bar.advance_to(k + 1)
    bar.close()
    return render_times, valid


def run_drive(scenario, out_dir: Path, *, frames: int = 4, progress: bool = True) -> dict:
    """The drive-only job on `scenario` (see the module docstring); returns the metrics."""
    from drake_riskview.robot import RgbdRig

    t_start = time.perf_counter()
    write_text(out_dir / "scenario.yaml", dump_scenario(scenario))
    t0 = time.perf_counter()
    rig = RgbdRig(scenario)
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    gt = GroundTruth.from_geometry(rig.geometry())
    sgt = scenario_ground_truth(scenario, gt)
    t_gt = time.perf_counter() - t0

    step = scenario.robot.speed * scenario.loop.capture_period
    poses = reference_poses(scenario.reference_waypoints, step, scenario.start_yaw)
    keep = set(np.linspace(0, len(poses) - 1, min(frames, len(poses))).round().astype(int).tolist())
    render_times, valid = _render_along(rig, poses, keep, out_dir, progress=progress,
                                        desc=f"drive {scenario.name}")

    ref = np.asarray(scenario.reference_waypoints, float)[:, :2]
    topdown_figure(
        out_dir / "topdown.png", sgt.grid, sgt.occupied,
        paths={"reference": ref, "shortest": sgt.shortest.path, "driven": poses[:, :2]},
        colors={"driven": DRIVEN_RGBA},
        title=f"{scenario.name}: ground truth (robot radius {scenario.robot.radius:g} m)",
    )
    clearance = gt.body_clearance(poses[:, :2], scenario.robot.body_z_min, scenario.robot.body_z_max,
                                  scenario.scene.gt_height_step)
    rt = np.asarray(render_times)
    metrics = {
        "scenario": scenario.name,
        "mode": "drive_reference",
        "shortest_path_length_m": sgt.shortest.length,
        "reference_length_m": polyline_length(ref),
        "driven_length_m": polyline_length(poses[:, :2]),
        "driven_min_clearance_m": float(clearance.min()),
        "frames_rendered": len(poses),
        "frames_saved": sorted(keep),
        "image_size": [scenario.camera.width, scenario.camera.height],
        "render_time_per_frame_s": float(rt.mean()),
        "render_time_per_frame_median_s": float(np.median(rt)),
        "valid_depth_fraction_mean": float(np.mean(valid)),
        "build_time_s": t_build,
        "ground_truth_time_s": t_gt,
        "grid_shape": list(sgt.grid.shape),
        "grid_spacing_m": sgt.grid.spacing,
        "wall_time_s": time.perf_counter() - t_start,
    }
    write_json(out_dir / "metrics.json", metrics)
    return metrics


def set_override(item: str) -> tuple[str, str]:
    """``--set key.path=value`` as a (where, YAML text) scenario override; the value is YAML
    (``0.3``, ``true``, ``[1, 2]``, ``abc``). ConfigError when the item is not key.path=value."""
    where = f"--set {cut(item)}"
    key, sep, value = item.partition("=")
    parts = key.strip().split(".")
    if not sep or not all(parts):
        raise ConfigError(f"{where}: write key.path=value, e.g. --set robot.speed=0.4")
    node = parse_yaml_strict(value, where)
    for part in reversed(parts):
        node = {part: node}
    return where, yaml.safe_dump(node)


def scenario_from_args(args):
    """The scenario file (default: the default apartment) with the ``--scenario-text`` and
    ``--set`` overrides of `args` layered on it, in that order."""

    texts = [(f"--scenario-text #{i + 1}", t) for i, t in enumerate(args.scenario_text)]
    texts += [set_override(item) for item in args.set]
    return load_scenario(args.scenario or DEFAULT_SCENARIO, overrides=texts, preset=args.preset)


def _import_heavy(job: str) -> None:
    for name in HEAVY_MODULES[job]:
        importlib.import_module(name)


def _summary(m: dict) -> str:
    def fmt(v):
        return "n/a" if v is None else f"{v:.3f}"

    return (f"{m.get('status')}: {m.get('reason')}\n  goal reached {m.get('goal_reached')}, "
            f"collisions {m.get('collisions')}, min clearance {fmt(m.get('min_clearance_m'))} m\n"
            f"  path {fmt(m.get('path_length_m'))} m vs shortest {fmt(m.get('shortest_path_length_m'))} m; "
            f"AV@R safety mean {fmt(m.get('safety_avar_mean_m'))} m vs shortest "
            f"{fmt(m.get('shortest_safety_avar_mean_m'))} m; wall {m['wall_time_s']:.1f} s\n"
            f"  NBV views {m.get('nbv_views')}, EIG gain over the nominal view "
            f"{fmt(m.get('eig_gain_pct'))} % (summed), {fmt(m.get('eig_gain_median_pct'))} % "
            f"(median per waypoint)")


def _report_end(code: int, failures: list, folder) -> int:
    """Log the failed writes, print the output folder (stdout), return the exit code."""
    for f in failures:
        log.error("drake-riskview: %s", f)
    print(folder.path)
    return int(code)


def _closed_loop(scenario, geometry, folder, args, meshcat) -> int:
    from drake_riskview.run import run_scenario

    m = run_scenario(scenario, folder, meshcat=meshcat, progress=not args.no_progress,
                     graphviz=args.graphviz, meshcat_port=args.meshcat_port, geometry=geometry)
    log.info("%s", _summary(m))
    if m["status"] == RunState.FAILED.value and m["reason"] not in m["write_failures"]:
        log.error("drake-riskview: %s", m["reason"])
    return _report_end(m["exit_code"], m["write_failures"], folder)


def _drive(scenario, folder, args) -> int:
    """The drive-only job in the locked `folder`, with the same status file and exit codes as
    the closed loop."""
    status = RunStatus(scenario=scenario.name, out_dir=str(folder.path), mode="drive_reference")
    t0 = time.perf_counter()
    try:
        rf.write_status(folder.path, status)
        metrics = run_drive(scenario, folder.path, frames=args.frames, progress=not args.no_progress)
        status.state = RunState.DONE
        log.info("shortest path %.2f m, reference %.2f m, %d frames at %.1f ms/frame, wall %.1f s",
                 metrics["shortest_path_length_m"], metrics["reference_length_m"],
                 metrics["frames_rendered"], 1000 * metrics["render_time_per_frame_s"],
                 metrics["wall_time_s"])
    except KeyboardInterrupt as e:
        status.set_state(RunState.INTERRUPTED, interrupts.describe(e))
        log.warning("interrupted (%s); partial outputs in %s", status.reason, folder.path)
    except Exception as e:
        rf.record_failure(status, e, setup=True)
        if status.reason not in status.write_failures:  # those are logged at the end
            log.error("drake-riskview: %s", status.reason)
        log.debug("%s", "".join(status.errors))
    status.wall_time_s = time.perf_counter() - t0
    return _report_end(rf.finish_status(folder.path, status), status.write_failures, folder)


def _checked_input(scenario, args):
    """The scene's geometry with its start and goal checked (`loop.checked_geometry`) after
    the arguments that cannot be checked by argparse; RiskviewError for bad input."""
    from drake_riskview.loop import checked_geometry
    from drake_riskview.viz import check_meshcat_port

    if args.meshcat_port is not None:
        check_meshcat_port(args.meshcat_port)
    return checked_geometry(scenario)


def _start_up(args):
    """Load and check the scenario (its scene's start and goal included: `loop.checked_geometry`)
    and the arguments, then take the output folder and import the job's modules, with signals
    held back; -> (scenario, its SceneGeometry or None, RunFolder). Bad input raises before the
    folder (and its archive) is touched. An interrupt meanwhile is recorded in the folder (when
    it was taken), which is released, and raised again."""
    folder = None
    try:
        with interrupts.deferred():
            scenario = scenario_from_args(args)
            out = Path(args.out) if args.out else Path("runs") / scenario.name
            rf.check_not_in_use(out)  # at once, before the scene is parsed
            geometry = _checked_input(scenario, args)
            folder = rf.open_run_folder(out)
            _import_heavy("drive" if args.drive_only else "loop")
        return scenario, geometry, folder
    except BaseException as e:
        if folder is not None:
            if isinstance(e, KeyboardInterrupt):
                status = RunStatus(scenario=scenario.name, out_dir=str(folder.path))
                status.set_state(RunState.INTERRUPTED, interrupts.describe(e))
                rf.finish_status(folder.path, status)
            folder.release()
        raise


def _live_view(args):
    """What the run's `meshcat` is: False, True (a server for the run), or with --meshcat-keep a
    server started here, which outlives the run."""
    if not args.meshcat_keep:
        return args.meshcat
    from drake_riskview import viz

    return viz.start_meshcat(viz.DEFAULT_MESHCAT_PORT if args.meshcat_port is None else args.meshcat_port)


def serve_until_interrupt(meshcat) -> None:
    """Keep `meshcat` serving (its server runs on its own thread) until SIGINT / SIGTERM."""
    sys.stdout.flush()  # the output folder reaches a pipe now, not at exit
    log.info("Meshcat: still serving %s after the run; Ctrl-C to stop", meshcat.web_url())
    try:
        while True:
            time.sleep(KEEP_SERVING_POLL_S)
    except KeyboardInterrupt:
        log.info("Meshcat: stopped")


def cmd_run(args) -> int:
    """``drake-riskview run``: start up (`_start_up`), then the closed loop or the drive-only job;
    with --meshcat-keep the live view serves on after a run that was not interrupted, until
    SIGINT / SIGTERM (the exit code stays the run's)."""
    for flag in ("graphviz", "meshcat_keep"):
        if getattr(args, flag) and args.drive_only:
            log.error("drake-riskview: --%s is for the closed loop; drop --drive-only",
                      flag.replace("_", "-"))
            return ExitCode.BAD_INPUT
    scenario, geometry, folder = _start_up(args)
    with folder:
        if args.drive_only:
            return _drive(scenario, folder, args)
        meshcat = _live_view(args)
        code = _closed_loop(scenario, geometry, folder, args, meshcat)
    if args.meshcat_keep and code != ExitCode.INTERRUPTED:  # a Ctrl-C during the run ends both
        serve_until_interrupt(meshcat)
    return code


def cmd_config(args) -> int:
    """``drake-riskview config``: the effective scenario (the file, every --scenario-text, every
    --set, the --preset) as YAML on stdout, which `load_scenario(data=...)` reads back."""
    sys.stdout.write(dump_scenario(scenario_from_args(args)))
    return ExitCode.OK


def cmd_graphviz(args) -> int:
    """``drake-riskview graphviz``: the closed loop's Diagram for the scenario, built as `run`
    builds it (scene parsed, start and goal checked), as Graphviz text; nothing is simulated."""
    scenario = scenario_from_args(args)
    with interrupts.deferred():
        _import_heavy("loop")
    from drake_riskview.loop import diagram_graphviz

    text = diagram_graphviz(scenario)
    if not args.out:
        sys.stdout.write(text)
        return ExitCode.OK
    try:
        write_text(args.out, text)
    except OutputWriteError as e:
        log.error("drake-riskview: %s", e)
        return ExitCode.STAGE_FAILED
    print(Path(args.out).resolve())
    return ExitCode.OK


def cmd_benchmark(args) -> int:
    """``drake-riskview benchmark``: scenes × seeds of closed-loop runs and the paper's tables."""
    from drake_riskview.evaluation.benchmark import run_benchmark
    from drake_riskview.evaluation.spec import load_spec
    from drake_riskview.evaluation.sweep import benchmark_exit_code

    spec = load_spec(args.spec)
    out_dir = Path(args.out) if args.out else Path("runs") / f"benchmark_{spec.name}"
    res = run_benchmark(spec, out_dir, seeds=args.seeds, quick=args.quick, ray_address=args.ray,
                        ray_workers=args.ray_workers, progress=not args.no_progress)
    n_fail = sum(r.get("status") != RunState.GOAL_REACHED.value for r in res["records"])
    log.info("%d runs, %d not reaching the goal or with errors; tables in %s",
             len(res["records"]), n_fail, out_dir)
    print(out_dir.resolve())
    return benchmark_exit_code(res["records"] + res["diagnosis"])


def cmd_status(args) -> int:
    """``drake-riskview status DIR``: the run's (or benchmark's) state, how far it got, whether
    it is stale."""
    st = rf.folder_status(args.dir)
    age = st.get("heartbeat_age_s")
    alive = (f"pid {'?' if st.get('pid') is None else st['pid']} on {st.get('host') or '?'}"
             + ("" if age is None else f", heartbeat {age:.0f} s ago"))
    if st["stale"]:
        line = (f"stale: status says {st.get('state')!r} but its process ({alive}) is gone (killed?); "
                f"the next run into this folder archives it")
    else:
        line = f"{st.get('state')}: {st.get('reason') or '-'} ({alive})"
    print(line)
    if st.get("mode") == "benchmark":
        print(f"{st.get('done')} of {st.get('jobs')} jobs ended, {st.get('failed')} failed")
    if st.get("exit_code") is not None:
        print(f"exit code {st['exit_code']}")
    for f in st.get("write_failures") or []:
        print(f"not written: {f}")
    return rf.ExitCode.OK


def count_arg(minimum: int):
    """An argparse type: a whole number >= `minimum` (anything else exits 2 with its message)."""
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            n = None
        if n is None or n < minimum:
            raise argparse.ArgumentTypeError(f"must be a whole number >= {minimum}, got {text!r}")
        return n

    return parse


def _common(parser: argparse.ArgumentParser) -> None:
    g = parser.add_mutually_exclusive_group()
    g.add_argument("-v", "--verbose", action="store_true", help="more log lines (debug)")
    g.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors (progress bars stay)")


def _scenario_args(parser: argparse.ArgumentParser) -> None:
    """The scenario and its overrides (`scenario_from_args`)."""
    parser.add_argument("--scenario", help="scenario YAML or shipped name, e.g. tiny_room (default: default_apartment)")
    parser.add_argument("--scenario-text", action="append", default=[], metavar="YAML",
                        help="YAML overrides layered on the scenario (repeatable; before --set)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE",
                        help="override one field, e.g. --set robot.speed=0.3 (repeatable; value is YAML)")
    parser.add_argument("--preset", choices=[p.value for p in Preset], default=Preset.DEFAULT.value,
                        help="values layered over the scenario last: 'paper' = the paper's (see "
                             "docs/paper_vs_defaults.md), 'default' = the scenario's own")


def _add_parser(sub, name: str, **kw) -> argparse.ArgumentParser:
    """A subcommand's parser whose --help ends with its exit codes."""
    epilog = "\n\n".join(filter(None, (kw.pop("epilog", ""), EXIT_CODES_HELP[name])))
    return sub.add_parser(name, epilog=epilog, formatter_class=argparse.RawDescriptionHelpFormatter, **kw)


def register_run(sub) -> None:
    r = _add_parser(sub, "run", help="run the main job on a scenario and write its outputs",
                    description="Run Algorithm 1 (or --drive-only) on a scenario into an output folder.",
                    epilog=EXAMPLES)
    _scenario_args(r)
    r.add_argument("--out", help="output folder (default: runs/<scenario name>)")
    r.add_argument("--frames", type=count_arg(0), default=4, help="number of RGB/depth frames to save (--drive-only)")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--meshcat", action="store_true",
                   help="live Meshcat view (its URL on stderr) + meshcat.html")
    r.add_argument("--meshcat-keep", action="store_true",
                   help="--meshcat, and keep serving the live view after the run until Ctrl-C")
    r.add_argument("--graphviz", metavar="FILE", help="write the closed loop's Diagram as Graphviz "
                                                      "text (without a run: drake-riskview graphviz)")
    r.add_argument("--meshcat-port", type=int, help="the live view's port (default 7000; taken: a free one)")
    r.add_argument("--drive-only", action="store_true",
                   help="only drive along the reference path and save frames (no closed loop)")
    _common(r)
    r.set_defaults(func=cmd_run)


def register_config(sub) -> None:
    c = _add_parser(sub, "config", help="print the effective scenario (after overrides) as YAML",
                    description="Print the scenario as a run would use it (the file, every "
                                "--scenario-text, every --set, the --preset) as YAML; nothing is run.")
    _scenario_args(c)
    _common(c)
    c.set_defaults(func=cmd_config)


def register_graphviz(sub) -> None:
    g = _add_parser(sub, "graphviz", help="write the closed loop's Diagram (Graphviz) without running it",
                    description="Build the closed loop's Diagram for a scenario as `run` does and "
                                "write it as Graphviz text (stdout, or --out); nothing is simulated.")
    _scenario_args(g)
    g.add_argument("--out", metavar="FILE", help="write the text here (and print the path) instead of stdout")
    _common(g)
    g.set_defaults(func=cmd_graphviz)


def register_benchmark(sub) -> None:
    b = _add_parser(sub, "benchmark", help="run a benchmark (scenes x seeds) and write the paper's tables")
    b.add_argument("--spec", help="benchmark spec YAML or shipped name, e.g. quick (default: paper)")
    b.add_argument("--out", help="output folder (default: runs/benchmark_<spec name>)")
    b.add_argument("--seeds", type=count_arg(1), help="number of seeds per scene (default: the spec's list)")
    b.add_argument("--ray", metavar="ADDRESS",
                   help="run each job as a Ray task on this cluster ('local' starts one here)")
    b.add_argument("--ray-workers", type=count_arg(1), default=2, help="CPUs of a --ray local cluster")
    b.add_argument("--quick", action="store_true", help="short settings (the spec's quick_* overrides)")
    b.add_argument("--no-progress", action="store_true", help="no progress bar")
    _common(b)
    b.set_defaults(func=cmd_benchmark)


def register_status(sub) -> None:
    s = _add_parser(sub, "status", help="show a run folder's status (stale when its process was killed)")
    s.add_argument("dir", help="a run's output folder")
    _common(s)
    s.set_defaults(func=cmd_status)


# Each subcommand adds itself to the parser: register(subparsers) adds a parser whose
# defaults hold `func(args) -> exit code`.
def register_plan(sub) -> None:
    from drake_riskview import plan_map

    p = plan_map.register(sub)
    p.epilog, p.formatter_class = EXIT_CODES_HELP["plan"], argparse.RawDescriptionHelpFormatter
    _common(p)


COMMANDS = (register_run, register_config, register_graphviz, register_benchmark, register_status,
            register_plan)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="drake-riskview", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Risk-averse navigation with active perception on Drake: online Gaussian-splat "
                    "map, AV@R risk field, safe A* paths, Fisher-information next-best views.",
        epilog=EXAMPLES + "\n\n" + EXIT_CODES_HELP["run"].replace(
            "exit codes:", "exit codes: (of run; each command's --help lists its own)", 1))
    p.add_argument("--version", action="version", version=f"drake-riskview {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    for register in COMMANDS:
        register(sub)
    return p


class _Logging:
    """The "drake_riskview" logger on stderr for one command: INFO, DEBUG with -v, WARNING with
    -q (progress bars are tqdm's and unaffected)."""

    def __init__(self, args):
        self.level = logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO
        self.handler = logging.StreamHandler(sys.stderr)
        self.handler.setFormatter(logging.Formatter("%(message)s"))

    def __enter__(self):
        # Not propagated: Drake gives the root logger a handler of its own (with Meshcat), which
        # would print every line twice.
        self.before = log.level, log.propagate
        log.addHandler(self.handler)
        log.setLevel(self.level)
        log.propagate = False

    def __exit__(self, *exc):
        log.removeHandler(self.handler)
        log.setLevel(self.before[0])
        log.propagate = self.before[1]


def main(argv=None) -> int:
    """Run one command; bad input (scenario, arguments, output folder) exits 2 with one line,
    never a traceback; SIGINT / SIGTERM exit 130."""

    with interrupts.handled():
        args = build_parser().parse_args(argv)
        with _Logging(args):
            try:
                return int(args.func(args))
            except RiskviewError as e:
                log.error("drake-riskview: %s", e)
                return 2
            except KeyboardInterrupt as e:
                log.warning("interrupted (%s)", interrupts.describe(e))
                return 130


if __name__ == "__main__":
    sys.exit(main())
