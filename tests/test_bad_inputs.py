"""The bad-input table: every case is run here (the error class and a fragment of its message
must match), and docs/bad_inputs.md is generated from the same table. Cases with an exit code
are also run through the command line (in this process: `cli.main`), which must exit with that
code and print the message.

Regenerate the document after changing a case:
    python tests/test_bad_inputs.py
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
import torch

from drake_riskview import avar, cli, plan_map, planning, risk_field, runfolder, scenes, splats, viz
from drake_riskview.config import MODELS_DIR, SCENARIOS_DIR, PlanningConfig, RiskConfig, load_scenario
from drake_riskview.errors import ConfigError, InputError, MapFileError, RunFolderError, SceneError
from drake_riskview.evaluation.spec import load_spec
from drake_riskview.grid import GridSpec

DOC = Path(__file__).resolve().parent.parent / "docs" / "bad_inputs.md"
WAYPOINTS = "reference_waypoints: [[0.6, 1.0], [3.4, 1.6]]\n"
TINY = str(SCENARIOS_DIR / "tiny_room.yaml")


@dataclass(frozen=True)
class Case:
    """One bad input: what is passed (for the table), how (call(tmp_dir)), and the error."""

    input: str
    call: Callable[[Path], object]
    error: type
    message: str  # a fragment of the message (plain text, not a pattern)
    exit_code: str = ""  # the CLI's exit code, for inputs the command line can be given
    argv: Callable[[Path], list] | None = None  # the command line giving this input, when cheap


def scenario(yaml: str) -> Callable[[Path], object]:
    """A call loading the scenario `yaml` (the two waypoints are added unless it sets them)."""
    text = yaml if "reference_waypoints" in yaml else WAYPOINTS + yaml
    return lambda tmp: load_scenario(data=text)


def _run_argv(*args: str) -> Callable[[Path], list]:
    """`drake-riskview run` on the tiny room into tmp/out with extra arguments."""
    return lambda tmp: ["run", "--scenario", TINY, "--out", str(tmp / "out"), "--no-progress", *args]


def scenario_case(input: str, yaml: str, message: str) -> Case:
    """A bad scenario: loaded directly, and given to the CLI as --scenario-text over the tiny room."""
    text = yaml if "reference_waypoints" in yaml else WAYPOINTS + yaml
    return Case(input, scenario(yaml), ConfigError, message, "2", _run_argv("--scenario-text", text))


def _set_case(item: str, message: str, *more: str) -> Case:
    """A bad `--set` override on the tiny room."""
    return Case(f"`--set {item}`{' ' + ' '.join(more) if more else ''}",
                lambda tmp: load_scenario(TINY, overrides=[cli.set_override(item)]), ConfigError, message,
                "2", _run_argv("--set", item, *more))


def _out_file(tmp: Path) -> Path:
    (tmp / "out").write_text("not a folder\n")
    return tmp / "out"


def _out_with_files(tmp: Path) -> Path:
    (tmp / "out").mkdir(exist_ok=True)
    (tmp / "out" / "notes.txt").write_text("mine\n")
    return tmp / "out"


def _finished_run(tmp: Path) -> Path:
    (tmp / "out").mkdir(exist_ok=True)
    (tmp / "out" / "status.json").write_text('{"state": "goal_reached", "finished": true}\n')
    return tmp / "out"


START_IN_CRATE = "reference_waypoints=[[2.0, 1.75], [3.4, 1.6]]"


def _start_in_crate(tmp: Path):
    from drake_riskview.loop import checked_geometry

    return checked_geometry(load_scenario(TINY, overrides=[cli.set_override(START_IN_CRATE)]))


def _symlink_loop(tmp: Path) -> Path:
    (tmp / "loop_a").symlink_to(tmp / "loop_b")
    (tmp / "loop_b").symlink_to(tmp / "loop_a")
    return tmp / "loop_a"


def _status_file(text: str) -> Callable[[Path], Path]:
    def make(tmp: Path) -> Path:
        (tmp / "out").mkdir(exist_ok=True)
        (tmp / "out" / "status.json").write_text(text)
        return tmp / "out"
    return make


def status_case(input: str, text: str, message: str) -> Case:
    """`drake-riskview status` on a folder whose status.json holds `text`."""
    make = _status_file(text)
    return Case(input, lambda tmp: runfolder.folder_status(make(tmp)), RunFolderError, message, "2",
                lambda tmp: ["status", str(make(tmp))])


def _folder_in_use(tmp: Path):
    with runfolder.open_run_folder(tmp / "out"):
        runfolder.open_run_folder(tmp / "out")


def _with_setup(setup: Callable[[Path], object], argv: Callable[[Path], list]) -> Callable[[Path], list]:
    return lambda tmp: (setup(tmp), argv(tmp))[1]


def _spec_file(tmp: Path, text: str) -> Path:
    (tmp / "spec.yaml").write_text(text)
    return tmp / "spec.yaml"


def spec_case(input: str, text: str, message: str) -> Case:
    """A bad benchmark spec: loaded directly, and given to `drake-riskview benchmark`."""
    return Case(input, lambda tmp: load_spec(_spec_file(tmp, text)), ConfigError, message,
                "2", lambda tmp: ["benchmark", "--spec", str(_spec_file(tmp, text)), "--out",
                                  str(tmp / "bench"), "--no-progress"])


TINY_SPEC_SCENE = "{name: %s, scenario: package://drake_riskview/scenarios/tiny_room.yaml}"
LONG_LIST = "[" + ", ".join(str(i) for i in range(10000)) + "]"


def _splat_set() -> risk_field.SplatSet:
    cfg = RiskConfig(prune_dominated=False)
    return risk_field.SplatSet(np.zeros((1, 3)), [[0.1]], [1.0], None, cfg, ground=False)


def _tiny_map() -> splats.GaussianMap:
    return splats.GaussianMap(torch.zeros(2, 3), torch.full((2, 1), -3.0), torch.zeros(2), torch.zeros(2, 3))


def _save_map(change: Callable[[splats.GaussianMap], None]) -> Callable[[Path], object]:
    def call(tmp: Path):
        g = _tiny_map()
        change(g)
        return splats.save_ply(g, tmp / "map.ply")
    return call


def _edited_ply(old: bytes, new: bytes) -> Callable[[Path], object]:
    """Load a valid saved map whose bytes have `old` replaced by `new`."""
    def call(tmp: Path):
        g = _tiny_map()
        g.background = [0.5, 0.5, 0.5]
        splats.save_ply(g, tmp / "map.ply")
        raw = (tmp / "map.ply").read_bytes()
        assert old in raw
        (tmp / "bad.ply").write_bytes(raw.replace(old, new))
        return splats.load_ply(tmp / "bad.ply")
    return call


def _ply_with(column: str, value: float) -> Callable[[Path], object]:
    """Load a binary 3DGS .ply of two splats whose `column` holds `value` in the first row."""
    names = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
             "rot_0", "rot_1", "rot_2", "rot_3"]

    def call(tmp: Path):
        rows = np.zeros((2, len(names)), "<f4")
        rows[:, names.index("rot_0")] = 1.0
        rows[:, names.index("scale_0"):names.index("scale_2") + 1] = -3.0
        rows[0, names.index(column)] = value
        header = ("ply\nformat binary_little_endian 1.0\nelement vertex 2\n"
                  + "".join(f"property float {n}\n" for n in names) + "end_header\n")
        (tmp / "m.ply").write_bytes(header.encode() + rows.tobytes())
        return splats.load_ply(tmp / "m.ply")
    return call


def _empty_map_plan(tmp: Path):
    splats.save_ply(splats.GaussianMap.empty(), tmp / "empty.ply")
    return plan_map.load_splat_map(tmp / "empty.ply")


_COPY_NAMES = {"z": "z_up", "y": "y_up", "-y": "y_down"}


def _nbv(**cfg) -> Callable[[Path], object]:
    """`nbv.select_view` on a small synthetic room with NbvConfig(**cfg)."""
    def call(tmp: Path):
        from drake_riskview.camera import PinholeCamera
        from drake_riskview.config import NbvConfig
        from drake_riskview.nbv import select_view

        g = splats.random_room_map(50, seed=0)
        camera = PinholeCamera.from_fov(16, 12, math.radians(60.0))
        return select_view(g, [3.0, 2.5], 0.0, camera, np.eye(4), np.ones(50, bool), np.ones(50), NbvConfig(**cfg))
    return call


def _tiny_copy(tmp: Path, up: str) -> Path:
    """The tiny room's map written with up axis `up` (p_M = Rᵀ p_W, R = R_ZUP_FROM[up])."""
    R = torch.as_tensor(plan_map.R_ZUP_FROM[plan_map.UpAxis(up)], dtype=torch.float32)
    g = splats.load_ply(MODELS_DIR / "maps" / "tiny_room.ply")
    path = tmp / f"room_{_COPY_NAMES[up]}.ply"
    splats.save_ply(splats.GaussianMap(g.means @ R, g.log_scales, g.opacity_logits, g.sh0, g.sh_rest), path)
    return path


