"""The CLI: the drive-only job end to end on the tiny room, overrides, run folders, exit codes
and failure handling of `run` (in this process; signals on real subprocesses are in
test_cli_process.py). The closed loop itself (the default `run`) is tested end to end in
test_loop.py."""

import json
import math
import os

import numpy as np
import pytest
from PIL import Image

from drake_riskview import cli, runfolder
from drake_riskview.config import SCENARIOS_DIR
from drake_riskview.status import RunStatus

TINY = str(SCENARIOS_DIR / "tiny_room.yaml")
SMALL = ["--set", "camera.width=40", "--set", "camera.height=30"]  # drive-only at test speed


def _drive(out, *extra):
    return cli.main(["run", "--scenario", TINY, "--out", str(out), "--no-progress", "--drive-only",
                     "--frames", "1", *SMALL, *extra])


def test_run_on_tiny_room_writes_a_consistent_folder(tmp_path, capsys):
    out = tmp_path / "run"
    rc = cli.main(["run", "--scenario", TINY, "--out", str(out), "--no-progress", "--frames", "3",
                   "--drive-only"])
    assert rc == 0
    assert capsys.readouterr().out.strip() == str(out.resolve())
    assert json.loads((out / "status.json").read_text())["state"] == "done"
    m = json.loads((out / "metrics.json").read_text())
    for key in ("shortest_path_length_m", "reference_length_m", "render_time_per_frame_s", "wall_time_s"):
        assert m[key] > 0
    # The tiny room's reference path cuts past the crate, so the safe shortest path is longer
    # than the straight line between start and goal.
    assert m["shortest_path_length_m"] > math.dist([0.6, 1.0], [3.4, 1.6])
    rgbs = sorted((out / "frames").glob("rgb_*.png"))
    depths = sorted((out / "frames").glob("depth_*.png"))
    assert len(rgbs) == len(depths) == 3
    d = np.asarray(Image.open(depths[0]))
    assert d.dtype == np.uint16 and 300 < np.median(d) < 5000  # millimetres
    assert np.asarray(Image.open(rgbs[0])).std() > 5
    assert (out / "topdown.png").stat().st_size > 1000
    assert (out / "scenario.yaml").is_file()
    assert not list(out.rglob(".*"))  # no temp files left behind


def test_interrupt_leaves_a_status_file(tmp_path, monkeypatch):
    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "run_drive", boom)
    rc = cli.main(["run", "--scenario", TINY, "--out", str(tmp_path), "--no-progress", "--drive-only"])
    assert rc == 130
    assert json.loads((tmp_path / "status.json").read_text())["state"] == "interrupted"


def test_bad_scenario_fails_with_a_message(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    # The start lies inside the crate: a scenario error, reported before anything runs. (A goal
    # inside an obstacle is an ordinary "unreachable" outcome of the loop: see test_loop.py.)
    bad.write_text("reference_waypoints: [[2.0, 1.75], [0.6, 1.0]]\n"
                   "scene: {kind: sdf, file: package://drake_riskview/scenes/tiny_room/tiny_room.sdf}\n")
    for drive in ([], ["--drive-only"]):
        rc = cli.main(["run", "--scenario", str(bad), "--out", str(tmp_path / "o"), "--no-progress", *drive])
        assert rc == 2
        assert "the start [2.0, 1.75] is inside an obstacle" in capsys.readouterr().err
        assert not (tmp_path / "o").exists()  # refused before the folder was taken


def test_reference_poses_step_and_heading():
    w = [[0.0, 0.0], [1.0, 0.0], [1.0, 2.0]]
    p = cli.reference_poses(w, 0.3, start_yaw=0.7)
    assert p[0].tolist() == [0.0, 0.0, 0.7]
    steps = np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1)
    assert steps.max() <= 0.3 + 1e-12
    assert pytest.approx(steps.sum()) == 3.0
    for q in w:  # waypoints are visited
        assert np.min(np.linalg.norm(p[:, :2] - q, axis=1)) < 1e-12
    assert p[-1, 2] == pytest.approx(math.pi / 2)


def test_overrides_reach_the_scenario_in_order(tmp_path):
    out = tmp_path / "run"
    rc = _drive(out, "--scenario-text", "{name: renamed, camera: {width: 64}}",
                "--set", "loop.capture_period=0.25")
    assert rc == 0
    saved = (out / "scenario.yaml").read_text()
    assert "name: renamed" in saved and "capture_period: 0.25" in saved
    # --set comes after --scenario-text: camera.width=40 (SMALL) wins over the text's 64.
    assert json.loads((out / "metrics.json").read_text())["image_size"] == [40, 30]