def _aligned(map_up: str, up: str, X_WM=(0.0,) * 6) -> Callable[[Path], object]:
    """Load the tiny room's map written with `map_up` and align it with --up `up`, --X_WM `X_WM`."""
    return lambda tmp: plan_map.load_aligned_map(_tiny_copy(tmp, map_up), plan_map.map_alignment(up, 1.0, X_WM),
                                                 load_scenario("tiny_room"))


def _plan_argv(map_up: str, *flags: str) -> Callable[[Path], list]:
    """`drake-riskview plan` on the tiny room's map written with `map_up`."""
    return lambda tmp: ["plan", "--map", str(_tiny_copy(tmp, map_up)), "--start", "0.6,1.0", "--goal", "3.4,1.6",
                        "--scenario", "tiny_room", "--out", str(tmp / "plan"), "--no-meshcat", *flags]


def _file(name: str, data: bytes) -> Callable[[Path], Path]:
    def write(tmp: Path) -> Path:
        (tmp / name).write_bytes(data)
        return tmp / name
    return write


_NOT_A_MAP = _file("map.txt", b"x y z\n0 0 0\n")
_CUT_SPLAT = _file("cut.splat", bytes(33))
_ONE_CHUNK_FOR_300 = _file("few_chunks.ply", (
    "ply\nformat binary_little_endian 1.0\nelement chunk 1\n"
    + "".join(f"property float {m}_{a}\n" for m in ("min", "max") for a in "xyz")
    + "".join(f"property float {m}_scale_{a}\n" for m in ("min", "max") for a in "xyz")
    + "element vertex 300\n"
    + "".join(f"property uint packed_{m}\n" for m in ("position", "rotation", "scale", "color"))
    + "end_header\n").encode() + bytes(12 * 4 + 300 * 16))