def test_set_override_builds_nested_yaml():
    where, text = cli.set_override("reference_waypoints=[[0, 0], [1, 2]]")
    assert where == "--set reference_waypoints=[[0, 0], [1, 2]]"
    assert "reference_waypoints" in text and "- 2" in text
    assert cli.set_override("nbv.enabled=false")[1] == "nbv:\n  enabled: false\n"


def test_rerun_archives_the_previous_run(tmp_path):
    out = tmp_path / "run"
    assert _drive(out, "--frames", "3") == 0
    first = json.loads((out / "status.json").read_text())
    assert _drive(out) == 0
    # The folder holds only the second run; the first one moved, whole, to run.previous.
    assert len(list((out / "frames").glob("rgb_*.png"))) == 1
    archived = tmp_path / "run.previous"
    assert json.loads((archived / "status.json").read_text())["started"] == first["started"]
    assert len(list((archived / "frames").glob("rgb_*.png"))) == 3
    assert json.loads((out / "status.json").read_text())["started"] > first["started"]


def test_folder_in_use_is_refused(tmp_path, capsys):
    out = tmp_path / "run"
    with runfolder.open_run_folder(out):
        runfolder.write_status(out, RunStatus(scenario="other", out_dir=str(out)))
        assert _drive(out) == 2
        assert runfolder.lock_held(out)
    err = capsys.readouterr().err
    assert "is in use by another run" in err and f"pid {os.getpid()}" in err
    assert json.loads((out / "status.json").read_text())["scenario"] == "other"  # untouched


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_folder_is_refused(tmp_path, capsys):
    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o500)
    try:
        assert _drive(out) == 2
    finally:
        out.chmod(0o700)
    assert "is not writable" in capsys.readouterr().err


def test_disk_full_exits_3_naming_the_file(tmp_path, capsys, full_disk):
    full_disk("topdown.png")
    out = tmp_path / "run"
    assert _drive(out) == 3
    err = capsys.readouterr().err
    assert "cannot write" in err and "topdown.png" in err and "No space left" in err
    st = json.loads((out / "status.json").read_text())
    assert st["state"] == "failed" and st["exit_code"] == 3
    assert [f for f in st["write_failures"] if "topdown.png" in f]
    assert not list(out.glob(".topdown*"))  # the temp file is gone too


@pytest.fixture
def small_disk(tmp_path):
    """A 64 KiB tmpfs (root with mount rights only), unmounted afterwards."""
    import subprocess

    disk = tmp_path / "disk"
    disk.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(disk)],
                                           capture_output=True).returncode != 0:
        pytest.skip("mounting a small tmpfs needs root with mount rights")
    yield disk
    subprocess.run(["umount", str(disk)], check=True)


def test_a_real_full_disk_exits_3_naming_the_file(small_disk, capsys):
    out = small_disk / "run"
    assert _drive(out, "--frames", "3") == 3
    err = capsys.readouterr().err
    assert "cannot write" in err and "No space left on device" in err, err
    st = json.loads((out / "status.json").read_text())
    assert st["exit_code"] == 3 and st["write_failures"]
    assert st["write_failures"][0].split(":")[0].replace("cannot write ", "") in err


def test_graphviz_and_meshcat_keep_with_drive_only_are_refused(tmp_path, capsys):
    assert _drive(tmp_path / "run", "--graphviz", str(tmp_path / "d.dot")) == 2
    assert "--graphviz" in capsys.readouterr().err
    assert _drive(tmp_path / "run", "--meshcat-keep") == 2
    assert "--meshcat-keep" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_a_graphviz_file_that_cannot_be_written_is_reported_and_the_run_goes_on(tmp_path, capsys):
    (tmp_path / "d.dot").mkdir()  # a folder where the file should go
    out = tmp_path / "run"
    rc = cli.main(["run", "--scenario", TINY, "--out", str(out), "--no-progress", "--graphviz",
                   str(tmp_path / "d.dot"), "--set", "camera.width=40", "--set", "camera.height=30",
                   "--set", "nbv.enabled=false", "--set", "loop.max_sim_time=0.5"])
    err = capsys.readouterr().err
    assert rc == 3 and f"cannot write {tmp_path / 'd.dot'}" in err, err
    st = json.loads((out / "status.json").read_text())
    assert st["state"] == "budget_exhausted" and st["sim_time_s"] == pytest.approx(0.5), st["reason"]
    assert st["outputs"]["graphviz"].startswith("failed: cannot write") and st["exit_code"] == 3
    assert (out / "metrics.json").is_file() and (out / "map.ply").is_file()