def _nan_vertex_mesh(tmp: Path):
    (tmp / "room.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv nan 1 1\nf 1 2 3\nf 2 3 4\n")
    return scenes.repaired_mesh_obj(tmp / "room.obj")


def _aliased_directives(tmp: Path):
    (tmp / "s.dmd.yaml").write_text("directives:\n- &d {add_model: {name: a, file: x.sdf}}\n- *d\n")
    sc = load_scenario(data=WAYPOINTS + f"scene: {{kind: sdf, file: '{tmp / 's.dmd.yaml'}'}}\n")
    return scenes.scene_model_files(sc)


GRID2 = GridSpec((0.0, 0.0), 0.1, (10, 10))
FREE2 = np.ones((10, 10), bool)

CASES = [
    # -- scenarios (config.load_scenario / validate_scenario) --------------------------------
    scenario_case("`loop: {max_sim_time: -1}`", "loop: {max_sim_time: -1}\n",
                  "loop.max_sim_time must be > 0, got -1.0"),
    scenario_case("`loop: {frontier_reach: 0.3}`", "loop: {frontier_reach: 0.3}\n",
                  "no safe cell would be a frontier; raise it above 0.321 m"),
    scenario_case("`robot: {radius: .nan}`", "robot: {radius: .nan}\n",
                  "robot.radius must be a finite number, got nan"),
    scenario_case("`planning: {gamma: .nan}`", "planning: {gamma: .nan}\n",
                  "planning.gamma must be a finite number"),
    scenario_case("`risk: {grid_spacing: .inf}`", "risk: {grid_spacing: .inf}\n",
                  "risk.grid_spacing must be a finite number"),
    scenario_case("`reference_waypoints: [[0, 0], [1, .nan]]`", "reference_waypoints: [[0, 0], [1, .nan]]\n",
                  "reference_waypoints[1][1] must be a finite number"),
    scenario_case("`robot: {speed: 0}`", "robot: {speed: 0}\n",
                  "robot.speed must be > 0"),
    scenario_case("`render: {max_alpha: 1.5}`", "render: {max_alpha: 1.5}\n",
                  "render.max_alpha must be in [0, 1]"),
    scenario_case("`camera: {width: abc}`", "camera: {width: abc}\n",
                  "camera.width must be a number (int), got 'abc'"),
    scenario_case("`camera: {fov_y: abc}`", "camera: {fov_y: abc}\n",
                  "camera.fov_y must be a number (float), got 'abc'"),
    scenario_case("`camera: {width: 1.5}`", "camera: {width: 1.5}\n",
                  "camera.width must be a whole number (int), got 1.5"),
    scenario_case("`risk: {epsilonn: 0.1}` (unknown key)", "risk: {epsilonn: 0.1}\n",
                  "risk.epsilonn is not a field of RiskConfig"),
    scenario_case("`name: a` twice (duplicate key)", "name: a\nname: b\n",
                  "duplicate key 'name' at line 3 (first at line 2)"),
    scenario_case("`robot: [1, 2` (malformed YAML)", "robot: [1, 2\n",
                  "malformed YAML"),
    scenario_case("a waypoint outside `scene.bounds_min/max`", "scene: {bounds_min: [0, 0], bounds_max: [2, 2]}\n",
                  "reference waypoint 1 [3.4, 1.6] lies outside the scene bounds"),
    scenario_case("`camera: {width: 8000, height: 6000}`", "camera: {width: 8000, height: 6000}\n",
                  "camera.width/height (8000x6000, fov_y 1.05 rad): the renderer's pair lists would need"),
    scenario_case("`camera: {width: 2000, height: 1500}`", "camera: {width: 2000, height: 1500}\n",
                  "above resources.max_memory_gib = 8"),
    scenario_case("`camera: {fov_y: 2.967}` (170°) at 160x120", "camera: {fov_y: 2.967}\n",
                  "camera.width/height (160x120, fov_y 2.97 rad)"),
    scenario_case("`risk: {grid_spacing: 1.0e-4}`", "risk: {grid_spacing: 1.0e-4}\n",
                  "risk.grid_spacing (0.0001 m over"),
    scenario_case("`scene: {bounds_min: [0, 0], bounds_max: [1.0e5, 1.0e5]}`", "scene: {bounds_min: [0, 0], bounds_max: [1.0e5, 1.0e5]}\n",
                  "risk.grid_spacing (0.1 m over an x-y extent of 100000x100000 m): the risk grid would need"),
    scenario_case("`mapping: {max_splats: 100000000}`", "mapping: {max_splats: 100000000}\n",
                  "mapping.max_splats (100000000): the splat map would need"),
    scenario_case("a YAML anchor and alias (`robot: &r {...}`, `*r`)",
                  "robot: &r {radius: 0.25}\nnbv: {enabled: false}\nrisk: *r\n",
                  "YAML anchors and aliases (&name, *name) are not accepted (line 2); write the values out"),
    scenario_case("`camera: {width: [0, 1, ..., 9999]}` (a long value, echoed cut short)",
                  f"camera: {{width: {LONG_LIST}}}\n",
                  "camera.width must be a number (int), got [0, 1, 2, 3, 4, 5, 6, 7, ...]"),
    scenario_case("`name: /tmp/x` (a path, not a name)", "name: /tmp/x\n",
                  "name is '/tmp/x'; use a plain name (no '/', '\\' or '..': it names a folder of its own)"),
    scenario_case("`scene.file: package://drake_riskview/../../x.sdf`",
                  "scene: {kind: sdf, file: 'package://drake_riskview/../../x.sdf'}\n",
                  "outside the package's models/ folder"),
    scenario_case("`sensing: {profile: kinect}`", "sensing: {profile: kinect}\n",
                  "sensing.profile is 'kinect'; use ideal or rgbd_realistic"),
    scenario_case("`sensing: {depth_dropout: 1.5}`", "sensing: {depth_dropout: 1.5}\n",
                  "sensing.depth_dropout must be in [0, 1], got 1.5"),
    scenario_case("`sensing: {odometry_xy_std: abc}`", "sensing: {odometry_xy_std: abc}\n",
                  "sensing.odometry_xy_std must be a number (float), got 'abc'"),
    scenario_case("`sensing: {depth_max_incidence: 2.0}`", "sensing: {depth_max_incidence: 2.0}\n",
                  "sensing.depth_max_incidence must be at most pi/2 radians (0 = no limit)"),
    scenario_case("`sensing: {profile: rgbd_realistic, depth_max_range: 0.3}`",
                  "sensing: {profile: rgbd_realistic, depth_max_range: 0.3}\n",
                  "sensing.depth_max_range (0.3 m) must exceed sensing.depth_min_range (0.4 m)"),
    scenario_case("`nbv: {minibatch_rse: -0.1}`", "nbv: {minibatch_rse: -0.1}\n",
                  "nbv.minibatch_rse must be >= 0, got -0.1"),
    scenario_case("`nbv: {solver: brent}`", "nbv: {solver: brent}\n",
                  "nbv.solver is 'brent'; use bracket, gradient, snopt, ipopt or nlopt"),
    Case("`nbv.select_view` with `NbvConfig(seeds=0)` (the bracket solver)", _nbv(seeds=0), ConfigError,
         "nbv.solver bracket needs nbv.seeds >= 1"),
    Case("`nbv.select_view` with `NbvConfig(minibatch=-5)`", _nbv(minibatch=-5), ConfigError,
         "nbv.minibatch must be >= 0 splats (0 = all)"),
    # -- benchmark specs ---------------------------------------------------------------------
    spec_case("a benchmark spec scene named `../../../x`", f"scenes: [{TINY_SPEC_SCENE % '../../../x'}]\n",
              "scenes[0].name is '../../../x'; use a plain name"),
    spec_case("a benchmark spec named `a/b`", f"name: a/b\nscenes: [{TINY_SPEC_SCENE % 't'}]\n",
              "name is 'a/b'; use a plain name"),
    spec_case("a benchmark spec with YAML aliases", f"scenes: &s [{TINY_SPEC_SCENE % 't'}]\nquick_scenes: *s\n",
              "YAML anchors and aliases (&name, *name) are not accepted (line 1)"),
    spec_case("a benchmark spec whose scene overrides hold an alias",
              f"scenes: [{{name: t, scenario: ../t.yaml, overrides: '{{robot: &r {{radius: 0.3}}}}'}}]\n",
              "scenes[0].overrides: YAML anchors and aliases"),
    spec_case("a benchmark spec with `diagnosis: true` but no NBV variant with its baseline",
              f"diagnosis: true\nvariants: [ours, random]\nscenes: [{TINY_SPEC_SCENE % 't'}]\n",
              "diagnosis: true compares an NBV variant with its baseline (ours with nominal,"),
    # -- command line (overrides, output folder) ----------------------------------------------
    _set_case("name=/tmp/x", "name is '/tmp/x'; use a plain name"),
    _set_case("camera.width=[&a 1, *a]", "YAML anchors and aliases (&name, *name) are not accepted"),
    _set_case("robot.speed=abc", "robot.speed must be a number (float), got 'abc'"),
    _set_case("robot.speed=0", "robot.speed must be > 0, got 0.0", "--drive-only"),
    _set_case("robot.sped=1", "robot.sped is not a field of RobotConfig"),
    _set_case("robotspeed", "write key.path=value"),
    Case("`--out` naming an existing file", lambda tmp: runfolder.open_run_folder(_out_file(tmp)),
         RunFolderError, "is a file; give a folder", "2", _with_setup(_out_file, _run_argv())),
    Case("`--out` a folder holding other files",
         lambda tmp: runfolder.open_run_folder(_out_with_files(tmp)), RunFolderError,
         "holds files that are not a drake-riskview run", "2", _with_setup(_out_with_files, _run_argv())),
    Case("`--out` a folder another run is writing", _folder_in_use, RunFolderError,
         "is in use by another run", "2"),
    Case("`--out` a symlink loop", lambda tmp: runfolder.open_run_folder(_symlink_loop(tmp)), RunFolderError,
         "cannot be resolved (Symlink loop from", "2",
         lambda tmp: ["run", "--scenario", TINY, "--out", str(_symlink_loop(tmp)), "--no-progress"]),
    Case("`benchmark --out` a symlink loop", lambda tmp: runfolder.usable_folder(_symlink_loop(tmp)),
         RunFolderError, "give a folder, not a symlink loop", "2",
         lambda tmp: ["benchmark", "--spec", "quick", "--out", str(_symlink_loop(tmp)), "--no-progress"]),
    Case("`benchmark --out /proc/self/x` (a folder that cannot be made)",
         lambda tmp: runfolder.usable_folder("/proc/self/x"), RunFolderError, "cannot create output folder /proc/",
         "2", lambda tmp: ["benchmark", "--spec", "quick", "--out", "/proc/self/x", "--no-progress"]),
    Case("`run --drive-only --frames -3`", lambda tmp: cli.count_arg(0)("-3"), argparse.ArgumentTypeError,
         "must be a whole number >= 0, got '-3'", "2", _run_argv("--drive-only", "--frames", "-3")),
    Case("`benchmark --seeds 0`", lambda tmp: cli.count_arg(1)("0"), argparse.ArgumentTypeError,
         "must be a whole number >= 1, got '0'", "2", lambda tmp: ["benchmark", "--seeds", "0"]),
    status_case("`status` on a status.json holding a list", "[]\n", "status.json holds [], not a status object"),
    status_case("`status` on a status.json holding `null`", "null\n", "status.json holds None, not a status object"),
    status_case("`status` on a status.json with a string heartbeat",
                '{"state": "running", "heartbeat": "yesterday"}\n', "has heartbeat 'yesterday', not a number"),
    status_case("`status` on a status.json holding `{}`", "{}\n",
                "status.json has state None, not one of starting, running, goal_reached"),
    Case(f"`--set {START_IN_CRATE}` (the start inside the crate) into a finished run's folder",
         _start_in_crate, SceneError, "the start [2.0, 1.75] is inside an obstacle", "2",
         _with_setup(_finished_run, _run_argv("--set", START_IN_CRATE))),
    Case("`run --meshcat-port 70000`", lambda tmp: viz.check_meshcat_port(70000), InputError,
         "Meshcat port must be an integer in 0..65535 (0 = any free port), got 70000", "2",
         _run_argv("--meshcat-port", "70000")),
    # -- scenes ------------------------------------------------------------------------------
    Case("a mesh file with a NaN vertex", _nan_vertex_mesh, SceneError,
         "room.obj has 1 vertices with NaN/inf coordinates"),
    Case("a `.dmd.yaml` scene file with YAML aliases", _aliased_directives, ConfigError,
         "YAML anchors and aliases (&name, *name) are not accepted (line 2)"),
    Case("`scene: {kind: yard, yard_pitch: 4}` (too tight for the largest obstacle beside the lanes)",
         lambda tmp: scenes.scene_model_files(load_scenario(data=WAYPOINTS + "scene: {kind: yard, yard_pitch: 4}")),
         SceneError, "use a pitch of at least 4.05 m"),
    Case("`scene: {kind: yard, yard_size: 10}` (under two cells of the 6 m pitch)",
         lambda tmp: scenes.scene_model_files(load_scenario(data=WAYPOINTS + "scene: {kind: yard, yard_size: 10}")),
         SceneError, "must hold at least two cells"),
    # -- avar --------------------------------------------------------------------------------
    Case("`avar_point_splats` with σ = −0.1",
         lambda tmp: avar.avar_point_splats(np.zeros((1, 3)), np.ones((1, 3)), [[-0.1]], 0.05),
         InputError, "must be >= 0 everywhere"),
    Case("`avar_point_splats` with a NaN query point",
         lambda tmp: avar.avar_point_splats([[np.nan, 0, 0]], np.ones((1, 3)), [[0.1]], 0.05),
         InputError, "p_WQ (query points, metres) contains NaN/inf"),
    Case("`avar_point_splats` with means [N, 2]",
         lambda tmp: avar.avar_point_splats(np.zeros((1, 3)), np.ones((1, 2)), [[0.1]], 0.05),
         InputError, "means (metres) must have shape [*, 3], got [1, 2]"),
    Case("`avar_isotropic` with σ = −1", lambda tmp: avar.avar_isotropic(1.0, -1.0, 0.05), InputError,
         "sigma (std, metres) must be >= 0"),
    Case("`k_factor(1.0)`", lambda tmp: avar.k_factor(1.0), InputError, "epsilon"),
    Case("`quat_to_rotmat_np` with a zero quaternion", lambda tmp: avar.quat_to_rotmat_np(np.zeros((1, 4))),
         InputError, "non-zero"),
    # -- risk_field --------------------------------------------------------------------------
    Case("`min_avar(cap=nan)`", lambda tmp: risk_field.min_avar(np.zeros((1, 3)), _splat_set(), cap=math.nan),
         InputError, "cap (metres) must be a finite number or +inf"),
    Case("`min_avar` with points [M, 2]", lambda tmp: risk_field.min_avar(np.zeros((1, 2)), _splat_set()),
         InputError, "must have shape [*, 3]"),
    Case("`SplatSet` with scales < 0",
         lambda tmp: risk_field.SplatSet(np.zeros((1, 3)), [[-0.1]], [1.0], None, RiskConfig(), ground=False),
         InputError, "splat scales (std in metres, not log-scales) must be >= 0"),
    Case("`SplatSet` with NaN opacity",
         lambda tmp: risk_field.SplatSet(np.zeros((1, 3)), [[0.1]], [np.nan], None, RiskConfig(), ground=False),
         InputError, "splat opacities contains NaN/inf"),
    Case("`dominated` with bucket_size = 0",
         lambda tmp: risk_field.dominated(np.zeros((2, 3)), np.ones(2), np.ones(2), 2.0, 0.0),
         InputError, "bucket_size (metres) must be > 0"),
    Case("`ground_grid` with NaN bounds",
         lambda tmp: risk_field.ground_grid([0, np.nan], [1, 1], RiskConfig(), (0.1, 1.0)),
         InputError, "lower_xy (metres) contains NaN/inf"),
    # -- planning ----------------------------------------------------------------------------
    Case("`astar(spacing=-1)`", lambda tmp: planning.astar(FREE2, (0, 0), (9, 9), -1.0, 8), InputError,
         "A* spacing (metres per cell) must be > 0, got -1.0"),
    Case("`forward_mask` with β₁ = −1",
         lambda tmp: planning.forward_mask(np.zeros((1, 2)), [0.5], -1.0, 1.0), InputError,
         "mask beta1 (metres) must be > 0"),
    Case("`forward_mask` with NaN α",
         lambda tmp: planning.forward_mask(np.zeros((1, 2)), [np.nan], 1.0, 1.0), InputError,
         "alpha_at_path [K] metres contains NaN"),
    Case("`extract_waypoints` with spacing 0",
         lambda tmp: planning.extract_waypoints(np.zeros((3, 2)), 0.0), InputError,
         "waypoint spacing (metres) must be > 0"),
    Case("`plan_segment` with `mask_beta1 = 0`",
         lambda tmp: planning.plan_segment(np.ones((10, 10)), GRID2, [0.1, 0.1], [0.8, 0.8],
                                           PlanningConfig(mask_beta1=0.0)),
         ConfigError, "planning.mask_beta1 must be > 0, got 0.0"),
    Case("`segment_region` with a NaN waypoint",
         lambda tmp: planning.segment_region(GRID2, [0.0, np.nan], [1.0, 1.0], 0.5), InputError,
         "z_a (metres) contains NaN/inf"),
    # -- splats ------------------------------------------------------------------------------
    Case("`save_ply` of a map with a NaN mean", _save_map(lambda g: g.means.__setitem__((0, 0), math.nan)),
         InputError, "non-finite values in property x (load_ply would refuse the file)"),
    Case("`save_ply` of a map with log-scale 100",
         _save_map(lambda g: g.log_scales.__setitem__((0, 0), 100.0)), InputError,
         "property scale_0 (a log-scale) reaches 100"),
    Case("`save_ply` onto a folder", lambda tmp: splats.save_ply(_tiny_map(), tmp), InputError,
         "it is a folder; give a file name"),
    Case("`load_ply` of a file with log-scale 100", _ply_with("scale_1", 100.0), MapFileError,
         "property scale_1 (a log-scale) reaches 100: the scale exp(scale_1) is infinite in float32"),
    Case("`load_ply` of a file with a zero quaternion", _ply_with("rot_0", 0.0), MapFileError,
         "zero quaternion in properties rot_0..rot_3"),
    Case("`load_ply` of a file with background 1.5",
         _edited_ply(b"comment background 0.5 0.5 0.5", b"comment background 1.5 0.5 0.5"), MapFileError,
         "background must be 3 finite RGB values in [0, 1]"),
    Case("`load_ply` of a file with a NaN opacity", _ply_with("opacity", math.nan), MapFileError,
         "non-finite values in property opacity"),
    Case("`GaussianMap.background = [2, 0, 0]`", lambda tmp: setattr(_tiny_map(), "background", [2.0, 0, 0]),
         InputError, "background must be 3 finite RGB values in [0, 1]"),
    Case("`GaussianMap.from_activated` with opacity 1",
         lambda tmp: splats.GaussianMap.from_activated(torch.zeros(1, 3), torch.ones(1, 1), torch.ones(1),
                                                       torch.zeros(1, 3)),
         InputError, "opacities (in (0, 1)) fails for 1 of 1 values"),
    Case("`save_ply(..., sh_degree=0)` of a map with 3 SH bands",
         lambda tmp: splats.save_ply(splats.GaussianMap(torch.zeros(1, 3), torch.zeros(1, 1), torch.zeros(1),
                                                        torch.zeros(1, 3), torch.zeros(1, 3, 3)),
                                     tmp / "m.ply", sh_degree=0),
         InputError, "the map has 3 higher SH bands, more than degree 0 holds (0)"),
    Case("`load_ply` of a .splat of 33 bytes", lambda tmp: splats.load_ply(_CUT_SPLAT(tmp)), MapFileError,
         "33 bytes is not a whole number of 32-byte .splat records"),
    Case("`load_ply` of a compressed .ply with 1 chunk for 300 splats",
         lambda tmp: splats.load_ply(_ONE_CHUNK_FOR_300(tmp)), MapFileError,
         "has 1 chunks; 300 splats in chunks of 256 need 2"),
    Case("`export_gsplat(..., \"obj\")`", lambda tmp: splats.export_gsplat(_tiny_map(), tmp / "m.obj", "obj"),
         InputError, "unknown gsplat format 'obj'"),
    # -- drake-riskview plan -----------------------------------------------------------------
    Case("`plan --map` of a triangle-mesh .ply",
         lambda tmp: plan_map.load_splat_map(MODELS_DIR / "scenes" / "mesh_room" / "room.ply"),
         InputError, "is not a Gaussian-splat map", exit_code="2"),
    Case("`plan --map` of a map with no splats", _empty_map_plan, InputError, "holds no splats", exit_code="2"),
    Case("`plan --goal 30,1` on the tiny room's map",
         lambda tmp: plan_map.plan_on_map(splats.load_ply(MODELS_DIR / "maps" / "tiny_room.ply"),
                                          load_scenario("tiny_room"), [0.6, 1.0], [30.0, 1.0]),
         InputError, "goal (30, 1) lies outside the map's extent", exit_code="2"),
    Case("`plan --up w`", lambda tmp: plan_map.map_alignment("w"), InputError,
         "up axis must be one of ['z', '-z', 'y', '-y', 'x', '-x']", exit_code="2"),
    Case("`plan --map` of a file that is neither a PLY nor a .splat",
         lambda tmp: plan_map.load_splat_map(_NOT_A_MAP(tmp)), InputError,
         "is not a PLY file (it does not start with 'ply') and its name does not end in .splat", "2",
         lambda tmp: ["plan", "--map", str(_NOT_A_MAP(tmp)), "--start", "0,0", "--goal", "1,1",
                      "--out", str(tmp / "plan")]),
    Case("`plan --up y` on a y-down (COLMAP) map: upside down", _aligned("-y", "y"), InputError,
         "lie more than 0.15 m below the floor z = 0", "2", _plan_argv("-y", "--up", "y")),
    Case("`plan` of a y-down (COLMAP) map without `--up`: on its side", _aligned("-y", "z"), InputError,
         "its up axis looks like -y in W, not z", "2", _plan_argv("-y")),
    Case("`plan` of a y-up map without `--up`: below the floor", _aligned("y", "z"), InputError,
         "plan with --up=y (or --frame opengl)", "2", _plan_argv("y")),
    Case("`plan --X_WM=0,0,1,0,0,0`: the floor at z = 1", _aligned("z", "z", (0.0, 0.0, 1.0, 0.0, 0.0, 0.0)),
         InputError, "no floor at z = 0", "2", _plan_argv("z", "--X_WM=0,0,1,0,0,0")),
    scenario_case("`map_frame: {extent_quantile: 0.5}`", "map_frame: {extent_quantile: 0.5}\n",
                  "map_frame.extent_quantile must be below 0.5"),
    Case("`plan --scale 0`", lambda tmp: plan_map.map_alignment("z", 0.0), InputError,
         "scale must be a positive number of metres per map unit", exit_code="2"),
    Case("`plan --out` naming an existing file", lambda tmp: runfolder.open_run_folder(_out_file(tmp)),
         RunFolderError, "is a file; give a folder", "2",
         lambda tmp: _plan_argv("z")(tmp) + ["--out", str(_out_file(tmp))]),  # the last --out counts
    Case("`plan --meshcat-port -1`", lambda tmp: viz.check_meshcat_port(-1), InputError,
         "Meshcat port must be an integer in 0..65535 (0 = any free port), got -1", "2",
         _plan_argv("z", "--meshcat-port", "-1")),
]


@pytest.mark.parametrize("case", CASES, ids=[c.input for c in CASES])
def test_bad_input_raises_the_documented_error(case: Case, tmp_path):
    with pytest.raises(case.error) as info:
        case.call(tmp_path)
    assert type(info.value) is case.error, f"got {type(info.value).__name__}: {info.value}"
    assert case.message in str(info.value), str(info.value)


CLI_CASES = [c for c in CASES if c.argv is not None]


@pytest.mark.parametrize("case", CLI_CASES, ids=[c.input for c in CLI_CASES])
def test_cli_exits_with_the_documented_code(case: Case, tmp_path, capsys):
    try:
        rc = cli.main(case.argv(tmp_path))
    except SystemExit as e:  # argparse's own errors
        rc = e.code
    err = capsys.readouterr().err
    assert rc == int(case.exit_code), err
    assert case.message in err and "Traceback" not in err, err


def markdown(cases: list[Case]) -> str:
    """docs/bad_inputs.md: one row per case."""
    cell = lambda t: t.replace("|", "\\|")
    rows = [f"| {cell(c.input)} | {c.exit_code or '–'} | `{c.error.__name__}` | {cell(c.message)} |"
            for c in cases]
    return ("# Bad inputs and their errors\n\n"
            "Generated from the table in `tests/test_bad_inputs.py` (each row is run by the tests; the\n"
            "message column is a fragment of the actual message; rows with an exit code are also run\n"
            "through `drake-riskview`, which must exit with it and print the message; – : API only).\n"
            "Regenerate with `python tests/test_bad_inputs.py`.\n\n"
            "| Input | Exit code | Exception | Message (contains) |\n"
            "|---|---|---|---|\n" + "\n".join(rows) + "\n")


def test_doc_is_in_sync_with_the_table():
    assert DOC.read_text() == markdown(CASES), "docs/bad_inputs.md is stale: run python tests/test_bad_inputs.py"


if __name__ == "__main__":
    DOC.write_text(markdown(CASES))
    print(f"wrote {DOC} ({len(CASES)} cases)", file=sys.stderr)


def test_finite_check_takes_huge_finite_values_and_catches_every_nan_and_inf():
    """`checks.float_array` is exact whatever the values' sum: a sum that overflows is not an
    error, and one NaN, +inf, -inf or an inf pair that cancels to NaN is."""
    from drake_riskview.checks import float_array
    huge = np.full((4, 3), 1e308)
    assert float_array("x", huge) is not None  # the sum overflows to inf; every value is finite
    for bad in (np.nan, np.inf, -np.inf):
        a = np.zeros((1000, 3))
        a[617, 1] = bad
        with pytest.raises(InputError, match="contains NaN/inf"):
            float_array("x", a)
    pair = np.array([np.inf, -np.inf, 1.0])
    with pytest.raises(InputError, match=r"\(2 of 3 values\)"):
        float_array("x", pair)
    assert float_array("x", pair, allow_inf=True) is not None