def test_config_prints_the_effective_scenario_which_loads_back_equal(capsys):
    """`config` prints the scenario after the file, --scenario-text, --set and --preset; the
    YAML loads back to the same Scenario (the derived source_dir aside), overrides and preset
    values included."""
    import dataclasses

    from drake_riskview.config import load_scenario

    args = ["--scenario", TINY, "--scenario-text", "{robot: {speed: 0.3}, loop: {max_sim_time: 50}}",
            "--set", "robot.speed=0.35", "--set", "camera.width=96", "--preset", "paper"]
    assert cli.main(["config", *args]) == 0
    out = capsys.readouterr().out
    back = load_scenario(data=out)
    expected = cli.scenario_from_args(cli.build_parser().parse_args(["config", *args]))
    assert back == dataclasses.replace(expected, source_dir="")
    assert back.robot.speed == 0.35 and back.loop.max_sim_time == 50 and back.camera.width == 96
    assert back != dataclasses.replace(load_scenario(TINY), source_dir="")  # the preset applied
    assert back.planning == load_scenario(TINY, preset="paper").planning
    assert cli.main(["config", "--set", "robot.speedy=1"]) == 2
    assert "speedy" in capsys.readouterr().err


def test_graphviz_writes_the_loop_diagram_without_a_run(tmp_path, capsys):
    dot = tmp_path / "loop.dot"
    assert cli.main(["graphviz", "--scenario", TINY, "--set", "camera.width=40",
                     "--set", "camera.height=30", "--out", str(dot)]) == 0
    assert capsys.readouterr().out.strip() == str(dot.resolve())
    text = dot.read_text()
    assert text.startswith("digraph")
    for name in ("splat_mapper", "risk_field", "local_planner", "nbv_selector", "base_controller"):
        assert name in text, name
    assert list(tmp_path.iterdir()) == [dot]  # no run folder
    (tmp_path / "d.dot").mkdir()  # a folder where the file should go: the write fails, exit 3
    assert cli.main(["graphviz", "--scenario", TINY, "--out", str(tmp_path / "d.dot")]) == 3
    assert f"cannot write {tmp_path / 'd.dot'}" in capsys.readouterr().err


@pytest.mark.parametrize("command, own, foreign", [
    ("run", "goal reached", "every run finished"),
    ("benchmark", "a run failed or could not write", "goal reached"),
    ("status", "not a run folder", "goal reached"),
    ("config", "the effective scenario printed", "goal reached"),
    ("graphviz", "nothing was simulated", "goal reached"),
    ("plan", "every segment planned", "goal reached"),
])
def test_each_command_help_ends_with_its_own_exit_codes(command, own, foreign, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main([command, "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    codes = text[text.index("exit codes:"):]
    assert own in codes and foreign not in codes


def test_quiet_keeps_only_warnings(tmp_path, capsys):
    assert _drive(tmp_path / "run", "-q") == 0
    captured = capsys.readouterr()
    assert "shortest path" not in captured.err
    assert captured.out.strip() == str((tmp_path / "run").resolve())


def test_benchmark_exits_3_when_a_run_failed(tmp_path, monkeypatch):
    from drake_riskview.evaluation import benchmark

    records = [{"status": "goal_reached", "error": ""}, {"status": "failed", "error": "boom"}]
    diagnosis = []
    monkeypatch.setattr(benchmark, "run_benchmark", lambda spec, out, **kw: {
        "records": records, "diagnosis": diagnosis, "tables": {"failures": records[1:]}, "files": {}})
    assert cli.main(["benchmark", "--out", str(tmp_path), "--no-progress"]) == 3
    records[1] = {"status": "unreachable", "error": ""}
    assert cli.main(["benchmark", "--out", str(tmp_path), "--no-progress"]) == 0
    diagnosis.append({"status": "failed", "error": "no map.ply"})  # a diagnosis job that failed
    assert cli.main(["benchmark", "--out", str(tmp_path), "--no-progress"]) == 3
